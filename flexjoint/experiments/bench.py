"""Benchmark: the fast RTI solver against the converged IPOPT reference, same closed loop.

Every row runs in one process, one after the other, so their timings compare on the same
machine state. Prints per-step solve-time statistics, their ratio, the real-time factor and
the largest link-position difference between the two closed loops; then more rows of the fast
solver (exact RTI, the near-limit design, the GP predictor). The default configs ship with the
package (:func:`~flexjoint.experiments.bench_models.packaged_configs`), so ``flexjoint bench``
works from any installation, and its GP rows find or train their models there. This
module is the catalogue (which rows, with which configs); a row's measurement is in
:mod:`flexjoint.experiments.bench_rows` (its functions are looked up here, by name), the
option sets of the rows in :mod:`flexjoint.experiments.bench_options`, the paced rows in
:mod:`flexjoint.experiments.bench_paced`.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any

from ..config import Config
from .bench_models import gp_model_for_bench, packaged_configs, shared_model_for_bench
from .bench_options import (
    BACKGROUND,
    CHAINED,
    COMPILED,
    EVERY,
    IDLE,
    INTERLEAVED,
    LAPACK,
    PACED,
    PINNED,
    PROCESS,
    RETRAIN_PROCESS,
    SPIN_C,
    THREAD,
)
from .bench_paced import PACED_LABELS, paced_rows, spin_c_label
from .bench_rows import fast_row, refit_row, run_bench
from .deadlines import (
    Echo,
    deadline_check,
    machine_stalls,
    miss_counts,
    with_deadline_check,
    work_check,
)
from .results import machine_info
from .targets import RECOMMENDED


def bench_command(
    cfg: Config,
    duration: float | None = None,
    extra: bool = True,
    echo: Echo = print,
    results_dir: Path = Path("results"),
    only: tuple[str, ...] = (),
    targets: bool = False,
    step_work: dict[str, list] | None = None,
) -> dict[str, Any]:
    """The body of ``flexjoint bench``: the fast-vs-reference rows of ``cfg``, then (with
    ``extra``) exact RTI, the near-limit design and the 100-point GP; ``only``: of those,
    the rows whose label holds one of these strings (any case; the first row always runs,
    as the baseline); ``targets``: of those, only the targets' recommended rows
    (:data:`~flexjoint.experiments.targets.RECOMMENDED`); ``step_work``: a dict that gets,
    per recommended row (label), this run's per-step work [ms] appended (``flexjoint bench
    --repeat K``: the worst period at best over the runs, :func:`targets_over_runs`). The
    summary carries its ``provenance`` (the config, versions, git revision, time and the
    machine). Leaves no files."""
    from ..config import ConfigError, load
    from ..io.h5 import FileFormatError
    from .results import provenance

    prov = provenance(  # (the config text, versions, git revision, time, the machine)
        cfg.text, seed=cfg.sim.seed, config_source=str(cfg.source), bench_extra=extra,
        bench_only=list(only), bench_targets=targets, **machine_info(),
    )  # fmt: skip
    probe = [machine_stalls(dt=cfg.sim.dt)]
    summary = run_bench(cfg, duration=duration, echo=echo)
    summary["provenance"] = prov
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

    def taken(label: str) -> bool:  # by ``only`` and ``targets``
        if targets and label not in RECOMMENDED:
            return False
        return not wanted or any(t in label.lower() for t in wanted)

    def add(c: Config, label: str, dur: float | None = duration) -> None:
        """The row of config c (over ``dur``; None: the config's own duration)."""
        if not taken(label):
            return
        if step_work is None or label not in RECOMMENDED:
            rows.append(fast_row(c, label, echo, dur))
            return
        sink: list = []
        rows.append(fast_row(c, label, echo, dur, sink))
        step_work.setdefault(label, []).extend(sink)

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
        # + the refresh's condensing in C (control/condense_kernel.c)
        add(
            cfg.with_overrides("mpc.hessian_refresh=1", *EVERY, *COMPILED),
            "exact RTI, every step prepared, compiled condensing",
        )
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
            (
                "3R arm, background interleaved, compiled condensing",
                [*EVERY, *BACKGROUND, *INTERLEAVED, *COMPILED],
            ),
            # the job's pieces only in the paced loop's waits (stop 36; the recommended
            # row's twin, "3R arm, background, paced (spin_c), pinned")
            (
                "3R arm, background idle, paced (spin_c), pinned",
                [*EVERY, *BACKGROUND, *IDLE, *PACED, *PINNED, *SPIN_C],
            ),
            (
                "3R arm, background 10 idle, paced (spin_c), pinned",
                [*EVERY, "mpc.background_refresh=10", *IDLE, *PACED, *PINNED, *SPIN_C],
            ),
        ):
            add(load(root / "3r_nominal.yaml", sets), label)
        # issue 13's "p99 <= 1 ms at N = 100" (2R, report design, horizon 100: 200 inputs):
        # every step prepared (each refresh's 4-9 ms in its period), the refresh on a worker
        # thread 9 periods ahead with the condensing in C, and the same paced (spin)
        n100 = ["mpc.horizon=100", *EVERY]
        bg9 = [*n100, "mpc.background_refresh=9", *COMPILED]
        # + the worker's second solve at the loop's plan 3 periods before each take-up
        resolved = [*bg9, *PACED, "mpc.background_resolve=true"]
        bg9_label = "2R, N = 100, background 9, compiled condensing"
        for label, sets in (
            ("2R, N = 100, every step prepared", n100),
            (bg9_label, bg9),
            (f"{bg9_label}, paced (spin)", [*bg9, *PACED]),
            (f"{bg9_label}, paced (spin), pinned", [*bg9, *PACED, *PINNED]),
            (f"{bg9_label}, paced (spin), re-solved", resolved),
            (f"{bg9_label}, paced (spin_c), re-solved", [*resolved, *SPIN_C]),  # (the wait in C)
            # L = hessian_refresh: each job from the take-up's preparation, a period more
            (
                "2R, N = 100, background 10, compiled condensing, paced (spin_c), re-solved",
                [*resolved, *SPIN_C, "mpc.background_refresh=10"],
            ),
            (  # (stop 36: the job's pieces only in the paced loop's waits; no second solve)
                "2R, N = 100, background 10 idle, compiled condensing, paced (spin_c), pinned",
                [*n100, "mpc.background_refresh=10", *COMPILED, *IDLE, *PACED, *PINNED, *SPIN_C],
            ),
        ):
            add(cfg.with_overrides(*sets), label)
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
            (  # + the refresh on a worker thread, its condensing in C (stop 32)
                "online GP near-limit shared, chained+background, compiled, retrain process",
                [*BACKGROUND, *COMPILED, RETRAIN_PROCESS],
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
                if size == "100" and design == "report":  # + its pieces in C and LAPACK
                    gp_row(
                        [*sets, *EVERY, *BACKGROUND, *INTERLEAVED, *COMPILED, *LAPACK],
                        "zero-order GP 100, report, background interleaved, compiled + lapack",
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
        BG_10 = ["mpc.background_refresh=10"]  # (L = hessian_refresh)
        shared_rows: tuple[tuple[str, list[str]], ...] = (
            ("offline GP 100 shared, near-limit, every, chained", [*EVERY, *CHAINED]),
            (  # the refresh on a worker thread, its condensing in C (stop 32)
                "offline GP 100 shared, near-limit, chained+background, compiled",
                [*EVERY, *CHAINED, *BACKGROUND, *COMPILED],
            ),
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
            (  # + the refresh's condensing and factorisation in C, LAPACK's transform
                "zero-order GP 100 shared, near-limit, chained+background interleaved, "
                "compiled + lapack",
                [*zo, *EVERY, *CHAINED, *BACKGROUND, *INTERLEAVED, *COMPILED, *LAPACK],
            ),
            (  # the refresh on a worker thread, its condensing in C (stop 32)
                "zero-order GP 100 shared, near-limit, chained+background, compiled",
                [*zo, *EVERY, *CHAINED, *BACKGROUND, *COMPILED],
            ),
            # the two worker-thread rows with the threads pinned apart (stop 34: their misses
            # at the job's first periods, the control thread off its CPU)
            (
                "offline GP 100 shared, near-limit, chained+background, compiled, pinned",
                [*EVERY, *CHAINED, *BACKGROUND, *COMPILED, *PINNED],
            ),
            (
                "zero-order GP 100 shared, near-limit, chained+background, compiled, pinned",
                [*zo, *EVERY, *CHAINED, *BACKGROUND, *COMPILED, *PINNED],
            ),
            # ... with their condensing in a worker process (its own interpreter lock; the
            # factorisation stays on the helper thread). Stop 36, `bench --only` these and the
            # worker-thread rows `--repeat 3`: steps over Ts offline 2 / 3 / 1 against 1 / 1 /
            # 0, zero-order 15 / 14 / 3 against 0 / 0 / 0 (unpaced, the job 1.0-1.9 ms p50
            # against the thread's 0.5-1.4: a late job is waited for at its take-up)
            (
                "offline GP 100 shared, near-limit, chained+background process, compiled",
                [*EVERY, *CHAINED, *BACKGROUND, *PROCESS, *COMPILED],
            ),
            (
                "zero-order GP 100 shared, near-limit, chained+background process, compiled",
                [*zo, *EVERY, *CHAINED, *BACKGROUND, *PROCESS, *COMPILED],
            ),
            # paced as on a robot (stop 36): the worker thread's rows, and their twins with
            # the job's pieces only in the control thread's waits for its sample instants
            # (IDLE), also with L = 10 (ten waits for a job, not seven)
            (
                "offline GP 100 shared, near-limit, chained+background, compiled, paced (spin_c), "
                "pinned",
                [*EVERY, *CHAINED, *BACKGROUND, *COMPILED, *PACED, *PINNED, *SPIN_C],
            ),
            (
                "offline GP 100 shared, near-limit, chained+background idle, compiled, paced "
                "(spin_c), pinned",
                [*EVERY, *CHAINED, *BACKGROUND, *IDLE, *COMPILED, *PACED, *PINNED, *SPIN_C],
            ),
            (
                "offline GP 100 shared, near-limit, chained+background 10 idle, compiled, paced "
                "(spin_c), pinned",
                [*EVERY, *CHAINED, *BG_10, *IDLE, *COMPILED, *PACED, *PINNED, *SPIN_C],
            ),
            (
                "zero-order GP 100 shared, near-limit, chained+background, compiled, paced "
                "(spin_c), pinned",
                [*zo, *EVERY, *CHAINED, *BACKGROUND, *COMPILED, *PACED, *PINNED, *SPIN_C],
            ),
            (
                "zero-order GP 100 shared, near-limit, chained+background idle, compiled, paced "
                "(spin_c), pinned",
                [*zo, *EVERY, *CHAINED, *BACKGROUND, *IDLE, *COMPILED, *PACED, *PINNED, *SPIN_C],
            ),
            (
                "zero-order GP 100 shared, near-limit, chained+background 10 idle, compiled, "
                "paced (spin_c), pinned",
                [*zo, *EVERY, *CHAINED, *BG_10, *IDLE, *COMPILED, *PACED, *PINNED, *SPIN_C],
            ),
        )
        taken_shared = [(label, more) for label, more in shared_rows if taken(label)]
        if taken_shared:
            shared = shared_model_for_bench(results_dir, tmp, echo)
            for label, more in taken_shared:
                gp_row([near_limit, f"scenario.predictor.model={shared.resolve()}", *more], label)
        # the same, paced (PACED): the background rows as a robot would run them
        if any(taken(label) for label in PACED_LABELS):
            small_m = gp_model_for_bench(results_dir, tmp, echo, "small")
            rows_p = paced_rows(cfg, root, model, small_m, near_limit, zo, online, duration)
            for label, c, dur in rows_p:
                if taken(label):
                    add(c, label, dur)
    except (ConfigError, FileFormatError) as e:
        echo(f"  (extra rows skipped: {e})")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    summary["rows"] = rows
    probe.append(machine_stalls(dt=cfg.sim.dt))
    return with_deadline_check(summary, echo)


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
    "paced_rows",
    "spin_c_label",
    "PACED_LABELS",
]
