"""(Long: one module for the whole chaos suite, `pytest -m chaos`, sharing its process fixtures.)

Chaos: hostile payloads on every key the services read; a controller frozen, resumed, killed and
restarted mid-servo; the camera, the robot and the split stack's router killed and restarted; the
camera, the robot and the reward service frozen and resumed; slow and frozen subscribers on the frame key; a
flood of pair queries during a real servo; the shipped stacks reaching done on their own. Real
processes on a private loopback bus; each test prints its figures.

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
# A peer frozen (SIGSTOP) past its lease sometimes leaves one link of the bus carrying nothing for
# 8-30 s, inside zenoh (docs/usage.md, Reliability): the tests that freeze a peer (the controller
# too: once its camera never came back after SIGCONT) run a second time before they fail, and
# pytest's summary shows the rerun.
FROZEN_PEER = pytest.mark.flaky(reruns=1)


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
            payloads = list(hostile_payloads(seed, N, rng))
            for i in range(0, N, 500):  # 500 in flight at a time
                pending = [hostile.session.get(key, payload=p, timeout=10) for p in payloads[i:i + 500]]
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
        fuzzed_ns = time.time_ns()  # the other services' counts below: from a health message sent after this
        assert wait_for(lambda: all(health[n].stamp_ns > fuzzed_ns for n in services), 10), health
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
        # a command valid but for its schema version `true` (== 1 in Python), freshly stamped: refused
        forged = msgpack.unpackb(encode(JointCommand(session="test", robot="arm6", q=(start + 0.02).tolist())))
        forged.update(_v=True, seq=999, stamp_ns=time.time_ns())
        schema_refused = lambda: sum(c.count for c in health["robot.arm6"].rejected  # noqa: E731
                                     if c.key == cmd_key and c.reason == "schema")
        before = schema_refused()
        hostile.publisher(cmd_key).put_bytes(msgpack.packb(forged))
        assert wait_for(lambda: schema_refused() > before, 10), health["robot.arm6"]
        ok = bus.publisher(cmd_key).put(JointCommand(session="test", robot="arm6", q=(start + 0.01).tolist()))
        assert wait_for(lambda: states[-1].applied_seq == ok.seq and states[-1].settled, 10)
        assert 999 not in {st.applied_seq for st in states} and np.allclose(states[-1].q, start + 0.01, atol=1e-3)


@FROZEN_PEER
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


# A hostile subscriber on the frame key, run as its own process: it joins the bus as the services do,
# subscribes to the frames and then sleeps DELAY s in its callback for each one (zenoh cannot hand it
# the next frame meanwhile: the link from the camera backs up). It prints how many frames it got.
SLOW_SUBSCRIBER = """
import sys, time
import zenoh
from schemas import keys as K
from services.bus import BusSettings
from services.bus.session import zenoh_config

port, rig, delay, shm = int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), sys.argv[4] == "1"
session = zenoh.open(zenoh_config(BusSettings.loopback(port, rig=rig, shm=shm)))
got = [0]

def on_frame(sample):
    got[0] += 1
    print("got", got[0], flush=True)
    time.sleep(delay)

sub = session.declare_subscriber(K.camera_frame(rig, "main"), on_frame)
while True:
    time.sleep(1)
