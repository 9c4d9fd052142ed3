"""A whole refresh on a worker thread (``mpc.background_refresh: L``): multi-level RTI.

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
time (the loop sets the switch interval to 50 us while it runs).
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor, wait
from typing import Any

import numpy as np

from .condense import CondensedQP
from .functions import Buffered
from .problem import Problem
from .qp import DAQPBackend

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

    def take(self) -> None:
        """Copy the problem's current references (call with the step's set)."""
        p = self._prob
        np.copyto(self.X_ref, p.X_ref)
        np.copyto(self.stage_lb, p.stage_lb)
        np.copyto(self.stage_ub, p.stage_ub)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._prob, name)


def swap_matrices(a: CondensedQP, b: CondensedQP) -> None:
    """Exchange the linearisation's matrices of two QPs of one problem (:data:`SWAPPED`)."""
    da, db = a.__dict__, b.__dict__
    for name in SWAPPED:
        if name in da or name in db:
            da[name], db[name] = db.get(name), da.get(name)


class BackgroundRefresh:
    """The worker's side of a background refresh (module docstring) for ``ctrl``, an
    :class:`~flexjoint.control.rti.RTIController` with every step prepared; ``lead``: L,
    the periods between a job's submission and its take-up (1 <= L < hessian_refresh)."""

    def __init__(self, ctrl: Any, lin: Any, lead: int):
        from ..model.integrators import discretize

        prob: Problem = ctrl.prob
        self.ctrl = ctrl
        self.lead = int(lead)
        self.refs = StepReferences(prob)
        self.qp = CondensedQP(prob)  # the worker's QP: its references are the job's
        self.qp.prob = self.refs  # type: ignore[assignment]
        self.qp.sensitivity = True
        self.qp.prepared_steps = True
        self.backend = DAQPBackend(self.qp, ctrl.backend.max_iter, ctrl.qp_factorization)
        self._rollout = Buffered(lin)  # the worker's own buffers and functions
        self._tff = np.array(prob.T_ff.T)  # (N, n) C order: the flat layout of T_ff
        self._rollout.bind({3: self._tff}, {})
        F_dt = discretize(prob.robot.dynamics(prob.law), prob.dt, prob.integrator, 1, name="F_dt")
        self._predict = Buffered(F_dt)
        self._pool: ThreadPoolExecutor | None = None
        self._job: Future | None = None
        self.step: int | None = None  # the step the pending job is for (None: none)

    def submit(self, k: int, x_hat: np.ndarray, Ubar: np.ndarray) -> None:
        """At the preparation of step k (its references set): a job for step k + L from the
        predicted x_k and the shifted plan Ubar (N, n) of step k; the torques over the L
        periods between are the plan's (plus each step's feedforward)."""
        ctrl, pr, L = self.ctrl, self.ctrl.prob, self.lead
        self.discard()
        taus = np.empty((L, pr.n))
        U = Ubar
        if not pr.covers_step(k + L):  # the run ends before that step: no job
            return
        for j in range(L):
            pr.at_step(k + j)
            taus[j] = ctrl.clip(U[0]) + pr.tau_ff  # (as the loop applies the plan's first)
            if j < L - 1:
                U = ctrl.shifted(U)
        u_prev = ctrl.clip(U[0])  # the torque step k + L - 1 applies (its plan's first)
        U = ctrl.shifted(U)
        pr.at_step(k + L)
        self.refs.take()
        self._tff[:] = pr.T_ff.T
        p = pr.p.copy()
        pr.at_step(k)
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rti-background")
        self._job = self._pool.submit(self._run, x_hat.copy(), taus, U, u_prev, p)
        self.step = k + L

    def _run(self, x: np.ndarray, taus: np.ndarray, U: np.ndarray, u_prev: np.ndarray, p):
        """The job (worker thread): predict, roll out, propagate, condense, factorise and
        solve once. Returns (factorised, the back-offs' standard deviations S (2n, N) or
        None, the propagation's time [s], the job's time [s])."""
        t0 = time.perf_counter()
        ctrl, pr = self.ctrl, self.ctrl.prob
        for tau in taus:
            x = self._predict(x, tau, p)[0].copy()
        roll = tuple(self._rollout(x, U.T, p))
        S, t_prop = None, 0.0
        if ctrl._zo is not None:  # numpy (it holds the GIL in short pieces)
            t1 = time.perf_counter()
            S = ctrl.propagate(x, U, rollout=roll)
            t_prop = time.perf_counter() - t1
            ctrl.backoffs_into(self.qp, S)  # the worker's own rows, for its solve below
        n, N, nx = pr.n, pr.N, 4 * pr.n
        Xf, Af, Bf = roll[:3]
        X = Xf.reshape(N, nx).T
        A = Af.reshape(N, nx, nx).transpose(0, 2, 1)
        B = Bf.reshape(N, n, nx).transpose(0, 2, 1)
        self.qp.linearised(X, A, B, U, u_prev)
        ok = self.backend.factorise(self.qp)
        if ok:  # a solve here factorises its working set for the new Hessian, so the
            # take-up's solve starts warm (its result is not used: a failed one only drops
            # the workspace, which the take-up's solve then sets up again)
            self.backend.solve(self.qp, False)
        return ok, S, t_prop, time.perf_counter() - t0

    def take_up(self, k: int) -> tuple | None:
        """At the preparation of step k: the job for step k, waited for if still running,
        swapped in (the loop's QP gets its matrices and the controller its DAQP workspace).
        Returns (S, the propagation's time, the job's time [s]), or None where no job was
        for step k or it failed (the caller refreshes on the control thread)."""
        job, for_k = self._job, self.step
        self._job, self.step = None, None
        if job is None or for_k != k:
            if job is not None:
                self._wait(job)
            return None
        self._wait(job)
        ok, S, t_prop, t_job = job.result()  # (its exception: a failed preparation)
        if not ok:
            return None
        ctrl = self.ctrl
        swap_matrices(ctrl.qp, self.qp)
        ctrl.backend, self.backend = self.backend, ctrl.backend
        return S, t_prop, t_job

    def discard(self) -> None:
        """Forget the pending job (waited for: its buffers are reused)."""
        if self._job is not None:
            self._wait(self._job)
        self._job, self.step = None, None

    def _wait(self, job: Future) -> None:
        """Wait for ``job``; the time goes to the controller's ``worker_wait`` (the control
        thread is off the CPU meanwhile, and the wait is the work's, not the machine's)."""
        if not job.done():
            t0 = time.perf_counter()
            wait([job])
            self.ctrl.worker_wait += time.perf_counter() - t0

    def close(self) -> None:
        self.discard()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None


__all__ = ["BackgroundRefresh", "StepReferences", "swap_matrices", "SWAPPED"]
