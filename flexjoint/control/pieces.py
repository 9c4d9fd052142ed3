"""A job as a generator run one piece at a time on the caller's thread (the background
refresh's ``background_worker: interleaved``, :mod:`.background`): between two ``yield`` s a
piece of work; the caller runs as many pieces as its period has room for, the rest when it
needs the result. The numbers do not depend on where the pieces ran."""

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


__all__ = ["Pieces", "exhaust"]
