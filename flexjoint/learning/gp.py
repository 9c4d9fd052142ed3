"""Gaussian-process model of the elastic torque and its CasADi export (report sec. 4.1).

Fit: one scikit-learn ``GaussianProcessRegressor`` per output joint (``shared``: one for
all outputs), kernel

    k(x, x') = s2 * r(||(x - x') / l||) + noise * [x == x'],   r = RBF | Matern 3/2 | 5/2,

hyperparameters (ARD lengthscales l, signal variance s2, white-noise variance bounded below)
by marginal likelihood, targets optionally normalised (mean / std per output). Structures:
``full``: psi_j(z) from z in R^n (the report); ``per_joint``: psi_j(z_j) (report eq. 38);
``shared``: psi_j(z) from z as ``full``, one kernel (lengthscales, signal and noise variance)
for all outputs, fitted jointly (scikit-learn's multi-output regression, each output
normalised on its own): the kernel values at z are the same for every output, so the NMPC's
expression computes them once.

Export (:class:`GPData`, plain arrays): training inputs X (m, n), labels Y (m, n), dual
weights alpha (m, n) (per output, normalised units), lengthscales (n, d), signal variance,
noise, jitter and the y normalisation. The posterior mean is

    psi_j(z) = y_std_j * sum_i alpha_ij s2_j r(||(z_j - X_i,j) / l_j||) + y_mean_j,

with z_j = z (full, shared) or z_j (per_joint).

The posterior variance (its Cholesky factors, the evaluator the zero-order loop calls, the
closed-form gradient of its trace, its rounding bound) is in
:mod:`flexjoint.learning.gp_variance`. The law that the NMPC evaluates,
:class:`~flexjoint.learning.gp_law.GPLaw`, lives in
:mod:`flexjoint.learning.gp_law`; the scikit-learn fit and its export to :class:`GPData`, in
:mod:`flexjoint.learning.gp_sklearn`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..config.robot import MAX_GP_POINTS

KERNELS = ("rbf", "matern32", "matern52")
STRUCTURES = ("full", "per_joint", "shared")


def input_dims(structure: str, n: int) -> int:
    """Inputs of each output's GP: n (full, shared) or 1 (per_joint)."""
    return 1 if structure == "per_joint" else n


# Matern's r = sqrt(r^2 + EPS_R2) keeps the derivative of r finite at r = 0 (z exactly at a
# training input or a masked slot); the value changes by O(EPS_R2) ~ 1e-30 relative.
EPS_R2 = 1.0e-30


# the array fields of GPData (checked together, stored together)
ARRAYS = ("X", "Y", "alpha", "lengthscales", "signal_variance", "noise", "y_mean", "y_std")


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
        return input_dims(self.structure, self.n)

    def check(self) -> GPData:
        """Shapes that fit together and finite, positive numbers; ValueError (one line) if
        not. A model file is checked with this before anything uses it."""
        m, n = np.shape(self.X) if np.ndim(self.X) == 2 else (-1, -1)
        if m < 0 or np.shape(self.Y) != (m, n) or np.shape(self.alpha) != (m, n):
            raise ValueError(
                f"X {np.shape(self.X)}, Y {np.shape(self.Y)} and alpha "
                f"{np.shape(self.alpha)} must all be (points, joints)"
            )
        if self.structure not in STRUCTURES or self.kernel not in KERNELS:
            raise ValueError(f"unknown structure {self.structure!r} or kernel {self.kernel!r}")
        d = input_dims(self.structure, n)
        if np.shape(self.lengthscales) != (n, d):
            raise ValueError(f"lengthscales {np.shape(self.lengthscales)}, expected ({n}, {d})")
        for name in ("signal_variance", "noise", "y_mean", "y_std"):
            if np.shape(getattr(self, name)) != (n,):
                raise ValueError(f"{name} {np.shape(getattr(self, name))}, expected ({n},)")
        for name in ARRAYS:
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"{name} holds non-finite numbers (NaN or inf)")
        for name in ("lengthscales", "signal_variance", "y_std"):
            if np.any(np.asarray(getattr(self, name)) <= 0):
                raise ValueError(f"{name} must be > 0")
        if self.structure == "shared":
            self.check_shared()
        if m and not np.any(self.alpha):
            raise ValueError("all dual weights are zero (an untrained or corrupt GP)")
        if m > MAX_GP_POINTS:
            raise ValueError(f"{m} training points; at most {MAX_GP_POINTS} are supported")
        if np.any(np.asarray(self.noise) < 0):
            raise ValueError("noise must be >= 0")
        if not (math.isfinite(self.jitter) and self.jitter >= 0):
            raise ValueError(f"jitter must be a finite number >= 0, got {self.jitter}")
        for name in ("lengthscale_bounds", "signal_variance_bounds", "noise_bounds"):
            b = getattr(self, name)
            if not (len(b) == 2 and all(math.isfinite(v) and v > 0 for v in b) and b[0] <= b[1]):
                raise ValueError(f"{name} must be two finite numbers 0 < low <= high, got {b}")
        return self

    def check_shared(self) -> None:
        """A ``shared`` GP has the same lengthscales, signal and noise variance in every
        output's row (ValueError, one line, if not)."""
        if not all(
            np.array_equal(np.asarray(getattr(self, a))[0], np.asarray(getattr(self, a))[j])
            for a in ("lengthscales", "signal_variance", "noise")
            for j in range(self.n)
        ):
            raise ValueError("a shared kernel has the same hyperparameters for every output")

    def inputs(self, j: int, Z: np.ndarray) -> np.ndarray:
        """The input columns of output j: Z (k, n) -> (k, d)."""
        return Z[:, [j]] if self.structure == "per_joint" else Z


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


