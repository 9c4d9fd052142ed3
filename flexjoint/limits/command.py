"""The ``flexjoint limits`` command, the study's ``limits:`` stage and settling / limit ratios.

* :func:`limits_command` computes T* and the minimum settling times for the case of a loaded
  config (and writes them with :func:`flexjoint.limits.store.write_limits`).
* :func:`limits_main` is the body of ``flexjoint limits CONFIG [--out FILE] [--tol ...]``:
  compute or reuse (see :mod:`flexjoint.limits.store`), print, store (default
  ``results/limits/<case>.h5``).
* :func:`run_limits_entry` runs one entry ``{config: ..., tol: [...], n_intervals: N,
  substeps: m}`` of a study file's ``limits:`` list into ``<results>/limits/<case>.h5``.
* :func:`limit_ratios` turns a run's metrics and a limits summary into the ratios of the
  report's summary rows (settling time / minimum settling time at the same tolerance, and
  settling time / T*).

Units: seconds, radians, Nm.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..config import Config, ConfigError, load
from ..io.h5 import check_output_file
from .ocp import min_time
from .results import LimitsError
from .settling import min_settling
from .store import (
    is_limits_file,
    read_limits,
    result_name,
    same_tol,
    stored_is_current,
    summarize,
    write_limits,
)

DEFAULT_TOLS = (1e-2, 1e-3)
DEFAULT_N_INTERVALS = 60
DEFAULT_SUBSTEPS = 4
ENTRY_KEYS = ("config", "set", "tol", "n_intervals", "substeps")
MAX_N_INTERVALS = 2000  # OCP grid: IPOPT's KKT system stays < 1 GiB
MAX_SUBSTEPS = 100
MAX_TOL = 1.0  # rad: a settling band wider than a radian says nothing


def check_tolerances(tols: Sequence[float], where: str, field: str) -> tuple[float, ...]:
    """Settling tolerances in (0, MAX_TOL] rad, or a ConfigError naming ``where``/``field``."""
    out = tuple(float(t) for t in tols)
    if not out or any(not (0 < t <= MAX_TOL) for t in out):
        bad = next((f"{t:g}" for t in out if not (0 < t <= MAX_TOL)), "nothing")
        raise ConfigError(where, field, f"tolerances must be in (0, {MAX_TOL:g}] rad, got {bad}")
    return out


def check_grid(n_intervals: int, substeps: int, where: str, prefix: str = "") -> None:
    """OCP grid sizes within their ranges, or a ConfigError."""
    for key, v, lo, hi in (
        ("n_intervals", n_intervals, 4, MAX_N_INTERVALS),
        ("substeps", substeps, 1, MAX_SUBSTEPS),
    ):
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ConfigError(
                where, f"{prefix}{key}", f"expected an integer in {lo}..{hi}, got {v!r}"
            )


# ---------------------------------------------------------------------------------------------
# compute or reuse
# ---------------------------------------------------------------------------------------------


def limits_command(
    config: Config,
    tol_list: Sequence[float] = (1e-2, 1e-3),
    *,
    out: str | Path | None = None,
    n_intervals: int = 60,
    substeps: int = 4,
    T_end: float | None = None,
    verbose: bool = False,
) -> dict:
    """Compute T* and the minimum settling times for the case in an experiment config (most
    of its length is this docstring).

    Parameters
    ----------
    config: a loaded :class:`flexjoint.config.Config` (robot, case.q_start/q_goal, mpc.u_max,
        mpc.bound_on, mpc.gravity_compensation are used).
    tol_list: settling bands [rad].
    out: optional path of an HDF5 file to write (see :func:`write_limits`).
    n_intervals: grid of both OCPs (phase 1 for settling); substeps: RK4 sub-steps.

    Returns
    -------
    dict with case, T_star [s], settling {tol: {...}} [s], verification errors, solve times
    [s], and ``file`` if written.
    """
    from ..model import build_robot

    robot = build_robot(config.robot)
    case = config.case
    mpc = config.mpc
    gc = bool(getattr(mpc, "gravity_compensation", True))
    mt = min_time(
        robot,
        case.q_start,
        case.q_goal,
        mpc.u_max,
        mpc.bound_on,
        n_intervals=n_intervals,
        substeps=substeps,
        gravity_compensation=gc,
        verbose=verbose,
    )
    results: dict[str, Any] = {"min_time": mt}
    for tol in tol_list:
        sr = min_settling(
            robot,
            case.q_start,
            case.q_goal,
            mpc.u_max,
            tol=float(tol),
            bound_on=mpc.bound_on,
            T_end=T_end,
            n1=n_intervals,
            substeps=substeps,
            gravity_compensation=gc,
            init=mt,
            verbose=verbose,
        )
        results[result_name(sr)] = sr
    summary = summarize(results)
    summary.update(
        case=getattr(case, "name", ""),
        q_start=list(case.q_start),
        q_goal=list(case.q_goal),
        config=getattr(config, "source", ""),
    )
    if out is not None:
        prov = dict(
            config_digest=config.digest,
            config_text=config.text,
            config_source=config.source,
            command="limits",
            n_intervals=n_intervals,
            substeps=substeps,
            tol_list=[float(t) for t in tol_list],
        )
        write_limits(out, results, prov)
        summary["file"] = str(out)
    return summary


def compute_or_reuse(
    cfg: Config,
    out: Path,
    tol_list: Sequence[float] = DEFAULT_TOLS,
    *,
    n_intervals: int = DEFAULT_N_INTERVALS,
    substeps: int = DEFAULT_SUBSTEPS,
    force: bool = False,
) -> tuple[dict, bool]:
    """Summary of the limits for cfg's case, stored in ``out``; (summary, reused)."""
    out = Path(out)
    if not force:
        ok, _ = stored_is_current(out, cfg, tol_list, n_intervals, substeps)
        if ok:
            summary = read_limits(out)["summary"]
            summary.update(case=cfg.case.name, file=str(out), reused=True)
            return summary, True
    summary = limits_command(
        cfg,
        tuple(float(t) for t in tol_list),
        out=out,
        n_intervals=int(n_intervals),
        substeps=int(substeps),
    )
    summary.update(file=str(out), reused=False)
    return summary, False


