"""Validated configuration of data collection and training .

A learning config file is YAML with a top-level ``collect:`` and/or ``train:`` section and an
optional ``robot:`` section (an inline mapping or a path to a robot file, relative to the file
that names it; default: the report's Table 1 robot). ``name:`` is optional. Validation uses the
framework of :mod:`flexjoint.config`: unknown keys, wrong types, out-of-range values and wrong
per-joint lengths raise :class:`~flexjoint.config.ConfigError` (one line: ``file: field:
message``). ``--set key.path=value`` overrides are parsed as YAML and validated like file values.

Collection sources (each on when its ``n_points`` > 0; combine freely, as in the report):

* ``open_loop`` (a): feed-forward torques computed from random smooth reference trajectories by
  the rigid-arm inverse dynamics (links and rotors lumped, tau = (M + B) qdd + c + g + (D_l +
  D_m) qd), applied open loop; optionally a motor-side PD (``kp``, ``kd``) towards the
  reference (it uses no knowledge of psi).
* ``exciting`` (b): gravity compensation at the start plus a sum of sines per joint
  (prominent oscillatory torque).
* ``extreme`` (c): bang-bang torque pulses of random sign and length, which swing the motor
  against the link and give large deflections |q - theta| (about 0.1-0.3 rad at 100 Nm).
* ``test``: held-out exciting trajectories (own random stream), sampled every ``stride``
  steps; the evaluation set of ``train`` (report figs. 5-6).

The sections' fields (frozen dataclasses, their defaults, units and ranges) are in
:mod:`flexjoint.config.learning_schema`; here: loading, the checks across fields, and the
loaded config (:class:`Loaded`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .experiment_checks import MAX_STEPS
from .files import read_sections
from .learning_schema import (
    CollectConfig,
    ExcitingSource,
    ExtremeSource,
    FilterConfig,
    GPConfig,
    HoldoutSource,
    NNConfig,
    NoiseConfig,
    OpenLoopSource,
    TrainConfig,
)
from .robot import RobotConfig, resolve_law, validate_robot
from .schema import (
    ConfigError,
    Context,
    broadcast,
    check_name,
    parse_section,
    plain,
)

# ---------------------------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------------------------

TOP_KEYS = ("name", "robot", "collect", "train")


@dataclass(frozen=True)
class Loaded:
    """A loaded learning config: the section, the robot, the resolved YAML text and where it
    came from."""

    name: str
    section: Any  # CollectConfig | TrainConfig
    robot: RobotConfig
    text: str
    source: str
    base_dir: str
    ctx: Context | None = field(default=None, compare=False, repr=False)

    def error(self, field: str, message: str) -> ConfigError:
        """A ConfigError about ``field`` naming the file (or --set item) it came from: for
        problems found after loading (a plant that diverges under an excitation, ...)."""
        return (self.ctx or Context({}, self.source)).error(field, message)


def _read_raw(path: Path, overrides) -> tuple[dict, Context]:
    """The top-level mapping with section files read in (shared with flexjoint.config)."""
    return read_sections(
        Path(path),
        list(TOP_KEYS),
        ["robot", "collect", "train"],
        overrides,
        unwrap={"robot": "robot"},
    )


def _robot(data: dict, ctx: Context) -> RobotConfig:
    return validate_robot(parse_section(RobotConfig, data.get("robot") or {}, ctx, "robot"), ctx)


def _name(data: dict, ctx: Context, path: Path) -> str:
    return check_name(data.get("name", path.stem), ctx, "name")


def _text(name: str, robot: RobotConfig, key: str, section: Any) -> str:
    resolved = {"name": name, "robot": plain(robot), key: plain(section)}
    return yaml.safe_dump(resolved, sort_keys=False, default_flow_style=None, width=100)


def _validate_collect(c: CollectConfig, n: int, ctx: Context) -> CollectConfig:
    c = broadcast(c, n, ctx, "collect")
    for i, (lo, hi) in enumerate(zip(c.q0_low, c.q0_high)):
        if lo > hi:
            raise ctx.error(
                "collect.q0_low", f"joint {i + 1}: q0_low {lo:g} rad is above q0_high {hi:g} rad"
            )
    f = c.filter
    if f.method == "savgol":
        if f.window % 2 == 0:
            raise ctx.error("collect.filter.window", f"must be odd for savgol, got {f.window}")
        if f.order >= f.window:
            raise ctx.error("collect.filter.order", f"must be < window = {f.window}, got {f.order}")
    if f.method == "moving_average" and f.window % 2 == 0:
        raise ctx.error("collect.filter.window", f"must be odd (centred average), got {f.window}")
    for key, s in (("exciting", c.exciting), ("test", c.test)):
        if s.f_min > s.f_max:
            raise ctx.error(
                f"collect.{key}.f_min", f"must be <= f_max = {s.f_max:g} Hz, got {s.f_min:g}"
            )
    if c.extreme.pulse_min > c.extreme.pulse_max:
        raise ctx.error(
            "collect.extreme.pulse_min",
            f"must be <= pulse_max = {c.extreme.pulse_max:g} s, got {c.extreme.pulse_min:g}",
        )
    nyquist = 0.5 / c.dt
    for key, fmax in (
        ("open_loop", c.open_loop.f_max),
        ("exciting", c.exciting.f_max),
        ("test", c.test.f_max),
    ):
        if fmax >= nyquist:
            raise ctx.error(
                f"collect.{key}.f_max",
                f"must be below the Nyquist frequency {nyquist:g} Hz of dt = {c.dt:g} s",
            )
    total = 0
    for key, s in c.sources.items():
        steps = int(round(s.duration / c.dt))
        if steps < 2:
            raise ctx.error(
                f"collect.{key}.duration", f"must span at least 2 steps of dt = {c.dt:g} s"
            )
        avail = steps * s.n_trajectories
        if s.n_points > avail:
            raise ctx.error(
                f"collect.{key}.n_points",
                f"{s.n_points} points requested but the source has only {avail} samples",
            )
        total += s.n_points
    if total == 0:
        raise ctx.error(
            "collect",
            "no training points: set n_points > 0 for at least one of open_loop, exciting, extreme",
        )
    if c.test.n_trajectories and int(round(c.test.duration / c.dt)) < 2:
        raise ctx.error("collect.test.duration", f"must span at least 2 steps of dt = {c.dt:g} s")
    steps_all = sum(
        int(round(s.duration / c.dt)) * s.n_trajectories for s in (*c.sources.values(), c.test)
    )
    if steps_all > MAX_STEPS:
        raise ctx.error(
            "collect.dt",
            f"{steps_all:.3g} plant steps (durations x trajectories / dt) exceed {MAX_STEPS:.0e}: "
            f"about {steps_all * 6 * n * 8 / 2**30:.1f} GiB of trajectories; use a larger dt or "
            "shorter excitations",
        )
    return c


def _bounds(value: tuple, init: float, ctx: Context, path: str, init_path: str) -> None:
    if len(value) != 2 or any(isinstance(v, tuple) for v in value):
        raise ctx.error(path, f"expected [low, high], got {len(value)} values")
    lo, hi = value
    if lo > hi:
        raise ctx.error(path, f"low {lo:g} is above high {hi:g}")
    if not lo <= init <= hi:
        raise ctx.error(init_path, f"initial value {init:g} is outside the bounds [{lo:g}, {hi:g}]")


def _validate_train(t: TrainConfig, ctx: Context) -> TrainConfig:
    g = t.gp
    _bounds(
        g.lengthscale_bounds,
        g.lengthscale,
        ctx,
        "train.gp.lengthscale_bounds",
        "train.gp.lengthscale",
    )
    _bounds(
        g.signal_variance_bounds,
        g.signal_variance,
        ctx,
        "train.gp.signal_variance_bounds",
        "train.gp.signal_variance",
    )
    _bounds(g.noise_bounds, g.noise, ctx, "train.gp.noise_bounds", "train.gp.noise")
    if any(isinstance(s, tuple) for s in t.sizes):
        raise ctx.error("train.sizes", "expected a list of integers")
    for s in t.sizes:
        if float(s) != int(s):
            raise ctx.error("train.sizes", f"expected integers, got {s:g}")
    if any(int(s) > t.max_points for s in t.sizes):
        raise ctx.error("train.sizes", f"sizes must be <= train.max_points = {t.max_points}")
    if g.shared_kernel and "full" not in t.structures:
        raise ctx.error(
            "train.gp.shared_kernel",
            "one kernel for the outputs of a full GP: per_joint GPs have different inputs "
            "(set train.structure: full, or compare_structures: true)",
            other="train.structure",
        )
    return t


def load_collect_config(path: str | Path, overrides=()) -> Loaded:
    """Read and validate the ``collect`` section (and the robot) of ``path``.

    Returns :class:`Loaded` with ``section`` a :class:`CollectConfig`. Raises ConfigError.
    """
    path = Path(path)
    data, ctx = _read_raw(path, overrides)
    if "collect" not in data:
        raise ctx.error("collect", "missing required section")
    robot = _robot(data, ctx)
    c = parse_section(CollectConfig, data["collect"] or {}, ctx, "collect")
    c = _validate_collect(c, robot.n_links, ctx)
    name = _name(data, ctx, path)
    return Loaded(
        name, c, robot, _text(name, robot, "collect", c), str(path), str(path.parent), ctx
    )


def load_train_config(path: str | Path, overrides=()) -> Loaded:
    """Read and validate the ``train`` section of ``path``. Returns :class:`Loaded` with
    ``section`` a :class:`TrainConfig`. Raises ConfigError."""
    path = Path(path)
    data, ctx = _read_raw(path, overrides)
    if "train" not in data:
        raise ctx.error("train", "missing required section")
    robot = _robot(data, ctx)
    t = parse_section(TrainConfig, data["train"] or {}, ctx, "train")
    t = _validate_train(t, ctx)
    if t.prior is not None:
        t = dataclasses.replace(t, prior=resolve_law(t.prior, robot.n_links, ctx, "train.prior"))
    name = _name(data, ctx, path)
    return Loaded(name, t, robot, _text(name, robot, "train", t), str(path), str(path.parent), ctx)


def default_collect(**changes) -> CollectConfig:
    """A validated CollectConfig for the 2R robot from Python (tests, scripts)."""
    c = dataclasses.replace(CollectConfig(), **changes) if changes else CollectConfig()
    return _validate_collect(c, 2, Context({}, "<python>"))


__all__ = [
    "CollectConfig",
    "TrainConfig",
    "GPConfig",
    "NNConfig",
    "NoiseConfig",
    "FilterConfig",
    "OpenLoopSource",
    "ExcitingSource",
    "ExtremeSource",
    "HoldoutSource",
    "Loaded",
    "load_collect_config",
    "load_train_config",
    "default_collect",
    "ConfigError",
]