def kernel_matrix(data: GPData, j: int, Xi: np.ndarray) -> np.ndarray:
    """Output j's kernel matrix (m, m) of its training inputs Xi (m, d): s2_j R + (noise_j +
    jitter) I, the matrix that the refit, the likelihood and the variance factorise."""
    K = data.signal_variance[j] * _corr(data.kernel, Xi, Xi, data.lengthscales[j])
    K[np.diag_indices_from(K)] += data.noise[j] + data.jitter
    return K


def gp_mean_numpy(data: GPData, Z: np.ndarray) -> np.ndarray:
    """Posterior mean psi (k, n) [Nm] at Z (k, n) [rad]."""
    Z = np.atleast_2d(np.asarray(Z, dtype=float))
    if data.structure == "shared":  # one kernel matrix, one product: scikit-learn's order
        K = data.signal_variance[0] * _corr(data.kernel, Z, data.X, data.lengthscales[0])
        return (K @ data.alpha) * data.y_std + data.y_mean
    out = np.empty((Z.shape[0], data.n))
    for j in range(data.n):
        K = data.signal_variance[j] * _corr(
            data.kernel, data.inputs(j, Z), data.inputs(j, data.X), data.lengthscales[j]
        )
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
    Cholesky solve per output, alpha_j = (s2 R + (noise + jitter) I)^-1 (y_j - mean) / std
    (``shared``: one factor for all). X, Y (m, n). O(n m^3); about 1 ms for m = 100."""
    import scipy.linalg

    X = np.atleast_2d(np.asarray(X, dtype=float))
    Y = np.atleast_2d(np.asarray(Y, dtype=float))
    if X.shape != Y.shape or X.shape[1] != data.n:
        raise ValueError(f"X and Y must both be (m, {data.n}), got {X.shape} and {Y.shape}")
    if X.shape[0] == 0:  # no data: the posterior is the prior (mean 0, variance s2 y_std^2
        n = data.n  # in the units of the data the hyperparameters were fitted on)
        return dataclasses.replace(
            data,
            X=np.zeros((0, n)),
            Y=np.zeros((0, n)),
            alpha=np.zeros((0, n)),
            y_mean=np.zeros(n),
            y_std=np.asarray(data.y_std, dtype=float).copy(),
        )
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise ValueError("training points must be finite")
    mean, std = _normalisation(Y, data.normalize_y)
    alpha = np.empty_like(Y)
    c: Any = None
    for j in range(data.n):
        if c is None or data.structure != "shared":  # (shared: one factor for all outputs)
            Xi = data.inputs(j, X)
            c = scipy.linalg.cho_factor(kernel_matrix(data, j, Xi), lower=True, check_finite=False)
        alpha[:, j] = scipy.linalg.cho_solve(c, (Y[:, j] - mean[j]) / std[j], check_finite=False)
    return dataclasses.replace(data, X=X.copy(), Y=Y.copy(), alpha=alpha, y_mean=mean, y_std=std)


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
    targets, as scikit-learn's ``log_marginal_likelihood_value_``; for ``shared``, whose
    kernel was fitted jointly, scikit-learn's value is the sum over the outputs)."""
    import scipy.linalg

    out = np.empty(data.n)
    for j in range(data.n):
        Xi = data.inputs(j, data.X)
        L = scipy.linalg.cholesky(kernel_matrix(data, j, Xi), lower=True)
        y = (data.Y[:, j] - data.y_mean[j]) / data.y_std[j]
        a = scipy.linalg.cho_solve((L, True), y)
        out[j] = -0.5 * y @ a - np.log(np.diag(L)).sum() - 0.5 * data.m * np.log(2 * np.pi)
    return out


