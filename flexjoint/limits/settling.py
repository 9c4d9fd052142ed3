"""Minimum settling time of a rest-to-rest move (see :mod:`flexjoint.limits.ocp` for the
conventions): the least t1 with ||q(t) - q_d||_2 <= tol on [t1, T_end], at rest at
(q_d, theta_d) at T_end, by one two-phase shooting grid warm-started from the minimum-time
solution.
"""

from __future__ import annotations

import math
import time

import casadi as ca
import numpy as np

from ..model.layout import joint_vector
from .ocp import (
    _interp_rows,
    _interval_function,
    _ipopt_opts,
    _tau_offset,
    _u_bounds,
    _zoh_rows,
    bound_violation,
    min_time,
)
from .results import MinTimeResult, SettlingResult
from .verify import BAND_SLACK, VERIFY_DT, verify_settling


def min_settling(
    robot,
    q_start,
    q_goal,
    u_max=100.0,
    tol: float = 1e-3,
    bound_on: str = "mpc",
    T_end: float | None = None,
    n1: int = 60,
    n2: int | None = None,
    substeps: int = 4,
    *,
    gravity_compensation: bool = True,
    init: MinTimeResult | None = None,
    reg: float = 0.0,
    ipopt_tol: float = 1e-9,
    max_iter: int = 1000,
    verify_dt: float = VERIFY_DT,
    margin: float = 0.5,
    dt2: float = 0.01,
    band_slack: float = BAND_SLACK,
    verbose: bool = False,
) -> SettlingResult:
    """(Long: the whole two-phase NLP is written out in one place so its constraints can be
    read and checked against each other.)

    Minimum settling time: least t1 with ||q(t) - q_d||_2 <= tol on [t1, T_end], at rest
    at (q_d, theta_d) at T_end.

    Formulation: one shooting grid in two phases. Phase 1 has ``n1`` intervals of length t1/n1
    (t1 free, the objective); phase 2 covers [t1, T_end] with ``n2`` intervals of length
    (T_end - t1)/n2 and the path constraint ||q - q_d||^2 <= tol^2 at every node and every RK4
    sub-step point; x(T_end) = x_goal. The input is piecewise constant per interval with the
    same bound as :func:`min_time`.

    The initial guess is the minimum-time solution (``init``, solved on n1 intervals if not
    given), which is feasible with t1 = T*: phase 2 then holds the target at rest.

    Parameters
    ----------
    tol: the band [rad]. T_end: end of the horizon [s]; default T* + ``margin``.
    n2: phase-2 intervals; default ceil((T_end - T*) / dt2).
    reg: input-smoothing weight of a first solve (default 0: the min-time guess suffices).
    band_slack: relative slack of the band when the re-simulation's settling time is measured
        (see :attr:`SettlingResult.sim_settling_time`).
    Other parameters as in :func:`min_time`.

    Returns
    -------
    :class:`SettlingResult`, checked by a fine re-simulation (``sim_settling_time``).
    """
    n = robot.n
    q_start, q_goal = joint_vector(q_start, n, "q_start"), joint_vector(q_goal, n, "q_goal")
    u_max = joint_vector(u_max, n, "u_max")
    t_start = time.perf_counter()
    if init is None:
        init = min_time(
            robot,
            q_start,
            q_goal,
            u_max,
            bound_on,
            n_intervals=n1,
            substeps=substeps,
            gravity_compensation=gravity_compensation,
            tol=ipopt_tol,
            max_iter=max_iter,
            verify_dt=verify_dt,
        )
    if (
        init.bound_on != bound_on
        or not np.allclose(init.u_max, u_max)
        or not np.allclose(init.q_goal, q_goal)
        or not np.allclose(init.q_start, q_start)
    ):
        raise ValueError("init must be a min_time result for the same case and bound")
    x0, xg = init.x_start, init.x_goal
    offset = _tau_offset(robot, q_goal, gravity_compensation)
    lo, hi = _u_bounds(u_max, offset, bound_on)
    Tstar = init.T
    T_end = float(Tstar + margin) if T_end is None else float(T_end)
    if T_end <= 0:
        raise ValueError("T_end must be > 0")
    if n2 is None:
        n2 = max(10, int(math.ceil(max(T_end - Tstar, 0.1) / dt2)))
    n1, n2, m = int(n1), int(n2), int(substeps)
    nx, nu = 4 * n, n
    scale = np.maximum(np.abs(lo), np.abs(hi))

    # initial guess: min-time motion for t1 = min(T*, ...) then rest at the target
    s1 = np.linspace(0, 1, n1 + 1)
    s_old = np.linspace(0, 1, init.n_intervals + 1)
    X1 = _interp_rows(s_old, init.x, s1)
    U1 = _zoh_rows(s_old, init.u, 0.5 * (s1[1:] + s1[:-1]))
    t1_guess = min(Tstar, 0.95 * T_end)
    if Tstar >= T_end:  # the target cannot be reached by T_end at rest: still try
        t1_guess = 0.5 * T_end
    X2 = np.tile(xg, (n2, 1))
    U2 = np.zeros((n2, nu))

    Fint = _interval_function(robot, m)
    t1 = ca.MX.sym("t1")
    X = ca.MX.sym("X", nx, n1 + n2 + 1)
    V = ca.MX.sym("V", nu, n1 + n2)
    U = ca.diag(ca.DM(scale)) @ V
    TAU = U + ca.repmat(ca.DM(offset), 1, n1 + n2)
    H = ca.horzcat(ca.repmat(t1 / n1, 1, n1), ca.repmat((T_end - t1) / n2, 1, n2))
    xnext, xsub = Fint.map(n1 + n2)(X[:, :-1], TAU, H)
    qd = ca.DM(q_goal)
    # band on phase 2: nodes n1 .. n1+n2 (node n1 is t1) and all sub-step points in phase 2
    Qband = ca.horzcat(X[:n, n1:], xsub[:n, n1 * m :])
    band = ca.sum1((Qband - ca.repmat(qd, 1, Qband.shape[1])) ** 2).T
    gdyn = ca.vertcat(ca.vec(X[:, 1:] - xnext), X[:, 0] - ca.DM(x0), X[:, -1] - ca.DM(xg))
    G = ca.vertcat(gdyn, band)
    lbg = np.concatenate([np.zeros(gdyn.shape[0]), np.full(band.shape[0], -np.inf)])
    ubg = np.concatenate([np.zeros(gdyn.shape[0]), np.full(band.shape[0], tol**2)])
    w = ca.vertcat(t1, ca.vec(X), ca.vec(V))
    lbw = np.concatenate(
        [[1e-3], np.full(nx * (n1 + n2 + 1), -np.inf), np.tile(lo / scale, n1 + n2)]
    )
    ubw = np.concatenate(
        [[T_end - 1e-3], np.full(nx * (n1 + n2 + 1), np.inf), np.tile(hi / scale, n1 + n2)]
    )
    Xg = np.vstack([X1, X2])
    Ug = np.vstack([U1, U2])
    w0 = np.concatenate([[t1_guess], Xg.reshape(-1), (Ug / scale).reshape(-1)])

    reg_p = ca.MX.sym("reg")
    J = t1 + reg_p * ca.sumsqr(V[:, 1:] - V[:, :-1])
    solver = ca.nlpsol(
        "minsettle",
        "ipopt",
        {"x": w, "f": J, "g": G, "p": reg_p},
        _ipopt_opts(ipopt_tol, max_iter, verbose),
    )
    st: dict = {}
    wopt = w0
    iters = 0
    for r in [reg, 0.0] if reg > 0 else [0.0]:
        sol = solver(x0=wopt, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg, p=r)
        st = solver.stats()
        iters += int(st.get("iter_count", 0))
        wopt = np.asarray(sol["x"]).reshape(-1)
    solve_time = time.perf_counter() - t_start
    t1v = float(wopt[0])
    Xo = wopt[1 : 1 + nx * (n1 + n2 + 1)].reshape(n1 + n2 + 1, nx)
    Uo = wopt[1 + nx * (n1 + n2 + 1) :].reshape(n1 + n2, nu) * scale
    raw_violation = bound_violation(Uo, lo, hi)
    Uo = np.clip(Uo, lo[None, :], hi[None, :])  # as in min_time
    tgrid = np.concatenate([np.linspace(0, t1v, n1 + 1), np.linspace(t1v, T_end, n2 + 1)[1:]])
    res = SettlingResult(
        t1=t1v,
        tol=float(tol),
        T_end=T_end,
        t=tgrid,
        x=Xo,
        u=Uo,
        tau=Uo + offset[None, :],
        tau_offset=offset,
        x_start=x0,
        x_goal=xg,
        q_start=q_start,
        q_goal=q_goal,
        u_max=u_max,
        bound_on=bound_on,
        n1=n1,
        n2=n2,
        substeps=m,
        status=str(st.get("return_status")),
        success=bool(st.get("success")),
        iterations=iters,
        solve_time=solve_time,
        verify_dt=verify_dt,
        band_slack=band_slack,
    )
    res.max_tau_violation = raw_violation
    verify_settling(robot, res)
    return res


__all__ = ["min_settling"]
