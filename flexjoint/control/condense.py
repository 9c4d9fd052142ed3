"""The condensed Gauss-Newton QP of one RTI step, in numpy (no CasADi here).

Around a plan Ubar (N, n) with rollout x_1 .. x_N, the QP in the decision vector
v = (dU (nN,), s (nK,), the soft box's slacks) is

    min 1/2 v' H v + g' v   s.t.  lbx <= v <= ubx,   lba <= A v <= uba,

with dU the change of the plan. The state residuals r(U) = (C (x_k - x_d), L (x_N - x_d))
are linearised through the sensitivities G_k = d x_{k+1} / dU (block-lower-triangular,
G_k[:, block j] = A_k ... A_{j+1} B_j), so H = 2 Y'Y + smoothing + input weight and
g = 2 Y'r + input gradient (Y = dr/dU). :class:`CondensedQP` owns every buffer (allocated once)
and fills them in place: :meth:`CondensedQP.linearised` after a rollout with Jacobians (a
"refresh"), :meth:`CondensedQP.gradient_only` with an exact gradient and unchanged H, A.

With a ``kernel`` (``mpc.condensing: compiled``, :mod:`flexjoint.control.native`) the
refresh's G, H, g and the sensitivities to x_0 come from C instead (``condense_kernel.c``):
the Hessian by the backward recursion P_k = C'C + A_k' P_{k+1} A_k, block (i, j <= i) of Y'Y
being B_i' P_{i+1} G_i[:, block j], so no Y is formed; the same QP to rounding (1e-15
relative), not bit for bit the numpy one's.

The split phases' side, the QP's sensitivities to x_0 and its first-order move to the
measured state, is :class:`~flexjoint.control.qp_feedback.QPFeedback`, mixed in; the rows'
bounds, their zero-order back-offs and the check of a solution against every bound are
:class:`~flexjoint.control.qp_bounds.QPBounds`, mixed in too.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .native import CompiledCondensing, address
from .problem import Problem
from .qp_bounds import QPBounds
from .qp_feedback import QPFeedback


def smooth_matrices(n: int, N: int) -> tuple[np.ndarray, np.ndarray]:
    """D (nN, nN): (D U)_k = u_k - u_{k-1} with u_{-1} taken out; E (nN, n) adds -u_{-1}."""
    D = np.eye(n * N)
    D[n:, :-n] -= np.eye(n * (N - 1))
    E = np.zeros((n * N, n))
    E[:n] = np.eye(n)
    return D, E


def stage_matrices(roll: tuple, n: int, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rollout X (4n, N) = x_1 .. x_N and the stage Jacobians A (N, 4n, 4n), B (N, 4n, n)
    (A[k] = d x_{k+1} / d x_k) from ``rti_lin``'s flat outputs (Xf, Af, Bf, ...) (views)."""
    nx = 4 * n
    Xf, Af, Bf = roll[:3]
    X = Xf.reshape(N, nx).T
    A = Af.reshape(N, nx, nx).transpose(0, 2, 1)
    B = Bf.reshape(N, n, nx).transpose(0, 2, 1)
    return X, A, B


