"""Physical limits of a rest-to-rest set-point move: minimum time and minimum settling time.

Two optimal-control problems (CasADi + IPOPT, direct multiple shooting, RK4 with a few
sub-steps per interval, piecewise-constant input) give the numbers against which an NMPC
design is judged:

* :func:`min_time` -- T*, the least time to go from rest at the static equilibrium of
  ``q_start`` to rest at (q_d, theta_d) under the MPC's torque bound (free final time);
* :func:`~flexjoint.limits.settling.min_settling` -- the least t1 such that
  ||q(t) - q_d||_2 <= tol can hold for all t in [t1, T_end] with the robot at rest at
  (q_d, theta_d) at T_end.

Torque convention (as in the MPC): the applied torque is tau = u + g(q_d) with the MPC part u
bounded, |u_i| <= u_max_i (``bound_on='mpc'``), or the total torque bounded, |tau_i| <= u_max_i
(``bound_on='total'``). Without gravity compensation the offset is zero and both coincide.

Each solution is checked by re-simulation (:mod:`.verify`); results are stored by
:mod:`.store`; :mod:`.command` is the ``flexjoint limits`` command and the study stage.

Units: time [s], angles [rad], velocities [rad/s], torques [Nm]. State x = (q, theta, qdot,
thetadot), shape (4n,).
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ..model.integrators import substep_states
from ..model.layout import joint_vector
from .results import LimitsError, MinTimeResult
from .verify import CONTROL_TS, VERIFY_DT, law_params, verify_min_time

EXPAND = False  # MX with map builds in well under a second; expanding to SX is slower


# ---------------------------------------------------------------------------------------------
# building blocks
# ---------------------------------------------------------------------------------------------


def _interval_function(robot, substeps: int) -> ca.Function:
    """F(x (4n,), tau (n,), h) -> (x(t+h) (4n,), sub-step states (4n, substeps)): RK4 with
    ``substeps`` equal sub-steps over a (symbolic) interval h [s], tau held."""
    f = robot.dynamics()
    p = ca.DM(law_params(robot))
    nx, nu = 4 * robot.n, robot.n
    x = ca.SX.sym("x", nx)
    tau = ca.SX.sym("tau", nu)
    h = ca.SX.sym("h")
    xs = substep_states(f, x, tau, p, h, "rk4", substeps)
    return ca.Function(
        "Fint", [x, tau, h], [xs[-1], ca.horzcat(*xs)], ["x", "tau", "h"], ["xnext", "xsub"]
    )


def _tau_offset(robot, q_goal, gravity_compensation: bool) -> np.ndarray:
    return robot.gravity(q_goal) if gravity_compensation else np.zeros(robot.n)


def _u_bounds(u_max: np.ndarray, offset: np.ndarray, bound_on: str):
    """Bounds on the MPC part u (n,) for either convention."""
    if bound_on == "mpc":
        return -u_max, u_max
    if bound_on == "total":
        lo, hi = -u_max - offset, u_max - offset
        if np.any(lo >= hi) or np.any(hi < 0) or np.any(lo > 0):
            raise LimitsError(
                f"the total-torque bound {u_max} cannot hold the target against "
                f"gravity {offset} [Nm]"
            )
        return lo, hi
    raise ValueError(f"bound_on must be 'mpc' or 'total', got {bound_on!r}")


def bound_violation(U: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Largest violation of lo <= U <= hi by the solver's own solution U (K, n), before any
    clipping [Nm]; <= 0 when the bounds hold."""
    return float(max(np.max(U - hi[None, :]), np.max(lo[None, :] - U)))


MAX_WALL_TIME = 120.0  # s per IPOPT solve: an infeasible or hopeless OCP stops and is recorded


def _ipopt_opts(tol: float, max_iter: int, verbose: bool) -> dict:
    return {
        "ipopt.max_wall_time": MAX_WALL_TIME,
        "expand": EXPAND,
        "print_time": False,
        "ipopt.print_level": 5 if verbose else 0,
        "ipopt.sb": "yes",
        "ipopt.tol": tol,
        "ipopt.acceptable_tol": max(tol * 100, 1e-6),
        "ipopt.max_iter": max_iter,
        "ipopt.mu_strategy": "adaptive",
        "ipopt.linear_solver": "mumps",
    }


