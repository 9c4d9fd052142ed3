"""Link references for trajectory tracking: q_ref(t) and its first four time derivatives.

Every reference is one CasADi expression of the time t, differentiated symbolically, so the
derivatives the flatness feedforward needs (the motor torque of an elastic joint depends on
the 4th derivative of the link position) are exact, not finite differences:

* ``rest_to_rest``: the case's q_start -> q_goal along s(tau), tau = (t - t_start) /
  move_time clipped to [0, 1]. Order 7 (s = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7):
  velocity, acceleration and jerk vanish at both ends (C3); the snap steps there (840 / T^4
  times the move), so the feedforward torque has a finite step. Order 9 makes the snap
  vanish too (C4: a continuous torque).
* ``chirp``: q_c + A e(t) sin(phi(t)) about the case's set point q_c = q_goal, the frequency
  swept linearly from f0 to f1 [Hz] over chirp_time (phi = 2 pi (f0 tau + (f1 - f0) tau^2 /
  (2 T))), the envelope e a C3 fade-in and fade-out of ``ramp`` seconds each (the reference
  starts and ends at rest at q_c; after chirp_time it stays there).
* ``circle`` / ``figure8`` (2R only): the tip along a circle of radius r about c, or the
  lemniscate of Gerono (x = r sin phi, y = (r/2) sin 2 phi), phi = 2 pi sigma(t) / period,
  with sigma a C3 time warp from rest (sigma' goes 0 -> 1 over ``ramp`` seconds); the joints
  by the analytic inverse kinematics of the 2R arm (elbow ``up``: q2 > 0, or ``down``).

:func:`reference_function` returns the CasADi Function t -> (q, q', q'', q''', q'''') of
shapes (n,) each [rad, rad/s, ...]; :func:`sample` evaluates it on a time grid.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

ORDERS = (7, 9)


def smoothstep(tau: Any, order: int = 7) -> Any:
    """The rest-to-rest profile s(tau) on [0, 1] (0 -> 1, vanishing derivatives at both ends
    up to order 3 (order 7) or 4 (order 9)); tau outside [0, 1] is clipped."""
    t = ca.fmin(ca.fmax(tau, 0), 1)
    if order == 7:
        return t**4 * (35 - 84 * t + 70 * t**2 - 20 * t**3)
    if order == 9:
        return t**5 * (126 - 420 * t + 540 * t**2 - 315 * t**3 + 70 * t**4)
    raise ValueError(f"order must be one of {ORDERS}, got {order}")


def _integrated_step(t: Any, T: float) -> Any:
    """sigma(t) = integral_0^t s7(u / T) du: 0 before 0, T (7 tau^5 - 14 tau^6 + 10 tau^7 -
    2.5 tau^8) on the ramp (tau = t / T), t - T/2 after it (sigma' = 1 there)."""
    tau = ca.fmin(ca.fmax(t / T, 0), 1)
    ramp = T * tau**5 * (7 - 14 * tau + 10 * tau**2 - 2.5 * tau**3)
    return ca.if_else(t > T, t - 0.5 * T, ramp)


def inverse_kinematics_2r(x: Any, y: Any, l1: float, l2: float, elbow: str = "up") -> Any:
    """(q1, q2) [rad] putting the 2R tip at (x, y) [m] (q1 from +x, q2 relative to link 1)."""
    c2 = (x**2 + y**2 - l1**2 - l2**2) / (2 * l1 * l2)
    q2 = ca.acos(c2) if elbow == "up" else -ca.acos(c2)
    q1 = ca.atan2(y, x) - ca.atan2(l2 * ca.sin(q2), l1 + l2 * ca.cos(q2))
    return ca.vertcat(q1, q2)


def forward_kinematics_2r(q: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Tip positions (T, 2) [m] of link angles q (T, 2) [rad]."""
    q = np.atleast_2d(q)
    a = q[:, 0]
    b = q[:, 0] + q[:, 1]
    return np.column_stack([l1 * np.cos(a) + l2 * np.cos(b), l1 * np.sin(a) + l2 * np.sin(b)])


def tip_path(ref: Any, t: Any) -> Any:
    """The planned tip position (2,) [m] of a circle / figure8 reference at time t."""
    phi = 2 * math.pi * _integrated_step(t, ref.ramp) / ref.period
    r = ref.radius
    cx, cy = ref.center
    if ref.kind == "circle":
        return ca.vertcat(cx + r * ca.cos(phi), cy + r * ca.sin(phi))
    return ca.vertcat(cx + r * ca.sin(phi), cy + 0.5 * r * ca.sin(2 * phi))


def link_expression(case: Any, t: Any, n: int, lengths: Any) -> Any:
    """q_ref(t) (n,) as a CasADi expression of the time t for a validated case with a
    reference (rest_to_rest: from its q_start to its q_goal; chirp: about its q_goal)."""
    ref = case.reference
    kind = ref.kind
    if kind == "rest_to_rest":
        s = smoothstep((t - ref.t_start) / ref.move_time, ref.order)
        q0, q1 = ca.DM(list(case.q_start)), ca.DM(list(case.q_goal))
        return q0 + s * (q1 - q0)
    if kind == "chirp":
        tau = ca.fmax(t - ref.t_start, 0)
        f0, f1, T = ref.f0, ref.f1, ref.chirp_time
        phase = 2 * math.pi * (f0 * tau + (f1 - f0) * tau**2 / (2 * T))
        env = smoothstep(tau / ref.ramp, 7) * smoothstep((T - tau) / ref.ramp, 7)
        return ca.DM(list(case.q_goal)) + ca.DM(list(ref.amplitude)) * env * ca.sin(phase)
    if kind in ("circle", "figure8"):
        if n != 2:
            raise ValueError("circle and figure8 references need a 2R arm")
        p = tip_path(ref, t)
        return inverse_kinematics_2r(p[0], p[1], float(lengths[0]), float(lengths[1]), ref.elbow)
    raise ValueError(f"unknown reference kind {kind!r}")


def reference_function(case: Any, n: int, lengths: Any) -> ca.Function:
    """CasADi Function t -> (q, dq, d2q, d3q, d4q), each (n,), of a case with a reference
    for an n-joint arm with link lengths ``lengths`` [m] (circle / figure8: 2R)."""
    t = ca.SX.sym("t")
    q = link_expression(case, t, n, lengths)
    ders = [q]
    for _ in range(4):
        ders.append(ca.jacobian(ders[-1], t))
    return ca.Function("q_ref", [t], ders, ["t"], ["q", "dq", "d2q", "d3q", "d4q"])


def sample(fn: ca.Function, t: np.ndarray) -> list[np.ndarray]:
    """The reference and its derivatives on the time grid t (T,): five arrays (T, n)."""
    t = np.asarray(t, dtype=float).reshape(-1)
    out = fn.map(t.size)(t.reshape(1, -1))
    return [np.asarray(o).T.copy() for o in out]


__all__ = [
    "path_start_and_reach",
    "reference_function",
    "sample",
    "smoothstep",
    "inverse_kinematics_2r",
    "forward_kinematics_2r",
    "tip_path",
    "ORDERS",
]


class _Case:
    """A case holding only a path reference (circle, figure8 need no set point)."""

    def __init__(self, reference: Any):
        self.reference = reference


def path_start_and_reach(ref: Any, lengths: Any, samples: int = 721) -> tuple[np.ndarray, float]:
    """(q at the path's start (2,) [rad], the largest |cos q2| along one lap) of a circle /
    figure8 reference: |cos q2| near 1 is the stretched (or folded) arm, a singularity."""
    l1, l2 = float(lengths[0]), float(lengths[1])
    t = ca.SX.sym("t")
    fn = ca.Function("tip", [t], [tip_path(ref, t)])
    ts = ref.ramp + np.linspace(0.0, ref.period, samples)
    P = np.asarray(fn.map(samples)(ts.reshape(1, -1)))
    c2 = (P[0] ** 2 + P[1] ** 2 - l1**2 - l2**2) / (2 * l1 * l2)
    q_fn = ca.Function("q0", [t], [link_expression(_Case(ref), t, 2, lengths)])
    q0 = np.asarray(q_fn(0.0)).reshape(-1)
    return q0, float(np.abs(c2).max())
