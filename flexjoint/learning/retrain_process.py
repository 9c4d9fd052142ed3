"""The online retrains in a forked worker process (``scenario.online.retrain_worker: process``).

A retrain worker thread (``scenario.online.retrain_delay``) shares Python's GIL with the
control loop, and scipy's Cholesky refit and the set-point solve (``scipy.optimize.root``)
hold it for their whole length (0.25 and 0.6 ms): a control step that wants it back waits.
:class:`RetrainProcess` forks the interpreter once, before the loop, with the learner and
the set-point solver. The child keeps a mirror of the learner. Each retrain sends it only
the candidates gathered since the last one, the index of the snapshot and the random
generator's state; the child runs the same :meth:`OnlineLearner._retrain
<flexjoint.learning.online.OnlineLearner._retrain>`, adopts its result into its mirror (as
the loop adopts it ``retrain_delay`` steps later) and sends back the new GP's data, its
parameters, the set point and the generator's state after its draws. Same
code and the same libraries in both processes (a fork): the runs equal the thread's bit for
bit (test).

A child that ends (killed, crashed) or hangs (no answer within ``io.child.REPLY_TIMEOUT``:
it is terminated) mid-run costs time, not numbers: the retrain it had runs in this process
(the learner's generator is still at its state of the submission) and the later ones on a
thread; the learner records it (``retrain_worker: "process, then thread"`` and
``retrain_worker_error`` in ``/learning``).

Use it as the thread pool it replaces: ``submit(learner._retrain, end, set_point)`` returns
a future whose ``result()`` is :meth:`_retrain`'s tuple (``OnlineLearner.start_retrain`` /
``finish_retrain``); one retrain at a time.
"""

from __future__ import annotations

import pickle
import select
from typing import Any

import numpy as np

from ..io.child import (
    ChildEnded,
    can_fork,
    fork_child,
    messages,
    pack,
    receive,
    send_packed,
    stop_child,
)


def _child_loop(learner: Any, set_point: Any, conn: Any) -> None:
    """The child (forked): retrain on each message until told to stop (None) or its parent
    goes (EOF). An exception is sent back (pickled if it can be) and raised in the parent."""
    _warm_up(learner, set_point)
    for msg in messages(conn):
        Z, Y, end, state = msg
        learner._Z.extend(Z)  # the candidates (rows) in the same order as the parent's
        learner._Y.extend(Y)
        learner.rng.bit_generator.state = state
        try:
            law, X_new, Y_new, p, wall, theta_d, end = learner._retrain(end, set_point)
        except Exception as e:  # noqa: BLE001 - raised in the parent
            try:
                conn.send(("error", pickle.dumps(e), f"{type(e).__name__}: {e}"))
            except Exception:  # noqa: BLE001 - an exception that does not pickle
                conn.send(("error", None, f"{type(e).__name__}: {e}"))
            continue
        learner._adopt(law, X_new, Y_new, end)  # (the parent: `retrain_delay` steps later)
        reply = (law.data, X_new, Y_new, p, wall, theta_d, end)
        conn.send(("ok", reply, learner.rng.bit_generator.state))


def _warm_up(learner: Any, set_point: Any) -> None:
    """A retrain's work once, its result dropped, while the parent arms its controller: a
    forked child's first writes copy the pages it shares with its parent (without this the
    first retrains' results came 1.5-2.4 ms after the 5 steps they had). The refit on the
    learner's own data and the set point; nothing of the mirror changes."""
    try:
        law = learner.law.with_data(learner._X, learner._Yd)
        if set_point is not None:
            set_point(law.params())
    except Exception:  # noqa: BLE001 - the real retrains report their own failures
        pass


WHAT = "the retrain process"  # (in its errors)


