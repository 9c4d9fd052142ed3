"""A whole refresh on a worker thread (``mpc.background_refresh: L``): multi-level RTI (the
lighter ``mpc.refresh_thread``, only the rollout: :mod:`.refresh_thread`).

With every step prepared, an RTI controller's gradient steps cost one compiled call and a
QP with the factorisation kept, but every ``hessian_refresh``-th step rebuilds the QP: a
rollout with Jacobians, the zero-order propagation, the condensing and DAQP's factorisation
(and its working set's). Past N = 60 on 2R (or with a GP inside RK4 and the variance in the
loop) that work alone exceeds the 1 ms period.

Here it runs beside the control loop, as the multi-level iteration schemes of Bock and
coworkers (Frasch, Wirsching, Sager, Bock 2012) update their Jacobians less often than
their gradients: at the preparation of step k, :meth:`BackgroundRefresh.submit` hands the
worker the predicted state x_k, the shifted plan and the torques it applies over the next L
periods. The worker predicts x_{k+L}, rolls the plan (shifted L times) out with Jacobians,
propagates the zero-order covariance, condenses into its own :class:`CondensedQP` and lets
its own DAQP workspace factorise and solve once (its working set settles for the new
Hessian). At step k + L's preparation the control thread takes it up
(:meth:`BackgroundRefresh.take_up`): the two workspaces and the two QPs' matrices swap, the
back-offs are applied, and that step is a gradient step (exact gradient at its own predicted
state) with the new Hessian, constraint rows and sensitivities.

The price against the plain spread: the Hessian and the rows are L periods older when they
take effect (the gradient is exact in every step, so a fixed point is still the exact KKT
point while no box row is active). The worker's numerical work is compiled CasADi, BLAS,
LAPACK and DAQP, which release the GIL; its Python glue holds it for microseconds at a
time (the loop sets the switch interval to 50 us while it runs). With ``background_worker:
idle`` the thread runs the job's pieces only while the control thread waits for its next
sample instant (:mod:`.idle_gate`), and never holds the lock while the control thread works.
"""

from __future__ import annotations

import contextlib
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor, wait
from typing import Any

import numpy as np

from ..io.child import ChildEnded
from ..io.pool import started_pool, started_thread
from .condense import CondensedQP
from .functions import Buffered
from .idle_gate import IdleGate
from .pages import touch_pages
from .pieces import Pieces, PieceSchedule
from .problem import Problem
from .qp import DAQPBackend
from .refresh_job import RefreshJob
from .second_solve import SecondSolve
from .worker_process import ProcessSide

# the per-linearisation matrices of a CondensedQP (the rest: g, the bounds and the rows'
# limits, which the gradient steps write in the loop's QP, stay)
SWAPPED = ("H", "A", "_G", "_Gx", "_Wx", "_Arx", "_Y", "_Yx", "_g0", "_Gthx", "_e0", "_Gqx",
           "_qs0")  # fmt: skip


class StepReferences:
    """The problem as one step sees it, for a worker: the step's state reference and the
    bounds on the plan copied (the loop moves the problem's own on with
    :meth:`Problem.at_step` while the worker reads these); everything else is the problem's."""

    def __init__(self, prob: Problem):
        self._prob = prob
        self.X_ref = np.array(prob.X_ref)
        self.stage_lb = np.array(prob.stage_lb)
        self.stage_ub = np.array(prob.stage_ub)

    def copied(self) -> tuple:
        """Copies of the problem's current references (X_ref, stage_lb, stage_ub)."""
        p = self._prob
        return np.array(p.X_ref), np.array(p.stage_lb), np.array(p.stage_ub)

    def put(self, refs: tuple) -> None:
        """Take ``refs`` (as :meth:`copied` returns them)."""
        for dst, src in zip((self.X_ref, self.stage_lb, self.stage_ub), refs):
            np.copyto(dst, src)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._prob, name)


def swap_matrices(a: CondensedQP, b: CondensedQP) -> None:
    """Exchange the linearisation's matrices of two QPs of one problem (:data:`SWAPPED`)."""
    da, db = a.__dict__, b.__dict__
    for name in SWAPPED:
        if name in da or name in db:
            da[name], db[name] = db.get(name), da.get(name)


