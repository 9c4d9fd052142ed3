"""The experiment config: robot, NMPC, case, scenario and simulation, validated and frozen.

A run is described by one experiment YAML file whose sections (``robot``, ``mpc``, ``case``,
``scenario``, ``sim``) are either inline mappings or paths to section files (relative to the
file that names them). :func:`load` reads the files, applies ``--set`` overrides
(``key.path=value``, values parsed as YAML), validates everything once and returns a frozen
:class:`Config`; :meth:`Config.with_overrides` derives a changed config through the same
validation. Every problem raises :class:`~flexjoint.config.schema.ConfigError` (one line
naming the file, the field path and what is allowed). Unknown keys are errors.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import yaml

from .experiment_checks import input_weight, state_weight, validate_experiment
from .files import apply_overrides, read_sections
from .mpc import MPCConfig  # the mpc section
from .mpc_parts import MAX_ANGLE, LinkLimitsConfig, PDConfig, StateWeights, UncertaintyConfig
from .reference import ReferenceConfig
from .robot import (  # the robot section
    MAX_GP_POINTS,
    ElasticConfig,
    RobotConfig,
    validate_robot,
)
from .schema import (
    ConfigError,
    Context,
    Vec,
    check_name,
    parse_section,
    plain,
    spec,
)


@dataclass(frozen=True)
class CaseConfig:
    """Rest-to-rest set point: start at rest at the static equilibrium of q_start."""

    name: str = spec("case", name=True, doc="names the case in tables and file names")
    q_start: Vec = spec(0.0, ge=-MAX_ANGLE, le=MAX_ANGLE, per_joint=True, unit="rad")
    q_goal: Vec = spec(0.0, ge=-MAX_ANGLE, le=MAX_ANGLE, per_joint=True, unit="rad")
    reference: ReferenceConfig | None = spec(
        None, omit_if_none=True, doc="a trajectory to track (none: regulate to q_goal)"
    )


@dataclass(frozen=True)
class OnlineConfig:
    """Online GP refinement while the robot moves (report sec. 6.4)."""

    enabled: bool = False
    retrains: int = spec(10, ge=1)
    points_per_retrain: int = spec(10, ge=1)
    start: float = spec(0.0, ge=0, unit="s", doc="first retrain time")
    period: float = spec(0.05, gt=0, unit="s", doc="time between retrains")
    selection: Literal["spread", "recent", "random", "space", "variance"] = spec(
        "spread",
        doc="candidates since the last retrain: spread (evenly in time), recent, "
        "random, space (farthest from the GP's data in its own metric: no near-duplicates), "
        "variance (largest posterior variance of the current GP, summed over the joints)",
    )
    optimize_hyperparameters: bool = False
    max_points: int = spec(200, ge=1, le=MAX_GP_POINTS, doc="solver slots for GP training points")
    retrain_delay: int | None = spec(
        None,
        omit_if_none=True,
        ge=1,
        le=100000,
        doc="retrain off the control path (a worker thread, or a process: retrain_worker): "
        "the new model takes effect this many control steps after the data were taken "
        "(none: at once, in the loop)",
    )
    retrain_worker: Literal["thread", "process"] | None = spec(
        None,
        omit_if_none=True,
        doc="with retrain_delay: where the retrains run: a thread (default) or a forked "
        "worker process, which does not share Python's GIL with the control loop (the same "
        "numbers); on a thread where no child process can be made (a daemonic Dask worker)",
    )
    label_window: int | None = spec(
        None,
        omit_if_none=True,
        ge=1,
        le=1000,
        doc="labels from positions only: the motor angle's central second difference over "
        "2w samples (none: the one-step difference of the velocities); for estimated states",
    )


@dataclass(frozen=True)
class ScenarioConfig:
    """What the NMPC's prediction model knows: the plant's law, another one, or a learned one."""

    name: str = spec("nominal", name=True, doc="names the scenario in tables and file names")
    predictor: ElasticConfig | None = spec(
        None, doc="elastic law of the predictor; default: the plant's"
    )
    online: OnlineConfig = spec(factory=OnlineConfig)


@dataclass(frozen=True)
class EstimatorConfig:
    """The state estimator between the encoders and the controller (flexjoint.control.
    estimator): ``kalman`` (an EKF on the controller's own prediction model at sim.dt) or
    ``difference`` (measured positions, finite-difference velocities through a low-pass)."""

    kind: Literal["kalman", "difference"] = "kalman"
    q_std: float = spec(
        10.0, gt=0, le=1e6, unit="rad/s^2", doc="kalman: random-acceleration process noise"
    )
    cutoff_hz: float = spec(100.0, gt=0, le=1e5, unit="Hz", doc="difference: low-pass cutoff")


@dataclass(frozen=True)
class SensorsConfig:
    """Link and motor encoders (flexjoint.model.sensors): no velocity is measured; the
    controller and the online learner see the estimator's state, never the true one."""

    counts_per_rev: int | None = spec(
        None, omit_if_none=True, ge=2, le=2**48, doc="quantisation (none: exact angles)"
    )
    noise_q: float = spec(0.0, ge=0, le=0.1, unit="rad", doc="Gaussian noise std on q")
    noise_theta: float = spec(0.0, ge=0, le=0.1, unit="rad", doc="Gaussian noise std on theta")
    estimator: EstimatorConfig = spec(factory=EstimatorConfig)


@dataclass(frozen=True)
class SimConfig:
    duration: float = spec(1.0, gt=0, le=600, unit="s")
    dt: float = spec(1.0e-3, gt=0, le=0.1, unit="s", doc="control period Ts")
    plant_integrator: Literal["euler", "rk4"] = "euler"
    plant_substeps: int = spec(1, ge=1, le=1000)
    seed: int = spec(0, ge=0)
    settle_tol: float = spec(1.0e-3, gt=0, unit="rad")
    sensors: SensorsConfig | None = spec(
        None, omit_if_none=True, doc="encoders + estimator (none: the exact state is measured)"
    )
    realtime: bool | None = spec(
        None,
        omit_if_none=True,
        doc="pace the loop on the wall clock: each step waits until its sample instant "
        "k Ts (sim.realtime_wait: how), as on a robot (idle time between steps as there); "
        "the numbers are the same",
    )
    realtime_wait: Literal["sleep", "spin", "spin_c"] | None = spec(
        None,
        omit_if_none=True,
        doc="how a paced loop (sim.realtime) waits for the sample instant: sleep (the "
        "default; the CPU idles, and on a VM it wakes with cold caches), spin (a busy "
        "wait that keeps the control thread on its CPU, as a real-time controller on its own "
        "core does; each turn a time.sleep(0), which lets a worker thread take the GIL but "
        "sleeps for the timer slack, ~0.05-0.15 ms) or spin_c (the busy wait in compiled C "
        "with the GIL released, no system call; spin where no C compiler is found, said in "
        "the run's provenance); the numbers are the same",
    )
    pin_threads: bool | None = spec(
        None,
        omit_if_none=True,
        doc="while the loop runs, pin the control thread to the CPU it is on and its helper "
        "threads and processes (a background refresh, a retrain worker) to the other usable "
        "CPUs, restored after (Linux; one loop per machine: loops in parallel may share a "
        "CPU); the numbers are the same",
    )
    realtime_priority: int | None = spec(
        None,
        ge=1,
        le=99,
        omit_if_none=True,
        doc="while the loop runs, the control thread at SCHED_FIFO with this priority "
        "(Linux; root, CAP_SYS_NICE or an rtprio limit: else the run goes on at the normal "
        "policy and its provenance says why): no normal thread or process then takes its "
        "CPU; its helpers started before the loop (a background worker, a retrain process) "
        "one below it (a helper descheduled while it holds the GIL holds up the control "
        "thread), those it starts meanwhile at the normal policy; restored after; one such "
        "loop per machine (loops in parallel may starve their helpers); at "
        "SCHED_FIFO realtime_wait: spin spins hot (no timer slack), spin_c as before; the "
        "numbers are the same",
    )


SECTIONS = {
    "robot": RobotConfig,
    "mpc": MPCConfig,
    "case": CaseConfig,
    "scenario": ScenarioConfig,
    "sim": SimConfig,
}


@dataclass(frozen=True)
class Config:
    """A whole, validated experiment. ``text`` is the resolved YAML (includes inlined,
    overrides applied); ``digest`` its SHA-256, used to recognise an identical run."""

    name: str
    robot: RobotConfig
    mpc: MPCConfig
    case: CaseConfig
    scenario: ScenarioConfig
    sim: SimConfig
    source: str
    text: str
    base_dir: str
    overrides: tuple[str, ...] = ()
    origins: tuple[tuple[str, str], ...] = ()  # (field path prefix, file or --set item)

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    def error(self, field: str, message: str) -> ConfigError:
        """A ConfigError about ``field`` naming the file (or --set item) it came from: for
        problems found after loading (a set point the torque cannot hold, ...)."""
        return Context(dict(self.origins), self.source).error(field, message)

    def resolve_path(self, p: str) -> Path:
        path = Path(p)
        return path if path.is_absolute() else Path(self.base_dir) / path

    def with_overrides(self, *sets: str | Sequence[str]) -> Config:
        """This config with ``--set`` items applied (strings, or lists of them), validated
        again (text and digest follow). Use it instead of ``dataclasses.replace``, which
        skips both."""
        flat: list[str] = []
        for s in sets:
            flat.extend([s] if isinstance(s, str) else list(s))
        if any(not isinstance(s, str) for s in flat):
            raise TypeError("with_overrides: expected 'key.path=value' strings")
        data = yaml.safe_load(self.text)
        origins = dict(self.origins)
        apply_overrides(data, origins, flat, TOP_KEYS, list(SECTIONS))
        return _build(
            data,
            Context(origins, self.source),
            self.name,
            self.source,
            self.base_dir,
            (*self.overrides, *flat),
        )


TOP_KEYS = ["name", *SECTIONS]


def _build(
    data: dict,
    ctx: Context,
    default_name: str,
    source: str,
    base_dir: str,
    overrides: tuple[str, ...],
) -> Config:
    name = check_name(data.get("name", default_name), ctx, "name")
    sections = {
        key: parse_section(cls, data.get(key) or {}, ctx, key) for key, cls in SECTIONS.items()
    }
    if not data.get("case"):
        raise ctx.error(
            "case",
            "missing required section: the set point (name, q_start, "
            "q_goal), inline or the path of a case file",
        )
    cfg = Config(
        name=name,
        **sections,
        source=source,
        text="",
        base_dir=base_dir,
        overrides=tuple(overrides),
        origins=tuple(ctx.origins.items()),
    )
    raw_case = data.get("case")
    cfg = validate_experiment(cfg, ctx, set(raw_case) if isinstance(raw_case, dict) else set())
    resolved = {"name": name, **{k: plain(getattr(cfg, k)) for k in SECTIONS}}
    text = yaml.safe_dump(resolved, sort_keys=False, default_flow_style=None, width=100)
    return dataclasses.replace(cfg, text=text)


def load(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Read, resolve and validate an experiment config. Raises ConfigError."""
    path = Path(path)
    data, ctx = read_sections(path, TOP_KEYS, list(SECTIONS), overrides)
    return _build(data, ctx, path.stem, str(path), str(path.parent), tuple(overrides))


def stored_law(config_text: str) -> str:
    """The plant's elastic law named in a stored config text (robot.elastic.law; the
    schema's default, cubic, when absent)."""
    try:
        cfg = yaml.safe_load(config_text) or {}
        law = ((cfg.get("robot") or {}).get("elastic") or {}).get("law", "cubic")
    except (yaml.YAMLError, AttributeError):
        return "cubic"
    return str(law)


def from_text(text: str, base_dir: str = ".", label: str = "<stored config>") -> Config:
    """Re-load a resolved config text (as stored in a result file)."""
    data = yaml.safe_load(text)
    if not isinstance(data, dict):
        raise ConfigError(label, "", "expected a mapping at the top level")
    return _build(data, Context({}, label), "config", label, base_dir, ())


__all__ = [
    "Config",
    "load",
    "from_text",
    "validate_robot",
    "state_weight",
    "input_weight",
    "SECTIONS",
    "RobotConfig",
    "ElasticConfig",
    "MPCConfig",
    "LinkLimitsConfig",
    "PDConfig",
    "UncertaintyConfig",
    "CaseConfig",
    "ReferenceConfig",
    "ScenarioConfig",
    "OnlineConfig",
    "SimConfig",
    "SensorsConfig",
    "EstimatorConfig",
    "StateWeights",
    "ConfigError",
]
