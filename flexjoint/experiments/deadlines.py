"""Deadline accounting of the bench (issue 13): whose miss is it?

A step misses when its work (the solve, with split phases the preparation after it, with an
estimator its update) exceeds the control period. :func:`miss_counts` splits the misses by
the control thread's CPU time over the loop's window of each step (``/solver/work_time``,
``cpu_time``, ``worker_wait``): off the CPU for most of it (descheduled by the machine, or
waiting for the GIL behind a worker), or work whose CPU time alone exceeds the period.
The machine's own gaps (a loop that only reads the clocks) and its speed are measured by
:mod:`flexjoint.experiments.machine_gaps` (imported here for the bench's users).
:func:`deadline_check` and :func:`work_check` name the rows of a bench summary that
missed; :func:`with_deadline_check` adds the verdicts to a summary and prints them, the targets'
(:mod:`flexjoint.experiments.targets`) first: the deadline check covers the targets'
recommended rows (the configurations that claim real time), the other rows' misses are
printed beside it, and the rows that ran in a slow spell of the machine.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .machine_gaps import (  # (the machine's own gaps and speed; here for the bench's users)
    HICCUP,
    charged,
    clock_gaps,
    machine_speed,
    machine_stalls,
    preempted,
)
from .targets import HELPER_LATE, RECOMMENDED, SLOW_SPELL, Echo, print_targets, targets_check

OVER_STEPS_KEPT = 100  # a row's steps over the period named in its summary (the first ones)


def slow_spell(machine_ms: list | None, fastest_ms: float) -> bool:
    """A row's machine times ``machine_ms`` (:func:`machine_speed` before and after it [ms])
    say it ran in a slow spell: the slower of them over :data:`SLOW_SPELL` x ``fastest_ms``
    (the fastest in the bench or over its runs)."""
    if not machine_ms:
        return False
    return max(machine_ms) > SLOW_SPELL * fastest_ms


def speed_summary(summary: dict) -> dict | None:
    """{fastest_ms, median_ms, slowest_ms, rows (with a machine time), slow (the labels of
    the rows in a slow spell, :func:`slow_spell`)} over the rows of a bench ``summary``
    (the baseline's ``machine_ms`` included); None where no row has one."""
    rows = [(r["label"].strip(), r["machine_ms"]) for r in _all_rows(summary)
            if r.get("machine_ms")]  # fmt: skip
    if not rows:
        return None
    times = [t for _, ms in rows for t in ms]
    fastest = min(times)
    return {"fastest_ms": fastest, "median_ms": float(np.median(times)),
            "slowest_ms": max(times), "rows": len(rows),
            "slow": [lab for lab, ms in rows if slow_spell(ms, fastest)]}  # fmt: skip


def miss_counts(wall_ms: np.ndarray, dt_ms: float, res: Any = None, first: int = 1) -> dict:
    """Steps whose work ``wall_ms`` (from step ``first`` on) exceeds the period, and, from
    the run ``res``'s per-step work on the wall clock and in CPU time (/solver/work_time,
    cpu_time: the step and its preparation, the loop's window), ``off_cpu_misses``: the
    misses whose thread ran for under half that window (descheduled by the machine, or
    waiting for the GIL behind a worker thread) and ``cpu_over``: the steps whose CPU time
    alone exceeds the period (the work does not fit, whatever the machine does). A wait
    for a worker thread (/solver/worker_wait) counts as the work's, with the CPU time.
    ``over_steps``: the steps over the period (their index k in the run; the first
    :data:`OVER_STEPS_KEPT`; ``off_cpu_steps``: those of them off the CPU), so that runs of
    the same row can be compared step by step
    (:func:`~flexjoint.experiments.target_runs.targets_over_runs`: the closed loop is the same in
    each run, so work that does not fit misses at the same steps, the machine's gaps not).
    With the thread's context switches (/solver/context_switches, Linux): ``waited_misses``
    and ``preempted_misses`` (and their ``_steps``): the steps over whose CPU time fits in
    the period (where it is recorded) with a voluntary switch in their loop iteration (a
    wait: for the GIL behind a worker, a lock, a pipe), or only involuntary ones (the kernel
    gave the CPU to another thread or process). ``helper_misses`` (and ``helper_steps``;
    since stop 42): the steps over that would have fitted but for a wait for a helper that
    was late, the background worker's job at its take-up (/solver/worker_wait) or a
    retrain's reply at its hand-over (/learning/handover_wait_s): neither waited nor
    preempted then, whatever the switches."""
    over = wall_ms > dt_ms
    out: dict[str, Any] = {"deadline_misses": int(np.count_nonzero(over))}
    fits: Any = True  # (without the CPU times: every step over may be the switches')
    out["over_steps"] = [int(k) + first for k in np.flatnonzero(over)[:OVER_STEPS_KEPT]]
    ex = {} if res is None else res.solver.extra
    helper = _helper_waits(res, first, wall_ms.size)
    late = np.zeros(over.shape, dtype=bool)
    if helper is not None:
        late = over & (wall_ms - helper <= dt_ms)
        out["helper_misses"] = int(np.count_nonzero(late))
        out["helper_steps"] = [int(k) + first for k in np.flatnonzero(late)[:OVER_STEPS_KEPT]]
    if "cpu_time" in ex and "work_time" in ex:
        n = wall_ms.size
        cpu = np.asarray(ex["cpu_time"])[first : first + n] * 1e3
        if "worker_wait" in ex:
            cpu = cpu + np.asarray(ex["worker_wait"])[first : first + n] * 1e3
        win = np.asarray(ex["work_time"])[first : first + n] * 1e3
        off = over & (cpu < 0.5 * win)
        fits = cpu <= dt_ms  # (a switch explains a miss only where the CPU time fits)
        out["off_cpu_misses"] = int(np.count_nonzero(off))
        out["cpu_over"] = int(np.count_nonzero(cpu > dt_ms))
        # (which of the steps over: target_runs._unexplained sets them apart)
        out["off_cpu_steps"] = [int(k) + first for k in np.flatnonzero(off)[:OVER_STEPS_KEPT]]
    if "context_switches" in ex:  # (Linux) the steps over by the thread's context switches
        sw = np.asarray(ex["context_switches"])[first : first + wall_ms.size]
        waited = over & fits & (sw[:, 0] > 0) & ~late
        preempted = over & fits & (sw[:, 0] == 0) & (sw[:, 1] > 0) & ~late
        out["waited_misses"] = int(np.count_nonzero(waited))
        out["preempted_misses"] = int(np.count_nonzero(preempted))
        out["waited_steps"] = [int(k) + first for k in np.flatnonzero(waited)[:OVER_STEPS_KEPT]]
        out["preempted_steps"] = [
            int(k) + first for k in np.flatnonzero(preempted)[:OVER_STEPS_KEPT]
        ]
    return out


def _helper_waits(res: Any, first: int, n: int) -> np.ndarray | None:
    """(n,) [ms] each step's wait for a helper from step ``first`` on: the background
    worker's job (/solver/worker_wait) and a retrain's reply at its hand-over
    (/learning/handover_wait_s); None where the run has neither."""
    if res is None:
        return None
    learning = getattr(res, "learning", None) or {}
    parts = [res.solver.extra.get("worker_wait"), learning.get("handover_wait_s")]
    waits = [np.asarray(w)[first : first + n] * 1e3 for w in parts if w is not None and len(w)]
    if not waits:
        return None
    total = np.zeros(n)
    for w in waits:
        total[: w.size] += w
    return total


def switch_note(row: dict) -> str:
    """', w waited, p preempted' for a row's steps over the period with a context switch of
    the control thread in their window (:func:`miss_counts`): waited, a voluntary one (for
    the GIL behind a worker thread, or a lock: the program's own); preempted, only
    involuntary ones (the kernel gave the CPU to another thread or process); and ', h helper
    late' for those that waited for a late helper (the worker's job, a retrain's reply:
    :func:`miss_counts`). A step over with none of them lost its time to the machine (a
    VM's host took the vCPU, which the guest's kernel does not see) or to its own work.
    Empty where there is none, or no record."""
    parts = [f"{row[k]} {name}" for k, name in (("waited_misses", "waited"),
             ("preempted_misses", "preempted"), ("helper_misses", "helper late"))
             if row.get(k)]  # fmt: skip
    return "".join(f", {p}" for p in parts)


def _miss_parts(row: dict) -> str:
    """'k off-CPU, w waited, p preempted' for a row's misses, each part where it is not
    zero ('' where all are)."""
    k = row.get("off_cpu_misses", 0)
    return ((f"{k} off-CPU" if k else "") + switch_note(row)).removeprefix(", ")


def off_cpu_note(row: dict) -> str:
    """' (k off-CPU, w waited, p preempted)' for a row's misses spent mostly off the CPU and
    those with a context switch (:func:`switch_note`), each part where it is not zero;
    empty where all are."""
    inner = _miss_parts(row)
    return f" ({inner})" if inner else ""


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
            parts = _miss_parts(r)
            missed.append(f"{r['label'].strip()} ({k} steps{', ' + parts if parts else ''})")
    return missed


def work_check(summary: dict) -> list[str]:
    """The rows with a step whose control-thread CPU time, with its wait for the worker's
    job, exceeded the period (the program's work does not fit in it, whatever the machine
    does; the wait counts as the work's: a job that does not fit its periods is the
    program's, and since stop 42 such a step over is also counted ``helper late``), as
    "label (k steps)"."""
    return [
        f"{r['label'].strip()} ({r['cpu_over']} steps)"
        for r in _all_rows(summary)
        if r.get("cpu_over")
    ]


def _all_rows(summary: dict) -> list[dict]:
    """The fast row (its miss counts and the machine's times around it under the rows'
    names), then the other rows."""
    fast = {
        k[5:]: summary[k]
        for k in (
            "fast_deadline_misses",
            "fast_off_cpu_misses",
            "fast_cpu_over",
            "fast_waited_misses",
            "fast_preempted_misses",
            "fast_helper_misses",
        )
        if k in summary
    }
    if "machine_ms" in summary:
        fast["machine_ms"] = summary["machine_ms"]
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
    _print_switches(summary, checked, echo)
    over = work_check(summary)
    summary["work_check"] = {"passed": not over, "over": over}
    _verdict(
        echo, "work check (information: not in the exit code)", over, n,
        "had a step with more CPU time than Ts (a wait for the worker's job included)",
        "no step's own CPU time over the period",
    )  # fmt: skip
    stalls = summary.get("machine_stalls")
    if stalls:
        echo(
            "the machine itself (a loop reading the clocks, before and after the rows): "
            + ", ".join(
                f"{m['stalls']} stalls over the period in {m['seconds']:g} s (max gap "
                f"{m['max_gap_ms']:.2f} ms; {m.get('gaps', 0)} gaps over "
                f"{m.get('gap_ms', HICCUP * 1e3):g} ms, {m.get('gaps_charged', 0)} of them "
                "charged as CPU time"
                + (f", {m['gaps_preempted']} preempted" if "gaps_preempted" in m else "")
                + ")"
                for m in stalls
            )
        )
    _print_speed(summary, checked, echo)
    others = summary.get("machine_others")
    if others is not None and others.get("tasks") is not None:
        from .machine_tasks import others_text

        echo(
            "the machine's other tasks while the rows ran (the busiest; a thread of another "
            "process or of the kernel that takes the control thread's CPU is a miss however "
            f"fast the work): {others_text(others['tasks'], others['seconds'])}"
        )
    return summary


# where a step over was preempted: what keeps the machine's normal tasks off the control
# thread's CPU (stop 41; docs/realtime.md, *The control thread at SCHED_FIFO*)
PREEMPTED_HINT = (
    "; a preempted step is the machine's other work: sim.realtime_priority (the control "
    "thread at SCHED_FIFO) keeps normal threads and processes off its CPU"
)


def _print_switches(summary: dict, checked: tuple[str, ...], echo: Echo) -> None:
    """One line (where the rows carry the record, Linux): the steps over the period of the
    ``checked`` rows (none: of every row) by the control thread's context switches in their
    window (:func:`switch_note`), into ``summary`` as ``over_switches``."""
    rows = [r for r in _all_rows(summary) if "waited_misses" in r
            and (not checked or r["label"].strip() in checked)]  # fmt: skip
    if not rows:
        return
    over = sum(r.get("deadline_misses", 0) for r in rows)
    waited = sum(r["waited_misses"] for r in rows)
    preempted = sum(r.get("preempted_misses", 0) for r in rows)
    helper = sum(r.get("helper_misses", 0) for r in rows)  # (a late helper's: stop 42)
    summary["over_switches"] = {"over": over, "waited": waited, "preempted": preempted,
                                "helper": helper,
                                "scope": "recommended" if checked else "every row"}  # fmt: skip
    if not over:
        return
    late = HELPER_LATE.format(k=helper) + "), " if helper else ""
    echo(
        f"the {over} steps over Ts of the {'recommended ' if checked else ''}rows by the "
        f"control thread's context switches (information): {waited} waited (a voluntary "
        f"switch, the CPU time within Ts: for the GIL behind a worker, or a lock), {preempted} "
        f"preempted (only involuntary ones: the kernel gave the CPU to another thread or "
        f"process), {late}"
        f"{over - waited - preempted - helper} with neither (the machine's host took the vCPU, "
        "unseen by the kernel, or the work itself)" + (PREEMPTED_HINT if preempted else "")
    )


def _print_speed(summary: dict, checked: tuple[str, ...], echo: Echo) -> None:
    """The machine's speed around the rows (:func:`speed_summary`, into ``summary`` as
    ``machine_speed``) and which of the ``checked`` rows that missed ran in a slow spell."""
    speed = speed_summary(summary)
    if speed is None:
        return
    summary["machine_speed"] = speed
    slow = speed["slow"]
    echo(
        "the machine's speed (a fixed piece of work, before and after each row): "
        f"{speed['fastest_ms']:.2f} ms at its fastest, median {speed['median_ms']:.2f}, slowest "
        f"{speed['slowest_ms']:.2f} ms; {len(slow)} of {speed['rows']} rows in a slow spell "
        f"(over {SLOW_SPELL:g}x the fastest)" + (": " + "; ".join(slow) if slow else "")
    )
    missed = [r["label"].strip() for r in _all_rows(summary)
              if r["label"].strip() in checked and r.get("deadline_misses")]  # fmt: skip
    if missed:
        in_slow = [lab for lab in missed if lab in slow]
        echo(
            f"  of the {len(missed)} recommended rows with a step over the period, "
            f"{len(in_slow)} ran in a slow spell"
        )


def _verdict(echo: Echo, check: str, bad: list[str], n: int, fail: str, ok: str) -> None:
    """One line: the check passed in all n rows, or FAILED with the rows that did not."""
    if bad:
        echo(f"{check} FAILED: {len(bad)} of {n} rows {fail}: " + "; ".join(bad))
    else:
        echo(f"{check} passed: {ok} in {n} row{'s' * (n > 1)}")


__all__ = [
    "Echo",
    "OVER_STEPS_KEPT",
    "SLOW_SPELL",
    "machine_stalls",
    "machine_speed",
    "slow_spell",
    "speed_summary",
    "clock_gaps",
    "charged",
    "preempted",
    "miss_counts",
    "off_cpu_note",
    "switch_note",
    "deadline_check",
    "work_check",
    "with_deadline_check",
]
