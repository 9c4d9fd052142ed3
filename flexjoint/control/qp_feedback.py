"""The split phases' side of the condensed QP (``mpc.split_phases``): its sensitivities to the
initial state x_0, kept at a refresh, and the QP moved to the measured state to first order
at the feedback, as acados' ``rti_phase`` 2 does.

:class:`QPFeedback` is mixed into :class:`~flexjoint.control.condense.CondensedQP`. A
refresh (:meth:`~flexjoint.control.condense.CondensedQP.linearised`) keeps, with
``sensitivity`` on, Gx[k] = d x_{k+1} / d x_0 = A_k ... A_0 and from it the sensitivities of
g (2 Y' Yx), of the terminal box's rows and of the link rows to x_0
(:meth:`~QPFeedback.keep_sensitivities`); the feedback at the measured x_0 + dx0 then moves
g and the rows' bounds by these times dx0 (:meth:`~QPFeedback.feedback`, from the refresh's
own QP; :meth:`~QPFeedback.feedback_prepared`, from a gradient step prepared at a predicted
state, :meth:`~QPFeedback.keep_prepared`). H and A stay, so DAQP keeps its factorisation.
With the condensing kernel (``mpc.condensing: compiled``) Gx and 2 Y' Yx come from C
(:meth:`~flexjoint.control.native.CompiledCondensing.sensitivities`).
"""

from __future__ import annotations

from typing import Any

import numpy as np


