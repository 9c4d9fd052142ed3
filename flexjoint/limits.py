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

Each solution is checked by re-simulation: the optimal input, held piecewise constant on the
OCP's intervals (and, secondarily, sampled and held on a Ts = 1 ms control grid), drives a fine
RK4 simulation of the plant from the start state; the result reports the final-state error
against the target rest state (and, for settling, the settling time seen by the simulation).

Results are stored with :func:`write_limits` / read with :func:`read_limits` (HDF5, schema 1,
``kind='limits'``). :func:`limits_command` is the body of ``flexjoint limits CONFIG``.

Units: time [s], angles [rad], velocities [rad/s], torques [Nm]. State x = (q, theta, qdot,
thetadot), shape (4n,).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import casadi as ca
import numpy as np

from .integrators import rk4_step

SCHEMA_VERSION = 1
KIND = "limits"

#: default fine step of the verification simulation [s]
VERIFY_DT = 1.0e-4
#: default control period for the secondary verification on a sampled grid [s]
CONTROL_TS = 1.0e-3
EXPAND = False  # MX with map builds in well under a second; expanding to SX is slower
#: relative slack of the band when measuring settling on a re-simulation
BAND_SLACK = 1.0e-2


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


def _law_params(robot) -> np.ndarray:
    return np.asarray(robot.law.params(), dtype=float).reshape(-1)


