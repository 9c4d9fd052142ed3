"""Set-point equilibrium, linearisation and the LQR terminal weight.

* ``theta_equilibrium``: theta_d with g(q_d) + psi(q_d - theta_d) = 0 (report eq. 41-42; the
  report solves the cubic analytically, we solve per joint for any monotone law and fall back
  to a damped Newton solve for coupled learned laws).
* ``linearize``: A, B of a discrete step function at (x, u).
* ``dlqr_terminal``: S from the discrete algebraic Riccati equation (report eq. 25).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.linalg
import scipy.optimize


class EquilibriumError(RuntimeError):
    pass


def theta_equilibrium(robot, q_d, law, p=None) -> np.ndarray:
    """theta_d (n,) [rad] holding the link at rest at q_d (n,) under ``law`` (with parameter
    vector ``p``, default ``law.params()``)."""
    q_d = np.asarray(q_d, dtype=float).reshape(-1)
    if q_d.size != robot.n:
        raise ValueError(f"q_d must have {robot.n} entries, got {q_d.size}")
    target = -robot.gravity(q_d)  # psi(z) must equal -g(q_d)
    if hasattr(law, "invert") and p is None:
        z = law.invert(target)
    else:
        z = _solve_psi(law, target, robot.n, p)
    return q_d - z


def _solve_psi(law, target: np.ndarray, n: int, p=None) -> np.ndarray:
    """Solve psi(z) = target for z (n,) with a Jacobian-based root finder."""
    zs = ca.SX.sym("z", n)
    p = law.params() if p is None else np.asarray(p, dtype=float)
    expr = law.casadi(zs, ca.DM(p))
    F = ca.Function("F", [zs], [expr - ca.DM(target), ca.jacobian(expr, zs)])

    def fun(z):
        r, J = F(z)
        return np.asarray(r).reshape(-1), np.asarray(J)

    # initial guess: one Newton step from z = 0 (also right when the target is ~0, e.g. an
    # arm hanging or standing vertically, where hybr cannot size a first step from |z0|)
    r0, J0 = fun(np.zeros(n))
    try:
        z0 = -np.linalg.solve(J0, r0)
    except np.linalg.LinAlgError:
        z0 = np.zeros(n)
    scale = max(1.0, float(np.abs(target).max()))
    # 1e-6 Nm of torque is 1e-9 rad of deflection at K1 = 1e3; a learned law's own rounding
    # floor is 1e-10 .. 1e-8 Nm (the GP's dual weights cancel), so tighter is not meaningful
    tol = 1e-6 * scale
    if np.abs(fun(z0)[0]).max() <= tol:
        return z0
    sol = scipy.optimize.root(fun, z0, jac=True, method="hybr")
    res = np.abs(fun(sol.x)[0]).max()
    if res > tol:  # judged on the residual, not on the solver's own success flag
        raise EquilibriumError(
            f"no deflection z found with psi(z) = {target} (residual {res:.2e} Nm)"
        )
    return sol.x


def linearize(step: ca.Function, x: np.ndarray, u: np.ndarray, p=None):
    """A = d step/dx, B = d step/du at (x, u) for a step Function (x, u, p) -> x+."""
    xs = ca.SX.sym("x", step.size1_in(0))
    us = ca.SX.sym("u", step.size1_in(1))
    ps = ca.SX.sym("p", step.size1_in(2))
    xn = step(xs, us, ps)
    J = ca.Function("J", [xs, us, ps], [ca.jacobian(xn, xs), ca.jacobian(xn, us)])
    A, B = J(x, u, np.zeros(step.size1_in(2)) if p is None else p)
    return np.asarray(A), np.asarray(B)


def dlqr_terminal(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray):
    """S solving S = A'SA - A'SB (B'SB + R)^-1 B'SA + Q, and the gain K (u = -K dx)."""
    S = scipy.linalg.solve_discrete_are(A, B, Q, R)
    S = 0.5 * (S + S.T)
    K = np.linalg.solve(B.T @ S @ B + R, B.T @ S @ A)
    return S, K