class _Retrain:
    """The future of one retrain in the process: ``result()`` waits for it. ``advance()``
    (the loop calls it once a step until the model's step) sends the retrain, one stage a
    step (the candidates stacked and pickled, then written to the pipe: 0.3 ms in the
    submission's step until stop 35, each part 5-13x its time when warm), then takes the
    reply in ahead of time, one stage a step once it has come: its bytes read, unpickled,
    its law built. The hand-over step then only adopts it (the whole hand-over in one step
    cost 0.48-0.64 ms: reading 0.05, unpickling 0.11-0.16 and the law 0.07 of it, plus 0.06
    for the poll). The child gets the same message, two steps later: the same numbers."""

    def __init__(self, owner: RetrainProcess, message: tuple):
        self._owner = owner
        self._result: tuple | None = None
        self._error: BaseException | None = None
        self.t_retrain = 0.0  # set by OnlineLearner.start_retrain
        self._out: tuple | bytes | None = message  # the retrain, not sent yet: (candidate
        # rows Z, label rows Y, the snapshot's end, the generator's state), then packed
        self._stage = 0  # the reply: 0 not read, 1 its bytes read, 2 unpickled
        self._data: Any = None  # its bytes, then the message
        # [s] result()'s wait for the child's reply (its sending, reading and unpickling, and
        # a lost process's retrain run here, are the loop's own work: not counted; stop 42)
        self.waited = 0.0

    def _post(self) -> bool:
        """The next stage of sending the retrain, where it is not sent yet (True: one ran)."""
        out = self._out
        if out is None:
            return False
        if isinstance(out, tuple):
            Z, Y, end, state = out
            if Z:  # one array each (pickling 80 small arrays took 0.27 ms; np.array of
                # the (n,) rows 25 us each, np.vstack 76: the same array)
                Z, Y = np.array(Z), np.array(Y)
            self._out = pack((Z, Y, end, state))
            return True
        self._out = None
        self._owner._write(out)
        return True

    def advance(self) -> None:
        """One stage of sending the retrain, or of taking the reply in where it has come
        (else nothing)."""
        if self._result is not None or self._error is not None:
            return
        try:
            if self._post():
                return
            if self._stage == 0:
                if self._owner._readable():
                    try:
                        self._data, self._stage = self._owner._conn.recv_bytes(), 1
                    except (EOFError, OSError):  # the child has gone: result() finds out
                        self._owner._gone = True
            elif self._stage == 1:
                self._data, self._stage = pickle.loads(self._data), 2
            else:
                self._result = self._owner._receive(self._data)
        except BaseException as e:  # noqa: BLE001 - kept, raised by result()
            self._error = e
            self._owner._pending = None  # (done with, as after result())

    def result(self) -> tuple:
        """The retrain's result (waited for), or its exception raised (every call)."""
        if self._result is None and self._error is None:
            try:
                while self._post():  # (not sent yet: sent now)
                    pass
                if self._stage == 1:
                    self._data, self._stage = pickle.loads(self._data), 2
                waited: list[float] = []
                try:
                    reply = self._data if self._stage == 2 else None
                    self._result = self._owner._receive(reply, waited)
                finally:
                    self.waited = sum(waited)
            except BaseException as e:  # noqa: BLE001 - kept, raised at each call
                self._error = e
        if self._error is not None:
            raise self._error
        assert self._result is not None
        return self._result


