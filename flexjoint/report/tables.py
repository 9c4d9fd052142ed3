"""Tables of the report (Markdown and CSV): one row per run, the designs side by side."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

from ..experiments.results import RunResult
from .catalog import REPORT_DESIGN, order
from .data import limits_key, min_settling

SUMMARY_COLUMNS = [
    ("plant", "plant law"),
    ("scenario", "scenario"),
    ("case", "case"),
    ("design", "design"),
    ("final_error", "final ‖q − q_d‖ [rad]"),
    ("settling_time", "settling 1e-3 [s]"),
    ("settling_time_2pct", "settling 2 % [s]"),
    ("max_abs_tau", "max abs τ [Nm]"),
    ("psi_rmse", "psi RMSE [Nm]"),
    ("solve_p50_ms", "solve p50 [ms]"),
    ("solve_p99_ms", "solve p99 [ms]"),
    ("real_time_factor", "real-time factor"),
    ("n_solver_fail", "solver failures"),
    ("settle_over_limit", "settling / min settling"),
    ("duration", "T [s]"),
    ("file", "file"),
]


def summary_rows(runs: list[RunResult], limits: dict | None = None) -> list[dict[str, Any]]:
    rows = []
    for r in runs:
        m = r.metrics
        row = {
            "plant": r.provenance.get("plant", "cubic"),
            "scenario": r.provenance.get("scenario", ""),
            "case": r.provenance.get("case", ""),
            "design": r.provenance.get("design", "report"),
            "final_error": m.get("final_error"),
            "settling_time": m.get("settling_time"),
            "settling_time_2pct": m.get("settling_time_2pct"),
            "max_abs_tau": m.get("max_abs_tau"),
            "psi_rmse": m.get("psi_rmse"),
            "solve_p50_ms": m.get("solve_time_p50", float("nan")) * 1e3,
            "solve_p99_ms": m.get("solve_time_p99", float("nan")) * 1e3,
            "real_time_factor": m.get("real_time_factor"),
            "n_solver_fail": m.get("n_solver_fail"),
            "settle_over_limit": None,
            "duration": float(r.trajectory.t[-1]),
            "file": Path(r.extra.get("_file", r.name)).name,
        }
        if limits:
            ms = min_settling(limits, limits_key(r), float(m.get("settle_tol", 1e-3)))
            st = m.get("settling_time")
            if ms and st is not None and not math.isnan(st):
                row["settle_over_limit"] = st / ms
        rows.append(row)
    rows.sort(
        key=lambda r: (
            r["plant"] != "cubic",
            r["plant"],
            r["design"] != REPORT_DESIGN,
            r["design"],
            r["case"],
            order(r["scenario"]),
            r["scenario"],
        )
    )
    return rows


def design_rows(
    runs: list[RunResult], limits: dict | None = None
) -> tuple[list[dict[str, Any]], list[str]]:
    """One row per scenario x case: the report's design beside every other design (the
    longest run of each), with the minimum settling time where limits were computed."""
    table: dict[tuple, dict[str, Any]] = {}
    designs = sorted({r.provenance.get("design", "report") for r in runs} - {"report"})
    for r in runs:
        key = (
            r.provenance.get("plant", "cubic"),
            r.provenance.get("scenario"),
            r.provenance.get("case"),
        )
        d = r.provenance.get("design", "report")
        row = table.setdefault(
            key, {"plant": key[0], "scenario": key[1], "case": key[2], "_limits": limits_key(r)}
        )
        T = float(r.trajectory.t[-1])
        if T >= row.get(f"{d}_T", -1.0):
            row["settle_tol"] = float(r.metrics.get("settle_tol", 1e-3))
            row[f"{d}_T"] = T
            row[f"{d}_settling"] = r.metrics.get("settling_time")
            row[f"{d}_p50_ms"] = r.metrics.get("solve_time_p50", float("nan")) * 1e3
    for row in table.values():
        lk = row.pop("_limits")
        ms = min_settling(limits or {}, lk, row.get("settle_tol", 1e-3))
        row["min_settling"] = ms
        if limits and lk in limits:
            row["T_star"] = limits[lk].get("T_star")
        for d in ["report", *designs]:
            st = row.get(f"{d}_settling")
            row[f"{d}_ratio"] = st / ms if (ms and st is not None and not math.isnan(st)) else None
    rows = sorted(
        table.values(),
        key=lambda r: (r["plant"] != "cubic", r["plant"], r["case"], order(r["scenario"])),
    )
    return rows, designs


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if math.isnan(v):
            return "not settled"
        return f"{v:.4g}"
    return str(v)


def write_table(rows: list[dict], columns: list[tuple[str, str]], stem: Path) -> None:
    keys = [k for k, _ in columns]
    with open(f"{stem}.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        for r in rows:
            w.writerow(["" if r.get(k) is None else r.get(k) for k in keys])
    head = " | ".join(h.replace("|", "\\|") for _, h in columns)  # (|q| in a header: escaped)
    lines = ["| " + head + " |", "|" + "---|" * len(columns)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(k)).replace("|", "\\|") for k in keys) + " |")
    Path(f"{stem}.md").write_text("\n".join(lines) + "\n")


__all__ = ["SUMMARY_COLUMNS", "summary_rows", "design_rows", "write_table"]
