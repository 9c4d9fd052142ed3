"""The machine's speed around the bench's rows (stop 30): a fixed piece of work timed before
and after each row, the rows run in a slow spell of the machine named, and over the runs of
``--repeat K`` the steps over Ts split into those at full speed and those in slow spells."""

from __future__ import annotations

import pytest

from flexjoint.experiments import deadlines
from flexjoint.experiments.targets import (
    RECOMMENDED,
    print_targets_over_runs,
    targets_check,
    targets_over_runs,
)

REC = "exact RTI, every step prepared, compiled condensing"  # a recommended row's label


def test_machine_speed_is_the_least_of_its_tries_in_ms(monkeypatch):
    """On a scripted clock [s]: three tries of 6.0, 3.4 and 5.0 ms give 3.4 ms (a gap inside
    one try does not count); on the real clock a positive, finite time."""
    clock = iter([0.0, 0.006, 1.0, 1.0034, 2.0, 2.005])
    with monkeypatch.context() as m:
        m.setattr(deadlines.time, "perf_counter", lambda: next(clock))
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
    """Two runs: the recommended row at full speed with no step over, then in a slow spell
    (6.2 ms against the fastest 3.4 of both runs) with 5 steps over Ts."""
    assert REC in RECOMMENDED

    def run(misses, ms):
        s = _summary([_row(REC, misses, ms)])
        s["targets"] = targets_check(s)
        return s

    agg = targets_over_runs([run(0, (3.5, 3.6)), run(5, (3.6, 6.2))])
    (t,) = agg
    assert t["machine_ms"] == [pytest.approx(3.6), pytest.approx(6.2)]
    assert t["slow_runs"] == [False, True] and t["misses"] == [0, 5]
    lines: list[str] = []
    print_targets_over_runs(agg, lines.append)
    assert "; in a slow spell of the machine in run 2 (5 of its 5 steps over Ts there)" in lines[1]
    assert lines[2] == (
        "the machine's speed around the recommended rows: 1 row runs at full speed, 0 steps "
        "over Ts in 0 of them; 1 in a slow spell, 5 steps over Ts (a slow spell: the "
        "machine's fixed work over 1.5x its fastest in these runs)"
    )
    # summaries without the machine's times: the fields and lines as before
    old = run(1, (3.4, 3.4))
    del old["machine_ms"], old["rows"][0]["machine_ms"]
    old["targets"] = targets_check(old)
    (t,) = targets_over_runs([old, old])
    assert "slow_runs" not in t and "machine_ms" not in t
    lines.clear()
    print_targets_over_runs([t], lines.append)
    assert not any("slow spell" in x for x in lines)
