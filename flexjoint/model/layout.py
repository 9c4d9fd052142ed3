"""Named slices of the elastic-joint state x = (q, theta, qdot, thetadot), shape (4n,)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class StateLayout:
    """Where each block of x lives: ``x[lay.q]`` the link angles [rad], ``x[lay.theta]`` the
    motor angles [rad], ``x[lay.qdot]``, ``x[lay.thetadot]`` their rates [rad/s]. Works on
    numpy arrays (last axis) and CasADi vectors alike."""

    n: int

    @property
    def size(self) -> int:
        return 4 * self.n

    @property
    def q(self) -> slice:
        return slice(0, self.n)

    @property
    def theta(self) -> slice:
        return slice(self.n, 2 * self.n)

    @property
    def qdot(self) -> slice:
        return slice(2 * self.n, 3 * self.n)

    @property
    def thetadot(self) -> slice:
        return slice(3 * self.n, 4 * self.n)

    @property
    def positions(self) -> slice:
        """(q, theta): the configuration, (2n,)."""
        return slice(0, 2 * self.n)

    def split(self, x: Any) -> tuple[Any, Any, Any, Any]:
        """(q, theta, qdot, thetadot) of one state x (4n,): numpy or CasADi."""
        return x[self.q], x[self.theta], x[self.qdot], x[self.thetadot]

    def split_rows(self, X: Any) -> tuple[Any, Any, Any, Any]:
        """The blocks of a trajectory X (T, 4n), each (T, n)."""
        return X[:, self.q], X[:, self.theta], X[:, self.qdot], X[:, self.thetadot]

    def deflection(self, x: Any) -> Any:
        """z = q - theta (n,) of one state x (4n,), the argument of the elastic law."""
        return x[self.q] - x[self.theta]


def joint_vector(v: Any, n: int, name: str = "value") -> np.ndarray:
    """A per-joint vector (n,) from a scalar (every joint) or n values; else ValueError."""
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size == 1:
        a = np.full(n, float(a[0]))
    if a.size != n:
        raise ValueError(f"{name} must have 1 or {n} entries, got {a.size}")
    return a
