"""The ``flexjoint limits`` command, the study's ``limits:`` stage and settling / limit ratios.

* :func:`limits_main` is the body of ``flexjoint limits CONFIG [--out FILE] [--tol ...]``: it
  computes T* and the minimum settling times for the case in CONFIG with
  :func:`flexjoint.limits.limits_command`, prints them and stores them in HDF5 (default
  ``results/limits/<case>.h5``).
* :func:`run_limits_entry` runs one entry ``{config: ..., tol: [...], n_intervals: N,
  substeps: m}`` of a study file's ``limits:`` list into ``<results>/limits/<case>.h5``.
* :func:`limit_ratios` turns a run's metrics and a limits summary into the ratios of the
  report's summary rows (settling time / minimum settling time at the same tolerance, and
  settling time / T*).

A stored limits file is reused (nothing is recomputed) when it was computed from the same
inputs: the limits depend only on the robot, the case (q_start, q_goal) and the torque bound
(mpc.u_max, mpc.bound_on, mpc.gravity_compensation), so a file made from
``case1_nominal.yaml`` serves ``case1_wrong_stiffness.yaml`` and ``case1_nominal_near_limit.yaml``
alike; the grid (n_intervals, substeps) must match and the file must hold every requested
tolerance. Units: seconds, radians, Nm.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import yaml

from .config import Config, ConfigError, load

DEFAULT_TOLS = (1e-2, 1e-3)
DEFAULT_N_INTERVALS = 60
DEFAULT_SUBSTEPS = 4
ENTRY_KEYS = ("config", "tol", "n_intervals", "substeps")


# ---------------------------------------------------------------------------------------------
# what the limits depend on
# ---------------------------------------------------------------------------------------------


def limits_inputs(config_text: str) -> dict[str, Any]:
    """The parts of a resolved config text that the limits depend on (plain data)."""
    d = yaml.safe_load(config_text) or {}
    mpc = d.get("mpc") or {}
    case = d.get("case") or {}
    return {"robot": d.get("robot"),
            "case": {"q_start": case.get("q_start"), "q_goal": case.get("q_goal")},
            "mpc": {k: mpc.get(k) for k in ("u_max", "bound_on", "gravity_compensation")}}


def limits_digest(config_text: str) -> str:
    """SHA-256 of :func:`limits_inputs` (stable JSON)."""
    blob = json.dumps(limits_inputs(config_text), sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _same_tol(a: float, b: float) -> bool:
    return abs(float(a) - float(b)) <= 1e-9 * max(abs(float(a)), abs(float(b)))


def stored_is_current(path: Path, cfg: Config, tol_list: Sequence[float],
                      n_intervals: int, substeps: int) -> tuple[bool, str]:
    """(True, why) if the limits file at ``path`` can be reused for cfg; else (False, why)."""
    from .limits import LimitsError, read_limits

    if not path.exists():
        return False, "no file"
    try:
        stored = read_limits(path)
    except (LimitsError, OSError, KeyError, ValueError) as e:
        return False, f"unreadable ({e})"
    prov = stored["provenance"]
    if prov.get("config_digest") != cfg.digest:
        text = prov.get("config_text")
        if not text or limits_digest(text) != limits_digest(cfg.text):
            return False, "computed for another robot, case or torque bound"
    if int(prov.get("n_intervals", -1)) != int(n_intervals) \
            or int(prov.get("substeps", -1)) != int(substeps):
        return False, "computed on another grid"
    have = [float(t) for t in prov.get("tol_list", [])]
    if not all(any(_same_tol(t, h) for h in have) for t in tol_list):
        return False, "lacks a requested tolerance"
    return True, "same inputs"


def _is_limits_file(path: Path) -> bool:
    try:
        import h5py

        with h5py.File(path, "r") as fh:
            k = fh.attrs.get("kind")
            return (k.decode() if isinstance(k, bytes) else k) == "limits"
    except (OSError, ImportError):
        return False


# ---------------------------------------------------------------------------------------------
# compute or reuse
# ---------------------------------------------------------------------------------------------


def compute_or_reuse(cfg: Config, out: Path, tol_list: Sequence[float] = DEFAULT_TOLS, *,
                     n_intervals: int = DEFAULT_N_INTERVALS, substeps: int = DEFAULT_SUBSTEPS,
                     force: bool = False) -> tuple[dict, bool]:
    """Summary of the limits for cfg's case, stored in ``out``; (summary, reused)."""
    from .limits import limits_command, read_limits

    out = Path(out)
    if not force:
        ok, _ = stored_is_current(out, cfg, tol_list, n_intervals, substeps)
        if ok:
            summary = read_limits(out)["summary"]
            summary.update(case=cfg.case.name, file=str(out), reused=True)
            return summary, True
    summary = limits_command(cfg, tuple(float(t) for t in tol_list), out=out,
                             n_intervals=int(n_intervals), substeps=int(substeps))
    summary.update(file=str(out), reused=False)
    return summary, False