def _interp_rows(t_old: np.ndarray, v_old: np.ndarray, t_new: np.ndarray) -> np.ndarray:
    """Column-wise linear interpolation of rows v_old (len(t_old), d) at t_new."""
    return np.stack([np.interp(t_new, t_old, v_old[:, j]) for j in range(v_old.shape[1])], axis=1)


def _zoh_rows(t_old_knots: np.ndarray, u_old: np.ndarray, t_new_mid: np.ndarray) -> np.ndarray:
    idx = np.clip(np.searchsorted(t_old_knots, t_new_mid, side="right") - 1, 0, u_old.shape[0] - 1)
    return u_old[idx]


# ---------------------------------------------------------------------------------------------
# minimum time
# ---------------------------------------------------------------------------------------------


def _solve_min_time(
    robot,
    x0,
    xg,
    offset,
    lo,
    hi,
    N,
    m,
    T_guess,
    X_guess,
    U_guess,
    regs,
    tol,
    max_iter,
    verbose,
    T_bounds,
):
    """Build the N-interval min-time NLP once and solve it for each smoothing weight in
    ``regs`` in turn, each solve warm-started from the previous one."""
    nx, nu = 4 * robot.n, robot.n
    scale = np.maximum(np.abs(lo), np.abs(hi))
    Fint = _interval_function(robot, m)
    Fmap = Fint.map(N)
    T = ca.MX.sym("T")
    X = ca.MX.sym("X", nx, N + 1)
    V = ca.MX.sym("V", nu, N)  # u = scale * V
    reg = ca.MX.sym("reg")
    U = ca.diag(ca.DM(scale)) @ V
    TAU = U + ca.repmat(ca.DM(offset), 1, N)
    xnext, _ = Fmap(X[:, :N], TAU, ca.repmat(T / N, 1, N))
    g = [ca.vec(X[:, 1:] - xnext), X[:, 0] - ca.DM(x0), X[:, N] - ca.DM(xg)]
    # objective T, plus a tiny smoothing of the bang-bang input (helps IPOPT on singular arcs)
    J = T + reg * ca.sumsqr(V[:, 1:] - V[:, :-1])
    w = ca.vertcat(T, ca.vec(X), ca.vec(V))
    G = ca.vertcat(*g)
    solver = ca.nlpsol(
        "mintime", "ipopt", {"x": w, "f": J, "g": G, "p": reg}, _ipopt_opts(tol, max_iter, verbose)
    )
    lbw = np.concatenate([[T_bounds[0]], np.full(nx * (N + 1), -np.inf), np.tile(lo / scale, N)])
    ubw = np.concatenate([[T_bounds[1]], np.full(nx * (N + 1), np.inf), np.tile(hi / scale, N)])
    wopt = np.concatenate([[T_guess], X_guess.reshape(-1), (U_guess / scale).reshape(-1)])
    st: dict = {}
    iters = 0
    for r in regs:
        sol = solver(x0=wopt, lbx=lbw, ubx=ubw, lbg=0, ubg=0, p=r)
        st = solver.stats()
        iters += int(st.get("iter_count", 0))
        wopt = np.asarray(sol["x"]).reshape(-1)
    st = dict(st, total_iter=iters)
    Topt = float(wopt[0])
    Xopt = wopt[1 : 1 + nx * (N + 1)].reshape(N + 1, nx)
    Vopt = wopt[1 + nx * (N + 1) :].reshape(N, nu)
    return Topt, Xopt, Vopt * scale, st


def _linear_guess(x0, xg, N, T, n):
    """Linear interpolation of q and theta from x0 to xg over [0, T]; constant velocities."""
    s = np.linspace(0.0, 1.0, N + 1)[:, None]
    X = (1 - s) * x0[None, :] + s * xg[None, :]
    X[:, 2 * n :] = (xg[: 2 * n] - x0[: 2 * n])[None, :] / T
    X[0, 2 * n :] = 0.0
    X[-1, 2 * n :] = 0.0
    return X


