"""Services publish their health (received and rejected per key and reason); `eyehand monitor` shows it."""

import subprocess
import time

import numpy as np
from procs import wait_for

from schemas import Health, JointCommand, JointState, encode
from schemas import keys as K
from services.bus import Bus, BusSettings


def test_robot_health_counts_rejections_per_reason_and_the_monitor_shows_them(procs, eyehand_cmd):
    procs.start("robot", "run", "robot-sim", "--clock", "lockstep")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        states: list[JointState] = []
        health: list[Health] = []
        bus.subscribe(K.robot_state(bus.rig, "arm6"), JointState, lambda m, k: states.append(m))
        bus.subscribe(K.service_health(bus.rig, "robot.arm6"), Health, lambda m, k: health.append(m))
        assert wait_for(lambda: states, 30), procs.log("robot")
        key = K.robot_command(bus.rig, "arm6")
        pub = bus.publisher(key)
        q = np.array(states[-1].q)
        sent = pub.put(JointCommand(session="test", robot="arm6", q=q.tolist()))
        assert wait_for(lambda: states[-1].applied_seq == sent.seq, 10)
        for _ in range(20):
            pub.put_bytes(b"\xc1 not msgpack")
        for i in range(5):
            stale = JointCommand(session="test", robot="arm6", q=q.tolist(), seq=100 + i, stamp_ns=time.time_ns() - 10**10)
            pub.put_bytes(encode(stale))
        for _ in range(3):
            pub.put(JointCommand(session="test", robot="gantry3", q=q.tolist()))

        def counted() -> bool:
            h = health[-1] if health else None
            return h is not None and h.received.get(key) == 29 and states[-1].rejected == 28
        assert wait_for(counted, 10), (health[-1:], states[-1])
        h = health[-1]
        assert {(c.key, c.reason): c.count for c in h.rejected} == {(key, "schema"): 20, (key, "stale"): 5,
                                                                     (key, "wrong_robot"): 3}
        assert h.queues == {"commands": 0, "queries.reset": 0} and "gantry3" in h.last_error
        out = subprocess.run([*eyehand_cmd, "monitor", "--duration", "2.5", "--port", str(procs.port), "--rig", procs.rig],
                             capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    section = out.stdout[out.stdout.index("health:"):]
    row = next(ln for ln in section.splitlines() if ln.strip().startswith(key))
    assert "received      29" in row and "schema=20" in row and "stale=5" in row and "wrong_robot=3" in row, section
    assert "robot.arm6 [test]  queues commands=0 queries.reset=0" in section
