"""Physical limits of a rest-to-rest set-point move: minimum time and minimum settling time.

Two optimal-control problems (CasADi + IPOPT, direct multiple shooting, RK4 with a few
sub-steps per interval, piecewise-constant input) give the numbers against which an NMPC
design is judged:

* :func:`min_time` -- T*, the least time to go from rest at the static equilibrium of
  ``q_start`` to rest at (q_d, theta_d) under the MPC's torque bound (free final time);
* :func:`min_settling` -- the least t1 such that ||q(t) - q_d||_2 <= tol can hold for all
  t in [t1, T_end] with the robot at rest at (q_d, theta_d) at T_end.

Torque convention (as in the MPC): the applied torque is tau = u + g(q_d) with the MPC part u
bounded, |u_i| <= u_max_i (``bound_on='mpc'``), or the total torque bounded, |tau_i| <= u_max_i
(``bound_on='total'``). Without gravity compensation the offset is zero and both coincide.

Each solution is checked by re-simulation (:mod:`.verify`); results are stored by
:mod:`.store`; :mod:`.command` is the ``flexjoint limits`` command and the study stage.

Units: time [s], angles [rad], velocities [rad/s], torques [Nm]. State x = (q, theta, qdot,
thetadot), shape (4n,).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..model.integrators import substep_states
from ..model.layout import joint_vector
from .verify import BAND_SLACK, CONTROL_TS, VERIFY_DT, law_params, verify_min_time, verify_settling

EXPAND = False  # MX with map builds in well under a second; expanding to SX is slower


class LimitsError(RuntimeError):
    """An OCP that could not be solved, or a limits file that cannot be read."""


# ---------------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------------


@dataclass
class MinTimeResult:
    """Minimum-time rest-to-rest solution.

    Attributes
    ----------
    T: T*, the optimal final time [s].
    t: node times (N+1,) [s]; t[k] = k T / N.
    x: states at the nodes (N+1, 4n).
    u: MPC part of the input on each interval (N, n) [Nm]; tau = u + tau_offset.
    tau: applied torque on each interval (N, n) [Nm].
    tau_offset: g(q_d) with gravity compensation, else zeros (n,) [Nm].
    x_start, x_goal: start and target rest states (4n,).
    q_start, q_goal: (n,) [rad].
    u_max: the bound (n,) [Nm]; bound_on: 'mpc' (|u| <= u_max) or 'total' (|tau| <= u_max).
    n_intervals, substeps: the OCP grid (N) and RK4 sub-steps per interval.
    status, success, iterations, solve_time: IPOPT's return status and success flag (last
        solve), the iterations on the final grid (smoothed + pure solve) and the wall time of
        all stages, construction included [s].
    verify_error: ||x_sim(T) - x_goal||_inf after re-simulating tau, held on the OCP's
        intervals, with RK4 of step <= verify_dt.
    verify_q_error: ||q_sim(T) - q_d||_2 [rad] of the same simulation.
    verify_error_ts: ||x_sim - x_goal||_inf at the first multiple of Ts >= T of a
        re-simulation where the plan is replayed on a Ts = ``control_ts`` control grid: each
        slot [j Ts, (j+1) Ts) holds the plan's average input over the slot (rest input after
        T). It measures what a 1 ms zero-order hold costs the plan, not the OCP's accuracy.
    max_tau_violation: max over intervals of the bound violation (<= 0 when respected) [Nm].
    sim_t, sim_x: the OCP-grid verification trajectory sampled every ``verify_dt`` (M,), (M, 4n).
    """

    T: float
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    tau: np.ndarray
    tau_offset: np.ndarray
    x_start: np.ndarray
    x_goal: np.ndarray
    q_start: np.ndarray
    q_goal: np.ndarray
    u_max: np.ndarray
    bound_on: str
    n_intervals: int
    substeps: int
    status: str
    success: bool
    iterations: int
    solve_time: float
    verify_error: float = math.nan
    verify_q_error: float = math.nan
    verify_error_ts: float = math.nan
    verify_dt: float = VERIFY_DT
    control_ts: float = CONTROL_TS
    max_tau_violation: float = math.nan
    sim_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sim_x: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def resolution(self) -> float:
        """Interval length T / N [s]: the grid's time resolution."""
        return self.T / self.n_intervals