class RetrainProcess:
    """The forked retrain worker of ``learner`` (an OnlineLearner) with ``set_point`` (p ->
    theta_d, or None), started at construction (module docstring). A context manager: the
    process stops at exit."""

    def __init__(self, learner: Any, set_point: Any = None):
        if not can_fork():
            raise RuntimeError("no child process can be made here (use the thread)")
        self.learner = learner
        self._set_point = set_point
        self._sent = len(learner._Z)  # candidates the child has (the fork copies them)
        self._proc: Any
        self._proc, self._conn = fork_child(_child_loop, (learner, set_point), "retrain")
        self._pending: _Retrain | None = None
        self._end = 0  # the pending retrain's snapshot
        self._thread: Any = None  # the retrains' thread once the process is lost
        self._gone = False  # the pipe said the child has gone (advance(): result() raises)
        self._poller: Any = None  # _readable()'s

    def submit(self, fn: Any, end: int, set_point: Any = None) -> _Retrain:
        """Start the retrain ``learner._retrain(end, set_point)`` in the process (``fn`` must
        be that method: the child runs its mirror's; ``set_point`` is the one it was forked
        with)."""
        owner = getattr(fn, "__self__", None)
        if owner is not self.learner or getattr(fn, "__name__", "") != "_retrain":
            raise ValueError("the retrain process runs its learner's _retrain only")
        L: Any = self.learner
        if self._pending is not None:
            raise RuntimeError("one retrain at a time: take the pending one first")
        if self._thread is not None:  # the process was lost: the retrains go on on a thread
            return self._thread.submit(fn, end, set_point)
        # the candidates since the last retrain and the generator's state, taken now; the
        # message is packed and sent by the future's next advance() calls (or its result())
        message = (L._Z[self._sent : end], L._Y[self._sent : end], end, L.rng.bit_generator.state)
        self._end = end
        self._pending = _Retrain(self, message)
        self._sent = end
        return self._pending

    def _write(self, data: bytes) -> None:
        """A retrain's packed message to the child; a child that has gone leaves the
        retrain to this process when it is taken (:meth:`_lose`)."""
        if self._thread is not None or self._proc is None:
            return  # (lost already: the pending retrain runs here)
        try:
            send_packed(self._proc, self._conn, data, WHAT)
        except ChildEnded as e:
            self._lose(str(e))

    def _readable(self) -> bool:
        """The child's reply has come (a poll without wait: a few us, where the pipe's own
        poll takes 20-60)."""
        if self._thread is not None or self._gone:
            return False
        if self._poller is None:  # (select.poll: no limit on the descriptor's number)
            self._poller = select.poll()
            self._poller.register(self._conn.fileno(), select.POLLIN)
        return bool(self._poller.poll(0))

    def _receive(self, reply: tuple | None = None, waited: list | None = None) -> tuple:
        """The pending retrain's result, as :meth:`OnlineLearner._retrain` returns it, from
        the child's ``reply`` (read and unpickled already) or waited for (the wait's seconds
        appended to ``waited``, :func:`~flexjoint.io.child.receive`); the learner's
        generator moves on as the child's did."""
        self._pending = None
        if self._thread is not None:  # lost at the submission
            return self.learner._retrain(self._end, self._set_point)
        if reply is None:
            try:
                reply = receive(self._proc, self._conn, WHAT, waited)
            except ChildEnded as e:  # ended or hung: this retrain runs here, the next on a
                self._lose(str(e))  # thread
                return self.learner._retrain(self._end, self._set_point)
        if reply[0] != "ok":
            _, blob, text = reply
            exc = None
            if blob is not None:
                try:
                    exc = pickle.loads(blob)
                except Exception:  # noqa: BLE001 - then the message alone
                    exc = None
            if isinstance(exc, BaseException):
                raise exc
            raise ChildProcessError(f"the retrain process failed: {text}")
        (data, X_new, Y_new, p, wall, theta_d, end), state = reply[1], reply[2]
        L = self.learner
        L.rng.bit_generator.state = state
        return L.law.sibling(data), X_new, Y_new, p, wall, theta_d, end

    def _lose(self, why: str) -> None:
        """The child ended or hung mid-run: the retrain it had runs in this process (the
        learner's generator is still at its state of the submission, so its numbers are the
        child's) and the next ones on a thread; recorded in the learner
        (``retrain_worker``, ``retrain_worker_error``)."""
        from ..io.pool import started_pool

        L = self.learner
        L.retrain_worker = "process, then thread"
        L.retrain_worker_error = f"{why}; the retrains went on on a thread"
        stop_child(self._proc, self._conn, timeout=0.0)
        self._proc = None
        self._thread = started_pool("retrain")

    def close(self) -> None:
        """Stop the process (asked, then terminated if it does not go within 2 s)."""
        if self._thread is not None:
            self._thread.shutdown(wait=True)
            self._thread = None
        if self._proc is None:
            return
        # a retrain still running when the loop ends is not waited for (its reply could
        # fill the pipe and block the child): terminated at once
        stop_child(self._proc, self._conn, timeout=2.0 if self._pending is None else 0.0)
        self._proc = None

    def __enter__(self) -> RetrainProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def retrain_pool(ctrl: Any, learner: Any, stack: Any) -> tuple[Any, Any]:
    """(the retrain worker or None, the set-point solver p -> theta_d or None) of a closed
    loop's ``scenario.online``, entered into ``stack`` (a contextlib.ExitStack): with
    ``retrain_delay`` one worker thread, or with ``retrain_worker: process`` a
    :class:`RetrainProcess` (a thread where no child process may be made, as in a daemonic
    Dask worker: the same numbers). Sets ``learner.retrain_worker``."""
    from ..io.pool import started_pool

    cfg = getattr(learner, "cfg", None)
    if not getattr(cfg, "retrain_delay", None):
        return None, None
    solver = ctrl.prob.set_point_solver()
    if getattr(cfg, "retrain_worker", None) == "process" and can_fork():
        learner.retrain_worker = "process"
        return stack.enter_context(RetrainProcess(learner, solver)), solver
    learner.retrain_worker = "thread"
    return stack.enter_context(started_pool("retrain")), solver  # (its thread running)


__all__ = ["RetrainProcess", "can_fork", "retrain_pool"]
