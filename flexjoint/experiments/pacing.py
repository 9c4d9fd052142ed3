"""The closed loop's clock and CPUs (:mod:`flexjoint.experiments.simulate`): how a paced
loop waits for each sample instant (``sim.realtime_wait``), the interpreter's switch interval
while a worker thread runs beside it, and the threads pinned apart (``sim.pin_threads``)."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Iterator
from typing import Any

GIL_SWITCH = 5e-5  # [s] the interpreter's thread switch interval while a retrain worker runs


@contextlib.contextmanager
def switch_interval(seconds: float) -> Iterator[None]:
    """The interpreter's thread switch interval set while a worker thread runs: a worker's
    Python holds the GIL for up to that interval (5 ms by default) when the loop wants it
    back, and a control step waited ~1 ms behind a retrain; 50 us bounds that (the retrain
    worker's Python, the refresh thread's glue around its CasADi call). Restored after."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(seconds)
    try:
        yield
    finally:
        sys.setswitchinterval(old)


def wait_until(t: float, spin: bool = False) -> None:
    """Return at wall-clock time t (time.perf_counter), or at once if it has passed: a sleep,
    which frees the GIL for a worker thread (the sleep may overrun by tens of microseconds,
    which moves the sample instant, not the measured work), or with ``spin`` a busy wait
    (``sim.realtime_wait: spin``): the thread keeps its CPU and caches, where a vCPU that
    slept woke with cold ones (the report design's latency p50 0.065-0.071 ms paced by sleep,
    0.049-0.050 by a spin, 0.04-0.05 unpaced). Each turn of the spin is a ``sleep(0)``, which
    returns at once and lets a worker thread take the GIL: a pure Python spin held it
    between switch intervals and slowed a background thread's job 1.4 -> 2.5 ms."""
    if spin:
        while time.perf_counter() < t:
            time.sleep(0)
        return
    left = t - time.perf_counter()
    if left > 0:
        time.sleep(left)


def pinned(enabled: bool) -> Any:
    """``sim.pin_threads``: the control thread and its helpers on separate CPUs for the
    block (:func:`~flexjoint.io.affinity.pinned_threads`, yielding the control thread's
    CPU), or nothing pinned (yielding -1)."""
    if not enabled:
        return contextlib.nullcontext(-1)
    from ..io.affinity import pinned_threads

    return pinned_threads()


__all__ = ["GIL_SWITCH", "switch_interval", "wait_until", "pinned"]
