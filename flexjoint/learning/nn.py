"""Shallow neural network model of the elastic torque (report sec. 4.2).

scikit-learn ``MLPRegressor`` with one hidden layer of tanh units, trained on standardised
inputs and targets (``StandardScaler`` means and scales stored as numbers):

    psi(z) = y_scale * (W2' tanh(W1' (z - x_mean) / x_scale + b1) + b2) + y_mean.

Structures as for the GP: ``full`` (one network R^n -> R^n) or ``per_joint`` (one network
R -> R per joint). :class:`NNLaw` implements :class:`flexjoint.model.elastic.ElasticLaw`; its
weights enter ``casadi(z, p)`` through p (size fixed by the architecture).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..config.learning import NNConfig

STRUCTURES = ("full", "per_joint")


@dataclass(frozen=True)
class Net:
    """One network: x_mean, x_scale (d,); W1 (d, h); b1 (h,); W2 (h, o); b2 (o,);
    y_mean, y_scale (o,)."""

    x_mean: np.ndarray
    x_scale: np.ndarray
    W1: np.ndarray
    b1: np.ndarray
    W2: np.ndarray
    b2: np.ndarray
    y_mean: np.ndarray
    y_scale: np.ndarray

    FIELDS = ("x_mean", "x_scale", "W1", "b1", "W2", "b2", "y_mean", "y_scale")

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(k, d) -> (k, o), in the order of operations of scikit-learn."""
        Xs = (X - self.x_mean) / self.x_scale
        H = np.tanh(Xs @ self.W1 + self.b1)
        out = H @ self.W2 + self.b2
        return out * self.y_scale + self.y_mean

    def flat(self) -> np.ndarray:
        return np.concatenate(
            [np.asarray(getattr(self, f), dtype=float).reshape(-1) for f in self.FIELDS]
        )

    @property
    def shapes(self) -> list[tuple[int, ...]]:
        return [np.shape(getattr(self, f)) for f in self.FIELDS]


@dataclass(frozen=True)
class NNData:
    structure: str
    nets: tuple[Net, ...]
    n: int


