"""Deadline accounting of the bench (issue 13): whose miss is it?

A step misses when its work (the solve, with split phases the preparation after it, with an
estimator its update) exceeds the control period. :func:`miss_counts` splits the misses by
the control thread's CPU time over the loop's window of each step (``/solver/work_time``,
``cpu_time``, ``worker_wait``): off the CPU for most of it (descheduled by the machine, or
waiting for the GIL behind a worker), or work whose CPU time alone exceeds the period.
:func:`machine_stalls` measures the machine's own gaps with a loop that only reads the
clocks. :func:`deadline_check` and :func:`work_check` name the rows of a bench summary that
missed; :data:`TARGETS` are the issues' targets, each judged on one recommended row named in
advance (:func:`targets_check`); :func:`with_deadline_check` adds the verdicts to a summary
and prints them: the deadline check covers the recommended rows (the configurations that
claim real time), the other rows' misses are printed beside it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

Echo = Callable[[str], None]


HICCUP = 2e-4  # [s] a clock loop's gap counted as the machine's (its loop turns take < 1 us)


def clock_gaps(seconds: float = 1.0, hiccup: float = HICCUP) -> tuple[list, float]:
    """A loop that only reads the wall and the thread's CPU clock for ``seconds``: its gaps
    over ``hiccup`` [s] as (time since the start, gap, CPU time advanced) [s], and the
    largest gap [s]."""
    wall, cpu = time.perf_counter, time.thread_time
    t0 = last = wall()
    c_last = cpu()
    out, worst = [], 0.0
    while last - t0 < seconds:
        now, c_now = wall(), cpu()
        gap = now - last
        if gap > hiccup:
            out.append((now - t0, gap, c_now - c_last))
        worst = max(worst, gap)
        last, c_last = now, c_now
    return out, worst


def machine_stalls(seconds: float = 1.0, dt: float = 1e-3, hiccup: float = HICCUP) -> dict:
    """The machine's own gaps (:func:`clock_gaps`). A stall: a gap over the period ``dt`` [s]
    with the thread descheduled (its CPU time advanced by under half the gap); no controller
    on this machine keeps every deadline of a run that meets one. ``gaps``: every gap over
    ``hiccup`` [s], of which ``gaps_charged`` advanced the thread's CPU time by at least half
    the gap: time the machine took (the host, an interrupt) that the thread's CPU clock
    cannot tell from its own work, so that a step meeting one looks like work over Ts to the
    work check. Returns {stalls, max_gap_ms, seconds, gaps, gaps_charged, gap_ms (the
    ``hiccup`` threshold in ms)}."""
    gaps, worst = clock_gaps(seconds, hiccup)
    charged = [g for g in gaps if g[2] >= 0.5 * g[1]]
    stalls = sum(1 for g in gaps if g[1] > dt and g[2] < 0.5 * g[1])
    return {"stalls": stalls, "max_gap_ms": worst * 1e3, "seconds": seconds, "gaps": len(gaps),
            "gaps_charged": len(charged), "gap_ms": hiccup * 1e3}  # fmt: skip


def machine_info() -> dict[str, Any]:
    """The machine a bench ran on, for its provenance: the CPU's model name (Linux'
    /proc/cpuinfo, else ``platform.processor()``), the logical CPUs and those this process
    may use, the platform and Python."""
    import os
    import platform

    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {
        "machine_cpu": cpu,
        "machine_logical_cpus": os.cpu_count(),
        "machine_usable_cpus": usable,
        "machine_platform": platform.platform(),
        "machine_python": platform.python_version(),
    }


def miss_counts(wall_ms: np.ndarray, dt_ms: float, res: Any = None, first: int = 1) -> dict:
    """Steps whose work ``wall_ms`` (from step ``first`` on) exceeds the period, and, from
    the run ``res``'s per-step work on the wall clock and in CPU time (/solver/work_time,
    cpu_time: the step and its preparation, the loop's window), ``off_cpu_misses``: the
    misses whose thread ran for under half that window (descheduled by the machine, or
    waiting for the GIL behind a worker thread) and ``cpu_over``: the steps whose CPU time
    alone exceeds the period (the work does not fit, whatever the machine does). A wait
    for a worker thread (/solver/worker_wait) counts as the work's, with the CPU time."""
    over = wall_ms > dt_ms
    out = {"deadline_misses": int(np.count_nonzero(over))}
    ex = {} if res is None else res.solver.extra
    if "cpu_time" in ex and "work_time" in ex:
        n = wall_ms.size
        cpu = np.asarray(ex["cpu_time"])[first : first + n] * 1e3
        if "worker_wait" in ex:
            cpu = cpu + np.asarray(ex["worker_wait"])[first : first + n] * 1e3
        win = np.asarray(ex["work_time"])[first : first + n] * 1e3
        out["off_cpu_misses"] = int(np.count_nonzero(over & (cpu < 0.5 * win)))
        out["cpu_over"] = int(np.count_nonzero(cpu > dt_ms))
    return out


