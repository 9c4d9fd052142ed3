"""Did a change move any number? Two results folders compared file by file.

``scripts/compare_results.py OLD NEW`` (the guide's check: a copy of ``results/`` from
before a change, the study rerun, then this) matches the ``*.h5`` files of two folders by
their relative path and compares every numeric dataset of each pair (every group: the
trajectory, the solver's log, the learning record, the estimator's, a model's weights, a
dataset's points, a limits file's) and every numeric attribute of ``/metrics``, leaving out
the figures measured on a clock (:data:`WALL_CLOCK`), which differ between two runs of the
same config and seed.

The workplace's ``compare-results`` tool compares only ``/trajectory``, ``/learning`` and
``/metrics``, and leaves out wall-clock figures by a fixed list of name fragments that misses
some of ours (``standby_time``, ``estimator_time_max``, ``backoff_time_max``,
``learning_loop_time_max``, ``/learning/loop_time_s``): after a change that moved no number
it reported 206 of the study's 222 files as different (stop 38). This one knows the package's
clock fields by name; ``tests/integration/test_files_and_repro.py`` runs configs twice and
checks that nothing else differs, so a new clock field that is not listed here fails there.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

# the result files' figures measured on a clock (a wall clock, a thread's CPU clock) or
# counted from such measurements, and the thread's context switches (the machine's doing,
# which differ between two runs as the clocks do): by the dataset's or metric's own name
WALL_CLOCK = frozenset(
    {
        # per step (/solver, /learning, /evaluation, a sweep's /points)
        "solve_time", "preparation_time", "background_time", "backoff_time", "work_time",
        "cpu_time", "worker_wait", "context_switches", "loop_time_s", "retrain_time_s",
        "handover_wait_s",
        "curve_gp_fit_s", "curve_nn_fit_s", "wall_s",
        # /metrics (and their copies in a sweep's /points)
        "solve_time_max", "solve_time_p50", "solve_time_p99", "real_time_factor", "wall_time",
        "standby_time", "estimator_time_max", "estimator_time_p50", "backoff_time_max",
        "backoff_time_p50", "background_time_max", "background_time_p50",
        "preparation_time_max", "preparation_time_p50", "learning_loop_time_max",
        "period_work_max", "n_idle_late_pieces",
    }
)  # fmt: skip
# paths whose last name alone does not say it (the estimator's per-step time [s] of its
# correction and prediction, beside its estimates)
WALL_CLOCK_PATHS = frozenset({"estimator/time"})


def on_the_clock(path: str) -> bool:
    """Whether the dataset at ``path`` (or the metric named ``path``) is a clock's figure."""
    p = path.strip("/")
    return p.rsplit("/", 1)[-1] in WALL_CLOCK or p in WALL_CLOCK_PATHS


def numbers(f: h5py.File) -> dict[str, np.ndarray]:
    """Every numeric dataset (by path) and numeric ``/metrics`` attribute (``/metrics@name``)
    of an open file, as float arrays, the clock's figures left out."""
    out: dict[str, np.ndarray] = {}

    def visit(name: str, obj: object) -> None:
        if isinstance(obj, h5py.Dataset) and obj.dtype.kind in "fiub" and not on_the_clock(name):
            out[f"/{name}"] = np.asarray(obj[()], dtype=float)

    f.visititems(visit)
    if "metrics" in f:
        for k, v in f["metrics"].attrs.items():
            if not on_the_clock(k) and np.asarray(v).dtype.kind in "fiub":
                out[f"/metrics@{k}"] = np.asarray(v, dtype=float)
    return out


def largest_difference(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> tuple[float, str]:
    """The largest absolute difference between two :func:`numbers` and where (inf where a
    field is on one side only or reshaped; NaN against NaN counts as equal)."""
    worst, where = 0.0, ""
    for key in sorted(set(a) | set(b)):
        if key not in a or key not in b or a[key].shape != b[key].shape:
            return float("inf"), f"{key} (on one side only, or reshaped)"
        x, y = a[key], b[key]
        d = np.where(np.isnan(x) & np.isnan(y), 0.0, np.abs(x - y))  # (NaN: against a number)
        m = 0.0 if not d.size else float("inf") if np.isnan(d).any() else float(d.max())
        if m > worst:
            worst, where = m, key
    return worst, where


@dataclass(frozen=True)
class Comparison:
    """Two folders' comparison: ``compared`` file pairs, ``lines`` (one per file on one side
    only, or differing beyond the tolerance: its largest difference and where)."""

    compared: int
    lines: tuple[str, ...]

    @property
    def same(self) -> bool:
        return not self.lines


def compare_folders(before: Path, after: Path, tol: float = 1e-9) -> Comparison:
    """Compare the ``*.h5`` files of two folders (module docstring)."""
    fa = {p.relative_to(before): p for p in Path(before).rglob("*.h5")}
    fb = {p.relative_to(after): p for p in Path(after).rglob("*.h5")}
    lines = [f"only in {'before' if r in fa else 'after'}: {r}" for r in sorted(set(fa) ^ set(fb))]
    both = sorted(set(fa) & set(fb))
    for rel in both:
        with h5py.File(fa[rel], "r") as x, h5py.File(fb[rel], "r") as y:
            worst, where = largest_difference(numbers(x), numbers(y))
        if worst > tol:
            lines.append(f"differs: {rel}: max |diff| {worst:.3g} at {where}")
    return Comparison(len(both), tuple(lines))


__all__ = [
    "WALL_CLOCK",
    "WALL_CLOCK_PATHS",
    "Comparison",
    "compare_folders",
    "largest_difference",
    "numbers",
    "on_the_clock",
]
