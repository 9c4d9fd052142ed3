"""The GP posterior mean as an elastic law inside the NMPC (report sec. 4.1, 6.3-6.4).

:class:`GPLaw` implements :class:`flexjoint.model.elastic.ElasticLaw`. ALL data (training inputs,
dual weights, lengthscales, signal variance, y normalisation) enter ``casadi(z, p)`` through
the parameter vector p of fixed size set by ``max_points`` slots; unused slots have weight 0
(and inputs 0), so a retrain (:meth:`GPLaw.with_data`, :meth:`GPLaw.refit`) changes only p,
never the expression or a solver built on it. To keep the expression short (it is evaluated
and differentiated at every prediction step of the NMPC) the numbers are folded:

    w_j = c / l_j  (c = 1/sqrt(2) for RBF, sqrt(3) Matern 3/2, sqrt(5) Matern 5/2),
    Xw_ij = X_i,j * w_j,   beta_ij = s2_j alpha_ij y_std_j,
    psi_j(z) = sum_i beta_ij rho(||z_j w_j - Xw_ij||) + y_mean_j,
    rho(r) = exp(-r^2) | (1 + r) exp(-r) | (1 + r + r^2 / 3) exp(-r),

about 8 operations per slot and output for n = 2 (5 for ``per_joint``; ``shared``: the
kernel row of output 0 serves every output, so ~6 per slot for the n outputs together, one
exponential per slot). Layout of p (M = max_points, d = n for ``full`` and ``shared``, 1 for
``per_joint``; ``shared`` keeps the same layout, its outputs' Xw_j and w_j blocks equal):

    [ Xw_1 (M x d, row-major) | ... | Xw_n | beta_1 (M) | ... | beta_n | w (n x d) |
      y_mean (n) ]

:meth:`GPLaw.numpy` follows scikit-learn's order of operations exactly (it reproduces
``predict`` bit for bit); the CasADi expression sums in another order. A GP whose
hyperparameters sit at long lengthscales (a nearly linear psi, noise-free labels) has dual
weights that cancel strongly, and the two then differ by up to :func:`mean_rounding_bound`
(about 1e-10 relative to |psi| on the elastic data here).
"""

from __future__ import annotations

import time
from typing import Any, cast

import numpy as np

from ..config.learning import GPConfig
from . import gp_expression
from .gp import (
    EPS_R2,
    KERNELS,
    STRUCTURES,
    GPData,
    gp_mean_numpy,
    solve_alpha,
)
from .gp_expression import (
    KERNEL_SCALE,
    param_size,
    unpack_params,
)
from .gp_sklearn import export_sklearn, fit_sklearn
from .gp_variance import cholesky_factors, gp_variance_numpy, variance_evaluator


def fit_gp(
    X: np.ndarray,
    Y: np.ndarray,
    cfg: GPConfig | None = None,
    structure: str = "full",
    seed: int = 0,
    max_points: int | None = None,
    prior: Any = None,
) -> GPLaw:
    """Fit (marginal likelihood) and export: X, Y (m, n) -> GPLaw with max(max_points, m)
    slots. With an analytic ``prior`` the GP is fitted to the residual Y - prior(X) and the
    law predicts prior(z) + GP(z)."""
    cfg = GPConfig() if cfg is None else cfg
    if cfg.shared_kernel and structure == "full":
        structure = "shared"  # (one kernel for the outputs of a full GP)
    R = residual(prior, X, Y)
    models = fit_sklearn(X, R, cfg, structure, seed)
    data = export_sklearn(models, X, R, cfg, structure)
    return GPLaw(data, max_points, prior=prior)


