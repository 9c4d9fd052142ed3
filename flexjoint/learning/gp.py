"""Gaussian-process model of the elastic torque and its CasADi export (report sec. 4.1).

Fit: one scikit-learn ``GaussianProcessRegressor`` per output joint, kernel

    k(x, x') = s2 * r(||(x - x') / l||) + noise * [x == x'],   r = RBF | Matern 3/2 | 5/2,

hyperparameters (ARD lengthscales l, signal variance s2, white-noise variance bounded below)
by marginal likelihood, targets optionally normalised (mean / std per output). Structures:
``full``: psi_j(z) from z in R^n (the report); ``per_joint``: psi_j(z_j) (report eq. 38).

Export (:class:`GPData`, plain arrays): training inputs X (m, n), labels Y (m, n), dual
weights alpha (m, n) (per output, normalised units), lengthscales (n, d), signal variance,
noise, jitter and the y normalisation. The posterior mean is

    psi_j(z) = y_std_j * sum_i alpha_ij s2_j r(||(z_j - X_i,j) / l_j||) + y_mean_j,

with z_j = z (full) or z_j (per_joint).

:class:`GPLaw` implements :class:`flexjoint.elastic.ElasticLaw`. ALL data (training inputs,
dual weights, lengthscales, signal variance, y normalisation) enter ``casadi(z, p)`` through
the parameter vector p of fixed size set by ``max_points`` slots; unused slots have weight 0
(and inputs 0), so a retrain (:meth:`GPLaw.with_data`, :meth:`GPLaw.refit`) changes only p,
never the expression or a solver built on it. To keep the expression short (it is evaluated
and differentiated at every prediction step of the NMPC) the numbers are folded:

    w_j = c / l_j  (c = 1/sqrt(2) for RBF, sqrt(3) Matern 3/2, sqrt(5) Matern 5/2),
    Xw_ij = X_i,j * w_j,   beta_ij = s2_j alpha_ij y_std_j,
    psi_j(z) = sum_i beta_ij rho(||z_j w_j - Xw_ij||) + y_mean_j,
    rho(r) = exp(-r^2) | (1 + r) exp(-r) | (1 + r + r^2 / 3) exp(-r),

about 8 operations per slot and output for n = 2 (5 for ``per_joint``). Layout of p
(M = max_points, d = n for ``full``, 1 for ``per_joint``):

    [ Xw_1 (M x d, row-major) | ... | Xw_n | beta_1 (M) | ... | beta_n | w (n x d) |
      y_mean (n) ]

:meth:`GPLaw.numpy` follows scikit-learn's order of operations exactly (it reproduces
``predict`` bit for bit); the CasADi expression sums in another order. A GP whose
hyperparameters sit at long lengthscales (a nearly linear psi, noise-free labels) has dual
weights that cancel strongly, and the two then differ by up to :func:`mean_rounding_bound`
(about 1e-10 relative to |psi| on the elastic data here).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..config.learning import GPConfig

KERNELS = ("rbf", "matern32", "matern52")
STRUCTURES = ("full", "per_joint")
# Matern's r = sqrt(r^2 + EPS_R2) keeps the derivative of r finite at r = 0 (z exactly at a
# training input or a masked slot); the value changes by O(EPS_R2) ~ 1e-30 relative.
EPS_R2 = 1.0e-30


@dataclass(frozen=True)
class GPData:
    """A fitted GP as plain numbers (see the module docstring). n outputs = n inputs joints.

    X (m, n) [rad]; Y (m, n) [Nm]; alpha (m, n); lengthscales (n, d) [rad]; signal_variance,
    noise, y_mean [Nm], y_std [Nm] (n,); jitter (scalar); bounds (2,) for re-optimisation."""

    structure: str
    kernel: str
    X: np.ndarray
    Y: np.ndarray
    alpha: np.ndarray
    lengthscales: np.ndarray
    signal_variance: np.ndarray
    noise: np.ndarray
    y_mean: np.ndarray
    y_std: np.ndarray
    jitter: float = 1.0e-10
    normalize_y: bool = True
    lengthscale_bounds: tuple = (1.0e-3, 1.0e3)
    signal_variance_bounds: tuple = (1.0e-3, 1.0e4)
    noise_bounds: tuple = (1.0e-6, 1.0)
    ard: bool = True

    @property
    def n(self) -> int:
        return int(self.X.shape[1])

    @property
    def m(self) -> int:
        return int(self.X.shape[0])

    @property
    def d(self) -> int:
        return self.n if self.structure == "full" else 1

    def inputs(self, j: int, Z: np.ndarray) -> np.ndarray:
        """The input columns of output j: Z (k, n) -> (k, d)."""
        return Z if self.structure == "full" else Z[:, [j]]


# ---------------------------------------------------------------------------------------------
# kernels in numpy
# ---------------------------------------------------------------------------------------------


def _corr(kernel: str, A: np.ndarray, B: np.ndarray, ls: np.ndarray) -> np.ndarray:
    """Correlation matrix r(||(a - b) / l||) (k, m) between rows of A (k, d), B (m, d)."""
    return _corr_scaled(kernel, A / ls, B / ls)


def _corr_scaled(kernel: str, As: np.ndarray, Bs: np.ndarray) -> np.ndarray:
    """Correlation matrix between rows of already scaled inputs As (k, d), Bs (m, d)."""
    from scipy.spatial.distance import cdist

    if kernel == "rbf":
        return np.exp(-0.5 * cdist(As, Bs, metric="sqeuclidean"))
    r = cdist(As, Bs, metric="euclidean")
    if kernel == "matern32":
        a = np.sqrt(3.0) * r
        return (1.0 + a) * np.exp(-a)
    a = np.sqrt(5.0) * r
    return (1.0 + a + a**2 / 3.0) * np.exp(-a)


def gp_mean_numpy(data: GPData, Z: np.ndarray) -> np.ndarray:
    """Posterior mean psi (k, n) [Nm] at Z (k, n) [rad]."""
    Z = np.atleast_2d(np.asarray(Z, dtype=float))
    out = np.empty((Z.shape[0], data.n))
    for j in range(data.n):
        K = data.signal_variance[j] * _corr(data.kernel, data.inputs(j, Z),
                                            data.inputs(j, data.X), data.lengthscales[j])
        out[:, j] = (K @ data.alpha[:, j]) * data.y_std[j] + data.y_mean[j]
    return out


def _normalisation(Y: np.ndarray, normalize: bool) -> tuple[np.ndarray, np.ndarray]:
    if not normalize:
        return np.zeros(Y.shape[1]), np.ones(Y.shape[1])
    mean = Y.mean(axis=0)
    std = Y.std(axis=0)
    std = np.where(std < 10 * np.finfo(float).eps, 1.0, std)  # as sklearn's _handle_zeros
    return mean, std


def solve_alpha(data: GPData, X: np.ndarray, Y: np.ndarray) -> GPData:
    """Fast refit with FIXED hyperparameters: new y normalisation and dual weights by one
    Cholesky solve per output, alpha_j = (s2 R + (noise + jitter) I)^-1 (y_j - mean) / std.
    X, Y (m, n). O(n m^3); about 1 ms for m = 100."""
    import scipy.linalg

    X = np.atleast_2d(np.asarray(X, dtype=float))
    Y = np.atleast_2d(np.asarray(Y, dtype=float))
    if X.shape != Y.shape or X.shape[1] != data.n:
        raise ValueError(f"X and Y must both be (m, {data.n}), got {X.shape} and {Y.shape}")
    if X.shape[0] == 0:
        raise ValueError("no training points")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise ValueError("training points must be finite")
    mean, std = _normalisation(Y, data.normalize_y)
    alpha = np.empty_like(Y)
    for j in range(data.n):
        Xi = data.inputs(j, X)
        K = data.signal_variance[j] * _corr(data.kernel, Xi, Xi, data.lengthscales[j])
        K[np.diag_indices_from(K)] += data.noise[j] + data.jitter
        c = scipy.linalg.cho_factor(K, lower=True, check_finite=False)
        alpha[:, j] = scipy.linalg.cho_solve(c, (Y[:, j] - mean[j]) / std[j],
                                             check_finite=False)
    return dataclasses.replace(data, X=X.copy(), Y=Y.copy(), alpha=alpha, y_mean=mean,
                               y_std=std)


def mean_rounding_bound(data: GPData, Z: np.ndarray) -> np.ndarray:
    """Worst-case rounding (k, n) [Nm] of the posterior-mean sum at Z (k, n):
    eps sum_i |s2 rho_i alpha_i| y_std (m + 8 + 4 r2_i), the dot product of m terms plus the
    relative error of each term (scaled squared distance r2_i, exp, folding). Two correct
    implementations that sum in different orders (scikit-learn's BLAS, CasADi's virtual
    machine) differ by less; it is large when the dual weights cancel (long lengthscales on
    nearly linear, noise-free data)."""
    Z = np.atleast_2d(np.asarray(Z, dtype=float))
    out = np.empty((Z.shape[0], data.n))
    for j in range(data.n):
        ls = data.lengthscales[j]
        Zi, Xi = data.inputs(j, Z) / ls, data.inputs(j, data.X) / ls
        R = _corr_scaled(data.kernel, Zi, Xi)
        from scipy.spatial.distance import cdist

        r2 = cdist(Zi, Xi, metric="sqeuclidean")
        terms = np.abs(data.signal_variance[j] * R * data.alpha[:, j]) * data.y_std[j]
        out[:, j] = (terms * (data.m + 8 + 4 * r2)).sum(axis=1)
    return np.finfo(float).eps * out


def log_marginal_likelihood(data: GPData) -> np.ndarray:
    """Log marginal likelihood (n,) of each output's GP on its own training data (normalised
    targets, as scikit-learn's ``log_marginal_likelihood_value_``)."""
    import scipy.linalg

    out = np.empty(data.n)
    for j in range(data.n):
        Xi = data.inputs(j, data.X)
        K = data.signal_variance[j] * _corr(data.kernel, Xi, Xi, data.lengthscales[j])
        K[np.diag_indices_from(K)] += data.noise[j] + data.jitter
        L = scipy.linalg.cholesky(K, lower=True)
        y = (data.Y[:, j] - data.y_mean[j]) / data.y_std[j]
        a = scipy.linalg.cho_solve((L, True), y)
        out[j] = -0.5 * y @ a - np.log(np.diag(L)).sum() - 0.5 * data.m * np.log(2 * np.pi)
    return out


