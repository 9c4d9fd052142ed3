"""The bench's paced rows (:data:`~flexjoint.experiments.bench_options.PACED`: on the wall
clock with a busy wait, as on a robot): the background variant of each target's rows, their
twins with the threads pinned apart and, of those, with the wait in C
(:func:`paced_rows`, built by :func:`flexjoint.experiments.bench.bench_command`; their
labels without building them, for ``--only``: :data:`PACED_LABELS`)."""

from __future__ import annotations

from pathlib import Path

from ..config import Config
from .bench_options import (
    BACKGROUND,
    CHAINED,
    COMPILED,
    EVERY,
    PACED,
    PINNED,
    RETRAIN_PROCESS,
    SPIN_C,
)


def paced_rows(
    cfg: Config,
    root: Path,
    model: Path,
    small: Path,
    near_limit: str,
    zo: list[str],
    online: list[str],
    duration: float | None = None,
) -> list[tuple[str, Config, float | None]]:
    """The paced rows (PACED: on the wall clock with a busy wait) as (label, config, duration):
    the background variant of each target's rows (the report design's on the bench's own
    config ``cfg``, as its unpaced rows), for :func:`~.bench.bench_command`; :data:`PACED_LABELS`
    lists their labels. ``model`` / ``small``: the 100- and 20-point GPs; ``online``: the
    online rows' --set items, whose model item is replaced by ``small`` (the full GP)."""
    from ..config import load

    gp = f"scenario.predictor.model={model.resolve()}"
    zo20 = [f"scenario.predictor.model={small.resolve()}", *zo]
    zo100 = [gp, *zo]
    bg = [*EVERY, *BACKGROUND, *PACED]
    on = [f"scenario.predictor.model={small.resolve()}" if i.startswith(
        "scenario.predictor.model=") else i for i in online]  # fmt: skip
    gp_cfg = root / "case1_offline_gp_rich.yaml"
    rows: list[tuple[str, Config, float | None]] = [
        ("report design, background, paced (spin)", cfg.with_overrides(*bg), duration),
        # (its own duration, as its unpaced rows)
        ("near-limit design, background, paced (spin)",
         load(root / "case1_nominal_near_limit.yaml", bg), None),
        ("3R arm, background, paced (spin)", load(root / "3r_nominal.yaml", bg), duration),
        ("exact RTI, every step prepared, compiled condensing, paced (spin)",
         cfg.with_overrides("mpc.hessian_refresh=1", *EVERY, *COMPILED, *PACED), duration),
    ]  # fmt: skip
    on_gp = (  # the rows on the GP study config (label, --set items)
        ("offline GP 100, background, paced (spin)", [gp, *bg]),
        ("offline GP 100, near-limit, chained+background, paced (spin)",
         [near_limit, gp, *CHAINED, *bg]),
    )  # fmt: skip
    rows += [(label, load(gp_cfg, sets), duration) for label, sets in on_gp]
    online_sets = [*on, *BACKGROUND, RETRAIN_PROCESS, *PACED]
    rows.append(
        ("online GP near-limit, chained+background, retrain process, paced (spin)",
         load(root / "case1_nominal.yaml", online_sets), duration)
    )  # fmt: skip
    zero_order = (
        ("zero-order GP 20, report, background, paced (spin)", [*zo20, *bg]),
        ("zero-order GP 20, near-limit, chained+background, paced (spin)",
         [near_limit, *zo20, *CHAINED, *bg]),
        ("zero-order GP 100, report, background, paced (spin)", [*zo100, *bg]),
        ("zero-order GP 100, near-limit, chained+background, paced (spin)",
         [near_limit, *zo100, *CHAINED, *bg]),
    )  # fmt: skip
    rows += [(label, load(gp_cfg, sets), duration) for label, sets in zero_order]
    # their twins with the threads pinned apart (PINNED), after them: the rows above as before
    rows += [(f"{label}, pinned", c.with_overrides(*PINNED), d) for label, c, d in list(rows)]
    # and the pinned ones' twins with the wait in C (SPIN_C), after them
    rows += [
        (spin_c_label(label), c.with_overrides(*SPIN_C), d)
        for label, c, d in list(rows)
        if label.endswith(", pinned")
    ]
    return rows


def spin_c_label(label: str) -> str:
    """A paced row's label with the wait in C (SPIN_C): "paced (spin)" -> "paced (spin_c)"."""
    return label.replace("paced (spin)", "paced (spin_c)")


# (paced_rows' labels, without building their configs: --only's filter)
PACED_LABELS: tuple[str, ...] = (
    "report design, background, paced (spin)",
    "near-limit design, background, paced (spin)",
    "3R arm, background, paced (spin)",
    "exact RTI, every step prepared, compiled condensing, paced (spin)",
    "offline GP 100, background, paced (spin)",
    "offline GP 100, near-limit, chained+background, paced (spin)",
    "online GP near-limit, chained+background, retrain process, paced (spin)",
    "zero-order GP 20, report, background, paced (spin)",
    "zero-order GP 20, near-limit, chained+background, paced (spin)",
    "zero-order GP 100, report, background, paced (spin)",
    "zero-order GP 100, near-limit, chained+background, paced (spin)",
)
PACED_LABELS += tuple(f"{label}, pinned" for label in PACED_LABELS)  # (their twins)
PACED_LABELS += tuple(spin_c_label(lab) for lab in PACED_LABELS if lab.endswith(", pinned"))


__all__ = ["paced_rows", "spin_c_label", "PACED_LABELS"]