class QPFeedback:
    """Sensitivities to x_0 and the first-order feedback of a condensed QP (module
    docstring). It reads the QP's problem, sizes, buffers and bound setters, all set in
    :class:`~flexjoint.control.condense.CondensedQP`'s constructor."""

    # (the QP's, set in its constructor)
    prob: Any
    kernel: Any
    K: int
    nU: int
    nbox: int
    nlink: int
    ncon: int
    g: np.ndarray
    lba: np.ndarray
    uba: np.ndarray
    _compiled: Any
    _diag_stage: bool
    _stage_rows: np.ndarray
    _stage_w: np.ndarray
    # (the QP's methods)
    _steps: Any
    _box_bounds: Any
    _link_bounds: Any

    def _init_feedback(self, n: int, N: int, ncon: int) -> None:
        """The buffers, allocated once: the sensitivities of the residuals, box and link
        rows to x_0, kept by ``linearised()`` for :meth:`feedback` (a first-order correction
        to the measured state), and :meth:`keep_prepared`'s copies."""
        nx = 4 * n
        self.sensitivity = False
        self.prepared_steps = False  # gradient steps prepared too (feedback_prepared)
        self._Gx = np.zeros((N, nx, nx))
        self._Wx = np.zeros((n * N + ncon, nx))  # [d g / d x_0; d row / d x_0]
        self._Arx = self._Wx[n * N :]  # the rows' sensitivities to x_0 (a view)
        self._dW = np.zeros(n * N + ncon)  # feedback_prepared's _Wx dx0
        self._sens_args: tuple | None = None  # linearised(sensitivities=False)'s, kept for later
        self._Y: np.ndarray | None = None  # the residuals' Jacobians in dU and x_0 (numpy)
        self._Yx: np.ndarray | None = None
        # keep_prepared()'s copies: g and the rows' bounds of a prepared gradient step
        self._gp, self._lbap, self._ubap = np.zeros(n * N), np.zeros(ncon), np.zeros(ncon)

    def keep_sensitivities(self) -> None:
        """The sensitivities of the last :meth:`linearised` (``sensitivities=False``), kept:
        call before anything writes g or the stage matrices it read."""
        args, self._sens_args = self._sens_args, None
        if args is not None:
            self._keep_sensitivities(*args)

    def _keep_sensitivities(self, A: np.ndarray, Y: np.ndarray, dX, X) -> None:
        """Gx[k] = d x_{k+1} / d x_0 = A_k ... A_0 and the rows of the residuals (Yx), the
        box (theta rows) and the link limits (q rows) in x_0, with Y and the box / link
        values at the linearisation point."""
        pr = self.prob
        N, nx, n = pr.N, 4 * pr.n, pr.n
        Gx = self._Gx
        cost = pr.cost
        kernel = self.kernel
        if kernel is not None:  # Gx and 2 Y'Yx = 2 W Gx in C (A: stage-major, contiguous)
            self._compiled.sensitivities(self, A)
            self._Y = self._Yx = None
        else:
            Gx[0] = A[0]
            mm = np.matmul
            for a, (src, dst) in zip(A[1:], self._steps(Gx, False)):
                mm(a, src, out=dst)
            if cost.has_stage and N > 1:
                if self._diag_stage:
                    Ys = Gx[:-1, self._stage_rows, :] * self._stage_w[None, :, None]
                else:
                    Ys = cost.C @ Gx[:-1]
                self._Yx = np.concatenate([Ys.reshape(-1, nx), cost.L @ Gx[-1]])
            else:
                self._Yx = cost.L @ Gx[-1]
            self._Y = Y  # (a new array of linearised(): no copy needed)
        K = self.K
        if K:
            th = pr.layout.theta
            self._Gthx = Gx[N - K :, th, :].reshape(n * K, nx)
            self._e0 = (dX[th, N - K :]).T.reshape(-1).copy()
        if self.nlink:
            self._Gqx = Gx[:, pr.layout.q, :].reshape(n * N, nx)
            self._qs0 = X[pr.layout.q, :].T.reshape(-1).copy()
        self._g0 = self.g[: self.nU].copy()
        # every row's value in x_0 (the rows of A in dU, their sensitivity to x_0 instead)
        Arx = self._Arx
        if K:
            m = n * K
            Arx[:m] = self._Gthx
            if not pr.box_hard:
                Arx[m : 2 * m] = self._Gthx
        if self.nlink:
            r0, m = self.nbox, n * N
            Arx[r0 : r0 + m] = self._Gqx
            Arx[r0 + m : r0 + 2 * m] = self._Gqx
        if self.prepared_steps and kernel is None:  # feedback_prepared's: [2 Y' Yx; Arx]
            assert self._Yx is not None
            np.matmul(Y.T, self._Yx, out=self._Wx[: self.nU])
            self._Wx[: self.nU] *= 2.0

    def feedback(self, dx0: np.ndarray) -> None:
        """The QP of the last :meth:`linearised` moved to x_0 + dx0 to first order: g gains
        2 Y' Yx dx0, the box and link rows their sensitivities times dx0; H and A stay (so a
        solver keeps its factorisation). Needs ``sensitivity`` on before linearised."""
        nU = self.nU
        if self.kernel is not None:  # (2 Y'Yx kept as one matrix)
            self.g[:nU] = self._g0 + self._Wx[:nU] @ dx0
        else:
            assert self._Y is not None and self._Yx is not None
            self.g[:nU] = self._g0 + 2.0 * (self._Y.T @ (self._Yx @ dx0))
        if self.K:
            self._box_bounds(self._e0 + self._Gthx @ dx0)
        if self.nlink:
            self._link_bounds(self._qs0 + self._Gqx @ dx0)

    def keep_prepared(self) -> None:
        """Remember g and the rows' bounds of a gradient step prepared at a predicted state
        (split phases, every step prepared) for :meth:`feedback_prepared`."""
        self._gp[:] = self.g[: self.nU]
        if self.ncon:
            self._lbap[:] = self.lba
            self._ubap[:] = self.uba

    def feedback_prepared(self, dx0: np.ndarray) -> None:
        """The gradient step of :meth:`keep_prepared` moved to x_0 + dx0 to first order with
        the sensitivities of the last :meth:`linearised` (as :meth:`feedback`): g gains
        2 Y' Yx dx0, each row's bounds lose the row's value change (d row / d x_0) dx0; the
        bounds on dU do not depend on x_0. Needs ``sensitivity`` on before linearised."""
        nU, d = self.nU, self._dW  # (nU + ncon,): g's change, then each row's value change
        np.dot(self._Wx, dx0, out=d)
        np.add(self._gp, d[:nU], out=self.g[:nU])
        if self.ncon:
            np.subtract(self._lbap, d[nU:], out=self.lba)
            np.subtract(self._ubap, d[nU:], out=self.uba)


__all__ = ["QPFeedback"]
