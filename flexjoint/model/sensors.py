"""Position encoders of an elastic-joint arm: what a controller measures of the state.

Each joint carries two absolute encoders, one on the link (q) and one on the motor (theta);
velocities are not measured. :class:`Encoders` turns a state x = (q, theta, qdot, thetadot)
(4n,) [rad, rad, rad/s, rad/s] into a measurement y = (q, theta) (2n,) [rad]:

* additive Gaussian noise of standard deviation ``noise_q`` (link) and ``noise_theta``
  (motor) [rad] (electrical noise, eccentricity, interpolation error of the encoder);
* then quantisation to the nearest count, step = 2 pi / ``counts_per_rev`` [rad]
  (e.g. 2**17 counts: step 4.8e-5 rad; ``None``: an ideal, continuous encoder).

:meth:`Encoders.measurement_variance` is the variance a Kalman filter should assume per
channel: the noise variance plus step^2 / 12, quantisation treated as uniform noise on
+-step/2 (Widrow's model; exact in distribution when the signal moves over many counts
between samples, an upper bound of the error's spread otherwise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

VARIANCE_FLOOR = 1e-16  # [rad^2] least variance reported: (1e-8 rad)^2, a well-posed filter


@dataclass(frozen=True)
class Encoders:
    """Link and motor encoders of every joint.

    Attributes
    ----------
    counts_per_rev: counts per revolution (e.g. 2**17); ``None``: no quantisation.
    noise_q, noise_theta: standard deviations of the Gaussian noise added to the link and
        motor angles before quantisation [rad]; 0 draws no random numbers.
    """

    counts_per_rev: int | None = None
    noise_q: float = 0.0
    noise_theta: float = 0.0

    def __post_init__(self) -> None:
        c = self.counts_per_rev
        if c is not None and (isinstance(c, bool) or int(c) != c or c < 1):
            raise ValueError(f"counts_per_rev must be a positive integer or None, got {c!r}")
        for name in ("noise_q", "noise_theta"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite standard deviation >= 0, got {v!r}")

    @property
    def step(self) -> float:
        """Angle of one count [rad]: 2 pi / counts_per_rev, or 0.0 without quantisation."""
        return 0.0 if self.counts_per_rev is None else 2 * math.pi / self.counts_per_rev

    @property
    def noisy(self) -> bool:
        """Whether :meth:`measure` draws random numbers (a noise std is nonzero)."""
        return self.noise_q > 0 or self.noise_theta > 0

    def measure(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """y = (q, theta) (2n,) [rad] of the state x (4n,): noise added, then rounded to the
        nearest count. Draws 2n standard normals from ``rng`` when a noise std is nonzero
        (the same number whichever channel is noisy), none otherwise."""
        x = np.asarray(x, dtype=float)
        if x.ndim != 1 or x.size % 4:
            raise ValueError(f"x must be a state of shape (4n,), got shape {x.shape}")
        n = x.size // 4
        if self.noisy:
            y = rng.standard_normal(2 * n)
            y[:n] *= self.noise_q
            y[n:] *= self.noise_theta
            y += x[: 2 * n]
        else:
            y = x[: 2 * n].copy()
        h = self.step
        if h > 0:
            y /= h
            np.rint(y, out=y)  # (what np.round does at 0 decimals, without its wrapper)
            y *= h
        return y

    def measurement_variance(self, n: int) -> np.ndarray:
        """Variance of each channel of y (2n,) [rad^2]: noise^2 + step^2 / 12, at least
        :data:`VARIANCE_FLOOR` (ideal encoders still give a well-posed Kalman gain)."""
        quant = self.step**2 / 12
        r = np.concatenate(
            [np.full(n, self.noise_q**2 + quant), np.full(n, self.noise_theta**2 + quant)]
        )
        return np.maximum(r, VARIANCE_FLOOR)


__all__ = ["Encoders", "VARIANCE_FLOOR"]