"""


def servo_beside_hostile_subscribers(procs, model_file, frozen: bool, baseline: bool) -> tuple[list[dict], str]:
    """A learned servo on a realtime robot (`--once`, from the robot's seeded start), alone (with
    `baseline`) and then beside two hostile subscribers on the camera's frame key, each sleeping 1 s
    in its callback; with `frozen` the second is SIGSTOPped (it never reads its socket again). The
    runs' figures (a healthy subscriber's frame rate, gaps and latency; the controller's capture and
    reward times; commands sent, lost, foreign; watchdog holds) and a printout of them."""
    import select
    import subprocess
    import sys

    from schemas import Frame
    from tools.processes import ROOT

    # CHAOS_SHM=0: every process sends frames as bytes, as between hosts (the frozen-subscriber
    # stall was seen so; docs/usage.md, Reliability).
    shm = os.environ.get("CHAOS_SHM", "1") != "0"
    no_shm = [] if shm else ["--no-shm"]
    robot = ["run", "robot-sim", "--seed", "2", "--clock", "realtime", *no_shm]
    procs.start("robot", *robot)
    procs.start("camera", "run", "camera", "--source", "sim", *no_shm)  # as `eyehand up local` starts it
    procs.start("reward", "run", "reward", "--model", str(model_file), "--device", "cpu", *no_shm)
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig, shm=shm)) as bus:
        rig = bus.rig
        frames: list[tuple[float, float]] = []  # (received, latency s) at a healthy subscriber
        states: list[JointState] = []
        commands: list[JointCommand] = []
        status: list[ControllerStatus] = []
        health: dict[str, Health] = {}
        bus.subscribe(K.camera_frame(rig, "main"), Frame,
                      lambda m, k: frames.append((time.monotonic(), (time.time_ns() - m.capture_ns) / 1e9)))
        bus.subscribe(K.robot_state(rig, "arm6"), JointState, lambda m, k: states.append(m))
        bus.subscribe(K.robot_command(rig, "arm6"), JointCommand, lambda m, k: commands.append(m))
        bus.subscribe(K.controller_status(rig), ControllerStatus, lambda m, k: status.append(m))
        bus.subscribe(K.service_healths(rig), Health, lambda m, k: health.__setitem__(k.rsplit("/", 1)[-1], m))
        up = {K.alive(rig, "robot", "arm6"), K.alive(rig, "camera", "main")}

        def servo(label: str) -> dict:
            """One learned run to its end (--once), from the robot's seeded start: its figures."""
            assert wait_for(lambda: up <= set(bus.alive_now(K.alive_all(rig), timeout=0.5)) and states and frames, 60)
            n_frames, n_states, n_cmds, n_status = len(frames), len(states), len(commands), len(status)
            t0 = time.monotonic()
            ctl = procs.start("controller", "run", "controller", "--once", "--max-steps", "8", *no_shm)
            assert ctl.wait(300) == 0, procs.log("controller")
            wall = time.monotonic() - t0
            done = [s for s in status[n_status:] if s.phase == "done"]
            assert done and done[-1].summary, procs.log("controller")
            run = done[-1].summary
            sent = {c.seq for c in commands[n_cmds:]}
            run_states = states[n_states:]
            applied = {s.applied_seq for s in run_states}
            fr = frames[n_frames:]
            lat = np.array([f[1] for f in fr])
            return dict(label=label, wall=wall, run=run, sent=sent, lost=sent - applied,
                        holds=sum(1 for s in run_states if s.holding),
                        foreign=sum(1 for s in run_states if s.applied_seq != -1 and s.session != run_states[-1].session),
                        fps=len(fr) / (fr[-1][0] - fr[0][0]), lat50=np.median(lat), lat99=np.percentile(lat, 99),
                        gap=max(np.diff([f[0] for f in fr])), reward=run.timings["reward"], capture=run.timings["capture"])

        def say(f: dict) -> str:
            r = f["run"]
            return (f"{f['label']}: camera {f['fps']:.1f} fps at a healthy subscriber (longest gap {f['gap'] * 1e3:.0f} ms), "
                    f"frame latency p50 {f['lat50'] * 1e3:.0f} ms p99 {f['lat99'] * 1e3:.0f} ms; controller capture "
                    f"p99 {f['capture'].p99_ms:.0f} ms, reward query median {f['reward'].median_ms:.1f} ms "
                    f"p99 {f['reward'].p99_ms:.1f} ms; run {r.stop_reason}, {r.moves} moves in {f['wall']:.0f} s; "
                    f"commands {len(f['sent'])} sent, {len(f['lost'])} lost, {f['foreign']} foreign applied, "
                    f"{f['holds']} watchdog holds")

        runs = []
        if baseline:
            runs.append(servo("alone"))
            procs.stop("robot")  # back to the seeded start for the second run
            procs.start("robot", *robot)
            states.clear()
        slow = [subprocess.Popen([sys.executable, "-c", SLOW_SUBSCRIBER, str(procs.port), rig, "1.0", str(int(shm))], cwd=ROOT,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for _ in range(2)]
        try:
            for s in slow:  # each one gets frames before it turns slow
                assert select.select([s.stdout], [], [], 60)[0] and s.stdout.readline().startswith("got"), s.poll()
            if frozen:
                slow[1].send_signal(signal.SIGSTOP)
            sent_during = len(frames)
            runs.append(servo("beside a frozen and a slow subscriber" if frozen else "beside two slow subscribers"))
            sent_during = len(frames) - sent_during
            crashed = [n for n in procs.dead() if n != "controller"]  # it ended its run (--once)
            assert slow[0].poll() is None and not crashed, {n: procs.tail(n) for n in crashed}
        finally:
            for s in slow:
                s.send_signal(signal.SIGCONT)
                s.kill()
        got = max([1] + [int(w) for w in slow[0].communicate(timeout=10)[0].split() if w.isdigit()])
        slow[1].communicate(timeout=10)
        robot_rejects = sum(c.count for c in health["robot.arm6"].rejected if c.key == K.robot_command(rig, "arm6"))
    text = (f"chaos {'a frozen (SIGSTOPped) and a slow subscriber' if frozen else 'two slow subscribers'} on the frame key"
            f"{'' if shm else ' (frames as bytes: CHAOS_SHM=0)'} "
            f"(sleeping 1 s per frame: one got {got} frames while the camera sent {sent_during}), a learned servo on "
            f"a realtime robot:\n  " + "\n  ".join(say(f) for f in runs) + f"\n  robot refused {robot_rejects} commands")
    print("\n" + text)
    for f in runs:
        assert not f["lost"] and not f["foreign"] and not f["holds"], text
    assert robot_rejects == 0, text
    assert got < sent_during / 3, text  # it was slow
    return runs, text


def test_slow_subscribers_on_the_frame_key_slow_nothing_else(procs, model_file):
    """The camera must drop frames for subscribers too slow to take them rather than wait for them:
    beside two of them its frame rate, the frames' latency at a healthy subscriber and the controller's
    capture and reward times stay near those of a run without them, the run ends done, and every
    command the controller sends is applied. (With the camera's publisher set to block on congestion
    this fails: the camera falls to the slow ones' pace, about 1 fps, and the controller's capture
    waits with it, or the servo loses the camera.)"""
    (alone, with_slow), text = servo_beside_hostile_subscribers(procs, model_file, frozen=False, baseline=True)
    # Bounds generous for a loaded machine.
    assert with_slow["fps"] > 0.5 * alone["fps"], text
    assert with_slow["lat99"] < max(3 * alone["lat99"], 0.3), text
    assert with_slow["capture"].p99_ms < max(3 * alone["capture"].p99_ms, 500), text
    assert with_slow["reward"].p99_ms < max(3 * alone["reward"].p99_ms, 250), text


@FROZEN_PEER
def test_a_frozen_subscriber_on_the_frame_key_does_not_stop_the_servo(procs, model_file):
    """A subscriber SIGSTOPped mid-stream (it never reads its socket again, until its 2 s lease ends):
    the run still ends done with every command applied. In some runs one link of the bus (camera to
    reward service, robot to camera, camera to a monitor) then carries nothing for seconds, inside
    zenoh (the camera's publishing never waits; with frames as bytes: CHAOS_SHM=0; docs/usage.md, Reliability); before the controller waited for a
    reward service whose frames are late (up to its frame timeout), that ended the run in error."""
    (frozen,), text = servo_beside_hostile_subscribers(procs, model_file, frozen=True, baseline=False)
    assert frozen["run"].stop_reason != "error", text
    assert frozen["gap"] < 30, text  # the controller's frame timeout


@pytest.mark.slow
@pytest.mark.parametrize("stack", ["local", "split"])
def test_the_shipped_stacks_with_a_model_reach_done_with_no_hand_sent_goal(stack, tmp_path, free_port, model_file):
    """Issue: `eyehand up local --set model=M` and `eyehand up split --host all` started servoing before the
    reward service answered, failed their first pair query and stayed failed until a goal was sent by hand.
    The shipped stack files as they are, on a private port and rig: the controller waits for its peers,
    servos realtime moves without a watchdog hold, and ends `done`; nobody sends it a goal."""
    import subprocess

    from tools.processes import ROOT, child_env, cli_argv

    rig = f"up{stack}"
    sets = ["--set", f"model={model_file}", "--set", f"rig={rig}"]
    if stack == "local":  # the default profile, on a port of its own
        profile = tmp_path / "private.json5"
        profile.write_text((ROOT / "deploy" / "zenoh" / "default.json5").read_text().replace("7447", str(free_port)))
        sets += ["--set", f"profile={profile}"]
        settings = BusSettings.loopback(free_port, rig=rig)
        args = ["up", "local", *sets]
    else:
        sets += ["--set", f"port={free_port}", "--set", "listen=127.0.0.1", "--set", "device=cpu"]
        settings = BusSettings(profile="client", connect=[f"tcp/127.0.0.1:{free_port}"], rig=rig)
        args = ["up", "split", "--host", "all", *sets]
    log_path = tmp_path / "up.log"
    with open(log_path, "w") as out:
        up = subprocess.Popen(cli_argv(*args), stdout=out, stderr=subprocess.STDOUT, cwd=ROOT, env=child_env())
    t0 = time.monotonic()
    try:
        with Bus(settings) as bus:
            status: list[tuple[float, ControllerStatus]] = []
            bus.subscribe(K.controller_status(rig), ControllerStatus, lambda m, k: status.append((time.monotonic(), m)))
            done = lambda: next((s for _, s in status if s.phase == "done"), None)  # noqa: E731
            failed = lambda: any(s.phase == "error" for _, s in status) or up.poll() is not None  # noqa: E731
            assert wait_for(lambda: done() is not None or failed(), 300, step=0.5), log_path.read_text()[-4000:]
            assert done() is not None, log_path.read_text()[-4000:]
            t_done = time.monotonic() - t0
    finally:
        up.terminate()
        up.wait(60)
    text = log_path.read_text()
    phases = [s.phase for _, s in status]
    summary = done().summary
    t_servo = next((t for t, s in status if s.phase in ("estimating", "servoing")), t0) - t0
    print(f"\nchaos `eyehand {' '.join(args[:4 if stack == 'split' else 2])}` with a model: phases "
          f"{' -> '.join(dict.fromkeys(phases))}; servoing {t_servo:.0f} s after the start, done after {t_done:.0f} s "
          f"({summary.stop_reason}, {summary.moves} realtime moves); watchdog holds "
          f"{text.count('holding position')}; no goal sent")
    assert "error" not in phases and "holding position" not in text, text[-4000:]
    assert summary.moves > 0


def learned_stack(procs, model_file) -> tuple[list[str], list[str], list[str]]:
    """robot-sim (lockstep), camera and reward service for a learned servo (an untrained model): their argv."""
    robot = ["run", "robot-sim", "--seed", "2", "--clock", "lockstep"]
    camera = ["run", "camera", "--source", "sim", "--fps", "0"]
    reward = ["run", "reward", "--model", str(model_file), "--device", "cpu"]
    for name, args in (("robot", robot), ("camera", camera), ("reward", reward)):
        procs.start(name, *args)
    return robot, camera, reward


@FROZEN_PEER
def test_sigstop_and_sigcont_the_camera_the_robot_and_the_reward_service_mid_servo(procs, model_file):
    """Each peer the controller needs, frozen mid-servo past its lease and then resumed: the controller
    stops commanding, says what it waits for, and servos again after SIGCONT, with no hand-sent goal."""
    learned_stack(procs, model_file)
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        status: list[tuple[float, ControllerStatus]] = []
        commands: list[float] = []
        bus.subscribe(K.controller_status(bus.rig), ControllerStatus, lambda m, k: status.append((time.monotonic(), m)))
        bus.subscribe(K.robot_command(bus.rig, "arm6"), JointCommand, lambda m, k: commands.append(time.monotonic()))
        procs.start("controller", "run", "controller", "--max-steps", "500")

        def servoing_after(t: float) -> float | None:
            return next((ts for ts, s in status if ts > t and s.phase in ("estimating", "servoing")), None)
        assert wait_for(lambda: servoing_after(0), 120), procs.log("controller")
        figures = []
        for name, lost in (("camera", "waiting_peers"), ("robot", "holding"), ("reward", "waiting_peers")):
            assert wait_for(lambda: servoing_after(time.monotonic() - 0.5), 60), procs.log("controller")
            proc = procs.procs[name]
            t_stop = time.monotonic()
            proc.send_signal(signal.SIGSTOP)
            try:
                detected = wait_for(lambda lost=lost, t=t_stop: any(s.phase == lost for ts, s in status if ts > t), 20)
                time.sleep(0.5)  # a command after the loss would show meanwhile
            finally:
                proc.send_signal(signal.SIGCONT)
            t_cont = time.monotonic()
            assert detected, procs.log("controller")
            t_lost = next(ts for ts, s in status if ts > t_stop and s.phase == lost)
            late = [t for t in commands if t_lost + 0.2 < t < t_cont]  # none once the loss is known
            assert wait_for(lambda t=t_cont: servoing_after(t), 120), procs.log("controller")
            figures.append(f"{name}: {lost} {t_lost - t_stop:.1f} s after SIGSTOP, {len(late)} commands meanwhile, "
                           f"servoing {servoing_after(t_cont) - t_cont:.1f} s after SIGCONT")
            assert not late, figures[-1]
        assert "error" not in [s.phase for _, s in status], procs.log("controller")
        assert not procs.dead(), {n: procs.tail(n) for n in procs.dead()}
        print("\nchaos SIGSTOP mid-servo, SIGCONT once detected: " + "; ".join(figures))


@pytest.mark.parametrize("flood", ["missing", "held"])
def test_a_pair_query_flood_during_a_real_servo(procs, model_file, flood):
    """Four hostile clients flood the reward service with pair queries while a learned servo runs, for
    frames that never come (`missing`: far ahead of the stream, answered without a wait) or for frames
    it holds (`held`: well-formed queries, each worth an inference, from one session that names no
    source: they share one bounded line of the queue, the excess refused busy): the controller's own
    reward queries stay fast (against a run without the flood), the run ends done, and the reward service
    still stops promptly on SIGTERM in the middle of the flood."""
    import threading

    from schemas import Frame

    learned_stack(procs, model_file)
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus, \
            Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as hostile:
        newest = [0]
        status: list[ControllerStatus] = []
        bus.subscribe(K.camera_frame(bus.rig, "main"), Frame, lambda m, k: newest.__setitem__(0, m.seq))
        bus.subscribe(K.controller_status(bus.rig), ControllerStatus, lambda m, k: status.append(m))

        def servo() -> tuple[float, float, int, float]:
            n = len(status)
            ctl = procs.start("controller", "run", "controller", "--once", "--max-steps", "8")
            assert ctl.wait(300) == 0, procs.log("controller")
            t = next(s.summary for s in status[n:] if s.phase == "done").timings
            return t["reward"].median_ms, t["reward"].p99_ms, t["reward"].n, t["inference"].median_ms

        alone = servo()
        stop, answers = threading.Event(), []

        def pair(s: int, i: int) -> RewardPairQuery:
            if flood == "held":  # the newest frame and one before it: both there
                return RewardPairQuery(cameras=["main"], seq_a=[max(s - 1 - i % 8, 1)], seq_b=[s])
            return RewardPairQuery(cameras=["main"], seq_a=[s], seq_b=[s + 10**6 + i])

        def flooding():  # 200 queries at once, their answers, and again
            while not stop.is_set():
                s = newest[0]
                batch = [hostile.session.get(K.reward_pair(bus.rig), timeout=20, payload=encode(pair(s, i)))
                         for i in range(200)]
                answers.extend([r for replies in batch for r in replies] or [None])

        flooders = [threading.Thread(target=flooding) for _ in range(4)]
        for f in flooders:
            f.start()
        try:
            flooded = servo()
            t_term = time.monotonic()
            procs.stop("reward")  # SIGTERM mid-flood
            term_s = time.monotonic() - t_term
        finally:
            stop.set()
            for f in flooders:
                f.join(60)
        busy = sum(1 for r in answers if r is not None and r.err is not None and b"busy" in r.err.payload.to_bytes())
        print(f"\nchaos pair-query flood ({flood} frames; {len(answers)} hostile queries, {busy} answered busy) during "
              f"a learned servo: the controller's reward queries p50 {flooded[0]:.1f} ms p99 {flooded[1]:.1f} ms "
              f"over {flooded[2]}, inference median {flooded[3]:.1f} ms (without the flood: p50 {alone[0]:.1f} ms "
              f"p99 {alone[1]:.1f} ms over {alone[2]}, inference {alone[3]:.1f} ms); the run ended done; SIGTERM "
              f"mid-flood: the reward service exited in {term_s:.1f} s")
        assert len(answers) >= 200
        if flood == "held":  # one session's flood beyond its share of the queue is refused at once
            assert busy > 0, len(answers)
        # Generous: 2 shared cores under load from other work; the faults this guards against cost
        # seconds a query (a full line of slow queries) or end the run (busy).
        assert flooded[1] < max(3 * alone[1], 1000), (alone, flooded)
        assert term_s < 5.0
