"""The study file of ``flexjoint reproduce``: which datasets, models, runs, limits and report.

A study YAML (``configs/study.yaml``) lists the stages; paths are relative to the study file,
outputs relative to ``results``::

    results: ../results
    collect:                        # datasets (flexjoint collect)
      - {config: learning/collect_small.yaml, out: data/small.h5}
    train:                          # models (flexjoint train)
      - {config: learning/train.yaml, data: data/small.h5, out: models/small.h5}
    experiments:                    # single runs (flexjoint simulate), by file
      - experiments/3r_nominal.yaml
    matrices:                       # runs as matrices (flexjoint.config.sweep), inline or by file
      - {name: report, base: experiments/case1_nominal.yaml, axes: {case: [...]}}
    limits:                         # minimum time / settling per case (flexjoint limits)
      - {config: experiments/case1_nominal.yaml}
    sweeps:                         # sweep files (flexjoint sweep), into <results>/sweeps/<name>
      - sweeps/stiffness.yaml
    report: {out: report}           # figures and tables (flexjoint report)

Every run writes ``<results>/<name>.h5``; two runs with the same name are refused, as are two
datasets or models with the same output.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .files import read_yaml
from .schema import ConfigError
from .sweep import Point, Sweep, load_sweep, parse_sweep

STUDY_KEYS = (
    "results",
    "collect",
    "train",
    "experiments",
    "matrices",
    "sweeps",
    "report",
    "limits",
)


@dataclass
class Study:
    source: Path
    results: Path
    collect: list[dict] = field(default_factory=list)
    train: list[dict] = field(default_factory=list)
    experiments: list[Path] = field(default_factory=list)
    matrices: list[Sweep] = field(default_factory=list)
    sweeps: list[Sweep] = field(default_factory=list)  # each into <results>/sweeps/<name>
    limits: list[dict] = field(default_factory=list)
    report: dict | None = None

    def points(self) -> list[tuple[str, Point]]:
        """Every run: (where it comes from in the study file, point)."""
        out = [(f"experiments[{i}]", Point("", p, ())) for i, p in enumerate(self.experiments)]
        for i, m in enumerate(self.matrices):
            out += [(f"matrices[{i}] ({m.name})", pt) for pt in m.points()]
        return out


def inside_results(out: object, file: str, where: str) -> str:
    """An output path of a study entry: relative paths stay inside the study's ``results:``
    folder (no ``..`` out of it); an absolute path is taken as written, on purpose."""
    if not isinstance(out, str) or not out.strip() or "\x00" in out:
        raise ConfigError(file, where, f"expected a path, got {out!r:.60}")
    if os.path.isabs(out):
        return os.path.normpath(out)
    norm = os.path.normpath(out)
    if norm == ".." or norm.startswith(".." + os.sep) or norm == ".":
        raise ConfigError(
            file,
            where,
            f"{out!r} leaves the study's results folder; write an "
            f"absolute path to put an output elsewhere on purpose",
        )
    return norm


def _entries(data: dict, key: str, required: tuple[str, ...], file: str) -> list[dict]:
    items = data.get(key) or []
    if not isinstance(items, list):
        raise ConfigError(file, key, "expected a list")
    for i, it in enumerate(items):
        if not isinstance(it, dict) or any(r not in it for r in required):
            raise ConfigError(
                file, f"{key}[{i}]", f"expected a mapping with keys {', '.join(required)}"
            )
    return items


def load_study(path: str | Path) -> Study:
    path = Path(path)
    file = str(path)
    data = read_yaml(path) or {}
    if not isinstance(data, dict):
        raise ConfigError(file, "", "expected a mapping at the top level")
    for k in data:
        if k not in STUDY_KEYS:
            raise ConfigError(file, str(k), f"unknown key; allowed: {', '.join(STUDY_KEYS)}")
    base = path.parent
    results = Path(os.path.normpath(base / str(data.get("results", "../results"))))
    exps = data.get("experiments") or []
    if not isinstance(exps, list) or not all(isinstance(e, str) for e in exps):
        raise ConfigError(file, "experiments", "expected a list of config paths")
    mats: list[Sweep] = []
    for i, m in enumerate(data.get("matrices") or []):
        if isinstance(m, str):
            try:
                mats.append(load_sweep(base / m))
            except ConfigError as e:
                raise ConfigError(file, f"matrices[{i}]", str(e)) from None
        else:
            mats.append(parse_sweep(m, file, base, f"matrix{i}"))
    sweeps: list[Sweep] = []
    for i, m in enumerate(data.get("sweeps") or []):
        if not isinstance(m, str):
            raise ConfigError(file, f"sweeps[{i}]", "expected the path of a sweep file")
        try:
            sweeps.append(load_sweep(base / m))
        except ConfigError as e:
            raise ConfigError(file, f"sweeps[{i}]", str(e)) from None
    if len({s.name for s in sweeps}) != len(sweeps):
        raise ConfigError(file, "sweeps", "two sweeps with the same name (one folder each)")
    rep = data.get("report")
    if rep is not None and not isinstance(rep, dict):
        raise ConfigError(file, "report", "expected a mapping such as {out: report}")
    seen: dict[str, str] = {}
    for key in ("collect", "train"):
        for i, it in enumerate(_entries(data, key, ("config", "out"), file)):
            where = f"{key}[{i}].out"
            out = inside_results(it["out"], file, where)
            if out in seen:
                raise ConfigError(
                    file,
                    where,
                    f"writes {out} as {seen[out]} does: every output of a study must be its own",
                )
            seen[out] = where
    if rep is not None:
        inside_results(rep.get("out", "report"), file, "report.out")
    return Study(
        source=path,
        results=results,
        collect=_entries(data, "collect", ("config", "out"), file),
        train=_entries(data, "train", ("config", "data", "out"), file),
        experiments=[Path(os.path.normpath(base / e)) for e in exps],
        matrices=mats,
        sweeps=sweeps,
        limits=_entries(data, "limits", ("config",), file),
        report=rep,
    )


def validate_study(study: Study) -> list[tuple[Point, Any]]:
    """Every run of the study loaded and validated, names unique: [(point, Config)]."""
    from .experiment import load

    out: list[tuple[Point, Any]] = []
    names: dict[str, str] = {}
    for where, pt in study.points():
        try:
            sets = [*pt.overrides, f"name={pt.name}"] if pt.name else list(pt.overrides)
            cfg = load(pt.base, sets)
        except ConfigError as e:
            raise ConfigError(str(study.source), where, str(e)) from None
        if cfg.name in names:
            raise ConfigError(
                str(study.source),
                where,
                f"{pt.base} ({where}) and {names[cfg.name]} are both named {cfg.name!r}: "
                f"both would write {study.results / (cfg.name + '.h5')}",
            )
        names[cfg.name] = f"{where}: {pt.base}"
        out.append((Point(cfg.name, pt.base, pt.overrides, pt.axes, pt.labels), cfg))
    return out


__all__ = ["Study", "load_study", "validate_study", "inside_results", "STUDY_KEYS"]