def off_cpu_note(row: dict) -> str:
    """' (k off-CPU)' where some of a row's misses were spent mostly off the CPU."""
    k = row.get("off_cpu_misses", 0)
    return f" ({k} off-CPU)" if k else ""


def deadline_check(summary: dict, labels: tuple[str, ...] | None = None) -> list[str]:
    """The rows of a bench ``summary`` (as :func:`bench_command` returns it) with a step over
    the control period, as "label (k steps)" or "label (k steps, j off-CPU)"; empty: every
    row kept every deadline. ``labels``: only the rows of these labels (None: every row, the
    fast row included)."""
    missed = []
    for r in _all_rows(summary):
        if labels is not None and r["label"].strip() not in labels:
            continue
        k = r.get("deadline_misses")
        if k:
            j = r.get("off_cpu_misses", 0)
            missed.append(f"{r['label'].strip()} ({k} steps{f', {j} off-CPU' if j else ''})")
    return missed


def work_check(summary: dict) -> list[str]:
    """The rows with a step whose control-thread CPU time alone exceeded the period (the
    work does not fit in it, whatever the machine does), as "label (k steps)"."""
    return [
        f"{r['label'].strip()} ({r['cpu_over']} steps)"
        for r in _all_rows(summary)
        if r.get("cpu_over")
    ]


def _all_rows(summary: dict) -> list[dict]:
    """The fast row (its miss counts under the rows' names), then the other rows."""
    fast = {
        k[5:]: summary[k]
        for k in ("fast_deadline_misses", "fast_off_cpu_misses", "fast_cpu_over")
        if k in summary
    }
    return [{"label": "fast (rti)", **fast}, *summary.get("rows", [])]


