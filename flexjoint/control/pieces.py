"""A job as a generator run one piece at a time on the caller's thread (the background
refresh's ``background_worker: interleaved``, :mod:`.background`): between two ``yield`` s a
piece of work; the caller runs as many pieces as its period has room for, the rest when it
needs the result (:class:`PieceSchedule`: where the pieces run). The numbers do not depend on
where the pieces ran."""

from __future__ import annotations

import time
from typing import Any


def exhaust(gen: Any) -> Any:
    """Run a generator through; its return value."""
    while True:
        try:
            next(gen)
        except StopIteration as stop:
            return stop.value


class Pieces:
    """A background job run on the control thread one piece at a time
    (``background_worker: interleaved``): :meth:`advance` runs the next piece of
    :meth:`BackgroundRefresh._pieces` (each period's preparation runs one after its own
    gradient step), :meth:`result` the rest. No second thread or core, no GIL shared: each
    period holds its gradient step and a piece or two (the longest: a half of the rollout
    with Jacobians, or a part of the condensing) instead of a whole refresh. The numbers
    are the thread's bit for bit (the same code on the inputs copied at submission)."""

    def __init__(self, gen: Any, total: int):
        self._gen = gen
        self.total = total  # its pieces
        self._done = False
        self._value: Any = None
        self._error: BaseException | None = None
        self.work = 0.0  # [s] the pieces' time so far
        self.pieces = 0  # pieces run so far

    def done(self) -> bool:
        return self._done

    def advance(self) -> None:
        """The job's next piece (nothing once it is done); an exception ends the job and is
        raised by :meth:`result`."""
        if self._done:
            return
        t0 = time.perf_counter()
        try:
            next(self._gen)
        except StopIteration as stop:
            self._done, self._value = True, stop.value
        except Exception as e:  # noqa: BLE001 - raised at the take-up, as a Future does
            self._done, self._error = True, e
        self.pieces += 1
        self.work += time.perf_counter() - t0

    def result(self) -> tuple:
        """(factorised, S, the propagation's time [s], the pieces' time [s]), the pieces not
        run yet run now."""
        while not self._done:
            self.advance()
        if self._error is not None:
            raise self._error
        return (*self._value, self.work)


class PieceSchedule:
    """Where an interleaved job's pieces run (:class:`Pieces`; ``background_worker:
    interleaved``, :class:`~flexjoint.control.background.BackgroundRefresh`): each piece's
    estimated time (a decaying maximum of its past times, by its index in the job) and a
    discarded job still draining, whose pieces run before the pending job's."""

    def __init__(self) -> None:
        self.piece_time: dict[int, float] = {}  # [s] each piece's estimated time
        self.draining: Pieces | None = None  # a discarded job, finishing

    def run_timed(self, job: Pieces, t0: float | None = None) -> None:
        """``job``'s next piece, its time (from ``t0``, else from now) kept in its index's
        estimate."""
        i = job.pieces
        t0 = time.perf_counter() if t0 is None else t0
        job.advance()
        dt = time.perf_counter() - t0
        self.piece_time[i] = max(dt, 0.8 * self.piece_time.get(i, 0.0))

    def drain(self) -> None:
        """The draining job's pieces left, run now."""
        if self.draining is not None:
            while not self.draining.done():
                self.draining.advance()
            self.draining = None

    def discard(self, job: Pieces) -> None:
        """``job`` (not done) drains from now on: an older draining one is finished first
        (they share the worker's buffers)."""
        if not job.done():
            self.drain()
            self.draining = job

    def advance(self, job: Any, periods: int | None, end: float) -> None:
        """At a preparation, after its own gradient step: the next pieces while the period
        has room for them (first those of the draining job, then ``job``'s, the pending one,
        if it is a :class:`Pieces`): a piece runs where the time now plus its estimated time
        stays before ``end`` [s] (time.perf_counter; the caller's (1 - SLACK_MARGIN) Ts into
        the period) and one not timed yet only as the period's first, and one piece in any
        case where more pieces are left than ``periods`` (those up to the take-up's, this one
        and the take-up's included; None: no job pending, then a draining job's piece a
        period), so that the take-up's period is not left the whole job where no period has
        room (it runs the last piece at most; with fewer periods than pieces - 1 the surplus
        runs in the first); never more than ceil(pieces left / periods) in one period
        (spread evenly, since stop 26: before, a period took every piece that fit, and the
        report design's whole job, 0.6-0.7 ms, ran in one period of ten). The schedule
        changes no number (each job's inputs are copied at submission)."""
        queue = [j for j in (self.draining, job) if isinstance(j, Pieces) and not j.done()]
        if not queue:
            return
        est = self.piece_time
        first = queue[0].pieces
        left = sum(q.total - q.pieces for q in queue)
        # the pieces spread evenly over the periods left (at most ceil(left / periods) in
        # this one): a period packed up to the slack margin has no room for the machine's
        # own gaps (0.2-0.6 ms about once a second here, scripts/machine_probe.py)
        quota = -(-left // periods) if periods else left
        ran = 0
        for j in queue:
            while not j.done():
                if ran >= quota:
                    return
                i = j.pieces
                t0 = time.perf_counter()
                left = sum(q.total - q.pieces for q in queue if not q.done())
                # more pieces left than periods (this one and the take-up's); with no job
                # pending, a draining one's piece a period (its estimates decay only when
                # it runs: it would wait for the next submission and crowd its first period)
                due = left > periods if periods is not None else ran == 0
                if not due and (t0 + est.get(i, 0.0) > end or (i not in est and i > first)):
                    return  # (a piece not timed yet: the first of the period only)
                self.run_timed(j, t0)
                ran += 1
            first = -1  # (the next job's pieces: timed by index, as the first's)
        if self.draining is not None and self.draining.done():
            self.draining = None


__all__ = ["Pieces", "PieceSchedule", "exhaust"]
