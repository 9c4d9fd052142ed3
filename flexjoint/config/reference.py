"""The trajectory a case may track (``case.reference``): its config section and the checks
that tie it to the case and the robot (flexjoint.model.reference builds the trajectory)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from .schema import Context, Vec, broadcast, spec

REFERENCE_KINDS = ("rest_to_rest", "chirp", "circle", "figure8")
REFERENCE_FIELDS: dict[str, dict[str, Any]] = {  # each kind's parameters and their defaults
    "rest_to_rest": {"t_start": 0.1, "move_time": 1.0, "order": 7},
    "chirp": {"t_start": 0.1, "amplitude": 0.01, "f0": 0.5, "f1": 7.0, "chirp_time": 4.0,
              "ramp": 0.5},
    "circle": {"center": (1.2, 0.6), "radius": 0.2, "period": 2.0, "ramp": 0.5, "elbow": "up"},
    "figure8": {"center": (1.2, 0.6), "radius": 0.2, "period": 4.0, "ramp": 0.5, "elbow": "up"},
}  # fmt: skip


@dataclass(frozen=True)
class ReferenceConfig:
    """A link reference to track (flexjoint.model.reference): ``rest_to_rest`` from the case's
    q_start to its q_goal; ``chirp`` about the case's q_goal (the run starts at rest there);
    ``circle`` / ``figure8`` of the 2R tip (the run starts at rest on the path: the case's
    q_start and q_goal follow from it). Each kind takes its own parameters (the others must be
    left out); missing ones get the kind's defaults (REFERENCE_FIELDS)."""

    kind: Literal["rest_to_rest", "chirp", "circle", "figure8"] = "rest_to_rest"
    t_start: float | None = spec(
        None, omit_if_none=True, ge=0, le=600, unit="s", doc="when the motion starts"
    )
    move_time: float | None = spec(
        None, omit_if_none=True, gt=0, le=600, unit="s", doc="rest_to_rest: its duration"
    )
    order: int | None = spec(
        None, omit_if_none=True, ge=7, le=9, doc="rest_to_rest: polynomial order, 7 or 9"
    )
    amplitude: Vec | None = spec(
        None, omit_if_none=True, ge=0, le=math.pi, per_joint=True, unit="rad", doc="chirp"
    )
    f0: float | None = spec(
        None, omit_if_none=True, gt=0, le=100, unit="Hz", doc="chirp: start frequency"
    )
    f1: float | None = spec(
        None, omit_if_none=True, gt=0, le=100, unit="Hz", doc="chirp: end frequency"
    )
    chirp_time: float | None = spec(
        None, omit_if_none=True, gt=0, le=600, unit="s", doc="chirp: sweep duration"
    )
    ramp: float | None = spec(
        None,
        omit_if_none=True,
        gt=0,
        le=60,
        unit="s",
        doc="chirp: fade in and out; circle, figure8: the time warp from rest",
    )
    center: tuple[float, ...] | None = spec(
        None, omit_if_none=True, ge=-100, le=100, unit="m", doc="circle, figure8: [x, y]"
    )
    radius: float | None = spec(None, omit_if_none=True, gt=0, le=100, unit="m")
    period: float | None = spec(
        None, omit_if_none=True, gt=0, le=600, unit="s", doc="circle, figure8: one lap"
    )
    elbow: Literal["up", "down"] | None = spec(
        None, omit_if_none=True, doc="circle, figure8: up (q2 > 0) or down"
    )


def resolve_reference(ref: ReferenceConfig, n: int, ctx: Context) -> ReferenceConfig:
    """The kind's parameters only, the missing ones set to the kind's defaults."""
    allowed = REFERENCE_FIELDS[ref.kind]
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(ref):
        if f.name == "kind":
            continue
        v = getattr(ref, f.name)
        if v is not None and f.name not in allowed:
            raise ctx.error(
                f"case.reference.{f.name}",
                f"not a parameter of a {ref.kind} reference; it takes {', '.join(allowed)}",
            )
        if v is None and f.name in allowed:
            changes[f.name] = allowed[f.name]
    ref = dataclasses.replace(ref, **changes) if changes else ref
    ref = broadcast(ref, n, ctx, "case.reference")
    r: Any = ref  # every parameter of its kind is set now
    if r.kind == "rest_to_rest" and r.order not in (7, 9):
        raise ctx.error("case.reference.order", f"must be 7 or 9; got {r.order}")
    if r.kind == "chirp":
        if r.f1 < r.f0:
            raise ctx.error("case.reference.f1", f"must be >= f0 = {r.f0:g} Hz")
        if 2 * r.ramp > r.chirp_time:
            raise ctx.error(
                "case.reference.ramp",
                f"fade in + fade out (2 x {r.ramp:g} s) exceed chirp_time = {r.chirp_time:g} s",
            )
    if r.kind in ("circle", "figure8"):
        if n != 2:
            raise ctx.error("case.reference.kind", f"{r.kind} needs a 2R arm (n_links = {n})")
        if len(r.center) != 2:
            raise ctx.error("case.reference.center", "expected [x, y] in metres")
    return ref


REACH_MARGIN = 0.02  # the path keeps |cos q2| <= 1 - this (away from the stretched arm)


def reference_case(case: Any, robot: Any, given: set, ctx: Context) -> Any:
    """The case of a reference: chirp about q_goal (q_start = q_goal), circle / figure8 from
    their path (q_start = q_goal = the joints at the path's start); given q_start / q_goal
    must agree with what the reference implies."""
    ref = case.reference
    assert ref is not None
    if ref.kind == "rest_to_rest":
        return case
    if ref.kind == "chirp":
        want_start, want_goal = case.q_goal, case.q_goal
    else:
        from ..model.reference import path_start_and_reach

        try:
            q0, c2 = path_start_and_reach(ref, robot.length)
        except ValueError as e:
            raise ctx.error("case.reference.radius", str(e)) from None
        if c2 > 1 - REACH_MARGIN:
            raise ctx.error(
                "case.reference.radius",
                f"the path leaves the arm's workspace (cos q2 reaches {c2:.3g}; links "
                f"{robot.length[0]:g} + {robot.length[1]:g} m): move center or shrink radius",
                other="case.reference.center",
            )
        want_start = want_goal = tuple(float(v) for v in q0)
        if "q_goal" in given and not np.allclose(case.q_goal, want_goal, rtol=0, atol=1e-9):
            raise ctx.error(
                "case.q_goal",
                f"a {ref.kind} reference starts the arm on its path, at "
                f"{[round(v, 6) for v in want_goal]} rad; leave q_start and q_goal out",
            )
    if "q_start" in given and not np.allclose(case.q_start, want_start, rtol=0, atol=1e-9):
        raise ctx.error(
            "case.q_start",
            f"a {ref.kind} reference starts at rest at {[round(v, 6) for v in want_start]} rad; "
            "leave q_start out",
        )
    return dataclasses.replace(case, q_start=want_start, q_goal=want_goal)


__all__ = [
    "ReferenceConfig",
    "REFERENCE_FIELDS",
    "REFERENCE_KINDS",
    "resolve_reference",
    "reference_case",
]
