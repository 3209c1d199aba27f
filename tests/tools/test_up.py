"""`eyehand up`: stack files, per-host plans, and real child processes supervised and stopped."""

import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tools.stack import STACK_DIR, StackError, display, load_stack, parse_sets, plan, stack_path

ROOT = Path(__file__).resolve().parents[2]


def write_stack(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "stack.yaml"
    path.write_text(textwrap.dedent(text))
    return path


@pytest.mark.parametrize("name", sorted(p.stem for p in STACK_DIR.glob("*.yaml")))
def test_shipped_stacks_load_and_name_known_services(name):
    from tools.run import SERVICES

    stack = load_stack(stack_path(name))
    for p in plan(stack, "all"):
        assert p.argv[:4] == [sys.executable, "-m", "tools.cli", "run"]
        assert p.argv[4] in SERVICES, p.argv
        assert "${" not in " ".join(p.argv)


def test_split_stack_assigns_hosts_and_fills_variables():
    stack = load_stack(stack_path("split"))
    assert stack.hosts() == ["router", "gpu", "arm"]
    arm = plan(stack, "arm", parse_sets(["router=10.0.0.5"]))
    assert [p.name for p in arm] == ["robot-sim", "camera", "controller"]
    assert all("tcp/10.0.0.5:7447" in p.argv for p in arm)
    assert display(arm[0].argv).startswith("eyehand run robot-sim --robot arm6")
    (gpu,) = plan(stack, "gpu", {"model": "m.safetensors"})
    assert gpu.argv[5:7] == ["--model", "m.safetensors"]
    with pytest.raises(StackError, match="spans hosts router, gpu, arm: pick one with --host"):
        plan(stack, None)
    with pytest.raises(StackError, match="host 'toaster' has no services"):
        plan(stack, "toaster")
    with pytest.raises(StackError, match="--set bogus: not a variable"):
        plan(stack, "arm", {"bogus": "1"})
    with pytest.raises(StackError, match="expected NAME=VALUE"):
        parse_sets(["router"])


def test_bad_stack_files_say_what_is_wrong(tmp_path):
    both = write_stack(tmp_path, """
        name: x
        services:
          - {name: a, run: [router], command: [true]}
    """)
    with pytest.raises(StackError, match="exactly one of `run`"):
        load_stack(both)
    dup = write_stack(tmp_path, """
        name: x
        services:
          - {name: a, run: [router]}
          - {name: a, run: [router]}
    """)
    with pytest.raises(StackError, match="a repeated"):
        load_stack(dup)
    var = write_stack(tmp_path, """
        name: x
        vars: {port: 1}
        services:
          - {name: a, run: [router, --listen, "tcp/${host}:${port}"]}
    """)
    with pytest.raises(StackError, match=r"unknown variable \$\{host\} \(stack vars: port"):
        plan(load_stack(var), None)
    bad_policy = write_stack(tmp_path, """
        name: x
        services:
          - {name: a, run: [router], supervise: {max_restarts: -1}}
    """)
    with pytest.raises(StackError, match="max_restarts"):
        plan(load_stack(bad_policy), None)
    with pytest.raises(StackError, match="stack 'nope' not found.*local"):
        stack_path("nope")


def up(eyehand_cmd, stack: Path, *extra):
    return subprocess.Popen([*eyehand_cmd, "up", str(stack), *extra], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=ROOT)


def wait_line(proc, pred, timeout=30.0) -> list[str]:
    """Lines read until one satisfies `pred` (the process keeps running)."""
    lines, end = [], time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line.rstrip("\n"))
        if pred(lines[-1]):
            return lines
    raise AssertionError("expected line never came:\n" + "\n".join(lines))