# ---------------------------------------------------------------------------------------------
# scikit-learn fit and export
# ---------------------------------------------------------------------------------------------


def sk_kernel(kernel: str, d: int, lengthscale, signal_variance: float, noise: float,
              ls_bounds, sv_bounds, noise_bounds, ard: bool = True):
    """The scikit-learn kernel s2 * (RBF | Matern) + White."""
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel

    ls = np.asarray(lengthscale, dtype=float).reshape(-1)
    ls = np.broadcast_to(ls, (d,)).copy() if ard else ls[:1].copy()
    ls = ls if ls.size > 1 else float(ls[0])
    lb = tuple(float(b) for b in ls_bounds)
    if kernel == "rbf":
        base = RBF(length_scale=ls, length_scale_bounds=lb)
    else:
        base = Matern(length_scale=ls, length_scale_bounds=lb,
                      nu=1.5 if kernel == "matern32" else 2.5)
    return (ConstantKernel(float(signal_variance), tuple(float(b) for b in sv_bounds)) * base
            + WhiteKernel(float(noise), tuple(float(b) for b in noise_bounds)))


def fit_sklearn(X: np.ndarray, Y: np.ndarray, cfg: GPConfig, structure: str = "full",
                seed: int = 0, init: GPData | None = None, n_restarts: int | None = None):
    """Fit one GaussianProcessRegressor per output. X, Y (m, n). ``init``: start the
    hyperparameter search from an existing GP's values. Returns the list of n regressors."""
    from sklearn.gaussian_process import GaussianProcessRegressor

    if structure not in STRUCTURES:
        raise ValueError(f"structure must be one of {', '.join(STRUCTURES)}, got {structure!r}")
    X = np.atleast_2d(np.asarray(X, dtype=float))
    Y = np.atleast_2d(np.asarray(Y, dtype=float))
    n = X.shape[1]
    d = n if structure == "full" else 1
    rng = np.random.default_rng(seed)
    models = []
    for j in range(n):
        if init is None:
            kern = sk_kernel(cfg.kernel, d, cfg.lengthscale, cfg.signal_variance, cfg.noise,
                             cfg.lengthscale_bounds, cfg.signal_variance_bounds, cfg.noise_bounds,
                             cfg.ard)
        else:
            clip = lambda v, b: float(np.clip(v, b[0], b[1]))  # noqa: E731
            kern = sk_kernel(init.kernel, d,
                             np.clip(init.lengthscales[j], *init.lengthscale_bounds),
                             clip(init.signal_variance[j], init.signal_variance_bounds),
                             clip(init.noise[j], init.noise_bounds), init.lengthscale_bounds,
                             init.signal_variance_bounds, init.noise_bounds, ard=init.ard)
        gpr = GaussianProcessRegressor(
            kernel=kern, alpha=cfg.jitter, normalize_y=cfg.normalize_y,
            n_restarts_optimizer=cfg.n_restarts if n_restarts is None else n_restarts,
            random_state=int(rng.integers(2**31 - 1)))
        Xi = X if structure == "full" else X[:, [j]]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # hyperparameters at a bound are expected here
            gpr.fit(Xi, Y[:, j])
        models.append(gpr)
    return models