def with_deadline_check(summary: dict, echo: Echo) -> dict:
    """The bench's verdicts added to ``summary`` and printed: the targets (each judged on its
    recommended row), the deadline check (the recommended rows in the run: no step over the
    period; with none of them in the run, every row), every row's misses (for information:
    the other rows are comparisons, the configs as they were and modes whose work exceeds the
    period by design) and the work check (every row: a step whose CPU time exceeds Ts)."""
    n = 1 + len(summary.get("rows", []))
    summary["targets"] = targets_check(summary)
    print_targets(summary["targets"], echo)
    present = {r["label"].strip() for r in _all_rows(summary)}
    checked = tuple(lab for lab in RECOMMENDED if lab in present)
    every = deadline_check(summary)
    summary["every_row"] = {"missed": every}
    if checked:
        missed = deadline_check(summary, checked)
        summary["deadline_check"] = {"passed": not missed, "missed": missed,
                                     "rows": list(checked), "scope": "recommended"}  # fmt: skip
        k = len(checked)
        _verdict(echo, f"deadline check (the targets' {k} recommended row{'s' * (k > 1)})",
                 missed, k, "missed the period", "no step over the period")  # fmt: skip
        if every:
            echo(
                f"all {n} rows, the recommended ones included (information: not in the exit "
                f"code): {len(every)} had a step over the period: " + "; ".join(every)
            )
        else:
            echo(f"all {n} rows: no step over the period")
    else:
        summary["deadline_check"] = {"passed": not every, "missed": every, "rows": None,
                                     "scope": "every row"}  # fmt: skip
        _verdict(echo, "deadline check (no recommended row in this run: every row)", every, n,
                 "missed the period", "no step over the period")  # fmt: skip
    over = work_check(summary)
    summary["work_check"] = {"passed": not over, "over": over}
    _verdict(
        echo, "work check (information: not in the exit code)", over, n,
        "had a step with more CPU time than Ts", "no step's own CPU time over the period",
    )  # fmt: skip
    stalls = summary.get("machine_stalls")
    if stalls:
        echo(
            "the machine itself (a loop reading the clocks, before and after the rows): "
            + ", ".join(
                f"{m['stalls']} stalls over the period in {m['seconds']:g} s (max gap "
                f"{m['max_gap_ms']:.2f} ms; {m.get('gaps', 0)} gaps over "
                f"{m.get('gap_ms', HICCUP * 1e3):g} ms, {m.get('gaps_charged', 0)} of them "
                "charged as CPU time)"
                for m in stalls
            )
        )
    return summary


# The targets of issues 13 and 12 (ms; the row's p50 / p99 / max: the latency where the row
# is split), each with the rows that may meet it (the GP-100 and online targets: the GP full or
# with one kernel for both outputs; not the subset-of-regressors rows, 30 inducing points) and
# its RECOMMENDED row: the configuration flexjoint names for that target, which judges it. A
# target is met by its recommended row within its limits and with no step over the period.
# The recommended rows were chosen once, at stop 26, from the 30 bench runs of stops 23-26
# (fast and slow VM spells): per target the row that met it in the most runs (the 3R arm,
# which has no latency limits: the row with no step over Ts in every run it had). They are
# fixed: a bad run does not re-choose them (until stop 25 the best of a target's rows in each
# run judged it, a best-of-many that flatters the machine's luck); the best of the others is
# printed beside each, for information.
TARGETS: tuple[tuple[str, Callable[[str], bool], dict[str, float], str], ...] = (
    ("report design, true law", lambda s: s.startswith("report design"),
     {"p50": 0.05, "max": 0.5}, "report design, background interleaved"),
    ("near-limit design, true law", lambda s: s.startswith("near-limit design"),
     {"p50": 0.05, "max": 0.5}, "near-limit design, background interleaved"),
    ("report design, GP 100 points",
     lambda s: s.startswith("offline GP") and "100" in s and "near-limit" not in s
     and "SoR" not in s, {"p50": 0.1, "max": 1.0}, "offline GP 100, background, paced (spin)"),
    ("near-limit design, GP 100 points (full or shared kernel)",
     lambda s: s.startswith("offline GP 100") and "near-limit" in s, {"p50": 0.2, "max": 1.0},
     "offline GP 100 shared, near-limit, every, chained"),
    ("online GP near-limit, retrains included (full or shared kernel)",
     lambda s: s.startswith("online GP near-limit"), {"max": 1.0},
     "online GP near-limit shared, chained+background interleaved, retrain process"),
    ("exact RTI", lambda s: s.startswith("exact RTI"), {"p50": 0.09, "p99": 0.2},
     "exact RTI, every step prepared, compiled condensing"),
    ("2R, N = 100", lambda s: s.startswith("2R, N = 100"), {"p99": 1.0},
     "2R, N = 100, background 9, compiled condensing, paced (spin)"),
    ("3R arm, N = 30 (90 inputs)", lambda s: s.startswith("3R arm"), {},
     "3R arm, background, paced (spin)"),
    *(
        (f"zero-order GP {m}, {d} (issue 12{'; full or shared kernel' * (m == '100')})",
         lambda s, m=m, d=d: s.startswith(f"zero-order GP {m}") and f", {d}" in s
         and "SoR" not in s, {"p50": 0.6, "p99": 1.0, "max": 1.0}, rec)
        for m, d, rec in (
            ("20", "report", "zero-order GP 20, report, background, paced (spin)"),
            ("20", "near-limit", "zero-order GP 20, near-limit, chained+background, paced (spin)"),
            ("100", "report", "zero-order GP 100, report, background, paced (spin)"),
            ("100", "near-limit", "zero-order GP 100 shared, near-limit, chained+background "
             "interleaved, compiled + lapack"),
        )
    ),
)  # fmt: skip

