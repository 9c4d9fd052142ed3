"""Benchmark: the fast RTI solver against the converged IPOPT reference, same closed loop.

Every row runs in one process, one after the other, so their timings compare on the same
machine state. Prints per-step solve-time statistics, their ratio, the real-time factor and
the largest link-position difference between the two closed loops; then more rows of the fast
solver (exact RTI, the near-limit design, the GP predictor). The default configs ship with the
package (:func:`packaged_configs`), so ``flexjoint bench`` works from any installation.
"""

from __future__ import annotations

import shutil
import tempfile
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config
from .deadlines import (
    Echo,
    deadline_check,
    machine_stalls,
    miss_counts,
    off_cpu_note,
    with_deadline_check,
    work_check,
)

EVERY = ["mpc.split_phases=true", "mpc.prepare_every_step=true"]  # every step prepared
# + a refresh's rollout on a second thread, beside the gradient step of the same preparation
# (unpaced: on this VM a loop that sleeps to each sample instant, sim.realtime, ran its
# preparations 15-25 % slower, cold caches after each sleep)
THREAD = ["mpc.refresh_thread=true"]
CHAINED = ["mpc.stage_jacobians=chained"]  # the law's Jacobian once per evaluation
BACKGROUND = ["mpc.background_refresh=7"]  # the whole refresh on a worker, 7 periods ahead
PROCESS = ["mpc.background_worker=process"]  # ... its condensing in a worker process
INTERLEAVED = ["mpc.background_worker=interleaved"]  # ... in pieces on the control thread
RETRAIN_PROCESS = "scenario.online.retrain_worker=process"  # online retrains in a process


def packaged_configs() -> Path:
    """The ``configs/`` folder shipped with the package."""
    return Path(str(resources.files("flexjoint") / "configs"))


def _timed(cfg: Config, duration: float | None) -> Config:
    return cfg if duration is None else cfg.with_overrides(f"sim.duration={duration!r}")


