"""Chaos: hostile payloads on every key the services read, and a controller frozen, resumed, killed
and restarted mid-servo. Real processes on a private loopback bus; each test prints its figures.

`pytest -m chaos` runs them; CHAOS_PAYLOADS sets the payloads per key (default 200; the issue's
full figure is 10000).
"""

import os
import signal
import time

import msgpack
import numpy as np
import pytest
import zenoh
from procs import wait_for

from schemas import (
    ControllerStatus,
    Health,
    JointCommand,
    JointState,
    RewardPairQuery,
    RewardPairReply,
    ServoGoal,
    SimReset,
    WorldState,
    encode,
    encode_frame,
)
from schemas import keys as K
from schemas.messages import SceneRef
from services.bus import Bus, BusSettings

pytestmark = pytest.mark.chaos
N = int(os.environ.get("CHAOS_PAYLOADS", "200"))


def hostile_payloads(seed: bytes, n: int, rng: np.random.Generator):
    """Random bytes, truncations, byte flips of a valid message, wrong types, NaN, wrong versions."""
    body = msgpack.unpackb(seed)
    specials = [dict(body, _v=True), dict(body, _v=2), dict(body, _t="Frame"), dict(body, seq=-1), dict(body, seq=2**64 - 1),
                dict(body, stamp_ns=0), {**body, "extra": 1}, [1, 2, 3], "text", None]
    specials += [dict(body, **{k: float("nan")}) for k, v in body.items() if isinstance(v, float | int) and k not in ("_v",)]
    for i in range(n):
        mode = i % 5
        if mode == 0:
            yield rng.integers(0, 256, rng.integers(0, 200), dtype=np.uint8).tobytes()
        elif mode == 1:
            yield seed[: rng.integers(0, len(seed))]
        elif mode == 2:
            data = bytearray(seed)
            for _ in range(rng.integers(1, 4)):
                data[rng.integers(0, len(data))] = rng.integers(0, 256)
            yield bytes(data)
        elif mode == 3:
            yield msgpack.packb(specials[i // 5 % len(specials)])
        else:
            yield b"\x91" * 20000 + b"\x00"  # deeply nested arrays


def test_hostile_payloads_on_every_key_crash_nothing_and_move_nothing(procs, model_file):
    rig = procs.rig
    procs.start("robot", "run", "robot-sim", "--clock", "lockstep")
    procs.start("camera", "run", "camera", "--source", "sim", "--fps", "0")
    procs.start("reward", "run", "reward", "--model", str(model_file), "--device", "cpu")
    procs.start("controller", "run", "controller", "--no-autostart")
    with Bus(BusSettings.loopback(procs.port, rig=rig)) as bus, Bus(BusSettings.loopback(procs.port, rig=rig)) as hostile:
        states: list[JointState] = []
        health: dict[str, Health] = {}
        bus.subscribe(K.robot_state(rig, "arm6"), JointState, lambda m, k: states.append(m))
        bus.subscribe(K.service_healths(rig), Health, lambda m, k: health.__setitem__(k.rsplit("/", 1)[-1], m))
        services = ("robot.arm6", "camera.main", "reward.reward", "controller.controller")
        assert wait_for(lambda: states and all(s in health for s in services), 60), (procs.log("controller"), health.keys())
        start = np.array(states[-1].q)
        q = start.tolist()
        now = time.time_ns()
        seeds = {  # key -> a valid message of its type, the seed of the mutations
            K.robot_command(rig, "arm6"): encode(JointCommand(session="s", robot="arm6", q=q)),
            K.robot_state(rig, "arm6"): encode(states[-1]),
            K.world_state(rig): encode(WorldState(scene=SceneRef(robot="arm6", task="stack_blocks"), sim_time=1.0,
                                                  qpos=[0.0] * 9)),
            K.camera_frame(rig, "main"): encode_frame("main", np.zeros((8, 8, 3), np.uint8), seq=1, stamp_ns=now),
            K.controller_goal(rig): encode(ServoGoal(action="hold")),
        }
        queries = {
            K.reward_pair(rig): encode(RewardPairQuery(cameras=["main"], seq_a=[1], seq_b=[2])),
            K.robot_reset(rig, "arm6"): encode(SimReset(seed=1)),
            K.robot_info(rig, "arm6"): encode(SimReset(seed=1)),
            K.controller_goal(rig): encode(ServoGoal(action="hold")),
        }
        rng = np.random.default_rng(14)
        t0 = time.perf_counter()
        sent = 0
        for key, seed in seeds.items():
            # blocking on congestion: every payload is delivered (a publisher's default drops)
            pub = hostile.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            for payload in hostile_payloads(seed, N, rng):
                pub.put(payload)
                sent += 1
            pub.undeclare()
        replies = 0
        for key, seed in queries.items():
            pending = [hostile.session.get(key, payload=p, timeout=10) for p in hostile_payloads(seed, N // 4, rng)]
            replies += sum(1 for got in pending for _ in got)
            sent += len(pending)
        fuzz_s = time.perf_counter() - t0
        assert not procs.dead(), {n: procs.tail(n) for n in procs.dead()}

        cmd_key = K.robot_command(rig, "arm6")

        seen: list[int] = []

        def commands_counted() -> bool:
            seen.append(health["robot.arm6"].received.get(cmd_key, 0))
            return seen[-1] >= N or (len(seen) > 6 and seen[-1] == seen[-7])
        assert wait_for(commands_counted, 60, step=0.5), health["robot.arm6"]
        st, h = states[-1], health["robot.arm6"]
        applied = st.applied_seq != -1 or not np.allclose(st.q, start, atol=1e-9)
        refused = sum(c.count for c in h.rejected if c.key == cmd_key)
        reasons = sorted({c.reason for c in h.rejected if c.key == cmd_key})
        print(f"\nchaos fuzz: {sent} hostile payloads and queries ({N} per key) in {fuzz_s:.1f} s; "
              f"robot received {h.received.get(cmd_key, 0)} of {N} commands, refused {refused} ({', '.join(reasons)}), "
              f"applied {int(applied)}; {replies} query replies; crashed services: 0")
        for name in services:
            hh = health[name]
            print(f"  {name}: rejected {sum(c.count for c in hh.rejected)} "
                  f"({', '.join(sorted({c.reason for c in hh.rejected}))})")
        assert h.received[cmd_key] == N  # every hostile command reached the robot,
        assert not applied and refused == N  # each was refused, nothing moved
        # and everyone still does their job
        reply = bus.query(K.controller_goal(rig), ServoGoal(action="hold"), ControllerStatus, timeout=5)
        assert "accepted" in reply.message
        pair = bus.query(K.reward_pair(rig), RewardPairQuery(cameras=["main"], seq_a=[1], seq_b=[2]), RewardPairReply,
                         timeout=5)
        assert pair.error or pair.ok  # an answer, not a timeout
        ok = bus.publisher(cmd_key).put(JointCommand(session="test", robot="arm6", q=(start + 0.01).tolist()))
        assert wait_for(lambda: states[-1].applied_seq == ok.seq and states[-1].settled, 10)


def test_a_frozen_then_resumed_and_a_restarted_controller(procs):
    """SIGSTOP mid-move: the robot holds within its watchdog; SIGCONT: the servo carries on and ends.
    kill -9 and a new controller: it takes the robot over once the old session is silent."""
    procs.start("robot", "run", "robot-sim", "--seed", "2", "--clock", "realtime")
    procs.start("camera", "run", "camera", "--source", "sim")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        states: list[tuple[float, JointState]] = []
        status: list[ControllerStatus] = []
        bus.subscribe(K.robot_state(bus.rig, "arm6"), JointState, lambda m, k: states.append((time.monotonic(), m)))
        bus.subscribe(K.controller_status(bus.rig), ControllerStatus, lambda m, k: status.append(m))
        assert wait_for(lambda: states, 30)
        ctl = procs.start("controller", "run", "controller", "--task-function", "engineered", "--max-steps", "6")
        assert wait_for(lambda: any(s.phase == "servoing" for s in status), 120), procs.log("controller")
        assert wait_for(lambda: not states[-1][1].settled, 10)  # mid-move
        ctl.send_signal(signal.SIGSTOP)
        t_stop = time.monotonic()
        try:
            assert wait_for(lambda: states[-1][1].holding or states[-1][1].settled, 3)
            detect_s = time.monotonic() - t_stop
            how = "held" if states[-1][1].holding else "settled"
            time.sleep(1.0)
            last_seq = states[-1][1].applied_seq
        finally:
            ctl.send_signal(signal.SIGCONT)
        t_cont = time.monotonic()
        assert wait_for(lambda: states[-1][1].applied_seq != last_seq, 15), procs.log("controller")
        recover_s = time.monotonic() - t_cont
        assert wait_for(lambda: any(s.phase == "done" for s in status), 120), procs.log("controller")
        assert "error" not in [s.phase for s in status], procs.log("controller")
        print(f"\nchaos SIGSTOP controller mid-move: robot {how} after {detect_s:.2f} s; SIGCONT: next command "
              f"applied after {recover_s:.2f} s; the run ended done")
        assert detect_s < 1.0

        old = states[-1][1].session
        t_kill = time.monotonic()
        procs.kill("controller")
        procs.start("controller", "run", "controller", "--task-function", "engineered", "--max-steps", "3")
        assert wait_for(lambda: states[-1][1].session not in ("", old), 120), procs.log("controller")
        takeover_s = time.monotonic() - t_kill
        assert wait_for(lambda: status[-1].phase == "done" and status[-1].step >= 0, 120), procs.log("controller")
        print(f"chaos kill -9 controller and start another: the new session drove the robot "
              f"{takeover_s:.1f} s after the kill (process start included)")


def test_kill_and_restart_the_camera_and_the_robot_mid_servo(procs, model_file):
    """Each peer the controller needs, killed mid-servo and started again: the controller stops commanding,
    says what it waits for, and servos again once the peer is back (no hand-sent goal). The learned task
    function (an untrained model) keeps the run going long enough."""
    robot = ["run", "robot-sim", "--seed", "2", "--clock", "lockstep"]
    camera = ["run", "camera", "--source", "sim", "--fps", "0"]
    procs.start("robot", *robot)
    procs.start("camera", *camera)
    procs.start("reward", "run", "reward", "--model", str(model_file), "--device", "cpu")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        status: list[tuple[float, ControllerStatus]] = []
        bus.subscribe(K.controller_status(bus.rig), ControllerStatus, lambda m, k: status.append((time.monotonic(), m)))
        procs.start("controller", "run", "controller", "--max-steps", "500")

        def servoing_after(t: float) -> bool:
            return any(s.phase in ("estimating", "servoing") for ts, s in status if ts > t)
        assert wait_for(lambda: servoing_after(0), 120), procs.log("controller")
        figures = []
        for name, args, lost in (("camera", camera, "waiting_peers"), ("robot", robot, "holding")):
            t_kill = time.monotonic()  # before: its status may arrive before kill() has reaped the process
            procs.kill(name)
            assert wait_for(lambda lost=lost, t=t_kill: any(s.phase == lost for ts, s in status if ts > t), 20), \
                procs.log("controller")
            detect_s = next(ts for ts, s in status if ts > t_kill and s.phase == lost) - t_kill
            procs.start(name, *args)
            t_start = time.monotonic()
            assert wait_for(lambda t=t_start: servoing_after(t), 120), procs.log("controller")
            recover_s = next(ts for ts, s in status if ts > t_start and s.phase in ("estimating", "servoing")) - t_start
            figures.append(f"{name}: {lost} {detect_s:.2f} s after kill -9, servoing {recover_s:.1f} s after its restart")
        assert "error" not in [s.phase for _, s in status], procs.log("controller")
        print("\nchaos restarts mid-servo: " + "; ".join(figures) + " (process start included)")


def test_router_restart_mid_servo(tmp_path, free_port, model_file):
    """The split stack's router killed mid-servo and started again: the clients reconnect, and the controller
    servos again once it sees the robot (the supervisor would restart a crashed router the same way)."""
    from tools.processes import Processes

    ep = f"tcp/127.0.0.1:{free_port}"
    client = ["--zenoh-profile", "client", "--connect", ep, "--rig", "chaos"]
    procs = Processes(tmp_path)
    try:
        procs.start("router", "run", "router", "--listen", ep)
        procs.start("robot", "run", "robot-sim", "--seed", "2", "--clock", "lockstep", *client)
        procs.start("camera", "run", "camera", "--source", "sim", "--fps", "0", *client)
        procs.start("reward", "run", "reward", "--model", str(model_file), "--device", "cpu", *client)
        procs.start("controller", "run", "controller", "--max-steps", "500", *client)
        with Bus(BusSettings(profile="client", connect=[ep], rig="chaos")) as bus:
            status: list[tuple[float, ControllerStatus]] = []
            bus.subscribe(K.controller_status("chaos"), ControllerStatus, lambda m, k: status.append((time.monotonic(), m)))

            def servoing_after(t: float) -> bool:
                return any(s.phase in ("estimating", "servoing") for ts, s in status if ts > t)
            assert wait_for(lambda: servoing_after(0), 120), procs.log("controller")
            t_kill = time.monotonic()
            procs.procs.pop("router").kill()
            time.sleep(1.0)
            procs.start("router", "run", "router", "--listen", ep)
            t_start = time.monotonic()
            assert wait_for(lambda: servoing_after(t_start), 120), procs.log("controller")
            recover_s = next(ts for ts, s in status if ts > t_start and s.phase in ("estimating", "servoing")) - t_start
            phases = [s.phase for ts, s in status if ts > t_kill]
            assert "error" not in phases, procs.log("controller")
            print(f"\nchaos router kill -9 mid-servo, restarted 1 s later: servoing again {recover_s:.1f} s after "
                  f"the restart (router start included); controller phases meanwhile: {sorted(set(phases))}")
            assert not procs.dead(), procs.dead()
    finally:
        procs.stop()
