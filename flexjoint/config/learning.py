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
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from .experiment import MAX_ANGLE, MAX_STEPS
from .files import read_sections
from .robot import MAX_GP_POINTS, PriorConfig, RobotConfig, resolve_law, validate_robot
from .schema import (
    ConfigError,
    Context,
    Vec,
    broadcast,
    check_name,
    parse_section,
    plain,
    spec,
)

# ---------------------------------------------------------------------------------------------
# collect
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NoiseConfig:
    """Gaussian measurement noise (standard deviations); 0 = off (the report's setting)."""

    q: float = spec(0.0, ge=0, unit="rad", doc="link position noise std")
    theta: float = spec(0.0, ge=0, unit="rad", doc="motor position noise std")
    thetadot: float = spec(0.0, ge=0, unit="rad/s", doc="motor velocity noise std")


MAX_TORQUE_AMPLITUDE = 1.0e4  # Nm: 1000x Table 1's gravity torques; above, only divergence


@dataclass(frozen=True)
class FilterConfig:
    """Optional zero-phase smoothing of the measured thetadot before the backward difference."""

    method: Literal["none", "moving_average", "savgol"] = "none"
    window: int = spec(7, ge=1, le=1001, doc="samples (odd)")
    order: int = spec(2, ge=0, le=10, doc="Savitzky-Golay polynomial order (< window)")


@dataclass(frozen=True)
class OpenLoopSource:
    """(a) Open-loop torques that try to follow random smooth references."""

    n_points: int = spec(0, ge=0, doc="points sampled from this source")
    n_trajectories: int = spec(2, ge=1, le=1000)
    duration: float = spec(1.0, gt=0, le=600, unit="s", doc="per trajectory")
    amplitude: Vec = spec(
        0.5,
        ge=0,
        le=6.283185307179586,  # 2 pi: a larger sum of sine amplitudes only winds the joint up
        per_joint=True,
        unit="rad",
        doc="bound on |q_ref - q0| (sum of the sine amplitudes)",
    )
    f_max: float = spec(
        1.0, gt=0, unit="Hz", doc="frequencies of the sin^4 terms uniform in [f_max/4, f_max]"
    )
    n_sines: int = spec(3, ge=1, le=50)
    kp: float = spec(0.0, ge=0, unit="Nm/rad", doc="motor PD on q_ref - theta; 0: open loop")
    kd: float = spec(0.0, ge=0, unit="Nm s/rad", doc="motor PD on qd_ref - thetadot")


@dataclass(frozen=True)
class ExcitingSource:
    """(b) Prominent oscillatory torque: g(q0) + sum of sines per joint."""

    n_points: int = spec(0, ge=0, doc="points sampled from this source")
    n_trajectories: int = spec(2, ge=1, le=1000)
    duration: float = spec(1.0, gt=0, le=600, unit="s", doc="per trajectory")
    amplitude: Vec = spec(
        30.0,
        ge=0,
        le=MAX_TORQUE_AMPLITUDE,
        per_joint=True,
        unit="Nm",
        doc="bound on |tau - g(q0)| (sum of the sine amplitudes)",
    )
    f_min: float = spec(0.5, gt=0, unit="Hz")
    f_max: float = spec(5.0, gt=0, unit="Hz")
    n_sines: int = spec(4, ge=1, le=50)
    gravity_compensation: bool = spec(True, doc="add g(q0), the torque holding the start")


@dataclass(frozen=True)
class ExtremeSource:
    """(c) Bang-bang pulses: large deflections |q - theta|."""

    n_points: int = spec(0, ge=0, doc="points sampled from this source")
    n_trajectories: int = spec(2, ge=1, le=1000)
    duration: float = spec(0.5, gt=0, le=600, unit="s", doc="per trajectory")
    amplitude: Vec = spec(
        100.0, ge=0, le=MAX_TORQUE_AMPLITUDE, per_joint=True, unit="Nm", doc="pulse height"
    )
    pulse_min: float = spec(0.02, gt=0, unit="s", doc="shortest pulse")
    pulse_max: float = spec(0.1, gt=0, unit="s", doc="longest pulse")
    gravity_compensation: bool = spec(True, doc="add g(q0)")


@dataclass(frozen=True)
class HoldoutSource:
    """Held-out exciting trajectories for evaluation (like source b, own random stream)."""

    n_trajectories: int = spec(1, ge=0, le=1000, doc="0: no test set")
    duration: float = spec(1.0, gt=0, le=600, unit="s")
    stride: int = spec(5, ge=1, doc="keep every stride-th step")
    amplitude: Vec = spec(
        30.0,
        ge=0,
        le=MAX_TORQUE_AMPLITUDE,
        per_joint=True,
        unit="Nm",
        doc="bound on |tau - g(q0)| (sum of the sine amplitudes)",
    )
    f_min: float = spec(0.5, gt=0, unit="Hz")
    f_max: float = spec(5.0, gt=0, unit="Hz")
    n_sines: int = spec(4, ge=1, le=50)
    gravity_compensation: bool = True


