"""The control thread on a CPU of its own while a loop runs (``sim.pin_threads``).

A background refresh hands the worker thread its job at a preparation; on a 2-core VM the
kernel often wakes that thread on the control thread's own CPU (it was woken from there)
and lets it run first, so the control thread's next call came back 0.3-1 ms late though it
needed the GIL for microseconds: in three runs of the bench's paced rows 20-26 of the 1150
gradient steps that followed a submission stalled over 0.3 ms (wall time less CPU time),
against 0-4 with the threads pinned apart. :func:`pinned_threads` pins the calling (control)
thread to the CPU it runs on and every other thread of this process, and of its child
processes (a background worker, a retrain process), to the other usable CPUs; it restores
every affinity it changed when the loop ends. One loop per machine: two loops pinned at
once (a sweep's workers) may share their CPU.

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


def plan(usable: set[int], current: int | None) -> tuple[int, set[int]] | None:
    """The control thread's CPU and the helpers' CPUs from the ``usable`` set and the CPU
    the control thread is on (None: unknown, the highest usable is taken); None with fewer
    than two usable CPUs."""
    if len(usable) < 2:
        return None
    control = current if current in usable else max(usable)
    return control, usable - {control}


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
    others = [t for t in _threads("self") if t != me]
    for child in _children():
        others += _threads(child)
    saved: dict[int, set[int]] = {}
    try:
        for tid, cpus in [(me, {control})] + [(t, helpers) for t in others]:
            try:
                saved[tid] = os.sched_getaffinity(tid)
                os.sched_setaffinity(tid, cpus)
            except OSError:  # (ended meanwhile, or not ours to move)
                saved.pop(tid, None)
        yield control
    finally:
        for tid, cpus in saved.items():
            with contextlib.suppress(OSError):
                os.sched_setaffinity(tid, cpus)


__all__ = ["pinned_threads", "plan"]