def export_sklearn(models, X: np.ndarray, Y: np.ndarray, cfg: GPConfig,
                   structure: str) -> GPData:
    """Plain-data export of fitted regressors (from :func:`fit_sklearn`)."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    Y = np.atleast_2d(np.asarray(Y, dtype=float))
    n = X.shape[1]
    d = n if structure == "full" else 1
    ls = np.empty((n, d))
    sv, noise, mean, std = (np.empty(n) for _ in range(4))
    alpha = np.empty((X.shape[0], n))
    kernel = None
    for j, g in enumerate(models):
        k = g.kernel_
        sv[j] = k.k1.k1.constant_value
        ls[j] = np.broadcast_to(np.asarray(k.k1.k2.length_scale, dtype=float), (d,))
        noise[j] = k.k2.noise_level
        name = "rbf" if k.k1.k2.__class__.__name__ == "RBF" else \
            ("matern32" if abs(k.k1.k2.nu - 1.5) < 1e-12 else "matern52")
        kernel = name
        alpha[:, j] = np.asarray(g.alpha_).reshape(-1)
        mean[j] = float(np.asarray(g._y_train_mean).reshape(-1)[0]) if cfg.normalize_y else 0.0
        std[j] = float(np.asarray(g._y_train_std).reshape(-1)[0]) if cfg.normalize_y else 1.0
    return GPData(structure=structure, kernel=kernel, X=X.copy(), Y=Y.copy(), alpha=alpha,
                  lengthscales=ls, signal_variance=sv, noise=noise, y_mean=mean, y_std=std,
                  jitter=float(cfg.jitter), normalize_y=bool(cfg.normalize_y),
                  lengthscale_bounds=tuple(cfg.lengthscale_bounds),
                  signal_variance_bounds=tuple(cfg.signal_variance_bounds),
                  noise_bounds=tuple(cfg.noise_bounds), ard=bool(cfg.ard))


def sklearn_predict(models, structure: str, Z: np.ndarray) -> np.ndarray:
    """scikit-learn's own prediction (k, n) at Z (k, n), for comparisons."""
    Z = np.atleast_2d(np.asarray(Z, dtype=float))
    cols = [g.predict(Z if structure == "full" else Z[:, [j]]) for j, g in enumerate(models)]
    return np.column_stack(cols)


