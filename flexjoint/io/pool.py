"""A thread pool started before the clock (the workers of the background refresh, the refresh
thread and the online retrains)."""

from __future__ import annotations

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


__all__ = ["started_pool"]
