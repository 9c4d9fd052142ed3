"""Elastic-torque laws psi(z), z = q - theta, of real joints and of the report.

A law maps the deflection z (n,) [rad] to the elastic torque psi (n,) [Nm] that appears with
a plus sign in the link equation and a minus sign in the motor equation (report eqs. 12-13):

    M(q) qdd + c + g + psi(z) + D qd = 0,        B thdd - psi(z) + D thd = tau.

Laws are pluggable: the plant uses a true (analytic) law, the NMPC's predictor may use another
one (wrong stiffness, a learned GP, a prior plus a learned residual). Every law provides

* ``casadi(z, p)``: a CasADi expression of psi for a symbolic z (n,) and parameter vector p
  (``n_params`` entries; learned laws pass their data through p so a retrain changes numbers,
  not the solver);
* ``params()``: the numeric value of p, a float array (n_params,);
* ``numpy(z)``: psi for a batch z (m, n) -> (m, n).

Analytic laws (:class:`AnalyticLaw`: the plant's, and priors) also give ``derivative(z)``
(the stiffness dpsi_i/dz_i [Nm/rad], (m, n)), ``invert(tau)`` (z with psi(z) = tau, per
joint, for the equilibrium) and ``potential(z)`` (the elastic energy [J], for energy checks).
All analytic laws here act per joint, are odd (psi(-z) = -psi(z)), strictly increasing and
C-infinity, so the inverse exists and is unique.

The laws:

* :class:`CubicLaw` ``cubic``: psi = k1 z + k2 z^3 (report eq. 38, Table 1: k1 = 1e3,
  k2 = 1e2); ``hardening`` is the same form with a large k2 (default 1.5e5 Nm/rad^3: the
  stiffness k1 + 3 k2 z^2 is 5.5 k1 at z = 0.1 rad).
* :class:`HarmonicDriveLaw` ``harmonic_drive``: the three-segment torsional stiffness that
  harmonic-drive catalogues publish (Harmonic Drive AG engineering data, e.g. CHA series,
  doc. 1018854 12/2015, sec. 4.2 "Calculation of the torsion angle": K1 = 6.7e4, K2 = 1.1e5,
  K3 = 1.2e5 Nm/rad below T1 = 29 Nm, between T1 and T2 = 108 Nm and above T2, i.e.
  K1/K3 = 0.56, K2/K3 = 0.92, T1/T2 = 0.27). Slope k1 up to the deflection z1 = t1/k1, k2 up
  to z2 = z1 + (t2 - t1)/k2, k3 beyond. Defaults scaled to our rated stiffness and torque
  (k3 = 1000 Nm/rad, 100 Nm): k1 = 550, k2 = 880 Nm/rad, t1 = 20, t2 = 70 Nm (ratios 0.55,
  0.88, 0.29). The breaks are smoothed to C-infinity with softplus ramps of width
  w = smooth * z1 (default 0.1 z1; see :func:`ramp`): the slope changes over about +-3 w.
* :class:`BacklashLaw` ``backlash``: a smoothed dead zone of +-b rad (default 1e-3): slope
  k_in inside (default 1 Nm/rad, a thousandth of k: contact lubricant and preload), k
  outside; same smoothing as above with w = smooth * b. Near a zero static torque (g(q_d) ~ 0
  inside the dead zone) the equilibrium deflection is still unique (the law is strictly
  increasing) but a tiny torque moves it across the whole zone, and the linearisation at the
  set point has the inner stiffness k_in: the link is nearly decoupled from the motor there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class ElasticLaw(Protocol):
    """What the model and the NMPC need of any law, analytic or learned."""

    @property
    def n(self) -> int: ...

    @property
    def name(self) -> str: ...

    @property
    def n_params(self) -> int: ...

    def params(self) -> np.ndarray: ...

    def casadi(self, z, p=None): ...

    def numpy(self, z: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class AnalyticLaw(ElasticLaw, Protocol):
    """A law the plant can have (or a prior): also stiffness, inverse and elastic energy."""

    def derivative(self, z: np.ndarray) -> np.ndarray: ...

    def potential(self, z: Any) -> Any: ...

    def invert(self, tau: np.ndarray) -> np.ndarray: ...


def _is_casadi(z: Any) -> bool:
    import casadi as ca

    return isinstance(z, (ca.SX, ca.MX, ca.DM))


def _softplus(x: Any, sym: bool) -> Any:
    """log(1 + e^x), overflow-free, numpy or CasADi."""
    if sym:
        import casadi as ca

        return ca.fmax(x, 0) + ca.log1p(ca.exp(-ca.fabs(x)))
    return np.logaddexp(0.0, x)


def ramp(z: Any, a: Any, w: Any, sym: bool = False) -> Any:
    """The odd smooth ramp w [sp((z - a)/w) - sp((-z - a)/w)], sp = softplus: about 0 for
    |z| < a and sign(z) (|z| - a) beyond, with a C-infinity transition of width ~w; its
    derivative sigma((z - a)/w) + sigma((-z - a)/w) is in (0, 1]. a, w > 0 [rad]."""
    return w * (_softplus((z - a) / w, sym) - _softplus((-z - a) / w, sym))


def ramp_slope(z: np.ndarray, a: Any, w: Any) -> np.ndarray:
    def sig(x):
        return 0.5 * (1.0 + np.tanh(0.5 * x))

    return sig((z - a) / w) + sig((-z - a) / w)


class _PerJointLaw:
    """Shared parts of the analytic per-joint laws: no parameters, inverse by a bracketed
    root search, energy by quadrature."""

    n_params = 0

    @property
    def n(self) -> int:
        raise NotImplementedError

    def params(self) -> np.ndarray:
        return np.zeros(0)

    def numpy(self, z: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def derivative(self, z: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _joint(self, i: int, s: float) -> float:
        z = np.zeros(self.n)
        z[i] = s
        return float(self.numpy(z[None, :])[0, i])

    def invert(self, tau: np.ndarray) -> np.ndarray:
        """z (n,) with psi_i(z_i) = tau_i for each joint (strictly increasing laws)."""
        from scipy.optimize import brentq

        tau = np.asarray(tau, dtype=float).reshape(-1)
        out = np.zeros_like(tau)
        for i, t in enumerate(tau):
            if t == 0.0:
                continue
            hi = 1e-3
            while abs(self._joint(i, math.copysign(hi, t))) < abs(t) and hi < 1e3:
                hi *= 2.0
            a, b = (0.0, hi) if t > 0 else (-hi, 0.0)
            out[i] = brentq(
                lambda s, i=i, t=t: self._joint(i, s) - t,
                a,
                b,
                xtol=1e-15,
                rtol=4 * np.finfo(float).eps,
                maxiter=200,
            )
        return out

    def potential(self, z: Any) -> float:
        """U_e(z) = sum_i int_0^{z_i} psi_i(s) ds [J] (adaptive quadrature)."""
        from scipy.integrate import quad

        z = np.asarray(z, dtype=float).reshape(-1)
        return float(
            sum(
                quad(
                    lambda s, i=i: self._joint(i, s), 0.0, zi, limit=200, epsabs=1e-13, epsrel=1e-12
                )[0]
                for i, zi in enumerate(z)
            )
        )


@dataclass(frozen=True)
class CubicLaw:
    """psi_i(z) = k1_i z_i + k2_i z_i^3 (report eq. 38), per joint.

    k1: (n,) [Nm/rad], k2: (n,) [Nm/rad^3]. Monotone for k1 > 0, k2 >= 0. ``name`` is
    ``cubic`` or ``hardening`` (the same form with a large k2)."""

    k1: tuple[float, ...]
    k2: tuple[float, ...]
    name: str = "cubic"

    @property
    def n(self) -> int:
        return len(self.k1)

    @property
    def n_params(self) -> int:
        return 0

    def params(self) -> np.ndarray:
        return np.zeros(0)

    def casadi(self, z, p=None):
        import casadi as ca

        k1 = ca.DM(self.k1)
        k2 = ca.DM(self.k2)
        return k1 * z + k2 * z**3

    def numpy(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        return np.asarray(self.k1) * z + np.asarray(self.k2) * z**3

    def derivative(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        return np.asarray(self.k1) + 3.0 * np.asarray(self.k2) * z**2

    def potential(self, z):
        """U_e(z) = sum_i k1_i z_i^2 / 2 + k2_i z_i^4 / 4 [J]; works on numpy or CasADi z."""
        import casadi as ca

        if isinstance(z, (ca.SX, ca.MX, ca.DM)):
            zs: Any = z
            return ca.sum1(ca.DM(self.k1) * zs**2 / 2 + ca.DM(self.k2) * zs**4 / 4)
        z = np.asarray(z, dtype=float)
        return float(np.sum(np.asarray(self.k1) * z**2 / 2 + np.asarray(self.k2) * z**4 / 4))

    def invert(self, tau: np.ndarray) -> np.ndarray:
        """z with psi(z) = tau, per joint (psi strictly monotone): real root of the cubic."""
        tau = np.asarray(tau, dtype=float)
        out = np.empty_like(tau)
        for i, (a, b, t) in enumerate(zip(self.k1, self.k2, tau)):
            if b == 0.0:
                out[i] = t / a
                continue
            roots = np.roots([b, 0.0, a, -t])
            real = roots[np.abs(roots.imag) < 1e-9 * max(1.0, np.abs(roots).max())].real
            out[i] = real[np.argmin(np.abs(real))] if real.size else t / a
        return out


@dataclass(frozen=True)
class HarmonicDriveLaw(_PerJointLaw):
    """Three-segment stiffness of a harmonic drive, smoothed (module docstring).

    k1, k2, k3 (n,) [Nm/rad]: slopes below t1, between t1 and t2, above t2 (n,) [Nm];
    smooth: the ramp width as a fraction of the first break deflection z1 = t1 / k1."""

    k1: tuple[float, ...]
    k2: tuple[float, ...]
    k3: tuple[float, ...]
    t1: tuple[float, ...]
    t2: tuple[float, ...]
    smooth: float = 0.1
    name: str = "harmonic_drive"

    @property
    def n(self) -> int:
        return len(self.k1)

    def _arrays(self):
        k1, k2, k3 = (np.asarray(v, dtype=float) for v in (self.k1, self.k2, self.k3))
        t1, t2 = np.asarray(self.t1, dtype=float), np.asarray(self.t2, dtype=float)
        z1 = t1 / k1
        z2 = z1 + (t2 - t1) / k2
        return k1, k2, k3, z1, z2, self.smooth * z1

    @property
    def breaks(self) -> tuple[np.ndarray, np.ndarray]:
        """The break deflections z1, z2 (n,) [rad] of the unsmoothed law."""
        _, _, _, z1, z2, _ = self._arrays()
        return z1, z2

    def casadi(self, z, p=None):
        import casadi as ca

        k1, k2, k3, z1, z2, w = (ca.DM(v) for v in self._arrays())
        return k1 * z + (k2 - k1) * ramp(z, z1, w, True) + (k3 - k2) * ramp(z, z2, w, True)

    def numpy(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        k1, k2, k3, z1, z2, w = self._arrays()
        return k1 * z + (k2 - k1) * ramp(z, z1, w) + (k3 - k2) * ramp(z, z2, w)

    def derivative(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        k1, k2, k3, z1, z2, w = self._arrays()
        return k1 + (k2 - k1) * ramp_slope(z, z1, w) + (k3 - k2) * ramp_slope(z, z2, w)


@dataclass(frozen=True)
class BacklashLaw(_PerJointLaw):
    """A smoothed dead zone (module docstring): k_in (n,) [Nm/rad] inside +-b (n,) [rad],
    k (n,) [Nm/rad] outside; smooth: the ramp width as a fraction of b."""

    k: tuple[float, ...]
    b: tuple[float, ...]
    k_in: tuple[float, ...]
    smooth: float = 0.1
    name: str = "backlash"

    @property
    def n(self) -> int:
        return len(self.k)

    def _arrays(self):
        k, b, k_in = (np.asarray(v, dtype=float) for v in (self.k, self.b, self.k_in))
        return k, b, k_in, self.smooth * b

    def casadi(self, z, p=None):
        import casadi as ca

        k, b, k_in, w = (ca.DM(v) for v in self._arrays())
        return k_in * z + (k - k_in) * ramp(z, b, w, True)

    def numpy(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        k, b, k_in, w = self._arrays()
        return k_in * z + (k - k_in) * ramp(z, b, w)

    def derivative(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        k, b, k_in, w = self._arrays()
        return k_in + (k - k_in) * ramp_slope(z, b, w)


__all__ = [
    "ElasticLaw",
    "AnalyticLaw",
    "CubicLaw",
    "HarmonicDriveLaw",
    "BacklashLaw",
    "ramp",
]