def fit_gp(X: np.ndarray, Y: np.ndarray, cfg: GPConfig | None = None, structure: str = "full",
           seed: int = 0, max_points: int | None = None) -> "GPLaw":
    """Fit (marginal likelihood) and export: X, Y (m, n) -> GPLaw with max(max_points, m)
    slots."""
    cfg = GPConfig() if cfg is None else cfg
    models = fit_sklearn(X, Y, cfg, structure, seed)
    data = export_sklearn(models, X, Y, cfg, structure)
    return GPLaw(data, max_points)


# ---------------------------------------------------------------------------------------------
# the law
# ---------------------------------------------------------------------------------------------


_SCALE = {"rbf": 1.0 / np.sqrt(2.0), "matern32": np.sqrt(3.0), "matern52": np.sqrt(5.0)}


def _build_function(structure: str, kernel: str, n: int, M: int):
    """SX Function psi(z (n,), p (n_params,)) -> (n,) for the folded layout of the module
    docstring."""
    import casadi as ca

    d = n if structure == "full" else 1
    z = ca.SX.sym("z", n)
    p = ca.SX.sym("p", param_size(structure, n, M))
    off = 0
    Xw = []  # per output: (d, M), column i = scaled training input i
    for _ in range(n):
        Xw.append(ca.reshape(p[off: off + M * d], d, M))
        off += M * d
    beta = []
    for _ in range(n):
        beta.append(p[off: off + M])
        off += M
    w = ca.reshape(p[off: off + n * d], d, n)  # column j = input scale of output j
    off += n * d
    ym = p[off: off + n]
    outs = []
    for j in range(n):
        zj = z * w[:, j] if structure == "full" else z[j] * w[0, j]  # (d,)
        r2 = (zj[0] - Xw[j][0, :]) ** 2
        for r in range(1, d):
            r2 = r2 + (zj[r] - Xw[j][r, :]) ** 2  # (1, M)
        if kernel == "rbf":
            k = ca.exp(-r2)
        else:
            a = ca.sqrt(r2 + EPS_R2)
            k = (1 + a) * ca.exp(-a) if kernel == "matern32" else \
                (1 + a + a**2 / 3) * ca.exp(-a)
        outs.append(ca.mtimes(k, beta[j]) + ym[j])
    return ca.Function(f"gp_{structure}_{kernel}_{M}", [z, p], [ca.vertcat(*outs)],
                       ["z", "p"], ["psi"])