def format_summary(summary: Mapping[str, Any]) -> list[str]:
    """Lines: T* and the minimum settling time per tolerance, with their checks."""
    lines = []
    T = summary.get("T_star", math.nan)
    res = summary.get("T_star_resolution", math.nan)
    flag = "" if summary.get("T_star_success", True) else f"  [{summary.get('T_star_status')}]"
    lines.append(
        f"{summary.get('case', '')}: T* = {T:.4f} s (bound |{_bound(summary)}| <= "
        f"{_umax(summary)} Nm, grid {1e3 * res:.1f} ms, re-simulation error "
        f"{summary.get('T_star_verify_error', math.nan):.1e}){flag}"
    )
    settle = summary.get("settling", {}) or {}
    for key in sorted(settle, key=lambda k: -float(k)):
        s = settle[key]
        flag = "" if s.get("success", True) else f"  [{s.get('status')}]"
        lines.append(
            f"  minimum settling to {float(s['tol']):g} rad: {s['t1']:.4f} s "
            f"(re-simulated {s.get('sim_settling_time', math.nan):.4f} s, grid "
            f"{1e3 * s.get('resolution', math.nan):.1f} ms){flag}"
        )
    return lines


def _bound(summary) -> str:
    return "tau_MPC" if summary.get("bound_on", "mpc") == "mpc" else "tau"


def _umax(summary) -> str:
    u = summary.get("u_max")
    if isinstance(u, (list, tuple)) and u:
        return f"{u[0]:g}" if all(x == u[0] for x in u) else "/".join(f"{x:g}" for x in u)
    return "?"


def limits_main(
    config_path: str | Path,
    overrides: Sequence[str] = (),
    out: str | Path | None = None,
    tol_list: Sequence[float] = DEFAULT_TOLS,
    echo: Callable[[str], None] = print,
    *,
    force: bool = False,
    n_intervals: int = DEFAULT_N_INTERVALS,
    substeps: int = DEFAULT_SUBSTEPS,
) -> dict:
    """``flexjoint limits CONFIG``: compute (or reuse) T* and the minimum settling times.

    out defaults to ``results/limits/<case>.h5``. An existing file that is not a limits file,
    or holds the limits of other inputs, is not overwritten unless ``force`` (raises
    :class:`flexjoint.limits.LimitsError`). Returns the summary
    (``flexjoint.limits.store.summarize`` plus case, file, reused).
    """
    cfg = load(config_path, list(overrides or []))
    tols = check_tolerances(tol_list or DEFAULT_TOLS, "--tol", "")
    check_grid(n_intervals, substeps, "--n-intervals")
    out = Path(out) if out is not None else Path("results") / "limits" / f"{cfg.case.name}.h5"
    check_output_file(out)
    if out.exists() and not force:
        if not is_limits_file(out):
            raise LimitsError(f"{out}: exists and is not a limits file; use --force to overwrite")
        ok, why = stored_is_current(out, cfg, tols, n_intervals, substeps)
        # a limits file of other inputs is kept: only the grid or tolerances may differ
        if not ok and why.startswith("computed for another"):
            raise LimitsError(
                f"{out}: exists and holds the limits of another robot, case or "
                f"torque bound; use --force to overwrite"
            )
    summary, reused = compute_or_reuse(
        cfg, out, tols, n_intervals=n_intervals, substeps=substeps, force=force
    )
    for line in format_summary(summary):
        echo(line)
    echo(f"{'reused' if reused else 'wrote'} {out}")
    return summary