def format_summary(summary: Mapping[str, Any]) -> list[str]:
    """Lines: T* and the minimum settling time per tolerance, with their checks."""
    lines = []
    T = summary.get("T_star", math.nan)
    res = summary.get("T_star_resolution", math.nan)
    flag = "" if summary.get("T_star_success", True) else f"  [{summary.get('T_star_status')}]"
    lines.append(f"{summary.get('case', '')}: T* = {T:.4f} s (bound |{_bound(summary)}| <= "
                 f"{_umax(summary)} Nm, grid {1e3 * res:.1f} ms, re-simulation error "
                 f"{summary.get('T_star_verify_error', math.nan):.1e}){flag}")
    settle = summary.get("settling", {}) or {}
    for key in sorted(settle, key=lambda k: -float(k)):
        s = settle[key]
        flag = "" if s.get("success", True) else f"  [{s.get('status')}]"
        lines.append(f"  minimum settling to {float(s['tol']):g} rad: {s['t1']:.4f} s "
                     f"(re-simulated {s.get('sim_settling_time', math.nan):.4f} s, grid "
                     f"{1e3 * s.get('resolution', math.nan):.1f} ms){flag}")
    return lines


def _bound(summary) -> str:
    return "tau_MPC" if summary.get("bound_on", "mpc") == "mpc" else "tau"


def _umax(summary) -> str:
    u = summary.get("u_max")
    if isinstance(u, (list, tuple)) and u:
        return f"{u[0]:g}" if all(x == u[0] for x in u) else "/".join(f"{x:g}" for x in u)
    return "?"


def limits_main(config_path: str | Path, overrides: Sequence[str] = (),
                out: str | Path | None = None, tol_list: Sequence[float] = DEFAULT_TOLS,
                echo: Callable[[str], None] = print, *, force: bool = False,
                n_intervals: int = DEFAULT_N_INTERVALS,
                substeps: int = DEFAULT_SUBSTEPS) -> dict:
    """``flexjoint limits CONFIG``: compute (or reuse) T* and the minimum settling times.

    out defaults to ``results/limits/<case>.h5``. An existing file that is not a limits file,
    or holds the limits of other inputs, is not overwritten unless ``force`` (raises
    :class:`flexjoint.limits.LimitsError`). Returns the summary (``flexjoint.limits.summarize``
    plus case, file, reused).
    """
    from .limits import LimitsError

    cfg = load(config_path, list(overrides or []))
    tols = tuple(float(t) for t in (tol_list or DEFAULT_TOLS))
    for t in tols:
        if not (t > 0 and math.isfinite(t)):
            raise ConfigError("--tol", "", f"tolerances must be > 0 rad, got {t:g}")
    out = Path(out) if out is not None else Path("results") / "limits" / f"{cfg.case.name}.h5"
    if out.exists() and not force:
        if not _is_limits_file(out):
            raise LimitsError(f"{out}: exists and is not a limits file; use --force to "
                              f"overwrite")
        ok, why = stored_is_current(out, cfg, tols, n_intervals, substeps)
        # a limits file of other inputs is kept: only the grid or tolerances may differ
        if not ok and why.startswith("computed for another"):
            raise LimitsError(f"{out}: exists and holds the limits of another robot, case or "
                              f"torque bound; use --force to overwrite")
    summary, reused = compute_or_reuse(cfg, out, tols, n_intervals=n_intervals,
                                       substeps=substeps, force=force)
    for line in format_summary(summary):
        echo(line)
    echo(f"{'reused' if reused else 'wrote'} {out}")
    return summary


