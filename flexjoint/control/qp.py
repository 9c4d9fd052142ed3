"""QP backends of the RTI solver behind one ``solve(qp, refresh) -> QPResult``.

* :class:`DAQPBackend` (default): the DAQP C library through the ``daqp`` package with its
  workspace kept across steps, so its working set warm-starts the next solve, and without a
  refresh (only g and the bounds changed) the factorisation of H is reused. CasADi's own
  daqp plugin neither warm-starts nor exposes that workspace (3x slower here).
  With ``factorization="lapack"`` the backend factorises H itself (LAPACK: H = L L',
  L^-1 by dtrtri) and hands DAQP the QP in w = L' v, where the Hessian is the identity:
  min 1/2 |w|^2 + (L^-1 g)'w s.t. [L^-T; A L^-T] w within the bounds. DAQP detects the
  identity and skips its own factorisation, whose plain loops cost O(nv^3) at every refresh
  (0.2 ms at nv = 70, 5-8 ms at nv = 210 on the 2-core VM against 0.03 / 0.5 ms here);
  between refreshes each solve costs two products with L^-1 more (a few us).
* :class:`ConicBackend`: a CasADi ``conic`` plugin (qpoases, osqp), cold-started each call;
  it needs the Hessian every step (``hessian_refresh: 1``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from scipy.linalg import lapack

from .condense import CondensedQP

BIG = 1e30  # DAQP's bound for none (the free dummy row's)


class QPResult(NamedTuple):
    """x (nv,): the solution (NaN when unusable); cost: 1/2 x'Hx + g'x; ok: the solver
    reports success; iterations; message: why it failed (empty on success). (A NamedTuple
    as :class:`~flexjoint.control.base.SolveResult` is: made in every step's latency.)"""

    x: np.ndarray
    cost: float
    ok: bool
    iterations: int
    message: str = ""


class DAQPBackend:
    """DAQP with a persistent workspace (module docstring)."""

    name = "daqp"

    def __init__(self, qp: CondensedQP, max_iter: int = 1000, factorization: str = "daqp"):
        import daqp  # the DAQP C library

        self._daqp = daqp
        self.max_iter = int(max_iter)
        nv, ncon = qp.nv, qp.ncon
        self._model: Any = None
        if factorization not in ("daqp", "lapack"):
            raise ValueError(f"factorization must be daqp or lapack, got {factorization!r}")
        self.lapack = factorization == "lapack"
        if self.lapack:  # the transformed QP's buffers (module docstring)
            self._Li = np.zeros((nv, nv))  # L^-1, lower triangular
            self._M = np.zeros((nv + ncon, nv))  # [L^-T; A L^-T]: every bound a row
            self._f = np.zeros(nv)  # L^-1 g
            self._eye = np.eye(nv)
            self._L: np.ndarray | None = None  # the kernel's Cholesky factor (compiled)
        self._A1 = np.zeros((1, nv))  # DAQP wants at least one general row:
        self._bu1 = np.full(nv + 1, BIG)  # a free dummy row when the QP has none
        self._bl1 = np.full(nv + 1, -BIG)

    def reset(self) -> None:
        """Forget the workspace: the next solve starts cold."""
        self._model = None

    def factorise(self, qp: CondensedQP) -> bool:
        """Hand DAQP the whole QP (H, A, g, bounds) without solving: its factorisation is
        done now (the preparation phase); the next ``solve(qp, refresh=False)`` changes only
        g and the bounds. False if DAQP (or LAPACK) refused the data."""
        return self._load(qp, True) is None

    def _load(self, qp: CondensedQP, refresh: bool) -> str | None:
        """Give DAQP the QP in ``qp``'s buffers (all of it, or with ``refresh`` False only g
        and the bounds); None, or why it was refused (the workspace is then dropped)."""
        A, bu, bl = self._rows(qp)
        H, f = qp.H, qp.g
        if self.lapack:
            if refresh or self._model is None:
                if not self._factor(qp, A):
                    self._model = None
                    return "cholesky of H failed (not positive definite)"
                A = self._M
            else:
                A = None  # unchanged
            np.dot(self._Li, qp.g, out=self._f)
            H, f = self._eye, self._f
        if self._model is None:
            self._model = self._daqp.Model()
            self._model.settings = {"iter_limit": self.max_iter}
            flag = self._model.setup(H, f, A, bu, bl)
        elif refresh:
            if self.lapack:  # H stays the identity: only the rows change
                flag = self._model.update(f=f, A=A, bupper=bu, blower=bl)
            else:
                flag = self._model.update(H=H, f=f, A=A, bupper=bu, blower=bl)
        else:
            flag = self._model.update(f=f, bupper=bu, blower=bl)
        flag = flag[0] if isinstance(flag, tuple) else flag
        if flag is not None and flag < 0:
            self._model = None
            return f"daqp setup failed ({flag})"
        return None

    def _factor(self, qp: CondensedQP, A: np.ndarray) -> bool:
        """L^-1 and the rows [L^-T; A L^-T] of the transformed QP (False: H not PD); with
        the QP's condensing kernel (``mpc.condensing: compiled``) in C, else by LAPACK."""
        if qp.kernel is not None:
            if self._L is None:
                self._L = np.zeros_like(self._Li)
            ptr = qp._ptr  # (H: the QP's own array, which a background refresh swaps)
            nv = qp.nv  # the kernel: U'U = H, L^-1 and M[:nv] = L^-T; the rows A L^-T by BLAS
            info = qp.kernel.fj_factor(nv, ptr(qp.H), ptr(self._L), ptr(self._Li), ptr(self._M))
            if info != 0 or not np.isfinite(self._Li).all():
                return False
            if qp.ncon:
                np.matmul(A, self._M[:nv], out=self._M[nv:])
            return True
        try:
            L = np.linalg.cholesky(qp.H)
        except np.linalg.LinAlgError:
            return False
        Li, info = lapack.dtrtri(L, lower=1)
        if info != 0 or not np.isfinite(Li).all():
            return False
        self._Li[:] = Li
        nv = qp.nv
        self._M[:nv] = Li.T
        if qp.ncon:
            np.matmul(A, Li.T, out=self._M[nv:])
        return True

    def _rows(self, qp: CondensedQP):
        """DAQP's rows and their bounds: the QP's bounds and rows' bounds as they are, +-inf
        where there is none (DAQP takes a bound beyond its 1e30 for none: until stop 37
        they were clipped to +-1e30 first, two ufuncs a step; the closed loops, iterations
        and verdicts of 13 configurations bit for bit either way, DAQP writes nothing
        into them); with no row, the bounds and a free dummy row."""
        nv = qp.nv
        if qp.ncon or self.lapack:  # (transformed, every bound is a row)
            return qp.A, qp._ub_all, qp._lb_all
        self._bu1[:nv], self._bl1[:nv] = qp._ub_all[:nv], qp._lb_all[:nv]
        return self._A1, self._bu1, self._bl1

    def solve(self, qp: CondensedQP, refresh: bool = True) -> QPResult:
        """Solve the QP in ``qp``'s buffers. With ``refresh`` False only g and the bounds
        changed since the last solve (or the last :meth:`factorise`)."""
        nv = qp.nv
        why = self._load(qp, refresh)
        if why is not None:
            return QPResult(np.full(nv, np.nan), float("nan"), False, 0, why)
        x, f, flag, info = self._model.solve()
        ok = flag >= 1
        if not ok:
            self._model = None  # start the next solve from a clean workspace
        if self.lapack:
            x = self._Li.T @ x  # v = L^-T w (the objective's value is the same)
        return QPResult(
            np.asarray(x),
            float(f),
            ok,
            int(info["iterations"]),
            "" if ok else f"daqp exit flag {flag}",
        )


class ConicBackend:
    """A CasADi conic plugin (``qpoases``, ``osqp``), dense, cold-started."""

    def __init__(self, qp: CondensedQP, name: str):
        import casadi as ca

        from .functions import Buffered

        self.name = name
        opts: dict = {"error_on_fail": False}
        if name == "qpoases":
            opts["printLevel"] = "none"
        elif name == "osqp":
            opts["osqp"] = {
                "verbose": False,
                "eps_abs": 1e-9,
                "eps_rel": 1e-9,
                "max_iter": 50000,
                "polish": True,
            }
        solver = ca.conic(
            "rti_qp",
            name,
            {"h": ca.Sparsity.dense(qp.nv, qp.nv), "a": ca.Sparsity.dense(qp.ncon, qp.nv)},
            opts,
        )
        self._qp = Buffered(solver)

    def reset(self) -> None:
        pass

    def solve(self, qp: CondensedQP, refresh: bool = True) -> QPResult:
        sol, cost, _, _ = self._qp(qp.H, qp.g, qp.A, qp.lba, qp.uba, qp.lbx, qp.ubx)
        return QPResult(sol, float(cost[0]), True, 1)


def make_backend(
    name: str, qp: CondensedQP, max_iter: int = 1000, factorization: str = "daqp"
) -> DAQPBackend | ConicBackend:
    """The backend ``name`` (daqp | qpoases | osqp) for the QP layout of ``qp``;
    ``factorization`` (daqp | lapack): who factorises H for DAQP (module docstring)."""
    if name == "daqp":
        return DAQPBackend(qp, max_iter, factorization)
    return ConicBackend(qp, name)


__all__ = ["QPResult", "DAQPBackend", "ConicBackend", "make_backend"]
