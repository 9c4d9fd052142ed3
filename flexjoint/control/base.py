"""What every controller shares: the step record, the solve result and the safe fallback.

A controller maps the measured state x (4n,) to the motor torque tau (n,) [Nm] once per control
period. :meth:`Controller.step` calls the solver's :meth:`Controller.solve`, which returns a
:class:`SolveResult` (never a bare tuple); a failed solve (the solver says so, non-finite
numbers, or a numerical exception from :data:`NUMERICAL_FAILURES`) falls back to the shifted
previous plan, and after a horizon of failures to pure gravity compensation. The applied torque
is always finite and within the bounds. Any other exception is a programming error and raises.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .problem import Problem

# status codes recorded per step
OK, FALLBACK_PLAN, FALLBACK_GRAVITY = 0, 1, 2
STATUS_NAMES = {
    OK: "ok",
    FALLBACK_PLAN: "fallback: shifted previous plan",
    FALLBACK_GRAVITY: "fallback: gravity compensation",
}
STATUS_LEGEND = "; ".join(f"{k} {v}" for k, v in STATUS_NAMES.items())

NUMERICAL_FAILURES: tuple[type[BaseException], ...] = (
    ArithmeticError,
    np.linalg.LinAlgError,
    RuntimeError,
)
"""Exceptions of a solve that mean bad numbers, not bad code: CasADi reports evaluation
errors as RuntimeError, numpy and scipy raise LinAlgError / FloatingPointError."""


def finite(a: np.ndarray) -> bool:
    """All entries finite: one reduction (the sum of finite numbers of this size is finite;
    an overflow to inf counts as not finite, on the safe side). 1 us, against 4 us for
    np.all(np.isfinite(a)) on the loop's small arrays; ``np.add.reduce`` is np.sum without its
    Python wrapper, which costs 2 us a call here)."""
    return math.isfinite(float(np.add.reduce(a, axis=None)))


class SolveResult(NamedTuple):
    """One solve. U: the new plan (N, n) of tau_MPC [Nm], or None; ok: the solver reports
    success; iterations: QP or NLP iterations; cost: the solver's cost; message: why it
    failed (empty on success). (Immutable; a NamedTuple, not a frozen dataclass: made in
    every step's latency, 0.24 against 0.61 us.)"""

    U: np.ndarray | None
    ok: bool
    iterations: int = 0
    cost: float = float("nan")
    message: str = ""


@dataclass
class StepInfo:
    """One control step. u_mpc, tau: (n,) [Nm]; solve_time [s]; status: see STATUS_NAMES;
    solver_ok: the solver itself reported success; iterations: QP or NLP iterations;
    message: the solver's message on a failed step; bound_violation: how far the solver's
    own plan left the torque bounds before it was clipped [Nm] (<= 0: inside)."""

    u_mpc: np.ndarray
    tau: np.ndarray
    status: int
    solver_ok: bool
    iterations: int
    solve_time: float
    cost: float
    message: str = ""
    bound_violation: float = 0.0
    backoff: np.ndarray | None = None  # (n,) [rad] zero-order back-off in use (or None)
    backoff_time: float = 0.0  # [s] of this step's covariance propagation (0: none ran)


class Controller:
    """Common closed-loop logic: warm start, fallback, torque assembly. Subclasses implement
    :meth:`solve` (and may override :meth:`on_failure`, :meth:`reset`)."""

    def __init__(self, prob: Problem):
        self.prob = prob
        n, N = prob.n, prob.N
        self.U = np.zeros((N, n))  # current plan of tau_MPC, (N, n)
        self.u_prev = np.zeros(n)
        self.fallback_steps = 0
        self._shift = prob.dt / prob.dt_pred  # plan shift per control step, in intervals
        self.jit_used: dict[str, bool] = {}  # compiled function -> native code in use
        self.jit_error = ""
        self.backoff: np.ndarray | None = None  # uncertainty-aware solvers set these
        self.backoff_time = 0.0
        self.worker_wait = 0.0  # [s] this step and its preparation waited for a worker thread
        self.step_time = 0.0  # [s] the last step()'s solve time (its solve_time)
        self._armed: tuple[np.ndarray, SolveResult, float] | None = None  # see standby()

    def shifted(self, U: np.ndarray) -> np.ndarray:
        """The plan advanced by one control period (interpolated when dt_pred != Ts: linear,
        held at the last interval, the arithmetic of np.interp on the integer grid, all
        joints at once)."""
        N = U.shape[0]
        if abs(self._shift - 1.0) < 1e-12:
            return np.vstack([U[1:], U[-1:]])
        grid = getattr(self, "_interp", None)
        if grid is None or grid[0].size != N:
            s = np.arange(N) + self._shift
            i0 = np.minimum(np.floor(s).astype(int), N - 1)
            i1 = np.minimum(i0 + 1, N - 1)
            f = np.where(s >= N - 1, 0.0, s - i0)  # beyond the last point: its value
            ident = bool(np.array_equal(i0, np.arange(N)))  # a shift under one interval
            grid = self._interp = (i0, i1, f[:, None], ident)
        i0, i1, f, ident = grid
        U0 = U if ident else U[i0]
        out = U[i1]  # (U1 - U0) f + U0, in place on the one copy
        out -= U0
        out *= f
        out += U0
        return out

    # np.clip and np.max run through Python wrappers that cost 1-2 us a call on these small
    # arrays; the ufuncs and methods below compute the same numbers (NaN propagates alike)

    def clip(self, u: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(u, self.prob.u_lb), self.prob.u_ub)

    def clip_plan(self, U: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(U, self.prob.stage_lb), self.prob.stage_ub)

    def bound_violation(self, U: np.ndarray) -> float:
        """Largest excursion of a plan U (N, n) beyond the torque bounds [Nm] (<= 0: inside)."""
        pr = self.prob
        return max(float((U - pr.stage_ub).max()), float((pr.stage_lb - U).max()))

    def set_params(self, p: np.ndarray, theta_d: np.ndarray | None = None) -> None:
        """New model parameters (e.g. a retrained GP): numbers change, the solver does not;
        the set point theta_d is re-solved with the new model (or taken as given)."""
        self.prob.update_params(p, theta_d)

    def set_variance_model(self, law) -> None:
        """A GP predictor after a retrain (uncertainty-aware solvers use its variance)."""

    def reset(self, x0: np.ndarray) -> None:
        self._armed = None
        self.U[:] = 0.0
        self.u_prev[:] = 0.0
        self.fallback_steps = 0

    def standby(self, x0: np.ndarray, k: int = 0) -> float:
        """Arm at x0 before the clock starts, as a real controller converges its first plan
        while the robot waits: the first step's solve, done now; the next ``step(x0)`` (with
        exactly this state) applies it at once. The closed loop is bit for bit what it is
        without standby. Returns the time it took [s]."""
        x0 = np.array(x0, dtype=float)
        self.prob.at_step(k)
        t0 = time.perf_counter()
        try:
            res = self.solve(x0)
        except NUMERICAL_FAILURES as e:
            res = SolveResult(None, False, message=f"{type(e).__name__}: {e}")
        self._armed = (x0, res, self.backoff_time)
        return time.perf_counter() - t0

    def step(self, x: np.ndarray, k: int | None = None) -> StepInfo:
        """One control step at the measured (or estimated) state x (4n,); k: the step's index,
        for a tracking reference (None: a set point, nothing moves)."""
        self.backoff_time = self.worker_wait = 0.0
        t0 = time.perf_counter()
        if k is not None:
            self.prob.at_step(k)
        armed, self._armed = getattr(self, "_armed", None), None
        if armed is not None and np.array_equal(armed[0], x):
            res, self.backoff_time = armed[1], armed[2]  # solved in standby
        else:
            try:
                res = self.solve(np.asarray(x, dtype=float))
            except NUMERICAL_FAILURES as e:  # bad numbers must never stop the robot
                res = SolveResult(None, False, message=f"{type(e).__name__}: {e}")
        self.step_time = elapsed = time.perf_counter() - t0
        ok, message = res.ok, res.message
        violation = float("nan")
        if ok and res.U is not None and finite(res.U):
            violation = self.bound_violation(res.U)
            self.U = self.clip_plan(res.U)
            self.fallback_steps = 0
            status = OK
        else:
            if ok:  # the solver said yes, its numbers say no
                message = "non-finite plan"
            ok = False
            self.fallback_steps += 1
            plan = self.shifted(self.U)
            if np.all(np.isfinite(plan)) and self.fallback_steps < self.prob.N:
                self.U = self.clip_plan(plan)
                status = FALLBACK_PLAN
            else:
                self.U = np.zeros_like(self.U)
                status = FALLBACK_GRAVITY
            self.on_failure()
        u = self.clip(self.U[0])
        if not finite(u):
            u = np.zeros(self.prob.n)
            status = FALLBACK_GRAVITY
        self.u_prev = u
        return StepInfo(
            u_mpc=u,
            tau=u + self.prob.tau_ff,
            status=status,
            solver_ok=bool(ok),
            iterations=int(res.iterations),
            solve_time=elapsed,
            cost=float(res.cost),
            message=message,
            bound_violation=violation,
            backoff=None if self.backoff is None else self.backoff.copy(),
            backoff_time=self.backoff_time,
        )

    def prepare(self, k: int) -> float:
        """After step k-1's torque is applied: work for step k that needs no measurement
        (split-phase solvers override it). Returns the time it took [s] (0: nothing)."""
        return 0.0

    def on_failure(self) -> None:
        """Called after a failed step (before the fallback torque is applied)."""

    def close(self) -> None:
        """After a run: let any worker threads go (nothing to do here)."""

    def solve(self, x: np.ndarray) -> SolveResult:
        raise NotImplementedError


__all__ = [
    "Controller",
    "SolveResult",
    "StepInfo",
    "OK",
    "FALLBACK_PLAN",
    "FALLBACK_GRAVITY",
    "STATUS_NAMES",
    "STATUS_LEGEND",
    "NUMERICAL_FAILURES",
    "finite",
]
