"""The GP's variance in an RTI controller's loop (``mpc.uncertainty``): the zero-order
propagation of the state covariance along the plan, the back-offs of the link limits and the
terminal box from it, and the cautious cost (``variance_cost``).

:class:`VarianceInTheLoop` is mixed into :class:`~flexjoint.control.rti.RTIController`: it
reads the controller's problem (``prob``), QP (``qp``), compiled rollout (``_rollout``) and
propagation (``_zo``), the GP's variance evaluator (``_variance``), the cautious cost's
gradient buffer (``_var_g``) and background refresh (``_bg``), all set in its constructor.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .condense import CondensedQP


class VarianceInTheLoop:
    """The zero-order back-offs and the cautious cost of an RTI controller (module
    docstring)."""

    prob: Any
    qp: CondensedQP
    _rollout: Any
    _zo: Any
    _variance: Any
    _var_g: np.ndarray | None
    _bg: Any
    backoff: np.ndarray | None
    backoff_time: float

    VAR_STEP = 1e-6  # [rad] central-difference step of a variance without a closed-form gradient

    VAR_FLOOR = 1e-12  # [Nm^2] least variance in the residual sqrt(w v) (its Jacobian ~ 1/r)

    def variance_gradient(self, X: np.ndarray) -> float:
        """The cautious cost w sum_k trace Sigma_GP(z_k), k = 1 .. N, at the rollout X (4n, N),
        in Gauss-Newton form like the other terms: residuals r_k = sqrt(w v_k), v_k the trace,
        J_k = w dv_k/dz G_z,k / (2 r_k) through the refresh's sensitivities, so H gains
        2 J'J (a first-order term alone overshoots: with a large w the plan left the data)
        and g the cost's gradient 2 J'r, which the gradient steps keep until the next
        refresh. dv/dz in closed form where the evaluator gives it (``trace_gradient``, a
        GP's), else by central differences of the evaluator. Returns the cost's value."""
        pr = self.prob
        n, N = pr.n, pr.N
        lay = pr.layout
        Z = (X[lay.q] - X[lay.theta]).T  # (N, n) z_1 .. z_N
        w, h = pr.var_weight, self.VAR_STEP
        v = np.maximum(self._variance(Z).sum(1), self.VAR_FLOOR)  # (N,) trace per step
        closed_form = getattr(self._variance, "trace_gradient", None)
        if closed_form is not None:  # d trace Sigma / d z_k (N, n)
            dv = closed_form(Z)
        else:
            dv = np.empty((N, n))
            for i in range(n):
                e = np.zeros(n)
                e[i] = h
                dv[:, i] = (self._variance(Z + e).sum(1) - self._variance(Z - e).sum(1)) / (2 * h)
        G = self.qp.state_sensitivity  # (N, 4n, nU): d x_{k+1} / dU of this refresh
        Gz = G[:, lay.q, :] - G[:, lay.theta, :]  # (N, n, nU)
        r = np.sqrt(w * v)
        J = np.einsum("kj,kju->ku", (w * dv) / (2 * r)[:, None], Gz)  # (N, nU)
        assert self._var_g is not None
        self._var_g[:] = self.qp.add_residuals(J, r)  # = w sum_k dv_k G_z,k
        return float(r @ r)

    def propagate(
        self,
        x0: np.ndarray,
        Ubar: np.ndarray,
        rollout: tuple | None = None,
        variance: Any = None,
        zo: Any = None,
    ) -> np.ndarray:
        """Standard deviations (2n, N) [rad] of q_k (rows 0..n-1) and theta_k (rows n..2n-1),
        k = 1 .. N, along the plan Ubar (N, n) from x0 with the current GP variance (or the
        evaluator ``variance``: Z (k, n) -> (k, n) [Nm^2]); ``rollout``: (Xf, Af, Bf, Gf) of
        ``rti_lin`` at this plan, computed here when not given. Changes nothing in the
        controller. ``zo``: the propagation function's caller's own buffers (a worker's: a
        Buffered of the same function), else the controller's."""
        pr = self.prob
        n, N, nx = pr.n, pr.N, 4 * pr.n
        if rollout is None:
            rollout = tuple(a.copy() for a in self._rollout(x0, Ubar.T, pr.p))
        Xf, Af, Bf, Gf = rollout
        Xs = np.empty((nx, N))  # x_0 .. x_{N-1}
        Xs[:, 0] = x0
        Xs[:, 1:] = Xf.reshape(N, nx).T[:, :-1]
        assert self._zo is not None
        lay = pr.layout
        var = self._variance if variance is None else variance
        V = var((Xs[lay.q] - Xs[lay.theta]).T).T  # (n, N) [Nm^2] at z_0 .. z_{N-1}
        (S,) = (self._zo if zo is None else zo)(Af, Bf, Gf, V)
        return S.reshape(N, 2 * n).T.copy()

    def tighten(self, x0: np.ndarray, Ubar: np.ndarray, rollout: tuple | None = None) -> None:
        """Zero-order back-offs along the plan Ubar from x0: gamma x the propagated standard
        deviation of each link row (and of the terminal box's theta rows), from the rollout
        and Jacobians of the refresh ((Xf, Af, Bf, Gf) as ``rti_lin`` returns them). At each
        refresh: between refreshes the bounds keep these back-offs (as the QP's matrices)."""
        t0 = time.perf_counter()
        self._apply_backoffs(self.propagate(x0, Ubar, rollout=rollout))
        self.backoff_time = time.perf_counter() - t0

    def _apply_backoffs(self, S: np.ndarray) -> None:
        """The QP's back-offs from the propagated standard deviations S (2n, N) [rad]."""
        self.backoff = self.backoffs_into(self.qp, S)

    def backoffs_into(self, qp: CondensedQP, S: np.ndarray) -> np.ndarray:
        """Set the back-offs of ``qp`` from the standard deviations S (2n, N) [rad];
        returns each joint's largest link back-off (n,) [rad]. Touches nothing else."""
        pr = self.prob
        n, N = pr.n, pr.N
        g = pr.zo_gamma
        if qp.nlink:
            bq = g * S[:n]
            qp.backoff_q = bq.T.reshape(-1)
            backoff = bq.max(axis=1)
        else:
            backoff = g * S[:n].max(axis=1)
        if qp.K:
            qp.backoff_theta = (g * S[n:, N - qp.K :]).T.reshape(-1)
        return backoff

    def set_variance_model(self, law) -> None:
        """The GP after a retrain: its variance is used from the next refresh (a new model
        forces one). ``law``: anything with ``variance_evaluator()`` (a GPLaw)."""
        if self._zo is not None or self._var_g is not None:
            self._variance = law.variance_evaluator()
            if self._bg is not None:  # (a worker process builds its own)
                self._bg.variance_changed(law.data)


__all__ = ["VarianceInTheLoop"]
