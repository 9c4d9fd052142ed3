"""``flexjoint report``: figures and tables from result files only (never re-runs anything).

Reads every run file under RESULTS_DIR (``*.h5`` of kind ``run``), model files under
``models/`` (GP vs NN evaluation) and limit files under ``limits/``, and writes into REPORT_DIR:

* ``run_<run>.png``: link position errors (report figs. 7, 9-12a) and MPC and applied torques
  (fig. 8), one per run file
* ``overlay_<case>.{png,pdf}``: ||q - q_d|| of every scenario and design on one log axis
* ``gp_vs_nn.{png,pdf}``: prediction error along the exciting test trajectory (figs. 5-6)
* ``online_error.{png,pdf}``: test prediction error after each online retrain (fig. 12b)
* ``summary.md`` / ``summary.csv``: one row per run (scenario x case x design)
* ``designs.md`` / ``.csv``: the report's design beside the others and the physical limit
* ``uncertainty.md`` / ``.csv``: the link-limit study (violations, settling, propagation
  time per variant); ``backoff_per_retrain.{png,pdf}``: the back-offs as online data arrive
* ``tracking.md`` / ``.csv`` and ``tracking_<case>.{png,pdf}``: the tracking runs (error to
  the reference, the tip path), claims T1 / T2 (:mod:`.tracking`); the set-point figures,
  tables and claims read only the set-point runs from the exact state
* ``datasets.md`` / ``.csv``: the deflection and elastic-torque range each dataset covers
* ``claims.md`` / ``claims.csv``: each claim of the report, the measured numbers and a verdict
  computed from them (:mod:`.claims`); ``learning_curve.md`` / ``.csv``: GP vs NN by size.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..experiments.results import ResultFileError, RunResult
from ..io.h5 import check_output_dir
from .catalog import REPORT_DESIGN
from .claims import claims
from .data import load_limits, load_model_evals, load_runs
from .tables import SUMMARY_COLUMNS, design_rows, summary_rows, write_table


def _safe(name: str) -> str:
    """A run or case name as part of a file name (names are checked when configs load; a
    file written elsewhere may still hold anything)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", str(name)).lstrip(".")[:100] or "unnamed"


def write_figures(runs: list[RunResult], evals: list[dict], out_dir: Path) -> list[str]:
    """Every figure of the report into out_dir; returns the files written."""
    from . import figures as P
    from .tracking import is_tracking, plot_tracking_errors, regulation_runs, tracking_figures

    written: list[str] = []
    for r in runs:  # one figure per run (PNG: the overview figures below also come as PDF)
        design = r.provenance.get("design", REPORT_DESIGN)
        fig, ax = P.new_figure(1, 2, figsize=(9.5, 3.2), quick=True)
        if is_tracking(r):  # the error to the reference, not to the set point
            plot_tracking_errors([r], ax=ax[0, 0])
            ax[0, 0].set_title(r.name, fontsize=9)
        else:
            P.plot_link_errors(
                r, ax=ax[0, 0], extra_label="" if design == REPORT_DESIGN else design
            )
        P.plot_torques(r, ax=ax[0, 1])
        written += P.save(fig, out_dir / f"run_{_safe(r.name)}", formats=("png",))
    written += tracking_figures(runs, out_dir, _safe)
    runs = regulation_runs(runs)  # the set-point figures: set points from the exact state
    groups = sorted(
        {(str(r.provenance.get("plant", "cubic")), str(r.provenance.get("case"))) for r in runs}
    )
    for plant, case in groups:
        sel = [
            (
                r,
                ""
                if r.provenance.get("design", REPORT_DESIGN) == REPORT_DESIGN
                else r.provenance.get("design"),
            )
            for r in runs
            if str(r.provenance.get("case")) == case
            and str(r.provenance.get("plant", "cubic")) == plant
        ]
        # the report's arm keeps its figure names; another plant's get its law in front
        stem = case if plant == "cubic" else f"{plant}_{case}"
        title = f"{case}: all scenarios" + ("" if plant == "cubic" else f" ({plant} joints)")
        fig, ax = P.new_figure(figsize=(9.0, 3.8))
        P.plot_error_overlay(sel, ax=ax[0, 0], tol=1e-3, title=title)
        written += P.save(fig, out_dir / f"overlay_{_safe(stem)}")
    if evals:
        cubic = [e for e in evals if e.get("plant", "cubic") == "cubic"] or evals
        ev = cubic[-1]
        curves = [k for k in ("gp", "nn") if f"{k}_err" in ev]
        if curves:
            fig, ax = P.new_figure(len(curves), 1, figsize=(6, 2.8 * len(curves)))
            for i, k in enumerate(curves):
                P.plot_prediction_error(
                    np.asarray(ev["t"]),
                    np.asarray(ev[f"{k}_err"]),
                    np.asarray(ev[f"{k}_err_rmse"]),
                    f"{k.upper()} trained on {int(ev.get('n_train', 0))} points ({ev['name']})",
                    ax=ax[i, 0],
                    colour="#7570b3" if k == "gp" else "#d95f02",
                )
            written += P.save(fig, out_dir / "gp_vs_nn")
    shrink = [r for r in runs if r.learning.get("backoff_first_plan") is not None]
    if shrink:
        fig, ax = P.new_figure(figsize=(6.5, 3.4))
        P.plot_backoffs(shrink, ax=ax[0, 0])
        written += P.save(fig, out_dir / "backoff_per_retrain")
    online = [r for r in runs if r.learning.get("test_rmse") is not None]
    if online:  # one legend row per run beside the axes: the height follows the runs
        fig, ax = P.new_figure(figsize=(10.0, max(3.2, 0.15 * len(online) + 0.8)))
        P.plot_online_error(online, ax=ax[0, 0])
        written += P.save(fig, out_dir / "online_error")
    return written


