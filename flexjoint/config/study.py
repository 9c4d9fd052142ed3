"""The study file of ``flexjoint reproduce``: which datasets, models, runs, limits and report.

A study YAML (``configs/study.yaml``) lists the stages; paths are relative to the study file,
outputs relative to ``results``::

    results: ../results
    collect:                        # datasets (flexjoint collect)
      - {config: learning/collect_small.yaml, out: data/small.h5}
    train:                          # models (flexjoint train)
      - {config: learning/train.yaml, data: data/small.h5, out: models/small.h5}
    experiments:                    # closed-loop runs (flexjoint simulate), in parallel
      - experiments/case1_nominal.yaml
    limits:                         # minimum time / settling per case (flexjoint limits)
      - {config: experiments/case1_nominal.yaml}
    report: {out: report}           # figures and tables (flexjoint report)
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from .schema import ConfigError, read_yaml

STUDY_KEYS = ("results", "collect", "train", "experiments", "report", "limits")


@dataclass
class Study:
    source: Path
    results: Path
    collect: list[dict] = field(default_factory=list)
    train: list[dict] = field(default_factory=list)
    experiments: list[Path] = field(default_factory=list)
    limits: list[dict] = field(default_factory=list)
    report: dict | None = None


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


def load_study(path: str | Path) -> Study:
    path = Path(path)
    data = read_yaml(path) or {}
    if not isinstance(data, dict):
        raise ConfigError(str(path), "", "expected a mapping at the top level")
    for k in data:
        if k not in STUDY_KEYS:
            raise ConfigError(str(path), str(k), f"unknown key; allowed: {', '.join(STUDY_KEYS)}")
    base = path.parent
    results = Path(os.path.normpath(base / str(data.get("results", "../results"))))

    def entries(key, required):
        items = data.get(key) or []
        if not isinstance(items, list):
            raise ConfigError(str(path), key, "expected a list")
        out = []
        for i, it in enumerate(items):
            if not isinstance(it, dict) or any(r not in it for r in required):
                raise ConfigError(
                    str(path), f"{key}[{i}]", f"expected a mapping with keys {', '.join(required)}"
                )
            out.append(it)
        return out

    exps = data.get("experiments") or []
    if not isinstance(exps, list) or not all(isinstance(e, str) for e in exps):
        raise ConfigError(str(path), "experiments", "expected a list of config paths")
    rep = data.get("report")
    if rep is not None and not isinstance(rep, dict):
        raise ConfigError(str(path), "report", "expected a mapping such as {out: report}")
    seen: dict[str, str] = {}
    for key in ("collect", "train"):
        for i, it in enumerate(data.get(key) or []):
            where = f"{key}[{i}].out"
            out = inside_results(it["out"], str(path), where)
            if out in seen:
                raise ConfigError(
                    str(path),
                    where,
                    f"writes {out} as {seen[out]} does: every output of a study must be its own",
                )
            seen[out] = where
    if rep is not None:
        inside_results(rep.get("out", "report"), str(path), "report.out")
    return Study(
        source=path,
        results=results,
        collect=entries("collect", ("config", "out")),
        train=entries("train", ("config", "data", "out")),
        experiments=[Path(os.path.normpath(base / e)) for e in exps],
        limits=entries("limits", ("config",)),
        report=rep,
    )


__all__ = ["Study", "load_study", "STUDY_KEYS"]
