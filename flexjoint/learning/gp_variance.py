"""The GP's posterior variance in numpy (the zero-order loop's, :mod:`flexjoint.control.zero_order`;
the cautious cost's; the online learner's): per output, the Cholesky factor of the kernel
matrix s2 R + (noise + jitter) I, and from it

    var_j(z) = y_std_j^2 (s2_j - |L_j^-1 k_j(z)|^2),   k_j(z) = s2_j r(z, X),

the variance of the latent function (not the label noise), with :class:`VarianceEvaluator`
(factors computed once, the trace's gradient in closed form) and the worst-case rounding of
the difference (:func:`variance_rounding_bound`). The data: :class:`~flexjoint.learning.gp.
GPData`. (Moved out of gp.py at stop 38: the same code.)
"""

from __future__ import annotations

import numpy as np

from .gp import GPData, _corr, kernel_matrix


def cholesky_factors(data: GPData) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Per output j: (its training inputs (m, d), the lower Cholesky factor L_j of
    s2 R + (noise + jitter) I), or None without data. ``shared``: one factor, the same tuple
    object for every output (which :func:`variance_from_factors` relies on)."""
    import scipy.linalg

    out: list[tuple[np.ndarray, np.ndarray] | None] = []
    for j in range(data.n):
        if not data.m:
            out.append(None)
            continue
        if j and data.structure == "shared":  # one kernel: one factor (the same object)
            out.append(out[0])
            continue
        Xi = data.inputs(j, data.X)
        L = scipy.linalg.cholesky(kernel_matrix(data, j, Xi), lower=True, check_finite=False)
        out.append((Xi, L))
    return out


def variance_from_factors(data: GPData, factors: list, Z: np.ndarray) -> np.ndarray:
    """Posterior variance (k, n) [Nm^2] at Z (k, n) from :func:`cholesky_factors`. The
    triangular solve is LAPACK's dtrtrs called directly: what scipy.linalg.solve_triangular
    calls, without its 10 us of argument handling (the zero-order refresh calls this)."""
    from scipy.linalg import lapack

    Z = np.atleast_2d(np.asarray(Z, dtype=float))
    out = np.empty((Z.shape[0], data.n))
    var = np.empty(0)
    for j, fac in enumerate(factors):
        s2 = data.signal_variance[j]
        if j and fac is not None and fac is factors[j - 1]:  # shared: the same solve
            out[:, j] = data.y_std[j] ** 2 * np.maximum(var, 0.0)
            continue
        var = np.full(Z.shape[0], s2)
        if fac is not None:
            Xi, L = fac
            Ks = s2 * _corr(data.kernel, data.inputs(j, Z), Xi, data.lengthscales[j])
            V, info = lapack.dtrtrs(L, Ks.T, lower=1)
            if info != 0:  # (L has a positive diagonal: a Cholesky factor)
                raise np.linalg.LinAlgError(f"dtrtrs failed ({info})")
            var = var - np.einsum("ij,ij->j", V, V)
        out[:, j] = data.y_std[j] ** 2 * np.maximum(var, 0.0)
    return out


class VarianceEvaluator:
    """Z (k, n) -> posterior variance (k, n) [Nm^2] of ``data`` with its Cholesky factors
    computed once (:func:`variance_from_factors`); :meth:`trace_gradient`, the gradient of the
    variance's trace in z in closed form."""

    def __init__(self, data: GPData):
        self.data = data
        self.factors = cholesky_factors(data)

    def __call__(self, Z: np.ndarray) -> np.ndarray:
        return variance_from_factors(self.data, self.factors, Z)

    def trace_gradient(self, Z: np.ndarray) -> np.ndarray:
        """d/dz sum_j var_j(z) (k, n) [Nm^2/rad] at Z (k, n): with var_j = y_std_j^2 (s2_j -
        |v|^2), v = L_j^-1 k_j(z), d var_j / dz_d = -2 y_std_j^2 v' L_j^-1 dk_j/dz_d (zero
        where var_j is clipped at 0, as the variance is). Exact to rounding, where central
        differences of the variance, a small difference of large numbers near the data, lose
        up to 1e-3 relative at a step of 1e-6 rad (the cautious cost's Gauss-Newton terms
        amplified that to 1e-6-1e-5 rad in the closed loop)."""
        from scipy.linalg import lapack

        d = self.data
        Z = np.atleast_2d(np.asarray(Z, dtype=float))
        out = np.zeros((Z.shape[0], d.n))
        last: tuple | None = None  # (factor, unscaled gradient (k, dims), mask): shared
        for j, fac in enumerate(self.factors):
            if fac is None:  # no data: the prior's constant variance
                continue
            if last is not None and fac is last[0]:
                g, keep = last[1], last[2]
            else:
                Xi, L = fac
                s2 = d.signal_variance[j]
                zi = d.inputs(j, Z)
                ls = np.broadcast_to(np.asarray(d.lengthscales[j], dtype=float), (zi.shape[1],))
                diff = zi[:, None, :] - Xi[None, :, :]  # (k, m, dims) [rad]
                scaled = diff / ls
                rho = np.sqrt(np.einsum("kmd,kmd->km", scaled, scaled))
                if d.kernel == "rbf":  # dr/dz_d = -f(rho) (z_d - x_d) / l_d^2
                    f = np.exp(-0.5 * rho**2)
                    r = f
                elif d.kernel == "matern32":
                    a = np.sqrt(3.0) * rho
                    r, f = (1.0 + a) * np.exp(-a), 3.0 * np.exp(-a)
                else:  # matern52
                    a = np.sqrt(5.0) * rho
                    r = (1.0 + a + a**2 / 3.0) * np.exp(-a)
                    f = (5.0 / 3.0) * (1.0 + a) * np.exp(-a)
                V, info = lapack.dtrtrs(L, (s2 * r).T, lower=1)  # (m, k)
                if info != 0:
                    raise np.linalg.LinAlgError(f"dtrtrs failed ({info})")
                keep = (s2 - np.einsum("ij,ij->j", V, V)) > 0.0
                g = np.empty((Z.shape[0], zi.shape[1]))
                for c in range(zi.shape[1]):
                    dK = -s2 * f * diff[:, :, c] / ls[c] ** 2  # (k, m)
                    W, info = lapack.dtrtrs(L, dK.T, lower=1)
                    if info != 0:
                        raise np.linalg.LinAlgError(f"dtrtrs failed ({info})")
                    g[:, c] = -2.0 * np.einsum("ij,ij->j", V, W)
                last = (fac, g, keep)
            gj = d.y_std[j] ** 2 * g * keep[:, None]
            if d.structure == "per_joint":
                out[:, j] += gj[:, 0]
            else:
                out += gj
        return out


