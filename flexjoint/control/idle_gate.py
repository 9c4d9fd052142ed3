"""The control thread's idle windows, for a worker that runs only in them
(``mpc.background_worker: idle``, :class:`~flexjoint.control.background.BackgroundRefresh`).

A background job on a worker thread shares Python's GIL with the control thread: each time the
control thread comes back from a call that let the GIL go (CasADi, DAQP) while the worker runs
Python or numpy, it waits for it (up to a switch interval each time). Stop 36 measured it on
the zero-order GP 100 near-limit worker row (1000 steps, `/proc/thread-self/schedstat` around
each step): in the periods after each job's submission the control thread was switched out
2-7 times a step and off its CPU 0.2-0.5 ms in the worst of them, blocked, not preempted (no
time on a run queue): the steps over Ts of that row. In a paced loop (``sim.realtime``) the
control thread waits for its next sample instant after each step, a window of 0.5-0.7 ms of
the 1 ms period in which it needs no lock. An :class:`IdleGate` tells a worker about these
windows: the loop :meth:`~IdleGate.open` s it (with the window's end, the sample instant)
before it waits and :meth:`~IdleGate.close` s it after, and the worker starts a piece of its
job where the piece's estimated time fits in what is left of a window
(:meth:`~IdleGate.wait_room`), else at the start of the next window, fit or not: a piece
waits for one window at most (stop 36: a first rule, "where it would fit a whole window,
wait for room", held pieces until the take-up forced them, since a worker finds less room
left than the window had). A take-up (or a drain) that needs the job now opens the gate for
good while it waits (:meth:`~IdleGate.forced`). Before the loop starts and after it ends the
gate is open without an end (:meth:`~IdleGate.release`): the standby's jobs are not held.

The jobs reach the worker through the gate too (:meth:`~IdleGate.post`,
:meth:`~IdleGate.next_job`, stop 38): a job posted while the control thread works wakes
nobody; the worker, waiting in :meth:`~IdleGate.next_job`, takes it when the next window
opens. Handed to a thread pool instead (until stop 38), each submission woke the worker at
once, in the take-up's preparation: ``submit`` 0.044 ms p50 of that preparation on the
near-limit GP 100 idle row, the worker's first Python taking the GIL meanwhile.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections import deque
from collections.abc import Iterator
from typing import Any


class IdleGate:
    """The control thread's idle windows (module docstring). The loop's thread calls
    :meth:`open`, :meth:`close`, :meth:`release` and :meth:`forced`; the worker
    :meth:`wait_room`."""

    # [s] kept free at a window's end beyond a piece's estimate: the worker's own Python
    # between pieces, and the time it takes to see the window open
    MARGIN = 80e-6
    SAFETY = 1.25  # the estimate's factor: an estimate is a decaying maximum of past times
    POLL = 0.005  # [s] the longest a waiting worker sleeps without a look (a lost wake-up)

    def __init__(self) -> None:
        self._cv = threading.Condition(threading.Lock())
        self._open = True  # (open without an end: before the loop and after it)
        self._end = math.inf  # [s] time.perf_counter: the open window's end
        self._window = 0  # windows opened so far
        self._forced = 0  # nested forced() contexts
        self.waited = 0.0  # [s] the worker's time waiting for room (its job's wall time)
        self.late = 0  # pieces started at once, their job behind its windows (wait_room)
        self._jobs: deque[Any] = deque()  # posted jobs, in order (post, next_job)

    def post(self, job: Any) -> None:
        """Queue ``job`` for the worker's :meth:`next_job` (in order). Where the gate is
        closed (the control thread works) nobody is woken: the worker takes it when the next
        window opens; open (released, a window) or forced, it is woken now."""
        with self._cv:
            self._jobs.append(job)
            if self._open or self._forced:
                self._cv.notify_all()

    def next_job(self) -> Any:
        """In the worker: the next posted job, returned once the gate is open (a window,
        released) or forced; waits for one."""
        with self._cv:
            while not (self._jobs and (self._open or self._forced)):
                self._cv.wait(self.POLL)
            return self._jobs.popleft()

    def open(self, end: float) -> None:
        """The control thread is idle from now until ``end`` [s] (time.perf_counter)."""
        with self._cv:
            self._open, self._end = True, end
            self._window += 1
            self._cv.notify_all()

    def close(self) -> None:
        """The control thread is busy again (its next step starts)."""
        with self._cv:
            self._open = False

    def release(self) -> None:
        """Open without an end (the loop has ended, or not started): nothing is held."""
        with self._cv:
            self._open, self._end = True, math.inf
            self._cv.notify_all()

    @contextlib.contextmanager
    def forced(self) -> Iterator[None]:
        """While inside: the worker runs its pieces whatever the windows (the control thread
        waits for the job: a take-up, a drain)."""
        with self._cv:
            self._forced += 1
            self._cv.notify_all()
        try:
            yield
        finally:
            with self._cv:
                self._forced -= 1

    def fits(self, estimate: float, now: float, end: float) -> bool:
        """A piece of ``estimate`` [s] started at ``now`` ends in time for ``end``."""
        return now + self.SAFETY * estimate + self.MARGIN <= end

    @property
    def window(self) -> int:
        """The windows opened so far (the one open now included)."""
        return self._window

    def wait_room(self, estimate: float, left: int = 1, last: int | None = None) -> None:
        """In the worker, before a piece estimated to take ``estimate`` [s]: return once it
        may start: in a window with room left for it, else at the start of the next window
        (the first look at a window that opened while it waited), or at once while forced
        (or released). ``left``: the job's pieces left, this one included, and ``last``: the
        last window before the job's take-up (None: no such limit); where more pieces are
        left than windows up to it (this one included), in the open window whatever the
        room (``late`` counts these): one piece a window is all the rule above promises, and
        a job not done at its take-up is waited for there (a step over Ts for sure, where a
        piece past its window's end may cost the control thread only a wait for the GIL)."""
        t0 = time.perf_counter()
        with self._cv:
            seen = self._window  # (the window open now, if any, is not one's start)
            while True:
                if self._forced:
                    break
                if self._open:
                    if last is not None and left > last - self._window + 1:
                        self.late += 1  # (behind: this window and the ones up to last)
                        break
                    if seen != self._window:
                        break  # a window opened while it waited: its start (fit or not)
                    if self.fits(estimate, time.perf_counter(), self._end):
                        break
                self._cv.wait(self.POLL)
        self.waited += time.perf_counter() - t0


__all__ = ["IdleGate"]
