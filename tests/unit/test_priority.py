"""``sim.realtime_priority`` (flexjoint/io/priority.py): the control thread at SCHED_FIFO for
the loop's steps, its helpers at the normal policy, restored after; refused (no privilege,
not Linux) the run goes on and says why. What it does for the timings is measured by
`flexjoint bench` (the recommended rows' "..., FIFO" twins), not asserted here."""

import os
import threading

import numpy as np
import pytest

from flexjoint.io import priority as prio

linux = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux only")


def test_the_throttling_note_reads_the_kernels_files(tmp_path):
    """On where sched_rt_runtime_us is under its period (a real-time thread stopped for the
    rest of each period); off at -1 (no throttling) or runtime = period; "" unreadable."""
    rt, per = tmp_path / "rt", tmp_path / "per"
    per.write_text("1000000\n")
    rt.write_text("950000\n")
    note = prio.throttle_note(rt, per)
    assert "sched_rt_runtime_us 950000 of 1000000" in note and "95%" in note
    for off in ("-1\n", "1000000\n"):
        rt.write_text(off)
        assert prio.throttle_note(rt, per) == ""
    assert prio.throttle_note(tmp_path / "absent", per) == ""


def test_no_priority_asked_changes_nothing(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: calls.append(a), raising=False)
    assert prio.resolved_priority(None) == (None, "")
    with prio.fifo(None) as applied:
        assert applied is False
    assert calls == []


@linux
def test_a_refused_priority_runs_at_the_normal_policy_and_says_why(monkeypatch):
    """Without the privilege (EPERM) :func:`resolved_priority` gives None and the reason
    (what would permit it), and :func:`fifo` yields False: the thread's policy as it was."""
    before = prio.thread_policy()

    def refuse(pid, policy, param):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    got, note = prio.resolved_priority(50)
    assert got is None
    assert "not permitted" in note and "CAP_SYS_NICE" in note and "ulimit -r" in note
    with prio.fifo(50) as applied:
        assert applied is False
    assert prio.thread_policy() == before


@linux
def test_fifo_is_the_calling_threads_for_the_block_and_not_its_helpers():
    """Where this machine permits it: inside the block the calling thread is at SCHED_FIFO
    with the priority, a thread started inside at the normal policy (SCHED_RESET_ON_FORK),
    another thread's policy untouched, and the calling thread's restored after; where it
    does not (CI as a user), the block changes nothing and the note says why."""
    before = prio.thread_policy()
    got, note = prio.resolved_priority(50)
    assert prio.thread_policy() == before  # (the probe restored it at once)
    seen: dict[str, tuple[int, int]] = {}
    ready, done = threading.Event(), threading.Event()

    def other() -> None:  # started before the block: left as it was
        ready.set()
        done.wait(10)
        seen["other"] = prio.thread_policy()

    t0 = threading.Thread(target=other)
    t0.start()
    ready.wait(10)
    with prio.fifo(50) as applied:
        assert applied is (got is not None)
        seen["inside"] = prio.thread_policy()
        t1 = threading.Thread(target=lambda: seen.update(started=prio.thread_policy()))
        t1.start()
        t1.join()
        done.set()
        t0.join()
    assert prio.thread_policy() == before
    if got is None:  # (refused: nothing changed; what FIFO does is not checked here)
        assert "normal policy" in note and seen["inside"] == before
        pytest.skip(f"SCHED_FIFO refused on this machine: {note}")
    assert seen["inside"] == (os.SCHED_FIFO, 50)
    assert seen["started"][0] == os.SCHED_OTHER  # (reset on fork: a helper is no FIFO)
    assert seen["other"] == before


