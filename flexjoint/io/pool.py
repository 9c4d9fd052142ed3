"""A thread pool started before the clock (the workers of the background refresh, the refresh
thread and the online retrains)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor


def started_pool(prefix: str) -> ThreadPoolExecutor:
    """A one-thread pool whose thread is running already: the first ``submit`` of a fresh
    pool starts its thread and waits for it to run, which cost the control step that did
    it ~0.7-0.9 ms (the first job's preparation 1.1-1.3 ms against 0.4-0.5); call this before
    the clock starts."""
    from .affinity import as_helper

    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=prefix)
    pool.submit(as_helper).result()  # (onto the helpers' CPUs in a pinned run)
    return pool


def started_thread(name: str, target: Callable[[], None]) -> threading.Thread:
    """A daemon thread running ``target`` (a helper's loop that waits for its work), running
    already when this returns, as :func:`started_pool`'s (call it before the clock), on the
    helpers' CPUs in a pinned run. A daemon: where its owner is never closed, a loop waiting
    for work does not hold up the interpreter's exit (a pool's thread running such a loop
    does: the pool joins its threads at exit)."""
    from .affinity import as_helper

    running = threading.Event()

    def run() -> None:
        as_helper()
        running.set()
        target()

    thread = threading.Thread(target=run, name=name, daemon=True)
    thread.start()
    running.wait()
    return thread


__all__ = ["started_pool", "started_thread"]
