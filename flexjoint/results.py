"""Run results as data, and their HDF5 files.

One file per run (layout in ``shared/DESIGN.md``)::

    /                attrs: kind="run", schema_version, flexjoint_version, git_revision, created,
                     seed, config (resolved YAML), config_digest, name, scenario, case, versions
    /trajectory      t, q, theta, qdot, thetadot, tau, tau_mpc, q_d, theta_d   (attrs: units)
    /solver          solve_time, status, solver_ok, iterations, cost          (one row per step)
    /metrics         attrs: final_error, settling_time, ... (see metrics.py)
    /learning        (GP scenarios) dataset sizes, retrain times, prediction errors

Files are written atomically: to a temporary file in the same folder, flushed, then renamed
over the final name, so an interrupted run never leaves a file that looks finished.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import h5 as _h5
from .h5 import FileFormatError

UNITS = {"t": "s", "q": "rad", "theta": "rad", "qdot": "rad/s", "thetadot": "rad/s",
         "tau": "Nm", "tau_mpc": "Nm", "q_d": "rad", "theta_d": "rad"}


ResultFileError = FileFormatError  # a run file that is missing, corrupt or of another schema


@dataclass
class Trajectory:
    """Closed-loop samples. t: (T,) [s]; q, theta, qdot, thetadot: (T, n) at t; tau, tau_mpc:
    (T, n) applied on [t_k, t_k + Ts) (the last row repeats nothing: len(t) = steps + 1 for
    states, steps for inputs); q_d, theta_d: (n,)."""

    t: np.ndarray
    q: np.ndarray
    theta: np.ndarray
    qdot: np.ndarray
    thetadot: np.ndarray
    tau: np.ndarray
    tau_mpc: np.ndarray
    q_d: np.ndarray
    theta_d: np.ndarray

    @property
    def error_norm(self) -> np.ndarray:
        """||q(t) - q_d|| (T,) [rad]."""
        return np.linalg.norm(self.q - self.q_d, axis=1)


@dataclass
class SolverLog:
    """Per control step: solve_time [s], status (0 ok, 1 plan fallback, 2 gravity fallback),
    solver_ok, iterations, cost."""

    solve_time: np.ndarray
    status: np.ndarray
    solver_ok: np.ndarray
    iterations: np.ndarray
    cost: np.ndarray


@dataclass
class RunResult:
    name: str
    trajectory: Trajectory
    solver: SolverLog
    metrics: dict[str, float]
    provenance: dict[str, Any]
    learning: dict[str, np.ndarray] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def plot(self, ax=None, **kw):
        """Link position errors on an Axes (delegates to flexjoint.plotting)."""
        from .plotting import plot_link_errors

        return plot_link_errors(self, ax=ax, **kw)


# ---------------------------------------------------------------------------------------------
# provenance and files (shared helpers in flexjoint.h5)
# ---------------------------------------------------------------------------------------------


def provenance(config_text: str = "", seed: int | None = None, **extra) -> dict[str, Any]:
    """Provenance of a run: versions, git revision, time, the resolved config and its digest."""
    import hashlib

    prov = _h5.provenance({"config": config_text,
                           "config_digest": hashlib.sha256(config_text.encode()).hexdigest()})
    if seed is not None:
        prov["seed"] = int(seed)
    prov.update(extra)
    return prov


def _set_attrs(obj, attrs: dict[str, Any]) -> None:
    _h5.write_dict_attrs(obj, {k: v for k, v in attrs.items() if v is not None})


def write_run(path: str | Path, res: RunResult) -> Path:
    """Write a RunResult atomically; returns the path."""
    path = Path(path)
    with _h5.atomic_h5(path, "run") as f:
        f.attrs["name"] = res.name
        _set_attrs(f, res.provenance)
        tr = f.create_group("trajectory")
        for key, unit in UNITS.items():
            d = tr.create_dataset(key, data=np.asarray(getattr(res.trajectory, key)))
            d.attrs["units"] = unit
        sv = f.create_group("solver")
        for key in ("solve_time", "status", "solver_ok", "iterations", "cost"):
            sv.create_dataset(key, data=np.asarray(getattr(res.solver, key)))
        sv["solve_time"].attrs["units"] = "s"
        sv.attrs["status_legend"] = "0 ok; 1 fallback: shifted previous plan; " \
                                    "2 fallback: gravity compensation"
        m = f.create_group("metrics")
        _set_attrs(m, {k: v for k, v in res.metrics.items()})
        if res.learning:
            lg = f.create_group("learning")
            for k, v in res.learning.items():
                if isinstance(v, (str, int, float, bool, np.integer, np.floating)):
                    lg.attrs[k] = v
                else:
                    lg.create_dataset(k, data=np.asarray(v))
        for gname, content in res.extra.items():
            g = f.create_group(gname)
            for k, v in content.items():
                if isinstance(v, (str, int, float, bool, np.integer, np.floating)):
                    g.attrs[k] = v
                else:
                    g.create_dataset(k, data=np.asarray(v))
    return path


def read_run(path: str | Path) -> RunResult:
    """Read a run file written by write_run (kind and schema checked)."""
    with _h5.open_checked(path, "run") as f:
        tr = Trajectory(**{k: np.asarray(f["trajectory"][k]) for k in UNITS})
        sv = SolverLog(**{k: np.asarray(f["solver"][k]) for k in
                          ("solve_time", "status", "solver_ok", "iterations", "cost")})
        metrics = _h5.read_dict_attrs(f["metrics"])
        prov = _h5.read_dict_attrs(f)
        learning = {}
        if "learning" in f:
            learning.update(_h5.read_dict_attrs(f["learning"]))
            for k in f["learning"]:
                learning[k] = np.asarray(f["learning"][k])
        extra = {}
        for gname in f:
            if gname in ("trajectory", "solver", "metrics", "learning"):
                continue
            g = f[gname]
            extra[gname] = {**_h5.read_dict_attrs(g), **{k: np.asarray(g[k]) for k in g}}
    return RunResult(name=str(prov.get("name", Path(path).stem)), trajectory=tr, solver=sv,
                     metrics=metrics, provenance=prov, learning=learning, extra=extra)


def stored_digest(path: str | Path, key: str = "config_digest") -> str | None:
    """A digest stored in a run file (config_digest, inputs_digest), or None if unreadable."""
    try:
        with _h5.open_checked(path, "run") as f:
            d = f.attrs.get(key)
            return d.decode() if isinstance(d, bytes) else (str(d) if d is not None else None)
    except FileFormatError:
        return None
