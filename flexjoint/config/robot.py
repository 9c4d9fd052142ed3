"""The robot section of an experiment: the planar nR arm (report Table 1) and the elastic
law of its joints, for the plant (an analytic law) or the predictor (also a GP or NN model
file, with an optional analytic prior). :func:`validate_robot` and :func:`resolve_law` are
the checks every robot passes, whatever config file it comes from (experiment, learning).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from .schema import Context, Vec, broadcast, spec

MAX_GP_POINTS = 5000  # GP training points / solver slots: the dense m x m solve stays ~1 s


@dataclass(frozen=True)
class _LawParameters:
    """The parameters of the analytic laws (flexjoint.model.elastic); each law takes its own
    (the others must be left out) and the missing ones get the law's defaults."""

    law: str = "cubic"
    k1: Vec | None = spec(
        None,
        omit_if_none=True,
        gt=0,
        per_joint=True,
        unit="Nm/rad",
        doc="cubic, hardening: "
        "linear stiffness; harmonic_drive: slope below t1; backlash: slope "
        "outside the dead zone",
    )
    k2: Vec | None = spec(
        None,
        omit_if_none=True,
        ge=0,
        per_joint=True,
        doc="cubic, hardening: cubic stiffness "
        "[Nm/rad^3]; harmonic_drive: slope between t1 and t2 [Nm/rad]",
    )
    k3: Vec | None = spec(
        None,
        omit_if_none=True,
        gt=0,
        per_joint=True,
        unit="Nm/rad",
        doc="harmonic_drive: slope above t2 (the rated stiffness)",
    )
    t1: Vec | None = spec(
        None,
        omit_if_none=True,
        gt=0,
        per_joint=True,
        unit="Nm",
        doc="harmonic_drive: first break torque",
    )
    t2: Vec | None = spec(
        None,
        omit_if_none=True,
        gt=0,
        per_joint=True,
        unit="Nm",
        doc="harmonic_drive: second break torque",
    )
    b: Vec | None = spec(
        None,
        omit_if_none=True,
        gt=0,
        per_joint=True,
        unit="rad",
        doc="backlash: half width of the dead zone",
    )
    k_in: Vec | None = spec(
        None,
        omit_if_none=True,
        gt=0,
        per_joint=True,
        unit="Nm/rad",
        doc="backlash: slope inside the dead zone",
    )
    smooth: float | None = spec(
        None,
        omit_if_none=True,
        gt=0,
        le=1,
        doc="harmonic_drive, backlash: width of the "
        "smoothed breaks, a fraction of the first break deflection",
    )


@dataclass(frozen=True)
class PriorConfig(_LawParameters):
    """An analytic law that a residual GP corrects: prediction = prior(z) + GP(z)."""

    law: Literal["cubic", "hardening", "harmonic_drive", "backlash"] = "cubic"


@dataclass(frozen=True)
class ElasticConfig(_LawParameters):
    """An elastic-torque law: analytic (``cubic``: psi = k1 z + k2 z^3 per joint, report eq.
    38; ``hardening``; ``harmonic_drive``; ``backlash``: see flexjoint.model.elastic) or
    learned (``gp`` / ``nn``: a model file written by ``flexjoint train``; with ``prior``, the
    GP learns the residual of an analytic law)."""

    law: Literal["cubic", "hardening", "harmonic_drive", "backlash", "gp", "nn"] = "cubic"
    model: str | None = spec(
        None, omit_if_none=True, doc="model file for law gp/nn (relative to the config)"
    )
    n_points: int | None = spec(
        None,
        omit_if_none=True,
        ge=0,
        doc="use the first n training points (gp); 0: "
        "the prior alone (with the model's hyperparameters)",
    )
    subset_seed: int | None = spec(
        None,
        omit_if_none=True,
        ge=0,
        doc="gp with n_points: take a random subset of the model's training points (this "
        "seed) instead of the first n",
    )
    max_points: int | None = spec(
        None,
        omit_if_none=True,
        ge=1,
        le=MAX_GP_POINTS,
        doc="gp: parameter slots of the solver (default: the points used); equal slots let "
        "runs with different data share one compiled solver",
    )
    prior: PriorConfig | None = spec(
        None,
        omit_if_none=True,
        doc="gp: the analytic law the GP's residual is "
        "added to (must be the one the model was trained with)",
    )
    structure: Literal["full", "per_joint"] | None = spec(
        None,
        omit_if_none=True,
        doc="gp: which of the model file's GPs (none: its primary one): full psi(z) or "
        "per_joint psi_i(z_i), one 1-D GP per joint (cheaper kernels, no coupling)",
    )
    sparse: int | None = spec(
        None,
        omit_if_none=True,
        ge=1,
        le=MAX_GP_POINTS,
        doc="gp: a subset-of-regressors GP on this many inducing points (farthest-first of "
        "the training inputs): all the data's mean at the cost of a small GP",
    )