def variance_evaluator(data: GPData) -> VarianceEvaluator:
    """A callable Z (k, n) -> posterior variance (k, n) [Nm^2] of ``data`` with its Cholesky
    factors computed once (:class:`VarianceEvaluator`)."""
    return VarianceEvaluator(data)


def gp_variance_numpy(data: GPData, Z: np.ndarray) -> np.ndarray:
    """Posterior variance of the latent function (k, n) [Nm^2] at Z (k, n) [rad]:
    y_std^2 (s2 - k*' (K + (noise + jitter) I)^-1 k*), k* = s2 r(Z, X). scikit-learn's
    ``predict(return_std=True)`` gives this plus y_std^2 noise (the label noise, which is not
    uncertainty about psi). Without data: the prior variance y_std^2 s2."""
    return variance_from_factors(data, cholesky_factors(data), Z)


def variance_rounding_bound(data: GPData) -> np.ndarray:
    """Worst-case rounding (n,) [Nm^2] of the posterior variance: y_std^2 s2 m cond(L) eps,
    L the Cholesky factor of K + (noise + jitter) I. The variance is y_std^2 (s2 - |L^-1 k|^2),
    a small difference of O(y_std^2 s2) numbers near the data, and L^-1 k is accurate to
    cond(L) eps relative whichever way it is computed (a triangular solve, or the explicit
    inverse factor of the CasADi expression). Large for nearly linear data (long
    lengthscales, tiny noise): then s2 y_std^2 is huge and K is nearly singular."""
    out = np.zeros(data.n)
    for j in range(data.n):
        if not data.m:
            continue
        K = kernel_matrix(data, j, data.inputs(j, data.X))
        cond = np.linalg.cond(np.linalg.cholesky(K))
        out[j] = data.y_std[j] ** 2 * data.signal_variance[j] * data.m * cond
    return np.finfo(float).eps * out


__all__ = [
    "cholesky_factors",
    "gp_variance_numpy",
    "variance_evaluator",
    "variance_from_factors",
    "variance_rounding_bound",
    "VarianceEvaluator",
]
