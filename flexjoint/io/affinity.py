"""The control thread on a CPU of its own during a run (``sim.pin_threads``).

A background refresh hands the worker thread its job at a preparation; on a 2-core VM the
kernel often woke that thread on the control thread's own CPU (it was woken from there), and
the control thread's next step came back 0.3-1 ms late (in three runs of the bench's paced
rows 20-26 of the 1150 gradient steps right after a submission stalled over 0.3 ms, wall
time less CPU time, against 0-4 with the threads pinned apart from their start).
:func:`pinned_threads` pins the calling (control) thread to the CPU it runs on, the threads
and child processes that exist to the other usable CPUs, and, while it is active, each helper
that starts (:func:`as_helper`: a pool's thread, io/pool.py, and a forked child, io/child.py)
as well; it restores every affinity it changed when the block ends. Entered before the
controller is built (experiments/simulate.py): pinned only at the loop's start, the same rows
stalled 12-24 times in 1150 (each row's first job among them: the control thread waited for
the worker's whole job, 1.0-1.4 ms), against 2 pinned from the start, in runs alternated.
One run per machine: two runs pinned at once (a sweep's workers) may share their CPU.

Linux only (``os.sched_setaffinity`` on thread ids); elsewhere, or with one usable CPU,
nothing is pinned and :func:`pinned_threads` yields -1.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator
from pathlib import Path

PROC = Path("/proc")


def _current_cpu() -> int | None:
    """The CPU the calling thread runs on (field 39 of /proc/thread-self/stat), or None."""
    try:
        stat = (PROC / "thread-self" / "stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[-1].split()  # (the name in parentheses may hold spaces)
    try:
        return int(fields[36])  # field 39 counted from 1; the first two are before ")"
    except (IndexError, ValueError):
        return None


def _threads(pid: int | str) -> list[int]:
    """The thread ids of process ``pid`` ("self": this one)."""
    try:
        return [int(t.name) for t in (PROC / str(pid) / "task").iterdir()]
    except OSError:
        return []


def _children() -> list[int]:
    """The pids of this process's children (of any of its threads)."""
    out: list[int] = []
    for tid in _threads("self"):
        try:
            text = (PROC / "self" / "task" / str(tid) / "children").read_text()
        except OSError:
            continue
        out += [int(p) for p in text.split()]
    return out


_helpers: set[int] | None = None  # while a pinning is active: the helpers' CPUs
_placed: dict[int, set[int]] = {}  # the helpers placed meanwhile (thread id: old affinity)


def as_helper() -> None:
    """The calling thread onto the helpers' CPUs where a pinning is active (nothing else):
    called by each helper thread and forked child as it starts."""
    if _helpers is None or not hasattr(os, "sched_setaffinity"):
        return
    tid = threading.get_native_id()
    try:
        old = os.sched_getaffinity(tid)
        os.sched_setaffinity(tid, _helpers)
    except OSError:
        return
    _placed.setdefault(tid, old)


def plan(usable: set[int], current: int | None) -> tuple[int, set[int]] | None:
    """The control thread's CPU and the helpers' CPUs from the ``usable`` set and the CPU
    the control thread is on (None: unknown, the highest usable is taken); None with fewer
    than two usable CPUs."""
    if len(usable) < 2:
        return None
    control = current if current in usable else max(usable)
    return control, usable - {control}


def other_threads() -> list[int]:
    """The thread ids of this process other than the calling thread's, and of its children
    (the helpers of a run: a background worker, a pool's thread, a retrain process)."""
    me = threading.get_native_id()
    out = [t for t in _threads("self") if t != me]
    for child in _children():
        out += _threads(child)
    return out


@contextlib.contextmanager
def pinned_threads() -> Iterator[int]:
    """While the block runs: the calling thread on one CPU, every other thread of this
    process and of its children on the other usable CPUs (module docstring). Yields the
    control thread's CPU, or -1 where nothing was pinned. Restored after, also on an
    exception; a thread or child that ended meanwhile is skipped."""
    if not hasattr(os, "sched_setaffinity"):
        yield -1
        return
    me = threading.get_native_id()
    usable = os.sched_getaffinity(0)
    split = plan(usable, _current_cpu())
    if split is None:
        yield -1
        return
    control, helpers = split
    others = other_threads()
    global _helpers
    saved: dict[int, set[int]] = {}
    try:
        for tid, cpus in [(me, {control})] + [(t, helpers) for t in others]:
            try:
                saved[tid] = os.sched_getaffinity(tid)
                os.sched_setaffinity(tid, cpus)
            except OSError:  # (ended meanwhile, or not ours to move)
                saved.pop(tid, None)
        _placed.clear()
        _helpers = helpers  # (the helpers that start from now on: as_helper)
        yield control
    finally:
        _helpers = None
        live = set(_threads("self"))  # (a helper thread that ended: its id is not ours now)
        restore = {**{t: c for t, c in _placed.items() if t in live}, **saved}
        _placed.clear()
        for tid, cpus in restore.items():
            with contextlib.suppress(OSError):
                os.sched_setaffinity(tid, cpus)


__all__ = ["pinned_threads", "as_helper", "plan", "other_threads"]
