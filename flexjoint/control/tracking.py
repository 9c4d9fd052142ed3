"""Trajectory tracking: the reference and its feedforward on the control grid, per step.

:func:`build_tracking` samples a link reference (:mod:`flexjoint.model.reference`) and its
flatness feedforward (:mod:`flexjoint.model.flatness`, with the controller's own model) once,
before the run, on the half-period grid t_i = i Ts / 2 up to the end of the run plus one
horizon. At control step k, :meth:`Tracking.apply` writes into the problem, by index only:

* X_ref[:, j] = x_ref(t_k + (j + 1) dt_pred): the state reference of x_{j+1};
* T_ff[:, j] = tau_ref(t_k + (j + 1/2) dt_pred): the torque added to the plan's u_j, sampled
  at the middle of its interval (a zero-order hold of the midpoint torque is second-order
  accurate; the interval's start would lag by half an interval: 1e-3 rad on the study's moves);
* tau_ff = tau_ref(t_k + Ts / 2): the feedforward added to the applied correction u_0;
* x_ref_now = x_ref(t_k), and with ``bound_on: total`` the per-interval torque bounds.

The plan U stays the correction tau_MPC around the feedforward, so the cost's smoothing and
input weight act on the correction. dt_pred must be a whole number of control periods.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Tracking:
    """The sampled reference. X (M, 4n) and tau (M, n) on the grid t_i = i dt / 2 [s];
    m: control periods per prediction interval; N: horizon."""

    X: np.ndarray
    tau: np.ndarray
    m: int
    N: int

    def covers(self, k: int) -> bool:
        """The grid holds step k's whole window (a run of ``steps`` covers k <= steps)."""
        return 2 * k + 2 * self.m * self.N <= self.X.shape[0] - 1

    def apply(self, prob: Any, k: int) -> None:
        """Write step k's references into ``prob`` (a Problem), in place (strided slices of
        the grid: the samples of one step are 2m apart)."""
        i, s = 2 * k, 2 * self.m
        prob.X_ref[:] = self.X[i + s : i + s * (self.N + 1) : s].T
        prob.T_ff[:] = self.tau[i + self.m : i + self.m + s * self.N : s].T
        prob.tau_ff[:] = self.tau[i + 1]
        prob.x_ref_now[:] = self.X[i]
        if prob.bound_total:  # (into the arrays: no temporaries; the same subtractions)
            u_max = prob.u_max
            neg = -u_max
            np.subtract(neg, prob.T_ff.T, out=prob.stage_lb)
            np.subtract(u_max, prob.T_ff.T, out=prob.stage_ub)
            np.subtract(neg, prob.tau_ff, out=prob.u_lb)
            np.subtract(u_max, prob.tau_ff, out=prob.u_ub)


def sample_reference(case: Any, robot: Any, law: Any, t: np.ndarray, p: Any = None):
    """(q_ref derivatives [5 x (T, n)], X_ref (T, 4n), tau_ref (T, n)) of a case with a
    reference on the times t (T,) [s] with the model robot + law (parameters p)."""
    from ..model.flatness import feedforward
    from ..model.reference import reference_function, sample

    fn = reference_function(case, robot.n, robot.params.length)
    Q = sample(fn, t)
    X, tau = feedforward(robot, law, Q, p)
    return Q, X, tau


def build_tracking(
    case: Any, robot: Any, law: Any, p: Any, dt: float, dt_pred: float, N: int, steps: int
) -> Tracking:
    """The Tracking of a case with a reference for a run of ``steps`` control periods dt with a
    horizon of N intervals dt_pred (a whole number of dt)."""
    m = int(round(dt_pred / dt))
    if m < 1 or abs(m * dt - dt_pred) > 1e-9 * dt_pred:
        raise ValueError(f"dt_pred = {dt_pred:g} s is not a whole number of periods {dt:g} s")
    M = 2 * (steps + m * N) + 2
    t = np.arange(M) * (dt / 2)
    _, X, tau = sample_reference(case, robot, law, t, p)
    return Tracking(X=X, tau=tau, m=m, N=N)


__all__ = ["Tracking", "build_tracking", "sample_reference"]
