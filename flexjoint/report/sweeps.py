"""Reports of sweeps: a metric against one axis (mean and spread over seeds), two-axis heat
maps, and the manifest as a Markdown table (from ``manifest.csv`` only: nothing re-runs).

The axes of a sweep are the manifest's columns other than name, file, status, wall_s and the
metrics. An axis whose path ends in ``seed`` is aggregated over (mean, min and max); the
x-axis is the first numeric axis with more than two values (numeric axes that are zipped to it
are left out); the other axes make the lines of a figure. With exactly two independent
numeric axes, each metric also gets a heat map.
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from ..experiments.sweep import MANIFEST_METRICS

FIXED = ("name", "file", "status", "wall_s")
METRICS = MANIFEST_METRICS  # the manifest columns that are results, not axes
PLOTTED = {
    "final_error": ("final ‖q − q_d‖ [rad]", True),
    "settling_time": ("settling time to 1e-3 rad [s]", False),
}


def read_manifest(folder: Path) -> list[dict[str, Any]]:
    """The rows of folder/manifest.csv, numbers as floats."""
    with open(Path(folder) / "manifest.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        for k, v in r.items():
            try:
                r[k] = float(v) if v not in ("", None) else float("nan")
            except ValueError:
                pass
    return rows


def axes_of(rows: list[dict[str, Any]]) -> list[str]:
    if not rows:
        return []
    return [k for k in rows[0] if k not in FIXED and k not in METRICS]


def _numeric(rows, key) -> bool:
    return all(isinstance(r[key], float) for r in rows)


def layout(rows: list[dict[str, Any]]) -> tuple[str | None, list[str], list[str], str | None]:
    """(x axis, seed axes, line axes, second numeric axis for a heat map)."""
    axes = axes_of(rows)
    seeds = [a for a in axes if a.endswith("seed")]
    numeric = [
        a for a in axes if a not in seeds and _numeric(rows, a) and len({r[a] for r in rows}) > 2
    ]
    if not numeric:
        return None, seeds, [a for a in axes if a not in seeds], None
    x = numeric[0]
    independent = []
    for a in numeric[1:]:  # a zipped partner varies together with x: not an axis of its own
        pairs = {(r[x], r[a]) for r in rows}
        if len(pairs) > len({r[x] for r in rows}):
            independent.append(a)
    lines = [a for a in axes if a not in seeds and a != x and a not in numeric]
    second = independent[0] if len(independent) == 1 else None
    if second is None:
        lines += independent
    return x, seeds, lines, second


def aggregate(rows, x, group_keys, metric):
    """{group: (xs, mean, lo, hi)} over the remaining axes (seeds)."""
    groups: dict[tuple, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        g = tuple(str(r[k]) for k in group_keys)
        v = r.get(metric, float("nan"))
        groups[g][float(r[x])].append(float(v) if isinstance(v, float) else float("nan"))
    out = {}
    for g, d in groups.items():
        xs = np.array(sorted(d))
        vals = [np.asarray(d[v], float) for v in xs]
        finite = [v[np.isfinite(v)] for v in vals]
        mean = np.array([f.mean() if f.size else np.nan for f in finite])
        lo = np.array([f.min() if f.size else np.nan for f in finite])
        hi = np.array([f.max() if f.size else np.nan for f in finite])
        out[g] = (xs, mean, lo, hi, np.array([np.mean(~np.isfinite(v)) for v in vals]))
    return out


def sweep_report(folder: Path, name: str, out_dir: Path) -> list[str]:
    """Figures and the Markdown table of one sweep folder; returns the files written."""
    from . import figures as P
    from .tables import write_table

    rows = read_manifest(folder)
    written: list[str] = []
    if not rows:
        return written
    axes = axes_of(rows)
    cols = [
        ("name", "run"),
        *[(a, a) for a in axes],
        ("status", "status"),
        ("final_error", "final ‖q − q_d‖ [rad]"),
        ("settling_time", "settling 1e-3 [s]"),
        ("max_abs_tau", "max abs τ [Nm]"),
        ("solve_time_p50", "solve p50 [s]"),
    ]
    write_table(rows, cols, out_dir / f"sweep_{name}")
    written.append(str(out_dir / f"sweep_{name}.md"))
    x, seeds, lines, second = layout(rows)
    if x is None:
        return written
    for metric, (ylabel, log) in PLOTTED.items():
        fig, ax = P.new_figure(figsize=(8.5, 3.6))
        P.plot_metric_against_axis(
            aggregate(rows, x, lines, metric),
            lines,
            x,
            ylabel,
            ax=ax[0, 0],
            log=log,
            spread=bool(seeds),
            title=f"sweep {name}: {metric} against {x}"
            + (f"\n(mean and min-max over {', '.join(seeds)})" if seeds else ""),
        )
        written += P.save(fig, out_dir / f"sweep_{name}_{metric}")
        if second is not None:
            fig, ax = P.new_figure(figsize=(5.5, 4.0))
            P.plot_heatmap(
                rows, x, second, metric, ax=ax[0, 0], log=log, title=f"sweep {name}: {metric}"
            )
            written += P.save(fig, out_dir / f"sweep_{name}_{metric}_map")
    return written


def sweep_name(folder: Path) -> str:
    """The sweep a folder holds ('' if none: no manifest, or a study's results folder)."""
    import h5py

    try:
        with h5py.File(folder / "manifest.h5", "r") as f:
            v = f.attrs.get("sweep", "")
            return v.decode() if isinstance(v, bytes) else str(v)
    except OSError:
        return ""


def sweep_folders(results_dir: Path) -> list[tuple[str, Path]]:
    """(name, folder) of results_dir itself if it holds a sweep, else of every sweep folder
    under results_dir/sweeps."""
    if sweep_name(results_dir):
        return [(sweep_name(results_dir), results_dir)]
    d = results_dir / "sweeps"
    if not d.is_dir():
        return []
    return [(sweep_name(p), p) for p in sorted(d.iterdir()) if sweep_name(p)]


def finite_or_nan(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return f if math.isfinite(f) else float("nan")


__all__ = ["read_manifest", "sweep_report", "sweep_folders", "layout", "aggregate"]
