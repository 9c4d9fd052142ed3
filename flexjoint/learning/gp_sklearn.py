"""The scikit-learn side of the GP (report sec. 4.1): the kernel, the fit by marginal
likelihood (one ``GaussianProcessRegressor`` per output, or one for all with ``shared``), its
export to plain arrays (:class:`~flexjoint.learning.gp.GPData`) and scikit-learn's own
prediction for comparisons. :mod:`flexjoint.learning.gp` holds the model itself (GPData, the
numpy mean and variance, the refit with fixed hyperparameters)."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ..config.learning import GPConfig
from .gp import STRUCTURES, GPData, input_dims


def sk_kernel(
    kernel: str,
    d: int,
    lengthscale,
    signal_variance: float,
    noise: float,
    ls_bounds,
    sv_bounds,
    noise_bounds,
    ard: bool = True,
):
    """The scikit-learn kernel s2 * (RBF | Matern) + White."""
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel

    ls = np.asarray(lengthscale, dtype=float).reshape(-1)
    ls = np.broadcast_to(ls, (d,)).copy() if ard else ls[:1].copy()
    ls_arg: Any = ls if ls.size > 1 else float(ls[0])
    lb = tuple(float(b) for b in ls_bounds)
    if kernel == "rbf":
        base = RBF(length_scale=ls_arg, length_scale_bounds=lb)
    else:
        base = Matern(
            length_scale=ls_arg, length_scale_bounds=lb, nu=1.5 if kernel == "matern32" else 2.5
        )
    return ConstantKernel(
        float(signal_variance), tuple(float(b) for b in sv_bounds)
    ) * base + WhiteKernel(float(noise), tuple(float(b) for b in noise_bounds))


def fit_sklearn(
    X: np.ndarray,
    Y: np.ndarray,
    cfg: GPConfig,
    structure: str = "full",
    seed: int = 0,
    init: GPData | None = None,
    n_restarts: int | None = None,
):
    """Fit one GaussianProcessRegressor per output (``shared``: one for all outputs, on the
    (m, n) targets). X, Y (m, n). ``init``: start the hyperparameter search from an existing
    GP's values. Returns the list of n regressors (shared: of one)."""
    from sklearn.gaussian_process import GaussianProcessRegressor

    if structure not in STRUCTURES:
        raise ValueError(f"structure must be one of {', '.join(STRUCTURES)}, got {structure!r}")
    X = np.atleast_2d(np.asarray(X, dtype=float))
    Y = np.atleast_2d(np.asarray(Y, dtype=float))
    n = X.shape[1]
    d = input_dims(structure, n)
    rng = np.random.default_rng(seed)
    models = []
    for j in range(1 if structure == "shared" else n):
        if init is None:
            kern = sk_kernel(
                cfg.kernel,
                d,
                cfg.lengthscale,
                cfg.signal_variance,
                cfg.noise,
                cfg.lengthscale_bounds,
                cfg.signal_variance_bounds,
                cfg.noise_bounds,
                cfg.ard,
            )
        else:
            clip = lambda v, b: float(np.clip(v, b[0], b[1]))  # noqa: E731
            kern = sk_kernel(
                init.kernel,
                d,
                np.clip(init.lengthscales[j], *init.lengthscale_bounds),
                clip(init.signal_variance[j], init.signal_variance_bounds),
                clip(init.noise[j], init.noise_bounds),
                init.lengthscale_bounds,
                init.signal_variance_bounds,
                init.noise_bounds,
                ard=init.ard,
            )
        gpr = GaussianProcessRegressor(
            kernel=kern,
            alpha=cfg.jitter,
            normalize_y=cfg.normalize_y,
            n_restarts_optimizer=cfg.n_restarts if n_restarts is None else n_restarts,
            random_state=int(rng.integers(2**31 - 1)),
        )
        Xi = X[:, [j]] if structure == "per_joint" else X
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # hyperparameters at a bound are expected here
            gpr.fit(Xi, Y if structure == "shared" else Y[:, j])
        models.append(gpr)
    return models


def export_sklearn(models, X: np.ndarray, Y: np.ndarray, cfg: GPConfig, structure: str) -> GPData:
    """Plain-data export of fitted regressors (from :func:`fit_sklearn`)."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    Y = np.atleast_2d(np.asarray(Y, dtype=float))
    n = X.shape[1]
    d = input_dims(structure, n)
    ls = np.empty((n, d))
    sv, noise, mean, std = (np.empty(n) for _ in range(4))
    alpha = np.empty((X.shape[0], n))
    kernel: str = cfg.kernel
    shared = structure == "shared"
    for j in range(n):
        g = models[0 if shared else j]
        k = g.kernel_
        sv[j] = k.k1.k1.constant_value
        ls[j] = np.broadcast_to(np.asarray(k.k1.k2.length_scale, dtype=float), (d,))
        noise[j] = k.k2.noise_level
        name = (
            "rbf"
            if k.k1.k2.__class__.__name__ == "RBF"
            else ("matern32" if abs(k.k1.k2.nu - 1.5) < 1e-12 else "matern52")
        )
        kernel = name
        c = j if shared else 0  # (a shared model's column j)
        alpha[:, j] = np.asarray(g.alpha_).reshape(X.shape[0], -1)[:, c]
        mean[j] = float(np.asarray(g._y_train_mean).reshape(-1)[c]) if cfg.normalize_y else 0.0
        std[j] = float(np.asarray(g._y_train_std).reshape(-1)[c]) if cfg.normalize_y else 1.0
    return GPData(
        structure=structure,
        kernel=kernel,
        X=X.copy(),
        Y=Y.copy(),
        alpha=alpha,
        lengthscales=ls,
        signal_variance=sv,
        noise=noise,
        y_mean=mean,
        y_std=std,
        jitter=float(cfg.jitter),
        normalize_y=bool(cfg.normalize_y),
        lengthscale_bounds=tuple(cfg.lengthscale_bounds),
        signal_variance_bounds=tuple(cfg.signal_variance_bounds),
        noise_bounds=tuple(cfg.noise_bounds),
        ard=bool(cfg.ard),
    )


def sklearn_predict(models, structure: str, Z: np.ndarray) -> np.ndarray:
    """scikit-learn's own prediction (k, n) at Z (k, n), for comparisons."""
    Z = np.atleast_2d(np.asarray(Z, dtype=float))
    if structure == "shared":
        return np.asarray(models[0].predict(Z)).reshape(Z.shape[0], -1)
    cols = [g.predict(Z[:, [j]] if structure == "per_joint" else Z) for j, g in enumerate(models)]
    return np.column_stack(cols)


__all__ = ["sk_kernel", "fit_sklearn", "export_sklearn", "sklearn_predict"]
