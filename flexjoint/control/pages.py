"""Memory pages faulted in before the clock.

``np.zeros`` of a large array gets pages that the kernel maps at their first write: a buffer
allocated when a controller is built but first written inside the loop costs a page fault
per 4 kB page there (a background refresh's first job took 30-40 faults in each of its
first pieces, stop 35). :func:`touch_pages` writes each page of an object's buffers once,
with its own contents, while the robot waits."""

from __future__ import annotations

import mmap
from typing import Any

import numpy as np

PAGE = mmap.PAGESIZE  # [bytes]


def touch_pages(*objs: Any, depth: int = 1) -> int:
    """Write one byte of every memory page of the numpy arrays held as attributes of
    ``objs`` (and of the flexjoint objects among their attributes, ``depth`` levels down),
    each byte with its own value: no number changes. Arrays that are read-only, or views
    that are not contiguous (their base is touched where it is held), are left. Not while
    another thread writes these arrays. Returns the bytes covered."""
    seen: set[int] = set()
    return sum(_touch(o, depth, seen) for o in objs)


def _touch(obj: Any, depth: int, seen: set[int]) -> int:
    if obj is None or id(obj) in seen:
        return 0
    seen.add(id(obj))
    fields = getattr(obj, "__dict__", None)
    if fields is None:
        return 0
    covered = 0
    for v in fields.values():
        if isinstance(v, np.ndarray):
            if id(v) not in seen:
                seen.add(id(v))
                covered += _touch_array(v)
        elif depth > 0 and type(v).__module__.startswith("flexjoint"):
            covered += _touch(v, depth - 1, seen)
    return covered


def _touch_array(a: np.ndarray) -> int:
    if not a.size or not a.flags.writeable or not a.flags.c_contiguous:
        return 0
    b = a.reshape(-1).view(np.uint8)
    b[::PAGE] = b[::PAGE].copy()
    return int(a.nbytes)


__all__ = ["touch_pages", "PAGE"]
