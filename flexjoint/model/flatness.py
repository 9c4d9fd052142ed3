"""Feedforward from flatness: the motor angle and torque that make the link follow q_ref(t).

The link position q is a flat output of the Spong model (report eqs. 12-13). From q_ref and
its derivatives up to the 4th:

    w      = -(M(q) q'' + c(q, q') + g(q) + D_l q')      the elastic torque the link needs
    psi(z) = w                                           z = q - theta, solved for z (Newton)
    z'     = J^-1 w',   z'' = J^-1 (w'' - (dJ/dt) z')    J = dpsi/dz (n, n)
    theta  = q - z,     theta' = q' - z',   theta'' = q'' - z''
    tau    = B theta'' + D_m theta' - w                  the motor equation

w' and w'' are exact (chain rule through q ... q''''); psi and its derivatives are those of the
given law (analytic or learned: anything with ``casadi(z, p)``). Applied open loop to the same
model, tau reproduces q_ref up to the integrator's error.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

NEWTON_ITERATIONS = 50  # psi is monotone: Newton from the linear guess converges in a few
NEWTON_TOL = 1e-12  # [Nm] residual of psi(z) = w accepted per sample (relative to max(1, |w|))


class FlatnessError(RuntimeError):
    """No deflection z with psi(z) = w along the reference (the law cannot give the torque
    the link needs)."""


def _functions(robot: Any, law: Any) -> tuple[ca.Function, ca.Function, ca.Function]:
    """(rigid: (q, dq, d2q, d3q, d4q) -> (w, w', w''); newton: (z, w, p) -> (psi - w, J);
    motion: (z, w', w'', p) -> (z', z''))."""
    n = robot.n
    q, q1, q2, q3, q4 = (ca.SX.sym(s, n) for s in ("q", "dq", "d2q", "d3q", "d4q"))
    Dl = ca.DM(list(robot.params.damping_link))
    w = -(ca.mtimes(robot.M_fn(q), q2) + robot.c_fn(q, q1) + robot.g_fn(q) + Dl * q1)
    s1, d1 = ca.vertcat(q, q1, q2), ca.vertcat(q1, q2, q3)
    w1 = ca.jtimes(w, s1, d1)
    s2, d2 = ca.vertcat(q, q1, q2, q3), ca.vertcat(q1, q2, q3, q4)
    w2 = ca.jtimes(w1, s2, d2)
    rigid = ca.Function("flat_rigid", [q, q1, q2, q3, q4], [w, w1, w2])
    z, wt, p = ca.SX.sym("z", n), ca.SX.sym("w", n), ca.SX.sym("p", law.n_params)
    psi = law.casadi(z, p)
    J = ca.jacobian(psi, z)
    newton = ca.Function("flat_newton", [z, wt, p], [psi - wt, J])
    a, b, v = ca.SX.sym("w1", n), ca.SX.sym("w2", n), ca.SX.sym("v", n)
    zd = ca.solve(J, a)
    Jdot_v = ca.jtimes(ca.mtimes(J, v), z, v)  # (d/dt J) v with z' = v
    zdd = ca.solve(J, b - ca.substitute(Jdot_v, v, zd))
    motion = ca.Function("flat_motion", [z, a, b, p], [zd, zdd])
    return rigid, newton, motion


def feedforward(
    robot: Any, law: Any, ref: list[np.ndarray], p: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """The state and torque references of the link references ``ref`` = [q, q', q'', q''',
    q''''] (five arrays (T, n)) under the model robot + ``law`` (parameters p, default the
    law's own). Returns X_ref (T, 4n) = (q, theta, q', theta') [rad, rad/s] and tau_ref (T, n)
    [Nm]. Raises FlatnessError if psi(z) = w has no solution at some sample."""
    n = robot.n
    T = ref[0].shape[0]
    p = law.params() if p is None else np.asarray(p, dtype=float)
    rigid, newton, motion = _functions(robot, law)
    Q = [np.asarray(r, dtype=float).T for r in ref]  # (n, T) each
    W, W1, W2 = (np.asarray(o) for o in rigid.map(T)(*Q))
    newton_T, P = newton.map(T), np.repeat(p.reshape(-1, 1), T, axis=1)
    Z = np.zeros((n, T))
    r, J = newton_T(Z, W, P)
    J0 = np.asarray(J)
    # linear guess z = J(0)^-1 w, then Newton (per sample; n x n solves)
    Jb = J0.reshape(n, T, n).transpose(1, 0, 2)  # (T, n, n): sample k is J[:, k*n:(k+1)*n]
    Z = np.linalg.solve(Jb, W.T[:, :, None])[:, :, 0].T
    scale = np.maximum(1.0, np.abs(W))
    for _ in range(NEWTON_ITERATIONS):
        r, J = newton_T(Z, W, P)
        r = np.asarray(r)
        if np.all(np.abs(r) <= NEWTON_TOL * scale):
            break
        Jb = np.asarray(J).reshape(n, T, n).transpose(1, 0, 2)
        Z = Z - np.linalg.solve(Jb, r.T[:, :, None])[:, :, 0].T
    r = np.asarray(newton_T(Z, W, P)[0])
    bad = np.abs(r) > 1e-8 * scale
    if not np.all(np.isfinite(Z)) or np.any(bad):
        k = int(np.argmax(np.any(bad | ~np.isfinite(Z), axis=0)))
        raise FlatnessError(
            f"no deflection gives the elastic torque the reference needs at sample {k} "
            f"(psi(z) = {W[:, k]} Nm, residual {np.abs(r[:, k]).max():.2e} Nm)"
        )
    Zd, Zdd = (np.asarray(o) for o in motion.map(T)(Z, W1, W2, P))
    q, q1, q2 = Q[0], Q[1], Q[2]
    theta, thd, thdd = q - Z, q1 - Zd, q2 - Zdd
    B = np.asarray(robot.params.motor_inertia, dtype=float)[:, None]
    Dm = np.asarray(robot.params.damping_motor, dtype=float)[:, None]
    tau = B * thdd + Dm * thd - W
    X = np.vstack([q, theta, q1, thd]).T.copy()
    return X, tau.T.copy()


__all__ = ["feedforward", "FlatnessError"]
