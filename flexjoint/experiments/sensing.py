"""Encoders and a state estimator in the closed loop (``sim.sensors``): what the controller
and the online learner see instead of the true state."""

from __future__ import annotations

import time
from typing import Any

import numpy as np


class Sensing:
    """Encoders + estimator in the loop: :meth:`estimate` measures the true state x (4n,)
    (y = (q, theta) (2n,), seeded noise and quantisation) and returns the estimator's
    corrected state; :meth:`predict` propagates it with the applied torque. Logs y and the
    estimates of every sample."""

    def __init__(self, cfg: Any, robot: Any, law: Any, p: np.ndarray, steps: int, jit: bool = True):
        """cfg: the SimConfig (its sensors section, seed and dt); jit: the EKF compiled."""
        from ..control.base import NUMERICAL_FAILURES
        from ..control.difference_estimator import DifferenceEstimator
        from ..control.estimator import KalmanEstimator
        from ..model.integrators import discretize
        from ..model.sensors import Encoders

        sc = cfg.sensors
        assert sc is not None
        n = robot.n
        self.encoders = Encoders(sc.counts_per_rev, sc.noise_q, sc.noise_theta)
        # its own stream: the sensor noise does not shift any other random draw
        self.rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x5E05]))
        est = sc.estimator
        self.estimator: Any
        if est.kind == "kalman":
            F = discretize(robot.dynamics(law), cfg.dt, "euler", 1, name="F_est")
            self.estimator = KalmanEstimator(
                F, n, p, self.encoders.measurement_variance(n), dt=cfg.dt, q_std=est.q_std, jit=jit
            )
        else:
            self.estimator = DifferenceEstimator(n, cfg.dt, cutoff_hz=est.cutoff_hz)
        self.Y = np.empty((steps + 1, 2 * n))
        self.X = np.empty((steps + 1, 4 * n))
        self.time = np.zeros(steps + 1)  # [s] estimator work per sample (correct + predict)
        self.k = 0
        self.failures = 0  # estimator updates that failed (the filter restarted)
        self._failures = NUMERICAL_FAILURES

    def estimate(self, x: np.ndarray) -> np.ndarray:
        y = self.encoders.measure(x, self.rng)  # the sensor, not the estimator: not timed
        t0 = time.perf_counter()
        try:
            xe = self.estimator.correct(y)
        except self._failures:  # a broken update must not stop the robot: restart the
            self.failures += 1  # filter at the measured angles, at rest
            self.estimator.reset(np.concatenate([y, np.zeros_like(y)]))
            xe = self.estimator.correct(y)
        self.time[self.k] += time.perf_counter() - t0
        self.Y[self.k], self.X[self.k] = y, xe
        self.k += 1
        return xe

    def predict(self, tau: np.ndarray) -> None:
        t0 = time.perf_counter()
        self.estimator.predict(tau)
        self.time[self.k - 1] += time.perf_counter() - t0

    def set_params(self, p: np.ndarray) -> None:
        self.estimator.set_params(p)

    def results(self, X_true: np.ndarray, lay: Any) -> tuple[dict[str, Any], dict[str, float]]:
        """(the /estimator group: y, x_est; metrics: estimation RMS of each state block)."""
        k = min(self.k, X_true.shape[0])
        E = self.X[:k] - X_true[:k]
        metrics = {
            f"estimation_rms_{name}": float(np.sqrt(np.mean(E[:, sl] ** 2)))
            for name, sl in (
                ("q", lay.q),
                ("theta", lay.theta),
                ("qdot", lay.qdot),
                ("thetadot", lay.thetadot),
            )
        }
        et = self.time[: max(k - 1, 1)]  # the last sample has no prediction
        metrics["estimator_failures"] = int(self.failures)
        metrics["estimator_time_p50"] = float(np.median(et))
        metrics["estimator_time_max"] = float(et.max())
        return {"y": self.Y[:k], "x_est": self.X[:k], "time": self.time[:k]}, metrics


__all__ = ["Sensing"]
