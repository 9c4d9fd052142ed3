"""The results of the limit OCPs as data: :class:`MinTimeResult`, :class:`SettlingResult`.

Units: time [s], angles [rad], torques [Nm]; states x (4n,) = (q, theta, qdot, thetadot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .verify import CONTROL_TS, VERIFY_DT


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
    max_tau_violation: the largest bound violation of IPOPT's own solution, before the plan
        is clipped to the bounds (<= 0 when respected; IPOPT relaxes bounds by ~1e-8) [Nm].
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


__all__ = ["LimitsError", "MinTimeResult", "SettlingResult"]
