"""The bench's targets (issues 13 and 12): each judged on one recommended row named in
advance (:data:`TARGETS`, :data:`RECOMMENDED`), with the best of the target's other rows
beside it where that did better (:func:`targets_check`), and over the runs of ``flexjoint
bench --repeat K`` (:mod:`flexjoint.experiments.target_runs`). The deadline accounting that
uses them is :mod:`flexjoint.experiments.deadlines`.
"""

from __future__ import annotations

from collections.abc import Callable

Echo = Callable[[str], None]
# a slow spell of the machine: its work over this factor of the fastest (the fixed work around
# a row, deadlines.machine_speed; a row's own work against its best of the runs,
# target_runs._spells). On the 2-core VM of stop 30 the fixed work took 3.2-3.4 ms fast,
# 5-7 ms slow
SLOW_SPELL = 1.5


# The targets of issues 13 and 12 (ms; the row's p50 / p99 / max: the latency where the row
# is split), each with the rows that may meet it (the GP-100 and online targets: the GP full or
# with one kernel for both outputs; not the subset-of-regressors rows, 30 inducing points) and
# its RECOMMENDED row: the configuration flexjoint names for that target, which judges it. A
# target is met by its recommended row within its limits and with no step over the period.
# The recommended rows were chosen once, at stop 26, from the bench runs then (per target the
# row that met it in the most runs), and are fixed: a bad run does not re-choose them; a row
# moves only on the evidence of alternated runs against the row it replaces. Each move and
# its numbers: docs/realtime.md, *How each target's recommended row was chosen*.
TARGETS: tuple[tuple[str, Callable[[str], bool], dict[str, float], str], ...] = (
    ("report design, true law", lambda s: s.startswith("report design"),
     {"p50": 0.05, "max": 0.5}, "report design, background interleaved"),
    ("near-limit design, true law", lambda s: s.startswith("near-limit design"),
     {"p50": 0.05, "max": 0.5}, "near-limit design, background interleaved"),
    ("report design, GP 100 points",
     lambda s: s.startswith("offline GP") and "100" in s and "near-limit" not in s
     and "SoR" not in s, {"p50": 0.1, "max": 1.0},
     "offline GP 100, background interleaved"),
    ("near-limit design, GP 100 points (full or shared kernel)",
     lambda s: s.startswith("offline GP 100") and "near-limit" in s, {"p50": 0.2, "max": 1.0},
     "offline GP 100 shared, near-limit, chained+background 10 idle, compiled, paced (spin_c), "
     "pinned"),
    ("online GP near-limit, retrains included (full or shared kernel)",
     lambda s: s.startswith("online GP near-limit"), {"max": 1.0},
     "online GP near-limit shared, chained+background 10 interleaved, retrain process, "
     "paced (spin_c)"),
    ("exact RTI", lambda s: s.startswith("exact RTI"), {"p50": 0.09, "p99": 0.2},
     "exact RTI, every step prepared, compiled condensing"),
    ("2R, N = 100", lambda s: s.startswith("2R, N = 100"), {"p99": 1.0},
     "2R, N = 100, background 10, compiled condensing, paced (spin_c), re-solved, FIFO"),
    ("3R arm, N = 30 (90 inputs)", lambda s: s.startswith("3R arm"), {},
     "3R arm, background interleaved, compiled condensing"),
    *(
        (f"zero-order GP {m}, {d} (issue 12{'; full or shared kernel' * (m == '100')})",
         lambda s, m=m, d=d: s.startswith(f"zero-order GP {m}") and f", {d}" in s
         and "SoR" not in s, {"p50": 0.6, "p99": 1.0, "max": 1.0}, rec)
        for m, d, rec in (
            ("20", "report", "zero-order GP 20, report, background interleaved"),
            ("20", "near-limit", "zero-order GP 20, near-limit, background interleaved"),
            ("100", "report",
             "zero-order GP 100, report, background interleaved, compiled + lapack"),
            ("100", "near-limit",
             "zero-order GP 100 shared, near-limit, chained+background 10 idle, compiled, "
             "paced (spin_c), pinned"),
        )
    ),
)  # fmt: skip

RECOMMENDED: tuple[str, ...] = tuple(t[3] for t in TARGETS)  # the rows that judge the targets
# the rows recommended when the FIFO twins came (stop 41) that have moved since: their twins
# stay in the bench (a move adds rows, it takes none away)
FORMER_RECOMMENDED: tuple[str, ...] = (
    # the online GP target's until stop 42 (its pieces two in some periods, with L = 7)
    "online GP near-limit shared, chained+background interleaved, retrain process, paced (spin_c)",
)