@dataclass(frozen=True)
class RobotConfig:
    """Planar nR arm with elastic joints under gravity (report Table 1)."""

    n_links: int = spec(2, ge=1, le=12, doc="number of links n")
    mass: Vec = spec(1.0, gt=0, per_joint=True, unit="kg")
    length: Vec = spec(1.0, gt=0, per_joint=True, unit="m")
    com: Vec = spec(0.4, ge=0, per_joint=True, unit="m", doc="CoM distance from the joint")
    inertia: Vec = spec(1.0, ge=0, per_joint=True, unit="kg m^2", doc="link Izz about the CoM")
    motor_inertia: Vec = spec(1.0, gt=0, per_joint=True, unit="kg m^2", doc="B, rotor Izz")
    motor_mass: Vec = spec(0.0, ge=0, per_joint=True, unit="kg", doc="rotor mass at joint i")
    damping_link: Vec = spec(10.0, ge=0, per_joint=True, unit="Nm s/rad")
    damping_motor: Vec = spec(10.0, ge=0, per_joint=True, unit="Nm s/rad")
    gravity: float = spec(9.81, ge=0, unit="m/s^2", doc="along -y")
    elastic: ElasticConfig = spec(factory=ElasticConfig)


_PARAMETER_FIELDS = ("k1", "k2", "k3", "t1", "t2", "b", "k_in", "smooth")


def resolve_law(e: Any, n: int, ctx: Context, path: str) -> Any:
    """An ElasticConfig / PriorConfig with its law's parameters only, the missing ones set to
    the law's defaults (so the resolved text shows what runs), broadcast to n joints."""
    from ..model.laws import LAW_PARAMETERS

    allowed = LAW_PARAMETERS[e.law]
    changes = {}
    for name in _PARAMETER_FIELDS:
        v = getattr(e, name)
        if v is not None and name not in allowed:
            takes = ", ".join(allowed) or "no parameters (its numbers are in the model file)"
            raise ctx.error(f"{path}.{name}", f"not a parameter of law {e.law}; it takes {takes}")
        if v is None and name in allowed:
            changes[name] = allowed[name]
    e = broadcast(dataclasses.replace(e, **changes) if changes else e, n, ctx, path)
    if e.law == "harmonic_drive":
        for i, (t1, t2) in enumerate(zip(e.t1, e.t2)):
            if t1 >= t2:
                raise ctx.error(
                    f"{path}.t1",
                    f"joint {i + 1}: t1 = {t1:g} Nm must be below t2 = {t2:g} Nm",
                    other=f"{path}.t2",
                )
    return e


def validate_robot(robot: RobotConfig, ctx: Context, path: str = "robot") -> RobotConfig:
    """The checks every robot passes, whatever the entry point (experiment, learning config,
    ``build_robot``): per-joint lengths, an analytic plant law, CoM within its link."""
    from ..model.laws import ANALYTIC_LAWS

    robot = broadcast(robot, robot.n_links, ctx, path)
    if robot.elastic.law not in ANALYTIC_LAWS:
        raise ctx.error(
            f"{path}.elastic.law",
            f"the plant needs an analytic law: allowed: {', '.join(ANALYTIC_LAWS)}",
        )
    robot = dataclasses.replace(
        robot, elastic=resolve_law(robot.elastic, robot.n_links, ctx, f"{path}.elastic")
    )
    for i, (length, d) in enumerate(zip(robot.length, robot.com)):
        if d > length:
            raise ctx.error(
                f"{path}.com",
                f"CoM distance {d:g} m of link {i + 1} exceeds its length {length:g} m",
                other=f"{path}.length",
            )
    return robot


__all__ = [
    "MAX_GP_POINTS",
    "PriorConfig",
    "ElasticConfig",
    "RobotConfig",
    "resolve_law",
    "validate_robot",
]
