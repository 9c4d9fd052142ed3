"""The bench's measurements: one row's numbers from one closed loop (``flexjoint bench``).

:func:`run_bench`: the fast RTI solver against the converged IPOPT reference on the same
closed loop; :func:`fast_row`: the step-time statistics of one more configuration (fast solver
only), with what the period holds (the feedback, the preparation, the estimator, the loop's
learning) judged against the period (:func:`~flexjoint.experiments.deadlines.miss_counts`);
:func:`refit_row`: the wall time of an online retrain. Which rows run, with which configs, is
:mod:`flexjoint.experiments.bench`'s catalogue.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import Config
from .deadlines import Echo, machine_speed, miss_counts, off_cpu_note


def _timed(cfg: Config, duration: float | None) -> Config:
    return cfg if duration is None else cfg.with_overrides(f"sim.duration={duration!r}")


def run_bench(cfg: Config, duration: float | None = None, echo: Echo = print) -> dict:
    """Fast (rti) vs reference (ipopt) on cfg; returns the numbers as a JSON-friendly dict."""
    from .simulate import run

    cfg = _timed(cfg, duration)
    before = machine_speed()
    fast = run(cfg.with_overrides("mpc.solver=rti"))
    after = machine_speed()
    ref = run(cfg.with_overrides("mpc.solver=ipopt"))
    f_st = fast.solver.solve_time[1:] * 1e3  # the first step iterates to convergence
    f_work = f_st  # what the period holds (+ the preparation with split phases)
    if "preparation_time" in fast.solver.extra:
        f_work = f_st + np.asarray(fast.solver.extra["preparation_time"])[1 : f_st.size + 1] * 1e3
    r_st = ref.solver.solve_time[1:] * 1e3
    max_dq = float(np.abs(fast.trajectory.q - ref.trajectory.q).max())
    out = {
        "config": cfg.name,
        "steps": int(fast.solver.solve_time.size),
        "fast_p50_ms": float(np.percentile(f_st, 50)),
        "fast_p99_ms": float(np.percentile(f_st, 99)),
        "fast_max_ms": float(f_st.max()),
        "ref_p50_ms": float(np.percentile(r_st, 50)),
        "ref_p99_ms": float(np.percentile(r_st, 99)),
        "ratio": float(np.percentile(r_st, 50) / np.percentile(f_st, 50)),
        "max_dq": max_dq,
        **{f"fast_{k}": v for k, v in miss_counts(f_work, cfg.sim.dt * 1e3, fast).items()},
        "fast_rtf": float(fast.metrics["real_time_factor"]),
        "ref_rtf": float(ref.metrics["real_time_factor"]),
        "fast_failures": int(fast.metrics["n_solver_fail"]),
        "ref_failures": int(ref.metrics["n_solver_fail"]),
        "jit_used": bool(all(fast.solver.jit_used.values())),
        "machine_ms": [before, after],  # the machine's speed around the fast run
    }
    echo(
        f"benchmark: {cfg.name}, {out['steps']} steps of {cfg.sim.dt * 1e3:g} ms, "
        f"horizon {cfg.mpc.horizon}"
    )
    echo(
        f"  fast (rti, {cfg.mpc.qp_solver}):  p50 {out['fast_p50_ms']:.3f} ms  p99 "
        f"{out['fast_p99_ms']:.3f} ms  max {out['fast_max_ms']:.3f} ms  real-time factor "
        f"{out['fast_rtf']:.2f}  over Ts {out['fast_deadline_misses']}"
        + off_cpu_note({k[5:]: v for k, v in out.items() if k.startswith("fast_")})
    )
    echo(
        f"  reference (ipopt): p50 {out['ref_p50_ms']:.3f} ms  p99 {out['ref_p99_ms']:.3f} ms"
        f"  real-time factor {out['ref_rtf']:.2f}"
    )
    echo(f"  ratio (ref p50 / fast p50): {out['ratio']:.1f}")
    echo(
        f"  max |q_fast - q_ref|: {max_dq:.2e} rad; solver failures fast/ref: "
        f"{out['fast_failures']}/{out['ref_failures']}"
    )
    if not out["jit_used"]:
        echo(f"  note: the fast solver ran on CasADi's virtual machine ({fast.solver.jit_error})")
    return out


def _finite_or_none(v: float | None) -> float | None:
    """JSON has no NaN: 'not settled' becomes null."""
    return None if v is None or v != v else float(v)


def fast_row(
    cfg: Config,
    label: str,
    echo: Echo = print,
    duration: float | None = None,
    work_out: list | None = None,
) -> dict:
    """Solve-time statistics of one more configuration (fast solver only). ``work_out``: a
    list that gets the row's per-step work (steps - 1,) [ms] (what the period holds, from
    step 1: the numbers the row's misses count), for a comparison across runs
    (:func:`~flexjoint.experiments.target_runs.targets_over_runs`). ``machine_ms``: the machine's
    speed before and after the run (:func:`~flexjoint.experiments.deadlines.machine_speed`,
    [ms]), which tells a row run in a slow spell of the machine. ``period_p99_ms``,
    ``period_max_ms``: that per-step work's 99th percentile and maximum [ms]."""
    from .simulate import run

    cfg = _timed(cfg, duration)
    before = machine_speed()
    res = run(cfg)
    machine_ms = [before, machine_speed()]
    st = res.solver.solve_time[1:] * 1e3
    work = st  # what the period holds: the solve (+ the estimator, + the preparation)
    row = {
        "label": label,
        "config": cfg.name,
        "p50_ms": float(np.percentile(st, 50)),
        "p99_ms": float(np.percentile(st, 99)),
        "max_ms": float(st.max()),
        "rtf": float(res.metrics["real_time_factor"]),
        "failures": int(res.metrics["n_solver_fail"]),
        "settling_time": _finite_or_none(res.metrics["settling_time"]),
        "machine_ms": machine_ms,  # deadlines.machine_speed before and after the run [ms]
    }
    if "estimator" in res.extra:  # the estimator's work joins the controller's in the step
        step = st + np.asarray(res.extra["estimator"]["time"])[1 : st.size + 1] * 1e3
        work = step
        row["estimator_p50_ms"] = float(res.metrics["estimator_time_p50"] * 1e3)
        row.update(
            p50_ms=float(np.percentile(step, 50)),
            p99_ms=float(np.percentile(step, 99)),
            max_ms=float(step.max()),
        )
    pt = res.solver.extra.get("preparation_time")
    if pt is not None:  # split phases: the latency is the feedback, the period holds both
        prep = np.asarray(pt)[1 : st.size + 1] * 1e3
        ran = prep[prep > 0]
        row["prep_p50_ms"] = float(np.median(ran)) if ran.size else 0.0
        row["prep_max_ms"] = float(ran.max()) if ran.size else 0.0
        work = work + prep
    lt = res.learning.get("loop_time_s") if res.learning else None
    if lt is not None and len(lt):  # online learning: the loop's own part (observe, and the
        learn = np.asarray(lt)[1 : st.size + 1] * 1e3  # hand-over of a retrained model)
        row["learning_p50_ms"] = float(np.median(learn))
        row["learning_max_ms"] = float(learn.max())
        work = work + learn
    row.update(miss_counts(work, cfg.sim.dt * 1e3, res))
    # what the period holds at its 99th percentile and worst (since stop 42): the margin
    # left to the machine, which the count of misses shows only once it is gone
    row["period_p99_ms"] = float(np.percentile(work, 99))
    row["period_max_ms"] = float(work.max())
    if work_out is not None:
        work_out.append(np.array(work, dtype=float))
    bt = res.solver.extra.get("backoff_time")
    if bt is not None and np.any(bt > 0):
        row["propagation_p50_ms"] = float(np.median(bt[bt > 0]) * 1e3)
    bg = res.solver.extra.get("background_time")
    if bg is not None and np.any(bg > 0):  # the refresh thread's jobs (the second core)
        row["thread_p50_ms"] = float(np.median(bg[bg > 0]) * 1e3)
        row["thread_max_ms"] = float(bg.max() * 1e3)
    late = res.metrics.get("n_idle_late_pieces")
    if late is not None:  # an idle worker's pieces run whatever the room (behind their waits)
        row["idle_late_pieces"] = int(late)
    st_s = "not settled" if row["settling_time"] is None else f"{row['settling_time']:.3f} s"
    extra = (
        f"  propagation p50 {row['propagation_p50_ms']:.3f} ms"
        if "propagation_p50_ms" in row
        else ""
    )
    if "prep_p50_ms" in row:
        extra += (
            f"  (latency; preparation p50 {row['prep_p50_ms']:.3f} max "
            f"{row['prep_max_ms']:.3f} ms, over Ts: feedback + preparation)"
        )
    if "thread_p50_ms" in row:
        extra += f"  (thread p50 {row['thread_p50_ms']:.3f} max {row['thread_max_ms']:.3f} ms)"
    if "idle_late_pieces" in row:
        extra += f"  (idle worker: {row['idle_late_pieces']} pieces behind their waits)"
    if "estimator_p50_ms" in row:
        extra += f"  (estimator included: p50 {row['estimator_p50_ms']:.3f} ms)"
    note = (getattr(res, "provenance", None) or {}).get("realtime_wait_note")
    if note:  # spin_c asked for, spin run (no C kernel): said in the row and its line
        row["realtime_wait_note"] = str(note)
        extra += f"  (the wait ran as spin: {note})"
    note = (getattr(res, "provenance", None) or {}).get("realtime_priority_note")
    if note:  # SCHED_FIFO asked for and refused, or the kernel's real-time throttling on
        row["realtime_priority_note"] = str(note)
        extra += f"  ({note})"
    if "learning_p50_ms" in row:
        extra += (
            f"  (learning in the loop p50 {row['learning_p50_ms']:.3f} max "
            f"{row['learning_max_ms']:.3f} ms, in over Ts)"
        )
    echo(
        f"  {label:42s} p50 {row['p50_ms']:.3f} ms  p99 {row['p99_ms']:.3f} ms  max "
        f"{row['max_ms']:.3f} ms  real-time factor {row['rtf']:.2f}  settling {st_s}  "
        f"over Ts {row['deadline_misses']}{off_cpu_note(row)}{extra}"
    )
    return row


def refit_row(model: Path, echo: Echo = print, repeats: int = 21) -> dict:
    """Wall time of an online retrain: the fast Cholesky refit of the model's GP on its own
    training points (hyperparameters kept), median of ``repeats``."""
    from ..learning.gp_law import time_refit
    from ..learning.models import load_law

    law = load_law(model, "gp", max_points=200)
    t = time_refit(law, law.data.X, law.data.Y, repeats=repeats)
    label = f"online retrain ({law.n_points} points)"
    echo(f"  {label:34s} median {t * 1e3:.3f} ms (Cholesky refit, hyperparameters kept)")
    return {"label": label, "median_ms": t * 1e3}


__all__ = ["run_bench", "fast_row", "refit_row"]