@dataclass(frozen=True)
class CollectConfig:
    """The ``collect`` section: excitation of the true plant and sampling of n_d points."""

    seed: int = spec(0, ge=0, doc="root of every random stream (numpy SeedSequence)")
    dt: float = spec(1.0e-3, gt=0, le=0.1, unit="s", doc="sampling period Ts")
    plant_integrator: Literal["euler", "rk4"] = "euler"
    plant_substeps: int = spec(1, ge=1, le=1000)
    sampling: Literal["spread", "random"] = spec("spread", doc="spread: evenly in time")
    q0_low: Vec = spec(
        -1.5707963267948966,
        ge=-MAX_ANGLE,
        le=MAX_ANGLE,
        per_joint=True,
        unit="rad",
        doc="start configurations uniform in [q0_low, q0_high], at rest",
    )
    q0_high: Vec = spec(1.5707963267948966, ge=-MAX_ANGLE, le=MAX_ANGLE, per_joint=True, unit="rad")
    noise: NoiseConfig = spec(factory=NoiseConfig)
    filter: FilterConfig = spec(factory=FilterConfig)
    open_loop: OpenLoopSource = spec(factory=OpenLoopSource)
    exciting: ExcitingSource = spec(factory=ExcitingSource)
    extreme: ExtremeSource = spec(factory=ExtremeSource)
    test: HoldoutSource = spec(factory=HoldoutSource)

    @property
    def sources(self) -> dict[str, Any]:
        """The training sources by tag: open_loop, exciting, extreme."""
        return {"open_loop": self.open_loop, "exciting": self.exciting, "extreme": self.extreme}


# ---------------------------------------------------------------------------------------------
# train
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GPConfig:
    """Gaussian process: constant * (RBF | Matern) + white noise, fitted by marginal likelihood
    (scikit-learn ``GaussianProcessRegressor``). Variances are in normalised-y units when
    ``normalize_y``."""

    kernel: Literal["rbf", "matern32", "matern52"] = "rbf"
    ard: bool = spec(True, doc="one lengthscale per input dimension")
    lengthscale: float = spec(0.1, gt=0, unit="rad", doc="initial lengthscale")
    lengthscale_bounds: tuple = spec((1.0e-3, 1.0e3), gt=0, unit="rad")
    signal_variance: float = spec(1.0, gt=0, doc="initial signal variance")
    signal_variance_bounds: tuple = spec((1.0e-3, 1.0e4), gt=0)
    noise: float = spec(1.0e-4, gt=0, doc="initial white-noise variance")
    noise_bounds: tuple = spec(
        (1.0e-6, 1.0),
        gt=0,
        doc="the lower bound keeps duplicates fittable and the dual weights moderate",
    )
    jitter: float = spec(1.0e-10, ge=0, doc="added to the kernel diagonal (sklearn alpha)")
    n_restarts: int = spec(2, ge=0, le=100, doc="optimizer restarts")
    normalize_y: bool = True
    shared_kernel: bool | None = spec(
        None,
        omit_if_none=True,
        doc="structure full: one kernel (lengthscales, signal and noise variance) for all "
        "outputs, fitted jointly, so the NMPC computes each kernel value once for every "
        "output (structure shared in the model file); none/false: one kernel per output",
    )


@dataclass(frozen=True)
class NNConfig:
    """Shallow network: scikit-learn ``MLPRegressor``, one hidden layer, standardised in/out."""

    hidden: int = spec(10, ge=1, le=10000, doc="hidden units")
    activation: Literal["tanh"] = "tanh"
    solver: Literal["lbfgs", "adam"] = "lbfgs"
    max_iter: int = spec(5000, ge=1)
    alpha: float = spec(1.0e-4, ge=0, doc="L2 penalty")


@dataclass(frozen=True)
class TrainConfig:
    """The ``train`` section."""

    structure: Literal["full", "per_joint"] = spec(
        "full", doc="primary models: full = psi(z) in R^n from R^n (report); per_joint = psi_i(z_i)"
    )
    compare_structures: bool = spec(True, doc="also fit and evaluate the other structure")
    sizes: tuple = spec((10.0, 20.0, 50.0, 100.0), ge=1, doc="training-set sizes to evaluate")
    seed: int = spec(0, ge=0)
    max_points: int = spec(
        200,
        ge=1,
        le=MAX_GP_POINTS,
        doc="largest training set accepted (the stored GP has "
        "one slot per training point; load_law(max_points=...) resizes)",
    )
    gp: GPConfig = spec(factory=GPConfig)
    nn: NNConfig = spec(factory=NNConfig)
    prior: PriorConfig | None = spec(
        None,
        omit_if_none=True,
        doc="an analytic law: the GP and the NN learn the residual psi - prior(z) and "
        "predict prior(z) + model(z) (stored with the models)",
    )

    @property
    def size_list(self) -> list[int]:
        return [int(s) for s in self.sizes]

    @property
    def structures(self) -> list[str]:
        other = "per_joint" if self.structure == "full" else "full"
        return [self.structure, other] if self.compare_structures else [self.structure]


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
