"""The control thread at a real-time priority while the loop runs (``sim.realtime_priority``).

Under Linux's normal policy (``SCHED_OTHER``) the kernel shares a CPU fairly between the
threads that want it: a kernel thread or another process that wakes on the control thread's
CPU while the other CPUs are busy (a worker thread, a retrain process, another program) takes
that CPU for its slice, and the step in it misses its period however fast its work. On the
2-core VM of stop 41 a loop that only reads the clocks, beside a busy process on the other
CPU, was preempted 2.5-3.6 times a second for up to 4-6 ms (the kernel's memory monitor
``kdamond.0`` takes bursts of 1.6-4 ms twice a second; `scripts/machine_probe.py --load`).
At ``SCHED_FIFO`` no normal thread runs on the control thread's CPU while the thread wants it:
the same loop met 0.13-0.2 gaps a second, none longer than 1.9 ms (the host's, which no
guest policy reaches). A real-time controller runs so (ros2_control's controller manager,
``realtime_tools``: SCHED_FIFO at a priority of 50-90).

:func:`fifo` sets the *calling* thread (Linux's ``sched_setscheduler(0)``: a thread, not the
process) to ``SCHED_FIFO`` at the given priority for the block and restores its policy after;
with ``SCHED_RESET_ON_FORK``, so that a thread or process started meanwhile starts at the
normal policy. :func:`helpers_fifo` raises the helpers that exist when the loop starts (the
process's other threads and its children: a background worker, a retrain process) to one
below it for the block: a helper thread shares the GIL with the control thread, and one
descheduled while it holds it (a normal task woke on its CPU) held the control thread up for
as long (N = 100's re-solved row alone, 20 alternated runs: steps over 1 ms in 8 runs at the
normal policy, in 1 with both raised; the control thread alone raised did not help: 3 of 30).
:func:`resolved_priority` says before a run whether it can be set (root, ``CAP_SYS_NICE`` or
an ``RLIMIT_RTPRIO`` of at least the priority; Linux only) and notes the kernel's real-time
throttling: where ``sched_rt_runtime_us`` is less than its period (950 ms of 1 s on most
distributions), a real-time thread busy for longer than that in a second (an unpaced loop, a
spinning wait) may be stopped for the rest of it, a 50 ms gap (since Linux 6.12 the fair
server does so only where normal tasks wait for that CPU); and one usable CPU, on which such
a loop keeps every other task waiting while it runs.

Side effects worth knowing: at SCHED_FIFO the kernel applies no timer slack, so
``sim.realtime_wait: spin``'s ``time.sleep(0)`` returns at once (0.5 us against 77 us at
the normal policy on this VM): a hot spin that retakes the GIL each turn (``spin_c``, the
recommended wait, is unchanged); the threads the control thread starts during the steps get
the normal policy and nice 0 (reset on fork), whatever the process's nice value. One such loop
a machine: loops in parallel at SCHED_FIFO (``reproduce --jobs N``) may keep their helpers
and the parent off every CPU.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

RT_RUNTIME = Path("/proc/sys/kernel/sched_rt_runtime_us")
RT_PERIOD = Path("/proc/sys/kernel/sched_rt_period_us")
_RESET = int(getattr(os, "SCHED_RESET_ON_FORK", 0))  # (0 where the platform has none)


def _policy() -> int | None:
    """SCHED_FIFO with SCHED_RESET_ON_FORK, or None where this platform has no such call."""
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return None
    return int(os.SCHED_FIFO) | _RESET


def _set(policy: int, priority: int) -> None:
    os.sched_setscheduler(0, policy, os.sched_param(priority))


def _restore(policy: int, param: Any, tid: int = 0) -> None:
    """The calling thread back to ``policy`` / ``param``. An unprivileged thread (one allowed
    SCHED_FIFO by an rtprio limit) may not clear SCHED_RESET_ON_FORK once set (EPERM): then
    the old policy with that bit, which for the normal policy changes nothing but the
    children's nice value (theirs reset to 0). A failure then is raised, not hidden: a
    thread left at SCHED_FIFO would run every later loop of the process so."""
    try:
        os.sched_setscheduler(tid, policy, param)
    except PermissionError:
        os.sched_setscheduler(tid, policy | _RESET, param)


@contextlib.contextmanager
def fifo(priority: int | None) -> Iterator[bool]:
    """While the block runs: the calling thread at SCHED_FIFO with ``priority`` (1-99; None:
    nothing changed). Yields whether it was set (False also where the call is refused: check
    with :func:`resolved_priority` first); its policy and priority restored after, also on
    an exception (:func:`_restore`)."""
    policy = _policy()
    if priority is None or policy is None:
        yield False
        return
    old, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        _set(policy, int(priority))
        applied = True
    except OSError:
        applied = False
    if not applied:  # (yielded outside the handler: the block's errors not chained to it)
        yield False
        return
    try:
        yield True
    finally:
        _restore(old, old_param)


def helper_priority(priority: int) -> int:
    """The helpers' SCHED_FIFO priority under a control thread at ``priority``: one below
    it (at least 1)."""
    return max(1, int(priority) - 1)


@contextlib.contextmanager
def helpers_fifo(priority: int | None) -> Iterator[int]:
    """While the block runs: every other thread of this process and of its children (the
    helpers started before the loop: a background worker, its pool's threads, a retrain
    thread or process) that runs at the normal policy (SCHED_OTHER or SCHED_BATCH: one
    already at a real-time policy is left as it is) at SCHED_FIFO with
    :func:`helper_priority` (reset on fork), one below the control thread's ``priority``
    (None, or a priority of 1, which leaves no room below it: nothing changed). Yields how
    many were set. After, each that still runs at that FIFO priority is restored (one that
    ended, or that another hand changed meanwhile, is left alone); every one is tried, and
    a refused restore is raised after the others. Why (stop 41): a helper thread shares the
    GIL with the control thread, and one descheduled while it holds it (another task woke on
    its CPU) holds up the control thread for as long: priority inversion through the lock;
    raised above the normal tasks, below the control thread, it keeps its CPU (the priority
    ceiling's remedy). Helpers at one priority are not time-sliced against each other (a
    retrain process and a worker process on one CPU run one after the other)."""
    policy = _policy()
    if priority is None or policy is None or int(priority) <= 1:
        yield 0
        return
    from .affinity import other_threads

    tids = other_threads()
    normal = {os.SCHED_OTHER, getattr(os, "SCHED_BATCH", os.SCHED_OTHER)}
    raised = (os.SCHED_FIFO, helper_priority(priority))
    saved: dict[int, tuple[int, Any]] = {}
    try:
        for tid in tids:
            try:
                old = os.sched_getscheduler(tid), os.sched_getparam(tid)
                if old[0] & ~_RESET not in normal:
                    continue  # (a real-time thread of its own: not ours to move)
                saved[tid] = old
                os.sched_setscheduler(tid, policy, os.sched_param(raised[1]))
            except OSError:  # (ended meanwhile, or not ours to raise)
                saved.pop(tid, None)
        yield len(saved)
    finally:
        failed: list[OSError] = []
        for tid, (pol, par) in saved.items():
            try:
                if thread_policy(tid) == raised:  # (still as this block set it)
                    _restore(pol, par, tid)
            except ProcessLookupError:  # (a helper that ended: gone)
                continue
            except OSError as e:
                failed.append(e)
        if failed:
            raise failed[0]


def throttle_note(runtime: Path = RT_RUNTIME, period: Path = RT_PERIOD) -> str:
    """A note where the kernel's real-time throttling is on (``sched_rt_runtime_us`` >= 0 and
    less than ``sched_rt_period_us``), else ""; "" also where the files cannot be read."""
    try:
        rt = int(runtime.read_text().split()[0])
        per = int(period.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return ""
    if rt < 0 or rt >= per:
        return ""
    return (
        f"the kernel's real-time throttling is on (sched_rt_runtime_us {rt} of {per}): a "
        f"SCHED_FIFO thread busy for more than {rt / per:.0%} of a period (an unpaced loop, "
        f"a spinning wait) may be stopped for the rest of it where normal tasks wait for its "
        f"CPU"
    )


def _one_cpu_note() -> str:
    """A note where this process has one usable CPU: a loop at SCHED_FIFO that spins or runs
    unpaced then keeps every normal task of the machine (its own helpers too) waiting while
    it runs, bar what the throttling lets through."""
    if hasattr(os, "sched_getaffinity") and len(os.sched_getaffinity(0)) == 1:
        return (
            "one usable CPU: a SCHED_FIFO loop that spins or runs unpaced keeps every normal "
            "task, its helpers too, off the machine while it runs"
        )
    return ""


def resolved_priority(priority: int | None) -> tuple[int | None, str]:
    """The priority a run asked for (``sim.realtime_priority``; None: none) as it will run,
    and a note: None with the reason where SCHED_FIFO cannot be set here (tried on the
    calling thread and restored at once), else the priority with the throttling's note, if
    any (:func:`throttle_note`)."""
    if priority is None:
        return None, ""
    policy = _policy()
    if policy is None:
        return (
            None,
            "SCHED_FIFO unavailable on this platform (Linux only): ran at the normal policy",
        )
    old, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        _set(policy, int(priority))
    except PermissionError:
        return None, (
            "SCHED_FIFO not permitted (it needs root, CAP_SYS_NICE or an rtprio limit of at "
            f"least {priority}: ulimit -r): ran at the normal policy"
        )
    except OSError as e:
        return None, f"SCHED_FIFO refused ({e.strerror or e}): ran at the normal policy"
    _restore(old, old_param)
    return int(priority), "; ".join(n for n in (throttle_note(), _one_cpu_note()) if n)


def thread_policy(tid: int = 0) -> tuple[int, int]:
    """A thread's scheduling policy (its SCHED_RESET_ON_FORK bit cleared) and priority (0:
    the calling thread)."""
    return int(os.sched_getscheduler(tid)) & ~_RESET, int(os.sched_getparam(tid).sched_priority)


__all__ = [
    "fifo",
    "helpers_fifo",
    "helper_priority",
    "resolved_priority",
    "throttle_note",
    "thread_policy",
]