def test_up_restarts_a_crashing_service_gives_up_and_stops_the_rest(eyehand_cmd, tmp_path, free_port):
    stack = write_stack(tmp_path, f"""
        name: crashy
        supervise: {{initial_backoff: 0.1, max_restarts: 2, window: 60}}
        stop_grace: 5
        services:
          - name: router
            run: [router, --listen, "tcp/127.0.0.1:{free_port}"]
          - name: crasher
            run: [robot-sim, --no-such-flag]
    """)
    proc = up(eyehand_cmd, stack)
    try:
        lines = wait_line(proc, lambda ln: "gave up" in ln or "keeps dying" in ln)
        text = "\n".join(lines)
        assert "[up]" in text and "starting crasher (start 3)" in text
        assert "crasher exited (exit code 2)" in text and "restarting in 0.1 s" in text and "restarting in 0.2 s" in text
        assert "crasher keeps dying: it exited 3 times within 60 s (last: exit code 2" in text
        assert any(ln.startswith("[crasher]") and "unrecognized arguments: --no-such-flag" in ln for ln in lines)
        # the router is untouched by its neighbour's troubles
        rest = wait_line(proc, lambda ln: "router up" in ln) if "router up" not in text else []
        assert any(ln.startswith("[router]") for ln in lines + rest)
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
        assert "stopping router (SIGTERM" in out and "router stopped" in out and "gave up on crasher" in out
        assert proc.returncode == 1
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_up_kills_a_child_that_ignores_the_stop_signal_and_exits_clean_when_all_finish(eyehand_cmd, tmp_path):
    ignore = "import signal,time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('deaf', flush=True); time.sleep(60)"
    stack = write_stack(tmp_path, f"""
        name: deaf
        stop_grace: 1
        services:
          - name: deaf
            command: [{sys.executable}, -c, "{ignore}"]
          - name: once
            command: [{sys.executable}, -c, "print('hello')"]
    """)
    proc = up(eyehand_cmd, stack)
    try:
        lines = wait_line(proc, lambda ln: ln.startswith("[deaf]") and "deaf" in ln.split("]", 1)[1])
        lines += wait_line(proc, lambda ln: "once exited (exit code 0)" in ln)
        assert any(ln.startswith("[once]") and ln.endswith("hello") for ln in lines)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)  # as Ctrl-C
        out, _ = proc.communicate(timeout=20)
        assert "killing deaf: still running after 1 s" in out and "deaf stopped (exit code -9)" in out
        assert time.monotonic() - t0 < 5
        assert proc.returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()

    done = write_stack(tmp_path, f"""
        name: done
        services:
          - {{name: one, command: [{sys.executable}, -c, "print(1)"]}}
          - {{name: two, command: [{sys.executable}, -c, "print(2)"]}}
    """)
    out = subprocess.run([*eyehand_cmd, "up", str(done)], capture_output=True, text=True, timeout=30, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "one exited (exit code 0)" in out.stdout and "two exited (exit code 0)" in out.stdout


def test_up_list_and_usage_errors(eyehand_cmd):
    out = subprocess.run([*eyehand_cmd, "up", "split", "--host", "arm", "--set", "router=10.1.2.3", "--list"],
                         capture_output=True, text=True, timeout=30, cwd=ROOT)
    assert out.returncode == 0
    assert "eyehand run controller --robot arm6" in out.stdout and "tcp/10.1.2.3:7447" in out.stdout
    out = subprocess.run([*eyehand_cmd, "up", "split"], capture_output=True, text=True, timeout=30, cwd=ROOT)
    assert out.returncode == 2 and "pick one with --host" in out.stderr


def test_exit_with_stops_the_rest_and_passes_the_exit_code_on(eyehand_cmd, tmp_path):
    stack = write_stack(tmp_path, f"""
        name: job
        services:
          - {{name: server, command: [{sys.executable}, -c, "import time; time.sleep(60)"]}}
          - name: job
            command: [{sys.executable}, -c, "import time, sys; time.sleep(0.5); sys.exit(3)"]
            supervise: {{restart: never}}
    """)
    t0 = time.monotonic()
    out = subprocess.run([*eyehand_cmd, "up", str(stack), "--exit-with", "job"], capture_output=True, text=True,
                         timeout=30, cwd=ROOT)
    assert out.returncode == 3, out.stdout + out.stderr
    assert "job finished: the stack exits with its code 3" in out.stdout and "server stopped (ok)" in out.stdout
    assert time.monotonic() - t0 < 10
    bad = subprocess.run([*eyehand_cmd, "up", str(stack), "--exit-with", "nobody"], capture_output=True, text=True,
                         timeout=30, cwd=ROOT)
    assert bad.returncode == 2 and "--exit-with 'nobody' is not started here" in bad.stderr