@linux
def test_the_helpers_go_one_below_the_control_thread_for_the_block():
    """:func:`helpers_fifo`: every other thread of the process (a helper waiting for work)
    at SCHED_FIFO one below the control thread's priority for the block, as it was after;
    refused (CI as a user), none raised and the helper as it was."""
    ready, done = threading.Event(), threading.Event()
    tid: dict[str, int] = {}

    def helper() -> None:
        tid["t"] = threading.get_native_id()
        ready.set()
        done.wait(10)

    t = threading.Thread(target=helper)
    t.start()
    ready.wait(10)
    try:
        before = prio.thread_policy(tid["t"])
        allowed, _ = prio.resolved_priority(50)
        with prio.helpers_fifo(50) as n:
            inside = prio.thread_policy(tid["t"])
            assert prio.thread_policy() != (os.SCHED_FIFO, 49)  # (not the calling thread)
        after = prio.thread_policy(tid["t"])
    finally:
        done.set()
        t.join()
    assert after == before
    if allowed is None:
        assert n == 0 and inside == before
        pytest.skip("SCHED_FIFO refused on this machine")
    assert n >= 1 and inside == (os.SCHED_FIFO, prio.helper_priority(50)) == (os.SCHED_FIFO, 49)
    assert prio.helper_priority(1) == 1
    with prio.helpers_fifo(None) as none:
        assert none == 0


@linux
def test_the_helpers_restore_is_careful(monkeypatch):
    """Scripted threads: one already at a real-time policy is not raised; after the block
    only those still at the helpers' priority are restored (one another hand changed
    meanwhile is left); a refused restore does not stop the others, and is raised after
    them; a priority of 1 leaves no room below: nothing raised."""
    from flexjoint.io import affinity

    me = threading.get_native_id()
    state = {me: (os.SCHED_FIFO, 50), 11: (os.SCHED_OTHER, 0), 12: (os.SCHED_FIFO, 70),
             13: (os.SCHED_OTHER, 0), 14: (os.SCHED_OTHER, 0)}  # fmt: skip
    refuse = {13}  # (its restore refused)

    def get(tid):
        return state[tid or me][0]

    def param(tid):
        return os.sched_param(state[tid or me][1])

    def set_(tid, policy, p):
        if tid in refuse and policy & ~os.SCHED_RESET_ON_FORK == os.SCHED_OTHER:
            raise PermissionError(1, "Operation not permitted")
        state[tid or me] = (policy & ~os.SCHED_RESET_ON_FORK, p.sched_priority)

    monkeypatch.setattr(os, "sched_getscheduler", get)
    monkeypatch.setattr(os, "sched_getparam", param)
    monkeypatch.setattr(os, "sched_setscheduler", set_)
    monkeypatch.setattr(affinity, "_threads", lambda pid: [me, 11, 12, 13, 14])
    monkeypatch.setattr(affinity, "_children", lambda: [])
    with pytest.raises(PermissionError):
        with prio.helpers_fifo(50) as n:
            assert n == 3  # (11, 13, 14: not 12, at FIFO 70 already, nor the caller)
            assert state[11] == state[13] == state[14] == (os.SCHED_FIFO, 49)
            assert state[12] == (os.SCHED_FIFO, 70)
            state[14] = (os.SCHED_FIFO, 20)  # (changed meanwhile by another hand)
    assert state[11] == (os.SCHED_OTHER, 0)  # (restored, although 13's restore failed)
    assert state[13] == (os.SCHED_FIFO, 49) and state[14] == (os.SCHED_FIFO, 20)
    assert state[12] == (os.SCHED_FIFO, 70) and state[me] == (os.SCHED_FIFO, 50)
    with prio.helpers_fifo(1) as n:
        assert n == 0 and state[11] == (os.SCHED_OTHER, 0)


class _Kernel:
    """Linux's rule for a thread without CAP_SYS_NICE (SCHED_FIFO allowed by an rtprio
    limit): SCHED_RESET_ON_FORK, once set, may not be cleared (EPERM); ``stubborn``: the
    restore refused whatever it asks."""

    def __init__(self, stubborn: bool = False):
        self.policy, self.prio, self.stubborn = os.SCHED_OTHER, 0, stubborn

    def get(self, pid):
        return self.policy

    def param(self, pid):
        return os.sched_param(self.prio)

    def set(self, pid, policy, param):
        reset = os.SCHED_RESET_ON_FORK
        if (self.policy & reset and not policy & reset) or (self.stubborn and self.prio):
            raise PermissionError(1, "Operation not permitted")
        self.policy, self.prio = policy, param.sched_priority


