"""The closed loop's per-step record (:class:`StepLog`): buffers allocated once before the
clock, filled in place by each step, handed over as the result's :class:`SolverLog`."""

from __future__ import annotations

from typing import Any

import numpy as np

from .results import EXTRA_SOLVER_FIELDS, SolverLog

try:
    import resource
except ImportError:  # (not on Windows)
    resource = None  # type: ignore[assignment]
# the calling thread's resource usage (Linux only)
THREAD_USAGE = getattr(resource, "RUSAGE_THREAD", None)


def thread_switches() -> tuple[int, int]:
    """The calling thread's context switches so far, (voluntary, involuntary)
    (``getrusage(RUSAGE_THREAD)``, ~0.5 us; Linux only: :data:`THREAD_USAGE` is None
    elsewhere)."""
    r = resource.getrusage(THREAD_USAGE)  # type: ignore[arg-type]
    return r.ru_nvcsw, r.ru_nivcsw


class StepLog:
    """Per-step buffers of a closed loop of ``steps`` steps for n joints (allocated once)."""

    def __init__(
        self, steps: int, n: int, backoff: bool = False, split: bool = False, thread: bool = False
    ):
        if backoff:  # an uncertainty-aware controller: its back-offs and their cost
            self.backoff = np.empty((steps, n))
            self.backoff_time = np.empty(steps)
        if split:  # split phases: the preparation done after each step, for the next
            self.preparation_time = np.zeros(steps)
        if thread:  # background jobs: a job's time (wall on a worker, the pieces' own
            # interleaved), with the preparation that took it up, and the waits per step
            self.background_time = np.zeros(steps)
            self.worker_wait = np.zeros(steps)
        # each step's work (the step and its preparation of the next) on the wall clock and
        # in the control thread's CPU time: where the CPU time is short of the wall time the
        # thread was off the CPU (descheduled by the machine, or waiting for the GIL)
        self.work_time = np.zeros(steps)
        self.cpu_time = np.zeros(steps)
        if THREAD_USAGE is not None:  # (Linux) and the thread's context switches from the
            # window's start to its loop iteration's end (the plant, the estimator and the
            # learning too; the wait for the next instant not), (voluntary, involuntary): a
            # voluntary one is a wait (for the GIL behind a worker, a lock, a pipe), an
            # involuntary one the kernel giving the CPU to another thread or process; a window
            # off the CPU with neither is the machine's (a VM's host took the vCPU: the
            # guest's kernel does not see it)
            self.context_switches = np.zeros((steps, 2), dtype=np.int32)
        self.tau = np.empty((steps, n))
        self.tau_mpc = np.empty((steps, n))
        self.solve_time = np.empty(steps)
        self.status = np.empty(steps, dtype=np.int8)
        self.ok = np.empty(steps, dtype=bool)
        self.realtime_priority = 0  # the SCHED_FIFO priority the steps ran at (0: normal policy)
        self.realtime_helpers = 0  # the helper threads and processes raised one below it
        self.iterations = np.empty(steps, dtype=np.int32)
        self.cost = np.empty(steps)
        self.message = np.full(steps, "", dtype=object)
        self.bound_violation = np.empty(steps)

    def record(self, k: int, info: Any) -> None:
        self.tau[k], self.tau_mpc[k] = info.tau, info.u_mpc
        self.solve_time[k], self.status[k], self.ok[k] = (
            info.solve_time,
            info.status,
            info.solver_ok,
        )
        self.iterations[k], self.cost[k] = info.iterations, info.cost
        self.bound_violation[k] = info.bound_violation
        if info.message:
            self.message[k] = info.message
        if info.backoff is not None:
            self.backoff[k] = info.backoff
            self.backoff_time[k] = info.backoff_time

    def head(self, k: int) -> StepLog:
        """The first k steps only (a run that ended early); its scalars as they are."""
        for name, v in vars(self).items():
            if not np.isscalar(v):
                setattr(self, name, v[:k])
        return self

    def solver_log(self, ctrl: Any) -> SolverLog:
        return SolverLog(
            solve_time=self.solve_time,
            status=self.status,
            solver_ok=self.ok,
            iterations=self.iterations,
            cost=self.cost,
            message=self.message,
            bound_violation=self.bound_violation,
            jit_used=dict(ctrl.jit_used),
            jit_error=ctrl.jit_error,
            preparation_error=getattr(ctrl, "preparation_error", ""),
            extra={k: getattr(self, k) for k in EXTRA_SOLVER_FIELDS if hasattr(self, k)},
        )


__all__ = ["StepLog", "THREAD_USAGE", "thread_switches"]