def _interval_function(robot, substeps: int) -> ca.Function:
    """F(x (4n,), tau (n,), h) -> (x(t+h) (4n,), sub-step states (4n, substeps)): RK4 with
    ``substeps`` equal sub-steps over a (symbolic) interval h [s], tau held."""
    f = robot.dynamics()
    p = ca.DM(_law_params(robot))
    nx, nu = 4 * robot.n, robot.n
    x = ca.SX.sym("x", nx)
    tau = ca.SX.sym("tau", nu)
    h = ca.SX.sym("h")
    xs = []
    xn = x
    for _ in range(substeps):
        xn = rk4_step(f, xn, tau, p, h / substeps)
        xs.append(xn)
    return ca.Function("Fint", [x, tau, h], [xn, ca.horzcat(*xs)], ["x", "tau", "h"],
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


def _vec(v, n: int, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size == 1:
        a = np.full(n, float(a[0]))
    if a.size != n:
        raise ValueError(f"{name} must have 1 or {n} entries, got {a.size}")
    return a


def simulate_piecewise(robot, x0, tau, h, dt: float = VERIFY_DT, sample: float | None = None):
    """Re-simulate a piecewise-constant input with fine RK4.

    Parameters
    ----------
    x0: start state (4n,).
    tau: applied torque per interval (K, n) [Nm].
    h: interval lengths (K,) or a scalar [s].
    dt: largest RK4 step [s]; each interval is split into ceil(h / dt) equal steps.
    sample: if given, also return the trajectory at the sub-step points (all of them).

    Returns
    -------
    x_end (4n,) and, with ``sample``, (t (M,), x (M, 4n)) of every sub-step point.
    """
    tau = np.atleast_2d(np.asarray(tau, dtype=float))
    K = tau.shape[0]
    hs = np.broadcast_to(np.asarray(h, dtype=float), (K,))
    f = robot.dynamics()
    p = ca.DM(_law_params(robot))
    xs_ = ca.SX.sym("x", 4 * robot.n)
    us_ = ca.SX.sym("u", robot.n)
    hh = ca.SX.sym("h")
    step = ca.Function("step", [xs_, us_, hh], [rk4_step(f, xs_, us_, p, hh)])
    cache: dict[int, ca.Function] = {}
    x = np.asarray(x0, dtype=float).reshape(-1)
    ts, xs = [0.0], [x.copy()]
    t = 0.0
    for k in range(K):
        m = max(1, int(math.ceil(hs[k] / dt - 1e-9)))
        if m not in cache:
            cache[m] = step.mapaccum(m)
        traj = np.asarray(cache[m](x, np.tile(tau[k][:, None], (1, m)),
                                   np.full((1, m), hs[k] / m)))
        if sample is not None:
            ts.extend(t + hs[k] / m * np.arange(1, m + 1))
            xs.extend(traj.T)
        x = traj[:, -1].copy()
        t += hs[k]
    if sample is not None:
        return x, (np.asarray(ts), np.asarray(xs))
    return x


def _resample_zoh(t_nodes: np.ndarray, tau: np.ndarray, Ts: float, t_final: float,
                  tau_rest: np.ndarray):
    """Resample a piecewise-constant input (knots t_nodes (K+1,), values tau (K, n)) onto
    slots [j Ts, (j+1) Ts), j = 0 .. ceil(t_final / Ts) - 1: each slot takes the time average
    of the input over it (which keeps the impulse of every slot), with tau_rest after
    t_nodes[-1]. Returns (J, n) values and J Ts."""
    J = int(math.ceil(t_final / Ts - 1e-9))
    K = tau.shape[0]
    # integral of the input from 0 to t, piecewise linear with knots t_nodes, then tau_rest
    cum = np.vstack([np.zeros((1, tau.shape[1])),
                     np.cumsum(tau * np.diff(t_nodes)[:, None], axis=0)])

    def integral(t):
        t = np.asarray(t, dtype=float)
        out = np.empty((t.size, tau.shape[1]))
        for i, ti in enumerate(t):
            if ti >= t_nodes[-1]:
                out[i] = cum[-1] + (ti - t_nodes[-1]) * tau_rest
            else:
                k = min(max(int(np.searchsorted(t_nodes, ti, side="right") - 1), 0), K - 1)
                out[i] = cum[k] + (ti - t_nodes[k]) * tau[k]
        return out

    edges = Ts * np.arange(J + 1)
    return np.diff(integral(edges), axis=0) / Ts, J * Ts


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
    q_start, q_goal = _vec(q_start, n, "q_start"), _vec(q_goal, n, "q_goal")
    u_max = _vec(u_max, n, "u_max")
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
    _verify_min_time(robot, res, lo, hi)
    return res


def _verify_min_time(robot, res: MinTimeResult, lo, hi) -> None:
    n = robot.n
    N = res.n_intervals
    x_end, (ts, xs) = simulate_piecewise(robot, res.x_start, res.tau, res.T / N,
                                         dt=res.verify_dt, sample=True)
    res.verify_error = float(np.max(np.abs(x_end - res.x_goal)))
    res.verify_q_error = float(np.linalg.norm(x_end[:n] - res.q_goal))
    res.sim_t, res.sim_x = ts, xs
    res.max_tau_violation = float(max(np.max(res.u - hi[None, :]), np.max(lo[None, :] - res.u)))
    # a 1 ms controller replaying the plan: slot averages; the rest input after T
    tau_ts, t_fin = _resample_zoh(res.t, res.tau, res.control_ts, res.T, res.tau_offset)
    x_ts = simulate_piecewise(robot, res.x_start, tau_ts, res.control_ts, dt=res.verify_dt)
    res.verify_error_ts = float(np.max(np.abs(x_ts - res.x_goal)))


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
    q_start, q_goal = _vec(q_start, n, "q_start"), _vec(q_goal, n, "q_goal")
    u_max = _vec(u_max, n, "u_max")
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
    _verify_settling(robot, res, lo, hi)
    return res


def settling_time(t: np.ndarray, q: np.ndarray, q_goal: np.ndarray, tol: float) -> float:
    """Last time at which ||q - q_goal||_2 > tol (0 if never): t (M,) [s], q (M, n) [rad].
    The sample after the last violation is returned (the first time it stays inside)."""
    err = np.linalg.norm(q - q_goal[None, :], axis=1)
    out = np.nonzero(err > tol)[0]
    if out.size == 0:
        return 0.0
    k = out[-1]
    return float(t[min(k + 1, t.size - 1)])


def _verify_settling(robot, res: SettlingResult, lo, hi) -> None:
    n = robot.n
    h = np.diff(res.t)
    x_end, (ts, xs) = simulate_piecewise(robot, res.x_start, res.tau, h, dt=res.verify_dt,
                                         sample=True)
    res.verify_error = float(np.max(np.abs(x_end - res.x_goal)))
    res.sim_t, res.sim_x = ts, xs
    res.sim_settling_time = settling_time(ts, xs[:, :n], res.q_goal,
                                          res.tol * (1 + res.band_slack))
    err = np.linalg.norm(xs[:, :n] - res.q_goal[None, :], axis=1)
    inside = ts >= res.t1 - 1e-12
    res.max_band_excess = float(np.max(err[inside]) - res.tol)
    res.max_tau_violation = float(max(np.max(res.u - hi[None, :]), np.max(lo[None, :] - res.u)))


# ---------------------------------------------------------------------------------------------
# storage
# ---------------------------------------------------------------------------------------------

_RESULT_TYPES = {"min_time": MinTimeResult, "settling": SettlingResult}


def _result_name(r) -> str:
    if isinstance(r, MinTimeResult):
        return "min_time"
    return f"settling_tol_{r.tol:.0e}"


def write_limits(path: str | Path, results, provenance: Mapping[str, Any] | None = None) -> Path:
    """Write limit results to an HDF5 file atomically (flexjoint.h5.atomic_h5: temp file, then
    os.replace).

    Parameters
    ----------
    results: a mapping name -> MinTimeResult | SettlingResult, or a sequence of them (named
        ``min_time`` and ``settling_tol_1e-03`` ...).
    provenance: JSON-serialisable mapping (config digest, versions, command ...), stored as the
        ``provenance`` attribute (JSON text).

    Layout: root attrs schema_version=1, kind='limits', provenance; one group per result under
    ``/results/<name>`` with attr ``type`` ('min_time' | 'settling'), scalar fields as attrs
    and arrays as datasets.
    """
    import h5py

    path = Path(path)
    if not isinstance(results, Mapping):
        items = {}
        for r in results:
            name = _result_name(r)
            if name in items:
                raise ValueError(f"two results would be named {name}; pass a mapping")
            items[name] = r
        results = items
    from .h5 import atomic_h5

    for name, r in results.items():
        if not isinstance(r, (MinTimeResult, SettlingResult)):
            raise TypeError(f"result {name}: expected MinTimeResult or SettlingResult")
    with atomic_h5(path, KIND) as fh:
        fh.attrs["provenance"] = json.dumps(dict(provenance or {}), default=_json_default,
                                            sort_keys=True)
        grp = fh.create_group("results")
        for name, r in results.items():
            g = grp.create_group(name)
            g.attrs["type"] = "min_time" if isinstance(r, MinTimeResult) else "settling"
            for f in fields(r):
                v = getattr(r, f.name)
                if isinstance(v, np.ndarray):
                    g.create_dataset(f.name, data=v)
                else:
                    g.attrs[f.name] = v
    return path


def read_limits(path: str | Path) -> dict:
    """Read a limits file -> {'provenance': dict, 'results': {name: result}, 'summary': dict}.

    Raises :class:`LimitsError` (one line) if the file is not a limits file or has another
    schema version.
    """
    from .h5 import FileFormatError, open_checked

    try:
        with open_checked(path, KIND) as fh:
            prov = json.loads(_attr_str(fh.attrs.get("provenance", "{}")))
            out = {}
            for name, g in fh["results"].items():
                cls = _RESULT_TYPES[_attr_str(g.attrs["type"])]
                kw = {}
                for f in fields(cls):
                    if f.name in g:
                        kw[f.name] = np.asarray(g[f.name][()])
                    elif f.name in g.attrs:
                        kw[f.name] = _from_attr(g.attrs[f.name])
                out[name] = cls(**kw)
    except FileFormatError as e:
        raise LimitsError(str(e)) from None
    return {"provenance": prov, "results": out, "summary": summarize(out)}


def _attr_str(v) -> str | None:
    if isinstance(v, bytes):
        return v.decode()
    return None if v is None else str(v)


def _from_attr(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)


# ---------------------------------------------------------------------------------------------
# summary and command
# ---------------------------------------------------------------------------------------------


def summarize(results: Mapping[str, Any]) -> dict:
    """Plain (JSON-friendly) summary of results: T*, settling per tol, checks, solve times."""
    s: dict[str, Any] = {"settling": {}}
    for name, r in results.items():
        if isinstance(r, MinTimeResult):
            s.update(T_star=r.T, T_star_resolution=r.resolution, T_star_status=r.status,
                     T_star_success=r.success, T_star_verify_error=r.verify_error,
                     T_star_verify_q_error=r.verify_q_error,
                     T_star_verify_error_ts=r.verify_error_ts,
                     T_star_solve_time=r.solve_time, bound_on=r.bound_on,
                     u_max=r.u_max.tolist(), n_intervals=r.n_intervals,
                     max_tau_violation=r.max_tau_violation)
        else:
            s["settling"][f"{r.tol:g}"] = dict(
                tol=r.tol, t1=r.t1, sim_settling_time=r.sim_settling_time,
                resolution=r.resolution, T_end=r.T_end, status=r.status, success=r.success,
                verify_error=r.verify_error, max_band_excess=r.max_band_excess,
                solve_time=r.solve_time, max_tau_violation=r.max_tau_violation)
    return s


def limits_command(config, tol_list: Sequence[float] = (1e-2, 1e-3), *, out=None,
                   n_intervals: int = 60, substeps: int = 4, T_end: float | None = None,
                   verbose: bool = False) -> dict:
    """Compute T* and the minimum settling times for the case in an experiment config.

    Parameters
    ----------
    config: a loaded :class:`flexjoint.config.Config` (robot, case.q_start/q_goal, mpc.u_max,
        mpc.bound_on, mpc.gravity_compensation are used).
    tol_list: settling bands [rad].
    out: optional path of an HDF5 file to write (see :func:`write_limits`).
    n_intervals: grid of both OCPs (phase 1 for settling); substeps: RK4 sub-steps.

    Returns
    -------
    dict with case, T_star [s], settling {tol: {...}} [s], verification errors, solve times
    [s], and ``file`` if written.
    """
    from .model import build_robot

    robot = build_robot(config.robot)
    case = config.case
    mpc = config.mpc
    gc = bool(getattr(mpc, "gravity_compensation", True))
    mt = min_time(robot, case.q_start, case.q_goal, mpc.u_max, mpc.bound_on,
                  n_intervals=n_intervals, substeps=substeps, gravity_compensation=gc,
                  verbose=verbose)
    results: dict[str, Any] = {"min_time": mt}
    for tol in tol_list:
        sr = min_settling(robot, case.q_start, case.q_goal, mpc.u_max, tol=float(tol),
                          bound_on=mpc.bound_on, T_end=T_end, n1=n_intervals,
                          substeps=substeps, gravity_compensation=gc, init=mt,
                          verbose=verbose)
        results[_result_name(sr)] = sr
    summary = summarize(results)
    summary.update(case=getattr(case, "name", ""), q_start=list(case.q_start),
                   q_goal=list(case.q_goal), config=getattr(config, "source", ""))
    if out is not None:
        from . import __version__

        prov = dict(config_digest=getattr(config, "digest", ""), config_text=config.text,
                    config_source=config.source, flexjoint_version=__version__,
                    casadi_version=ca.__version__, created=time.strftime("%Y-%m-%dT%H:%M:%S"),
                    n_intervals=n_intervals, substeps=substeps, tol_list=list(tol_list))
        write_limits(out, results, prov)
        summary["file"] = str(out)
    return summary


__all__ = ["MinTimeResult", "SettlingResult", "LimitsError", "min_time", "min_settling",
           "simulate_piecewise", "settling_time", "write_limits", "read_limits", "summarize",
           "limits_command", "SCHEMA_VERSION"]
