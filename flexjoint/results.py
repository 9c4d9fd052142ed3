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

import datetime as _dt
import os
import subprocess
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from . import SCHEMA_VERSION, __version__

UNITS = {"t": "s", "q": "rad", "theta": "rad", "qdot": "rad/s", "thetadot": "rad/s",
         "tau": "Nm", "tau_mpc": "Nm", "q_d": "rad", "theta_d": "rad"}


class ResultFileError(Exception):
    """A result, dataset or model file that is missing, corrupt or of another schema."""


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
# provenance
# ---------------------------------------------------------------------------------------------


def git_revision() -> str:
    """The git revision of the flexjoint checkout (with '-dirty' if modified), or 'unknown'."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                             text=True, timeout=5)
        if rev.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=here, capture_output=True, text=True, timeout=5)
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def package_versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {}
    for pkg in ("flexjoint", "casadi", "numpy", "scipy", "scikit-learn", "h5py", "daqp",
                "pyyaml", "typer", "matplotlib"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    import platform

    out["python"] = platform.python_version()
    return out


def provenance(config_text: str = "", seed: int | None = None, **extra) -> dict[str, Any]:
    import hashlib

    prov = {"schema_version": SCHEMA_VERSION, "flexjoint_version": __version__,
            "git_revision": git_revision(),
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "config": config_text,
            "config_digest": hashlib.sha256(config_text.encode()).hexdigest()}
    if seed is not None:
        prov["seed"] = int(seed)
    for k, v in package_versions().items():
        prov[f"version_{k}"] = v
    prov.update(extra)
    return prov


# ---------------------------------------------------------------------------------------------
# atomic HDF5 writing and checked reading
# ---------------------------------------------------------------------------------------------


@contextmanager
def atomic_h5(path: str | Path) -> Iterator[Any]:
    """Open a temporary HDF5 file beside ``path``; on success rename it over ``path``.

    On any exception (including KeyboardInterrupt) the temporary file is removed and an
    existing file at ``path`` is left untouched.
    """
    import h5py

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp.h5", dir=path.parent)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            yield f
            f.flush()
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _set_attrs(obj, attrs: dict[str, Any]) -> None:
    for k, v in attrs.items():
        if v is None:
            continue
        obj.attrs[k] = v


def open_checked(path: str | Path, kind: str):
    """Open an HDF5 file for reading; check it exists, is HDF5, has ``kind`` and our schema."""
    import h5py

    path = Path(path)
    if not path.exists():
        raise ResultFileError(f"{path}: file not found")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise ResultFileError(f"{path}: not a readable HDF5 file (corrupt or truncated?)") \
            from None
    found_kind = f.attrs.get("kind", None)
    if isinstance(found_kind, bytes):
        found_kind = found_kind.decode()
    if found_kind != kind:
        f.close()
        raise ResultFileError(f"{path}: expected a flexjoint {kind} file, found "
                              f"kind={found_kind!r}")
    ver = f.attrs.get("schema_version", None)
    if ver is None or int(ver) != SCHEMA_VERSION:
        f.close()
        raise ResultFileError(f"{path}: schema_version {ver} found, this flexjoint reads "
                              f"schema_version {SCHEMA_VERSION}")
    return f


def write_run(path: str | Path, res: RunResult) -> Path:
    """Write a RunResult atomically; returns the path."""
    path = Path(path)
    with atomic_h5(path) as f:
        f.attrs["kind"] = "run"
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


def _attrs(obj) -> dict[str, Any]:
    out = {}
    for k, v in obj.attrs.items():
        if isinstance(v, bytes):
            v = v.decode()
        elif isinstance(v, np.generic):
            v = v.item()
        out[k] = v
    return out


def read_run(path: str | Path) -> RunResult:
    """Read a run file written by write_run (schema-checked)."""
    f = open_checked(path, "run")
    try:
        tr = Trajectory(**{k: np.asarray(f["trajectory"][k]) for k in UNITS})
        sv = SolverLog(**{k: np.asarray(f["solver"][k]) for k in
                          ("solve_time", "status", "solver_ok", "iterations", "cost")})
        metrics = _attrs(f["metrics"])
        prov = _attrs(f)
        learning = {}
        if "learning" in f:
            learning.update(_attrs(f["learning"]))
            for k in f["learning"]:
                learning[k] = np.asarray(f["learning"][k])
        extra = {}
        for gname in f:
            if gname in ("trajectory", "solver", "metrics", "learning"):
                continue
            g = f[gname]
            extra[gname] = {**_attrs(g), **{k: np.asarray(g[k]) for k in g}}
    except KeyError as e:
        raise ResultFileError(f"{path}: incomplete run file (missing {e})") from None
    finally:
        f.close()
    return RunResult(name=str(prov.get("name", Path(path).stem)), trajectory=tr, solver=sv,
                     metrics=metrics, provenance=prov, learning=learning, extra=extra)


def stored_digest(path: str | Path) -> str | None:
    """The config digest stored in a run file, or None if unreadable."""
    try:
        f = open_checked(path, "run")
    except ResultFileError:
        return None
    try:
        d = f.attrs.get("config_digest")
        return d.decode() if isinstance(d, bytes) else (str(d) if d is not None else None)
    finally:
        f.close()
