"""A forked child process with a pipe to it: the workers of the background refresh
(:mod:`flexjoint.control.worker_process`) and of the online retrains
(:mod:`flexjoint.learning.retrain_process`).

A fork copies the interpreter with everything built so far (the compiled functions, the
learner), so a child needs no set-up and computes with the same code and libraries as its
parent: its numbers are the parent's bit for bit. From a process with threads a fork copies
only the forking thread: fork before the loop's own threads start.
"""

from __future__ import annotations

import multiprocessing as mp
import pickle
import signal
import time
from collections.abc import Iterator
from typing import Any

# [s] a child that has not answered a message by then is taken for hung and terminated (its
# jobs take milliseconds; a retrain that re-optimises the hyperparameters, seconds)
REPLY_TIMEOUT = 60.0


def can_fork() -> bool:
    """A child process may be made here: not in a daemonic process (a Dask worker), and
    only where the platform forks."""
    return not mp.current_process().daemon and "fork" in mp.get_all_start_methods()


def _main(target: Any, *args: Any) -> None:
    """The child's first act: Ctrl-C is the parent's to handle (it stops the child); in a
    run with ``sim.pin_threads``, onto the helpers' CPUs (it was forked on the control
    thread's: :func:`~flexjoint.io.affinity.as_helper`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from .affinity import as_helper

    as_helper()
    target(*args)


def fork_child(target: Any, args: tuple, name: str) -> tuple[Any, Any]:
    """Fork a daemonic child running ``target(*args, conn)`` (with Ctrl-C ignored from its
    first instruction on); returns (the process, this end of the pipe). The child's end is
    closed here."""
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_main, args=(target, *args, child), daemon=True, name=name)
    proc.start()
    child.close()
    return proc, parent


class ChildEnded(ChildProcessError):
    """The child has gone (killed, crashed): not an error of the work it was given."""


def _ended(proc: Any, what: str) -> ChildEnded:
    proc.join(timeout=1.0)  # (reaped: its exit code known)
    return ChildEnded(f"{what} ended (exit code {proc.exitcode})")


def receive(proc: Any, conn: Any, what: str, waited: list | None = None) -> Any:
    """In the parent: the child's next message, waited for while the child lives; a child
    that has died (or dies while waited for) raises ChildEnded (a ChildProcessError) naming
    ``what`` and its exit code, instead of a wait without end; so does one that has not
    answered within REPLY_TIMEOUT seconds (hung: it is terminated). ``waited``: a list that
    gets the seconds spent waiting for the message (its reading and unpickling not; also
    where ChildEnded is raised)."""
    limit = REPLY_TIMEOUT
    t0 = time.perf_counter()
    t_end = time.monotonic() + limit
    try:
        while not conn.poll(0.05):
            if not proc.is_alive():
                if conn.poll():  # (its last message came just before it went)
                    break
                raise _ended(proc, what)
            if time.monotonic() > t_end:
                proc.terminate()
                proc.join(timeout=2.0)  # (reaped: no zombie left)
                raise ChildEnded(f"{what} did not answer within {limit:g} s (terminated)")
    finally:
        if waited is not None:
            waited.append(time.perf_counter() - t0)
    try:
        return conn.recv()
    except (EOFError, OSError) as e:
        raise _ended(proc, what) from e


def send(proc: Any, conn: Any, msg: Any, what: str) -> None:
    """In the parent: ``msg`` to the child (plain pickle: the pipe's own ``send`` pickles
    with multiprocessing's reducers, which took 0.14 ms for a retrain's message against
    0.07 this way); a child that has gone raises ChildEnded."""
    send_packed(proc, conn, pack(msg), what)


def pack(msg: Any) -> bytes:
    """A message as :func:`send` writes it (for :func:`send_packed`, a step later)."""
    return pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)


def send_packed(proc: Any, conn: Any, data: bytes, what: str) -> None:
    """:func:`send` of a message packed already (:func:`pack`)."""
    try:
        conn.send_bytes(data)
    except (BrokenPipeError, EOFError, OSError) as e:
        raise _ended(proc, what) from e


def messages(conn: Any) -> Iterator[Any]:
    """In the child: the messages its parent sends, until told to stop (None) or the parent
    goes (EOF)."""
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        yield msg


def stop_child(proc: Any, conn: Any, timeout: float = 2.0) -> None:
    """Ask the child to stop (None through the pipe), then terminate it if it has not gone
    within ``timeout`` [s]; the pipe is closed."""
    try:
        conn.send(None)
    except OSError:
        pass
    proc.join(timeout=timeout)
    if proc.is_alive():
        proc.terminate()
        proc.join(timeout=2.0)  # (reaped: no zombie left)
    conn.close()


__all__ = [
    "REPLY_TIMEOUT",
    "ChildEnded",
    "can_fork",
    "fork_child",
    "messages",
    "receive",
    "send",
    "stop_child",
]
