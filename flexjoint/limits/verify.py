"""Re-simulation checks of the limit OCPs' solutions (fine RK4 of the true plant).

The optimal input, held piecewise constant on the OCP's intervals (and, secondarily, sampled
and held on a Ts = 1 ms control grid), drives a fine RK4 simulation of the plant from the
start state; the checks report the final-state error against the target rest state and, for
settling, the settling time seen by the simulation.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from ..experiments.metrics import settling_time
from ..model.integrators import rk4_step

#: default fine step of the verification simulation [s]
VERIFY_DT = 1.0e-4
#: default control period for the secondary verification on a sampled grid [s]
CONTROL_TS = 1.0e-3
#: relative slack of the band when measuring settling on a re-simulation
BAND_SLACK = 1.0e-2


def law_params(robot: Any) -> np.ndarray:
    """The plant law's parameter vector (empty for analytic laws)."""
    return np.asarray(robot.law.params(), dtype=float).reshape(-1)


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
    p = ca.DM(law_params(robot))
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
        traj = np.asarray(cache[m](x, np.tile(tau[k][:, None], (1, m)), np.full((1, m), hs[k] / m)))
        if sample is not None:
            ts.extend(t + hs[k] / m * np.arange(1, m + 1))
            xs.extend(traj.T)
        x = traj[:, -1].copy()
        t += hs[k]
    if sample is not None:
        return x, (np.asarray(ts), np.asarray(xs))
    return x


def resample_zoh(
    t_nodes: np.ndarray, tau: np.ndarray, Ts: float, t_final: float, tau_rest: np.ndarray
):
    """Resample a piecewise-constant input (knots t_nodes (K+1,), values tau (K, n)) onto
    slots [j Ts, (j+1) Ts), j = 0 .. ceil(t_final / Ts) - 1: each slot takes the time average
    of the input over it (which keeps the impulse of every slot), with tau_rest after
    t_nodes[-1]. Returns (J, n) values and J Ts."""
    J = int(math.ceil(t_final / Ts - 1e-9))
    K = tau.shape[0]
    # integral of the input from 0 to t, piecewise linear with knots t_nodes, then tau_rest
    cum = np.vstack(
        [np.zeros((1, tau.shape[1])), np.cumsum(tau * np.diff(t_nodes)[:, None], axis=0)]
    )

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


def verify_min_time(robot: Any, res: Any) -> None:
    """Fill the verification fields of a MinTimeResult in place."""
    q = robot.layout.q
    N = res.n_intervals
    x_end, (ts, xs) = simulate_piecewise(
        robot, res.x_start, res.tau, res.T / N, dt=res.verify_dt, sample=True
    )
    res.verify_error = float(np.max(np.abs(x_end - res.x_goal)))
    res.verify_q_error = float(np.linalg.norm(x_end[q] - res.q_goal))
    res.sim_t, res.sim_x = ts, xs
    # a 1 ms controller replaying the plan: slot averages; the rest input after T
    tau_ts, t_fin = resample_zoh(res.t, res.tau, res.control_ts, res.T, res.tau_offset)
    x_ts = simulate_piecewise(robot, res.x_start, tau_ts, res.control_ts, dt=res.verify_dt)
    res.verify_error_ts = float(np.max(np.abs(x_ts - res.x_goal)))


def verify_settling(robot: Any, res: Any) -> None:
    """Fill the verification fields of a SettlingResult in place; the settling time of the
    re-simulation uses the closed loop's own rule (:func:`flexjoint.experiments.metrics.
    settling_time`) with the band widened by ``band_slack``."""
    h = np.diff(res.t)
    x_end, (ts, xs) = simulate_piecewise(
        robot, res.x_start, res.tau, h, dt=res.verify_dt, sample=True
    )
    res.verify_error = float(np.max(np.abs(x_end - res.x_goal)))
    res.sim_t, res.sim_x = ts, xs
    err = np.linalg.norm(xs[:, robot.layout.q] - res.q_goal[None, :], axis=1)
    res.sim_settling_time = settling_time(ts, err, res.tol * (1 + res.band_slack))
    inside = ts >= res.t1 - 1e-12
    res.max_band_excess = float(np.max(err[inside]) - res.tol)


__all__ = [
    "simulate_piecewise",
    "resample_zoh",
    "verify_min_time",
    "verify_settling",
    "law_params",
    "VERIFY_DT",
    "CONTROL_TS",
    "BAND_SLACK",
]