def param_size(structure: str, n: int, max_points: int) -> int:
    """n_params of a GPLaw: M n d (inputs) + M n (weights) + n d (scales) + n (means)."""
    d = n if structure == "full" else 1
    return max_points * n * d + max_points * n + n * d + n


def _unpack(p: np.ndarray, structure: str, n: int, M: int):
    d = n if structure == "full" else 1
    off = 0
    Xw = []
    for _ in range(n):
        Xw.append(p[off: off + M * d].reshape(M, d))
        off += M * d
    beta = p[off: off + n * M].reshape(n, M)
    off += n * M
    w = p[off: off + n * d].reshape(n, d)
    off += n * d
    return Xw, beta, w, p[off: off + n]


class GPLaw:
    """The GP posterior mean as an elastic law (protocol of :mod:`flexjoint.elastic`).

    Immutable: retrains return a new GPLaw sharing the same CasADi Function (same n_params,
    same expression); only :meth:`params` changes."""

    name = "gp"

    def __init__(self, data: GPData, max_points: int | None = None, _fn=None):
        if data.structure not in STRUCTURES:
            raise ValueError(f"structure must be one of {', '.join(STRUCTURES)}")
        if data.kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {', '.join(KERNELS)}")
        M = data.m if max_points is None else int(max_points)
        if data.m > M:
            raise ValueError(f"{data.m} training points do not fit into max_points = {M} slots")
        self.data = data
        self.max_points = M
        self._fn = _fn
        self._p = self._pack()

    # --- protocol ---------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.data.n

    @property
    def n_params(self) -> int:
        return param_size(self.data.structure, self.data.n, self.max_points)

    @property
    def n_points(self) -> int:
        return self.data.m

    def params(self) -> np.ndarray:
        """p (n_params,): the slot-packed data; a copy."""
        return self._p.copy()

    def function(self):
        """The CasADi Function psi(z, p) (built once, shared by retrained copies)."""
        if self._fn is None:
            self._fn = _build_function(self.data.structure, self.data.kernel, self.n,
                                       self.max_points)
        return self._fn

    def casadi(self, z, p=None):
        """psi (n,) for symbolic (SX or MX) or numeric z (n,); p: symbolic or numeric
        parameter vector (default: this law's numbers, baked in as constants)."""
        import casadi as ca

        if p is None:
            p = ca.DM(self._p)
        return self.function()(z, p)

    def numpy(self, z: np.ndarray) -> np.ndarray:
        """Batch posterior mean: z (k, n) -> (k, n) [Nm]; z (n,) -> (n,)."""
        z = np.asarray(z, dtype=float)
        out = gp_mean_numpy(self.data, np.atleast_2d(z))
        return out[0] if z.ndim == 1 else out

    def numpy_with(self, z: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Posterior mean of the GP packed in the parameter vector p (n_params,), e.g. the
        latest parameters of an online run, evaluated like the CasADi expression:
        z (k, n) -> (k, n) [Nm]."""
        from scipy.spatial.distance import cdist

        p = np.asarray(p, dtype=float).reshape(-1)
        if p.size != self.n_params:
            raise ValueError(f"p must have {self.n_params} entries, got {p.size}")
        d0, n = self.data, self.n
        Xw, beta, w, ym = _unpack(p, d0.structure, n, self.max_points)
        z = np.asarray(z, dtype=float)
        Z = np.atleast_2d(z)
        out = np.empty((Z.shape[0], n))
        for j in range(n):
            r2 = cdist(d0.inputs(j, Z) * w[j], Xw[j], metric="sqeuclidean")
            if d0.kernel == "rbf":
                k = np.exp(-r2)
            else:
                a = np.sqrt(r2 + EPS_R2)
                k = (1 + a) * np.exp(-a) if d0.kernel == "matern32" else \
                    (1 + a + a**2 / 3) * np.exp(-a)
            out[:, j] = k @ beta[j] + ym[j]
        return out[0] if z.ndim == 1 else out

    # --- retraining ---------------------------------------------------------------------------
    def with_data(self, X: np.ndarray, Y: np.ndarray) -> "GPLaw":
        """Fast refit on new data X, Y (m, n), m <= max_points, hyperparameters fixed
        (Cholesky solve, no search). Same structure and n_params."""
        return GPLaw(solve_alpha(self.data, X, Y), self.max_points, self.function())

    def refit(self, X: np.ndarray, Y: np.ndarray, optimize: bool = False, seed: int = 0,
              n_restarts: int = 0) -> "GPLaw":
        """Refit on X, Y; with ``optimize`` the hyperparameters are re-optimised by marginal
        likelihood starting from the current ones (within the stored bounds)."""
        if not optimize:
            return self.with_data(X, Y)
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.shape[0] > self.max_points:
            raise ValueError(f"{X.shape[0]} training points do not fit into max_points = "
                             f"{self.max_points} slots")
        cfg = self.fit_config()
        models = fit_sklearn(X, Y, cfg, self.data.structure, seed, init=self.data,
                             n_restarts=n_restarts)
        return GPLaw(export_sklearn(models, X, Y, cfg, self.data.structure), self.max_points,
                     self.function())

    def fit_config(self) -> GPConfig:
        d = self.data
        return GPConfig(kernel=d.kernel, jitter=d.jitter, normalize_y=d.normalize_y,
                        lengthscale_bounds=tuple(d.lengthscale_bounds),
                        signal_variance_bounds=tuple(d.signal_variance_bounds),
                        noise_bounds=tuple(d.noise_bounds), n_restarts=0, ard=d.ard)

    def resized(self, max_points: int) -> "GPLaw":
        """The same GP with another number of slots (a NEW expression: build solvers after)."""
        return GPLaw(self.data, max_points)

    def first(self, n_points: int) -> "GPLaw":
        """The GP on its first n_points training points (fast refit, hyperparameters kept)."""
        if not 1 <= n_points <= self.data.m:
            raise ValueError(f"n_points must be in 1..{self.data.m}, got {n_points}")
        return self.with_data(self.data.X[:n_points], self.data.Y[:n_points])

    # --- internals ----------------------------------------------------------------------------
    def _pack(self) -> np.ndarray:
        d, M, n = self.data, self.max_points, self.data.n
        w = _SCALE[d.kernel] / d.lengthscales  # (n, d)
        blocks = []
        for j in range(n):
            Xj = np.zeros((M, d.d))
            Xj[: d.m] = d.inputs(j, d.X) * w[j]
            blocks.append(Xj.reshape(-1))
        beta = np.zeros((n, M))
        beta[:, : d.m] = (d.alpha * (d.signal_variance * d.y_std)).T
        return np.concatenate([*blocks, beta.reshape(-1), w.reshape(-1),
                               d.y_mean]).astype(float)

    def __repr__(self) -> str:
        d = self.data
        return (f"GPLaw(structure={d.structure!r}, kernel={d.kernel!r}, n_points={d.m}, "
                f"max_points={self.max_points})")


def time_refit(law: GPLaw, X: np.ndarray, Y: np.ndarray, repeats: int = 5) -> float:
    """Median wall time [s] of :meth:`GPLaw.with_data` on X, Y (for the record)."""
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        law.with_data(X, Y).params()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def gp_to_h5(group: Any, law: GPLaw) -> None:
    """Store a GPLaw in an h5py group (arrays + attrs; no pickles)."""
    d = law.data
    group.attrs["model"] = "gp"
    group.attrs["structure"] = d.structure
    group.attrs["kernel"] = d.kernel
    group.attrs["max_points"] = law.max_points
    group.attrs["jitter"] = d.jitter
    group.attrs["normalize_y"] = bool(d.normalize_y)
    group.attrs["ard"] = bool(d.ard)
    for name in ("lengthscale_bounds", "signal_variance_bounds", "noise_bounds"):
        group.attrs[name] = np.asarray(getattr(d, name), dtype=float)
    for name in ("X", "Y", "alpha", "lengthscales", "signal_variance", "noise", "y_mean",
                 "y_std"):
        group.create_dataset(name, data=np.asarray(getattr(d, name), dtype=float))


def gp_from_h5(group: Any) -> GPLaw:
    a = group.attrs
    s = lambda v: v.decode() if isinstance(v, bytes) else str(v)  # noqa: E731
    data = GPData(structure=s(a["structure"]), kernel=s(a["kernel"]),
                  **{k: group[k][()] for k in ("X", "Y", "alpha", "lengthscales",
                                               "signal_variance", "noise", "y_mean", "y_std")},
                  jitter=float(a["jitter"]), normalize_y=bool(a["normalize_y"]),
                  lengthscale_bounds=tuple(float(v) for v in a["lengthscale_bounds"]),
                  signal_variance_bounds=tuple(float(v) for v in a["signal_variance_bounds"]),
                  noise_bounds=tuple(float(v) for v in a["noise_bounds"]),
                  ard=bool(a["ard"]))
    return GPLaw(data, int(a["max_points"]))


__all__ = ["GPData", "GPLaw", "fit_gp", "fit_sklearn", "export_sklearn", "sklearn_predict",
           "solve_alpha", "gp_mean_numpy", "param_size", "time_refit",
           "log_marginal_likelihood", "mean_rounding_bound"]