@dataclass
class SettlingResult:
    """Minimum-settling-time solution (two phases on one shooting grid).

    Attributes
    ----------
    t1: the minimum settling time [s]: from t1 to T_end, ||q - q_d||_2 <= tol at every node and
        RK4 sub-step point of phase 2, and x(T_end) = x_goal.
    tol: the band [rad]; T_end: end of the horizon [s].
    t: node times (N1+N2+1,) [s]; phase 1 is t[0..N1] (length t1), phase 2 the rest.
    x (N1+N2+1, 4n), u, tau (N1+N2, n): as in :class:`MinTimeResult`.
    n1, n2: intervals in phase 1 and phase 2; substeps: RK4 sub-steps per interval.
    sim_settling_time: the settling time measured on the re-simulation: the first sample
        after the last one with ||q_sim - q_d||_2 > tol (1 + band_slack) (0 if none) [s]. The
        OCP puts the band on the boundary at t1, so a strict test would flag round-off and
        the sub-step-to-sample drift; band_slack (default 1e-2, i.e. 1 % of tol) absorbs it.
    max_band_excess: max over t in [t1, T_end] of ||q_sim - q_d||_2 - tol (<= 0 when the
        simulated motion stays in the band) [rad].
    verify_error: ||x_sim(T_end) - x_goal||_inf.
    """

    t1: float
    tol: float
    T_end: float
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    tau: np.ndarray
    tau_offset: np.ndarray
    x_start: np.ndarray
    x_goal: np.ndarray
    q_start: np.ndarray
    q_goal: np.ndarray
    u_max: np.ndarray
    bound_on: str
    n1: int
    n2: int
    substeps: int
    status: str
    success: bool
    iterations: int
    solve_time: float
    sim_settling_time: float = math.nan
    max_band_excess: float = math.nan
    verify_error: float = math.nan
    verify_dt: float = VERIFY_DT
    band_slack: float = 1e-2
    max_tau_violation: float = math.nan
    sim_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sim_x: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def resolution(self) -> float:
        """Phase-1 interval length t1 / N1 [s]."""
        return self.t1 / self.n1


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
    return ca.Function("Fint", [x, tau, h], [xs[-1], ca.horzcat(*xs)], ["x", "tau", "h"],
                       ["xnext", "xsub"])


def _tau_offset(robot, q_goal, gravity_compensation: bool) -> np.ndarray:
    return robot.gravity(q_goal) if gravity_compensation else np.zeros(robot.n)


def _u_bounds(u_max: np.ndarray, offset: np.ndarray, bound_on: str):
    """Bounds on the MPC part u (n,) for either convention."""
    if bound_on == "mpc":
        return -u_max, u_max
    if bound_on == "total":
        lo, hi = -u_max - offset, u_max - offset
        if np.any(lo >= hi) or np.any(hi < 0) or np.any(lo > 0):
            raise LimitsError(f"the total-torque bound {u_max} cannot hold the target against "
                              f"gravity {offset} [Nm]")
        return lo, hi
    raise ValueError(f"bound_on must be 'mpc' or 'total', got {bound_on!r}")