def residual(prior: Any, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Y - prior(X) (m, n), or Y without a prior."""
    Y = np.atleast_2d(np.asarray(Y, dtype=float))
    if prior is None or Y.shape[0] == 0:
        return Y
    return Y - prior.numpy(np.atleast_2d(np.asarray(X, dtype=float)))


class GPLaw:
    """The GP posterior mean as an elastic law (protocol of :mod:`flexjoint.model.elastic`).

    Immutable: retrains return a new GPLaw sharing the same CasADi Function (same n_params,
    same expression); only :meth:`params` changes.

    With a ``prior`` (an analytic law of :mod:`flexjoint.model.elastic`) the law is
    prior(z) + GP(z): ``data`` holds the residual labels; :attr:`X`, :attr:`Y`, the data
    methods (:meth:`with_data`, :meth:`refit`) and :meth:`first` take and give the labels
    themselves (psi), the prior is subtracted inside. Without data it is the prior exactly."""

    name = "gp"

    def __init__(self, data: GPData, max_points: int | None = None, _fn=None, prior=None):
        if data.structure not in STRUCTURES:
            raise ValueError(f"structure must be one of {', '.join(STRUCTURES)}")
        if data.kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {', '.join(KERNELS)}")
        if data.structure == "shared":  # (the expression reads output 0's kernel for all)
            data.check_shared()
        M = data.m if max_points is None else int(max_points)
        if data.m > M:
            raise ValueError(f"{data.m} training points do not fit into max_points = {M} slots")
        self.data = data
        self.max_points = M
        self.prior = prior
        self._fn = _fn
        self._var_fn: Any = None
        self._p = self._pack()

    @property
    def X(self) -> np.ndarray:
        """Training inputs (m, n) [rad]."""
        return self.data.X

    @property
    def Y(self) -> np.ndarray:
        """Training labels psi (m, n) [Nm] (the residual plus the prior, with a prior)."""
        if self.prior is None or self.data.m == 0:
            return self.data.Y
        return self.data.Y + self.prior.numpy(self.data.X)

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
            self._fn = gp_expression.mean_function(
                self.data.structure, self.data.kernel, self.n, self.max_points
            )
        return self._fn

    def casadi(self, z, p=None):
        """psi (n,) for symbolic (SX or MX) or numeric z (n,); p: symbolic or numeric
        parameter vector (default: this law's numbers, baked in as constants)."""
        import casadi as ca

        if p is None:
            p = ca.DM(self._p)
        out = self.function()(z, p)
        return out if self.prior is None else self.prior.casadi(z) + out

    def numpy(self, z: np.ndarray) -> np.ndarray:
        """Batch posterior mean: z (k, n) -> (k, n) [Nm]; z (n,) -> (n,)."""
        z = np.asarray(z, dtype=float)
        Z = np.atleast_2d(z)
        out = gp_mean_numpy(self.data, Z)
        if self.prior is not None:
            out = self.prior.numpy(Z) + out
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
        Xw, beta, w, ym = unpack_params(p, d0.structure, n, self.max_points)
        z = np.asarray(z, dtype=float)
        Z = np.atleast_2d(z)
        out = np.empty((Z.shape[0], n))
        for j in range(n):
            r2 = cdist(d0.inputs(j, Z) * w[j], Xw[j], metric="sqeuclidean")
            if d0.kernel == "rbf":
                k = np.exp(-r2)
            else:
                a = np.sqrt(r2 + EPS_R2)
                k = (
                    (1 + a) * np.exp(-a)
                    if d0.kernel == "matern32"
                    else (1 + a + a**2 / 3) * np.exp(-a)
                )
            out[:, j] = k @ beta[j] + ym[j]
        if self.prior is not None:
            out = self.prior.numpy(Z) + out
        return out[0] if z.ndim == 1 else out

    # --- posterior variance (for uncertainty-aware MPC) ------------------------------------
    def variance(self, z: np.ndarray) -> np.ndarray:
        """Posterior variance of psi (of the residual GP; the prior is exact) at z (k, n)
        [rad] -> (k, n) [Nm^2]; z (n,) -> (n,). Latent: without the label noise."""
        z = np.asarray(z, dtype=float)
        out = gp_variance_numpy(self.data, np.atleast_2d(z))
        return out[0] if z.ndim == 1 else out

    def variance_evaluator(self):
        """A fast callable Z (k, n) -> posterior variance (k, n) [Nm^2] (:meth:`variance`)
        with this law's Cholesky factors computed once (a triangular solve per call, only
        the m used points: ~50 us for 30 points and m = 120, against ~2 ms for the fixed-size
        CasADi expression, which carries all M slots). For the zero-order propagation."""
        return variance_evaluator(self.data)

    @property
    def n_variance_params(self) -> int:
        """Size of :meth:`variance_params`: n M^2 (inverse factors) + 2 n (scales)."""
        return self.n * self.max_points**2 + 2 * self.n

    def variance_params(self) -> np.ndarray:
        """pv (n_variance_params,): per output V_j = s2_j L_j^-1 (M x M, zero outside the m
        used slots, column-major; L_j the Cholesky factor of K_j + (noise_j + jitter) I), then
        a_j = y_std_j^2 s2_j and b_j = y_std_j^2, so that var_j(z) = a_j - b_j |V_j r(z)|^2
        with r the correlation vector of the mean's expression. The inverse factor, not
        K^-1: its condition number is the square root of K's (the variance near the data is
        a small difference of large numbers). Fixed size: a retrain changes numbers only."""
        import scipy.linalg

        d, M = self.data, self.max_points
        blocks = []
        for j, fac in enumerate(cholesky_factors(d)):
            V = np.zeros((M, M))
            if fac is not None:
                V[: d.m, : d.m] = d.signal_variance[j] * scipy.linalg.solve_triangular(
                    fac[1], np.eye(d.m), lower=True, check_finite=False
                )
            blocks.append(V.reshape(-1, order="F"))
        ys2 = np.asarray(d.y_std, dtype=float) ** 2
        return np.concatenate([*blocks, ys2 * d.signal_variance, ys2]).astype(float)

    def variance_function(self):
        """CasADi Function var(z (n,), p (n_params,), pv (n_variance_params,)) -> (n,)
        [Nm^2], the posterior variance of :meth:`variance` with the mean's parameters p (the
        scaled training inputs) and :meth:`variance_params` pv. MX (dense matrix products):
        an SX graph would have M^2 nodes per output. Built once per GPLaw family."""
        if getattr(self, "_var_fn", None) is None:
            self._var_fn = gp_expression.variance_function(
                self.data.structure, self.data.kernel, self.n, self.max_points
            )
        return self._var_fn

    # --- retraining ---------------------------------------------------------------------------
    def with_data(self, X: np.ndarray, Y: np.ndarray) -> GPLaw:
        """Fast refit on new data X, Y (m, n), m <= max_points, hyperparameters fixed
        (Cholesky solve, no search). Same structure and n_params."""
        return self.sibling(solve_alpha(self.data, X, residual(self.prior, X, Y)))

    def sibling(self, data: GPData) -> GPLaw:
        """The law of ``data`` (a refit of this GP: the same structure, kernel and slots)
        sharing this law's expression, variance expression and prior: nothing is rebuilt."""
        out = GPLaw(data, self.max_points, self.function(), self.prior)
        out._var_fn = self._var_fn
        return out

    def refit(
        self,
        X: np.ndarray,
        Y: np.ndarray,
        optimize: bool = False,
        seed: int = 0,
        n_restarts: int = 0,
    ) -> GPLaw:
        """Refit on X, Y; with ``optimize`` the hyperparameters are re-optimised by marginal
        likelihood starting from the current ones (within the stored bounds)."""
        if not optimize:
            return self.with_data(X, Y)
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.shape[0] > self.max_points:
            raise ValueError(
                f"{X.shape[0]} training points do not fit into max_points = {self.max_points} slots"
            )
        cfg = self.fit_config()
        R = residual(self.prior, X, Y)
        models = fit_sklearn(
            X, R, cfg, self.data.structure, seed, init=self.data, n_restarts=n_restarts
        )
        return self.sibling(export_sklearn(models, X, R, cfg, self.data.structure))

    def fit_config(self) -> GPConfig:
        d = self.data
        return GPConfig(
            kernel=cast(Any, d.kernel),
            jitter=d.jitter,
            normalize_y=d.normalize_y,
            lengthscale_bounds=tuple(d.lengthscale_bounds),
            signal_variance_bounds=tuple(d.signal_variance_bounds),
            noise_bounds=tuple(d.noise_bounds),
            n_restarts=0,
            ard=d.ard,
        )

    def resized(self, max_points: int) -> GPLaw:
        """The same GP with another number of slots (a NEW expression: build solvers after)."""
        return GPLaw(self.data, max_points, prior=self.prior)

    def sparse(self, inducing: int) -> GPLaw:
        """The subset-of-regressors GP on ``inducing`` of the training inputs (farthest-first,
        :func:`~flexjoint.learning.gp.sor_data`): same hyperparameters, the mean of all the
        data at the cost of an ``inducing``-point GP in the NMPC. Not for online learning
        (a retrain would refit a plain GP on the pseudo-labels)."""
        from .gp import inducing_subset, sor_data

        data = sor_data(self.data, inducing_subset(self.data, inducing))
        return GPLaw(data, inducing, prior=self.prior)

    def first(self, n_points: int) -> GPLaw:
        """The GP on its first n_points training points (fast refit, hyperparameters kept);
        0 points (with a prior): the prior alone."""
        low = 0 if self.prior is not None else 1
        if not low <= n_points <= self.data.m:
            raise ValueError(f"n_points must be in {low}..{self.data.m}, got {n_points}")
        return self.with_data(self.X[:n_points], self.Y[:n_points])

    # --- internals ----------------------------------------------------------------------------
    def _pack(self) -> np.ndarray:
        d, M, n = self.data, self.max_points, self.data.n
        w = KERNEL_SCALE[d.kernel] / d.lengthscales  # (n, d)
        blocks = []
        for j in range(n):
            Xj = np.zeros((M, d.d))
            Xj[: d.m] = d.inputs(j, d.X) * w[j]
            blocks.append(Xj.reshape(-1))
        beta = np.zeros((n, M))
        beta[:, : d.m] = (d.alpha * (d.signal_variance * d.y_std)).T
        return np.concatenate([*blocks, beta.reshape(-1), w.reshape(-1), d.y_mean]).astype(float)

    def __repr__(self) -> str:
        d = self.data
        prior = "" if self.prior is None else f", prior={self.prior!r}"
        return (
            f"GPLaw(structure={d.structure!r}, kernel={d.kernel!r}, n_points={d.m}, "
            f"max_points={self.max_points}{prior})"
        )


def time_refit(law: GPLaw, X: np.ndarray, Y: np.ndarray, repeats: int = 5) -> float:
    """Median wall time [s] of :meth:`GPLaw.with_data` on X, Y (for the record)."""
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        law.with_data(X, Y).params()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


__all__ = ["GPLaw", "fit_gp", "param_size", "time_refit"]
