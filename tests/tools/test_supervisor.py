"""Restart decisions of the supervisor, driven by a fake clock (no processes, no sleeping)."""

import pytest
from pydantic import ValidationError

from tools.supervisor import RestartPolicy, State, Supervisor, SupervisorError, describe_exit


class FakeClock:
    def __init__(self, t: float = 1000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


def make(clock, **policy):
    return Supervisor({"a": RestartPolicy(**policy), "b": RestartPolicy()}, clock=clock)


def test_everything_is_due_at_once_in_order():
    clock = FakeClock()
    sup = make(clock)
    assert sup.due() == ["a", "b"]
    sup.started("a")
    assert sup.due() == ["b"]
    assert sup.state("a") is State.RUNNING


def test_backoff_grows_exponentially_up_to_the_cap():
    clock = FakeClock()
    sup = make(clock, initial_backoff=0.5, factor=2, max_backoff=3, max_restarts=100, window=1e4)
    delays = []
    for _ in range(6):
        sup.started("a")
        clock.advance(0.1)
        v = sup.exited("a", 1)
        assert v.state is State.PENDING
        delays.append(round(v.restart_at - clock.t, 6))
        assert sup.due() == ["b"]  # not yet
        clock.advance(v.restart_at - clock.t)
        assert "a" in sup.due()
    assert delays == [0.5, 1.0, 2.0, 3.0, 3.0, 3.0]


def test_a_healthy_run_resets_the_backoff():
    clock = FakeClock()
    sup = make(clock, initial_backoff=1, healthy_after=10, max_restarts=100)
    for _ in range(3):
        sup.started("a")
        v = sup.exited("a", 1)
        clock.advance(v.restart_at - clock.t)
    assert v.restart_at - clock.t == pytest.approx(0) and "4.0 s" in v.message
    sup.started("a")
    clock.advance(11)  # ran long enough to count as healthy
    v = sup.exited("a", 1)
    assert v.restart_at - clock.t == pytest.approx(1.0)


def test_a_service_that_keeps_dying_is_given_up_with_a_clear_message():
    clock = FakeClock()
    sup = make(clock, initial_backoff=0.1, max_restarts=3, window=60)
    verdicts = []
    while sup.state("a") is not State.FAILED:
        sup.started("a")
        clock.advance(0.2)
        verdicts.append(sup.exited("a", 2))
        if verdicts[-1].restart_at is not None:
            clock.advance(verdicts[-1].restart_at - clock.t)
    assert len(verdicts) == 4  # 3 restarts tolerated, the 4th exit gives up
    last = verdicts[-1]
    assert last.state is State.FAILED and last.restart_at is None
    assert "a keeps dying" in last.message and "4 times within 60 s" in last.message
    assert "exit code 2" in last.message and "4 starts" in last.message
    assert sup.failed() == ["a"]
    assert sup.due() == ["b"] and sup.active()  # b is untouched


def test_exits_outside_the_window_are_forgotten():
    clock = FakeClock()
    sup = make(clock, initial_backoff=0.1, max_restarts=2, window=10, healthy_after=1000)
    for _ in range(10):  # one crash every 6 s: never more than 2 inside 10 s
        sup.started("a")
        clock.advance(6)
        v = sup.exited("a", 1)
        assert v.state is State.PENDING
        clock.advance(v.restart_at - clock.t)


def test_clean_exit_is_done_under_on_failure_but_restarted_under_always():
    clock = FakeClock()
    sup = Supervisor({"once": RestartPolicy(), "loop": RestartPolicy(restart="always"), "never": RestartPolicy(restart="never")},
                     clock=clock)
    for name in ("once", "loop", "never"):
        sup.started(name)
    assert sup.exited("once", 0).state is State.DONE
    assert sup.exited("loop", 0).state is State.PENDING
    v = sup.exited("never", 3)
    assert v.state is State.DONE and "restart: never" in v.message
    sup.stopped("loop")
    assert not sup.active()


def test_misuse_and_bad_policies_are_named():
    sup = make(FakeClock())
    with pytest.raises(SupervisorError, match="unknown service 'zz'"):
        sup.started("zz")
    with pytest.raises(SupervisorError, match="exited while pending"):
        sup.exited("a", 1)
    with pytest.raises(ValidationError, match="max_backoff 1.0 is below initial_backoff 5.0"):
        RestartPolicy(initial_backoff=5, max_backoff=1)
    with pytest.raises(ValidationError, match="restart"):
        RestartPolicy(restart="sometimes")


def test_exit_descriptions():
    assert describe_exit(3) == "exit code 3"
    assert describe_exit(-9) == "killed by signal 9 (SIGKILL)"
