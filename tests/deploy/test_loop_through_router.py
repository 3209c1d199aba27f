"""The full closed loop with every service a client of one router, each its own process, started by
`eyehand up`: over plain TCP, and over mutual TLS with the access-control router (where only the
controller's certificate may command the robot). The engineered task function needs no trained model."""

import re
import subprocess
import textwrap

import pytest

from schemas import ServoSummary

pytestmark = pytest.mark.slow


def loop_stack(port: int, proto: str, router_profile: str, client: str, controller: str) -> str:
    bus = f"--rig, lp, --zenoh-profile, {client}, --connect, '{proto}/127.0.0.1:{port}'"
    return textwrap.dedent(f"""
        name: loop
        supervise: {{max_restarts: 0}}
        stop_grace: 3
        services:
          - {{name: router, run: [router, --zenoh-profile, {router_profile}, --listen, '{proto}/127.0.0.1:{port}']}}
          - {{name: robot-sim, run: [robot-sim, --clock, lockstep, {bus}]}}
          - {{name: camera, run: [camera, --source, sim, --fps, '0', {bus}]}}
          - name: controller
            run: [controller, --task-function, engineered, --max-steps, '8', --once,
                  --rig, lp, --zenoh-profile, {controller}, --connect, '{proto}/127.0.0.1:{port}']
            supervise: {{restart: never}}
    """)


@pytest.mark.parametrize("secure", [False, True], ids=["tcp", "tls+acl"])
def test_closed_loop_through_a_router(eyehand_cmd, workdir, free_port, secure):
    if secure:
        text = loop_stack(free_port, "tls", "router-acl", "client-tls", "controller-tls")
    else:
        text = loop_stack(free_port, "tcp", "router", "client", "client")
    stack = workdir / f"loop-{'tls' if secure else 'tcp'}.yaml"
    stack.write_text(text)
    out = subprocess.run([*eyehand_cmd, "up", str(stack), "--exit-with", "controller"], cwd=workdir,
                         capture_output=True, text=True, timeout=120)
    log = out.stdout + out.stderr
    assert out.returncode == 0, log
    assert "robot arm6 appeared" in log and "servo done" in log, log
    done = re.search(r"servo done: (\{.*\})$", log, re.M)  # the controller logs its summary as JSON
    moves = done and ServoSummary.model_validate_json(done.group(1)).moves
    assert moves and moves > 0, log  # it moved the robot: commands got through the router
    assert "controller finished: the stack exits with its code 0" in log
    assert "robot-sim stopped (ok)" in log and "router stopped (ok)" in log
