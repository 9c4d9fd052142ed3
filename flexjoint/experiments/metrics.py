"""Pure functions of a trajectory: errors, settling times, torque and solver statistics."""

from __future__ import annotations

from typing import Any

import numpy as np


def settling_time(t: np.ndarray, err: np.ndarray, tol: float) -> float:
    """First time after which err stays <= tol until the end [s]; NaN if it never settles.

    t: (T,) [s], err: (T,) error norm [rad].
    """
    if not np.isfinite(tol):
        return float("nan")
    above = np.nonzero(~(err <= tol))[0]  # a NaN error is not within the band
    if above.size == 0:
        return float(t[0])
    last = above[-1]
    if last == err.size - 1:
        return float("nan")
    return float(t[last + 1])


def percentile(x: np.ndarray, p: float) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.percentile(x, p)) if x.size else float("nan")


def run_metrics(
    t,
    q,
    q_d,
    q_start,
    tau,
    tau_mpc,
    solve_time,
    status,
    solver_ok,
    wall_time,
    settle_tol: float,
    psi_pred=None,
    psi_true=None,
) -> dict[str, Any]:
    """Summary numbers of one closed-loop run (units in the key names' docs below).

    final_error [rad], settling_time (tol settle_tol) and settling_time_2pct (2 % of the
    initial error) [s], max_abs_tau / max_abs_tau_mpc [Nm], rms_error [rad], solve time
    percentiles [s], real_time_factor (simulated / wall time), failure counts, psi_rmse [Nm]
    (predictor vs true elastic torque along the run, when given).
    """
    err = np.linalg.norm(q - q_d, axis=1)
    e0 = float(np.linalg.norm(np.asarray(q_start) - q_d))
    duration = float(t[-1] - t[0])
    m = {
        "final_error": float(err[-1]),
        "settling_time": settling_time(t, err, settle_tol),
        "settle_tol": float(settle_tol),
        "settling_time_2pct": settling_time(t, err, 0.02 * e0) if e0 > 0 else float(t[0]),
        "max_error_last_10pct": float(err[int(0.9 * err.size) :].max()),
        "rms_error": float(np.sqrt(np.mean(err**2))),
        "max_abs_tau": float(np.abs(tau).max(initial=0.0)),
        "max_abs_tau_mpc": float(np.abs(tau_mpc).max(initial=0.0)),
        "solve_time_p50": percentile(solve_time, 50),
        "solve_time_p99": percentile(solve_time, 99),
        # (not np.max(..., initial=nan): that is always nan)
        "solve_time_max": float(np.max(solve_time)) if np.size(solve_time) else float("nan"),
        "real_time_factor": duration / wall_time if wall_time > 0 else float("inf"),
        "wall_time": float(wall_time),
        "n_fallback": int(np.count_nonzero(status != 0)),
        "n_solver_fail": int(np.count_nonzero(~np.asarray(solver_ok, dtype=bool))),
        "finite_torques": bool(np.all(np.isfinite(tau))),
    }
    if psi_pred is not None and psi_true is not None:
        m["psi_rmse"] = float(np.sqrt(np.mean((psi_pred - psi_true) ** 2)))
    return m


BOUND_TOL = 1e-6  # [Nm] a torque this close to its bound counts as at the bound


def tracking_results(robot, cfg: Any, tracking, traj, tau, tau_mpc) -> dict[str, Any]:
    """The /reference group of a tracking run: the reference on the run's samples (q_ref,
    qdot_ref, theta_ref from the controller's model, tau_ff the feedforward applied on each
    period, and for the 2R tip tip / tip_ref (T, 2) [m]) and, under "metrics", tracking_rms
    and tracking_max (||q - q_ref|| over the run [rad]), tip_rms / tip_max [m] (2R),
    time_at_bound [s] (any joint's bounded torque within BOUND_TOL of its bound)."""
    T = traj.t.shape[0]
    n = robot.n
    X = tracking.X[0 : 2 * T : 2]  # x_ref at t_k
    lay = robot.layout
    q_ref = X[:, lay.q]
    err = np.linalg.norm(traj.q - q_ref, axis=1)
    tau_ff = tracking.tau[1 : 2 * tau.shape[0] : 2]
    u_max = np.asarray(cfg.mpc.u_max, dtype=float)
    bounded = tau if cfg.mpc.bound_on == "total" else tau_mpc
    at_bound = np.any(np.abs(bounded) >= u_max[None, :] - BOUND_TOL, axis=1)
    metrics = {
        "tracking_rms": float(np.sqrt(np.mean(err**2))),
        "tracking_max": float(err.max()),
        "time_at_bound": float(np.count_nonzero(at_bound) * cfg.sim.dt),
        "max_abs_tau_ff": float(np.abs(tau_ff).max(initial=0.0)),
    }
    out: dict[str, Any] = {
        "q_ref": q_ref,
        "qdot_ref": X[:, lay.qdot],
        "theta_ref": X[:, lay.theta],
        "tau_ff": tau_ff,
        "kind": str(getattr(cfg.case.reference, "kind", "")),
    }
    if n == 2:
        from ..model.reference import forward_kinematics_2r

        l1, l2 = robot.params.length
        tip, tip_ref = forward_kinematics_2r(traj.q, l1, l2), forward_kinematics_2r(q_ref, l1, l2)
        e = np.linalg.norm(tip - tip_ref, axis=1)
        metrics.update(tip_rms=float(np.sqrt(np.mean(e**2))), tip_max=float(e.max()))
        out.update(tip=tip, tip_ref=tip_ref)
    out["metrics"] = metrics
    return out
