"""Set-point equilibrium, linearisation and the LQR terminal weight.

* ``theta_equilibrium``: theta_d with g(q_d) + psi(q_d - theta_d) = 0 (report eq. 41-42; the
  report solves the cubic analytically, we solve per joint for any monotone law and fall back
  to a damped Newton solve for coupled learned laws).
* ``numpy_deflection``: the same root for a law given only in numpy (a retrain worker's).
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


NEWTON_STEPS = 8  # numpy_deflection's Newton iterations before hybr takes over
FD_STEP = 1e-5  # [rad] its finite-difference step (relative to 1 + |z|; at 1e-7 a GP's
# rounding, 1e-10-1e-8 Nm, made the Jacobian noise in retrains: Newton did not converge)


def numpy_deflection(psi, target: np.ndarray, z0: np.ndarray) -> np.ndarray | None:
    """z (n,) with psi(z) = target (n,) [Nm] from z0, for a law given only as a batched numpy
    evaluation psi: Z (k, n) -> (k, n) (a retrained GP's, in a worker); None where neither
    method finds one within 1e-6 of the torque's scale.

    Newton's method, each iteration one batched evaluation at z and z + h e_i (the Jacobian
    by forward differences), until the residual is within 1e-9 of the scale or stops
    halving (a retrained GP's rounding floor, 1e-8-3e-7 Nm: then its best iterate, where that
    is within the acceptance); else MINPACK's hybr from z0 (which without a Jacobian took 12
    evaluations: 0.54 ms for a 20-point GP, 1.7-3.8 ms in a retrain process on a slow VM;
    Newton 0.23-0.26 and 0.5-0.8 ms)."""
    z0 = np.asarray(z0, dtype=float)
    n = z0.size
    scale = max(1.0, float(np.abs(target).max()))
    steps = np.vstack([np.zeros(n), np.eye(n)])  # (n + 1, n): z, then z + h e_i
    z, last = z0.copy(), np.inf
    best, best_res = z, np.inf
    for _ in range(NEWTON_STEPS):
        h = FD_STEP * (1.0 + float(np.abs(z).max()))
        F = psi(z + h * steps) - target  # (n + 1, n)
        if not np.all(np.isfinite(F)):
            break
        res = float(np.abs(F[0]).max())
        if res < best_res:
            best, best_res = z, res
        if res <= 1e-9 * scale:  # (a GP's own rounding: 1e-10-1e-8 Nm)
            return z
        if res > 0.5 * last:  # no more Newton's progress: the floor, or a stall
            if best_res <= 1e-6 * scale:
                return best
            break
        last = res
        try:
            z = z - np.linalg.solve((F[1:] - F[0]).T / h, F[0])
        except np.linalg.LinAlgError:
            break

    def r(x: np.ndarray) -> np.ndarray:
        return psi(x[None, :])[0] - target

    z = scipy.optimize.root(r, z0, method="hybr").x
    if not np.all(np.isfinite(z)) or np.abs(r(z)).max() > 1e-6 * scale:
        return None
    return z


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
