"""Elastic-torque laws psi(z), z = q - theta.

A law maps the deflection z (n,) [rad] to the elastic torque psi (n,) [Nm] that appears with
a plus sign in the link equation and a minus sign in the motor equation (report eqs. 12-13):

    M(q) qdd + c + g + psi(z) + D qd = 0,        B thdd - psi(z) + D thd = tau.

Laws are pluggable: the plant uses the true law, the NMPC's predictor may use another one
(wrong stiffness, a learned GP, ...). A law provides

* ``casadi(z, p)``: a CasADi expression of psi for a symbolic z (n,) and parameter vector p
  (``n_params`` entries; learned laws pass their data through p so a retrain changes numbers,
  not the solver);
* ``params()``: the numeric value of p, a float array (n_params,);
* ``numpy(z)``: psi for a batch z (m, n) -> (m, n);
* ``potential(z)`` (optional): the elastic energy, used for energy checks.
"""

from __future__ import annotations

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
    """A law the plant can have: also its elastic energy and inverse (for the equilibrium)."""

    def potential(self, z: Any) -> Any: ...

    def invert(self, tau: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class CubicLaw:
    """psi_i(z) = k1_i z_i + k2_i z_i^3 (report eq. 38), per joint.

    k1: (n,) [Nm/rad], k2: (n,) [Nm/rad^3]. Monotone for k1 > 0, k2 >= 0.
    """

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


def law_from_config(e: Any) -> CubicLaw:
    """The analytic law of an ``ElasticConfig`` (the plant, or an analytic predictor); learned
    laws (gp, nn) are loaded by :func:`flexjoint.learning.models.load_law`."""
    if e.law == "cubic":
        return CubicLaw(tuple(e.k1), tuple(e.k2))
    raise ValueError(f"law {e.law} is not analytic; load it with flexjoint.learning")