@linux
def test_the_policy_comes_back_where_the_reset_bit_cannot_be_cleared(monkeypatch):
    """An unprivileged thread may not clear SCHED_RESET_ON_FORK: the restore then keeps the
    bit with the old policy (the normal policy, priority 0), for the probe of
    :func:`resolved_priority` and after :func:`fifo`; where even that is refused the error is
    raised, not hidden (a thread left at SCHED_FIFO would run every later loop so)."""
    k = _Kernel()
    monkeypatch.setattr(os, "sched_getscheduler", k.get)
    monkeypatch.setattr(os, "sched_getparam", k.param)
    monkeypatch.setattr(os, "sched_setscheduler", k.set)
    assert prio.resolved_priority(50)[0] == 50
    assert prio.thread_policy() == (os.SCHED_OTHER, 0)
    with prio.fifo(50) as applied:
        assert applied and prio.thread_policy() == (os.SCHED_FIFO, 50)
    assert prio.thread_policy() == (os.SCHED_OTHER, 0)
    stubborn = _Kernel(stubborn=True)
    monkeypatch.setattr(os, "sched_getscheduler", stubborn.get)
    monkeypatch.setattr(os, "sched_getparam", stubborn.param)
    monkeypatch.setattr(os, "sched_setscheduler", stubborn.set)
    with pytest.raises(PermissionError), prio.fifo(50):
        pass


def test_a_refused_priority_is_said_on_the_bench_row(configs_dir, monkeypatch):
    """A bench row of a config that asks for SCHED_FIFO where it is refused: the run goes on,
    its row carries the reason and its line says it."""
    from flexjoint.config import load
    from flexjoint.experiments import simulate
    from flexjoint.experiments.bench_rows import fast_row

    why = "SCHED_FIFO not permitted (scripted): ran at the normal policy"
    monkeypatch.setattr(simulate, "resolved_priority", lambda p: (None, why))
    base = configs_dir / "experiments" / "case1_nominal.yaml"
    lines: list[str] = []
    row = fast_row(
        load(base, ["sim.duration=0.03", "sim.realtime_priority=50"]), "a row", lines.append
    )
    assert row["realtime_priority_note"] == why and f"({why})" in lines[-1]


def test_a_loop_at_fifo_keeps_the_numbers(configs_dir, monkeypatch):
    """The same closed loop bit for bit with the control thread at SCHED_FIFO (paced, a
    background refresh on a worker thread); the priority its steps ran at in the metrics
    (0 where refused, with the reason in the provenance); only when asked for: unset, the
    field is not in the resolved config, whose digest is kept."""
    from flexjoint.config import load
    from flexjoint.experiments import loop
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    sets = ["sim.duration=0.05", "mpc.split_phases=true", "mpc.prepare_every_step=true",
            "mpc.background_refresh=3", "sim.realtime=true", "sim.realtime_wait=spin"]  # fmt: skip
    steps = loop._steps
    policies: list[tuple[int, int]] = []  # the control thread's, as its steps start

    def spy(*a, **k):
        if hasattr(os, "sched_getscheduler"):
            policies.append(prio.thread_policy())
        return steps(*a, **k)

    monkeypatch.setattr(loop, "_steps", spy)
    a = run(load(base, sets))
    b = run(load(base, [*sets, "sim.realtime_priority=50"]))
    np.testing.assert_array_equal(a.trajectory.q, b.trajectory.q)
    np.testing.assert_array_equal(a.trajectory.tau, b.trajectory.tau)
    assert "realtime_priority" not in a.metrics and "realtime_priority" not in load(base).text
    assert "realtime_priority: 50" in b.provenance["config"]
    allowed, _ = prio.resolved_priority(50)
    if allowed is None:
        assert b.metrics["realtime_priority"] == 0
        assert "normal policy" in b.provenance["realtime_priority_note"]
    else:
        assert b.metrics["realtime_priority"] == 50
        assert b.metrics["realtime_helpers"] >= 1  # (the background worker, one below)
        assert policies[1] == (os.SCHED_FIFO, 50) and policies[0] != policies[1]
    if policies:
        assert prio.thread_policy() == policies[0]  # (restored after the run)
