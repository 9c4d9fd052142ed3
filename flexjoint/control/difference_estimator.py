"""The simple state estimator to compare the EKF with (:class:`DifferenceEstimator`,
``sim.sensors.estimator.kind: difference``): positions as measured, velocities as the backward
difference of the measured positions through a first-order low-pass. The interface is
:class:`~flexjoint.control.estimator.Estimator`'s. Moved out of :mod:`.estimator` at stop 39:
the same code.
"""

from __future__ import annotations

import math

import numpy as np

from .estimator import _state

CUTOFF_HZ = 100.0  # [Hz] low-pass of the finite-difference velocities


class DifferenceEstimator:
    """Positions as measured, velocities by backward difference through a low-pass.

    v_raw_k = (y_k - y_{k-1}) / dt, v_k = v_{k-1} + alpha (v_raw_k - v_{k-1}) with
    alpha = 1 - exp(-2 pi f_c dt) (the exact discretisation of a first-order low-pass of
    cutoff f_c); ``cutoff_hz=None``: no filter (alpha = 1), the raw difference.

    Parameters
    ----------
    n: number of joints.
    dt: the sampling period [s].
    cutoff_hz: f_c [Hz], default :data:`CUTOFF_HZ` = 100 Hz. At dt = 1 ms (alpha = 0.47) it
        passes the 2R arm's elastic modes (5.5 and 8.6 Hz) with 5 degrees of phase lag and a
        1.6 ms delay (1.6 control steps), and it cuts the standard deviation of white
        difference noise by 1.8x (variance factor alpha / (2 - alpha) = 0.30); a lower cutoff
        smooths more but its lag degrades the damping of the elastic modes. In the sweep of
        :class:`KalmanEstimator` (cutoffs 50 ... 300 Hz) 100 Hz gave the least velocity RMS
        error where encoder noise dominates (mild motion with 17-bit encoders: 0.012 rad/s,
        raw difference 0.024; fast motion with 14-bit ones: 0.094, raw 0.16); in fast motion
        with 17-bit encoders its lag costs more than it filters (0.073, raw 0.033).
    x0: initial state (4n,); ``None``: the first :meth:`correct` starts from (y, 0).

    Shapes: ``x`` (4n,), y (2n,). The velocity of the first step is a backward difference
    from x0's positions, filtered from x0's velocities.
    """

    def __init__(
        self,
        n: int,
        dt: float,
        cutoff_hz: float | None = CUTOFF_HZ,
        x0: np.ndarray | None = None,
    ):
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        if cutoff_hz is not None and not (cutoff_hz > 0):
            raise ValueError(f"cutoff_hz must be > 0 or None, got {cutoff_hz!r}")
        self.n, self.dt, self.cutoff_hz = n, float(dt), cutoff_hz
        self.alpha = 1.0 if cutoff_hz is None else 1.0 - math.exp(-2 * math.pi * cutoff_hz * dt)
        self._x = np.zeros(4 * n)
        self._v = np.zeros(2 * n)
        self._ready = False
        if x0 is not None:
            self.reset(x0)

    @property
    def x(self) -> np.ndarray:
        """The current estimate (4n,) (a copy)."""
        return self._x.copy()

    def reset(self, x0: np.ndarray) -> None:
        """Start from x0 (4n,): its positions are the previous sample, its velocities the
        filter's state."""
        self._x[:] = _state(x0, self.n)
        self._ready = True

    def correct(self, y: np.ndarray) -> np.ndarray:
        """Update with y = (q, theta) (2n,) [rad]; returns the estimate (4n,)."""
        m = 2 * self.n
        y = np.asarray(y, dtype=float)
        if y.shape != (m,):
            raise ValueError(f"y must have shape ({m},), got {y.shape}")
        x, v = self._x, self._v
        if not self._ready:
            x[:m] = y
            x[m:] = 0.0
            self._ready = True
            return x.copy()
        np.subtract(y, x[:m], out=v)
        v /= self.dt  # the raw backward difference
        v -= x[m:]
        v *= self.alpha
        x[m:] += v  # low-pass: v_k = v_{k-1} + alpha (v_raw - v_{k-1})
        x[:m] = y
        return x.copy()

    def predict(self, tau: np.ndarray) -> None:
        """Nothing: the estimate depends on the measurements only."""

    def set_params(self, p: np.ndarray) -> None:
        """Nothing: no model."""


__all__ = ["CUTOFF_HZ", "DifferenceEstimator"]
