"""The bounds side of the condensed QP: the terminal box's and the link limits' rows, their
bounds set from the rollout's values, their zero-order back-offs (``mpc.uncertainty``), and
the check of a QP solution against every bound and row (each step, in its latency).

:class:`QPBounds` is mixed into :class:`~flexjoint.control.condense.CondensedQP` (moved out
of condense.py at stop 42: the same code). It reads the QP's problem, sizes and buffers, all
set in :class:`~flexjoint.control.condense.CondensedQP`'s constructor.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import finite
from .native import address


class QPBounds:
    """The rows' bounds, the back-offs and the solution check of a condensed QP (module
    docstring)."""

    # (the QP's, set in its constructor)
    prob: Any
    K: int
    nv: int
    ncon: int
    nbox: int
    nlink: int
    A: np.ndarray
    lba: np.ndarray
    uba: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    link_lo: np.ndarray
    link_hi: np.ndarray
    _lower: np.ndarray
    _upper: np.ndarray
    _backoff_q: np.ndarray | None
    _backoff_theta: np.ndarray | None
    _av: np.ndarray
    _lb_all: np.ndarray
    _ub_all: np.ndarray
    _vbuf: np.ndarray
    _check: Any
    _check_ptrs: tuple
    # (the QP's methods)
    _ptr: Any

    @property
    def backoff_q(self) -> np.ndarray | None:
        """Zero-order back-offs (nN,) [rad] of the link limits, (k, joint) order; None: none."""
        return self._backoff_q

    @backoff_q.setter
    def backoff_q(self, b: np.ndarray | None) -> None:
        self._backoff_q = b
        if self.nlink:  # (lower + b) - q: the operations of the rows' bounds before
            self.link_lo[:] = self._lower if b is None else self._lower + b
            self.link_hi[:] = self._upper if b is None else self._upper - b

    @property
    def backoff_theta(self) -> np.ndarray | None:
        """Zero-order back-offs (nK,) [rad] of the terminal box; None: none applied."""
        return self._backoff_theta

    @backoff_theta.setter
    def backoff_theta(self, b: np.ndarray | None) -> None:
        self._backoff_theta = b
        eps = self.prob.box_eps
        if b is None:
            self.box_lo[:], self.box_hi[:] = -eps, eps
        elif self.prob.box_hard:  # a hard box cannot shrink below zero width
            bb = np.minimum(b, eps)
            self.box_lo[:], self.box_hi[:] = -eps + bb, eps - bb
        else:
            self.box_lo[:], self.box_hi[:] = -eps + b, eps - b

    def _box_bounds(self, e: np.ndarray) -> None:
        """Bounds of the terminal box's rows from the values e (nK,) = theta_k - theta_ref_k:
        (the limit, back-off applied) - e; a soft box's other half of rows is unbounded."""
        m = self.prob.n * self.K
        if self.prob.box_hard:
            np.subtract(self.box_lo, e, out=self.lba[:m])
            np.subtract(self.box_hi, e, out=self.uba[:m])
        else:
            np.subtract(self.box_hi, e, out=self.uba[:m])
            np.subtract(self.box_lo, e, out=self.lba[m : 2 * m])

    def _link_bounds(self, qs: np.ndarray) -> None:
        """Bounds of the link rows from the link angles qs (nN,) of the rollout, (k, joint)
        order, tightened by the back-offs if set."""
        r0, m = self.nbox, qs.size
        np.subtract(self.link_lo, qs, out=self.lba[r0 : r0 + m])
        np.subtract(self.link_hi, qs, out=self.uba[r0 + m : r0 + 2 * m])

    def use_violation_check(self, check: Any) -> None:
        """:meth:`violation` by the kernel's ``fj_violation`` (``check``:
        :func:`~flexjoint.control.native.violation_check`) from now on."""
        self._check = check
        self._check_ptrs = (address(self._av), address(self._lb_all), address(self._ub_all))

    def violation(self, v: np.ndarray) -> float:
        """Largest violation of the QP's bounds and rows by the solution v (nv,) (0 inside;
        NaN where v is not finite). This runs every step, in its latency: by the kernel's
        one C call where :meth:`use_violation_check` gave it (``mpc.jit``: 2.3 against 7.2
        us measured alone, 4 of the report design's 30 us of latency in the loop, stop 37),
        else ufunc reductions on preallocated buffers, one maximum over both sides of every
        bound and row (two until stop 37). The two agree to rounding (A v summed in another
        order): a check, not the controller's numbers."""
        nv, av = self.nv, self._av  # av = (v, A v) against (lb, ub) stacked
        av[:nv] = v
        if self._check is not None:
            pav, plb, pub = self._check_ptrs
            return float(self._check(nv, self.ncon, self._ptr(self.A), pav, plb, pub))
        if not finite(v):
            return float("nan")
        t = self._vbuf
        if self.ncon:
            np.dot(self.A, v, out=av[nv:])
        np.subtract(self._lb_all, av, out=t[0])
        np.subtract(av, self._ub_all, out=t[1])
        return max(0.0, float(t.max()))


__all__ = ["QPBounds"]
