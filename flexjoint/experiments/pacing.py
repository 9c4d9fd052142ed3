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


REACQUIRE = 1e-4  # [s] spin_c: the C wait ends this long before the instant (the GIL back)

_c_spin: dict[str, Any] = {}  # the C wait (fj_spin_for), or why there is none: looked up once


def c_spin() -> tuple[Any, str]:
    """The C kernel's busy wait ``fj_spin_for(seconds)`` (:mod:`flexjoint.control.native`,
    built once per machine) as (function, ""), or (None, why there is none: no compiler, a
    failed build)."""
    if not _c_spin:
        from ..control.native import condense_kernel

        lib, why = condense_kernel()
        _c_spin.update(  # (both at once: a reader sees the pair or nothing)
            fn=None if lib is None else lib.fj_spin_for,
            why="" if lib is not None else why or "no C kernel",
        )
    return _c_spin["fn"], _c_spin["why"]


def resolved_wait(how: str | None) -> tuple[str | None, str]:
    """The wait a paced loop asked for (``sim.realtime_wait``; None: unpaced) as it will run,
    and a note: spin_c becomes spin where there is no C kernel (the note says why: the run's
    provenance keeps it, ``realtime_wait_note``); the others as they are."""
    if how != "spin_c":
        return how, ""
    fn, why = c_spin()
    return ("spin_c", "") if fn is not None else ("spin", f"spin_c unavailable ({why})")


def wait_until(t: float, how: str = "sleep") -> None:
    """Return at wall-clock time t (time.perf_counter), or at once if it has passed. ``how``
    (``sim.realtime_wait``): sleep, which frees the GIL for a worker thread (the sleep may
    overrun by tens of microseconds, which moves the sample instant, not the measured work);
    spin, meant as a busy wait that keeps the thread's CPU and caches (a vCPU that slept woke
    with cold ones: the report design's latency p50 0.065-0.071 ms paced by sleep, 0.04-0.05
    unpaced), each turn a ``sleep(0)``, which lets a worker thread take the GIL (a pure
    Python spin held it between switch intervals and slowed a background thread's job 1.4 ->
    2.5 ms) but is a ``clock_nanosleep`` that sleeps for the timer slack (72-154 us on the
    VM of stop 28: the spin is a train of short sleeps); or spin_c (stop 28), the busy wait
    in C (``fj_spin_for``, :func:`c_spin`) with the GIL released all through and no system
    call, then the last :data:`REACQUIRE` in Python, so that the loop holds the GIL at the
    instant: latency p50 0.008-0.069 ms lower than spin in the 12 paced rows of the bench
    (docs/realtime.md, *The wait in C*). Without the C kernel spin_c spins as spin
    (:func:`resolved_wait` says so before the loop)."""
    if how == "spin_c":
        fn = _c_spin.get("fn") or c_spin()[0]
        if fn is not None:
            left = t - REACQUIRE - time.perf_counter()
            if left > 0:
                fn(left)
            while time.perf_counter() < t:
                pass
            return
        how = "spin"
    if how == "spin":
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


__all__ = [
    "GIL_SWITCH",
    "REACQUIRE",
    "switch_interval",
    "c_spin",
    "resolved_wait",
    "wait_until",
    "pinned",
]