def min_time(
    robot,
    q_start,
    q_goal,
    u_max=100.0,
    bound_on: str = "mpc",
    n_intervals: int = 60,
    substeps: int = 4,
    *,
    gravity_compensation: bool = True,
    coarse_intervals: int | None = 20,
    T_guess: float = 1.0,
    reg: float = 1e-6,
    tol: float = 1e-9,
    max_iter: int = 1000,
    verify_dt: float = VERIFY_DT,
    control_ts: float = CONTROL_TS,
    T_bounds=(0.02, 10.0),
    verbose: bool = False,
) -> MinTimeResult:
    """Minimum rest-to-rest time under the MPC's torque bound (free final time). (Long: the
    staged solve, coarse to fine, reads best as one procedure.)

    Direct multiple shooting with N = ``n_intervals`` equal intervals of length T/N, the input
    piecewise constant, RK4 with ``substeps`` sub-steps per interval. Solved in stages for
    robustness: on ``coarse_intervals`` intervals from a linear guess (q, theta interpolated,
    constant velocities, u = 0), then on N intervals from the interpolated coarse solution,
    each first with a tiny input-smoothing term ``reg * sum(dv^2)`` (v = u / u_max) and then
    with the pure objective T from that point.

    Parameters
    ----------
    robot: a :class:`flexjoint.model.Robot`.
    q_start, q_goal: (n,) [rad]; the motion starts at rest at the static equilibrium of
        q_start and ends at rest at (q_goal, theta_d(q_goal)).
    u_max: bound (scalar or (n,)) [Nm]; bound_on 'mpc': |u| <= u_max with tau = u + g(q_d);
        'total': |tau| <= u_max.
    gravity_compensation: tau = u + g(q_d) if True (the MPC's default), else tau = u.

    Returns
    -------
    :class:`MinTimeResult` with the verification filled in.
    """
    n = robot.n
    q_start, q_goal = joint_vector(q_start, n, "q_start"), joint_vector(q_goal, n, "q_goal")
    u_max = joint_vector(u_max, n, "u_max")
    x0, xg = robot.rest_state(q_start), robot.rest_state(q_goal)
    offset = _tau_offset(robot, q_goal, gravity_compensation)
    lo, hi = _u_bounds(u_max, offset, bound_on)
    N, m = int(n_intervals), int(substeps)
    t_start = time.perf_counter()

    stages = []
    if coarse_intervals and coarse_intervals < N:
        stages.append(int(coarse_intervals))
    stages.append(N)
    T_cur = float(T_guess)
    X_cur = _linear_guess(x0, xg, stages[0], T_cur, n)
    U_cur = np.zeros((stages[0], n))
    st = {}
    for Ns in stages:
        if X_cur.shape[0] != Ns + 1:  # refine the previous stage's solution onto Ns intervals
            s_old = np.linspace(0, 1, X_cur.shape[0])
            s_new = np.linspace(0, 1, Ns + 1)
            U_cur = _zoh_rows(s_old, U_cur, 0.5 * (s_new[1:] + s_new[:-1]))
            X_cur = _interp_rows(s_old, X_cur, s_new)
        regs = [reg, 0.0] if reg > 0 else [0.0]
        T_new, X_new, U_new, st = _solve_min_time(
            robot,
            x0,
            xg,
            offset,
            lo,
            hi,
            Ns,
            m,
            T_cur,
            X_cur,
            U_cur,
            regs,
            tol,
            max_iter,
            verbose,
            T_bounds,
        )
        if st.get("success") or Ns == stages[-1]:
            T_cur, X_cur, U_cur = T_new, X_new, U_new
        # else: a failed coarse stage is discarded; the next starts from the previous guess
    solve_time = time.perf_counter() - t_start
    # IPOPT may relax bounds by ~1e-8 relative; clip so the reported plan obeys them exactly
    # (the verification below simulates the clipped input)
    raw_violation = bound_violation(U_cur, lo, hi)
    U_cur = np.clip(U_cur, lo[None, :], hi[None, :])
    tau = U_cur + offset[None, :]
    res = MinTimeResult(
        T=T_cur,
        t=np.linspace(0, T_cur, N + 1),
        x=X_cur,
        u=U_cur,
        tau=tau,
        tau_offset=offset,
        x_start=x0,
        x_goal=xg,
        q_start=q_start,
        q_goal=q_goal,
        u_max=u_max,
        bound_on=bound_on,
        n_intervals=N,
        substeps=m,
        status=str(st.get("return_status")),
        success=bool(st.get("success")),
        iterations=int(st.get("total_iter", -1)),
        solve_time=solve_time,
        verify_dt=verify_dt,
        control_ts=control_ts,
    )
    res.max_tau_violation = raw_violation
    verify_min_time(robot, res)
    return res


__all__ = ["min_time"]
