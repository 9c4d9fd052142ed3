"""The machine's own gaps, measured by a loop that only reads the clocks (issue 13).

Usage: python scripts/machine_probe.py [--seconds 60] [--gap-ms 0.2] [--period-ms 1]
                                       [--speed-seconds 20] [--load] [--fifo 50]

A thread that reads the wall clock and its own CPU clock in a loop (each turn < 1 us) sees a
gap wherever the machine took the CPU from it: the host, an interrupt, another thread. Each
gap over ``--gap-ms`` is counted, in bins of its length, as *charged* (the thread's CPU time
advanced by at least half the gap: the thread's CPU clock cannot tell it from work) or *off
the CPU*. A controller whose worst period holds w ms of work misses its deadline where a gap
over (period - w) lands in that period. Each gap's context switches of the thread (Linux)
say whose it was: *preempted* (an involuntary switch: this machine's kernel ran another
thread or process there, which pinned threads or an isolated CPU would keep away) or not
(the host took the vCPU, or an interrupt). Then the machine's other tasks that ran meanwhile,
the busiest first, with their CPU time (``/proc/*/task/*/schedstat``): what may take a
controller's CPU. ``flexjoint bench`` runs the same loop for 1 s
before and after its rows (``machine_stalls``). Prints the counts, the rate per second and
the largest gaps; the baseline is the loop itself (a gap-free machine shows none).

``--load`` keeps every other usable CPU busy meanwhile (a spinning process each, at the normal
policy): as a worker thread or a retrain process beside a controller does, so that a task
that wakes must take a CPU from someone, the clock loop's too. ``--fifo P`` runs the clock
loop's thread at SCHED_FIFO with priority P (``sim.realtime_priority``,
:mod:`flexjoint.io.priority`; where refused it says why and runs at the normal policy):
against a plain run with ``--load`` it shows what the priority keeps away (stop 41 on the
2-core VM: 2.5-3.6 gaps a second, up to 4-6 ms, plain; 0.13-0.2, up to 1.9 ms, at FIFO 50).

Then, for ``--speed-seconds`` (0: not), the machine's speed: a fixed piece of work
(``machine_speed``: matrix products of a condensed QP's size and a Python loop) timed back
to back, the CPU kept busy as by a control loop. On a VM the same work can take twice as
long in a slow spell (the host's other load on the same core): the share of the samples
over 1.5x the fastest says how much of the time the machine runs slow (``flexjoint bench``
times the same work before and after each row and names the rows that ran in a slow
spell).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from contextlib import ExitStack

import numpy as np

from flexjoint.experiments.machine_gaps import charged, clock_gaps, machine_speed, preempted
from flexjoint.experiments.machine_tasks import busiest_others, others_text, task_times
from flexjoint.experiments.step_log import THREAD_USAGE
from flexjoint.experiments.targets import SLOW_SPELL
from flexjoint.io.priority import fifo, resolved_priority, throttle_note

BINS_MS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0, 2.0, 5.0, float("inf"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="how long the loop runs [s]")
    ap.add_argument("--gap-ms", type=float, default=0.2, help="the smallest gap counted [ms]")
    ap.add_argument("--period-ms", type=float, default=1.0, help="the control period [ms]")
    ap.add_argument(
        "--speed-seconds", type=float, default=20.0, help="how long the speed is sampled [s]"
    )
    ap.add_argument(
        "--load", action="store_true", help="keep every other usable CPU busy meanwhile"
    )
    ap.add_argument(
        "--fifo", type=int, default=None, metavar="P", help="the loop at SCHED_FIFO, priority P"
    )
    a = ap.parse_args()
    if a.seconds <= 0 or a.gap_ms <= 0 or a.period_ms <= 0 or a.speed_seconds < 0:
        ap.error("--seconds, --gap-ms and --period-ms must be positive, --speed-seconds >= 0")
    if a.fifo is not None and not 1 <= a.fifo <= 99:
        ap.error("--fifo: a priority of 1-99")
    one_cpu = hasattr(os, "sched_getaffinity") and len(os.sched_getaffinity(0)) == 1
    if a.fifo is not None and one_cpu and not throttle_note():
        ap.error("--fifo with one usable CPU and no real-time throttling would keep every other "
                 "task of the machine waiting for --seconds: not run")  # fmt: skip
    prio, note = resolved_priority(a.fifo)
    if a.fifo is not None:
        print(f"the clock loop at SCHED_FIFO {prio}" if prio else "the clock loop at the "
              "normal policy", f"({note})" if note else "")  # fmt: skip
    with ExitStack() as stack:
        if a.load:
            n = max(1, len(os.sched_getaffinity(0)) - 1) if hasattr(os, "sched_getaffinity") else 1
            print(f"{n} spinning process(es) beside the loop (--load)")
            for _ in range(n):
                p = subprocess.Popen([sys.executable, "-c", "while True: pass"])
                stack.callback(p.wait)
                stack.callback(p.kill)
            time.sleep(0.2)  # (started and spinning)
        tasks0 = task_times()
        with fifo(prio):
            gaps, worst = clock_gaps(a.seconds, a.gap_ms * 1e-3)
        others = busiest_others(tasks0, task_times())
    n_charged = sum(map(charged, gaps))
    switches = THREAD_USAGE is not None  # (the thread's context switches: Linux)
    n_preempted = sum(map(preempted, gaps))
    print(
        f"{a.seconds:g} s of a clock loop: {len(gaps)} gaps over {a.gap_ms:g} ms "
        f"({len(gaps) / a.seconds:.2f} per second), {n_charged} of them charged as CPU "
        "time"
        + (
            f", {n_preempted} preempted (an involuntary context switch: this machine's kernel "
            "ran another thread or process; the others without one: the host took the vCPU, "
            "or an interrupt)"
            if switches
            else ""
        )
        + f"; largest {worst * 1e3:.2f} ms"
    )
    if switches and n_preempted and a.fifo is None:
        print(
            "  (a preempted gap is the machine's other work on this CPU: --fifo 50 shows what "
            "SCHED_FIFO keeps away, sim.realtime_priority for a controller)"
        )
    edges = [b for b in BINS_MS if b >= a.gap_ms]
    if edges[0] > a.gap_ms:
        edges.insert(0, a.gap_ms)
    for lo, hi in zip(edges, edges[1:]):
        sel = [g for g in gaps if lo < g[1] * 1e3 <= hi]
        on, pre = sum(map(charged, sel)), sum(map(preempted, sel))
        print(
            f"  {lo:g}-{hi:g} ms: {len(sel)} ({on} charged, {len(sel) - on} off the CPU"
            + (f"; {pre} preempted)" if switches else ")")
        )
    for w in (0.25, 0.5, 0.75):
        over = sum(1 for g in gaps if g[1] * 1e3 > a.period_ms * (1 - w))
        print(
            f"  a loop with {w * a.period_ms:g} ms of work in a period would meet a gap over the "
            f"rest of it {over / a.seconds:.3f} times a second (if every period held that work)"
        )
    largest = sorted(g[1] * 1e3 for g in gaps)[-5:]
    print(f"  largest: {', '.join(f'{x:.2f}' for x in largest) + ' ms' if largest else 'none'}")
    if tasks0:  # (Linux)
        print(
            "  the machine's other tasks meanwhile (the busiest: what may take a controller's "
            f"CPU): {others_text(others, a.seconds)}"
        )
    if a.speed_seconds > 0:
        speed(a.speed_seconds)


def speed(seconds: float) -> None:
    """The machine's speed over ``seconds``: machine_speed (one try each) back to back, as a
    control loop keeps the CPU busy; its spread, the share of slow samples and, a character
    per 0.1 s (its samples' median), the sequence (f: fast, s: slow)."""
    t0 = time.perf_counter()
    at, ms = [], []
    while (now := time.perf_counter()) - t0 < seconds:
        at.append(now - t0)
        ms.append(machine_speed(1))
    x, t = np.array(ms), np.array(at)
    fastest = x.min()
    slow = x > SLOW_SPELL * fastest
    print(
        f"{seconds:g} s of the machine's speed ({x.size} back-to-back samples of a fixed piece "
        f"of work): fastest {fastest:.2f} ms, median {np.median(x):.2f}, p90 "
        f"{np.percentile(x, 90):.2f}, slowest {x.max():.2f} ms; {slow.mean():.0%} of the "
        f"samples over {SLOW_SPELL:g}x the fastest (a slow spell); each 0.1 s (f fast, s slow):"
    )
    bins = np.floor(t / 0.1).astype(int)
    line = "".join(
        "s" if np.median(x[bins == b]) > SLOW_SPELL * fastest else "f" for b in np.unique(bins)
    )
    for i in range(0, len(line), 100):
        print("  " + line[i : i + 100])


if __name__ == "__main__":
    main()