# a row's steps over by their cause (deadlines.miss_counts: waited, preempted, behind a late
# helper), kept in its target's verdict and counted over the runs (target_runs._switches)
SWITCH_KINDS = ("waited", "preempted", "helper")
_SWITCH_KEYS = tuple(f"{kind}_{what}" for kind in SWITCH_KINDS for what in ("steps", "misses"))
# what a step over "behind a late helper" is, in the bench's lines (k: how many)
HELPER_LATE = (
    "{k} behind a late helper (the background worker's job at its take-up, or a retrain's "
    "reply at its hand-over, not done: the helper's time, not the control thread's"
)


def _row_verdict(row: dict, limits: dict[str, float]) -> dict:
    ok = _within(row, limits)
    return {
        "label": row["label"].strip(),
        "p50_ms": row["p50_ms"],
        "p99_ms": row["p99_ms"],
        "max_ms": row["max_ms"],
        "deadline_misses": int(row.get("deadline_misses", 0)),
        **({"over_steps": list(row["over_steps"])} if "over_steps" in row else {}),
        **({"off_cpu_steps": list(row["off_cpu_steps"])} if "off_cpu_steps" in row else {}),
        **{k: list(row[k]) for k in _SWITCH_KEYS if k in row and k.endswith("_steps")},
        **{k: int(row[k]) for k in _SWITCH_KEYS if k in row and k.endswith("_misses")},
        "latency_met": ok,
        "met": ok and not row.get("deadline_misses"),
    }


def targets_check(summary: dict) -> list[dict]:
    """Per target of :data:`TARGETS` whose recommended row is in ``summary``: that row's
    verdict as {target, limits, label, p50_ms, p99_ms, max_ms, deadline_misses, latency_met,
    met}, and ``best``: where another of the target's rows in the run had a better verdict
    (met where the recommended row was not, or within the limits where it was not), the
    best of them (one that meets the target, else one within its limits, then the fewest
    steps over the period, then the lowest p99) with the same fields; else None."""
    out = []
    rows = [r for r in summary.get("rows", []) if "p50_ms" in r]
    for name, takes, limits, rec in TARGETS:
        mine = next((r for r in rows if r["label"].strip() == rec), None)
        if mine is None:
            continue
        cands = [r for r in rows if takes(r["label"].strip())]

        best = min(
            cands or [mine],
            key=lambda r: (*_rank(r, limits), r.get("deadline_misses", 0), r["p99_ms"]),
        )
        better = _rank(best, limits) < _rank(mine, limits)
        other = _row_verdict(best, limits) if better else None
        out.append({"target": name, "limits": dict(limits), **_row_verdict(mine, limits),
                    "best": other})  # fmt: skip
    return out


def _rank(row: dict, limits: dict[str, float]) -> tuple[bool, bool]:
    """A row's verdict as a sort key (first: met, then within the limits)."""
    within = _within(row, limits)
    return (not (within and not row.get("deadline_misses")), not within)


def _within(row: dict, limits: dict[str, float]) -> bool:
    """The row's p50 / p99 within their limits (<=) and its max under its (<)."""
    return all(row[f"{k}_ms"] < v if k == "max" else row[f"{k}_ms"] <= v for k, v in limits.items())


def _limits_text(limits: dict[str, float]) -> str:
    text = ", ".join(f"{k} {'<' if k == 'max' else '<='} {v:g}" for k, v in limits.items())
    return f"{text} ms" if text else "period only"


def _verdict_word(t: dict) -> str:
    return "met" if t["met"] else "latency met, period not" if t["latency_met"] else "not met"


def print_targets(targets: list[dict], echo: Echo) -> None:
    """The targets' lines: each recommended row's numbers and verdict, and where another of
    the target's rows did better in this run, that one (for information)."""
    if not targets:
        return
    met = sum(t["met"] for t in targets)
    n = len(targets)
    echo(f"targets (issues 13 and 12, each judged on its recommended row): {met} of {n} met")
    for t in targets:
        line = (
            f"  {t['target']} ({_limits_text(t['limits'])}): {t['label']}, p50 "
            f"{t['p50_ms']:.3f} p99 {t['p99_ms']:.3f} max {t['max_ms']:.3f} ms, over Ts "
            f"{t['deadline_misses']}: {_verdict_word(t)}"
        )
        b = t.get("best")
        if b is not None:
            line += (
                f" (better in this run: {b['label']}, p99 {b['p99_ms']:.3f} max "
                f"{b['max_ms']:.3f} ms, over Ts {b['deadline_misses']}: {_verdict_word(b)})"
            )
        echo(line)


__all__ = [
    "Echo",
    "SLOW_SPELL",
    "TARGETS",
    "RECOMMENDED",
    "FORMER_RECOMMENDED",
    "SWITCH_KINDS",
    "HELPER_LATE",
    "targets_check",
    "print_targets",
]
