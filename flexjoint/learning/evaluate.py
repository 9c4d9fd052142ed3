"""Prediction error of learned laws (report figs. 5-6) and learning curves GP vs NN.

* :func:`evaluate`: per-sample error e = psi_hat(z) - psi_true(z) (m, n) [Nm] of each model
  along the held-out test trajectories, RMSE per joint, its norm and the relative RMSE.
* :func:`learning_curve`: GP and NN fitted on nested random subsets of the training set of
  each size, for each structure (``full``, ``per_joint``), evaluated on the test set.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..config.learning import TrainConfig
from .dataset import Dataset


@dataclass(frozen=True)
class Evaluation:
    """err (m, n) [Nm] = prediction - truth; rmse (n,) [Nm]; rmse_norm = ||rmse|| [Nm];
    relative = ||rmse|| / ||rms psi_true||; max_abs [Nm]."""

    err: np.ndarray
    rmse: np.ndarray
    rmse_norm: float
    relative: float
    max_abs: float


def prediction_error(law, X: np.ndarray, truth: np.ndarray) -> Evaluation:
    """Evaluate ``law.numpy`` at X (m, n) against truth (m, n)."""
    err = np.asarray(law.numpy(X)) - truth
    rmse = np.sqrt(np.mean(err**2, axis=0))
    rms_t = np.sqrt(np.mean(np.asarray(truth) ** 2, axis=0))
    return Evaluation(
        err=err,
        rmse=rmse,
        rmse_norm=float(np.linalg.norm(rmse)),
        relative=float(np.linalg.norm(rmse) / max(float(np.linalg.norm(rms_t)), 1e-300)),
        max_abs=float(np.abs(err).max()) if err.size else 0.0,
    )


def evaluate(
    models: dict[str, Any], test: Dataset, against: str = "psi_true"
) -> dict[str, Evaluation]:
    """name -> Evaluation on the test set, against the true psi (``psi_true``, default) or the
    labels (``labels``)."""
    truth = test.psi_true if against == "psi_true" else test.Y
    return {name: prediction_error(law, test.X, truth) for name, law in models.items()}


def learning_curve(
    train: Dataset, test: Dataset, sizes, cfg: TrainConfig, structures=None, progress=None
) -> list[dict[str, Any]]:
    """Rows {size, structure, gp_rmse (n,), gp_rmse_norm, gp_relative, nn_rmse, nn_rmse_norm,
    nn_relative, gp_fit_s, nn_fit_s} for each size (<= len(train); larger ones are skipped)
    and structure. Subsets are the first ``size`` points of one seeded permutation (nested).
    ``progress``: optional callable(str) for status lines."""
    from ..model.laws import law_from_config
    from .gp_law import fit_gp
    from .nn import fit_nn

    prior = law_from_config(cfg.prior) if cfg.prior is not None else None
    structures = cfg.structures if structures is None else list(structures)
    perm = np.random.default_rng(cfg.seed).permutation(len(train))
    rows = []
    for size in sorted({int(s) for s in sizes}):
        if size > len(train):
            if progress:
                progress(f"size {size}: skipped, the training set has {len(train)} points")
            continue
        sub = train.subset(perm[:size])
        for st in structures:
            t0 = time.perf_counter()
            gp = fit_gp(sub.X, sub.Y, cfg.gp, st, seed=cfg.seed, prior=prior)
            t1 = time.perf_counter()
            nn = fit_nn(sub.X, sub.Y, cfg.nn, st, seed=cfg.seed, prior=prior)
            t2 = time.perf_counter()
            ev = evaluate({"gp": gp, "nn": nn}, test)
            rows.append(
                {
                    "size": size,
                    "structure": st,
                    "gp_rmse": ev["gp"].rmse,
                    "gp_rmse_norm": ev["gp"].rmse_norm,
                    "gp_relative": ev["gp"].relative,
                    "nn_rmse": ev["nn"].rmse,
                    "nn_rmse_norm": ev["nn"].rmse_norm,
                    "nn_relative": ev["nn"].relative,
                    "gp_fit_s": t1 - t0,
                    "nn_fit_s": t2 - t1,
                }
            )
            if progress:
                progress(
                    f"size {size:4d} {st:9s}: GP RMSE {ev['gp'].rmse_norm:.3g} Nm, "
                    f"NN RMSE {ev['nn'].rmse_norm:.3g} Nm"
                )
    return rows


def curve_arrays(rows: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """The learning-curve rows as columns for HDF5 (structure as bytes)."""
    if not rows:
        return {}
    out = {
        "size": np.array([r["size"] for r in rows], dtype=np.int64),
        "structure": np.array([r["structure"].encode() for r in rows]),
    }
    for k in ("gp_rmse", "nn_rmse"):
        out[k] = np.vstack([r[k] for r in rows])
    for k in ("gp_rmse_norm", "nn_rmse_norm", "gp_relative", "nn_relative", "gp_fit_s", "nn_fit_s"):
        out[k] = np.array([r[k] for r in rows], dtype=float)
    return out


__all__ = ["Evaluation", "evaluate", "prediction_error", "learning_curve", "curve_arrays"]
