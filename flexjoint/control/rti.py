"""Real-time iteration: one condensed Gauss-Newton QP per control step.

The state machine of :class:`RTIController`:

* **arming** (first step, after :meth:`reset`, or while the first convergence keeps failing):
  iterate the Gauss-Newton QP from the current plan until the plan moves less than
  ``INIT_TOL`` (at most ``init_iterations`` QPs), as a controller in standby would;
* **refresh** steps (every ``hessian_refresh`` steps, after a failure and after new model
  parameters): roll the shifted plan out with stage Jacobians (``rti_lin``), condense, solve;
* **gradient** steps in between: one compiled call gives the rollout, the exact gradient of
  the cost (adjoint sweep, ``rti_grad``) and the box values; only g and the bounds of the QP
  change, H and the box rows stay (a fixed-Hessian SQP step whose fixed point is the exact KKT
  point while no box row is active).

The QP lives in :class:`~flexjoint.control.condense.CondensedQP` and is solved by a backend
of :mod:`flexjoint.control.qp`; every solution is checked for feasibility here (solvers
differ in what they report). With ``split_phases`` each step is prepared after the torque of
the one before and finished at the measurement (:class:`~.split_phases.SplitPhases`); the
GP's variance in the loop is :class:`~.variance_loop.VarianceInTheLoop`'s. Both are mixed
into the controller.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .background import BackgroundRefresh
from .base import Controller, SolveResult
from .condense import CondensedQP, stage_matrices
from .functions import (
    Buffered,
    bind_fused_gradient,
    compiled,
    rti_functions,
    rti_grad_qp,
    rti_lin_part,
)
from .problem import Problem
from .qp import make_backend
from .refresh_thread import RolloutThread
from .split_phases import SplitPhases
from .variance_loop import VarianceInTheLoop
from .zero_order import zo_function


class RTIController(SplitPhases, VarianceInTheLoop, Controller):
    """Real-time iteration NMPC on a :class:`Problem` (module docstring)."""

    FEAS_TOL = 1e-6  # accepted QP constraint violation, relative to max |u_max| (1e-4 at 100 Nm;
    # the same absolute number is applied to the box rows, in rad)
    INIT_TOL = 1e-6  # [Nm] the arming iterations stop when the plan moves less than this

    def __init__(
        self,
        prob: Problem,
        qp_solver: str = "daqp",
        init_iterations: int = 20,
        qp_max_iter: int = 1000,
        jit: bool = False,
        hessian_refresh: int = 1,
        split_phases: bool = False,
        qp_factorization: str | None = None,
        prepare_every_step: bool = False,
        refresh_thread: bool = False,
        stage_jacobians: str = "ad",
        background_refresh: int = 0,
        background_worker: str = "thread",
        condensing: str = "numpy",
        background_resolve: bool = False,
    ):
        super().__init__(prob)
        self.hessian_refresh = max(1, int(hessian_refresh))
        if qp_solver != "daqp" and self.hessian_refresh > 1:
            raise ValueError("hessian_refresh > 1 needs qp_solver daqp")
        self.init_iterations = init_iterations
        self._since_refresh = 0
        if stage_jacobians not in ("ad", "chained"):
            raise ValueError(f"stage_jacobians must be ad or chained, got {stage_jacobians!r}")
        lin, grad = rti_functions(prob, chained=stage_jacobians == "chained")
        fused = rti_grad_qp(prob, grad)  # the gradient step's QP data in the same call
        self._fused = fused is not None
        grad = fused if fused is not None else grad
        errors: list[str] = []

        def native(fn: Any, name: str) -> Any:
            """``fn`` compiled (``jit``) or on CasADi's VM; which in ``jit_used[name]``, why
            not compiled in ``errors``."""
            out, err = compiled(fn) if jit else (fn, "jit off")
            self.jit_used[name] = out is not fn
            if err:
                errors.append(f"{name}: {err}")
            return out

        lin, grad = native(lin, "rti_lin"), native(grad, "rti_grad")
        self._zo = None
        self._variance: Any = None  # the GP's variance evaluator (cautious cost, zero-order)
        self._var_g: np.ndarray | None = None  # the cautious cost's gradient (var_weight > 0)
        if prob.var_weight > 0:
            self._variance = prob.law.variance_evaluator()
            self._var_g = np.zeros(prob.n * prob.N)
        if prob.zo_gamma > 0:  # the GP's variance in the loop (zero-order tightening)
            self._zo = Buffered(native(zo_function(prob), "zo_prop"))
            self._variance = prob.law.variance_evaluator()
        # split phases' one-period predictor F_dt, compiled as the rollout is (a GP inside
        # RK4: 34 -> 8 us a call, bit for bit the VM's, test); a worker's is a Buffered of it
        predict: Any = None
        if split_phases:
            from ..model.integrators import discretize

            F_dt = discretize(
                prob.robot.dynamics(prob.law), prob.dt, prob.integrator, 1, name="F_dt"
            )
            predict = native(F_dt, "F_dt")
        if condensing not in ("numpy", "compiled"):
            raise ValueError(f"condensing must be numpy or compiled, got {condensing!r}")
        kernel = None
        if condensing == "compiled":  # the refresh's condensing in C (control/native.py)
            from .native import condense_kernel

            kernel, err = condense_kernel()
            self.jit_used["condense_kernel"] = kernel is not None
            if err:  # (with a kernel: a note, a build without -march=native)
                fallback = " (condensing in numpy)" if kernel is None else ""
                errors.append(f"condense_kernel: {err}{fallback}")
        # the interleaved (or idle) refresh's rollout in two pieces: each half of the horizon
        # by the same stage code (together the whole horizon's rollout, bit for bit; test)
        parts: list | None = None
        if background_refresh and background_worker in ("interleaved", "idle") and prob.N >= 2:
            M1 = (prob.N + 1) // 2
            fns: dict[int, Any] = {}
            for M in sorted({M1, prob.N - M1}):
                part = rti_lin_part(prob, M, chained=stage_jacobians == "chained")
                fns[M] = native(part, part.name())
            parts = [fns[M1], fns[prob.N - M1]]
        self.jit_error = "; ".join(errors)
        self._rollout = Buffered(lin)
        self._rollout.bind({3: prob.T_ff.T}, {})  # T_ff read in place (see Problem)
        self._grad = Buffered(grad)
        if self._zo is not None:  # the largest back-off of each joint's link rows [rad]
            self.backoff = np.zeros(prob.n)
        self.qp = CondensedQP(prob, kernel)
        if jit:  # each step's check of its QP solution in C (no number changes with it)
            from .native import condense_kernel, violation_check

            lib = kernel if kernel is not None else condense_kernel()[0]
            if lib is not None:  # (else in numpy; no compiler: jit_error says so already)
                self.qp.use_violation_check(violation_check(lib))
        self.qp_factorization = (  # (DAQP only: the conic plugins factorise themselves)
            (qp_factorization or self.auto_factorization(self.hessian_refresh, prob.n * prob.N))
            if qp_solver == "daqp"
            else "daqp"
        )
        L = np.ravel(prob.cost.L, order="F")  # constant: set once
        if self._fused:  # it reads the rows' limits and writes g and the bounds in place
            varg = self._var_g if self._var_g is not None else np.zeros(0)
            bind_fused_gradient(self._grad, L, prob.T_ff.T, prob, self.qp, varg)
        else:
            self._grad.args[5][:] = L
        self.backend = make_backend(qp_solver, self.qp, qp_max_iter, self.qp_factorization)
        self.qp_solver = qp_solver
        self._need_init = True
        # split phases: refresh steps prepared at the predicted state (see prepare())
        self.split = bool(split_phases)
        if self.split and qp_solver != "daqp":
            raise ValueError("split_phases needs qp_solver daqp (its factorisation is kept)")
        if prepare_every_step and not self.split:
            raise ValueError("prepare_every_step needs split_phases")
        self.prepare_every_step = bool(prepare_every_step)
        # every step prepared and refreshes sparse: a refresh's rollout (with the zero-order
        # propagation) runs one period earlier than its condensing and factorisation
        self._spread = self.prepare_every_step and self.hessian_refresh >= 3
        # ... and that rollout on a second thread, beside the gradient step of the period
        # (CasADi releases the GIL while a Function runs): refresh_thread.RolloutThread
        self.refresh_thread = bool(refresh_thread)
        if self.refresh_thread and not self._spread:
            raise ValueError("refresh_thread needs prepare_every_step and hessian_refresh >= 3")
        self.background_time = 0.0  # [s] wall time of the job the last preparation took up
        self._rollout_thread = RolloutThread(self, lin) if self.refresh_thread else None
        self.preparation_failures = 0  # preparations that met bad numbers (see prepare())
        self.t_prepare = 0.0  # [s] perf_counter at the start of the last prepare()
        self.preparation_error = ""
        # (k, x_hat, Ubar, rollout, its propagation's time, its back-off): a spread refresh
        self._ahead: tuple | None = None
        self._stale = False  # the prepared step predates the model (set_params)
        # (x_hat, Ubar, cost0, refresh): the step prepared at the predicted state x_hat
        self._prepared: tuple[np.ndarray, np.ndarray, float, bool] | None = None
        self._prep_backoff_time = 0.0
        self._x_last: np.ndarray | None = None
        if self.split:
            self.qp.sensitivity = True
            # (its feedback matrix too, where gradient steps are prepared: not with a
            # Hessian every step, where every step is a refresh)
            self.qp.prepared_steps = self.prepare_every_step and self.hessian_refresh > 1
            self._predict = Buffered(predict)  # one control period ahead, the applied torque
        # the whole refresh on a worker thread, taken up L steps after it starts
        self._bg: BackgroundRefresh | None = None
        self._bg_resubmit = False  # a new model: submit a job at the next preparation
        self._took_up = False  # the prepared step takes a background refresh up
        self._age = 0  # steps since the QP's matrices were built (a refresh or a take-up)
        self._next_prep: int | None = None  # the step the next preparation is for
        if background_refresh:
            lead = int(background_refresh)
            if not (
                self.prepare_every_step
                and 1 <= lead <= self.hessian_refresh
                and self.hessian_refresh >= 2
            ):
                raise ValueError(
                    "background_refresh L needs prepare_every_step and 1 <= L <= "
                    f"hessian_refresh >= 2 (got L = {lead}, hessian_refresh = "
                    f"{self.hessian_refresh})"
                )
            if self.refresh_thread or self._var_g is not None:
                raise ValueError("background_refresh excludes refresh_thread and variance_cost")
            if background_resolve and not self._fused:
                raise ValueError(
                    "background_resolve needs the fused gradient step (no input weight)"
                )
            self._bg = BackgroundRefresh(
                self, lin, lead, worker=background_worker, parts=parts, resolve=background_resolve
            )

    @property
    def uses_worker(self) -> bool:
        """A worker thread runs beside the loop (refresh_thread or background_refresh on a
        thread or a process; not interleaved)."""
        return self.refresh_thread or (self._bg is not None and not self._bg.interleaved)

    @property
    def idle_gate(self) -> Any:
        """The gate of an idle worker (``background_worker: idle``: the paced loop opens it
        while it waits for each sample instant), else None."""
        return None if self._bg is None else self._bg.gate

    @property
    def logs_jobs(self) -> bool:
        """Background jobs run (refresh_thread or background_refresh, on any worker): their
        times are logged per step."""
        return self.refresh_thread or self._bg is not None

    LAPACK_INPUTS = 100  # from this many QP inputs (n N) on, LAPACK factorises for DAQP

    @classmethod
    def auto_factorization(cls, hessian_refresh: int, n_inputs: int) -> str:
        """``mpc.qp_factorization`` unset: lapack where the refreshes dominate the work
        (every step one, or DAQP's O(nv^3) loops beyond ~0.5 ms), else daqp (qp.py)."""
        return "lapack" if hessian_refresh == 1 or n_inputs >= cls.LAPACK_INPUTS else "daqp"

    def reset(self, x0: np.ndarray) -> None:
        super().reset(x0)
        self._need_init = True
        self._prepared = self._ahead = None
        self._stale = False
        self.preparation_failures, self.preparation_error = 0, ""
        self.background_time = 0.0
        if self._bg is not None:
            self._bg.discard()
            self._bg.drain()  # (the discarded jobs finished first)
            self._bg.start(x0)  # a worker process forks now, before the loop's clock starts
        self._bg_resubmit = self._took_up = False
        self._next_prep = None

    def rollout(self, x0: np.ndarray, Ubar: np.ndarray, copy: bool = False) -> tuple:
        """A refresh's first half: ``rti_lin`` along Ubar (N, n) from x0, (Xf, Af, Bf) and in
        zero-order mode Gf (the call's buffers, or copies with ``copy``), and the zero-order
        back-offs from them."""
        out = tuple(self._rollout(x0, Ubar.T, self.prob.p))  # (zero-order mode: G as well)
        if copy:
            out = tuple(a.copy() for a in out)
        if self._zo is not None:
            self.tighten(x0, Ubar, out)
        return out

    def linearise(self, x0: np.ndarray, Ubar: np.ndarray, rollout: tuple | None = None) -> float:
        """Refresh: rollout of Ubar (N, n) from x0 with Jacobians (``rollout``: done already,
        by :meth:`rollout`), the whole QP rebuilt; returns the cost at Ubar."""
        self._age = 0
        if self._bg is not None:  # a refresh here: a pending job (older matrices than
            self._bg.discard()  # these) is dropped first
        roll = rollout if rollout is not None else self.rollout(x0, Ubar)
        X, A, B = stage_matrices(roll, self.prob.n, self.prob.N)
        cost = self.qp.linearised(X, A, B, Ubar, self.u_prev)
        if self._var_g is not None:
            cost += self.variance_gradient(X)
        return cost

    def gradient(self, x0: np.ndarray, Ubar: np.ndarray) -> float:
        """Between refreshes: exact gradient and box values of Ubar; returns its cost."""
        pr = self.prob
        if self._fused:  # g, the bounds and the rows' bounds written into the QP's buffers
            Vs, srow = self._grad(x0, Ubar.T, pr.p, self.u_prev)[:2]  # the rest: bound
            return float(Vs[0]) + pr.cost.smooth * float(srow @ srow)
        out = self._grad(x0, Ubar.T, pr.p, pr.T_ff, pr.X_ref)  # L: set in __init__
        qs = out[3] if pr.has_link_limits else None
        cost = self.qp.gradient_only(out[0], out[1], float(out[2][0]), Ubar, self.u_prev, qs)
        if self._var_g is not None:  # the cautious cost's gradient of the last refresh
            self.qp.g[: self.qp.nU] += self._var_g
        return cost

    def qp_step(self, x0: np.ndarray, Ubar: np.ndarray, refresh: bool = True) -> SolveResult:
        """One QP around Ubar: the new plan Ubar + dU, with the QP's predicted cost."""
        cost0 = self.linearise(x0, Ubar) if refresh else self.gradient(x0, Ubar)
        return self._finish(self.backend.solve(self.qp, refresh), Ubar, cost0)

    def _finish(self, res, Ubar: np.ndarray, cost0: float) -> SolveResult:
        """The checked plan of a QP solution around Ubar."""
        ok, msg, sol = res.ok, res.message, res.x
        pr = self.prob
        if ok:
            viol = self.qp.violation(sol)  # (NaN: sol is not finite)
            tol = self.FEAS_TOL  # (the scaled test only when the plain one fails: it costs 3 us)
            if viol != viol:
                ok, msg = False, "QP returned non-finite numbers"
            elif viol > tol and viol > tol * max(1.0, float(np.abs(pr.u_ub).max())):
                ok, msg = False, f"QP solution violates constraints by {viol:.2e}"
        U = Ubar + sol[: self.qp.nU].reshape(pr.N, pr.n)
        return SolveResult(U, ok, res.iterations, cost0 + res.cost, msg)

    def arm(self, x: np.ndarray) -> SolveResult:
        """Iterate the Gauss-Newton QP to convergence from the current plan."""
        U = self.U.copy()
        res = SolveResult(U, False, message="no arming iteration")
        iters = 0
        for _ in range(self.init_iterations):
            res = self.qp_step(x, U)
            iters += res.iterations
            if not res.ok:
                break
            assert res.U is not None
            converged = np.max(np.abs(res.U - U)) < self.INIT_TOL
            U = self.clip_plan(res.U)
            if converged:
                break
        self._since_refresh = 0
        self._need_init = not res.ok  # a failed first convergence is tried again next step
        if self.split:  # the preparations' functions run once (on copies) before the clock
            for fn in (self._grad, getattr(self, "_predict", None)):
                if fn is not None:
                    fn.warm()
        if self._bg is not None and res.ok:
            self._bg.warm(self.qp)
        if self._rollout_thread is not None:
            self._rollout_thread.start()  # (its thread running before the clock)
        return SolveResult(U, res.ok, iters, res.cost, res.message)

    def solve(self, x: np.ndarray) -> SolveResult:
        self._x_last = x
        self._age += 1
        if self._need_init:
            return self.arm(x)
        if self._prepared is not None:
            return self._feedback(x)
        self._since_refresh += 1
        refresh = self._since_refresh >= self.hessian_refresh
        if refresh:
            self._since_refresh = 0
        return self.qp_step(x, self.shifted(self.U), refresh)

    def set_params(self, p: np.ndarray, theta_d: np.ndarray | None = None) -> None:
        super().set_params(p, theta_d)
        if self._bg is not None:  # the job from the old model dropped, a new one submitted
            # at the next preparation (its step prepared with the old model is applied, as
            # with every step prepared); kept where the matrices in use are a whole refresh
            # period old (retrains closer than L steps would otherwise starve the refreshes)
            # and where the next preparation takes it up (since stop 42: dropped there, that
            # preparation refreshed on this thread, a whole refresh in one period: 0.55-0.66
            # ms, the online GP row's worst period; its matrices are the old model's until
            # the next job's take-up, as where they are kept for their age)
            due_next = self._bg.step is not None and self._bg.step == self._next_prep
            if self._age < self.hessian_refresh and not due_next:
                self._bg.discard()
            self._bg_resubmit = True
            return
        self._since_refresh = self.hessian_refresh  # a new model: new Jacobians next step
        self._ahead = None
        if self.prepare_every_step and self._prepared is not None:
            self._stale = True  # the step prepared with the old model is applied (the new
            # model takes effect at the next step boundary), the one after it refreshes
        else:
            self._prepared = None  # prepared with the old model: not used

    def on_failure(self) -> None:
        self._since_refresh = self.hessian_refresh  # refresh at the next step
        self._prepared = self._ahead = None
        self._stale = False
        if self._bg is not None:
            self._bg.discard()
            self._took_up = self._bg_resubmit = False

    def close(self) -> None:
        """Let the worker threads go (a later job starts them again)."""
        for worker in (self._bg, self._rollout_thread):
            if worker is not None:
                worker.close()


__all__ = ["RTIController"]