__all__ = [
    "kernel_matrix",
    "GPData",
    "solve_alpha",
    "gp_mean_numpy",
    "ARRAYS",
    "log_marginal_likelihood",
    "mean_rounding_bound",
    "KERNELS",
    "STRUCTURES",
    "input_dims",
    "EPS_R2",
]


# ---------------------------------------------------------------------------------------------
# sparse: subset of regressors (SoR) on inducing inputs
# ---------------------------------------------------------------------------------------------


def inducing_subset(data: GPData, m_u: int) -> np.ndarray:
    """Indices (m_u,) of training inputs chosen farthest-first in the GP's own metric (inputs
    scaled by the geometric-mean lengthscale of the outputs), starting from the input
    nearest to their mean: spread over the data, deterministic."""
    m = data.m
    if not 1 <= m_u <= m:
        raise ValueError(f"inducing points must be in 1..{m} (the training points), got {m_u}")
    ls = np.asarray(data.lengthscales, dtype=float)
    w = 1.0 / (np.exp(np.log(ls).mean(axis=0)) if ls.shape[1] > 1 else ls[:, 0])
    Xw = np.asarray(data.X, dtype=float) * w
    first = int(np.argmin(((Xw - Xw.mean(axis=0)) ** 2).sum(1)))
    picks = [first]
    d = ((Xw - Xw[first]) ** 2).sum(1)
    for _ in range(m_u - 1):
        j = int(np.argmax(d))
        picks.append(j)
        d = np.minimum(d, ((Xw - Xw[j]) ** 2).sum(1))
    return np.asarray(picks)


def sor_data(data: GPData, idx: np.ndarray) -> GPData:
    """The subset-of-regressors GP on the inducing inputs U = X[idx] with the same
    hyperparameters (Quinonero-Candela & Rasmussen 2005): mean(z) = K_zu (s K_uu + K_uf
    K_fu)^-1 K_uf y, s = noise + jitter (normalised units), written as a plain GP on U:
    alpha = (s K_uu + K_uf K_fu)^-1 K_uf y, so the law's expression (and its cost) is that of
    an m_u-point GP. Y holds the pseudo-labels (K_uu + s I) alpha (original units). The
    variance of the result is the m_u-point GP's, not SoR's (SoR's is overconfident far from
    U). With U = X the mean is the full GP's (K_fu = K_uu)."""
    import scipy.linalg

    idx = np.asarray(idx, dtype=int)
    U = np.asarray(data.X, dtype=float)[idx]
    alpha = np.empty((idx.size, data.n))
    Yu = np.empty((idx.size, data.n))
    for j in range(data.n):
        s2, ls = data.signal_variance[j], data.lengthscales[j]
        Xf, Xu = data.inputs(j, data.X), data.inputs(j, U)
        Kuu = s2 * _corr(data.kernel, Xu, Xu, ls)
        Kuf = s2 * _corr(data.kernel, Xu, Xf, ls)
        s = data.noise[j] + data.jitter
        yn = (data.Y[:, j] - data.y_mean[j]) / data.y_std[j]
        # stable form: K_uu = L L', V = L^-1 K_uf, s K_uu + K_uf K_fu = L (s I + V V') L'
        # (forming s K_uu + K_uf K_fu itself squares the condition number)
        Kj = Kuu + data.jitter * np.eye(idx.size)
        Lu = scipy.linalg.cholesky(Kj, lower=True, check_finite=False)
        V = scipy.linalg.solve_triangular(Lu, Kuf, lower=True, check_finite=False)
        Bm = s * np.eye(idx.size) + V @ V.T
        c = scipy.linalg.cho_factor(Bm, lower=True, check_finite=False)
        beta = scipy.linalg.cho_solve(c, V @ yn, check_finite=False)
        alpha[:, j] = scipy.linalg.solve_triangular(Lu.T, beta, lower=False, check_finite=False)
        Yu[:, j] = ((Kuu + s * np.eye(idx.size)) @ alpha[:, j]) * data.y_std[j] + data.y_mean[j]
    return dataclasses.replace(data, X=U, Y=Yu, alpha=alpha)
