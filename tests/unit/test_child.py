"""The forked child of the worker processes (flexjoint.io.child)."""

from __future__ import annotations

import signal
import time

from flexjoint.io.child import can_fork, fork_child, messages, stop_child


def _echo(scale, conn):  # the child: each message times scale, back
    for msg in messages(conn):
        conn.send(msg * scale)


def _deaf(conn):  # a child that never reads its pipe
    time.sleep(60)


def test_a_child_answers_and_stops_when_asked():
    assert can_fork()
    proc, conn = fork_child(_echo, (3,), "echo")
    conn.send(7)
    assert conn.recv() == 21
    stop_child(proc, conn)
    assert not proc.is_alive() and proc.exitcode == 0


def test_a_child_that_does_not_listen_is_terminated():
    proc, conn = fork_child(_deaf, (), "deaf")
    stop_child(proc, conn, timeout=0.2)
    assert not proc.is_alive() and proc.exitcode == -signal.SIGTERM  # terminated


def test_a_child_that_does_not_answer_is_taken_for_hung(monkeypatch):
    """receive() waits REPLY_TIMEOUT seconds for an answer, then terminates the child and
    raises ChildEnded naming it: a hung worker is a recorded failure, not a wait without end."""
    import pytest

    from flexjoint.io import child

    monkeypatch.setattr(child, "REPLY_TIMEOUT", 0.3)
    proc, conn = fork_child(_deaf, (), "deaf")
    t0 = time.perf_counter()
    with pytest.raises(child.ChildEnded, match="the deaf child did not answer within 0.3 s"):
        child.receive(proc, conn, "the deaf child")
    assert 0.3 <= time.perf_counter() - t0 < 3.0
    assert not proc.is_alive() and proc.exitcode == -signal.SIGTERM
    conn.close()
