"""The progress bar of a long run on the terminal (``flexjoint simulate``): rich, refreshed
at most ten times a second, without a refresh thread. Moved out of the CLI at stop 39."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager


@contextmanager
def step_progress(label: str, quiet: bool) -> Iterator[Callable[[int, int], None]]:
    """A rich progress bar of a run's steps (done / total, elapsed, remaining), hidden with
    ``quiet``; yields the callback ``update(k, total)`` (a closed loop's ``progress``)."""
    from rich.progress import (
        BarColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} steps"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        disable=quiet,
        transient=True,
        auto_refresh=False,  # no refresh thread: a worker process forked mid-run (fork copies
    ) as prog:  # only the forking thread) must not inherit a lock that thread holds
        task = prog.add_task(label, total=1)
        last = [0.0]

        def update(k: int, total: int) -> None:
            prog.update(task, completed=k, total=total)
            now = time.monotonic()
            if now - last[0] >= 0.1 or k == total:  # (at most ten refreshes a second)
                last[0] = now
                prog.refresh()

        yield update


__all__ = ["step_progress"]
