"""The background refresh's worker process (``mpc.background_worker: process``).

A :class:`~flexjoint.control.background.BackgroundRefresh` condenses its jobs on a thread,
whose numpy glue holds Python's GIL in short pieces and makes the control thread wait for
it. :class:`WorkerProcess` forks the interpreter once, at the controller's reset: the child
has its own lock and its own copies of the worker's QP and functions. Each job's inputs
go to it through a pipe; it predicts, rolls out, propagates and condenses
(``BackgroundRefresh._condense``) and sends back the QP's matrices (:data:`TRANSFERRED`),
which are copied into the worker's QP here. DAQP's workspace cannot cross a process, so
its factorisation and first solve stay on the helper thread of this process (DAQP
releases the GIL). With online learning each job carries the parameters in use, and the
first job after a retrain the new GP's data, from which the child builds the same
variance evaluator as the parent (zero-order back-offs).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

# what the worker process sends back: the arrays that feedback, violation and DAQP read
# (the work buffers _G and _Gx stay there)
TRANSFERRED = ("H", "A", "_Wx", "_Y", "_Yx", "_g0", "_Gthx", "_e0", "_Gqx", "_qs0", "g",
               "_lb_all", "_ub_all")  # fmt: skip

WHAT = "the background worker process"  # (in its errors)

NUMERICAL_TYPES: dict[str, type[Exception]] = {
    "LinAlgError": np.linalg.LinAlgError,
    "FloatingPointError": FloatingPointError,
    "ZeroDivisionError": ZeroDivisionError,
    "OverflowError": OverflowError,
    "ArithmeticError": ArithmeticError,
}


def _child_loop(bg: Any, conn: Any) -> None:
    """The worker process (forked): condense each job it is sent until told to stop (None)
    or its parent goes (EOF). Bad numbers are sent back as such; anything else as an
    error."""
    from ..io.child import messages
    from .base import NUMERICAL_FAILURES

    for msg in messages(conn):
        try:
            conn.send(("ok", _condense_message(bg, msg)))
        except NUMERICAL_FAILURES as e:
            conn.send(("failed", type(e).__name__, str(e)))
        except Exception as e:  # noqa: BLE001 - reported to the parent, which raises it
            conn.send(("error", type(e).__name__, str(e)))


class WorkerProcess:
    """The forked worker of ``bg``, a BackgroundRefresh (module docstring)."""

    def __init__(self, bg: Any):
        self.bg = bg
        self._proc: Any = None
        self._conn: Any = None

    def start(self, x0: np.ndarray | None = None) -> bool:
        """Fork now (a fork takes milliseconds: before the loop's clock starts) and, given
        the state x0, run one job there to warm it up (its first writes copy the pages it
        shares with this process: the first job took 8.7 ms against 3.2; the result is
        dropped, and every job rewrites what it sends). False where this process may not
        have children (a daemonic Dask worker) or cannot fork."""
        from ..io.child import can_fork, fork_child

        if not can_fork():
            return False
        self._proc, parent = fork_child(_child_loop, (self.bg,), "rti-background")
        self._conn = parent
        if x0 is not None:
            bg = self.bg
            pr = bg.ctrl.prob
            taus, u_prev = np.zeros((bg.lead, pr.n)), np.zeros(pr.n)
            inputs = (bg.refs.copied(), np.array(pr.T_ff.T))
            parent.send(bg._message(np.array(x0, dtype=float), taus, bg.ctrl.U.copy(),
                                    u_prev, pr.p.copy(), inputs))  # fmt: skip
            parent.recv()  # (whatever it says: the loop's jobs report their own failures)
        return True

    def run(self, msg: tuple) -> tuple:
        """A job (on the helper thread): the process condenses, the matrices are copied into
        the worker's QP here and DAQP factorises as on the thread. Returns what
        ``BackgroundRefresh._run`` returns."""
        from ..io.child import receive, send

        t0 = time.perf_counter()
        send(self._proc, self._conn, msg, WHAT)
        reply = receive(self._proc, self._conn, WHAT)
        if reply[0] != "ok":
            kind, name, text = reply
            if kind == "failed":  # bad numbers: a failed preparation, as on the thread
                raise NUMERICAL_TYPES.get(name, RuntimeError)(f"{text} (in the worker process)")
            raise ChildProcessError(f"{WHAT} failed: {name}: {text}")
        arrays, S, t_prop = reply[1]
        qp = self.bg.qp
        for name, a in arrays.items():
            old = qp.__dict__.get(name)
            if isinstance(old, np.ndarray) and old.shape == a.shape:
                np.copyto(old, a)  # (in place: views into these arrays stay right)
            else:
                setattr(qp, name, a)
        return self.bg._factorise(), S, t_prop, time.perf_counter() - t0

    def close(self) -> None:
        """Stop the process (asked, then terminated if it does not go within 2 s)."""
        if self._proc is None:
            return
        from ..io.child import stop_child

        stop_child(self._proc, self._conn)
        self._proc = self._conn = None


class ProcessSide:
    """The worker process's side of a :class:`~flexjoint.control.background.BackgroundRefresh`
    (mixed into it; moved out of background.py at stop 39: the same code): the process
    forked before the clock (:meth:`start`), a retrained GP's variance sent with the next
    job (:meth:`variance_changed`, :meth:`_message`) and the jobs moved to the thread where
    the process ended mid-run (:meth:`_lose_process`). It reads and sets the refresh's
    ``process``, ``kind``, ``_proc``, ``_variance_data`` and its controller."""

    # (the refresh's, set in its constructor)
    ctrl: Any
    process: bool
    kind: str
    _proc: Any
    _variance_data: Any

    def start(self, x0: np.ndarray | None = None) -> None:
        """Process mode: fork the worker process now, before the loop's clock starts (see
        :class:`~flexjoint.control.worker_process.WorkerProcess`); where this process may
        not have children the jobs stay on a thread (``kind`` says which)."""
        if not self.process or self._proc is not None:
            return
        worker = WorkerProcess(self)
        if worker.start(x0):
            self._proc = worker
        else:
            self.process, self.kind = False, "thread (no child processes here)"

    def variance_changed(self, data: Any) -> None:
        """A retrained GP's variance (its GPData) takes effect in the jobs submitted from now
        on: on the thread through the controller's own evaluator; the process gets the data
        with its next job and builds the same evaluator there."""
        if self.process:
            self._variance_data = data

    def _message(self, x, taus, U, u_prev, p, inputs: tuple) -> tuple:
        """A job for the worker process: its inputs (the step's references and feedforward
        among them) and a retrained GP's data (once, after a retrain; else None)."""
        var, self._variance_data = self._variance_data, None
        return x, taus, U, u_prev, p, inputs, var

    def _lose_process(self, why: str) -> None:
        """The worker process ended mid-run: recorded as a failed preparation (this step
        refreshes on the control thread), and the next jobs run on the thread."""
        ctrl = self.ctrl
        ctrl.preparation_failures += 1
        ctrl.preparation_error = f"{why}; its jobs go on on a thread"
        if self._proc is not None:
            self._proc.close()
            self._proc = None
        self.process, self.kind = False, "thread"


def _condense_message(bg: Any, msg: tuple) -> tuple:
    """The child's part of a job: (the QP's arrays, S, the propagation's time), on its own
    copies of everything."""
    x, taus, U, u_prev, p, inputs, var = msg
    if var is not None:  # a retrained GP: its variance from here on (as the parent's)
        from ..learning.gp_variance import variance_evaluator

        bg.ctrl._variance = variance_evaluator(var)
    S, t_prop = bg._condense(x, taus, U, u_prev, p, None, inputs)
    d = bg.qp.__dict__
    return {k: d[k] for k in TRANSFERRED if isinstance(d.get(k), np.ndarray)}, S, t_prop


__all__ = ["ProcessSide", "WorkerProcess", "TRANSFERRED"]