def _ipopt_opts(tol: float, max_iter: int, verbose: bool) -> dict:
    return {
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
    return np.stack([np.interp(t_new, t_old, v_old[:, j]) for j in range(v_old.shape[1])],
                    axis=1)


def _zoh_rows(t_old_knots: np.ndarray, u_old: np.ndarray, t_new_mid: np.ndarray) -> np.ndarray:
    idx = np.clip(np.searchsorted(t_old_knots, t_new_mid, side="right") - 1, 0,
                  u_old.shape[0] - 1)
    return u_old[idx]


# ---------------------------------------------------------------------------------------------
# minimum time
# ---------------------------------------------------------------------------------------------


def _solve_min_time(robot, x0, xg, offset, lo, hi, N, m, T_guess, X_guess, U_guess,
                    regs, tol, max_iter, verbose, T_bounds):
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
    solver = ca.nlpsol("mintime", "ipopt", {"x": w, "f": J, "g": G, "p": reg},
                       _ipopt_opts(tol, max_iter, verbose))
    lbw = np.concatenate([[T_bounds[0]], np.full(nx * (N + 1), -np.inf),
                          np.tile(lo / scale, N)])
    ubw = np.concatenate([[T_bounds[1]], np.full(nx * (N + 1), np.inf),
                          np.tile(hi / scale, N)])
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
    Xopt = wopt[1: 1 + nx * (N + 1)].reshape(N + 1, nx)
    Vopt = wopt[1 + nx * (N + 1):].reshape(N, nu)
    return Topt, Xopt, Vopt * scale, st


def _linear_guess(x0, xg, N, T, n):
    """Linear interpolation of q and theta from x0 to xg over [0, T]; constant velocities."""
    s = np.linspace(0.0, 1.0, N + 1)[:, None]
    X = (1 - s) * x0[None, :] + s * xg[None, :]
    X[:, 2 * n:] = (xg[: 2 * n] - x0[: 2 * n])[None, :] / T
    X[0, 2 * n:] = 0.0
    X[-1, 2 * n:] = 0.0
    return X


def min_time(robot, q_start, q_goal, u_max=100.0, bound_on: str = "mpc",
             n_intervals: int = 60, substeps: int = 4, *, gravity_compensation: bool = True,
             coarse_intervals: int | None = 20, T_guess: float = 1.0, reg: float = 1e-6,
             tol: float = 1e-9, max_iter: int = 1000, verify_dt: float = VERIFY_DT,
             control_ts: float = CONTROL_TS, T_bounds=(0.02, 10.0),
             verbose: bool = False) -> MinTimeResult:
    """Minimum rest-to-rest time under the MPC's torque bound (free final time).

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
        T_new, X_new, U_new, st = _solve_min_time(robot, x0, xg, offset, lo, hi, Ns, m,
                                                  T_cur, X_cur, U_cur, regs, tol, max_iter,
                                                  verbose, T_bounds)
        if st.get("success") or Ns == stages[-1]:
            T_cur, X_cur, U_cur = T_new, X_new, U_new
        # else: a failed coarse stage is discarded; the next starts from the previous guess
    solve_time = time.perf_counter() - t_start
    # IPOPT may relax bounds by ~1e-8 relative; clip so the reported plan obeys them exactly
    # (the verification below simulates the clipped input)
    U_cur = np.clip(U_cur, lo[None, :], hi[None, :])
    tau = U_cur + offset[None, :]
    res = MinTimeResult(
        T=T_cur, t=np.linspace(0, T_cur, N + 1), x=X_cur, u=U_cur, tau=tau,
        tau_offset=offset, x_start=x0, x_goal=xg, q_start=q_start, q_goal=q_goal, u_max=u_max,
        bound_on=bound_on, n_intervals=N, substeps=m, status=str(st.get("return_status")),
        success=bool(st.get("success")), iterations=int(st.get("total_iter", -1)),
        solve_time=solve_time, verify_dt=verify_dt, control_ts=control_ts)
    verify_min_time(robot, res, lo, hi)
    return res


# ---------------------------------------------------------------------------------------------
# minimum settling time
# ---------------------------------------------------------------------------------------------


def min_settling(robot, q_start, q_goal, u_max=100.0, tol: float = 1e-3,
                 bound_on: str = "mpc", T_end: float | None = None, n1: int = 60,
                 n2: int | None = None, substeps: int = 4, *, gravity_compensation: bool = True,
                 init: MinTimeResult | None = None, reg: float = 0.0, ipopt_tol: float = 1e-9,
                 max_iter: int = 1000, verify_dt: float = VERIFY_DT, margin: float = 0.5,
                 dt2: float = 0.01, band_slack: float = BAND_SLACK,
                 verbose: bool = False) -> SettlingResult:
    """Minimum settling time: least t1 with ||q(t) - q_d||_2 <= tol on [t1, T_end], at rest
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
        init = min_time(robot, q_start, q_goal, u_max, bound_on, n_intervals=n1,
                        substeps=substeps, gravity_compensation=gravity_compensation,
                        tol=ipopt_tol, max_iter=max_iter, verify_dt=verify_dt)
    if init.bound_on != bound_on or not np.allclose(init.u_max, u_max) \
            or not np.allclose(init.q_goal, q_goal) or not np.allclose(init.q_start, q_start):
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
    Qband = ca.horzcat(X[:n, n1:], xsub[:n, n1 * m:])
    band = ca.sum1((Qband - ca.repmat(qd, 1, Qband.shape[1])) ** 2).T
    gdyn = ca.vertcat(ca.vec(X[:, 1:] - xnext), X[:, 0] - ca.DM(x0), X[:, -1] - ca.DM(xg))
    G = ca.vertcat(gdyn, band)
    lbg = np.concatenate([np.zeros(gdyn.shape[0]), np.full(band.shape[0], -np.inf)])
    ubg = np.concatenate([np.zeros(gdyn.shape[0]), np.full(band.shape[0], tol**2)])
    w = ca.vertcat(t1, ca.vec(X), ca.vec(V))
    lbw = np.concatenate([[1e-3], np.full(nx * (n1 + n2 + 1), -np.inf),
                          np.tile(lo / scale, n1 + n2)])
    ubw = np.concatenate([[T_end - 1e-3], np.full(nx * (n1 + n2 + 1), np.inf),
                          np.tile(hi / scale, n1 + n2)])
    Xg = np.vstack([X1, X2])
    Ug = np.vstack([U1, U2])
    w0 = np.concatenate([[t1_guess], Xg.reshape(-1), (Ug / scale).reshape(-1)])

    reg_p = ca.MX.sym("reg")
    J = t1 + reg_p * ca.sumsqr(V[:, 1:] - V[:, :-1])
    solver = ca.nlpsol("minsettle", "ipopt", {"x": w, "f": J, "g": G, "p": reg_p},
                       _ipopt_opts(ipopt_tol, max_iter, verbose))
    st: dict = {}
    wopt = w0
    iters = 0
    for r in ([reg, 0.0] if reg > 0 else [0.0]):
        sol = solver(x0=wopt, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg, p=r)
        st = solver.stats()
        iters += int(st.get("iter_count", 0))
        wopt = np.asarray(sol["x"]).reshape(-1)
    solve_time = time.perf_counter() - t_start
    t1v = float(wopt[0])
    Xo = wopt[1: 1 + nx * (n1 + n2 + 1)].reshape(n1 + n2 + 1, nx)
    Uo = wopt[1 + nx * (n1 + n2 + 1):].reshape(n1 + n2, nu) * scale
    Uo = np.clip(Uo, lo[None, :], hi[None, :])  # as in min_time
    tgrid = np.concatenate([np.linspace(0, t1v, n1 + 1),
                            np.linspace(t1v, T_end, n2 + 1)[1:]])
    res = SettlingResult(
        t1=t1v, tol=float(tol), T_end=T_end, t=tgrid, x=Xo, u=Uo, tau=Uo + offset[None, :],
        tau_offset=offset, x_start=x0, x_goal=xg, q_start=q_start, q_goal=q_goal, u_max=u_max,
        bound_on=bound_on, n1=n1, n2=n2, substeps=m, status=str(st.get("return_status")),
        success=bool(st.get("success")), iterations=iters,
        solve_time=solve_time, verify_dt=verify_dt, band_slack=band_slack)
    verify_settling(robot, res, lo, hi)
    return res



__all__ = ["MinTimeResult", "SettlingResult", "LimitsError", "min_time", "min_settling"]
