"""A study as a matrix: a base experiment and axes, expanded to named points.

A sweep (a file in ``configs/sweeps/`` or an entry of a study's ``matrices:``)::

    name: stiffness              # names the sweep (its folder, the default run names)
    base: ../experiments/case1_nominal.yaml   # an experiment config (relative to this file)
    set: [sim.duration=1.5]      # fixed overrides of every point (optional)
    run_name: "{case}_{scenario}{mpc}"   # optional; default: <name>_<label>_<label>...
    axes:                        # a mapping (product of the axes) or a list of mappings
      case: [../cases/case1.yaml, ../cases/case2.yaml]        # a section, by file
      mpc: {values: [../mpc/report.yaml, ../mpc/near_limit.yaml], labels: ["", _near_limit]}
      scenario.predictor.k1: {linspace: [500, 1500, 11]}       # any field path
      sim.seed: {seeds: 5}                                     # 0 .. 4
    combine: product             # or zip (every axis the same length)

With a list of mappings, the axes inside one mapping are zipped (same length) and the mappings
are combined by product: ``[{a: [1, 2]}, {b: [x, y], c: [u, v]}]`` gives (1, x, u), (1, y, v),
(2, x, u), (2, y, v). Value forms: a list; ``{values: [...], labels: [...]}``;
``{linspace: [start, stop, num]}``; ``{geomspace: [start, stop, num]}``; ``{seeds: k}``.

A section axis (robot, mpc, case, scenario, sim) takes section files, resolved relative to the
sweep file; its label is the file's stem. Run names are derived from the labels (``{axis}`` in
``run_name``, dots of a field path written as ``_``: ``{scenario_predictor_k1}``), made valid
names (letters, digits, ``_-.``) and must be unique. Every point is loaded and validated by
:func:`validate` before any work.
"""

from __future__ import annotations

import itertools
import os
import re
import string
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .files import read_yaml
from .schema import ConfigError, describe

SECTION_AXES = ("robot", "mpc", "case", "scenario", "sim")
SWEEP_KEYS = ("name", "base", "set", "run_name", "axes", "combine")
MAX_POINTS = 100_000  # points of one sweep (each is a closed loop: a bigger sweep is a typo)


@dataclass(frozen=True)
class Axis:
    """One axis: a config path, its values (section files as absolute paths) and labels."""

    path: str
    values: tuple[Any, ...]
    labels: tuple[str, ...]

    @property
    def key(self) -> str:
        """The placeholder of this axis in run_name."""
        return self.path.replace(".", "_")


@dataclass(frozen=True)
class Point:
    """One run of a sweep: its name, the base config and the overrides that make it."""

    name: str
    base: Path
    overrides: tuple[str, ...]
    axes: dict[str, Any] = field(default_factory=dict)  # axis path -> value (for manifests)
    labels: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Sweep:
    source: str
    name: str
    base: Path
    fixed: tuple[str, ...]
    groups: tuple[tuple[Axis, ...], ...]
    run_name: str | None = None

    def points(self) -> list[Point]:
        """Every point, in order (the last axis varies fastest)."""
        out = []
        for combo in itertools.product(*[self._zipped(g) for g in self.groups]):
            chosen = [pair for group in combo for pair in group]
            sets = list(self.fixed)
            axes, labels = {}, {}
            for axis, (value, label) in chosen:
                sets.append(f"{axis.path}={_yaml_value(value)}")
                axes[axis.path] = value
                labels[axis.key] = label
            out.append(Point(self._name(labels), self.base, tuple(sets), axes, labels))
        return out

    @staticmethod
    def _zipped(group: tuple[Axis, ...]) -> list[list[tuple[Axis, tuple[Any, str]]]]:
        return [
            [(a, (a.values[i], a.labels[i])) for a in group] for i in range(len(group[0].values))
        ]

    def _name(self, labels: dict[str, str]) -> str:
        if self.run_name:
            raw = fill_template(self.run_name, labels)
        else:
            raw = "_".join([self.name, *[v for v in labels.values() if v]])
        return safe_name(raw)

    def __len__(self) -> int:
        return int(np.prod([len(g[0].values) for g in self.groups])) if self.groups else 1


def fill_template(template: str, labels: dict[str, str]) -> str:
    """``{key}`` placeholders replaced by labels (``{{`` / ``}}`` for braces). Only plain
    keys: no format specs, conversions, attributes or indices (a run name is not code).
    Raises KeyError (unknown key) or ValueError (anything else)."""
    out = []
    for literal, key, spec, conversion in string.Formatter().parse(template):
        out.append(literal)
        if key is None:
            continue
        if spec or conversion or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key):
            raise ValueError(
                f"{{{key}{'!' + conversion if conversion else ''}"
                f"{':' + spec if spec else ''}}} is not a plain {{axis}} placeholder"
            )
        out.append(labels[key])
    return "".join(out)


