"""The machine's speed around the bench's rows (stop 30): a fixed piece of work timed before
and after each row, the rows run in a slow spell of the machine named, and over the runs of
``--repeat K`` the steps over Ts split into those at full speed and those in slow spells."""

from __future__ import annotations

import numpy as np
import pytest

from flexjoint.experiments import deadlines, machine_gaps
from flexjoint.experiments.target_runs import print_targets_over_runs, targets_over_runs
from flexjoint.experiments.targets import RECOMMENDED, targets_check

REC = "exact RTI, every step prepared, compiled condensing"  # a recommended row's label


def test_machine_speed_is_the_least_of_its_tries_in_ms(monkeypatch):
    """On a scripted clock [s]: three tries of 6.0, 3.4 and 5.0 ms give 3.4 ms (a gap inside
    one try does not count); on the real clock a positive, finite time."""
    clock = iter([0.0, 0.006, 1.0, 1.0034, 2.0, 2.005])
    with monkeypatch.context() as m:
        m.setattr(machine_gaps.time, "perf_counter", lambda: next(clock))
        assert deadlines.machine_speed(3) == pytest.approx(3.4)
    ms = deadlines.machine_speed(1)
    assert 0 < ms < 1e4


def test_a_row_over_the_slow_spell_factor_of_the_fastest_is_slow():
    """slow_spell: the slower of a row's two times over SLOW_SPELL x the fastest."""
    f = deadlines.SLOW_SPELL
    assert not deadlines.slow_spell([3.0, 3.0 * f], 3.0)  # (at the factor: not over it)
    assert deadlines.slow_spell([3.0, 3.0 * f + 0.01], 3.0)
    assert not deadlines.slow_spell(None, 3.0) and not deadlines.slow_spell([], 3.0)


def _summary(rows, base=(3.4, 3.5)):
    return {"machine_ms": list(base), "fast_deadline_misses": 0, "rows": rows}


def _row(label, misses, machine_ms):
    return {"label": label, "p50_ms": 0.05, "p99_ms": 0.1, "max_ms": 0.2,
            "deadline_misses": misses, "over_steps": list(range(misses)),
            "machine_ms": list(machine_ms)}  # fmt: skip


def test_the_bench_names_the_rows_run_in_a_slow_spell():
    """The baseline's times count (the fastest, 3.4 ms, is its); the row at 6.0 ms after it
    ran in a slow spell, the one at 3.6 not; the recommended row that missed is counted
    among the slow ones. Rows without times (older summaries): no line."""
    rows = [_row("a comparison", 0, (3.5, 3.6)), _row(REC, 2, (3.4, 6.0))]
    lines: list[str] = []
    s = deadlines.with_deadline_check(_summary(rows), lines.append)
    sp = s["machine_speed"]
    assert sp["fastest_ms"] == pytest.approx(3.4) and sp["slowest_ms"] == pytest.approx(6.0)
    assert sp["rows"] == 3 and sp["slow"] == [REC]
    speed = [x for x in lines if x.startswith("the machine's speed")]
    assert speed == [
        "the machine's speed (a fixed piece of work, before and after each row): 3.40 ms at "
        f"its fastest, median 3.50, slowest 6.00 ms; 1 of 3 rows in a slow spell (over 1.5x "
        f"the fastest): {REC}"
    ]
    assert lines[-1] == (
        "  of the 1 recommended rows with a step over the period, 1 ran in a slow spell"
    )
    lines.clear()
    plain = {"label": REC, "p50_ms": 0.05, "p99_ms": 0.1, "max_ms": 0.2}
    bare = deadlines.with_deadline_check({"rows": [plain]}, lines.append)
    assert "machine_speed" not in bare
    assert not any(x.startswith("the machine's speed") for x in lines)


def test_over_the_runs_the_misses_split_into_full_speed_and_slow_spells():
    """Three runs of the same closed loop (the same work per step), 1000 steps: run 2 ran
    steps 100-299 at twice the speed's cost (a slow spell: its windows' median over 1.5x the
    least of the runs there), with a step over Ts at 150 in it; run 3 a step over at 700 at
    full speed, run 1 none. The tail of 1000 - 999 steps cut to the shortest run (999)."""
    assert REC in RECOMMENDED
    base = 0.3 + 0.05 * np.random.default_rng(0).random(1000)  # [ms] per step
    w1, w2, w3 = base.copy(), base.copy(), base[:999].copy()
    w2[100:300] *= 2.0
    w2[150] = 1.2
    w3[700] = 1.1

    def run(steps):
        s = _summary([_row(REC, len(steps), (3.4, 3.4))])
        s["rows"][0]["over_steps"] = list(steps)
        s["targets"] = targets_check(s)
        return s

    agg = targets_over_runs([run([]), run([151]), run([701])], {REC: [w1, w2, w3]}, 1.0)
    (t,) = agg
    sp = t["spells"]
    assert sp["over"] == [0, 1, 1] and sp["in_slow"] == [0, 1, 0] and sp["window"] == 50
    assert sp["slow_share"] == [0.0, pytest.approx(4 / 20), 0.0]  # (4 of its 20 windows)
    lines: list[str] = []
    print_targets_over_runs(agg, lines.append)
    assert "; of its steps over Ts 1 of 2 in a slow spell of the machine" in lines[1]
    assert lines[2] == (
        "the machine's slow spells (a recommended row's median work over 50 steps over 1.5x "
        "the least of the runs there; 7% of the rows' windows): 1 of the 2 steps over Ts fell "
        "in them, 1 at full speed"
    )
    # without the per-step work (one run, or summaries read back): no split, no line
    (t,) = targets_over_runs([run([]), run([151])])
    assert "spells" not in t
    lines.clear()
    print_targets_over_runs([t], lines.append)
    assert not any("slow spell" in x for x in lines)


