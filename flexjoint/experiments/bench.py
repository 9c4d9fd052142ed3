"""Benchmark: the fast RTI solver against the converged IPOPT reference, same closed loop.

Every row runs in one process, one after the other, so their timings compare on the same
machine state. Prints per-step solve-time statistics, their ratio, the real-time factor and
the largest link-position difference between the two closed loops; then more rows of the fast
solver (exact RTI, the near-limit design, the GP predictor). The default configs ship with the
package (:func:`~flexjoint.experiments.bench_models.packaged_configs`), so ``flexjoint bench``
works from any installation, and its GP rows find or train their models there. This
module is the catalogue (which rows, with which configs); a row's measurement is in
:mod:`flexjoint.experiments.bench_rows` (its functions are looked up here, by name), the
option sets of the rows in :mod:`flexjoint.experiments.bench_options`, the rows with a GP
in :mod:`flexjoint.experiments.bench_gp`, the paced rows in
:mod:`flexjoint.experiments.bench_paced`.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..config import Config
from .bench_gp import gp_rows
from .bench_models import gp_model_for_bench, packaged_configs, shared_model_for_bench
from .bench_options import (
    BACKGROUND,
    COMPILED,
    EVERY,
    IDLE,
    INTERLEAVED,
    PACED,
    PINNED,
    SPIN_C,
    with_fifo_twins,
)
from .bench_paced import PACED_LABELS, paced_rows, spin_c_label
from .bench_rows import fast_row, run_bench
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
    --repeat K``: the worst period at best over the runs,
    :func:`~flexjoint.experiments.target_runs.targets_over_runs`). The
    summary carries its ``provenance`` (the config, versions, git revision, time and the
    machine). Leaves no files. An ``only`` text that no row's label holds (of the
    recommended rows with ``targets``) raises ConfigError before any row runs."""
    from .results import provenance

    prov = provenance(  # (the config text, versions, git revision, time, the machine)
        cfg.text, seed=cfg.sim.seed, config_source=str(cfg.source), bench_extra=extra,
        bench_only=list(only), bench_targets=targets, **machine_info(),
    )  # fmt: skip
    tmp = Path(tempfile.mkdtemp(prefix="flexjoint-bench-"))  # (models trained once, for both
    try:  # passes over the catalogue)
        if only and extra:  # an --only text that names no row: an error before any row runs
            _check_only(only, _labels(cfg, results_dir, tmp, echo, duration), targets)
        return _bench_rows(cfg, duration, extra, echo, results_dir, only, targets, step_work,
                           prov, tmp)  # fmt: skip
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def bench_repeated(
    cfg: Config,
    repeat: int = 1,
    duration: float | None = None,
    extra: bool = True,
    echo: Echo = print,
    only: tuple[str, ...] = (),
    targets: bool = False,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """``flexjoint bench --repeat K``: :func:`bench_command` K times, one after the other,
    with the targets over the runs printed (K > 1,
    :func:`~flexjoint.experiments.target_runs.targets_over_runs`). Returns the
    runs' summaries and the JSON summary: one run's as it is, else {runs, targets_over_runs}."""
    from .target_runs import print_targets_over_runs, targets_over_runs

    runs = []
    step_work: dict[str, list] = {}  # (per recommended row, each run's per-step work)
    for i in range(repeat):
        if repeat > 1:
            echo(f"== bench run {i + 1} of {repeat}")
        runs.append(
            bench_command(
                cfg,
                duration=duration,
                extra=extra,
                echo=echo,
                only=only,
                targets=targets,
                step_work=step_work,
            )  # fmt: skip
        )
    if repeat == 1:  # (the JSON as it always was: one run's summary)
        return runs, runs[0]
    agg = targets_over_runs(runs, step_work, cfg.sim.dt * 1e3)
    print_targets_over_runs(agg, echo)
    return runs, {"runs": runs, "targets_over_runs": agg}


def _bench_rows(
    cfg: Config,
    duration: float | None,
    extra: bool,
    echo: Echo,
    results_dir: Path,
    only: tuple[str, ...],
    targets: bool,
    step_work: dict[str, list] | None,
    prov: dict,
    tmp: Path,
) -> dict[str, Any]:
    """:func:`bench_command`'s runs: the baseline, the warm-up and the extra rows it takes
    (``tmp``: its temporary folder, removed by the caller)."""
    from ..config import ConfigError
    from ..io.h5 import FileFormatError
    from .machine_tasks import busiest_others, task_times

    tasks0, t0 = task_times(), time.perf_counter()  # (the machine's other tasks meanwhile)
    probe = [machine_stalls(dt=cfg.sim.dt)]
    summary = run_bench(cfg, duration=duration, echo=echo)
    summary["provenance"] = prov
    summary["machine_stalls"] = probe

    def others() -> None:  # the machine's other tasks over the rows (Linux)
        summary["machine_others"] = {"seconds": time.perf_counter() - t0,
                                     "tasks": busiest_others(tasks0, task_times())}  # fmt: skip

    if not extra:
        others()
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

    try:
        _catalogue(add, taken, rows, cfg, results_dir, tmp, echo, duration)
    except (ConfigError, FileFormatError) as e:
        echo(f"  (extra rows skipped: {e})")
    summary["rows"] = rows
    probe.append(machine_stalls(dt=cfg.sim.dt))
    others()
    return with_deadline_check(summary, echo)


def _catalogue(
    add: Callable[..., None],
    taken: Callable[[str], bool],
    rows: list[dict],
    cfg: Config,
    results_dir: Path,
    tmp: Path,
    echo: Echo,
    duration: float | None,
) -> None:
    """The bench's extra rows, in their order: ``add(config, label[, duration])`` for each
    (which runs it where ``taken(label)``), ``taken`` asked first where a row needs more
    than its config (a model trained, a row of its own appended to ``rows``); the GP rows
    by :func:`~.bench_gp.gp_rows`. ``tmp``: the bench's temporary folder (models trained
    there once, for both passes of :func:`bench_command`). Each recommended row is followed
    by its twin with the control thread at SCHED_FIFO
    (:func:`~.bench_options.with_fifo_twins`)."""
    from ..config import load

    add, taken = with_fifo_twins(add, taken)
    root = packaged_configs() / "experiments"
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
        # the job's pieces only in the paced loop's waits (stop 36; the twins of
        # "3R arm, background, paced (spin_c), pinned", the recommended row until stop 40)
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
    gp_rows(add, taken, rows, cfg, root, results_dir, tmp, echo, duration)


def _labels(
    cfg: Config, results_dir: Path, tmp: Path, echo: Echo, duration: float | None
) -> list[str]:
    """Every extra row's label, in order, from a pass of :func:`_catalogue` that runs no row
    (the rows' configs are built, the GP models found or trained into ``tmp``); empty where
    a row's config cannot be built (the bench's own pass then says so)."""
    from ..config import ConfigError
    from ..io.h5 import FileFormatError

    offered: list[str] = []

    def taken(label: str) -> bool:
        offered.append(label)
        return False

    def add(c: Config, label: str, dur: float | None = None) -> None:
        taken(label)

    try:
        _catalogue(add, taken, [], cfg, results_dir, tmp, echo, duration)
    except (ConfigError, FileFormatError):
        return []
    return offered


def _check_only(only: tuple[str, ...], offered: list[str], targets: bool) -> None:
    """An ``--only`` text that no row's label holds (of the recommended rows with
    ``targets``) is the user's mistake, not a row that met its targets: ConfigError, so the
    command says so in one line and exits 2 (its summary not written), rather than passing
    its check on the baseline alone."""
    if not offered:  # (the catalogue could not be listed: the bench's pass says why)
        return
    labels = [lab for lab in dict.fromkeys(offered) if not targets or lab in RECOMMENDED]
    for text in only:
        if not any(text.lower() in lab.lower() for lab in labels):
            some = "; ".join(repr(lab) for lab in labels[:: max(1, len(labels) // 3)][:3])
            kind = "recommended row's" if targets else "row's"
            from ..config import ConfigError

            raise ConfigError(
                "--only", "", f"{text!r}: no {kind} label holds it (any case; such as {some})"
            )


__all__ = [
    "run_bench",
    "bench_repeated",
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
