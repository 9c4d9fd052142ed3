"""``mpc.refresh_thread``: a spread refresh's rollout with Jacobians on a second thread."""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor, wait
from typing import Any

import numpy as np

from ..io.pool import started_pool
from .functions import Buffered


class RolloutThread:
    """``mpc.refresh_thread``: a spread refresh's rollout with Jacobians on a worker thread,
    beside the gradient step of the period before the refresh (CasADi releases the GIL while
    a Function runs). The job's inputs are copied at submission (T_ff of the step into the
    job's own buffer, the parameters now), so the numbers are those of the spread on one
    thread, bit for bit. The controller runs its gradient step meanwhile, then takes the
    rollout up and runs the zero-order propagation itself (numpy holds the GIL: on the
    worker, beside the control thread, it ran 2.5x slower, 0.23 -> 0.62 ms for 30 points)."""

    def __init__(self, ctrl: Any, lin: Any):
        self.ctrl = ctrl
        self._rollout = Buffered(lin)  # the job's own buffers: the loop's stay free
        self._tff = np.array(ctrl.prob.T_ff.T)  # (N, n) C order: the flat layout of T_ff
        self._rollout.bind({3: self._tff}, {})
        self._pool: ThreadPoolExecutor | None = None  # (created at the first job)
        self._job: Future | None = None  # the last job (its buffers are busy until done)

    def submit(self, x2: np.ndarray, U2: np.ndarray, T_ff: np.ndarray, p: np.ndarray, k: int):
        """Refresh step k's rollout from x2 along U2 (N, n) with feedforward T_ff (n, N) and
        parameters p; returns the job, for :meth:`take`."""
        if self._job is not None:  # a discarded job (a failed preparation) may still run
            wait([self._job])
        self._tff[:] = T_ff.T
        self.start()
        assert self._pool is not None
        self._job = self._pool.submit(_rollout_job, self._rollout, x2, U2, p.copy(), k)
        return self._job

    def start(self) -> None:
        """Before the clock (after arming): the worker thread started (:func:`started_pool`)."""
        if self._pool is None:
            self._pool = started_pool("rti-refresh")

    def take(self, job: Future) -> tuple:
        """The job's (rollout, its time [s]); the wait goes to the controller's
        ``worker_wait``. Its exception (bad numbers) is raised here."""
        t0 = time.perf_counter()
        out = job.result()
        self.ctrl.worker_wait += time.perf_counter() - t0
        return out

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None


def _rollout_job(lin: Buffered, x0: np.ndarray, U: np.ndarray, p: np.ndarray, k: int) -> tuple:
    """A :class:`RolloutThread` job for refresh step k: ``rti_lin`` of the plan U (N, n)
    from x0 with parameters p (T_ff already in the buffer), copied: compiled code only, so
    the GIL stays free for the control thread. Returns (rollout, its time [s])."""
    t0 = time.perf_counter()
    roll = tuple(a.copy() for a in lin(x0, U.T, p))
    return roll, time.perf_counter() - t0


__all__ = ["RolloutThread"]
