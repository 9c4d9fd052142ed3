"""``sim.pin_threads`` (flexjoint/io/affinity.py): the control thread on its CPU, its
helpers on the others while the loop runs, everything restored after; the numbers unchanged."""

from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from flexjoint.io.affinity import pinned_threads, plan

linux_2cpu = pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="needs Linux and two usable CPUs",
)


def test_the_plan_keeps_the_control_thread_where_it_is():
    assert plan({0, 1}, 1) == (1, {0})
    assert plan({0, 1, 2, 3}, 0) == (0, {1, 2, 3})
    assert plan({2, 5}, None) == (5, {2})  # unknown: the highest usable
    assert plan({2, 5}, 7) == (5, {2})  # (a CPU outside the usable set is not taken)
    assert plan({3}, 3) is None  # one CPU: nothing to split


@linux_2cpu
def test_threads_and_children_pinned_apart_and_restored():
    """Inside: this thread on one CPU, a pool's thread and a child process on the others;
    after: each back on the CPUs it had."""
    before = os.sched_getaffinity(0)
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        with ThreadPoolExecutor(1) as pool:
            pool.submit(int).result()  # (its thread running)
            worker_before = pool.submit(os.sched_getaffinity, 0).result()
            with pinned_threads() as cpu:
                assert cpu in before
                assert os.sched_getaffinity(0) == {cpu}
                assert pool.submit(os.sched_getaffinity, 0).result() == before - {cpu}
                assert os.sched_getaffinity(child.pid) == before - {cpu}
            assert os.sched_getaffinity(0) == before
            assert pool.submit(os.sched_getaffinity, 0).result() == worker_before
            assert os.sched_getaffinity(child.pid) == before
    finally:
        child.kill()
        child.wait()


@linux_2cpu
def test_helpers_that_start_inside_go_to_the_other_cpus():
    """A pool started (io/pool.py) and a child forked (io/child.py) while the pinning is on
    run on the helpers' CPUs, not on the control thread's, which they would inherit; outside
    a pinning as_helper changes nothing."""
    from flexjoint.io.child import fork_child
    from flexjoint.io.pool import started_pool

    before = os.sched_getaffinity(0)
    with started_pool("outside") as pool:
        assert pool.submit(os.sched_getaffinity, 0).result() == before
    with pinned_threads() as cpu:
        with started_pool("inside") as pool:
            assert pool.submit(os.sched_getaffinity, 0).result() == before - {cpu}
        proc, conn = fork_child(_report_affinity, (), "t-affinity")
        try:
            assert conn.recv() == before - {cpu}
        finally:
            proc.join(timeout=10)
    assert os.sched_getaffinity(0) == before


def _report_affinity(conn) -> None:  # (a forked child's target)
    conn.send(os.sched_getaffinity(0))
    conn.close()


@linux_2cpu
def test_restored_after_an_exception():
    before = os.sched_getaffinity(0)
    with pytest.raises(RuntimeError), pinned_threads():
        raise RuntimeError("a failed loop")
    assert os.sched_getaffinity(0) == before


def test_one_cpu_pins_nothing(monkeypatch):
    """With one usable CPU the block runs unpinned and yields -1."""
    if not hasattr(os, "sched_setaffinity"):
        pytest.skip("no sched_setaffinity")
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})
    calls = []
    monkeypatch.setattr(os, "sched_setaffinity", lambda *a: calls.append(a))
    with pinned_threads() as cpu:
        assert cpu == -1
    assert calls == []


def test_a_pinned_loop_keeps_the_numbers(configs_dir):
    """A background refresh on a worker thread, paced, with the threads pinned apart: the
    same closed loop bit for bit as unpinned; the control thread's CPU in the metrics (only
    when asked for: unset, the field is not in the resolved config, whose digest is kept)."""
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    bg = ["sim.duration=0.05", "mpc.split_phases=true", "mpc.prepare_every_step=true",
          "mpc.background_refresh=3", "sim.realtime=true", "sim.realtime_wait=spin"]  # fmt: skip
    before = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    a = run(load(base, bg))
    b = run(load(base, [*bg, "sim.pin_threads=true"]))
    np.testing.assert_array_equal(a.trajectory.q, b.trajectory.q)
    np.testing.assert_array_equal(a.trajectory.tau, b.trajectory.tau)
    assert "control_cpu" not in a.metrics
    if before is not None and len(before) >= 2:
        assert b.metrics["control_cpu"] in before
        assert os.sched_getaffinity(0) == before  # (restored)
    else:
        assert b.metrics["control_cpu"] == -1
    assert "pin_threads" not in load(base).text
    assert "pin_threads: true" in b.provenance["config"]
