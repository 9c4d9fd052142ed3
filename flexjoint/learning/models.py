"""The model HDF5 file: learned laws stored as data (never pickles).

Layout: root attrs kind='model', schema_version=1, primary_structure; /models/<name> one group
per law (attr model = 'gp' | 'nn'; GP: X, Y, alpha, lengthscales, signal_variance, noise,
y_mean, y_std + kernel attrs; NN: net<i>/{x_mean, x_scale, W1, b1, W2, b2, y_mean, y_scale});
/evaluation (optional): the learning-curve table and per-sample test errors; /provenance attrs.

Names used by ``train``: ``gp_full``, ``nn_full``, ``gp_per_joint``, ``nn_per_joint``;
:func:`load_law` resolves the short names ``gp`` / ``nn`` to the primary structure.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..io.h5 import (
    FileFormatError,
    atomic_h5,
    open_checked,
    read_dict_attrs,
    read_group,
    write_group,
)
from .gp_file import gp_from_h5, gp_to_h5
from .gp_law import GPLaw
from .nn import NNLaw, nn_from_h5, nn_to_h5

KIND = "model"


def write_model(
    path: str | Path,
    models: dict[str, Any],
    provenance: dict[str, Any] | None = None,
    evaluation: dict[str, np.ndarray] | None = None,
    primary_structure: str = "full",
    replace_ok=None,
) -> None:
    """Write laws (name -> GPLaw | NNLaw) atomically. ``evaluation``: name -> array (or str)
    stored under /evaluation. ``replace_ok``: see :func:`flexjoint.io.h5.atomic_h5`."""
    with atomic_h5(path, KIND, replace_ok) as f:
        f.attrs["primary_structure"] = primary_structure
        g = f.create_group("models")
        for name, law in models.items():
            h = g.create_group(name)
            if isinstance(law, GPLaw):
                gp_to_h5(h, law)
            elif isinstance(law, NNLaw):
                nn_to_h5(h, law)
            else:
                raise TypeError(f"model {name}: cannot store a {type(law).__name__}")
        if evaluation:
            write_group(f, "evaluation", evaluation)
        write_group(f, "provenance", provenance or {})


def read_model(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """-> (name -> law, info) with info keys primary_structure, provenance, evaluation.
    Raises FileFormatError (one line) for missing / corrupt / other-kind / other-version
    files."""
    with open_checked(path, KIND) as f:
        models: dict[str, Any] = {}
        for name in f["models"].keys():
            h = f["models"][name]
            kind = h.attrs["model"]
            kind = kind.decode() if isinstance(kind, bytes) else str(kind)
            if kind in ("gp", "nn"):
                try:
                    models[name] = gp_from_h5(h) if kind == "gp" else nn_from_h5(h)
                except ValueError as e:
                    raise FileFormatError(path, f"model {name}: {e}") from None
            else:
                raise FileFormatError(
                    path, f"model {name}: found model type {kind!r}, expected 'gp' or 'nn'"
                )
        ps = f.attrs.get("primary_structure", "full")
        info: dict[str, Any] = {
            "primary_structure": ps.decode() if isinstance(ps, bytes) else str(ps),
            "provenance": read_dict_attrs(f["provenance"]) if "provenance" in f else {},
        }
        if "evaluation" in f:
            info["evaluation"] = read_group(f["evaluation"])
    return models, info


def load_law(
    path: str | Path,
    name: str = "gp",
    n_points: int | None = None,
    max_points: int | None = None,
    subset_seed: int | None = None,
    sparse: int | None = None,
):
    """One law from a model file, ready for a predictor.

    name: a stored name (``gp_full`` ...) or ``gp`` / ``nn`` for the primary structure;
    n_points (GP only): keep the first n training points (fast refit, hyperparameters kept),
    or, with subset_seed, n of them drawn at random (numpy Generator of that seed);
    max_points (GP only): number of parameter slots (e.g. OnlineConfig.max_points);
    sparse (GP only): a subset-of-regressors GP on that many inducing points (after
    n_points)."""
    models, info = read_model(path)
    key = name if name in models else f"{name}_{info['primary_structure']}"
    if key not in models:
        raise FileFormatError(path, f"no model {name!r}; found {', '.join(sorted(models))}")
    law = models[key]
    if isinstance(law, GPLaw):
        if n_points is not None:
            low = 0 if law.prior is not None else 1
            if not low <= n_points <= law.n_points:
                raise FileFormatError(
                    path,
                    f"n_points must be in {low}..{law.n_points} (the "
                    f"model's training points), got {n_points}",
                )
            if subset_seed is None:
                law = law.first(n_points)
            else:
                rng = np.random.default_rng(np.random.SeedSequence([int(subset_seed), 11]))
                idx = np.sort(rng.choice(law.n_points, size=n_points, replace=False))
                law = law.with_data(law.X[idx], law.Y[idx])
        if sparse is not None:
            if not 1 <= sparse <= law.n_points:
                raise FileFormatError(
                    path,
                    f"sparse must be in 1..{law.n_points} (the model's training points), "
                    f"got {sparse}",
                )
            law = law.sparse(sparse)
        if max_points is not None:
            if max_points < law.n_points:
                raise FileFormatError(
                    path,
                    f"max_points {max_points} is below the model's {law.n_points} training points",
                )
            law = law.resized(max_points)
    elif n_points is not None or max_points is not None or subset_seed is not None:
        raise FileFormatError(path, f"model {key}: n_points / max_points apply to GP models only")
    return law


__all__ = ["write_model", "read_model", "load_law", "FileFormatError"]
