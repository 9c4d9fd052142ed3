"""Run results as data, and their HDF5 files.

One file per run (also in docs/architecture.md)::

    /                attrs: kind="run", schema_version, flexjoint_version, git_revision, created,
                     seed, config (resolved YAML), config_digest, name, scenario, case, versions
    /trajectory      t, q, theta, qdot, thetadot, tau, tau_mpc, q_d, theta_d   (attrs: units)
    /solver          solve_time, status, solver_ok, iterations, cost, message (one row per step;
                     attrs: status_legend, jit_used_<function>, jit_error)
    /metrics         attrs: final_error, settling_time, ... (see metrics.py)
    /learning        (GP scenarios) dataset sizes, retrain times, prediction errors

Files are written atomically: to a temporary file in the same folder, flushed, then renamed
over the final name, so an interrupted run never leaves a file that looks finished.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config.experiment import stored_law  # re-exported for the report
from ..io import h5 as _h5
from ..io import provenance as _prov
from ..io.h5 import FileFormatError

UNITS = {
    "t": "s",
    "q": "rad",
    "theta": "rad",
    "qdot": "rad/s",
    "thetadot": "rad/s",
    "tau": "Nm",
    "tau_mpc": "Nm",
    "q_d": "rad",
    "theta_d": "rad",
}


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


SOLVER_FIELDS = ("solve_time", "status", "solver_ok", "iterations", "cost", "bound_violation")
EXTRA_SOLVER_FIELDS = (  # only where they exist
    "backoff",
    "backoff_time",
    "preparation_time",
    "background_time",
    "work_time",
    "cpu_time",
    "worker_wait",
    "context_switches",
)


@dataclass
class SolverLog:
    """Per control step (T,): solve_time [s], status (0 ok, 1 plan fallback, 2 gravity
    fallback), solver_ok, iterations, cost, message (the solver's message on a failed step,
    '' otherwise), bound_violation (the solver's plan beyond the torque bound before clipping
    [Nm], <= 0 inside, NaN on failed steps). jit_used: compiled function name -> native
    code was used (False: CasADi's virtual machine, about 10x slower); jit_error: why not."""

    solve_time: np.ndarray
    status: np.ndarray
    solver_ok: np.ndarray
    iterations: np.ndarray
    cost: np.ndarray
    bound_violation: np.ndarray = field(default_factory=lambda: np.zeros(0))
    message: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))
    jit_used: dict[str, bool] = field(default_factory=dict)
    jit_error: str = ""
    preparation_error: str = ""  # split phases: the last preparation's failure ('' if none)
    # uncertainty-aware solvers only: backoff (T, n) [rad] the largest zero-order back-off
    # of each joint's link rows in use at each step, backoff_time (T,) [s] the time of the
    # covariance propagation within the step (0 where none ran)
    extra: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class RunResult:
    name: str
    trajectory: Trajectory
    solver: SolverLog
    metrics: dict[str, float]
    provenance: dict[str, Any]
    learning: dict[str, np.ndarray] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def plot(self, ax: Any = None, **kw: Any) -> Any:
        """Link position errors on a matplotlib Axes (delegates to
        :func:`flexjoint.report.figures.plot_link_errors`; the backend is left alone)."""
        from ..report.figures import plot_link_errors

        return plot_link_errors(self, ax=ax, **kw)


# ---------------------------------------------------------------------------------------------
# provenance and files (shared helpers in flexjoint.io.h5 and flexjoint.io.provenance)
# ---------------------------------------------------------------------------------------------


def provenance(config_text: str = "", seed: int | None = None, **extra: Any) -> dict[str, Any]:
    """Provenance of a run: versions, git revision, time, the resolved config and its digest."""
    import hashlib

    prov = _prov.provenance(
        {"config": config_text, "config_digest": hashlib.sha256(config_text.encode()).hexdigest()}
    )
    if seed is not None:
        prov["seed"] = int(seed)
    prov.update(extra)
    return prov


def machine_info() -> dict[str, Any]:
    """The machine a bench ran on, for its provenance: the CPU's model name (Linux'
    /proc/cpuinfo, else ``platform.processor()``), the logical CPUs and those this process
    may use, the platform and Python."""
    import os
    import platform

    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {
        "machine_cpu": cpu,
        "machine_logical_cpus": os.cpu_count(),
        "machine_usable_cpus": usable,
        "machine_platform": platform.platform(),
        "machine_python": platform.python_version(),
    }


