"""Split phases (``mpc.split_phases``): each control step's preparation, after the torque of
the step before is applied, and its feedback at the measurement, as acados' ``rti_phase`` 1
and 2.

:class:`SplitPhases` is mixed into :class:`~flexjoint.control.rti.RTIController`:
:meth:`~SplitPhases.prepare` linearises (a refresh: rollout with Jacobians, condensing, DAQP's
factorisation) or takes the gradient step (``prepare_every_step``) at the state predicted one
period ahead, spreads a refresh's rollout a period early, submits and takes up the background
refresh's jobs (:mod:`~flexjoint.control.background`); :meth:`~SplitPhases._feedback` moves
the prepared QP to the measured state to first order and solves it. It reads and sets the
controller's state (the plan, the QP and its backend, the refresh counters, the background
refresh, the prepared step), all set in the controller's constructor, and calls its
``rollout``, ``linearise``, ``gradient``, ``shifted``, ``tighten`` and ``_finish``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .base import NUMERICAL_FAILURES, SolveResult
from .qp import DAQPBackend


class SplitPhases:
    """The preparation and feedback phases of an RTI controller (module docstring)."""

    # (the controller's, set in its constructor)
    prob: Any
    qp: Any
    backend: Any
    U: np.ndarray
    u_prev: np.ndarray
    split: bool
    prepare_every_step: bool
    hessian_refresh: int
    backoff: np.ndarray | None
    backoff_time: float
    background_time: float
    preparation_failures: int
    preparation_error: str
    t_prepare: float
    _need_init: bool
    _x_last: np.ndarray | None
    _since_refresh: int
    _prepared: tuple[np.ndarray, np.ndarray, float, bool] | None
    _ahead: tuple | None
    _stale: bool
    _spread: bool
    _took_up: bool
    _bg_resubmit: bool
    _next_prep: int | None
    _age: int
    _bg: Any
    _zo: Any
    _rollout_thread: Any
    _predict: Any
    _prep_backoff_time: float
    # (the controller's methods)
    rollout: Any
    linearise: Any
    gradient: Any
    shifted: Any
    tighten: Any
    _apply_backoffs: Any
    _finish: Any

    def prepare(self, k: int) -> float:
        """Preparation phase (split phases only), after the torque of step k-1 is applied:
        if step k is a refresh step, predict x_k from the last measured state and the applied
        torque (one control period of the prediction model), linearise and condense the
        shifted plan there and let DAQP factorise; step k's feedback then only corrects the
        QP to the measured x_k to first order (:meth:`CondensedQP.feedback`) and solves.
        With ``prepare_every_step`` gradient steps are prepared alike, and before a refresh
        its rollout runs one period early (:meth:`_prepare`). Bad numbers here (an exception
        of NUMERICAL_FAILURES) leave nothing prepared: step k is then solved at the
        measurement as without split phases, and the failure is counted
        (``preparation_failures``, ``preparation_error``).
        Returns its time [s] (also of a failed preparation; 0: nothing to prepare: a
        gradient step without ``prepare_every_step``, arming, no split)."""
        if not self.split or self._need_init or self._x_last is None:
            return 0.0
        refresh = self._since_refresh + 1 >= self.hessian_refresh
        if not refresh and not self.prepare_every_step:
            return 0.0  # a gradient step next: done at the measurement (it is cheap)
        self.t_prepare = t0 = time.perf_counter()
        try:
            self._prepare(k, refresh)
        except NUMERICAL_FAILURES as e:  # the measurement's step does it all instead
            self._prepared = self._ahead = None
            self._took_up = False
            self.preparation_failures += 1
            self.preparation_error = f"{type(e).__name__}: {e}"
        return time.perf_counter() - t0

    def _prepare(self, k: int, refresh: bool) -> None:
        """The body of :meth:`prepare`. With refreshes spread (``prepare_every_step`` and
        ``hessian_refresh`` >= 3), the preparation before a refresh step also rolls the plan
        out for it, from the state predicted two periods ahead with the torque planned for
        the step between, and runs the zero-order propagation; the refresh's preparation then
        only condenses, factorises and solves once. The price: the refresh linearises around
        that plan, not around the one the step between returns (its torque is applied, its
        plan update is not carried over: one RTI iteration lost per refresh)."""
        if self._bg is not None:
            return self._prepare_background(k, refresh)
        pr = self.prob
        ahead, self._ahead = self._ahead, None
        self.background_time = 0.0
        if refresh and ahead is not None and ahead[0] == k:  # its rollout ran one period ago
            pr.at_step(k)  # the step's references (the condensing reads X_ref)
            _, x_hat, Ubar, roll, self._prep_backoff_time, self.backoff = ahead
            self._condense_and_factorise(x_hat, Ubar, self.linearise(x_hat, Ubar, roll))
            return
        x_hat, Ubar = self._predicted(k)
        if not refresh:  # the gradient step's data at x_hat, corrected at the measurement
            job = None  # step k + 1 refreshes: its rollout now (the spread), on the worker
            ahead_next = self._spread and self._since_refresh + 2 >= self.hessian_refresh
            thread = self._rollout_thread
            if ahead_next and thread is not None:  # beside this gradient step
                x2, U2 = self._ahead_inputs(k, x_hat, Ubar)
                job = thread.submit(x2, U2, pr.T_ff, pr.p, k + 1)
                pr.at_step(k)  # (the inputs were step k + 1's)
            self._prepare_gradient(x_hat, Ubar)
            if ahead_next:
                if job is None:
                    x2, U2 = self._ahead_inputs(k, x_hat, Ubar)
                else:
                    pr.at_step(k + 1)  # the state the loop has without the thread
                self.backoff_time = 0.0
                # its propagation writes the QP's back-offs now: right only because step k's
                # row bounds are already kept (keep_prepared above); the logged back-off stays
                # the one in use until the refresh
                in_use = self.backoff
                if job is None or thread is None:
                    roll = self.rollout(x2, U2, copy=True)
                else:  # (its exception: a failed preparation)
                    roll, self.background_time = thread.take(job)
                    if self._zo is not None:  # numpy, which holds the GIL: on this thread
                        self.tighten(x2, U2, roll)
                self._ahead = (k + 1, x2, U2, roll, self.backoff_time, self.backoff)
                self.backoff = in_use
            return
        self._prepare_refresh(x_hat, Ubar)

    def _predicted(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Step k's predicted state x_hat (one period of the prediction model from the last
        measurement, with the torque applied over it) and its shifted plan; step k's
        references set."""
        pr = self.prob
        tau = self.u_prev + pr.tau_ff  # the torque applied over this period
        x_hat = self._predict(self._x_last, tau, pr.p)[0].copy()
        pr.at_step(k)
        return x_hat, self.shifted(self.U)

    def _prepare_gradient(self, x_hat: np.ndarray, Ubar: np.ndarray) -> None:
        """A gradient step prepared at x_hat: its g and rows' bounds kept for the feedback."""
        cost0 = self.gradient(x_hat, Ubar)
        self.qp.keep_prepared()
        self._prepared = (x_hat, Ubar, cost0, False)

    def _prepare_refresh(self, x_hat: np.ndarray, Ubar: np.ndarray) -> None:
        """A refresh prepared at x_hat on this thread: linearise, condense, factorise."""
        self.backoff_time = 0.0
        cost0 = self.linearise(x_hat, Ubar)
        self._prep_backoff_time = self.backoff_time  # reported with the step it prepared
        self._condense_and_factorise(x_hat, Ubar, cost0)

    def _prepare_background(self, k: int, refresh: bool) -> None:
        """``background_refresh``: :meth:`_prepare` with the refreshes built on the worker
        (:mod:`~flexjoint.control.background`). The step a job is for takes it up and is a
        gradient step with the new matrices; a job is submitted once one is due (L steps
        before a refresh, or at once after a new model; with L = hessian_refresh by the
        preparation that takes the last one up) and none is pending; a refresh step whose
        job comes later (submitted late: with L = hessian_refresh the first after arming,
        taken up at step L + 1) waits for it as a gradient step. Where no job is pending at a
        refresh step (a failure dropped it) the step refreshes on this thread as without the
        worker."""
        bg = self._bg
        assert bg is not None
        self.background_time = 0.0
        self._next_prep = k + 1  # (a new model's set_params keeps a job due then)
        x_hat, Ubar = self._predicted(k)
        if bg.step == k:
            got = bg.take_up(k)
            if got is not None:
                S, self._prep_backoff_time, self.background_time = got
                if S is not None:
                    self._apply_backoffs(S)
                self._took_up = True
                self._age = 0
                refresh = False
        elif refresh and bg.step is not None:  # its job comes at a later step
            refresh = False
        if refresh:
            self._prepare_refresh(x_hat, Ubar)
            return
        due = self._bg_resubmit or self._since_refresh + 1 + bg.lead >= self.hessian_refresh
        # (L = hessian_refresh: the next job from the preparation that takes one up)
        if due and bg.step is None and (not self._took_up or bg.lead >= self.hessian_refresh):
            self._bg_resubmit = False
            bg.submit(k, x_hat, Ubar)  # (none where the run ends before its step)
        self._prepare_gradient(x_hat, Ubar)
        bg.advance(k)  # interleaved: the pending job's next piece, after the step's own

    def _ahead_inputs(self, k: int, x_hat: np.ndarray, Ubar: np.ndarray) -> tuple:
        """The spread refresh's start for step k + 1: x_{k+1} predicted from x_hat with the
        torque planned for step k, and the plan shifted again (step k + 1's references set)."""
        pr = self.prob
        x2 = self._predict(x_hat, Ubar[0] + pr.tau_ff, pr.p)[0].copy()
        pr.at_step(k + 1)
        return x2, self.shifted(Ubar)

    def _condense_and_factorise(self, x_hat: np.ndarray, Ubar: np.ndarray, cost0: float) -> None:
        """A prepared refresh's end: DAQP factorises the QP just condensed at x_hat (and,
        every step prepared, solves it once there)."""
        backend = self.backend
        assert isinstance(backend, DAQPBackend)  # checked in __init__
        self._prepared = (x_hat, Ubar, cost0, True) if backend.factorise(self.qp) else None
        if self._prepared is not None and self.prepare_every_step:
            # a solve at the predicted state: DAQP factorises its working set for the new
            # Hessian now (O(n_active^2 nv)); the measurement's solve starts from it
            backend.solve(self.qp, False)

    def _feedback(self, x: np.ndarray) -> SolveResult:
        """Feedback phase of a prepared step at the measured x: a refresh (the QP of the
        predicted state moved to x to first order, its factorisation kept) or, with
        ``prepare_every_step``, a gradient step (g and the rows' bounds moved likewise with
        the sensitivities of the last refresh)."""
        assert self._prepared is not None
        x_hat, Ubar, cost0, refresh = self._prepared
        self._prepared = None
        if refresh:
            self._since_refresh = 0
            self.backoff_time = self._prep_backoff_time  # the propagation ran in preparation
            self.qp.feedback(x - x_hat)
        else:
            self._since_refresh += 1
            if self._took_up:  # a background refresh took effect in this step
                self._took_up = False
                self._since_refresh = 0
                self.backoff_time = self._prep_backoff_time
            self.qp.feedback_prepared(x - x_hat)
        if self._stale:  # prepared before a new model came: the next step refreshes
            self._stale = False
            self._since_refresh = self.hessian_refresh
        return self._finish(self.backend.solve(self.qp, False), Ubar, cost0)


__all__ = ["SplitPhases"]