class BackgroundRefresh(RefreshJob, SecondSolve, ProcessSide):
    """The worker's side of a background refresh (module docstring) for ``ctrl``, an
    :class:`~flexjoint.control.rti.RTIController` with every step prepared; ``lead``: L,
    the periods between a job's submission and its take-up (1 <= L <= hessian_refresh; at
    L = hessian_refresh the preparation that takes a job up submits the next)."""

    WORKERS = ("thread", "process", "interleaved", "idle")

    def __init__(
        self,
        ctrl: Any,
        lin: Any,
        lead: int,
        worker: str = "thread",
        parts: list | None = None,
        resolve: bool = False,
    ):
        prob: Problem = ctrl.prob
        self.ctrl = ctrl
        self.lead = int(lead)
        self.refs = StepReferences(prob)
        self.qp = CondensedQP(prob, ctrl.qp.kernel)  # the worker's: the job's references
        self.qp.prob = self.refs
        self.qp.sensitivity = True
        self.qp.prepared_steps = True
        self.backend = DAQPBackend(self.qp, ctrl.backend.max_iter, ctrl.qp_factorization)
        self._rollout = Buffered(lin)  # the worker's own buffers and functions
        self._tff = np.array(prob.T_ff.T)  # (N, n) C order: the flat layout of T_ff
        self._rollout.bind({3: self._tff}, {})
        # ``parts`` (interleaved): the rollout as two pieces, the horizon's first M1 stages
        # and the rest from x_{M1}, each part writing its stages' slices of the whole
        # rollout's outputs (stage-major: each stage's x+, A, B, G contiguous)
        self._parts: list[tuple[Buffered, int, int]] | None = None
        if parts is not None:
            N = prob.N
            M1 = int(parts[0].size2_in(1))
            full = self._rollout.res
            self._parts = []
            for fn, lo, hi in ((parts[0], 0, M1), (parts[1], M1, N)):
                b = Buffered(fn)
                b.bind(
                    {3: self._tff[lo:hi]},
                    {i: r[lo * (r.size // N) : hi * (r.size // N)] for i, r in enumerate(full)},
                )
                self._parts.append((b, lo, hi))
        self._predict = Buffered(ctrl._predict.fn)  # (the controller's F_dt, compiled or not)
        # the propagation in buffers of its own: the loop propagates too while a job runs
        # (the U3 record of an online run at each new model, loop._steps)
        self._zo = None if ctrl._zo is None else Buffered(ctrl._zo.fn)
        if worker not in self.WORKERS:
            raise ValueError(f"background_worker must be one of {self.WORKERS}, got {worker!r}")
        self._pool: ThreadPoolExecutor | None = None
        self._server: threading.Thread | None = None  # the idle worker's (_serve_idle)
        self._job: Future | Pieces | None = None
        # discarded jobs (and second solves) of the thread or the process, not waited for:
        # the one worker thread runs them out before the next job, in order (drain() waits)
        self._discarded: list[Future] = []
        self.step: int | None = None  # the step the pending job is for (None: none)
        self._submitted = -1  # the step whose preparation submitted the pending job
        self.process = worker == "process"  # the condensing in a worker process (start())
        self.interleaved = worker == "interleaved"  # the job in pieces on this thread
        # idle: the job in pieces on the thread, each in a window of the control thread's
        # wait for its sample instant (the loop opens and closes the gate)
        self.idle = worker == "idle"
        self.gate: IdleGate | None = IdleGate() if self.idle else None
        self.schedule = PieceSchedule()  # interleaved: where the pieces run (and a
        # discarded job draining)
        self.kind = worker
        self._proc: Any = None  # its WorkerProcess, once started
        self._variance_data: Any = None  # a retrained GP's data, for the process's next job
        self._init_second_solve(bool(resolve) and worker == "thread")

    def submit(self, k: int, x_hat: np.ndarray, Ubar: np.ndarray) -> None:
        """At the preparation of step k (its references set): a job for step k + L from the
        predicted x_k and the shifted plan Ubar (N, n) of step k; the torques over the L
        periods between are the plan's (plus each step's feedforward)."""
        ctrl, pr, L = self.ctrl, self.ctrl.prob, self.lead
        self.discard()
        if not pr.covers_step(k + L):  # the run ends before that step: no job
            return
        # an idle worker's set-point job makes its torques ahead itself, in its first window
        # (a pure function of the plan, the bounds, the shift and the feedforward; stop 38)
        ahead_later = self.idle and pr.tracking is None
        if ahead_later:
            Ubar, tau_ff = Ubar.copy(), pr.tau_ff.copy()
        else:
            taus, u_prev, U = self._ahead(k, Ubar, L)
        pr.at_step(k + L)
        p = pr.p.copy()
        # the job's references and feedforward, put into the worker's buffers where they are
        # read (the loop moves the problem's on; a discarded interleaved job may still be
        # draining, reading the worker's)
        inputs = (self.refs.copied(), np.array(pr.T_ff.T))
        pr.at_step(k)
        x0 = x_hat.copy()
        var = ctrl._variance  # the variance in use now goes with the job (a retrain may
        # replace the controller's before the job reaches its propagation)
        if self.interleaved:  # its pieces run in the next preparations (advance())
            self._job = Pieces(self._pieces(x0, taus, U, u_prev, p, var, inputs), self._total())
        else:
            self._start_helper()
            if self.process:  # (the child has its own buffers and builds its own variance)
                self.start()  # (normally done already, by the controller's reset)
                msg = self._message(x0, taus, U, u_prev, p, inputs)
                assert self._pool is not None
                self._job = self._pool.submit(self._proc.run, msg)
            elif self.idle:  # (its windows: the loop's waits before steps k + 1 .. k + L)
                assert self.gate is not None  # posted: the worker takes it at the next window
                last = self.gate.window + L
                job: Future = Future()
                if ahead_later:
                    item: tuple = (
                        job,
                        self._run_idle_set_point,
                        (x0, Ubar, tau_ff, p, var, inputs, last),
                    )
                else:
                    item = (job, self._run_idle, (x0, taus, U, u_prev, p, var, inputs, last))
                self.gate.post(item)
                self._job = job
            else:
                assert self._pool is not None
                self._job = self._pool.submit(self._run, x0, taus, U, u_prev, p, var, inputs)
        self.step, self._submitted = k + L, k

    def _needed(self) -> contextlib.AbstractContextManager:
        """While inside, the control thread waits for the worker's jobs (:meth:`_wait`, a
        re-arming, the close): an idle worker's run whatever the windows
        (:meth:`IdleGate.forced`)."""
        return self.gate.forced() if self.gate is not None else contextlib.nullcontext()

    SLACK_MARGIN = 0.15  # of the control period kept free after the pieces (the loop's own
    # work after the preparation, and the estimate's error)

    def advance(self, k: int) -> None:
        """At the preparation of step k, after its own gradient step: with ``resolve``, the
        second solve's submission (:meth:`_submit_resolve`); ``interleaved``, the next pieces
        of the draining and the pending job while the period has room for them
        (:meth:`PieceSchedule.advance`: within (1 - SLACK_MARGIN) Ts of the period's work so
        far, the step's own time ``ctrl.step_time`` and this preparation's since
        ``ctrl.t_prepare``, spread evenly over the periods up to the take-up's); none in the
        preparation that submitted the job."""
        if self.resolve:
            self._submit_resolve(k)
        if not self.interleaved or k == self._submitted:
            return
        ctrl = self.ctrl
        end = ctrl.t_prepare - ctrl.step_time + (1.0 - self.SLACK_MARGIN) * ctrl.prob.dt
        periods = (self.step - k) if self.step is not None else None  # up to the take-up's
        self.schedule.advance(self._job, periods, end)

    def drain(self) -> None:
        """The discarded jobs finished now (before the take-up's swap, a reset or the run's
        end): an interleaved job's pieces left run, the thread's (or process's) discarded
        jobs are waited for; each one's factorisation and solve move the worker's DAQP
        workspace on, as where it had been taken up."""
        self.schedule.drain()
        for job in self._discarded:
            self._wait(job)
        self._discarded.clear()

    def warm(self, qp: CondensedQP) -> None:
        """After arming (before the clock): the worker's DAQP workspace set up and its working
        set factorised on the loop's converged QP, so that the first job's solve is warm
        (cold, the first job took 5.6-7.8 ms against ~3 for the others); the helper thread
        started (:func:`started_pool`). The worker's own compiled functions run once
        (:meth:`Buffered.warm`: their code, work memory and outputs faulted in) and its QP's
        and backend's buffers are written once (:func:`touch_pages`), nothing changed: the
        first job's pieces took 30-40 page faults each before (0.3-0.4 ms against 0.2)."""
        if self.gate is not None:  # (open without an end until the loop's clock starts)
            self.gate.release()
        # (a re-arming mid-run: no job of the thread may write these meanwhile)
        jobs = [j for j in (*self._discarded, self._job, self._resolved) if isinstance(j, Future)]
        with self._needed():
            wait(jobs)
        touch_pages(self.qp, self.backend)
        if self.backend.factorise(qp):
            self.backend.solve(qp, False)
        rollout = [part for part, _, _ in self._parts] if self._parts else [self._rollout]
        for fn in (*rollout, self._predict, self._zo):
            if fn is not None:
                fn.warm()
        if not self.interleaved:
            self._start_helper()

    def _start_helper(self) -> None:
        """The helper thread, started once (:func:`started_pool`); an idle worker's runs
        :meth:`_serve_idle` (:func:`started_thread`, a daemon: an idle worker never closed
        does not hold up the interpreter's exit)."""
        if self.idle:
            if self._server is None:
                self._server = started_thread("rti-background-idle", self._serve_idle)
        elif self._pool is None:
            self._pool = started_pool("rti-background")

    def take_up(self, k: int) -> tuple | None:
        """At the preparation of step k: the job for step k, waited for if still running,
        swapped in (the loop's QP gets its matrices and the controller its DAQP workspace).
        Returns (S, the propagation's time, the job's time [s]), or None where no job was
        for step k or it failed (the caller refreshes on the control thread)."""
        job, for_k = self._job, self.step
        if job is None or for_k != k:
            self.discard()
            return None
        self._job, self.step = None, None
        self.drain()  # (the discarded jobs first: the thread runs them before this one)
        if isinstance(job, Pieces):  # its pieces left run now, timed for the schedule (a
            while not job.done():  # piece never timed would wait for the take-up forever)
                self.schedule.run_timed(job)
        self._wait(job)
        self._wait_resolved()
        try:
            ok, S, t_prop, t_job = job.result()  # (its exception: a failed preparation)
        except ChildEnded as e:  # the worker process has gone: the jobs go on on the thread
            self._lose_process(str(e))
            return None
        if not ok:
            return None
        ctrl = self.ctrl
        swap_matrices(ctrl.qp, self.qp)
        ctrl.backend, self.backend = self.backend, ctrl.backend
        return S, t_prop, t_job

    def discard(self) -> None:
        """Forget the pending job and its second solve. Neither is waited for (until stop 32
        the thread's was, and a retrain's hand-over waited ~1 ms for the job it dropped): the
        one worker thread runs them out before the next job, which alone writes what the
        loop takes up, so the numbers are those of a wait (:meth:`drain` waits, before a
        take-up, a reset, the end). An interleaved job drains likewise: its pieces left run
        before the next job's (:meth:`advance`), so that the worker's DAQP workspace moves on
        as with the thread, whatever the schedule. A discarded job's result is not used; an
        error in it is dropped."""
        job = self._job
        if isinstance(job, Pieces):
            self.schedule.discard(job)  # (an older one first: they share the worker's buffers)
        elif job is not None and not job.done():
            self._discarded.append(job)
        if self._resolved is not None and not self._resolved.done():
            self._discarded.append(self._resolved)  # (the worker's workspace: the next job's)
        self._job, self.step, self._resolved = None, None, None

    def _wait(self, job: Future | Pieces) -> None:
        """Wait for ``job``; the time goes to the controller's ``worker_wait`` (the control
        thread is off the CPU meanwhile, and the wait is the work's, not the machine's). An
        interleaved job is not waited for: its pieces left run in ``result()``, as the
        preparation's own work (or not at all, where it is discarded). An idle worker's runs
        whatever the windows meanwhile (:meth:`_needed`)."""
        if not isinstance(job, Pieces) and not job.done():
            t0 = time.perf_counter()
            with self._needed():
                wait([job])
            self.ctrl.worker_wait += time.perf_counter() - t0

    def close(self) -> None:
        """Let the helper thread and the worker process go (a later job starts them again)."""
        self.discard()
        self.drain()
        if self._pool is not None:
            with self._needed():
                self._pool.shutdown(wait=True)
            self._pool = None
        if self._server is not None:
            assert self.gate is not None
            with self._needed():  # the idle worker's loop ends after the jobs posted
                self.gate.post(None)
                self._server.join()
            self._server = None
        if self._proc is not None:
            self._proc.close()
            self._proc = None


__all__ = [
    "started_pool",
    "BackgroundRefresh",
    "Pieces",
    "StepReferences",
    "swap_matrices",
    "SWAPPED",
]
