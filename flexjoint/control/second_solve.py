"""The background refresh's second solve (``mpc.background_resolve``): RESOLVE_LEAD periods
before a take-up the worker solves its new QP again at the loop's state and plan then, so
that the take-up's feedback starts from a working set a few periods old, not the job's own
(L periods). A mixin of :class:`~flexjoint.control.background.BackgroundRefresh`, as
:mod:`.split_phases` is of the RTI controller: the worker's QP, workspace, pool and pending
job are the refresh's."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future
from typing import TYPE_CHECKING, Any

import numpy as np

from .functions import Buffered, bind_fused_gradient

if TYPE_CHECKING:
    from .condense import CondensedQP


class SecondSolve:
    """The second solve of a :class:`~flexjoint.control.background.BackgroundRefresh`
    (module docstring)."""

    RESOLVE_LEAD = 3  # ``resolve``: the periods before the take-up the worker solves again
    # ... or, where the job is not done by then, at the first preparation after it that finds
    # it done, up to RESOLVE_LAST periods before the take-up (on a VM 1.5-2x slower N = 100's
    # jobs took 7-9.6 ms, not done 3 periods before the take-up in most: those take-ups then
    # started from the job's own working set, 9 periods old)
    RESOLVE_LAST = 2

    # (the refresh's, set in its constructor)
    ctrl: Any
    lead: int
    step: int | None
    qp: CondensedQP
    backend: Any
    refs: Any
    _tff: np.ndarray
    _job: Any
    _pool: Any
    _predict: Buffered
    _ahead: Callable[[int, np.ndarray, int], tuple]
    _wait: Callable[[Any], None]

    def _init_second_solve(self, on: bool) -> None:
        """``resolve`` (a thread, L > RESOLVE_LEAD): the fused gradient step bound to the
        worker's own QP and references."""
        ctrl = self.ctrl
        self.resolve = on and self.lead > self.RESOLVE_LEAD
        self._resolved: Future | None = None
        self._grad: Buffered | None = None
        if self.resolve:
            self._grad = Buffered(ctrl._grad.fn)
            L = np.array(ctrl._grad.args[8])
            bind_fused_gradient(self._grad, L, self._tff, self.refs, self.qp, np.zeros(0))

    def _submit_resolve(self, k: int) -> None:
        """``resolve``: at the preparation of step k = the take-up's - RESOLVE_LEAD (or a
        later one, up to the take-up's - RESOLVE_LAST, where the job was not done then), with
        the pending job done (factorised, solved once at its own QP), no second solve
        submitted for it yet and the step's gradient step prepared, hand the worker the
        loop's predicted state and plan of step k and the torques they apply up to the
        take-up (:meth:`_resolve`)."""
        ctrl, job = self.ctrl, self._job
        if self.step is None or self._resolved is not None or ctrl._prepared is None:
            return
        if not self.RESOLVE_LAST <= self.step - k <= self.RESOLVE_LEAD:
            return
        if not (isinstance(job, Future) and job.done() and job.exception() is None):
            return
        pr, x_hat = ctrl.prob, ctrl._prepared[0]
        taus, u_prev, U = self._ahead(k, ctrl._prepared[1], self.step - k)
        pr.at_step(k)
        assert self._pool is not None
        self._resolved = self._pool.submit(
            self._resolve, x_hat.copy(), taus, np.array(U), u_prev, pr.p.copy()
        )

    def _resolve(self, x: np.ndarray, taus: np.ndarray, U: np.ndarray, u_prev: np.ndarray,
                 p: np.ndarray) -> int:  # fmt: skip
        """The worker's second solve (thread): x predicted over the periods up to the
        take-up with ``taus``, the fused gradient step at (x, U) into the worker's QP (its
        g and bounds; the job's references), one DAQP solve from the job's working set.
        The take-up's feedback then starts from this working set, RESOLVE_LEAD (to
        RESOLVE_LAST) periods old (the job's: L periods), in the same QP: N = 100, the
        take-up's iterations 6 -> 2 (p50), its feedback 0.36 -> 0.26-0.31 ms; here 0.37 ms.
        Returns DAQP's iterations."""
        for tau in taus:
            x = self._predict(x, tau, p)[0].copy()
        assert self._grad is not None
        self._grad(x, U.T, p, u_prev)
        return self.backend.solve(self.qp, False).iterations

    def _wait_resolved(self) -> None:
        """A second solve of ``resolve`` (:meth:`_resolve`) waited for, its error dropped
        (the workspace then starts the take-up from wherever DAQP left it)."""
        if self._resolved is not None:
            self._wait(self._resolved)
            self._resolved = None


__all__ = ["SecondSolve"]
