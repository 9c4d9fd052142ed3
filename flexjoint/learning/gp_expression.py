"""The GP law's CasADi expressions on its folded parameter vector p (the layout in
:mod:`flexjoint.learning.gp_law`'s docstring): the posterior mean psi(z, p)
(:func:`mean_function`, SX) and variance var(z, p, pv) (:func:`variance_function`, MX), the
size of p (:func:`param_size`) and its blocks as numpy views (:func:`unpack_params`). Built once
per (structure, kernel, n, max_points): a retrain changes p, never these."""

from __future__ import annotations

from typing import Any

import numpy as np

from .gp import EPS_R2, input_dims

KERNEL_SCALE = {"rbf": 1.0 / np.sqrt(2.0), "matern32": np.sqrt(3.0), "matern52": np.sqrt(5.0)}


def rho(kernel: str, r2):
    """The kernel's correlation rho of the module docstring at squared scaled distances r2
    (a CasADi SX or MX row)."""
    import casadi as ca

    if kernel == "rbf":
        return ca.exp(-r2)
    a = ca.sqrt(r2 + EPS_R2)
    return (1 + a) * ca.exp(-a) if kernel == "matern32" else (1 + a + a**2 / 3) * ca.exp(-a)


def mean_function(structure: str, kernel: str, n: int, M: int):
    """SX Function psi(z (n,), p (n_params,)) -> (n,) for the folded layout of
    :mod:`~.gp_law`'s docstring."""
    import casadi as ca

    d = input_dims(structure, n)
    z = ca.SX.sym("z", n)
    p = ca.SX.sym("p", param_size(structure, n, M))
    off = 0
    Xw = []  # per output: (d, M), column i = scaled training input i
    for _ in range(n):
        Xw.append(ca.reshape(p[off : off + M * d], d, M))
        off += M * d
    beta = []
    for _ in range(n):
        beta.append(p[off : off + M])
        off += M
    w = ca.reshape(p[off : off + n * d], d, n)  # column j = input scale of output j
    off += n * d
    ym = p[off : off + n]
    outs = []
    k: Any = None
    for j in range(n):
        if k is None or structure != "shared":  # shared: output 0's kernel row serves all
            zj = z[j] * w[0, j] if structure == "per_joint" else z * w[:, j]  # (d,)
            r2 = (zj[0] - Xw[j][0, :]) ** 2
            for r in range(1, d):
                r2 = r2 + (zj[r] - Xw[j][r, :]) ** 2  # (1, M)
            k = rho(kernel, r2)
        outs.append(ca.mtimes(k, beta[j]) + ym[j])
    return ca.Function(
        f"gp_{structure}_{kernel}_{M}", [z, p], [ca.vertcat(*outs)], ["z", "p"], ["psi"]
    )


def variance_function(structure: str, kernel: str, n: int, M: int):
    """MX Function var(z, p, pv) -> (n,) of :meth:`~.gp_law.GPLaw.variance_function`."""
    import casadi as ca

    d = input_dims(structure, n)
    z = ca.MX.sym("z", n)
    p = ca.MX.sym("p", param_size(structure, n, M))
    pv = ca.MX.sym("pv", n * M * M + 2 * n)
    wo = M * n * d + M * n  # offset of the input scales in p
    w = ca.reshape(p[wo : wo + n * d], d, n)
    outs = []
    quad: Any = None
    for j in range(n):
        a_j, b_j = pv[n * M * M + j], pv[n * M * M + n + j]
        if quad is not None and structure == "shared":  # one kernel: the same |V k|^2
            outs.append(ca.fmax(a_j - b_j * quad, 0))
            continue
        Xw = ca.reshape(p[j * M * d : (j + 1) * M * d], d, M)  # column i: scaled input i
        zj = z[j] * w[0, j] if structure == "per_joint" else z * w[:, j]
        diff = ca.repmat(zj, 1, M) - Xw
        r2 = ca.sum1(diff * diff)  # (1, M)
        k = rho(kernel, r2)
        V = ca.reshape(pv[j * M * M : (j + 1) * M * M], M, M)
        v = ca.mtimes(V, k.T)
        quad = ca.dot(v, v)
        outs.append(ca.fmax(a_j - b_j * quad, 0))
    return ca.Function(
        f"gpvar_{structure}_{kernel}_{M}",
        [z, p, pv],
        [ca.vertcat(*outs)],
        ["z", "p", "pv"],
        ["var"],
    )


def param_size(structure: str, n: int, max_points: int) -> int:
    """n_params of a GPLaw: M n d (inputs) + M n (weights) + n d (scales) + n (means)."""
    d = input_dims(structure, n)
    return max_points * n * d + max_points * n + n * d + n


def unpack_params(p: np.ndarray, structure: str, n: int, M: int):
    """p (n_params,) -> (Xw: n arrays (M, d), beta (n, M), w (n, d), y_mean (n,)), views of p."""
    d = input_dims(structure, n)
    off = 0
    Xw = []
    for _ in range(n):
        Xw.append(p[off : off + M * d].reshape(M, d))
        off += M * d
    beta = p[off : off + n * M].reshape(n, M)
    off += n * M
    w = p[off : off + n * d].reshape(n, d)
    off += n * d
    return Xw, beta, w, p[off : off + n]


__all__ = [
    "KERNEL_SCALE",
    "mean_function",
    "param_size",
    "rho",
    "unpack_params",
    "variance_function",
]
