"""The machine itself, measured apart from any controller (issue 13): its own gaps, by a loop
that only reads the clocks (:func:`clock_gaps`, :func:`machine_stalls`: how often and for
how long the machine takes the CPU from a thread, and whose the gap was), and its speed
(:func:`machine_speed`: a fixed piece of work timed; on a VM the speed changes by spells,
the host's other load on the same core). ``flexjoint bench`` runs both around its rows
(:mod:`flexjoint.experiments.deadlines` reads them), ``scripts/machine_probe.py`` for as
long as asked. The machine's other tasks: :mod:`flexjoint.experiments.machine_tasks`.
"""

from __future__ import annotations

import time

import numpy as np

from .step_log import THREAD_USAGE, thread_switches

HICCUP = 2e-4  # [s] a clock loop's gap counted as the machine's (its loop turns take < 1 us)
_SPEED_A = np.random.default_rng(0).standard_normal((60, 60))  # a condensed QP's size (nU)
_SPEED_OUT = np.empty((60, 60))


def clock_gaps(seconds: float = 1.0, hiccup: float = HICCUP) -> tuple[list, float]:
    """A loop that only reads the wall and the thread's CPU clock for ``seconds``: its gaps
    over ``hiccup`` [s] as (time since the start, gap, CPU time advanced [s], voluntary,
    involuntary context switches), and the largest gap [s]. The switches (Linux; 0
    elsewhere) are the thread's since the last gap over a quarter of ``hiccup`` (read after
    each such gap, so that a short one's switch is not counted in the next; one in a gap
    shorter than that goes with the next gap read): an involuntary one, the kernel gave the
    CPU to another thread or process; none in a gap off the CPU, the machine's host took the
    vCPU (the guest's kernel does not see it)."""
    wall, cpu = time.perf_counter, time.thread_time
    switches = thread_switches if THREAD_USAGE is not None else _no_switches
    t0 = last = wall()
    c_last = cpu()
    v_last, i_last = switches()
    out, worst = [], 0.0
    while last - t0 < seconds:
        now, c_now = wall(), cpu()
        gap = now - last
        if gap > 0.25 * hiccup:
            v, i = switches()
            if gap > hiccup:
                out.append((now - t0, gap, c_now - c_last, v - v_last, i - i_last))
            v_last, i_last = v, i  # (the read's own 0.5 us falls in the next turn)
        worst = max(worst, gap)
        last, c_last = now, c_now
    return out, worst


def _no_switches() -> tuple[int, int]:
    return 0, 0


def preempted(gap: tuple) -> bool:
    """A :func:`clock_gaps` gap with an involuntary context switch of the thread: the kernel
    gave its CPU to another thread or process (one of this machine's, which a quieter
    machine, pinned threads or an isolated CPU would not have), not the host."""
    return len(gap) > 4 and gap[4] > 0


def charged(gap: tuple) -> bool:
    """A :func:`clock_gaps` gap (t, gap, CPU time, ...) that advanced the thread's CPU time by at
    least half its length: time the machine took that the thread's CPU clock counts as its
    own."""
    return gap[2] >= 0.5 * gap[1]


def machine_stalls(seconds: float = 1.0, dt: float = 1e-3, hiccup: float = HICCUP) -> dict:
    """The machine's own gaps (:func:`clock_gaps`). A stall: a gap over the period ``dt`` [s]
    with the thread descheduled (its CPU time advanced by under half the gap); no controller
    on this machine keeps every deadline of a run that meets one. ``gaps``: every gap over
    ``hiccup`` [s], of which ``gaps_charged`` advanced the thread's CPU time by at least half
    the gap: time the machine took (the host, an interrupt) that the thread's CPU clock
    cannot tell from its own work, so that a step meeting one looks like work over Ts to the
    work check; ``gaps_preempted`` (Linux only): with an involuntary context switch
    (:func:`preempted`: the kernel ran another thread or process there). Returns {stalls,
    max_gap_ms, seconds, gaps, gaps_charged, gaps_preempted, gap_ms (the ``hiccup``
    threshold in ms)}."""
    gaps, worst = clock_gaps(seconds, hiccup)
    n_charged = sum(map(charged, gaps))
    stalls = sum(1 for g in gaps if g[1] > dt and not charged(g))
    return {"stalls": stalls, "max_gap_ms": worst * 1e3, "seconds": seconds, "gaps": len(gaps),
            "gaps_charged": n_charged, "gap_ms": hiccup * 1e3,
            **({"gaps_preempted": sum(map(preempted, gaps))}
               if THREAD_USAGE is not None else {})}  # fmt: skip


def machine_speed(tries: int = 3) -> float:
    """The machine's speed now: the time [ms] of a fixed piece of work like a control step's
    (200 products of 60 x 60 matrices, a condensed QP's size, then 20,000 turns of a Python
    loop, the glue), the least of ``tries`` back to back (a gap inside one try does not
    count). A few ms; the same work on the same machine, so two times differ by the
    machine's state: on the 2-core VM of stop 30, 3.2-3.4 ms in a fast spell, 5-7 ms in a
    slow one (most of the time)."""
    best = float("inf")
    for _ in range(max(1, int(tries))):
        t0 = time.perf_counter()
        for _ in range(200):
            np.matmul(_SPEED_A, _SPEED_A, out=_SPEED_OUT)
        acc = 0
        for i in range(20000):
            acc += i
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


__all__ = ["HICCUP", "clock_gaps", "preempted", "charged", "machine_stalls", "machine_speed"]