def write_tables(
    runs: list[RunResult],
    evals: list[dict],
    limits: dict,
    out_dir: Path,
    sweeps: dict[str, list[dict[str, Any]]] | None = None,
    results_dir: Path | None = None,
) -> dict[str, Any]:
    """summary, designs, claims, learning-curve and dataset-coverage tables (Markdown + CSV)
    into out_dir; ``sweeps``: name -> manifest rows, for the claims that read sweeps;
    ``results_dir``: where the datasets are (data/*.h5)."""
    from .tracking import TRACKING_COLUMNS, regulation_runs, tracking_claims, tracking_rows

    rows = summary_rows(runs, limits)
    write_table(rows, SUMMARY_COLUMNS, out_dir / "summary")
    trows = tracking_rows(runs)
    if trows:
        write_table(trows, TRACKING_COLUMNS, out_dir / "tracking")
    all_runs, runs = runs, regulation_runs(runs)  # the report's claims: set points, exact state
    drows, designs = design_rows(runs, limits)
    cols = [
        ("plant", "plant law"),
        ("scenario", "scenario"),
        ("case", "case"),
        ("T_star", "T* [s]"),
        ("min_settling", "min settling 1e-3 [s]"),
        ("report_settling", "report design [s]"),
        ("report_T", "(run T [s])"),
        ("report_ratio", "ratio"),
        ("report_p50_ms", "p50 [ms]"),
    ]
    for d in designs:
        cols += [
            (f"{d}_settling", f"{d} [s]"),
            (f"{d}_T", "(run T [s])"),
            (f"{d}_ratio", "ratio"),
            (f"{d}_p50_ms", "p50 [ms]"),
        ]
    write_table(drows, cols, out_dir / "designs")
    from .learning_claims import learning_claims
    from .uncertainty_claims import _kind, uncertainty_claims

    cl = claims(runs, evals) + learning_claims(runs, evals, sweeps or {}) + uncertainty_claims(runs)
    cl += tracking_claims(all_runs)
    urows = []
    for r in runs:
        k = _kind(r)
        if k is None:
            continue
        m = r.metrics
        urows.append(
            {
                "case": k[0],
                "variant": k[1],
                "violation_steps": m.get("link_limit_violation_steps"),
                "max_violation": m.get("max_link_limit_violation"),
                "settling_time": m.get("settling_time"),
                "final_error": m.get("final_error"),
                "solve_p50_ms": 1e3 * float(m.get("solve_time_p50", float("nan"))),
                "solve_p99_ms": 1e3 * float(m.get("solve_time_p99", float("nan"))),
                "backoff_p50_ms": None  # no propagation in this run: "-", not "not settled"
                if math.isnan(float(m.get("backoff_time_p50", float("nan"))))
                else 1e3 * float(m["backoff_time_p50"]),
                "file": Path(str(r.extra.get("_file", r.name))).name,
            }
        )
    if urows:
        write_table(
            sorted(urows, key=lambda r: (r["case"], r["variant"])),
            [
                ("case", "case"),
                ("variant", "predictor / tightening"),
                ("violation_steps", "steps over the limit"),
                ("max_violation", "largest violation [rad]"),
                ("settling_time", "settling [s]"),
                ("final_error", "final error [rad]"),
                ("solve_p50_ms", "p50 [ms]"),
                ("solve_p99_ms", "p99 [ms]"),
                ("backoff_p50_ms", "propagation p50 [ms]"),
                ("file", "file"),
            ],
            out_dir / "uncertainty",
        )
    write_table(
        [vars(c) for c in cl],
        [
            ("claim", "claim of the report"),
            ("section", "sec."),
            ("measured", "measured"),
            ("verdict", "verdict"),
        ],
        out_dir / "claims",
    )
    from .data import load_dataset_coverage

    if results_dir is not None:
        cov = load_dataset_coverage(results_dir)
        if cov:
            write_table(
                cov,
                [
                    ("dataset", "dataset"),
                    ("plant", "plant law"),
                    ("joint", "joint"),
                    ("points", "training points"),
                    ("z_min", "z min [rad]"),
                    ("z_max", "z max [rad]"),
                    ("psi_min", "psi min [Nm]"),
                    ("psi_max", "psi max [Nm]"),
                ],
                out_dir / "datasets",
            )
    if evals:
        lc_rows = [{"model": ev["name"], **c} for ev in evals for c in ev["curve"]]
        write_table(
            lc_rows,
            [
                ("model", "model file"),
                ("structure", "structure"),
                ("n", "training points"),
                ("gp_rmse", "GP RMSE [Nm]"),
                ("nn_rmse", "NN RMSE [Nm]"),
            ],
            out_dir / "learning_curve",
        )
    return {"rows": rows, "claims": cl}