def _entry_options(study, item: Mapping[str, Any]) -> tuple[tuple[float, ...], int, int]:
    where = str(study.source)
    name = f"limits[{item.get('config')}]"
    for k in item:
        if k not in ENTRY_KEYS:
            raise ConfigError(
                where, f"{name}.{k}", f"unknown key; allowed: {', '.join(ENTRY_KEYS)}"
            )
    tol = item.get("tol", DEFAULT_TOLS)
    tol = [tol] if isinstance(tol, (int, float)) and not isinstance(tol, bool) else tol
    try:
        tols = tuple(float(t) for t in tol)
    except (TypeError, ValueError):
        raise ConfigError(
            where, f"{name}.tol", "expected a number or a list of numbers [rad]"
        ) from None
    tols = check_tolerances(tols, where, f"{name}.tol")
    n_int = item.get("n_intervals", DEFAULT_N_INTERVALS)
    sub = item.get("substeps", DEFAULT_SUBSTEPS)
    check_grid(n_int, sub, where, f"{name}.")
    return tols, n_int, sub


def run_limits_entry(
    study, item: Mapping[str, Any], echo: Callable[[str], None] = print, force: bool = False
) -> Path:
    """One entry of a study's ``limits:`` list -> ``<results>/limits/<case>.h5``.

    ``item``: ``config`` (experiment YAML, relative to the study file; required), ``tol``
    (a number or a list [rad], default 1e-2 and 1e-3), ``n_intervals`` (default 60) and
    ``substeps`` (default 4). Reused when the stored file was computed from the same inputs
    (see the module docstring) unless ``force``; says ``reuse`` or ``run`` through echo.
    """
    if "config" not in item:
        raise ConfigError(str(study.source), "limits", "each entry needs a config")
    tols, n_int, sub = _entry_options(study, item)
    base = Path(study.source).parent
    sets = item.get("set") or []
    if not isinstance(sets, list) or not all(isinstance(x, str) for x in sets):
        raise ConfigError(
            str(study.source),
            f"limits[{item['config']}].set",
            "expected a list of key.path=value items",
        )
    # section files in set are relative to the study file, as every path in it
    from ..config.sweep import resolve_set

    sets = [resolve_set(base, x) for x in sets]
    cfg = load(base / str(item["config"]), sets)
    out = Path(study.results) / "limits" / f"{cfg.case.name}.h5"
    if not force:
        ok, _ = stored_is_current(out, cfg, tols, n_int, sub)
        if ok:
            echo(f"reuse   limits {item['config']} -> {out}")
            return out
    echo(f"run     limits {item['config']} -> {out}")
    summary, _ = compute_or_reuse(cfg, out, tols, n_intervals=n_int, substeps=sub, force=True)
    for line in format_summary(summary):
        echo(f"        {line}")
    return out


# ---------------------------------------------------------------------------------------------
# ratios for the report
# ---------------------------------------------------------------------------------------------


def min_settling_at(limits_summary: Mapping[str, Any], tol: float) -> float:
    settle = limits_summary.get("settling") or {}
    for key, v in settle.items():
        t = v.get("tol", key) if isinstance(v, Mapping) else key
        try:
            if same_tol(float(t), tol):
                return float(v["t1"] if isinstance(v, Mapping) else v)
        except (TypeError, ValueError, KeyError):
            continue
    return math.nan


def limit_ratios(run_metrics: Mapping[str, Any], limits_summary: Mapping[str, Any]) -> dict:
    """Settling / limit ratios of one run (pure; NaN where a number is missing).

    Parameters
    ----------
    run_metrics: a run's metrics (``settling_time`` [s] at ``settle_tol`` [rad]).
    limits_summary: :func:`flexjoint.limits.store.summarize` output (``T_star``, ``settling``
        {tol: {t1, ...}}), or a whole :func:`flexjoint.limits.store.read_limits` result.

    Returns
    -------
    dict: tol [rad], settling_time, min_settling (at the same tol), T_star [s],
    settle_over_min_settling = settling_time / min_settling, settle_over_T_star =
    settling_time / T*.
    """
    s = limits_summary.get("summary", limits_summary) if isinstance(limits_summary, Mapping) else {}
    tol = float(run_metrics.get("settle_tol", math.nan))
    st = run_metrics.get("settling_time")
    st = math.nan if st is None else float(st)
    ms = min_settling_at(s, tol) if tol == tol else math.nan
    T = s.get("T_star")
    T = math.nan if T is None else float(T)

    def ratio(a, b):
        return a / b if (a == a and b == b and b > 0) else math.nan

    return {
        "tol": tol,
        "settling_time": st,
        "min_settling": ms,
        "T_star": T,
        "settle_over_min_settling": ratio(st, ms),
        "settle_over_T_star": ratio(st, T),
    }


__all__ = [
    "limits_command",
    "limits_main",
    "run_limits_entry",
    "limit_ratios",
    "compute_or_reuse",
    "format_summary",
    "min_settling_at",
]
