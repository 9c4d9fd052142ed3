"""The extended Kalman filter's CasADi Functions (:class:`~flexjoint.control.estimator.
KalmanEstimator`): the prediction model with its Jacobian in one Function
(:func:`ekf_function`), and the filter's two halves as SX Functions for compiled code
(:func:`ekf_step_functions`). Moved out of :mod:`.estimator` at stop 39: the same code.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


def ekf_function(F: ca.Function, name: str = "ekf_model") -> ca.Function:
    """(x (4n,), u (n,), p) -> (x+ (4n,), A = dx+/dx (4n, 4n), dense) of a step Function F."""
    x = ca.SX.sym("x", F.size1_in(0))
    u = ca.SX.sym("u", F.size1_in(1))
    p = ca.SX.sym("p", F.size1_in(2))
    xn = F(x, u, p)
    return ca.Function(
        name, [x, u, p], [xn, ca.densify(ca.jacobian(xn, x))], ["x", "u", "p"], ["xnext", "A"]
    )


def ekf_step_functions(
    F: ca.Function, n: int, Q: np.ndarray, r: np.ndarray
) -> tuple[ca.Function, ca.Function]:
    """The filter's two halves as SX Functions, for compiled code (one call each):
    ``ekf_correct`` (x (4n,), P (4n, 4n), y (2n,)) -> (x, P) the Joseph-form measurement
    update with R = diag(r), and ``ekf_predict`` (x, P, u (n,), p) -> (F(x, u, p), A P A' + Q)
    symmetrised. The same algebra as the numpy path of :class:`KalmanEstimator` (the
    innovation solve symbolic instead of LAPACK's Cholesky: equal to rounding)."""
    nx, m = 4 * n, 2 * n
    x, y = ca.SX.sym("x", nx), ca.SX.sym("y", m)
    P = ca.SX.sym("P", nx, nx)
    H = ca.DM.eye(nx)[:m, :]
    R = ca.DM(np.diag(np.asarray(r, dtype=float)))
    S = P[:m, :m] + R
    S = 0.5 * (S + S.T)
    Kt = ca.solve(S, P[:m, :])  # K' = S^-1 H P
    xc = x + ca.mtimes(Kt.T, y - x[:m])
    IKH = ca.DM.eye(nx) - ca.mtimes(Kt.T, H)
    Pc = ca.mtimes([IKH, P, IKH.T]) + ca.mtimes([Kt.T, R, Kt])
    correct = ca.Function("ekf_correct", [x, P, y], [xc, Pc])
    u, p = ca.SX.sym("u", n), ca.SX.sym("p", F.size1_in(2))
    xn = F(x, u, p)
    A = ca.jacobian(xn, x)
    Pn = ca.mtimes([A, P, A.T]) + ca.DM(Q)
    predict = ca.Function("ekf_predict", [x, P, u, p], [xn, 0.5 * (Pn + Pn.T)])
    return correct, predict


__all__ = ["ekf_function", "ekf_step_functions"]