def safe_name(raw: str) -> str:
    """A run name from labels: invalid characters become '-', at most 100 characters."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "-", raw).strip("-.") or "run"
    return name.replace("..", ".")[:100]


def _yaml_value(v: Any) -> str:
    if v is None:  # an optional section left out (e.g. sim.sensors: the exact state)
        return "null"
    if isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_yaml_value(x) for x in v) + "]"
    if isinstance(v, dict):  # a (part of a) section: flow style
        return "{" + ", ".join(f"{k}: {_yaml_value(x)}" for k, x in v.items()) + "}"
    return str(v)


def _label(path: str, value: Any) -> str:
    if path in SECTION_AXES and isinstance(value, str):
        return Path(value).stem
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):
        return "x".join(_label("", v) for v in value)
    return str(value)


def _values(spec: Any, file: str, where: str) -> tuple[list[Any], list[str] | None]:
    """An axis spec -> (values, labels or None)."""
    if isinstance(spec, list):
        return list(spec), None
    if not isinstance(spec, dict) or len(spec) == 0:
        raise ConfigError(
            file,
            where,
            "expected a list of values or one of {values: [...], "
            "linspace: [a, b, n], geomspace: [a, b, n], seeds: k}",
        )
    kinds = set(spec) - {"labels"}
    if len(kinds) != 1 or kinds - {"values", "linspace", "geomspace", "seeds"}:
        raise ConfigError(
            file,
            where,
            f"expected one of values, linspace, geomspace, seeds "
            f"(and labels), got {', '.join(map(str, spec))}",
        )
    kind = kinds.pop()
    arg = spec[kind]
    labels = spec.get("labels")
    if kind == "values":
        if not isinstance(arg, list):
            raise ConfigError(file, f"{where}.values", "expected a list")
        values = list(arg)
    elif kind == "seeds":
        if isinstance(arg, bool) or not isinstance(arg, int) or not 1 <= arg <= MAX_POINTS:
            raise ConfigError(
                file, f"{where}.seeds", f"expected a count 1..{MAX_POINTS}, got {describe(arg)}"
            )
        values = list(range(arg))
    else:
        ok = (
            isinstance(arg, list)
            and len(arg) == 3
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in arg)
            and float(arg[2]).is_integer()
            and 1 <= arg[2] <= MAX_POINTS
        )
        if (
            not ok
            or not all(np.isfinite(arg[:2]))
            or (kind == "geomspace" and (arg[0] <= 0 or arg[1] <= 0))
        ):
            raise ConfigError(
                file,
                f"{where}.{kind}",
                f"expected [start, stop, num] (finite"
                f"{', > 0' if kind == 'geomspace' else ''}"
                f", num >= 1), got {describe(arg)}",
            )
        fn = np.linspace if kind == "linspace" else np.geomspace
        values = [float(v) for v in fn(float(arg[0]), float(arg[1]), int(arg[2]))]
    if labels is not None and (not isinstance(labels, list) or len(labels) != len(values)):
        raise ConfigError(file, f"{where}.labels", f"expected a list of {len(values)} labels")
    return values, None if labels is None else [str(x) for x in labels]


def _axis(path: Any, spec: Any, base_dir: Path, file: str, where: str) -> Axis:
    from .experiment import TOP_KEYS

    if not isinstance(path, str) or not re.fullmatch(
        r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z0-9_]+)*", path
    ):
        raise ConfigError(
            file, where, f"an axis is a config path such as sim.seed, got {describe(path)}"
        )
    if path.split(".")[0] not in TOP_KEYS or path == "name":
        raise ConfigError(
            file,
            f"{where}.{path}",
            f"unknown config path; it must start with one of {', '.join(SECTION_AXES)}",
        )
    values, labels = _values(spec, file, f"{where}.{path}")
    if not values:
        raise ConfigError(file, f"{where}.{path}", "an axis needs at least one value")
    if path in SECTION_AXES:
        for i, v in enumerate(values):
            if isinstance(v, str):
                values[i] = os.path.normpath(base_dir / v)
    labels = labels or [_label(path, v) for v in values]
    return Axis(path, tuple(values), tuple(labels))


def resolve_set(base_dir: Path, item: str) -> str:
    """A ``section=file`` override written in a file: the file relative to that file."""
    key, sep, value = item.partition("=")
    if sep and key.strip() in SECTION_AXES and value.strip() and not os.path.isabs(value.strip()):
        return f"{key.strip()}={os.path.normpath(base_dir / value.strip())}"
    return item


def parse_sweep(data: Any, file: str, base_dir: Path, default_name: str) -> Sweep:
    """A sweep from its mapping (a sweep file's content or a study's matrices entry)."""
    if not isinstance(data, dict):
        raise ConfigError(file, "", "expected a mapping with base and axes")
    for k in data:
        if k not in SWEEP_KEYS:
            raise ConfigError(file, str(k), f"unknown key; allowed: {', '.join(SWEEP_KEYS)}")
    if not isinstance(data.get("base"), str):
        raise ConfigError(file, "base", "expected the path of an experiment config")
    base = Path(os.path.normpath(base_dir / data["base"]))
    name = data.get("name", default_name)
    from .schema import Context, check_name

    check_name(name, Context({}, file), "name")
    fixed = data.get("set") or []
    if not isinstance(fixed, list) or not all(isinstance(s, str) for s in fixed):
        raise ConfigError(file, "set", "expected a list of key.path=value items")
    fixed = [resolve_set(base_dir, s) for s in fixed]
    axes = data.get("axes")
    combine = data.get("combine", "product")
    if combine not in ("product", "zip"):
        raise ConfigError(file, "combine", f"must be product or zip, got {describe(combine)}")
    if isinstance(axes, dict):
        raw_groups = [axes] if combine == "zip" else [{k: v} for k, v in axes.items()]
    elif isinstance(axes, list) and all(isinstance(g, dict) for g in axes):
        raw_groups = axes
    else:
        raise ConfigError(
            file,
            "axes",
            "expected a mapping of config paths to values, or a "
            "list of such mappings (each zipped)",
        )
    groups = []
    seen: set[str] = set()
    for gi, g in enumerate(raw_groups):
        group = tuple(
            _axis(p, v, base_dir, file, "axes" if isinstance(axes, dict) else f"axes[{gi}]")
            for p, v in g.items()
        )
        if not group:
            raise ConfigError(file, f"axes[{gi}]", "an empty group")
        if len({len(a.values) for a in group}) != 1:
            raise ConfigError(
                file,
                f"axes[{gi}]",
                "zipped axes must have the same number of "
                "values: " + ", ".join(f"{a.path} {len(a.values)}" for a in group),
            )
        for a in group:
            if a.path in seen:
                raise ConfigError(file, f"axes.{a.path}", "the same axis twice")
            seen.add(a.path)
        groups.append(group)
    run_name = data.get("run_name")
    if run_name is not None and not isinstance(run_name, str):
        raise ConfigError(file, "run_name", 'expected a template such as "{case}_{mpc}"')
    sweep = Sweep(file, name, base, tuple(fixed), tuple(groups), run_name)
    if len(sweep) > MAX_POINTS:
        raise ConfigError(file, "axes", f"{len(sweep)} points exceed {MAX_POINTS}")
    if run_name is not None:
        keys = {a.key for g in groups for a in g}
        try:
            fill_template(run_name, {k: "" for k in keys})
        except KeyError as e:
            raise ConfigError(
                file, "run_name", f"unknown placeholder {e}; the axes are {', '.join(sorted(keys))}"
            ) from None
        except ValueError as e:
            raise ConfigError(file, "run_name", str(e)) from None
    return sweep


def load_sweep(path: str | Path) -> Sweep:
    path = Path(path)
    return parse_sweep(read_yaml(path), str(path), path.parent, path.stem)


def validate(sweep: Sweep) -> Iterator[tuple[Point, Any]]:
    """Every point loaded and validated (ConfigError naming the point otherwise); unique run
    names. Yields (point, Config)."""
    from .experiment import load

    names: dict[str, int] = {}
    for i, pt in enumerate(sweep.points()):
        if pt.name in names:
            raise ConfigError(
                sweep.source,
                "run_name",
                f"points {names[pt.name]} and {i} are "
                f"both named {pt.name!r}: give "
                f"run_name the axes that tell them apart",
            )
        names[pt.name] = i
        try:
            cfg = load(pt.base, [*pt.overrides, f"name={pt.name}"])
        except ConfigError as e:
            raise ConfigError(sweep.source, f"point {pt.name}", str(e)) from None
        yield pt, cfg


__all__ = [
    "Sweep",
    "Axis",
    "Point",
    "parse_sweep",
    "load_sweep",
    "validate",
    "safe_name",
    "resolve_set",
]
