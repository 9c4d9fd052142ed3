"""The work of a background refresh's job (:mod:`.background`), a mixin of
:class:`~flexjoint.control.background.BackgroundRefresh`, as :mod:`.second_solve` is: the
torques the loop applies before the job's step (:meth:`~RefreshJob._ahead`), and the job
itself as a generator that yields between its pieces (prediction | rollout | propagation |
condensing | sensitivities | factorisation | solve, :meth:`~RefreshJob._pieces`), which a
worker thread runs through (:meth:`~RefreshJob._run`), an idle worker in the loop's waits
(:meth:`~RefreshJob._run_idle`; its loop, :meth:`~RefreshJob._serve_idle`, takes the jobs
from the gate), the control thread piece by piece (``interleaved``:
:class:`~flexjoint.control.pieces.Pieces`) and a worker process in two parts
(:meth:`~RefreshJob._condense`, :meth:`~RefreshJob._factorise`). The refresh's handing over
(submission, take-up, discarding, waits) stays in :mod:`.background`. (Moved out of
background.py at stop 38: the same code.)
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .condense import CondensedQP, stage_matrices
from .pieces import Pieces, exhaust


class RefreshJob:
    """A background refresh's job (module docstring)."""

    # (the refresh's, set in its constructor)
    ctrl: Any
    qp: CondensedQP
    backend: Any
    refs: Any
    gate: Any
    schedule: Any
    _tff: np.ndarray
    _parts: list | None
    _rollout: Any
    _predict: Any
    _zo: Any
    lead: int

    def _total(self) -> int:
        """A job's pieces: prediction, rollout (in two parts), (propagation,) condensing
        (numpy: in two), sensitivities, factorisation, solve."""
        split = 0 if self._parts is None else 1 + (self.qp.kernel is None)
        return 6 + (self.ctrl._zo is not None) + split

    def _ahead(self, k: int, U: np.ndarray, L: int) -> tuple:
        """The torques the loop applies over the L periods from step k with the plan U of
        step k (each period the plan's first, clipped, plus the step's feedforward; the plan
        shifted each period), the last of them clipped without the feedforward (u_prev of
        step k + L) and the plan shifted L times: (taus (L, n), u_prev (n,), U (N, n)). The
        problem is left at step k + L - 1's references."""
        ctrl, pr = self.ctrl, self.ctrl.prob
        if pr.tracking is None:  # a set point: the same bounds and feedforward at every step
            return self._ahead_set_point(U, L, pr.tau_ff)
        taus = np.empty((L, pr.n))
        for j in range(L):
            pr.at_step(k + j)
            taus[j] = ctrl.clip(U[0]) + pr.tau_ff  # (as the loop applies the plan's first)
            if j < L - 1:
                U = ctrl.shifted(U)
        u_prev = ctrl.clip(U[0])  # the torque step k + L - 1 applies (its plan's first)
        return taus, u_prev, ctrl.shifted(U)

    def _ahead_set_point(self, U: np.ndarray, L: int, tau_ff: np.ndarray) -> tuple:
        """:meth:`_ahead` of a set point, where the bounds and the feedforward ``tau_ff``
        (n,) are the same at every step: the L firsts clipped at once (the loop's numbers;
        the report design's _ahead 58 -> 27-33 us, L = 7, its submission 80 -> 40-50 us; the
        near-limit's 37 -> 34-36 us, stop 37). A function of U, L, tau_ff and the
        controller's constant bounds and shift only: an idle worker runs it, in its job's
        first window (:meth:`_run_idle`)."""
        ctrl = self.ctrl
        taus = np.empty((L, tau_ff.size))
        N = U.shape[0]
        if abs(ctrl._shift - 1.0) < 1e-12:  # a shift copies rows: U shifted j times is
            taus[:] = U[np.minimum(np.arange(L), N - 1)]  # U[min(i + j, N - 1)]
            U = U[np.minimum(np.arange(N) + L - 1, N - 1)]
        else:  # (it interpolates: period by period)
            for j in range(L):
                taus[j] = U[0]
                if j < L - 1:
                    U = ctrl.shifted(U)
        first = ctrl.clip(taus)
        np.add(first, tau_ff, out=taus)
        return taus, first[L - 1].copy(), ctrl.shifted(U)

    def _run(self, x: np.ndarray, taus: np.ndarray, U: np.ndarray, u_prev: np.ndarray, p,
             variance: Any, inputs: tuple):  # fmt: skip
        """The job (worker thread): predict, roll out, propagate, condense, factorise and
        solve once. Returns (factorised, the back-offs' standard deviations S (2n, N) or
        None, the propagation's time [s], the job's time [s])."""
        t0 = time.perf_counter()
        ok, S, t_prop = exhaust(self._pieces(x, taus, U, u_prev, p, variance, inputs))
        return ok, S, t_prop, time.perf_counter() - t0

    def _run_idle(self, x: np.ndarray, taus: np.ndarray, U: np.ndarray, u_prev: np.ndarray,
                  p, variance: Any, inputs: tuple, last: int):  # fmt: skip
        """:meth:`_run` of ``background_worker: idle`` (worker thread): each piece started
        where the gate has room for its estimated time (:meth:`IdleGate.wait_room`; the
        estimates: :class:`PieceSchedule`'s, kept on this thread), or at once where more
        pieces are left than windows up to ``last`` (the last before its take-up). The
        same numbers."""
        t0 = time.perf_counter()
        assert self.gate is not None
        job = Pieces(self._pieces(x, taus, U, u_prev, p, variance, inputs), self._total())
        est = self.schedule.piece_time
        while not job.done():
            self.gate.wait_room(est.get(job.pieces, 0.0), job.total - job.pieces, last)
            self.schedule.run_timed(job)
        ok, S, t_prop, _ = job.result()
        return ok, S, t_prop, time.perf_counter() - t0

    def _serve_idle(self) -> None:
        """The idle worker's loop (its own thread): the jobs posted to the gate, in order
        (:meth:`IdleGate.next_job`), each (future, run, args) run into its future
        (:meth:`_run_idle`, :meth:`_run_idle_set_point`); ends at the None that :meth:`close`
        posts."""
        assert self.gate is not None
        while (item := self.gate.next_job()) is not None:
            job, run, args = item
            if job.set_running_or_notify_cancel():
                try:
                    job.set_result(run(*args))
                except BaseException as e:  # (the job's failure is its future's)
                    job.set_exception(e)

    def _run_idle_set_point(self, x: np.ndarray, Ubar: np.ndarray, tau_ff: np.ndarray, p,
                            variance: Any, inputs: tuple, last: int):  # fmt: skip
        """:meth:`_run_idle` of a set point's job, its torques ahead made first, here, from
        the plan Ubar (N, n) and the feedforward tau_ff (n,) of the submission
        (:meth:`_ahead_set_point`): off the submitting preparation (stop 38: 0.05 ms of it on
        the near-limit design, L = 10), in the job's first window. The same numbers."""
        taus, u_prev, U = self._ahead_set_point(Ubar, self.lead, tau_ff)
        return self._run_idle(x, taus, U, u_prev, p, variance, inputs, last)

    def _pieces(self, x: np.ndarray, taus: np.ndarray, U: np.ndarray, u_prev: np.ndarray, p,
                variance: Any, inputs: tuple):  # fmt: skip
        """The whole job as a generator that yields between its pieces (prediction |
        rollout | propagation | condensing | sensitivities | factorisation | solve; with
        ``background_worker: interleaved`` the rollout in two halves and the numpy
        condensing in two, G then the rest): a worker thread runs it through
        (:meth:`_run`), ``interleaved`` its pieces spread over the periods (:class:`Pieces`,
        :meth:`BackgroundRefresh.advance`). Returns (factorised, S or None, the
        propagation's time [s])."""
        S, t_prop = yield from self._condense_pieces(x, taus, U, u_prev, p, variance, inputs)
        yield
        ok = self.backend.factorise(self.qp)
        if ok:
            yield
            self.backend.solve(self.qp, False)  # (see _factorise)
        return ok, S, t_prop

    def _condense(self, x: np.ndarray, taus: np.ndarray, U: np.ndarray, u_prev: np.ndarray, p,
                  variance: Any, inputs: tuple):  # fmt: skip
        """The job's first part (a worker process runs it): predict, roll out, propagate
        (with ``variance``, the GP's variance evaluator at submission; None: the
        controller's), condense into ``self.qp``. Returns (S or None, the propagation's time
        [s])."""
        return exhaust(self._condense_pieces(x, taus, U, u_prev, p, variance, inputs))

    def _condense_pieces(self, x, taus, U, u_prev, p, variance, inputs):  # noqa: ANN001
        """:meth:`_condense` as a generator, yielding after the prediction, the rollout, the
        propagation and the condensing (before its sensitivities to x_0). ``inputs``: the
        job's (references, T_ff (N, n)), put into the worker's own where they are read."""
        ctrl, pr = self.ctrl, self.ctrl.prob
        for tau in taus:
            x = self._predict(x, tau, p)[0].copy()
        yield
        self._tff[:] = inputs[1]
        if self._parts is None:
            roll = tuple(self._rollout(x, U.T, p))
        else:  # (two pieces: x_{M1}, the first part's last state, starts the second)
            (first, _, m1), (second, _, _) = self._parts
            first(x, U.T[:, :m1], p)
            yield
            X = self._rollout.res[0]
            nx = X.size // pr.N
            second(X[(m1 - 1) * nx : m1 * nx], U.T[:, m1:], p)
            roll = tuple(self._rollout.res)
        S, t_prop = None, 0.0
        if ctrl._zo is not None:  # numpy (it holds the GIL in short pieces)
            yield
            t1 = time.perf_counter()
            S = ctrl.propagate(x, U, rollout=roll, variance=variance, zo=self._zo)
            t_prop = time.perf_counter() - t1
            ctrl.backoffs_into(self.qp, S)  # the worker's own rows, for its solve below
        yield
        self.refs.put(inputs[0])
        qp = self.qp
        X, A, B = stage_matrices(roll, pr.n, pr.N)
        g_first = self._parts is not None and qp.kernel is None  # (numpy condensing in two)
        if g_first:
            qp.form_G(A, B)
            yield
        qp.linearised(X, A, B, U, u_prev, sensitivities=False, g_formed=g_first)
        yield
        qp.keep_sensitivities()
        return S, t_prop

    def _factorise(self) -> bool:
        """The job's second part: DAQP factorises ``self.qp`` and solves it once (its
        working set factorised for the new Hessian, so the take-up's solve starts warm; the
        result is not used: a failed solve only drops the workspace, which the take-up's
        solve then sets up again)."""
        ok = self.backend.factorise(self.qp)
        if ok:
            self.backend.solve(self.qp, False)
        return ok


__all__ = ["RefreshJob"]