def run_bench(cfg: Config, duration: float | None = None, echo: Echo = print) -> dict:
    """Fast (rti) vs reference (ipopt) on cfg; returns the numbers as a JSON-friendly dict."""
    from .simulate import run

    cfg = _timed(cfg, duration)
    fast = run(cfg.with_overrides("mpc.solver=rti"))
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
    }
    echo(
        f"benchmark: {cfg.name}, {out['steps']} steps of {cfg.sim.dt * 1e3:g} ms, "
        f"horizon {cfg.mpc.horizon}"
    )
    echo(
        f"  fast (rti, {cfg.mpc.qp_solver}):  p50 {out['fast_p50_ms']:.3f} ms  p99 "
        f"{out['fast_p99_ms']:.3f} ms  max {out['fast_max_ms']:.3f} ms  real-time factor "
        f"{out['fast_rtf']:.2f}  over Ts {out['fast_deadline_misses']}"
        + off_cpu_note({"off_cpu_misses": out.get("fast_off_cpu_misses", 0)})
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


def fast_row(cfg: Config, label: str, echo: Echo = print, duration: float | None = None) -> dict:
    """Solve-time statistics of one more configuration (fast solver only)."""
    from .simulate import run

    cfg = _timed(cfg, duration)
    res = run(cfg)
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
    bt = res.solver.extra.get("backoff_time")
    if bt is not None and np.any(bt > 0):
        row["propagation_p50_ms"] = float(np.median(bt[bt > 0]) * 1e3)
    bg = res.solver.extra.get("background_time")
    if bg is not None and np.any(bg > 0):  # the refresh thread's jobs (the second core)
        row["thread_p50_ms"] = float(np.median(bg[bg > 0]) * 1e3)
        row["thread_max_ms"] = float(bg.max() * 1e3)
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
    if "estimator_p50_ms" in row:
        extra += f"  (estimator included: p50 {row['estimator_p50_ms']:.3f} ms)"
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


def gp_model_for_bench(
    results_dir: Path, tmp: Path, echo: Echo = print, name: str = "rich"
) -> Path:
    """The GP model ``name`` (rich: 100 points, small: 20) of the report's study:
    ``results_dir``/models/<name>.h5, or trained now in ``tmp`` (which the caller removes)."""
    from ..learning.commands import collect, train

    p = Path(results_dir) / "models" / f"{name}.h5"
    if p.exists():
        return p
    root = packaged_configs() / "learning"
    echo(f"  (no {p}: collecting and training the {name} GP in a temporary folder)")
    collect(root / f"collect_{name}.yaml", tmp / f"{name}_data.h5", quiet=True)
    train(root / "train.yaml", tmp / f"{name}_data.h5", tmp / f"{name}.h5", quiet=True)
    return tmp / f"{name}.h5"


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


def bench_command(
    cfg: Config,
    duration: float | None = None,
    extra: bool = True,
    echo: Echo = print,
    results_dir: Path = Path("results"),
    only: tuple[str, ...] = (),
) -> dict[str, Any]:
    """The body of ``flexjoint bench``: the fast-vs-reference rows of ``cfg``, then (with
    ``extra``) exact RTI, the near-limit design and the 100-point GP; ``only``: of those,
    the rows whose label holds one of these strings (any case; the first row always runs,
    as the baseline). Leaves no files."""
    from ..config import ConfigError, load
    from ..io.h5 import FileFormatError

    probe = [machine_stalls(dt=cfg.sim.dt)]
    summary = run_bench(cfg, duration=duration, echo=echo)
    summary["machine_stalls"] = probe
    if not extra:
        return with_deadline_check(summary, echo)
    echo("more rows (fast solver only):")
    from .simulate import run

    # a short unreported warm-up: the row right after IPOPT ran up to 1.6x slower than the same
    # config later in the run (seen on the exact-RTI pair below, in 2 of 6 runs)
    try:
        run(cfg.with_overrides("sim.duration=0.2"))
    except ConfigError:  # a config that needs a longer run: no warm-up, the rows still run
        pass
    wanted = [t.lower() for t in only]

    rows: list[dict] = []

    def taken(label: str) -> bool:  # by ``only``
        return not wanted or any(t in label.lower() for t in wanted)

    def add(c: Config, label: str, dur: float | None = duration) -> None:
        """The row of config c (over ``dur``; None: the config's own duration)."""
        if taken(label):
            rows.append(fast_row(c, label, echo, dur))

    root = packaged_configs() / "experiments"
    tmp = Path(tempfile.mkdtemp(prefix="flexjoint-bench-"))
    try:
        # the gradient steps prepared too: at the measurement only the QP
        add(cfg.with_overrides(*EVERY), "report design, every step prepared")
        # + the refresh in pieces in the periods' slack (its gradient steps are cheap)
        add(
            cfg.with_overrides(*EVERY, *BACKGROUND, *INTERLEAVED),
            "report design, background interleaved",
        )
        add(cfg.with_overrides("mpc.hessian_refresh=1"), "exact RTI (Hessian every step)")
        # the baseline of the row above: DAQP factorises H itself
        add(
            cfg.with_overrides("mpc.hessian_refresh=1", "mpc.qp_factorization=daqp"),
            "exact RTI, DAQP factorises H",
        )
        add(
            cfg.with_overrides("mpc.hessian_refresh=1", "mpc.split_phases=true"),
            "exact RTI, split phases",
        )
        # + the refresh's QP solved once at the predicted state
        add(cfg.with_overrides("mpc.hessian_refresh=1", *EVERY), "exact RTI, every step prepared")
        add(
            load(root / "case1_nominal_near_limit.yaml"),
            "near-limit design (30 x 10 ms, RK4)",
            None,
        )
        add(
            load(root / "case1_nominal_near_limit.yaml", ["mpc.split_phases=true"]),
            "near-limit design, split phases",
            None,
        )
        # the gradient steps prepared too: the latency is the QP's
        add(
            load(root / "case1_nominal_near_limit.yaml", EVERY),
            "near-limit design, every step prepared",
            None,
        )
        add(
            load(root / "case1_nominal_near_limit.yaml", [*EVERY, *BACKGROUND, *INTERLEAVED]),
            "near-limit design, background interleaved",
            None,
        )
        for label, sets in (  # issue 13: the 3R arm (90 inputs at N = 30), plain and prepared
            ("3R arm (N = 30)", []),
            ("3R arm, every step prepared", EVERY),
            ("3R arm, background", [*EVERY, *BACKGROUND]),
            ("3R arm, background interleaved", [*EVERY, *BACKGROUND, *INTERLEAVED]),
        ):
            add(load(root / "3r_nominal.yaml", sets), label)
        # tracking (issue 15): the fast circle, exact state and 17-bit encoders + EKF
        circle = [f"case={packaged_configs() / 'cases' / 'track_circle_fast.yaml'}"]
        enc = ["sim.sensors={counts_per_rev: 131072}"]
        for label, sets in (
            ("tracking circle, report design", circle),
            ("tracking circle + encoders + EKF", [*circle, *enc]),
            (
                "tracking circle + EKF, near-limit",
                [f"mpc={packaged_configs() / 'mpc' / 'near_limit.yaml'}", *circle, *enc],
            ),
        ):
            add(cfg.with_overrides(sets), label)
        model = gp_model_for_bench(results_dir, tmp, echo=echo)
        gp_cfg = load(
            root / "case1_offline_gp_rich.yaml", [f"scenario.predictor.model={model.resolve()}"]
        )
        add(gp_cfg, "offline GP, 100 points")
        add(gp_cfg.with_overrides(*EVERY), "offline GP 100, every step prepared")
        add(
            gp_cfg.with_overrides(*EVERY, *BACKGROUND, *INTERLEAVED),
            "offline GP 100, background interleaved",
        )
        near_limit = f"mpc={packaged_configs() / 'mpc' / 'near_limit.yaml'}"  # (a section:
        # first in the items, which the ones after it refine)

        def gp_row(sets: list[str], label: str) -> None:  # the rows on the GP study config
            add(load(root / "case1_offline_gp_rich.yaml", sets), label)

        nl_gp = [near_limit, f"scenario.predictor.model={model.resolve()}"]
        for label, more in (  # issue 13's "near-limit design, GP 100 points"
            ("offline GP 100, near-limit", []),
            ("offline GP 100, near-limit, every step", EVERY),
            ("offline GP 100, near-limit, every, chained", [*EVERY, *CHAINED]),
            ("offline GP 100, near-limit, chained+background", [*EVERY, *CHAINED, *BACKGROUND]),
            (
                "offline GP 100, near-limit, chained+background process",
                [*EVERY, *CHAINED, *BACKGROUND, *PROCESS],
            ),
            (
                "offline GP 100, near-limit, chained+background interleaved",
                [*EVERY, *CHAINED, *BACKGROUND, *INTERLEAVED],
            ),
        ):
            gp_row([*nl_gp, *more], label)
        # the same data as a subset-of-regressors GP on 30 inducing points
        add(
            gp_cfg.with_overrides("scenario.predictor.sparse=30"),
            "offline GP, SoR 30 of 100 points",
        )
        if taken("online retrain"):
            rows.append(refit_row(model, echo))
        # issue 13's "online GP near-limit, retrains included": 10 retrains from the 20-point
        # GP (120 slots), off the control path (taken up 10 steps later: a forked process's
        # retrain, woken 1-2 ms after its submission, took 2.2-4.9 ms; at 5 steps the loop
        # waited for it), on a thread and in a process
        online_rows: tuple[tuple[str, list[str]], ...] = (
            ("online GP near-limit, chained, retrain thread", []),
            ("online GP near-limit, chained, retrain process", [RETRAIN_PROCESS]),
            (
                "online GP near-limit, chained+background, retrain process",
                [*BACKGROUND, RETRAIN_PROCESS],
            ),
            (
                "online GP near-limit, chained+background interleaved, retrain process",
                [*BACKGROUND, *INTERLEAVED, RETRAIN_PROCESS],
            ),
        )
        taken_online = [(label, more) for label, more in online_rows if taken(label)]
        small = gp_model_for_bench(results_dir, tmp, echo, "small") if taken_online else None
        online = [
            f"scenario={packaged_configs() / 'scenarios' / 'online_gp.yaml'}",
            near_limit,
            f"scenario.predictor.model={small.resolve() if small else ''}",
            "scenario.online.retrain_delay=10",
            *EVERY,
            *CHAINED,
        ]
        for label, more in taken_online:
            add(load(root / "case1_nominal.yaml", [*online, *more]), label)
        # the same with the 20-point GP of one kernel for both outputs (train.gp.shared_kernel):
        # each kernel value computed once in the NMPC's expression and in every retrain
        online_shared = (
            ("online GP near-limit shared, chained, retrain process", [RETRAIN_PROCESS]),
            (
                "online GP near-limit shared, chained+background interleaved, retrain process",
                [*BACKGROUND, *INTERLEAVED, RETRAIN_PROCESS],
            ),
        )
        taken_shared_online = [(label, more) for label, more in online_shared if taken(label)]
        if taken_shared_online:
            small_shared = shared_model_for_bench(results_dir, tmp, echo, "small", 20)
            online[2] = f"scenario.predictor.model={small_shared.resolve()}"
            for label, more in taken_shared_online:
                add(load(root / "case1_nominal.yaml", [*online, *more]), label)
        # the GP's variance in the loop: zero-order tightening of a link limit on joint 1
        # (5 mrad above q_d) and of the terminal box, 20- and 100-point GPs, both designs
        zo = ["mpc.uncertainty.mode=zero_order", "mpc.link_limits.upper=[0.7904, 3.1416]"]
        for size, m in (
            ("20", gp_model_for_bench(results_dir, tmp, echo, "small")),
            ("100", model),
        ):
            for design in ("report", "near-limit"):
                sets = [f"scenario.predictor.model={m.resolve()}", *zo]
                if design == "near-limit":
                    sets.insert(0, near_limit)
                gp_row(sets, f"zero-order GP {size}, {design}")
                if size == "20" and design == "near-limit":  # the propagation prepared
                    gp_row(
                        [*sets, "mpc.split_phases=true"], f"zero-order GP {size}, {design}, split"
                    )
                # every step prepared: the GP's cost leaves the latency
                gp_row([*sets, *EVERY], f"zero-order GP {size}, {design}, every step")
                if not (size == "100" and design == "near-limit"):  # (its rows: below)
                    # + the refresh in pieces in the periods' slack
                    gp_row(
                        [*sets, *EVERY, *BACKGROUND, *INTERLEAVED],
                        f"zero-order GP {size}, {design}, background interleaved",
                    )
                if size == "100" and design == "near-limit":
                    for label, more in (
                        (
                            "zero-order GP 100 SoR 30, near-limit, every",
                            ["scenario.predictor.sparse=30"],
                        ),
                        ("zero-order GP 100, near-limit, thread", THREAD),  # the refresh's rollout
                        # on a second thread; then the GP's Jacobian formed once per evaluation
                        ("zero-order GP 100, near-limit, chained", CHAINED),
                        ("zero-order GP 100, near-limit, chained+thread", [*CHAINED, *THREAD]),
                        # the whole refresh on the worker (control/background.py)
                        (
                            "zero-order GP 100, near-limit, chained+background",
                            [*CHAINED, *BACKGROUND],
                        ),
                        (
                            "zero-order GP 100, near-limit, chained+background process",
                            [*CHAINED, *BACKGROUND, *PROCESS],
                        ),
                        (
                            "zero-order GP 100, near-limit, chained+background interleaved",
                            [*CHAINED, *BACKGROUND, *INTERLEAVED],
                        ),
                    ):
                        gp_row([*sets, *EVERY, *more], label)
        # the same data with one kernel for both outputs (train.gp.shared_kernel): each
        # kernel value computed once in the NMPC's expression
        shared_rows: tuple[tuple[str, list[str]], ...] = (
            ("offline GP 100 shared, near-limit, every, chained", [*EVERY, *CHAINED]),
            ("zero-order GP 100 shared, near-limit, every step", [*zo, *EVERY]),
            ("zero-order GP 100 shared, near-limit, chained", [*zo, *EVERY, *CHAINED]),
            (
                "zero-order GP 100 shared, near-limit, chained+background",
                [*zo, *EVERY, *CHAINED, *BACKGROUND],
            ),
            (
                "zero-order GP 100 shared, near-limit, chained+background process",
                [*zo, *EVERY, *CHAINED, *BACKGROUND, *PROCESS],
            ),
            (
                "zero-order GP 100 shared, near-limit, chained+background interleaved",
                [*zo, *EVERY, *CHAINED, *BACKGROUND, *INTERLEAVED],
            ),
        )
        taken_shared = [(label, more) for label, more in shared_rows if taken(label)]
        if taken_shared:
            shared = shared_model_for_bench(results_dir, tmp, echo)
            for label, more in taken_shared:
                gp_row([near_limit, f"scenario.predictor.model={shared.resolve()}", *more], label)
    except (ConfigError, FileFormatError) as e:
        echo(f"  (extra rows skipped: {e})")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    summary["rows"] = rows
    probe.append(machine_stalls(dt=cfg.sim.dt))
    return with_deadline_check(summary, echo)


def shared_model_for_bench(
    results_dir: Path, tmp: Path, echo: Echo = print, name: str = "rich", size: int = 100
) -> Path:
    """The ``size``-point GP of the study's dataset ``name`` (rich, small) with one kernel for
    both outputs (``train.gp.shared_kernel``), trained now in ``tmp`` (under a second) from
    ``results_dir``/data/<name>.h5 (collected in ``tmp`` first when missing)."""
    from ..learning.commands import collect, train

    root = packaged_configs() / "learning"
    data = Path(results_dir) / "data" / f"{name}.h5"
    if not data.exists():
        data = tmp / f"{name}_data.h5"
        if not data.exists():
            collect(root / f"collect_{name}.yaml", data, quiet=True)
    out = tmp / f"{name}_shared.h5"
    echo(f"  (training the {size}-point GP with one kernel for both outputs: about a second)")
    sets = ["train.gp.shared_kernel=true", "train.compare_structures=false"]
    sets.append(f"train.sizes=[{size}]")
    train(root / "train.yaml", data, out, sets, quiet=True)  # (the full GP alone)
    return out


__all__ = [
    "run_bench",
    "fast_row",
    "bench_command",
    "deadline_check",
    "work_check",
    "miss_counts",
    "machine_stalls",
    "packaged_configs",
    "gp_model_for_bench",
    "shared_model_for_bench",
]
