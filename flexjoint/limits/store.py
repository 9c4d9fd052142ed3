"""Limits files (HDF5, ``kind='limits'``): write, read, and whether a stored file still holds.

Layout: root attrs kind, schema_version; /provenance (attrs: the common provenance of every
flexjoint file, git revision, versions, UTC time, plus config_digest, config_text, grid and
tolerances); /results/<name> one group per result (attr ``type`` 'min_time' | 'settling',
scalar fields as attrs, arrays as datasets), names ``min_time`` and ``settling_tol_1e-03`` ...

A stored limits file is reused when it was computed from the same inputs: the limits depend
only on the robot, the case (q_start, q_goal) and the torque bound (mpc.u_max, mpc.bound_on,
mpc.gravity_compensation), so a file made from ``case1_nominal.yaml`` serves
``case1_wrong_stiffness.yaml`` and ``case1_nominal_near_limit.yaml`` alike; the grid
(n_intervals, substeps) must match and the file must hold every requested tolerance.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

import yaml

from ..config import Config
from ..io import h5 as _h5
from ..io import provenance as _prov
from .results import LimitsError, MinTimeResult, SettlingResult

KIND = "limits"
_RESULT_TYPES = {"min_time": MinTimeResult, "settling": SettlingResult}


def result_name(r: MinTimeResult | SettlingResult) -> str:
    if isinstance(r, MinTimeResult):
        return "min_time"
    return f"settling_tol_{r.tol:.0e}"


def write_limits(
    path: str | Path, results: Any, provenance: Mapping[str, Any] | None = None, replace_ok=None
) -> Path:
    """Write limit results (a mapping name -> MinTimeResult | SettlingResult, or a sequence
    of them) atomically, with the common provenance plus ``provenance``."""
    path = Path(path)
    if not isinstance(results, Mapping):
        items = {}
        for r in results:
            name = result_name(r)
            if name in items:
                raise ValueError(f"two results would be named {name}; pass a mapping")
            items[name] = r
        results = items
    for name, r in results.items():
        if not isinstance(r, (MinTimeResult, SettlingResult)):
            raise TypeError(f"result {name}: expected MinTimeResult or SettlingResult")
    content = {
        name: {
            "type": "min_time" if isinstance(r, MinTimeResult) else "settling",
            **{f.name: getattr(r, f.name) for f in fields(r)},
        }
        for name, r in results.items()
    }
    with _h5.atomic_h5(path, KIND, replace_ok) as fh:
        _h5.write_group(fh, "provenance", _prov.provenance(dict(provenance or {})))
        _h5.write_group(fh, "results", content)
    return path


def read_limits(path: str | Path) -> dict:
    """Read a limits file -> {'provenance': dict, 'results': {name: result}, 'summary': dict}.

    Raises :class:`LimitsError` (one line) if the file is not a limits file or has another
    schema version.
    """
    try:
        with _h5.open_checked(path, KIND) as fh:
            prov = _h5.read_group(fh["provenance"])
            out = {}
            for name in fh["results"]:
                d = _h5.read_group(fh["results"][name])
                cls = _RESULT_TYPES[str(d["type"])]
                out[name] = cls(**{f.name: d[f.name] for f in fields(cls) if f.name in d})
    except _h5.FileFormatError as e:
        raise LimitsError(str(e)) from None
    return {"provenance": prov, "results": out, "summary": summarize(out)}


def summarize(results: Mapping[str, Any]) -> dict:
    """Plain (JSON-friendly) summary of results: T*, settling per tol, checks, solve times."""
    s: dict[str, Any] = {"settling": {}}
    for r in results.values():
        if isinstance(r, MinTimeResult):
            s.update(
                T_star=r.T,
                T_star_resolution=r.resolution,
                T_star_status=r.status,
                T_star_success=r.success,
                T_star_verify_error=r.verify_error,
                T_star_verify_q_error=r.verify_q_error,
                T_star_verify_error_ts=r.verify_error_ts,
                T_star_solve_time=r.solve_time,
                bound_on=r.bound_on,
                u_max=r.u_max.tolist(),
                n_intervals=r.n_intervals,
                max_tau_violation=r.max_tau_violation,
            )
        else:
            s["settling"][f"{r.tol:g}"] = dict(
                tol=r.tol,
                t1=r.t1,
                sim_settling_time=r.sim_settling_time,
                resolution=r.resolution,
                T_end=r.T_end,
                status=r.status,
                success=r.success,
                verify_error=r.verify_error,
                max_band_excess=r.max_band_excess,
                solve_time=r.solve_time,
                max_tau_violation=r.max_tau_violation,
            )
    return s


def limits_inputs(config_text: str) -> dict[str, Any]:
    """The parts of a resolved config text that the limits depend on (plain data)."""
    d = yaml.safe_load(config_text) or {}
    mpc = d.get("mpc") or {}
    case = d.get("case") or {}
    return {
        "robot": d.get("robot"),
        "case": {"q_start": case.get("q_start"), "q_goal": case.get("q_goal")},
        "mpc": {k: mpc.get(k) for k in ("u_max", "bound_on", "gravity_compensation")},
    }


def limits_digest(config_text: str) -> str:
    """SHA-256 of :func:`limits_inputs` (stable JSON)."""
    blob = json.dumps(limits_inputs(config_text), sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def same_tol(a: float, b: float) -> bool:
    return abs(float(a) - float(b)) <= 1e-9 * max(abs(float(a)), abs(float(b)))


def stored_is_current(
    path: Path, cfg: Config, tol_list: Sequence[float], n_intervals: int, substeps: int
) -> tuple[bool, str]:
    """(True, why) if the limits file at ``path`` can be reused for cfg; else (False, why)."""
    if not path.exists():
        return False, "no file"
    try:
        stored = read_limits(path)
    except (LimitsError, OSError, KeyError, ValueError) as e:
        return False, f"unreadable ({e})"
    prov = stored["provenance"]
    if str(prov.get("config_digest")) != cfg.digest:
        text = prov.get("config_text")
        if not text or limits_digest(text) != limits_digest(cfg.text):
            return False, "computed for another robot, case or torque bound"
    if int(prov.get("n_intervals", -1)) != int(n_intervals) or int(prov.get("substeps", -1)) != int(
        substeps
    ):
        return False, "computed on another grid"
    have = [float(t) for t in prov.get("tol_list", [])]
    if not all(any(same_tol(t, h) for h in have) for t in tol_list):
        return False, "lacks a requested tolerance"
    return True, "same inputs"


def is_limits_file(path: Path) -> bool:
    try:
        import h5py

        with h5py.File(path, "r") as fh:
            k = fh.attrs.get("kind")
            return (k.decode() if isinstance(k, bytes) else k) == "limits"
    except (OSError, ImportError):
        return False


__all__ = [
    "write_limits",
    "read_limits",
    "summarize",
    "stored_is_current",
    "limits_inputs",
    "limits_digest",
    "is_limits_file",
    "result_name",
    "KIND",
]
