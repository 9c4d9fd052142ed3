"""The bench's rows with a GP (:mod:`flexjoint.experiments.bench`'s catalogue, its second
half): the offline 100-point GP on both designs, its sparse (SoR) twin, the online retrain's
own row, the online GP rows (retrains on a thread or in a process, the shared-kernel GP), the
zero-order rows (the GP's variance in the loop, 20 and 100 points, both designs), the
shared-kernel GP's worker rows and the paced rows. The models are found in ``results_dir``
or trained into ``tmp`` (:mod:`flexjoint.experiments.bench_models`). (Moved out of bench.py
at stop 38: the same rows, in the same order.)
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ..config import Config, load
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
from .bench_paced import PACED_LABELS, paced_rows
from .bench_rows import refit_row
from .deadlines import Echo


def gp_rows(
    add: Callable[..., None],
    taken: Callable[[str], bool],
    rows: list[dict],
    cfg: Config,
    root: Path,
    results_dir: Path,
    tmp: Path,
    echo: Echo,
    duration: float | None,
) -> None:
    """Add the GP rows, in the catalogue's order: ``add(config, label[, duration])`` runs
    a row that ``taken(label)`` lets through and appends it to ``rows`` (the online
    retrain's row is appended here); ``cfg``: the bench's config (the report design),
    ``root``: the packaged experiment configs; ``duration``: the rows' (None: each config's
    own)."""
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
    BG10 = ["mpc.background_refresh=10"]  # (after BACKGROUND's 7: L = hessian_refresh)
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
        # the interleaved row paced (stop 39): unpaced, the retrain's 10 steps of delay pass
        # in 3-4 ms of wall time, against the child's 2.2-4.9 ms for a refit, its set point
        # and its reply, and a late reply is waited for at the hand-over (0.4-1.2 ms, the
        # row's steps over Ts); on the wall clock, as on a robot, the 10 steps are 10 ms.
        # Its twin with the retrain process pinned to the other CPU (the control thread's
        # CPU kept to itself)
        (
            "online GP near-limit shared, chained+background interleaved, retrain process, "
            "paced (spin_c)",
            [*BACKGROUND, *INTERLEAVED, RETRAIN_PROCESS, *PACED, *SPIN_C],
        ),
        (
            "online GP near-limit shared, chained+background interleaved, retrain process, "
            "paced (spin_c), pinned",
            [*BACKGROUND, *INTERLEAVED, RETRAIN_PROCESS, *PACED, *SPIN_C, *PINNED],
        ),
        # L = hessian_refresh (stop 42): each job from the take-up's preparation, its 8
        # pieces over the 9 periods after it, one a period; with L = 7 over 6 periods, two
        # in some (the gradient step and two pieces: 0.75-0.86 ms, against 0.62-0.67)
        (
            "online GP near-limit shared, chained+background 10 interleaved, retrain process, "
            "paced (spin_c)",
            [*BACKGROUND, *BG10, *INTERLEAVED, RETRAIN_PROCESS, *PACED, *SPIN_C],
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
                gp_row([*sets, "mpc.split_phases=true"], f"zero-order GP {size}, {design}, split")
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


__all__ = ["gp_rows"]
