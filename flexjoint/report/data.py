"""What the report reads: run files, limits files and the model files' GP-vs-NN evaluation.

Everything comes from HDF5 files; nothing is re-run. A file that is not of the expected kind
is skipped (said through ``echo`` for run files), so one foreign file never stops a report.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..experiments.results import ResultFileError, RunResult, read_run, stored_law
from ..io.h5 import FileFormatError
from ..limits.store import limits_digest


def _run_files(results_dir: Path) -> list[Path]:
    """The *.h5 files of a results folder but its manifest (and hidden temporaries)."""
    return sorted(
        p
        for p in results_dir.glob("*.h5")
        if not p.name.startswith(".") and p.name != "manifest.h5"
    )


def load_runs(results_dir: Path, echo: Callable[[str], None] = print) -> list[RunResult]:
    runs = []
    for p in _run_files(results_dir):
        try:
            r = read_run(p)
        except ResultFileError as e:
            echo(f"skip    {e}")
            continue
        r.extra["_file"] = str(p)
        runs.append(r)
    return runs


def load_limits(results_dir: Path) -> dict[str, dict]:
    """limits key -> limits summary (from limits/*.h5), if any. The key is the digest of what
    the limits depend on (robot, case, torque bound: :func:`limits_key`), so a run is matched
    with the limits of its own robot and case, never with another arm's."""
    out: dict[str, dict] = {}
    d = results_dir / "limits"
    if not d.is_dir():
        return out
    from ..limits.results import LimitsError
    from ..limits.store import read_limits

    for p in sorted(d.glob("*.h5")):
        try:
            lim = read_limits(p)
        except LimitsError:  # a foreign file must not stop the report
            continue
        text = str(lim.get("provenance", {}).get("config_text", ""))
        if text:
            out[limits_digest(text)] = lim.get("summary", {})
    return out


def limits_key(run: RunResult) -> str:
    """The limits key of a run (see :func:`load_limits`)."""
    return limits_digest(str(run.provenance.get("config", "")))


def min_settling(limits: dict, case: str, tol: float) -> float | None:
    """Minimum settling time [s] at ``tol`` of the limits under key ``case`` (a
    :func:`limits_key`), if any."""
    from ..limits.command import min_settling_at

    s = limits.get(case)
    if not s:
        return None
    v = min_settling_at(s, tol)
    return None if math.isnan(v) else v


def read_evaluation(path: Path) -> dict:
    """GP-vs-NN evaluation stored in a model file (flexjoint train): the learning curve of the
    primary structure and the per-sample test errors along the exciting test trajectory."""
    import yaml

    from ..learning.models import read_model

    models, info = read_model(path)
    ev = info.get("evaluation", {})
    prim = info.get("primary_structure", "full")
    prov = info.get("provenance", {})
    # the plant the data came from (older files: the law in their stored config)
    plant = str(prov.get("plant") or stored_law(str(prov.get("config", ""))))
    try:
        cfg_text = yaml.safe_load(str(prov.get("config", ""))) or {}
        prior = "prior" in (cfg_text.get("train") or {})
    except (yaml.YAMLError, AttributeError):
        prior = False
    struct = np.array(
        [
            s.decode() if isinstance(s, bytes) else str(s)
            for s in np.atleast_1d(ev.get("curve_structure", []))
        ]
    )
    out: dict[str, Any] = {"structure": prim, "curve": [], "plant": plant, "prior": prior}
    sizes = np.atleast_1d(ev.get("curve_size", []))
    for i, n in enumerate(sizes):
        out["curve"].append(
            {
                "n": int(n),
                "structure": str(struct[i]) if struct.size else prim,
                "gp_rmse": float(np.atleast_1d(ev["curve_gp_rmse_norm"])[i]),
                "nn_rmse": float(np.atleast_1d(ev["curve_nn_rmse_norm"])[i]),
            }
        )
    sel = [c for c in out["curve"] if c["structure"] == prim]
    out["sizes"] = np.array([c["n"] for c in sel])
    out["gp_rmse"] = np.array([c["gp_rmse"] for c in sel])
    out["nn_rmse"] = np.array([c["nn_rmse"] for c in sel])
    for k in ("gp", "nn"):
        key = f"err_{k}_{prim}"
        if key in ev:
            out[f"{k}_err"] = np.asarray(ev[key])
            out[f"{k}_err_rmse"] = np.asarray(ev[f"rmse_{k}_{prim}"])
    t = np.asarray(ev.get("test_t", []), dtype=float)
    if "gp_err" in out:
        m = out["gp_err"].shape[0]
        out["t"] = t if t.size == m else np.arange(m, dtype=float)
    gp = models.get(f"gp_{prim}")
    out["n_train"] = int(getattr(gp, "n_points", 0) or 0) if gp is not None else 0
    return out


def load_model_evals(results_dir: Path) -> list[dict]:
    d = results_dir / "models"
    if not d.is_dir():
        return []
    out = []
    for p in sorted(d.glob("*.h5")):
        try:
            ev = read_evaluation(p)
        except (FileFormatError, KeyError, IndexError):  # not a model file: the report goes on
            continue
        ev["name"] = p.stem
        out.append(ev)
    return out


def load_dataset_coverage(results_dir: Path) -> list[dict[str, Any]]:
    """One row per dataset file under ``data/`` and joint: the plant law, the deflection and
    elastic-torque range of its training points (``/coverage`` of the file; older files:
    computed from ``/points``)."""
    from ..experiments.results import stored_law
    from ..learning.dataset_file import coverage, read_dataset

    d = results_dir / "data"
    rows: list[dict[str, Any]] = []
    for p in sorted(d.glob("*.h5")) if d.is_dir() else []:
        try:
            ds, prov = read_dataset(p)
        except FileFormatError:
            continue
        cov = coverage(ds)
        if "all_z_min" not in cov:
            continue
        plant = str(prov.get("plant") or stored_law(str(prov.get("config", ""))))
        for j in range(ds.X.shape[1]):
            rows.append(
                {
                    "dataset": p.stem,
                    "plant": plant,
                    "joint": j + 1,
                    "points": len(ds.train()),
                    "z_min": float(cov["all_z_min"][j]),
                    "z_max": float(cov["all_z_max"][j]),
                    "psi_min": float(cov["all_psi_min"][j]),
                    "psi_max": float(cov["all_psi_max"][j]),
                }
            )
    return rows


__all__ = [
    "load_dataset_coverage",
    "load_runs",
    "load_limits",
    "load_model_evals",
    "read_evaluation",
    "min_settling",
]