def fit_sklearn(
    X: np.ndarray,
    Y: np.ndarray,
    cfg: NNConfig | None = None,
    structure: str = "full",
    seed: int = 0,
):
    """Fit; returns a list of (x_scaler, MLPRegressor, y_scaler) per network."""
    from sklearn.neural_network import MLPRegressor
    from sklearn.preprocessing import StandardScaler

    cfg = NNConfig() if cfg is None else cfg
    if structure not in STRUCTURES:
        raise ValueError(f"structure must be one of {', '.join(STRUCTURES)}, got {structure!r}")
    X = np.atleast_2d(np.asarray(X, dtype=float))
    Y = np.atleast_2d(np.asarray(Y, dtype=float))
    rng = np.random.default_rng(seed)
    blocks = (
        [(X, Y)] if structure == "full" else [(X[:, [j]], Y[:, [j]]) for j in range(X.shape[1])]
    )
    out = []
    for Xi, Yi in blocks:
        sx, sy = StandardScaler().fit(Xi), StandardScaler().fit(Yi)
        mlp = MLPRegressor(
            hidden_layer_sizes=(cfg.hidden,),
            activation=cfg.activation,
            solver=cfg.solver,
            alpha=cfg.alpha,
            max_iter=cfg.max_iter,
            random_state=int(rng.integers(2**31 - 1)),
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # ConvergenceWarning on tiny sets is expected
            ys = sy.transform(Yi)
            mlp.fit(sx.transform(Xi), ys[:, 0] if ys.shape[1] == 1 else ys)
        out.append((sx, mlp, sy))
    return out


def sklearn_predict(models, structure: str, Z: np.ndarray) -> np.ndarray:
    """scikit-learn's own prediction (k, n) at Z (k, n)."""
    Z = np.atleast_2d(np.asarray(Z, dtype=float))
    cols = []
    for j, (sx, mlp, sy) in enumerate(models):
        Zi = Z if structure == "full" else Z[:, [j]]
        y = mlp.predict(sx.transform(Zi))
        cols.append(sy.inverse_transform(np.asarray(y).reshape(len(Z), -1)))
    return np.hstack(cols)


def export_sklearn(models, structure: str, n: int) -> NNData:
    nets = []
    for sx, mlp, sy in models:
        nets.append(
            Net(
                x_mean=np.asarray(sx.mean_, float),
                x_scale=np.asarray(sx.scale_, float),
                W1=np.asarray(mlp.coefs_[0], float),
                b1=np.asarray(mlp.intercepts_[0], float),
                W2=np.asarray(mlp.coefs_[1], float),
                b2=np.asarray(mlp.intercepts_[1], float),
                y_mean=np.asarray(sy.mean_, float),
                y_scale=np.asarray(sy.scale_, float),
            )
        )
    return NNData(structure=structure, nets=tuple(nets), n=n)


def fit_nn(
    X: np.ndarray,
    Y: np.ndarray,
    cfg: NNConfig | None = None,
    structure: str = "full",
    seed: int = 0,
    prior: Any = None,
) -> NNLaw:
    """Fit and export: X, Y (m, n) -> NNLaw (with a ``prior``: on the residual Y - prior(X),
    predicting prior(z) + NN(z))."""
    from .gp_law import residual

    X = np.atleast_2d(np.asarray(X, dtype=float))
    R = residual(prior, X, Y)
    return NNLaw(
        export_sklearn(fit_sklearn(X, R, cfg, structure, seed), structure, X.shape[1]), prior=prior
    )


class NNLaw:
    """The network as an elastic law (protocol of :mod:`flexjoint.model.elastic`)."""

    name = "nn"

    def __init__(self, data: NNData, prior: Any = None):
        self.data = data
        self.prior = prior
        self._p = np.concatenate([net.flat() for net in data.nets])
        self._fn = None

    @property
    def n(self) -> int:
        return self.data.n

    @property
    def n_params(self) -> int:
        return int(self._p.size)

    @property
    def hidden(self) -> int:
        return int(self.data.nets[0].W1.shape[1])

    def params(self) -> np.ndarray:
        return self._p.copy()

    def function(self):
        if self._fn is None:
            self._fn = self._build()
        return self._fn

    def casadi(self, z, p=None):
        import casadi as ca

        out = self.function()(z, ca.DM(self._p) if p is None else p)
        return out if self.prior is None else self.prior.casadi(z) + out

    def numpy(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        Z = np.atleast_2d(z)
        if self.data.structure == "full":
            out = self.data.nets[0].predict(Z)
        else:
            out = np.hstack([net.predict(Z[:, [j]]) for j, net in enumerate(self.data.nets)])
        if self.prior is not None:
            out = self.prior.numpy(Z) + out
        return out[0] if z.ndim == 1 else out

    def _build(self):
        import casadi as ca

        z = ca.SX.sym("z", self.n)
        p = ca.SX.sym("p", self.n_params)
        off = 0
        outs = []
        for j, net in enumerate(self.data.nets):
            parts = {}
            for f, shp in zip(Net.FIELDS, net.shapes):
                size = int(np.prod(shp)) if len(shp) else 1
                v = p[off : off + size]
                off += size
                if len(shp) == 2:  # row-major (r, c) -> CasADi (r, c)
                    v = ca.reshape(v, shp[1], shp[0]).T
                parts[f] = v
            x = z if self.data.structure == "full" else z[j]
            xs = (x - parts["x_mean"]) / parts["x_scale"]
            h = ca.tanh(ca.mtimes(parts["W1"].T, xs) + parts["b1"])
            o = ca.mtimes(parts["W2"].T, h) + parts["b2"]
            outs.append(o * parts["y_scale"] + parts["y_mean"])
        return ca.Function(
            f"nn_{self.data.structure}", [z, p], [ca.vertcat(*outs)], ["z", "p"], ["psi"]
        )

    def __repr__(self) -> str:
        return f"NNLaw(structure={self.data.structure!r}, hidden={self.hidden})"


def nn_to_h5(group: Any, law: NNLaw) -> None:
    group.attrs["model"] = "nn"
    group.attrs["structure"] = law.data.structure
    group.attrs["n"] = law.n
    group.attrs["n_nets"] = len(law.data.nets)
    for i, net in enumerate(law.data.nets):
        g = group.create_group(f"net{i}")
        for f in Net.FIELDS:
            g.create_dataset(f, data=np.asarray(getattr(net, f), dtype=float))
    if law.prior is not None:
        from ..io.h5 import write_group
        from ..model.laws import law_parameters

        write_group(group, "prior", law_parameters(law.prior))


def nn_from_h5(group: Any) -> NNLaw:
    a = group.attrs
    s = lambda v: v.decode() if isinstance(v, bytes) else str(v)  # noqa: E731
    nets = tuple(
        Net(**{f: group[f"net{i}"][f][()] for f in Net.FIELDS}) for i in range(int(a["n_nets"]))
    )
    data = NNData(structure=s(a["structure"]), nets=nets, n=int(a["n"]))
    check_nn(data)
    prior = None
    if "prior" in group:
        from ..io.h5 import read_group
        from ..model.laws import law_from_parameters

        prior = law_from_parameters(read_group(group["prior"]))
    return NNLaw(data, prior=prior)


def check_nn(data: NNData) -> None:
    """Shapes that chain (x -> W1 -> W2 -> y) and finite numbers; ValueError if not."""
    if data.structure not in STRUCTURES:
        raise ValueError(f"unknown structure {data.structure!r}")
    want = 1 if data.structure == "full" else data.n
    if len(data.nets) != want:
        raise ValueError(f"{len(data.nets)} networks, expected {want} for {data.structure}")
    d = data.n if data.structure == "full" else 1
    for i, net in enumerate(data.nets):
        h = np.shape(net.W1)[1] if np.ndim(net.W1) == 2 else -1
        shapes = [np.shape(getattr(net, f)) for f in Net.FIELDS]
        if shapes != [(d,), (d,), (d, h), (h,), (h, d), (d,), (d,), (d,)]:
            raise ValueError(f"network {i}: shapes {shapes} do not chain for {d} inputs")
        if not all(np.all(np.isfinite(getattr(net, f))) for f in Net.FIELDS):
            raise ValueError(f"network {i} holds non-finite numbers (NaN or inf)")


__all__ = ["Net", "NNData", "NNLaw", "fit_nn", "fit_sklearn", "export_sklearn", "sklearn_predict"]
