"""The whole ``collect`` and ``train`` jobs behind the CLI (thin wrappers call these).

* :func:`collect`: config -> excitation of the true plant -> dataset HDF5 file.
* :func:`train`: config + dataset -> GP and NN (each structure) -> model HDF5 file, with the
  test-set errors and the GP-vs-NN learning-curve table stored in /evaluation.

Both return a JSON-friendly summary dict and print a short report with rich unless ``quiet``.
Config problems raise :class:`~flexjoint.config.ConfigError`; bad dataset files raise
:class:`~flexjoint.io.h5.FileFormatError` (a ValueError); nothing is written then.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Any

import numpy as np


def _console(quiet: bool, console=None):
    if quiet:
        return None
    if console is not None:
        return console
    from rich.console import Console

    return Console()


def _listify(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, dict):
        return {k: _listify(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_listify(x) for x in v]
    return v


def _ranges(cov: dict, tag: str, key: str, fmt: str) -> str:
    lo, hi = cov[f"{tag}_{key}_min"], cov[f"{tag}_{key}_max"]
    return " ".join(f"[{a:{fmt}}, {b:{fmt}}]" for a, b in zip(lo, hi))


def _print_collect(con: Any, ds: Any, max_z: dict, out_path: Any, elapsed: float) -> None:
    from rich.table import Table

    from .dataset_file import coverage

    cov = coverage(ds)
    tab = Table(title="dataset (ranges per joint)")
    for c in (
        "source",
        "points",
        "z range [rad]",
        "psi range [Nm]",
        "label err (rel. RMS)",
        "misaligned (rel.)",
    ):
        tab.add_column(c)
    for tag, cnt in ds.counts().items():
        lc = ds.label_check.get(tag, {})
        tab.add_row(
            tag,
            str(cnt),
            _ranges(cov, tag, "z", ".3f"),
            _ranges(cov, tag, "psi", ".1f"),
            f"{lc.get('relative', float('nan')):.2e}",
            f"{lc.get('relative_misaligned', float('nan')):.3f}",
        )
    con.print(tab)
    con.print(f"wrote {out_path} in {elapsed:.1f} s")


def _print_train(
    con: Any, rows: list, ev: dict, n_train: int, out_path: Any, elapsed: float
) -> None:
    from rich.table import Table

    tab = Table(title="test-set RMSE of psi [Nm]: GP vs NN")
    for c in ("points", "structure", "GP RMSE", "NN RMSE", "GP rel.", "NN rel."):
        tab.add_column(c, justify="right")
    for r in rows:
        tab.add_row(
            str(r["size"]),
            r["structure"],
            f"{r['gp_rmse_norm']:.3g}",
            f"{r['nn_rmse_norm']:.3g}",
            f"{r['gp_relative']:.2e}",
            f"{r['nn_relative']:.2e}",
        )
    con.print(tab)
    for k, e in ev.items():
        con.print(
            f"  {k:13s} (all {n_train} points): RMSE per joint "
            f"{' '.join(f'{v:.3g}' for v in e.rmse)} Nm, relative {e.relative:.2e}"
        )
    con.print(f"wrote {out_path} in {elapsed:.1f} s")


def collect(
    config_path: str | Path,
    out_path: str | Path,
    overrides=(),
    quiet: bool = False,
    console=None,
    replace_ok=None,
) -> dict[str, Any]:
    """Run the collect config on the true plant and write the dataset file ``out_path``.

    Returns {out, name, seed, n_train, n_test, counts, label_check (per source: relative,
    rms_error, relative_misaligned), max_abs_z (per source, (n,) rad), elapsed_s}."""
    from ..config.learning import load_collect_config
    from ..io.provenance import provenance
    from ..model import build_robot
    from .dataset import PlantDiverged, collect_dataset
    from .dataset_file import write_dataset

    t0 = time.perf_counter()
    loaded = load_collect_config(config_path, overrides)
    cfg = loaded.section
    con = _console(quiet, console)
    robot = build_robot(loaded.robot)
    if con:
        con.print(
            f"[bold]collect[/bold] {loaded.name}: seed {cfg.seed}, dt {cfg.dt:g} s, "
            f"plant {cfg.plant_integrator} x{cfg.plant_substeps}"
        )
    try:
        ds = collect_dataset(cfg, robot)
    except PlantDiverged as e:
        raise loaded.error(
            f"collect.{e.source}.amplitude",
            "the plant diverged (non-finite state) under this excitation; lower the "
            "amplitude, or dt / raise plant_substeps",
        ) from None
    prov = provenance(
        {
            "config": loaded.text,
            "config_source": loaded.source,
            "config_digest": hashlib.sha256(loaded.text.encode()).hexdigest(),
            "name": loaded.name,
            "seed": cfg.seed,
            "command": "collect",
            "plant": loaded.robot.elastic.law,
        }
    )
    write_dataset(out_path, ds, prov, replace_ok=replace_ok)
    n = robot.n
    max_z = {}
    for tag in ds.counts():
        sub = ds.select(tag)
        max_z[tag] = np.abs(sub.X).max(axis=0) if len(sub) else np.zeros(n)
    checks = {
        k: {
            "relative": v["relative"],
            "rms_error": v["rms_error"],
            "relative_misaligned": v["relative_misaligned"],
        }
        for k, v in ds.label_check.items()
    }
    summary = {
        "out": str(out_path),
        "name": loaded.name,
        "seed": cfg.seed,
        "n_train": len(ds.train()),
        "n_test": len(ds.test()),
        "counts": ds.counts(),
        "label_check": checks,
        "max_abs_z": max_z,
        "elapsed_s": time.perf_counter() - t0,
    }
    if con:
        _print_collect(con, ds, max_z, out_path, summary["elapsed_s"])
    return _listify(summary)


def train(
    config_path: str | Path,
    data_path: str | Path,
    out_path: str | Path,
    overrides=(),
    quiet: bool = False,
    console=None,
    replace_ok=None,
) -> dict[str, Any]:
    """(Long: the whole job, checks to file, in order.) Fit GP and NN for each structure on
    the dataset's training points, evaluate them on
    its held-out test points, run the learning curve and write the model file ``out_path``.

    Returns {out, name, primary_structure, n_train, n_test, models: {name: {rmse (n,),
    rmse_norm, relative, max_abs}}, table: learning-curve rows, elapsed_s}."""
    from ..config.experiment import stored_law
    from ..config.learning import load_train_config
    from ..io.h5 import FileFormatError
    from ..io.provenance import provenance
    from .dataset_file import read_dataset
    from .evaluate import curve_arrays, evaluate, learning_curve
    from .gp_law import fit_gp
    from .models import write_model
    from .nn import fit_nn

    t0 = time.perf_counter()
    loaded = load_train_config(config_path, overrides)
    cfg = loaded.section
    ds, dprov = read_dataset(data_path)
    train_ds, test_ds = ds.train(), ds.test()
    if ds.X.shape[1] != loaded.robot.n_links:
        raise FileFormatError(
            data_path,
            f"holds {ds.X.shape[1]}-joint data but the train config's robot has "
            f"{loaded.robot.n_links} links",
        )
    if len(train_ds) == 0:
        raise FileFormatError(data_path, "the dataset has no training points")
    if len(test_ds) == 0:
        raise FileFormatError(
            data_path, "the dataset has no test points (set collect.test.n_trajectories >= 1)"
        )
    if len(train_ds) > cfg.max_points:
        raise FileFormatError(
            data_path, f"{len(train_ds)} training points exceed train.max_points = {cfg.max_points}"
        )
    con = _console(quiet, console)
    if con:
        con.print(
            f"[bold]train[/bold] {loaded.name}: {len(train_ds)} training points, "
            f"{len(test_ds)} test points, structures {', '.join(cfg.structures)}"
        )
    from ..model.laws import law_from_config

    prior = law_from_config(cfg.prior) if cfg.prior is not None else None
    models: dict[str, Any] = {}
    fit_s = {}
    for st in cfg.structures:
        t1 = time.perf_counter()
        # tight slots (one per training point): the cheapest expression for offline use;
        # load_law(..., max_points=M) gives the online learner its room to grow
        models[f"gp_{st}"] = fit_gp(train_ds.X, train_ds.Y, cfg.gp, st, seed=cfg.seed, prior=prior)
        t2 = time.perf_counter()
        models[f"nn_{st}"] = fit_nn(train_ds.X, train_ds.Y, cfg.nn, st, seed=cfg.seed, prior=prior)
        fit_s[f"gp_{st}"], fit_s[f"nn_{st}"] = t2 - t1, time.perf_counter() - t2
    ev = evaluate(models, test_ds)
    rows = learning_curve(
        train_ds,
        test_ds,
        cfg.size_list,
        cfg,
        progress=(lambda s: con.print("  " + s)) if con else None,
    )
    evaluation: dict[str, Any] = {
        "test_X": test_ds.X,
        "test_psi_true": test_ds.psi_true,
        "test_t": test_ds.t,
        "test_traj": test_ds.traj,
    }
    for name, e in ev.items():
        evaluation[f"err_{name}"] = e.err
        evaluation[f"rmse_{name}"] = e.rmse
    for k, v in curve_arrays(rows).items():
        evaluation[f"curve_{k}"] = v
    prov = provenance(
        {
            "config": loaded.text,
            "config_source": loaded.source,
            "config_digest": hashlib.sha256(loaded.text.encode()).hexdigest(),
            "name": loaded.name,
            "seed": cfg.seed,
            "command": "train",
            "dataset": str(data_path),
            "dataset_config_digest": str(dprov.get("config_digest", "")),
            "dataset_seed": dprov.get("seed", ""),
            "plant": str(dprov.get("plant") or stored_law(str(dprov.get("config", "")))),
        }
    )
    write_model(
        out_path, models, prov, evaluation, primary_structure=cfg.structure, replace_ok=replace_ok
    )
    summary = {
        "out": str(out_path),
        "name": loaded.name,
        "primary_structure": cfg.structure,
        "n_train": len(train_ds),
        "n_test": len(test_ds),
        "models": {
            k: {
                "rmse": e.rmse,
                "rmse_norm": e.rmse_norm,
                "relative": e.relative,
                "max_abs": e.max_abs,
                "fit_s": fit_s[k],
            }
            for k, e in ev.items()
        },
        "table": rows,
        "elapsed_s": time.perf_counter() - t0,
    }
    if con:
        _print_train(con, rows, ev, len(train_ds), out_path, summary["elapsed_s"])
    return _listify(summary)


def config_digest(config_path: str | Path, kind: str, overrides=()) -> str:
    """SHA-256 of the resolved config text that ``collect`` (kind 'dataset') or ``train``
    (kind 'model') would store."""
    from ..config.learning import load_collect_config, load_train_config

    load = load_collect_config if kind == "dataset" else load_train_config
    return hashlib.sha256(load(config_path, overrides).text.encode()).hexdigest()


def is_current(
    out: str | Path,
    config_path: str | Path,
    kind: str,
    data: str | Path | None = None,
    overrides=(),
) -> bool:
    """True when ``out`` is a readable file of ``kind`` ('dataset' | 'model') written from
    the same resolved config (and, for a model, from a dataset of the same config as ``data``
    now holds). Any problem (missing, corrupt, other schema, bad config) means False."""
    from ..config import ConfigError
    from ..io.h5 import FileFormatError, read_provenance

    if kind not in ("dataset", "model"):
        raise ValueError(f"kind must be 'dataset' or 'model', got {kind!r}")
    try:
        prov = read_provenance(out, kind)
        if prov.get("config_digest") != config_digest(config_path, kind, overrides):
            return False
        if kind == "model" and data is not None:
            dprov = read_provenance(data, "dataset")
            if str(dprov.get("config_digest", "")) != str(prov.get("dataset_config_digest")):
                return False
        return True
    except (ConfigError, FileFormatError, OSError, KeyError):
        return False


__all__ = ["collect", "train", "is_current", "config_digest"]
