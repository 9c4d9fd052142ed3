"""The targets over the runs of ``flexjoint bench --repeat K`` (:func:`targets_over_runs`,
:func:`print_targets_over_runs`): in how many runs each target held, the steps over Ts that
fell at the same step in 2+ runs (work that does not fit) or by chance (the machine's gaps),
the row's worst period at best of the runs, its steps over in the machine's slow spells, on
the CPU at full speed, and by the control thread's context switches. Each run's verdicts
come from :func:`~flexjoint.experiments.targets.targets_check`.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from .targets import HELPER_LATE, SLOW_SPELL, SWITCH_KINDS, TARGETS, Echo, _limits_text


def targets_over_runs(
    summaries: list[dict], step_work: dict[str, list] | None = None, dt_ms: float = 1.0
) -> list[dict]:
    """The targets of several bench runs (``flexjoint bench --repeat K``, each summary with
    its ``targets``): per target, in TARGETS' order, {target, limits, label (its recommended
    row), runs (K), met_runs, latency_met_runs, misses (the recommended row's steps over Ts,
    per run), repeated (the steps k over Ts in more than one run, as [k, runs], most runs
    first; None where no run recorded its steps)}; a run without that row counts as not met
    and has None in ``misses``. On a machine whose speed changes between runs one run judges
    a target by one draw; K runs say how often it holds. The closed loop is the same in every
    run (same config and seed), so work that does not fit its period misses at the same steps
    in each; a gap of the machine falls on a step by chance: ``repeated`` tells them apart (a
    background row's jobs fall at fixed steps, so two runs may still share a step by chance;
    all K runs hardly). With ``step_work`` (per recommended row, each run's per-step work
    [ms], :func:`~flexjoint.experiments.bench.bench_command`), also ``best_of_runs``: {ms,
    step, runs, steps}, the largest over the steps of a step's least work over the runs,
    where it was and over how many runs and steps: the row's own worst period with the
    machine's transient gaps left out (a gap has to hit the same step in every run to
    count), for 2+ runs. Where a refresh runs in pieces in the slack (interleaved) the
    pieces' places follow the clock, so a step's work differs between runs by design: there
    it is a lower bound of the schedule's worst period. With ``step_work`` of 2+ runs, also
    ``spells`` (:func:`_spells`): the row's steps over ``dt_ms`` split into those in a slow
    spell of the machine (the row's own work, the same in every run, ran over
    :data:`SLOW_SPELL` x its best of the runs there) and
    those at full speed."""
    out = []
    for name, _, limits, rec in TARGETS:
        per_run = [
            next((t for t in s.get("targets", []) if t["target"] == name), None) for s in summaries
        ]
        if all(t is None for t in per_run):
            continue
        seen = Counter(k for t in per_run if t for k in set(t.get("over_steps", [])))
        recorded = any(t is not None and "over_steps" in t for t in per_run)
        repeated = (
            sorted(([k, n] for k, n in seen.items() if n > 1), key=lambda kn: (-kn[1], kn[0]))
            if recorded
            else None  # (summaries from before the steps were recorded)
        )
        out.append(
            {
                "target": name,
                "limits": dict(limits),
                "label": rec,
                "runs": len(summaries),
                "met_runs": sum(bool(t and t["met"]) for t in per_run),
                "latency_met_runs": sum(bool(t and t["latency_met"]) for t in per_run),
                "misses": [None if t is None else int(t["deadline_misses"]) for t in per_run],
                "repeated": repeated,
                "best_of_runs": _best_of_runs((step_work or {}).get(rec, [])),
            }
        )
        spells = _spells((step_work or {}).get(rec, []), dt_ms)
        if spells is not None:
            out[-1]["spells"] = spells
        out[-1]["unexplained"] = _unexplained(per_run, spells)
        out[-1]["switches"] = _switches(per_run)
    return out


def _switches(per_run: list) -> dict | None:
    """The recommended row's steps over Ts by the control thread's context switches in their
    loop iteration, as {waited: [[run, k], ...], preempted: [...]} (run from 1; the first
    :data:`~flexjoint.experiments.deadlines.OVER_STEPS_KEPT` of each run) and their counts
    {waited_n, preempted_n} (all of them; waited: a voluntary switch, for the GIL behind a
    worker or a lock, the program's own; preempted: only involuntary ones, the kernel gave
    the CPU to another thread or process), and likewise ``helper``: those that waited for a
    late helper, the worker's job or a retrain's reply (since stop 42; none in summaries from
    before); None where a run has no such record (summaries from before stop 40, or not
    Linux)."""
    ran = [(i, t) for i, t in enumerate(per_run, start=1) if t is not None]
    if any("waited_steps" not in t for _, t in ran):
        return None
    out: dict = {kind: [[i, int(k)] for i, t in ran for k in t.get(f"{kind}_steps", [])]
                 for kind in SWITCH_KINDS}  # fmt: skip
    for kind in SWITCH_KINDS:  # (the counts: the lists are cut at 100 a run)
        out[f"{kind}_n"] = sum(int(t.get(f"{kind}_misses", len(t.get(f"{kind}_steps", []))))
                               for _, t in ran)  # fmt: skip
    return out


def _unexplained(per_run: list, spells: dict | None) -> list[list[int]] | None:
    """The recommended row's steps over Ts spent on the CPU at full speed, as [run, k] (run
    from 1): neither off the CPU (``off_cpu_steps``: the thread ran under half the step's
    window: descheduled by the machine, or waiting for the GIL behind a worker thread), nor
    in a slow spell of the machine (``spells``' ``slow_steps``; without them, the off-CPU
    test alone), nor behind a late helper (``helper_steps``, since stop 42). None where a
    run recorded no off-CPU steps (summaries from before stop 39). What is left is where the
    row's own work may not fit its period, or a gap of the machine that its clock charged to
    the thread as CPU time (scripts/machine_probe.py: two thirds of this VM's gaps were);
    ``repeated`` tells them apart over the runs."""
    if any(t is not None and "off_cpu_steps" not in t for t in per_run):
        return None
    ran = [(i, t) for i, t in enumerate(per_run, start=1) if t is not None]
    # (the spells' lists follow the runs the row ran in, as its per-step work does)
    slow = spells["slow_steps"] if spells is not None else []
    if len(slow) != len(ran):
        slow = [[] for _ in ran]
    out = []
    for (i, t), sl in zip(ran, slow):
        machine = set(t["off_cpu_steps"]) | set(sl) | set(t.get("helper_steps", []))
        out += [[i, int(k)] for k in t.get("over_steps", []) if k not in machine]
    return out


SPELL_WINDOW = 50  # [steps] the windows in which a run's work is compared with the others'


def _spells(works: list, dt_ms: float, window: int = SPELL_WINDOW) -> dict | None:
    """The steps over ``dt_ms`` of each run's per-step work (``works``, as for
    :func:`_best_of_runs`) split by the machine's speed there: per window of ``window``
    steps, a run whose median work is over SLOW_SPELL x the least median of that window over
    the runs ran it in a slow spell (the closed loop, so the work, is the same in every run:
    the machine was slower). {over (per run, the steps over), in_slow (per run, those in a
    slow spell; slow_steps: which, as step k), slow_share (per run, the share of its windows
    in a slow spell), window};
    None with under 2 runs or under one window of steps."""
    W = _aligned(works)  # (runs, steps)
    if W is None or W.shape[1] < window:
        return None
    n = W.shape[1]
    starts = list(range(0, n, window))
    if len(starts) > 1 and n - starts[-1] < window // 2:  # a short tail joins the window before
        starts.pop()
    ends = [*starts[1:], n]
    med = np.column_stack([np.median(W[:, a:b], axis=1) for a, b in zip(starts, ends)])
    slow = med > SLOW_SPELL * med.min(axis=0)  # (runs, windows)
    slow_step = np.repeat(slow, np.diff([*starts, n]), axis=1)
    over = W > dt_ms
    return {
        "over": [int(o.sum()) for o in over],
        "in_slow": [int((o & sl).sum()) for o, sl in zip(over, slow_step)],
        "slow_steps": [
            [int(j) + 1 for j in np.flatnonzero(o & sl)] for o, sl in zip(over, slow_step)
        ],
        "slow_share": [float(x) for x in slow.mean(axis=1)],
        "window": window,
    }


def _best_of_runs(works: list) -> dict | None:
    """{ms, step, runs, steps}: max over k of min over the runs of work[k] (each run's
    (steps - 1,) [ms] from step 1), at step k, over ``runs`` runs (those the row ran in) and
    their first ``steps`` steps (cut to the shortest run: one that ended early); None with
    under 2 runs or where it is not a number."""
    W = _aligned(works)
    if W is None:
        return None
    least = np.min(W, axis=0)
    k = int(np.argmax(least))
    if not np.isfinite(least[k]):
        return None
    return {"ms": float(least[k]), "step": k + 1, "runs": len(works), "steps": W.shape[1]}


def _aligned(works: list) -> np.ndarray | None:
    """The runs' per-step work (each (steps - 1,) [ms] from step 1) as (runs, steps), cut to
    the shortest run; None with under 2 runs or an empty one."""
    if len(works) < 2:
        return None
    n = min(len(w) for w in works)
    if n == 0:
        return None
    return np.vstack([np.asarray(w[:n], dtype=float) for w in works])


def print_targets_over_runs(agg: list[dict], echo: Echo) -> None:
    """The lines of :func:`targets_over_runs`: how many runs met each target, the steps
    over Ts of its recommended row in each run and (K > 1, some step over) the steps over in
    more than one run, and (with per-step work) the worst period at best of the runs; then,
    over the targets that missed, in how many a step missed in more than one run."""
    if not agg:
        return
    k = max(t["runs"] for t in agg)
    held = sum(t["met_runs"] == t["runs"] for t in agg)
    echo(f"targets over {k} runs: {held} of {len(agg)} met in every run")
    for t in agg:
        misses = " / ".join("no row" if m is None else str(m) for m in t["misses"])
        line = (
            f"  {t['target']} ({_limits_text(t['limits'])}): met in {t['met_runs']} of "
            f"{t['runs']} runs, latency in {t['latency_met_runs']}; steps over Ts {misses}"
        )
        if k > 1 and any(t["misses"]):
            rep = t.get("repeated")
            line += "; the same step over in 2+ runs: " + (
                "n/a (no steps recorded)"
                if rep is None
                else ", ".join(f"k = {s} ({n} runs)" for s, n in rep[:5]) or "none"
            )
        best = t.get("best_of_runs")
        if best is not None:
            line += f"; worst period at best of the runs {best['ms']:.3f} ms (k = {best['step']}"
            if best.get("runs", t["runs"]) < t["runs"]:  # (a run without the row)
                line += f"; of {best['runs']} runs"
            line += ")"
        sp = t.get("spells")
        if sp is not None and any(sp["over"]):
            line += (
                f"; of its steps over Ts {sum(sp['in_slow'])} of {sum(sp['over'])} in a slow "
                "spell of the machine"
            )
        echo(line)
    _print_spells(agg, echo)
    _print_unexplained(agg, echo)
    _print_switches_over_runs(agg, echo)
    missed = [t for t in agg if any(t["misses"]) and t.get("repeated") is not None]
    if k > 1 and missed:
        again = [t["target"] for t in missed if t.get("repeated")]
        echo(
            f"the same step over Ts in 2+ runs: in {len(again) or 'none'} of the {len(missed)} "
            f"targets that missed{': ' + '; '.join(again) if again else ''} (the closed loop "
            "is the same in each run: work that does not fit misses at the same steps)"
        )


def _print_spells(agg: list[dict], echo: Echo) -> None:
    """Over the targets' recommended rows (with their per-step work over 2+ runs): the steps
    over Ts in a slow spell of the machine against those at full speed (:func:`_spells`)."""
    sps = [t["spells"] for t in agg if t.get("spells") is not None]
    if not sps:
        return
    over = sum(sum(sp["over"]) for sp in sps)
    slow = sum(sum(sp["in_slow"]) for sp in sps)
    share = np.mean([x for sp in sps for x in sp["slow_share"]])
    echo(
        f"the machine's slow spells (a recommended row's median work over {sps[0]['window']} "
        f"steps over {SLOW_SPELL:g}x the least of the runs there; {share:.0%} of the rows' "
        f"windows): {slow} of the {over} steps over Ts fell in them, {over - slow} at full "
        "speed"
    )


def _print_unexplained(agg: list[dict], echo: Echo) -> None:
    """Over the targets' recommended rows: which of their steps over Ts ran on the CPU at
    full speed (:func:`_unexplained`), against those off the CPU or in a slow spell, for
    information (the deadline check counts every step over)."""
    rec = [t for t in agg if t.get("unexplained") is not None]
    over = sum(sum(m or 0 for m in t["misses"]) for t in rec)
    if not rec or not over:
        return
    left = [(t, r, k) for t in rec for r, k in t["unexplained"]]
    echo(
        f"on the CPU at full speed (information: not in the exit code): {len(left)} of the "
        f"{over} steps over Ts of the recommended rows"
        + (f": {_named(left, len(left))}" if left else "")
        + f"; the other {over - len(left)} off the CPU (descheduled, or waiting for the GIL "
        "behind a worker), behind a late helper or in a slow spell of the machine (a "
        "machine's gap charged to the thread as CPU time looks like work: work that does not "
        "fit misses at the same step in every run)"
    )


def _print_switches_over_runs(agg: list[dict], echo: Echo) -> None:
    """Over the targets' recommended rows with the record (:func:`_switches`): their steps
    over Ts by the control thread's context switches, the waited ones named, run and step
    (the program's own waits: what a change of the code may remove)."""
    rec = [t for t in agg if t.get("switches") is not None]
    over = sum(sum(m or 0 for m in t["misses"]) for t in rec)
    if not rec or not over:
        return
    waited = [(t, r, k) for t in rec for r, k in t["switches"]["waited"]]
    n_waited = sum(t["switches"].get("waited_n", len(t["switches"]["waited"])) for t in rec)
    preempted = sum(t["switches"].get("preempted_n", len(t["switches"]["preempted"]))
                    for t in rec)  # fmt: skip
    helper = [(t, r, k) for t in rec for r, k in t["switches"].get("helper", [])]
    n_helper = sum(t["switches"].get("helper_n", 0) for t in rec)
    late = f", {HELPER_LATE.format(k=n_helper)}; {_named(helper, n_helper)})" if n_helper else ""
    echo(
        f"context switches (information): of the {over} steps over Ts of the recommended "
        f"rows, {n_waited} waited (a voluntary switch, the CPU time within Ts: for the GIL "
        f"behind a worker, or a lock: the program's own"
        + (f"; {_named(waited, n_waited)}" if waited else "")
        + f"), {preempted} preempted (the kernel gave the CPU to another thread or process)"
        + late
        + f", {over - n_waited - preempted - n_helper} with neither (the machine's host took "
        "the vCPU, unseen by the kernel, or the work itself)"
    )


def _named(steps: list, total: int, most: int = 6) -> str:
    """'label k = 801 (run 5); ...' for the first ``most`` of ``steps`` [(target, run, k)],
    and ' and m more' where ``total`` (how many there are, listed or not) is larger."""
    shown = steps[:most]
    where = "; ".join(f"{t['label']} k = {k} (run {r})" for t, r, k in shown)
    return where + (f" and {total - len(shown)} more" if total > len(shown) else "")


__all__ = ["SPELL_WINDOW", "targets_over_runs", "print_targets_over_runs"]