class CondensedQP(QPBounds, QPFeedback):
    """Buffers and fill rules of the condensed QP of ``prob`` (module docstring).

    Attributes (filled in place): H (nv, nv), g (nv,), A (ncon, nv), lba, uba (ncon,),
    lbx, ubx (nv,); nv = nN + box slacks (nK, soft box) + link slacks (n, with link
    limits); ncon = nK (hard box) or 2 nK (soft box), + 2 nN with link limits (lower rows,
    then upper rows, each in (k, joint) order)."""

    REG = 1e-9  # added to the Hessian's diagonal: dU-directions the cost does not see

    def __init__(self, prob: Problem, kernel: Any = None):
        """``kernel``: the condensing kernel in C (:func:`~flexjoint.control.native.
        condense_kernel`), None: numpy."""
        self.prob = prob
        self.kernel = kernel
        n, N, nx = prob.n, prob.N, 4 * prob.n
        cost = prob.cost
        self.nU = n * N
        self.K = K = prob.box_rows
        self.nslack = 0 if (prob.box_hard or K == 0) else n * K
        # link limits: one slack per joint (after the box's), 2 rows per step and joint
        self.nlink = n if prob.has_link_limits else 0
        self.nv = nv = n * N + self.nslack + self.nlink
        self.nbox = n * K if prob.box_hard else 2 * n * K
        self.ncon = ncon = self.nbox + (2 * n * N if self.nlink else 0)
        # the rows' limits with the zero-order back-offs applied ((k, joint) order, set by
        # the backoff_q / backoff_theta setters): row bounds = limit - the rollout's value
        eps = prob.box_eps
        self.box_lo, self.box_hi = np.full(n * K, -eps), np.full(n * K, eps)  # [rad]
        self._backoff_q: np.ndarray | None = None
        self._backoff_theta: np.ndarray | None = None
        self._init_feedback(n, N, ncon)  # split phases' buffers (QPFeedback)
        self._D, _ = smooth_matrices(n, N)  # the smoothing rows (the Hessian's constant)
        self._srow, self._gD = np.zeros(n * N), np.zeros(n * N)  # _input_terms buffers
        self._Hs = 2.0 * cost.smooth * (self._D.T @ self._D)
        self._Ru = np.kron(np.eye(N), cost.R) if cost.has_input_weight else None
        self._Hconst = self._Hs + self.REG * np.eye(n * N)
        if self._Ru is not None:
            self._Hconst += 2.0 * self._Ru
        # the bounds and the rows' bounds in one buffer each (lbx, lba, ... are views)
        self._lb_all, self._ub_all = np.zeros(nv + ncon), np.zeros(nv + ncon)
        self._av, self._vbuf = np.zeros(nv + ncon), np.zeros((2, nv + ncon))  # violation()
        self._check: Any = None  # the kernel's fj_violation (use_violation_check)
        self._check_ptrs: tuple = ()
        self.lbx, self.ubx = self._lb_all[:nv], self._ub_all[:nv]
        self.lba, self.uba = self._lb_all[nv:], self._ub_all[nv:]
        if self.nslack:
            self.lbx[n * N :] = 0.0
            self.ubx[n * N :] = np.inf
        self.H = np.zeros((nv, nv))
        self._G = np.zeros((N, nx, n * N))
        # what is derived from a buffer once (the recursions' views, the kernel's addresses),
        # keyed by the buffer: a background refresh swaps the buffers of two QPs
        self._derived: dict[tuple[int, str], tuple[np.ndarray, Any]] = {}
        self._compiled: Any = None  # the kernel's side: its weights, work buffers, calls
        if kernel is not None:
            self._compiled = CompiledCondensing(kernel, prob)
        kk, jj = np.meshgrid(np.arange(N), np.arange(n), indexing="ij")
        self._bk, self._bj = kk.ravel(), (kk * n + jj).ravel()
        # stage cost rows: a diagonal selection (the report's design) or a general C
        C = cost.C
        self._diag_stage = bool(C.shape[0] > 0 and np.all(np.count_nonzero(C, axis=1) == 1))
        if self._diag_stage:
            self._stage_rows = np.argmax(C != 0, axis=1)
            self._stage_w = C[np.arange(C.shape[0]), self._stage_rows]
        self.g = np.zeros(nv)
        self.A = np.zeros((ncon, nv))
        if self.nslack:
            m = n * K
            sl = slice(n * N, n * N + m)
            self.H[sl, sl] = 2.0 * cost.rho2 * np.eye(m)
            self.g[sl] = cost.rho1
            self.A[:m, sl] = -np.eye(m)
            self.A[m : 2 * m, sl] = np.eye(m)
            self.lba[:m] = -np.inf
            self.uba[m : 2 * m] = np.inf
        if self.nlink:  # rows: lower (q + Gq dU + s >= lower), then upper (... - s <= upper)
            # the slack in units of sig = 1/sqrt(2 rho2): its Hessian entry is 1, like the
            # QP's others in scale; unscaled (2e7 beside 1e-3) DAQP needed 4x the iterations
            ls = slice(nv - n, nv)
            rho1, rho2 = prob.link_rho1, prob.link_rho2
            sig = 1.0 / np.sqrt(2.0 * rho2) if rho2 > 0 else 1.0 / max(rho1, 1.0)
            self.link_slack_unit = sig  # [rad] per unit of the QP's slack variable
            self.lbx[ls], self.ubx[ls] = 0.0, np.inf
            self.H[ls, ls] = 2.0 * rho2 * sig**2 * np.eye(n)
            self.g[ls] = rho1 * sig
            r0, m = self.nbox, n * N
            tile = sig * np.tile(np.eye(n), (N, 1))  # row (k, joint) -> the joint's slack
            self.A[r0 : r0 + m, ls] = tile
            self.A[r0 + m : r0 + 2 * m, ls] = -tile
            self.uba[r0 : r0 + m] = np.inf
            self.lba[r0 + m : r0 + 2 * m] = -np.inf
            self._lower = np.tile(np.asarray(prob.link_lower, dtype=float), N)
            self._upper = np.tile(np.asarray(prob.link_upper, dtype=float), N)
        self.link_lo = self._lower.copy() if self.nlink else np.zeros(0)  # [rad] (nN,)
        self.link_hi = self._upper.copy() if self.nlink else np.zeros(0)

    def fused_outputs(self) -> dict[int, np.ndarray]:
        """The QP's buffers that the fused gradient function (functions.rti_grad_qp) writes,
        by its output index: g, the bounds on dU, the box rows', the link rows'."""
        nU, m, r0, nL = self.nU, self.prob.n * self.K, self.nbox, self.nU if self.nlink else 0
        box_l = self.lba[:m] if self.prob.box_hard else self.lba[m : 2 * m]
        return {
            2: self.g[:nU],
            3: self.lbx[:nU],
            4: self.ubx[:nU],
            5: box_l,
            6: self.uba[:m],
            7: self.lba[r0 : r0 + nL],
            8: self.uba[r0 + nL : r0 + 2 * nL],
        }

    def linearised(
        self,
        X: np.ndarray,
        A: np.ndarray,
        B: np.ndarray,
        Ubar: np.ndarray,
        u_prev: np.ndarray,
        sensitivities: bool = True,
        g_formed: bool = False,
    ) -> float:
        """Fill H, g, A and the bounds from the rollout X (4n, N) = x_1 .. x_N and the stage
        Jacobians A (N, 4n, 4n), B (N, 4n, n) of Ubar (N, n); returns the cost at Ubar. With
        ``sensitivity`` set, the sensitivities to x_0 are kept too (now, or with
        ``sensitivities=False`` at the next :meth:`keep_sensitivities`: the same numbers).
        ``g_formed``: :meth:`form_G` ran already on these A, B (numpy condensing)."""
        pr = self.prob
        n, N = pr.n, pr.N
        nU = self.nU
        G = self._G  # G[k] = d x_{k+1} / dU, causal: columns > k zero
        if self.kernel is None and not g_formed:  # (the kernel forms G itself)
            self.form_G(A, B)
        dX = X - pr.X_ref  # the state reference of x_1 .. x_N
        H, g = self.H, self.g
        Y: np.ndarray | None = None
        if self.kernel is not None:  # G, H (constants included) and g in C
            A, rr = self._compiled.condense(self, A, B, dX)  # (A: stage-major, contiguous)
        else:
            cost = pr.cost
            Lt = cost.L
            if cost.has_stage and N > 1:
                if self._diag_stage:  # selection of state rows: fancy indexing, no products
                    Ys = G[:-1, self._stage_rows, :] * self._stage_w[None, :, None]
                    rs = (dX[self._stage_rows, :-1] * self._stage_w[:, None]).T.reshape(-1)
                else:
                    Ys = cost.C @ G[:-1]
                    rs = (cost.stage_residual(dX[:, :-1])).T.reshape(-1)
                Y = np.concatenate([Ys.reshape(-1, nU), Lt @ G[-1]])
                r = np.concatenate([rs, cost.terminal_residual(dX[:, -1])])
            else:
                Y, r = Lt @ G[-1], cost.terminal_residual(dX[:, -1])
            Hu = H[:nU, :nU]
            np.matmul(Y.T, Y, out=Hu)
            Hu *= 2.0
            Hu += self._Hconst  # smoothness, input weight and the regularisation
            np.matmul(Y.T, r, out=g[:nU])
            g[:nU] *= 2.0
            rr = float(r @ r)
        u_flat = Ubar.reshape(-1)
        cost0 = rr + self._input_terms(u_flat, u_prev)
        K = self.K
        if K:
            th = pr.layout.theta
            Gth = G[N - K :, th, :].reshape(n * K, nU)  # rows (k, joint), k = N-K+1 .. N
            e = (dX[th, N - K :]).T.reshape(-1)  # theta_k - theta_ref_k
            if pr.box_hard:
                self.A[: self.nbox, :nU] = Gth
            else:
                m = n * K
                self.A[:m, :nU] = Gth
                self.A[m : 2 * m, :nU] = Gth
            self._box_bounds(e)
        if self.nlink:
            r0, m = self.nbox, n * N
            Gq = G[:, pr.layout.q, :].reshape(m, nU)  # rows (k, joint), k = 1 .. N
            self.A[r0 : r0 + m, :nU] = Gq
            self.A[r0 + m : r0 + 2 * m, :nU] = Gq
            self._link_bounds(X[pr.layout.q, :].T.reshape(-1))
        if self.sensitivity:
            self._sens_args = (A, Y, dX, X)
            if sensitivities:
                self.keep_sensitivities()
        return cost0

    def form_G(self, A: np.ndarray, B: np.ndarray) -> None:
        """G[k] = d x_{k+1} / dU (N, 4n, nU) from the stage Jacobians A (N, 4n, 4n), B (N,
        4n, n): the numpy condensing's first part (:meth:`linearised` runs it, or the
        interleaved refresh as a piece of its own before ``linearised(g_formed=True)``)."""
        nx = 4 * self.prob.n
        G = self._G
        G[self._bk, :, self._bj] = B.transpose(0, 2, 1).reshape(-1, nx)  # block k: B_k
        mm = np.matmul  # G[k][:, :kn] = A_k G[k-1][:, :kn], on views made once
        for a, (src, dst) in zip(A[1:], self._steps(G, True)):
            mm(a, src, out=dst)

    def _once(self, buf: np.ndarray, what: str, make: Any) -> Any:
        """``make(buf)``, made once per buffer (the entry keeps the buffer alive, so its id
        is not reused while the entry stands; a buffer swapped in gets its own)."""
        got = self._derived.get((id(buf), what))
        if got is None or got[0] is not buf:
            got = self._derived[(id(buf), what)] = (buf, make(buf))
        return got[1]

    def _steps(self, buf: np.ndarray, causal: bool) -> list:
        """(operand, result) views of the recursion buf[k] = A_k buf[k-1], k = 1 .. N-1
        (``causal``: the first k n columns only; the rest stay zero), made once per buffer."""
        n, N = self.prob.n, self.prob.N
        if causal:
            return self._once(
                buf,
                "causal",
                lambda b: [(b[k - 1, :, : k * n], b[k, :, : k * n]) for k in range(1, N)],
            )
        return self._once(buf, "steps", lambda b: list(zip(b[:-1], b[1:])))

    def _ptr(self, a: np.ndarray) -> int:
        """The address of ``a``'s data (C-contiguous float64), looked up once per array."""
        return self._once(a, "ptr", address)

    @property
    def state_sensitivity(self) -> np.ndarray:
        """G (N, 4n, nU): d x_{k+1} / dU of the last :meth:`linearised` (a view)."""
        return self._G

    def add_residuals(self, J: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Add a least-squares term |r + J dU|^2 (r (m,), J (m, nU)) to the QP of the last
        :meth:`linearised`: H += 2 J'J, g += 2 J'r (also in the copy :meth:`feedback` starts
        from). Returns 2 J'r (nU,)."""
        nU = self.nU
        gr = 2.0 * (J.T @ r)
        self.H[:nU, :nU] += 2.0 * (J.T @ J)
        self.g[:nU] += gr
        if self.sensitivity:
            self._g0 += gr
        return gr

    def gradient_only(
        self,
        gs: np.ndarray,
        e: np.ndarray,
        Vs: float,
        Ubar: np.ndarray,
        u_prev: np.ndarray,
        qs: np.ndarray | None = None,
    ) -> float:
        """Between Hessian refreshes: the exact state-cost gradient gs (nN,), the box values
        e (nK,) = theta_k - theta_d and the state cost Vs of Ubar; H and A stay. Returns the
        cost at Ubar.

        A fixed point (dU = 0) is a KKT point of the exact problem whenever no terminal-box
        row is active (with active rows, stationarity holds with the box Jacobian of the last
        refresh, at most hessian_refresh - 1 steps old)."""
        u_flat = Ubar.reshape(-1)
        self.g[: self.nU] = gs
        cost0 = float(Vs) + self._input_terms(u_flat, u_prev)
        if self.K:
            self._box_bounds(e)
        if self.nlink:
            assert qs is not None, "link limits need the link angles of the rollout"
            self._link_bounds(qs)
        return cost0

    def _input_terms(self, u_flat: np.ndarray, u_prev: np.ndarray) -> float:
        """Add the input costs (smoothness, u'Ru) to g and set the bounds on dU; returns
        their cost at the linearisation point. g[:nU] holds the state-cost gradient."""
        smooth = self.prob.cost.smooth
        nU, n = u_flat.size, self.prob.n
        # srow = D u - E u_prev = (u_0 - u_prev, u_1 - u_0, ...) and D' srow, by slices:
        # each entry is one subtraction, as in the matrix products (two nonzeros per row)
        srow, gD = self._srow, self._gD
        srow[:] = u_flat
        srow[n:] -= u_flat[:-n]
        srow[:n] -= u_prev
        np.subtract(srow[:-n], srow[n:], out=gD[:-n])
        gD[-n:] = srow[-n:]
        g = self.g
        g[:nU] += 2.0 * smooth * gD
        cost = smooth * float(srow @ srow)
        if self._Ru is not None:
            Ru = self._Ru @ u_flat
            g[:nU] += 2.0 * Ru
            cost += float(u_flat @ Ru)
        pr = self.prob  # per-interval bounds (k, joint) order: they move with a feedforward
        np.subtract(pr.stage_lb.reshape(-1), u_flat, out=self.lbx[:nU])
        np.subtract(pr.stage_ub.reshape(-1), u_flat, out=self.ubx[:nU])
        return cost


__all__ = ["CondensedQP", "smooth_matrices", "stage_matrices"]