def test_over_the_runs_the_steps_over_on_the_cpu_at_full_speed_are_named():
    """Of the recommended row's steps over Ts, those neither off the CPU (the row's
    ``off_cpu_steps``) nor in a slow spell are named, run and step (where the row's own work
    may not fit): three runs, run 2 a step over in a slow spell (151), run 3 one off the CPU
    (401) and one at full speed on the CPU (701)."""
    base = 0.3 + 0.05 * np.random.default_rng(1).random(1000)  # [ms] per step
    w1, w2, w3 = base.copy(), base.copy(), base.copy()
    w2[100:300] *= 2.0
    w2[150] = 1.2
    w3[400], w3[700] = 1.3, 1.1

    def run(steps, off):
        s = _summary([_row(REC, len(steps), (3.4, 3.4))])
        s["rows"][0]["over_steps"], s["rows"][0]["off_cpu_steps"] = list(steps), list(off)
        s["targets"] = targets_check(s)
        return s

    runs = [run([], []), run([151], []), run([401, 701], [401])]
    (t,) = targets_over_runs(runs, {REC: [w1, w2, w3]}, 1.0)
    assert t["spells"]["slow_steps"] == [[], [151], []]
    assert t["unexplained"] == [[3, 701]]
    lines: list[str] = []
    print_targets_over_runs([t], lines.append)
    assert (
        "on the CPU at full speed (information: not in the exit code): 1 of the 3 steps over "
        f"Ts of the recommended rows: {REC} k = 701 (run 3); the other 2 off the CPU "
        "(descheduled, or waiting for the GIL behind a worker), behind a late helper or in a "
        "slow spell of the machine (a machine's gap charged to the thread as CPU time looks "
        "like work: work that does not fit misses at the same step in every run)"
    ) in lines
    # summaries without the off-CPU steps (before stop 39): no such line
    for s in runs:
        del s["rows"][0]["off_cpu_steps"]
        s["targets"] = targets_check(s)
    (t,) = targets_over_runs(runs, {REC: [w1, w2, w3]}, 1.0)
    assert t["unexplained"] is None
    lines.clear()
    print_targets_over_runs([t], lines.append)
    assert not any(x.startswith("on the CPU at full speed") for x in lines)


def test_over_the_runs_the_steps_over_that_waited_are_named():
    """The steps over Ts by the control thread's context switches over the runs: those with
    a voluntary switch (waited: the GIL, a lock) named, run and step, the preempted ones
    counted; without the record in every run (summaries before stop 40): no line."""

    def run(steps, waited, preempted):
        s = _summary([_row(REC, len(steps), (3.4, 3.4))])
        s["rows"][0].update(over_steps=list(steps), waited_steps=list(waited),
                            preempted_steps=list(preempted))  # fmt: skip
        s["targets"] = targets_check(s)
        return s

    runs = [run([], [], []), run([151, 152], [152], []), run([401, 701], [], [401])]
    (t,) = targets_over_runs(runs, None, 1.0)
    assert t["switches"] == {"waited": [[2, 152]], "preempted": [[3, 401]], "waited_n": 1,
                             "preempted_n": 1, "helper": [], "helper_n": 0}  # fmt: skip
    lines: list[str] = []
    print_targets_over_runs([t], lines.append)
    (line,) = [x for x in lines if x.startswith("context switches")]
    assert "of the 4 steps over Ts of the recommended rows, 1 waited" in line
    assert f"{REC} k = 152 (run 2)), 1 preempted" in line and "2 with neither" in line
    # the counts, not the lists (cut at OVER_STEPS_KEPT a run), say how many
    runs[2]["rows"][0].update(deadline_misses=150, waited_misses=120)
    runs[2]["targets"] = targets_check(runs[2])
    (t,) = targets_over_runs(runs, None, 1.0)
    assert t["switches"]["waited_n"] == 121
    lines.clear()
    print_targets_over_runs([t], lines.append)
    (line,) = [x for x in lines if x.startswith("context switches")]
    assert "of the 152 steps over Ts of the recommended rows, 121 waited" in line
    assert "and 120 more), 1 preempted" in line and "30 with neither" in line
    # a step behind a late helper (stop 42): named apart, not among those with neither
    runs[2]["rows"][0].update(helper_steps=[701], helper_misses=1)
    runs[2]["targets"] = targets_check(runs[2])
    (t,) = targets_over_runs(runs, None, 1.0)
    assert t["switches"]["helper"] == [[3, 701]] and t["switches"]["helper_n"] == 1
    lines.clear()
    print_targets_over_runs([t], lines.append)
    (line,) = [x for x in lines if x.startswith("context switches")]
    assert "1 behind a late helper" in line and f"{REC} k = 701 (run 3))" in line
    assert "29 with neither" in line
    del runs[1]["rows"][0]["waited_steps"]
    runs[1]["targets"] = targets_check(runs[1])
    (t,) = targets_over_runs(runs, None, 1.0)
    assert t["switches"] is None
    lines.clear()
    print_targets_over_runs([t], lines.append)
    assert not any(x.startswith("context switches") for x in lines)