RECOMMENDED: tuple[str, ...] = tuple(t[3] for t in TARGETS)  # the rows that judge the targets


def _row_verdict(row: dict, limits: dict[str, float]) -> dict:
    ok = _within(row, limits)
    return {
        "label": row["label"].strip(),
        "p50_ms": row["p50_ms"],
        "p99_ms": row["p99_ms"],
        "max_ms": row["max_ms"],
        "deadline_misses": int(row.get("deadline_misses", 0)),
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


def targets_over_runs(summaries: list[dict]) -> list[dict]:
    """The targets of several bench runs (``flexjoint bench --repeat K``, each summary with
    its ``targets``): per target, in TARGETS' order, {target, limits, label (its recommended
    row), runs (K), met_runs, latency_met_runs, misses (the recommended row's steps over Ts,
    per run)}; a run without that row counts as not met and has None in ``misses``. On a
    machine whose speed changes between runs one run judges a target by one draw; K runs say
    how often it holds."""
    out = []
    for name, _, limits, rec in TARGETS:
        per_run = [
            next((t for t in s.get("targets", []) if t["target"] == name), None) for s in summaries
        ]
        if all(t is None for t in per_run):
            continue
        out.append(
            {
                "target": name,
                "limits": dict(limits),
                "label": rec,
                "runs": len(summaries),
                "met_runs": sum(bool(t and t["met"]) for t in per_run),
                "latency_met_runs": sum(bool(t and t["latency_met"]) for t in per_run),
                "misses": [None if t is None else int(t["deadline_misses"]) for t in per_run],
            }
        )
    return out


def print_targets_over_runs(agg: list[dict], echo: Echo) -> None:
    """The lines of :func:`targets_over_runs`: how many runs met each target, and the steps
    over Ts of its recommended row in each run."""
    if not agg:
        return
    k = max(t["runs"] for t in agg)
    held = sum(t["met_runs"] == t["runs"] for t in agg)
    echo(f"targets over {k} runs: {held} of {len(agg)} met in every run")
    for t in agg:
        misses = " / ".join("no row" if m is None else str(m) for m in t["misses"])
        echo(
            f"  {t['target']} ({_limits_text(t['limits'])}): met in {t['met_runs']} of "
            f"{t['runs']} runs, latency in {t['latency_met_runs']}; steps over Ts {misses}"
        )


def _verdict(echo: Echo, check: str, bad: list[str], n: int, fail: str, ok: str) -> None:
    """One line: the check passed in all n rows, or FAILED with the rows that did not."""
    if bad:
        echo(f"{check} FAILED: {len(bad)} of {n} rows {fail}: " + "; ".join(bad))
    else:
        echo(f"{check} passed: {ok} in {n} row{'s' * (n > 1)}")


__all__ = [
    "machine_info",
    "TARGETS",
    "RECOMMENDED",
    "targets_check",
    "print_targets",
    "targets_over_runs",
    "print_targets_over_runs",
    "machine_stalls",
    "clock_gaps",
    "miss_counts",
    "off_cpu_note",
    "deadline_check",
    "work_check",
    "with_deadline_check",
]
