"""eyehand's own CLI as child processes, with logs, and their clean stop: the one place that does it.

The trial runner starts a row's services with it (`eyehand run <service> --port P --rig R`), the
artifact cache its one-shot `eyehand demos generate` and `eyehand train`, and the process tests
their services; the evaluation's services and trainings fork from one server that imported torch,
MuJoCo and Zenoh once. A stop sends SIGTERM to every child first and then waits for each (10 s,
then SIGKILL), so a stack of services shuts down in parallel.
"""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


KEEP_FREED_MEMORY = {"MALLOC_MMAP_THRESHOLD_": str(32 << 20), "MALLOC_TRIM_THRESHOLD_": str(1 << 30),
                     "MALLOC_TOP_PAD_": str(256 << 20)}
"""glibc malloc settings: blocks up to 32 MB come from the heap, and freed memory stays there (up to 1 GB)."""


def keep_freed_memory() -> None:
    """Have the children started from now on keep the memory they free (KEEP_FREED_MEMORY; values set
    already win). glibc hands a freed block of a few megabytes back to the kernel at once, and a
    training step (like a service's per-frame tensors) allocates such blocks every time, so every
    step faulted fresh zeroed pages in again: system time a large share of a training process's
    CPU. The numbers are the same; glibc reads the settings when a process starts."""
    for name, value in KEEP_FREED_MEMORY.items():
        os.environ.setdefault(name, value)


def child_env(**extra: str) -> dict[str, str]:
    """This process's environment for a child: headless MuJoCo (EGL unless set) plus `extra`."""
    return {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), **extra}


def cli_argv(*args: str) -> list[str]:
    """`eyehand ARGS` with this interpreter (no installed entry point needed)."""
    return [sys.executable, "-m", "tools.cli", *args]


def run_cli(args: list[str], log: Path, timeout_s: float, **env: str) -> int:
    """Run `eyehand ARGS` to its end, output in `log`; its exit code (subprocess.TimeoutExpired past `timeout_s`)."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as f:
        return subprocess.run(cli_argv(*args), stdout=f, stderr=subprocess.STDOUT, cwd=ROOT, env=child_env(**env),
                              timeout=timeout_s).returncode


FORK_PRELOAD = ("tools.cli", "tools.train.cli", "tools.train.trainer", "tools.train.curves", "torch._dynamo",
                "tools.run", "services.reward.node", "services.camera.node", "services.robot_sim.node",
                "services.controller.node", "services.scene.render", "zenoh")
"""What `eyehand train` and the services import (torch, the trainer, matplotlib, torch._dynamo, which
the optimizer's first step imports, MuJoCo, Zenoh): seconds of CPU for every process that imports
them itself. None of them starts a thread or opens a context (EGL and Zenoh start on first use)."""

_fork_lock = threading.Lock()


def _forks():
    """multiprocessing's fork server, started once with FORK_PRELOAD imported (MuJoCo headless, as child_env has it)."""
    ctx = multiprocessing.get_context("forkserver")
    with _fork_lock:
        os.environ.setdefault("MUJOCO_GL", "egl")  # mujoco picks its OpenGL when it is imported
        ctx.set_forkserver_preload(list(FORK_PRELOAD))  # a no-op once the server runs
    return ctx


def _cli_child(args: list[str], log: str, env: dict[str, str]) -> None:
    """A forked child's `eyehand ARGS`, its output in `log`, exiting with the command's code."""
    fd = os.open(log, os.O_WRONLY | os.O_APPEND)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    os.chdir(ROOT)
    os.environ.clear()
    os.environ.update(env)
    if env.get("OMP_NUM_THREADS", "").isdigit():  # torch read the variable when the server imported it
        import torch

        torch.set_num_threads(int(env["OMP_NUM_THREADS"]))
    from tools.cli import main

    sys.exit(main(args))


class _Forked:
    """A fork server's child running `eyehand ARGS`, handled as Processes handles a subprocess.Popen
    (poll, terminate, kill, wait). `log` is made empty before the child starts, so that it is there
    (as a Popen child's) as soon as the child is."""

    def __init__(self, args: list[str], log: Path, env: dict[str, str]):
        log.write_text("")
        self.args = list(args)
        self.child = _forks().Process(target=_cli_child, args=(self.args, str(log), env))
        self.child.start()
        self.pid = self.child.pid

    def poll(self) -> int | None:
        return self.child.exitcode

    def terminate(self) -> None:
        self.child.terminate()

    def kill(self) -> None:
        self.child.kill()

    def wait(self, timeout: float | None = None) -> int:
        self.child.join(timeout)
        if self.child.exitcode is None:
            raise subprocess.TimeoutExpired(cli_argv(*self.args), timeout)
        return self.child.exitcode


def run_cli_forked(args: list[str], log: Path, timeout_s: float, **env: str) -> int:
    """run_cli, in a child forked from a server that imported FORK_PRELOAD once: a process of its own
    as before (its crash, memory and exit code its own), without paying the imports every time.
    glibc's MALLOC_* settings and LP_NUM_THREADS are those the server started with (the first call's)."""
    log.parent.mkdir(parents=True, exist_ok=True)
    child = _Forked(args, log, child_env(**env))
    try:
        return child.wait(timeout_s)
    except subprocess.TimeoutExpired:
        child.kill()
        child.wait()
        raise


class Processes:
    """Named `eyehand` child processes on one bus (`--port`, `--rig` added when given), logs `log_dir/<name>.log`.

    forked: children of the fork server (run_cli_forked), which start without importing torch, MuJoCo
    and Zenoh each time (the evaluation starts five services for each of its rows)."""

    def __init__(self, log_dir: Path, port: int | None = None, rig: str | None = None, forked: bool = False,
                 **env: str):
        self.log_dir, self.port, self.rig, self.env, self.forked = Path(log_dir), port, rig, env, forked
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen | _Forked] = {}

    def start(self, name: str, *args: str) -> subprocess.Popen | _Forked:
        bus = [*(["--port", str(self.port)] if self.port else []), *(["--rig", self.rig] if self.rig else [])]
        log = self.log_dir / f"{name}.log"
        if self.forked:
            proc = _Forked([*args, *bus], log, child_env(**self.env))
        else:
            with open(log, "w") as out:
                proc = subprocess.Popen(cli_argv(*args, *bus), stdout=out, stderr=subprocess.STDOUT, cwd=ROOT,
                                        env=child_env(**self.env))
        self.procs[name] = proc
        return proc

    def dead(self) -> list[str]:
        """The children that have exited."""
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(errors="replace")

    def tail(self, name: str, lines: int = 12) -> str:
        path = self.log_dir / f"{name}.log"
        return "".join(path.read_text(errors="replace").splitlines(keepends=True)[-lines:]) if path.exists() else ""

    def kill(self, name: str) -> None:
        """SIGKILL one child (a crash, as tests stage it)."""
        proc = self.procs.pop(name)
        proc.kill()
        proc.wait(10)

    def stop(self, *names: str) -> None:
        """SIGTERM these children (all when none are named), then wait: 10 s each before SIGKILL."""
        procs = [self.procs.pop(n) for n in (names or list(self.procs)) if n in self.procs]
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)

    stop_all = stop