def _entry_options(study, item: Mapping[str, Any]) -> tuple[tuple[float, ...], int, int]:
    where = str(study.source)
    name = f"limits[{item.get('config')}]"
    for k in item:
        if k not in ENTRY_KEYS:
            raise ConfigError(where, f"{name}.{k}", f"unknown key; allowed: "
                                                    f"{', '.join(ENTRY_KEYS)}")
    tol = item.get("tol", DEFAULT_TOLS)
    tol = [tol] if isinstance(tol, (int, float)) and not isinstance(tol, bool) else tol
    try:
        tols = tuple(float(t) for t in tol)
    except (TypeError, ValueError):
        raise ConfigError(where, f"{name}.tol", "expected a number or a list of numbers "
                                                "[rad]") from None
    if not tols or any(not (t > 0 and math.isfinite(t)) for t in tols):
        raise ConfigError(where, f"{name}.tol", "tolerances must be > 0 rad")
    ints = []
    for key, default, lo in (("n_intervals", DEFAULT_N_INTERVALS, 4), ("substeps",
                                                                      DEFAULT_SUBSTEPS, 1)):
        v = item.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ConfigError(where, f"{name}.{key}", f"expected an integer >= {lo}, got {v!r}")
        ints.append(v)
    return tols, ints[0], ints[1]


def run_limits_entry(study, item: Mapping[str, Any], echo: Callable[[str], None] = print,
                     force: bool = False) -> Path:
    """One entry of a study's ``limits:`` list -> ``<results>/limits/<case>.h5``.

    ``item``: ``config`` (experiment YAML, relative to the study file; required), ``tol``
    (a number or a list [rad], default 1e-2 and 1e-3), ``n_intervals`` (default 60) and
    ``substeps`` (default 4). Reused when the stored file was computed from the same inputs
    (see the module docstring) unless ``force``; says ``reuse`` or ``run`` through echo.
    """
    if "config" not in item:
        raise ConfigError(str(study.source), "limits", "each entry needs a config")
    tols, n_int, sub = _entry_options(study, item)
    cfg = load(Path(study.source).parent / str(item["config"]))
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


def _min_settling_at(limits_summary: Mapping[str, Any], tol: float) -> float:
    settle = limits_summary.get("settling") or {}
    for key, v in settle.items():
        t = v.get("tol", key) if isinstance(v, Mapping) else key
        try:
            if _same_tol(float(t), tol):
                return float(v["t1"] if isinstance(v, Mapping) else v)
        except (TypeError, ValueError, KeyError):
            continue
    return math.nan


def limit_ratios(run_metrics: Mapping[str, Any], limits_summary: Mapping[str, Any]) -> dict:
    """Settling / limit ratios of one run (pure; NaN where a number is missing).

    Parameters
    ----------
    run_metrics: a run's metrics (``settling_time`` [s] at ``settle_tol`` [rad]).
    limits_summary: :func:`flexjoint.limits.summarize` output (``T_star``, ``settling``
        {tol: {t1, ...}}), or a whole :func:`flexjoint.limits.read_limits` result.

    Returns
    -------
    dict: tol [rad], settling_time, min_settling (at the same tol), T_star [s],
    settle_over_min_settling = settling_time / min_settling, settle_over_T_star =
    settling_time / T*.
    """
    s = limits_summary.get("summary", limits_summary) if isinstance(limits_summary, Mapping) \
        else {}
    tol = float(run_metrics.get("settle_tol", math.nan))
    st = run_metrics.get("settling_time")
    st = math.nan if st is None else float(st)
    ms = _min_settling_at(s, tol) if tol == tol else math.nan
    T = s.get("T_star")
    T = math.nan if T is None else float(T)

    def ratio(a, b):
        return a / b if (a == a and b == b and b > 0) else math.nan

    return {"tol": tol, "settling_time": st, "min_settling": ms, "T_star": T,
            "settle_over_min_settling": ratio(st, ms), "settle_over_T_star": ratio(st, T)}


__all__ = ["limits_main", "run_limits_entry", "limit_ratios", "compute_or_reuse",
           "stored_is_current", "limits_inputs", "limits_digest", "format_summary"]