def make_report(
    results_dir: str | Path, out_dir: str | Path, echo: Callable[[str], None] = print
) -> dict[str, Any]:
    """Write all figures and tables; returns the rows, claims and figure files.

    All-or-nothing: everything is written into a temporary folder beside ``out_dir`` and
    moved in at the end, so a report that fails halfway leaves ``out_dir`` as it was. A folder
    that an earlier report wrote (it holds the marker file ``.flexjoint-report``) is replaced
    whole, so no figure of a run that is gone stays behind; into any other folder the files
    are moved and what else is there is kept."""
    results_dir, out_dir = Path(results_dir), Path(out_dir)
    if not results_dir.is_dir():
        raise ResultFileError(results_dir, "no such results folder")
    check_output_dir(out_dir)  # before reading anything
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    _clean_stale(out_dir)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name[:80]}.{os.getpid()}-", dir=out_dir.parent))
    try:
        out = _make_report(results_dir, tmp, echo)
        (tmp / MARKER).write_text("written by flexjoint report; the folder is replaced whole\n")
        if out_dir.is_dir() and (out_dir / MARKER).exists():
            # a report folder of ours: swap it whole, so no figure of an earlier report stays
            old = out_dir.with_name(f"{tmp.name}.old")
            os.rename(out_dir, old)
            os.rename(tmp, out_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:  # a new folder, or one that holds other files too: move the files in
            out_dir.mkdir(parents=True, exist_ok=True)
            for f in sorted(tmp.iterdir()):
                os.replace(f, out_dir / f.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out["figures"] = [str(out_dir / Path(f).name) for f in out["figures"]]
    n_runs = len(out["rows"])
    echo(
        f"report: {n_runs} runs, {len(out['figures'])} figure files, tables in {out_dir}"
        if n_runs
        else f"report: {out['n_sweeps']} sweep(s), {len(out['figures'])} files in {out_dir}"
    )
    for c in out["claims"]:
        echo(f"  [{c.verdict}] {c.claim}: {c.measured or '-'}")
    return out


MARKER = ".flexjoint-report"  # marks a folder written by make_report (replaced whole next time)


def _clean_stale(out_dir: Path) -> None:
    """Remove the temporary folders that killed reports left beside out_dir."""
    from ..io.h5 import process_alive

    for p in out_dir.parent.glob(f".{out_dir.name[:80]}.*-*"):
        m = re.fullmatch(rf"\.{re.escape(out_dir.name[:80])}\.(\d+)-\w+", p.name)
        if (
            m
            and p.is_dir()
            and int(m.group(1)) != os.getpid()
            and not process_alive(int(m.group(1)))
        ):
            shutil.rmtree(p, ignore_errors=True)


def _make_report(results_dir: Path, out_dir: Path, echo: Callable[[str], None]) -> dict[str, Any]:
    from .sweeps import read_manifest, sweep_folders, sweep_report

    sweeps = sweep_folders(results_dir)
    runs = load_runs(results_dir, echo=echo)
    if not runs and not sweeps:
        raise ResultFileError(
            results_dir, "no run files (*.h5 of kind run) and no sweep manifest found"
        )
    if not runs or (sweeps and sweeps[0][1] == results_dir):  # a sweep folder on its own
        written = [f for name, folder in sweeps for f in sweep_report(folder, name, out_dir)]
        return {"rows": [], "claims": [], "figures": written, "n_sweeps": len(sweeps)}
    limits = load_limits(results_dir)
    evals = load_model_evals(results_dir)
    written = write_figures(runs, evals, out_dir)
    written += [f for name, folder in sweeps for f in sweep_report(folder, name, out_dir)]
    manifests = {name: read_manifest(folder) for name, folder in sweeps}
    out = write_tables(runs, evals, limits, out_dir, manifests, results_dir)
    return {**out, "figures": written, "n_sweeps": len(sweeps)}


__all__ = ["make_report", "write_figures", "write_tables"]