def write_run(
    path: str | Path, res: RunResult, replace_ok: Callable[[Path], bool] | None = None
) -> Path:
    """Write a RunResult atomically; returns the path. ``replace_ok``: see
    :func:`flexjoint.io.h5.atomic_h5` (may a file found there at the end be replaced?)."""
    import h5py

    from ..control.base import STATUS_LEGEND

    path = Path(path)
    with _h5.atomic_h5(path, "run", replace_ok) as f:
        f.attrs["name"] = res.name
        _h5.write_dict_attrs(f, {k: v for k, v in res.provenance.items() if v is not None})
        tr = _h5.write_group(f, "trajectory", {k: getattr(res.trajectory, k) for k in UNITS})
        for key, unit in UNITS.items():
            tr[key].attrs["units"] = unit
        sv = _h5.write_group(f, "solver", {k: getattr(res.solver, k) for k in SOLVER_FIELDS})
        msg = np.asarray(res.solver.message, dtype=object)
        if msg.size == 0:
            msg = np.full(res.solver.status.shape, "", dtype=object)
        sv.create_dataset("message", data=msg, dtype=h5py.string_dtype())
        sv["solve_time"].attrs["units"] = "s"
        sv.attrs["status_legend"] = STATUS_LEGEND
        for name, used in res.solver.jit_used.items():
            sv.attrs[f"jit_used_{name}"] = bool(used)
        sv.attrs["jit_error"] = res.solver.jit_error
        if res.solver.preparation_error:  # (split phases, when a preparation failed)
            sv.attrs["preparation_error"] = res.solver.preparation_error
        for k, v in res.solver.extra.items():
            sv.create_dataset(k, data=np.asarray(v))
        _h5.write_group(f, "metrics", {k: v for k, v in res.metrics.items() if v is not None})
        if res.learning:
            _h5.write_group(f, "learning", res.learning)
        for gname, content in res.extra.items():
            _h5.write_group(f, gname, content)
    return path


def read_run(path: str | Path) -> RunResult:
    """Read a run file written by write_run (kind and schema checked)."""
    with _h5.open_checked(path, "run") as f:
        tr = Trajectory(**{k: np.asarray(f["trajectory"][k]) for k in UNITS})
        g = f["solver"]
        attrs = _h5.read_dict_attrs(g)
        msg = np.array(
            [m.decode() if isinstance(m, bytes) else str(m) for m in g["message"][()]], dtype=object
        )
        sv = SolverLog(
            **{k: np.asarray(g[k]) for k in SOLVER_FIELDS},
            message=msg,
            jit_used={
                k[len("jit_used_") :]: bool(v)
                for k, v in attrs.items()
                if k.startswith("jit_used_")
            },
            jit_error=str(attrs.get("jit_error", "")),
            preparation_error=str(attrs.get("preparation_error", "")),
            extra={k: np.asarray(g[k]) for k in EXTRA_SOLVER_FIELDS if k in g},
        )
        metrics = _h5.read_dict_attrs(f["metrics"])
        prov = _h5.read_dict_attrs(f)
        learning = _h5.read_group(f["learning"]) if "learning" in f else {}
        extra = {
            k: _h5.read_group(f[k])
            for k in f
            if k not in ("trajectory", "solver", "metrics", "learning")
        }
    res = RunResult(
        name=str(prov.get("name", Path(path).stem)),
        trajectory=tr,
        solver=sv,
        metrics=metrics,
        provenance=prov,
        learning=learning,
        extra=extra,
    )
    problem = check_run(res)
    if problem:
        raise FileFormatError(path, f"not a consistent run file: {problem}")
    if "plant" not in prov:  # files written before the plant was recorded: its config says
        prov["plant"] = stored_law(str(prov.get("config", "")))
    return res


def check_run(res: RunResult) -> str:
    """'' if the run's arrays fit together (the shapes of :class:`Trajectory` and
    :class:`SolverLog`), its metrics are numbers and its config is a YAML mapping; else what
    is wrong (one line). Reports and plots rely on this."""
    import yaml

    tr, sv = res.trajectory, res.solver
    T = tr.t.shape[0] if tr.t.ndim == 1 else -1
    if T < 1:
        return f"/trajectory/t has shape {tr.t.shape}, expected (T,) with T >= 1"
    n = tr.q_d.shape[0] if tr.q_d.ndim == 1 else -1
    if n < 1 or tr.theta_d.shape != (n,):
        return f"/trajectory/q_d {tr.q_d.shape} and theta_d {tr.theta_d.shape} must be (n,)"
    for k in ("q", "theta", "qdot", "thetadot"):
        if getattr(tr, k).shape != (T, n):
            return f"/trajectory/{k} has shape {getattr(tr, k).shape}, expected ({T}, {n})"
    for k in ("tau", "tau_mpc"):
        shape = getattr(tr, k).shape
        if len(shape) != 2 or shape[1] != n or shape[0] not in (T - 1, T):
            return f"/trajectory/{k} has shape {shape}, expected ({T - 1}, {n})"
    steps = tr.tau.shape[0]
    for k in SOLVER_FIELDS:
        v = getattr(sv, k)
        if v.shape != (steps,) and not (k == "bound_violation" and v.size == 0):
            return f"/solver/{k} has shape {v.shape}, expected ({steps},)"
    for k, v in res.metrics.items():
        if k != "status" and (isinstance(v, str) or not np.isscalar(v)):
            return f"metric {k} = {v!r} is not a number"
    try:
        cfg = yaml.safe_load(str(res.provenance.get("config", "")) or "{}")
    except yaml.YAMLError:
        return "the stored config is not readable YAML"
    if not isinstance(cfg, dict):
        return "the stored config is not a YAML mapping"
    return ""


def stored_digest(path: str | Path, key: str = "config_digest") -> str | None:
    """A digest stored in a run file (config_digest, inputs_digest), or None if unreadable."""
    try:
        with _h5.open_checked(path, "run") as f:
            d = f.attrs.get(key)
            return d.decode() if isinstance(d, bytes) else (str(d) if d is not None else None)
    except FileFormatError:
        return None
