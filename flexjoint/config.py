"""Frozen, validated configuration objects.

A run is described by one experiment YAML file whose sections (``robot``, ``mpc``, ``case``,
``scenario``, ``sim``) are either inline mappings or paths to section files (relative to the
file that names them). ``load(path, overrides)`` reads the files, applies ``--set`` overrides
(``key.path=value``, values parsed as YAML), validates everything once and returns a frozen
:class:`Config`. Every problem raises :class:`ConfigError`, whose ``str`` is one line naming the
file, the field path and what is allowed. Unknown keys are errors.

Angles may be written as numbers or as simple expressions of ``pi`` (``pi/4``, ``-pi/2``,
``0.5*pi``).
"""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import math
import operator
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional, Union

import numpy as np
import yaml

Vec = tuple[float, ...]  # per-joint vector; a scalar in YAML is broadcast to n entries


class ConfigError(Exception):
    """A configuration problem: ``file: field: message`` on one line."""

    def __init__(self, file: str, field_path: str, message: str):
        self.file, self.field, self.message = str(file), field_path, message
        super().__init__(str(self))

    def __str__(self) -> str:  # one line, always
        where = f"{self.file}: {self.field}" if self.field else self.file
        return f"{where}: {self.message}".replace("\n", " ")


def spec(default: Any = dataclasses.MISSING, *, ge=None, gt=None, le=None, lt=None, doc="",
         unit="", per_joint=False, length=None, factory=None):
    """A dataclass field with validation metadata (bounds, per-joint broadcast, length)."""
    md = dict(ge=ge, gt=gt, le=le, lt=lt, doc=doc, unit=unit, per_joint=per_joint, length=length)
    if factory is not None:
        return field(default_factory=factory, metadata=md)
    return field(default=default, metadata=md)


# ---------------------------------------------------------------------------------------------
# section schemas
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ElasticConfig:
    """An elastic-torque law. ``cubic``: psi = k1 z + k2 z^3 per joint; ``gp`` / ``nn``: a
    learned model stored in an HDF5 model file (``flexjoint train``)."""

    law: Literal["cubic", "gp", "nn"] = "cubic"
    k1: Vec = spec(1.0e3, gt=0, per_joint=True, unit="Nm/rad", doc="linear stiffness")
    k2: Vec = spec(1.0e2, ge=0, per_joint=True, unit="Nm/rad^3", doc="cubic stiffness")
    model: Optional[str] = spec(None, doc="model file for law gp/nn (relative to the config)")
    n_points: Optional[int] = spec(None, ge=1, doc="use the first n training points (gp)")


@dataclass(frozen=True)
class RobotConfig:
    """Planar nR arm with elastic joints under gravity (report Table 1)."""

    n_links: int = spec(2, ge=1, le=12, doc="number of links n")
    mass: Vec = spec(1.0, gt=0, per_joint=True, unit="kg")
    length: Vec = spec(1.0, gt=0, per_joint=True, unit="m")
    com: Vec = spec(0.4, ge=0, per_joint=True, unit="m", doc="CoM distance from the joint")
    inertia: Vec = spec(1.0, ge=0, per_joint=True, unit="kg m^2", doc="link Izz about the CoM")
    motor_inertia: Vec = spec(1.0, gt=0, per_joint=True, unit="kg m^2", doc="B, rotor Izz")
    motor_mass: Vec = spec(0.0, ge=0, per_joint=True, unit="kg", doc="rotor mass at joint i")
    damping_link: Vec = spec(10.0, ge=0, per_joint=True, unit="Nm s/rad")
    damping_motor: Vec = spec(10.0, ge=0, per_joint=True, unit="Nm s/rad")
    gravity: float = spec(9.81, ge=0, unit="m/s^2", doc="along -y")
    elastic: ElasticConfig = spec(factory=ElasticConfig)


@dataclass(frozen=True)
class WeightsConfig:
    """Stage-cost weights (report eq. 19 plus optional link terms)."""

    theta: float = spec(1.0e3, ge=0, doc="alpha1, regulation |theta_d - theta|^2")
    thetadot: float = spec(1.0, ge=0, doc="alpha2, motor velocity |thetadot|^2")
    smooth: float = spec(1.0e-3, ge=0, doc="alpha3, input change |u_i - u_{i-1}|^2")
    link: float = spec(0.0, ge=0, doc="link error |q - q_d|^2 (not in the report)")
    linkdot: float = spec(0.0, ge=0, doc="link velocity |qdot|^2 (not in the report)")
    lqr_stage: bool = spec(False, doc="add the LQR stage cost dx' Q dx + u' R u (then the "
                                      "NMPC near the set point is the LQR)")


@dataclass(frozen=True)
class LQRConfig:
    """Terminal cost (x_N - x_d)' S (x_N - x_d), S from the discrete Riccati equation."""

    enabled: bool = True
    Q: tuple = spec((10.0, 10.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0),
                    doc="state weight: diagonal (4n) or full 4n x 4n matrix")
    R: tuple = spec((1.0, 1.0), doc="input weight: diagonal (n) or full n x n matrix")
    scale: float = spec(1.0, ge=0, doc="multiplies S in the NMPC cost")


@dataclass(frozen=True)
class TerminalBoxConfig:
    """|theta_k - theta_d| <= eps on the last ``steps`` prediction steps (report eq. 23)."""

    steps: int = spec(5, ge=0, doc="K; 0 disables the box")
    eps: float = spec(0.05, gt=0, unit="rad")
    mode: Literal["soft", "hard"] = "soft"
    penalty_l1: float = spec(1.0e4, ge=0, doc="soft box: weight of sum(slack)")
    penalty_l2: float = spec(1.0e4, ge=0, doc="soft box: weight of sum(slack^2)")


@dataclass(frozen=True)
class IpoptConfig:
    tol: float = spec(1.0e-8, gt=0)
    max_iter: int = spec(200, ge=1)
    hessian: Literal["exact", "limited-memory"] = spec("exact", doc="limited-memory: IPOPT's L-BFGS")


@dataclass(frozen=True)
class MPCConfig:
    """NMPC set-point regulator (report sec. 3 and Table 2)."""

    design: str = spec("report", doc="label of this NMPC design in reports (report, "
                                     "near_limit, ...)")
    solver: Literal["rti", "ipopt"] = spec("rti", doc="rti: one Gauss-Newton QP per step (daqp)"
                                           "; ipopt: converged multiple shooting")
    horizon: int = spec(30, ge=1, le=500, doc="prediction steps p")
    dt_pred: Optional[float] = spec(None, gt=0, unit="s",
                                    doc="prediction interval; default the control period")
    integrator: Literal["euler", "rk4"] = "euler"
    u_max: Vec = spec(100.0, gt=0, per_joint=True, unit="Nm")
    bound_on: Literal["mpc", "total"] = spec("mpc", doc="bound tau_MPC or tau = tau_MPC + g(q_d)")
    gravity_compensation: bool = True
    weights: WeightsConfig = spec(factory=WeightsConfig)
    lqr: LQRConfig = spec(factory=LQRConfig)
    terminal_box: TerminalBoxConfig = spec(factory=TerminalBoxConfig)
    ipopt: IpoptConfig = spec(factory=IpoptConfig)
    qp_solver: Literal["daqp", "qpoases", "osqp"] = spec(
        "daqp", doc="daqp: DAQP, its working set kept from the previous step; qpoases/osqp: "
                    "CasADi plugins (cold-started, slower; need hessian_refresh 1)")
    qp_max_iter: int = spec(1000, ge=1, doc="iteration cap of the QP solver (rti)")
    hessian_refresh: int = spec(10, ge=1, le=1000,
                                doc="rti: rebuild the QP Hessian and constraint Jacobian every "
                                    "k steps; in between, only the gradient and bounds change")
    jit: bool = spec(True, doc="compile the rti rollout and Jacobians to C (cached; falls "
                               "back to CasADi's virtual machine without a compiler)")


@dataclass(frozen=True)
class CaseConfig:
    """Rest-to-rest set point: start at rest at the static equilibrium of q_start."""

    name: str = "case"
    q_start: Vec = spec(0.0, per_joint=True, unit="rad")
    q_goal: Vec = spec(0.0, per_joint=True, unit="rad")


@dataclass(frozen=True)
class OnlineConfig:
    """Online GP refinement while the robot moves (issue 6)."""

    enabled: bool = False
    retrains: int = spec(10, ge=1)
    points_per_retrain: int = spec(10, ge=1)
    start: float = spec(0.0, ge=0, unit="s", doc="first retrain time")
    period: float = spec(0.05, gt=0, unit="s", doc="time between retrains")
    selection: Literal["spread", "recent", "random"] = "spread"
    optimize_hyperparameters: bool = False
    max_points: int = spec(200, ge=1, doc="solver slots for GP training points")


@dataclass(frozen=True)
class ScenarioConfig:
    """What the NMPC's prediction model knows: the plant's law, another one, or a learned one."""

    name: str = "nominal"
    predictor: Optional[ElasticConfig] = spec(None, doc="elastic law of the predictor; "
                                              "default: the plant's")
    online: OnlineConfig = spec(factory=OnlineConfig)


@dataclass(frozen=True)
class SimConfig:
    duration: float = spec(1.0, gt=0, le=600, unit="s")
    dt: float = spec(1.0e-3, gt=0, le=0.1, unit="s", doc="control period Ts")
    plant_integrator: Literal["euler", "rk4"] = "euler"
    plant_substeps: int = spec(1, ge=1, le=1000)
    seed: int = spec(0, ge=0)
    settle_tol: float = spec(1.0e-3, gt=0, unit="rad")


SECTIONS = {"robot": RobotConfig, "mpc": MPCConfig, "case": CaseConfig,
            "scenario": ScenarioConfig, "sim": SimConfig}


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

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    def resolve_path(self, p: str) -> Path:
        path = Path(p)
        return path if path.is_absolute() else Path(self.base_dir) / path


# ---------------------------------------------------------------------------------------------
# parsing
# ---------------------------------------------------------------------------------------------

_BINOPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
           ast.Div: operator.truediv}


def _eval_expr(s: str) -> float:
    """Evaluate a numeric expression of numbers and ``pi`` with + - * /; nothing else."""

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) \
                and not isinstance(node.value, bool):
            return float(node.value)
        if isinstance(node, ast.Name) and node.id == "pi":
            return math.pi
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            v = ev(node.operand)
            return -v if isinstance(node.op, ast.USub) else v
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            return _BINOPS[type(node.op)](ev(node.left), ev(node.right))
        raise ValueError(s)

    return ev(ast.parse(s.strip(), mode="eval"))


class _Ctx:
    def __init__(self, origins: dict[str, str], default_file: str):
        self.origins, self.default_file = origins, default_file

    def file_for(self, path: str) -> str:
        best, best_len = self.default_file, -1
        for prefix, f in self.origins.items():
            if (path == prefix or path.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = f, len(prefix)
        return best

    def error(self, path: str, msg: str, other: str | None = None) -> ConfigError:
        """An error at ``path``; ``other`` names a second field involved (cross-field check),
        whose origin is added when it comes from another file or a --set item."""
        if other is not None and self.file_for(other) != self.file_for(path):
            msg = f"{msg} [{other} from {self.file_for(other)}]"
        return ConfigError(self.file_for(path), path, msg)


def _describe(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _as_float(v: Any, ctx: _Ctx, path: str) -> float:
    if isinstance(v, bool):
        raise ctx.error(path, f"expected a number, got {_describe(v)}")
    if isinstance(v, (int, float)):
        x = float(v)
    elif isinstance(v, str):
        try:
            x = _eval_expr(v)
        except (ValueError, SyntaxError, ZeroDivisionError, TypeError):
            raise ctx.error(path, f"expected a number (or an expression of pi such as pi/4),"
                                  f" got {_describe(v)}") from None
    else:
        raise ctx.error(path, f"expected a number, got {_describe(v)}")
    if not math.isfinite(x):
        raise ctx.error(path, f"expected a finite number, got {_describe(v)}")
    return x


def _check_bounds(x: float, md: dict, ctx: _Ctx, path: str, unit: str = "") -> None:
    u = f" {unit}" if unit else ""
    for key, op, word in (("ge", operator.ge, ">="), ("gt", operator.gt, ">"),
                          ("le", operator.le, "<="), ("lt", operator.lt, "<")):
        b = md.get(key)
        if b is not None and not op(x, b):
            raise ctx.error(path, f"must be {word} {b:g}{u}, got {x:g}")


def _parse_value(tp: Any, v: Any, md: dict, ctx: _Ctx, path: str) -> Any:
    origin = typing.get_origin(tp)
    if origin is Union:  # Optional[X]
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if v is None:
            return None
        return _parse_value(args[0], v, md, ctx, path)
    if origin is Literal:
        allowed = typing.get_args(tp)
        if v not in allowed:
            raise ctx.error(path, f"must be one of {', '.join(map(str, allowed))}; "
                                  f"got {_describe(v)}")
        return v
    if dataclasses.is_dataclass(tp):
        if v is None:
            v = {}
        return _parse_section(tp, v, ctx, path)
    if tp is bool:
        if not isinstance(v, bool):
            raise ctx.error(path, f"expected true or false, got {_describe(v)}")
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, float) and v.is_integer():
                v = int(v)
            else:
                raise ctx.error(path, f"expected an integer, got {_describe(v)}")
        _check_bounds(v, md, ctx, path, md.get("unit", ""))
        return v
    if tp is float:
        x = _as_float(v, ctx, path)
        _check_bounds(x, md, ctx, path, md.get("unit", ""))
        return x
    if tp is str:
        if not isinstance(v, str):
            raise ctx.error(path, f"expected a string, got {_describe(v)}")
        return v
    if tp is Vec or tp is tuple or origin is tuple:
        return _parse_array(v, md, ctx, path)
    raise TypeError(f"unsupported config type {tp!r} at {path}")  # programming error


def _parse_array(v: Any, md: dict, ctx: _Ctx, path: str) -> tuple:
    """A scalar, a list of numbers or a list of lists of numbers -> nested tuple of floats."""
    if isinstance(v, (list, tuple)):
        if len(v) == 0:
            raise ctx.error(path, "expected a number or a non-empty list of numbers, got []")
        if all(isinstance(r, (list, tuple)) for r in v):
            rows = tuple(tuple(_as_float(x, ctx, f"{path}[{i}][{j}]") for j, x in enumerate(r))
                         for i, r in enumerate(v))
            if len({len(r) for r in rows}) != 1:
                raise ctx.error(path, "matrix rows must all have the same length")
            for r in rows:
                for x in r:
                    _check_bounds(x, md, ctx, path, md.get("unit", ""))
            return rows
        out = tuple(_as_float(x, ctx, f"{path}[{i}]") for i, x in enumerate(v))
    else:
        out = (_as_float(v, ctx, path),)
    for x in out:
        _check_bounds(x, md, ctx, path, md.get("unit", ""))
    return out


def _parse_section(cls: type, data: Any, ctx: _Ctx, path: str) -> Any:
    if not isinstance(data, dict):
        raise ctx.error(path or "(top level)", f"expected a mapping of keys to values, got "
                                               f"{_describe(data)}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            sub = f"{path}.{key}" if path else str(key)
            close = _close_matches(str(key), list(fields))
            hint = f" (did you mean {close}?)" if close else ""
            raise ctx.error(sub, f"unknown key{hint}; allowed: {', '.join(fields)}")
    kwargs = {}
    for name, f in fields.items():
        sub = f"{path}.{name}" if path else name
        if name in data:
            kwargs[name] = _parse_value(hints[name], data[name], dict(f.metadata), ctx, sub)
        elif dataclasses.is_dataclass(hints[name]) and f.default is dataclasses.MISSING \
                and f.default_factory is dataclasses.MISSING:
            raise ctx.error(sub, "missing required section")
    return cls(**kwargs)


def _close_matches(key: str, options: list[str]) -> str:
    import difflib

    m = difflib.get_close_matches(key, options, n=1, cutoff=0.6)
    return m[0] if m else ""


# ---------------------------------------------------------------------------------------------
# cross-field validation
# ---------------------------------------------------------------------------------------------


def _broadcast(cfg_obj: Any, n: int, ctx: _Ctx, path: str) -> Any:
    """Broadcast per-joint vectors to length n, recursively; wrong lengths are errors."""
    changes = {}
    for f in dataclasses.fields(cfg_obj):
        v = getattr(cfg_obj, f.name)
        sub = f"{path}.{f.name}" if path else f.name
        if dataclasses.is_dataclass(v):
            changes[f.name] = _broadcast(v, n, ctx, sub)
        elif f.metadata.get("per_joint") and isinstance(v, (int, float)):
            changes[f.name] = (float(v),) * n
        elif f.metadata.get("per_joint") and isinstance(v, tuple):
            if any(isinstance(x, tuple) for x in v):
                raise ctx.error(sub, f"expected a number or a list of {n} numbers")
            if len(v) == 1:
                changes[f.name] = v * n
            elif len(v) != n:
                raise ctx.error(sub, f"expected 1 or {n} values (n_links = {n}), got {len(v)}")
    return dataclasses.replace(cfg_obj, **changes) if changes else cfg_obj


def weight_matrix(value: tuple, dim: int, ctx: _Ctx | None = None, path: str = "",
                  definite: bool = False) -> np.ndarray:
    """Diagonal (dim,) or full (dim, dim) weight -> symmetric PSD (PD if definite) matrix."""
    def err(msg):
        if ctx is None:
            raise ValueError(f"{path}: {msg}")
        raise ctx.error(path, msg)

    if len(value) and isinstance(value[0], tuple):
        W = np.array(value, dtype=float)
        if W.shape != (dim, dim):
            err(f"expected a {dim} x {dim} matrix or a diagonal of {dim}, got shape "
                f"{W.shape[0]} x {W.shape[1]}")
        if not np.allclose(W, W.T, rtol=0, atol=1e-12 * max(1.0, np.abs(W).max())):
            err("matrix must be symmetric")
    else:
        if len(value) != dim:
            err(f"expected a diagonal of {dim} values or a {dim} x {dim} matrix, "
                f"got {len(value)} values")
        W = np.diag(np.array(value, dtype=float))
    eig = np.linalg.eigvalsh(W)
    scale = max(1.0, float(np.abs(eig).max()))
    if definite and eig.min() <= 1e-12 * scale:
        err(f"matrix must be positive definite (smallest eigenvalue {eig.min():.3g})")
    if eig.min() < -1e-12 * scale:
        err(f"matrix must be positive semidefinite (smallest eigenvalue {eig.min():.3g})")
    return W


def _validate(cfg: Config, ctx: _Ctx) -> Config:
    n = cfg.robot.n_links
    robot = _broadcast(cfg.robot, n, ctx, "robot")
    mpc = _broadcast(cfg.mpc, n, ctx, "mpc")
    case = _broadcast(cfg.case, n, ctx, "case")
    scenario = _broadcast(cfg.scenario, n, ctx, "scenario")
    if robot.elastic.law != "cubic":
        raise ctx.error("robot.elastic.law", "the plant needs an analytic law: allowed: cubic")
    for i, (l, d) in enumerate(zip(robot.length, robot.com)):
        if d > l:
            raise ctx.error("robot.com", f"CoM distance {d:g} m of link {i + 1} exceeds its "
                                         f"length {l:g} m", other="robot.length")
    weight_matrix(mpc.lqr.Q, 4 * n, ctx, "mpc.lqr.Q")
    weight_matrix(mpc.lqr.R, n, ctx, "mpc.lqr.R", definite=True)
    pred = scenario.predictor
    if pred is not None and pred.law in ("gp", "nn"):
        if not pred.model:
            raise ctx.error("scenario.predictor.model", f"law {pred.law} needs a model file")
    elif pred is not None and pred.model is not None:
        raise ctx.error("scenario.predictor.model", "only laws gp and nn take a model file")
    if scenario.online.enabled and (pred is None or pred.law != "gp"):
        raise ctx.error("scenario.online.enabled", "online learning needs predictor law gp")
    if mpc.solver == "rti" and mpc.qp_solver != "daqp" and mpc.hessian_refresh > 1:
        raise ctx.error("mpc.hessian_refresh", f"must be 1 with qp_solver {mpc.qp_solver} (the "
                                               f"fixed-Hessian steps need daqp)",
                        other="mpc.qp_solver")
    sim = cfg.sim
    dt_pred = mpc.dt_pred if mpc.dt_pred is not None else sim.dt
    if dt_pred < sim.dt * (1 - 1e-9):
        raise ctx.error("mpc.dt_pred", f"must be >= the control period sim.dt = {sim.dt:g} s",
                        other="sim.dt")
    if mpc.horizon * dt_pred > sim.duration + 1e-12:
        raise ctx.error("mpc.horizon", f"horizon {mpc.horizon} x {dt_pred:g} s is longer than "
                                       f"the run (sim.duration = {sim.duration:g} s)",
                        other="sim.duration")
    if mpc.terminal_box.steps > mpc.horizon:
        raise ctx.error("mpc.terminal_box.steps", f"must be <= mpc.horizon = {mpc.horizon}",
                        other="mpc.horizon")
    steps = sim.duration / sim.dt
    if abs(steps - round(steps)) > 1e-6 * steps:
        raise ctx.error("sim.duration", f"must be a whole number of control periods "
                                        f"sim.dt = {sim.dt:g} s")
    return dataclasses.replace(cfg, robot=robot, mpc=mpc, case=case, scenario=scenario)


# ---------------------------------------------------------------------------------------------
# files and overrides
# ---------------------------------------------------------------------------------------------


def read_yaml(path: Path, label: str | None = None) -> Any:
    label = label or str(path)
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise ConfigError(label, "", "file not found") from None
    except IsADirectoryError:
        raise ConfigError(label, "", "is a directory, expected a YAML file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(label, "", f"cannot read: {e.__class__.__name__}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(e, "problem", None) or "syntax error"
        raise ConfigError(label, "", f"unreadable YAML{where}: {problem}") from None


def parse_override(item: str) -> tuple[str, Any]:
    """``a.b.c=value`` -> ("a.b.c", parsed YAML value)."""
    if "=" not in item:
        raise ConfigError(f"--set {item}", "", "expected key.path=value")
    key, _, raw = item.partition("=")
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {item}", "", "expected key.path=value")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        raise ConfigError(f"--set {item}", key, "value is not valid YAML") from None
    return key, value


def _set_path(data: dict, key: str, value: Any, label: str) -> None:
    parts = key.split(".")
    node = data
    for i, part in enumerate(parts[:-1]):
        nxt = node.get(part)
        if nxt is None:
            nxt = node[part] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(label, ".".join(parts[: i + 1]), "is not a section")
        node = nxt
    node[parts[-1]] = value


def read_sections(path: Path, allowed: list[str], sections: list[str], overrides=(),
                  unwrap: dict[str, str] | None = None) -> tuple[dict, _Ctx]:
    """Read a top-level YAML mapping whose ``sections`` may be paths to section files
    (relative to ``path``), apply ``--set`` overrides and remember where each value came
    from. ``unwrap``: section -> key, for section files that hold ``{key: {...}}``."""
    label = str(path)
    raw = read_yaml(path, label)
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError(label, "", f"expected a mapping at the top level, got {_describe(raw)}")
    origins: dict[str, str] = {}
    data: dict[str, Any] = {}
    for key, value in raw.items():
        if key not in allowed:
            close = _close_matches(str(key), allowed)
            hint = f" (did you mean {close}?)" if close else ""
            raise ConfigError(label, str(key), f"unknown key{hint}; allowed: {', '.join(allowed)}")
        if key in sections and isinstance(value, str):
            if not value.strip() or (path.parent / value).is_dir():
                raise ConfigError(label, key, f"expected a mapping or the path of a section "
                                              f"file, got {_describe(value)}")
            inc = (path.parent / value)
            try:
                sub = read_yaml(inc, str(inc))
            except ConfigError as e:
                raise ConfigError(label, key, f"section file {e}") from None
            if sub is not None and not isinstance(sub, dict):
                raise ConfigError(str(inc), key, "expected a mapping of keys to values")
            inner = (unwrap or {}).get(key)
            if inner and isinstance(sub, dict) and set(sub) == {inner} \
                    and isinstance(sub[inner], dict):
                sub = sub[inner]
            origins[key] = str(inc)
            value = sub or {}
        data[key] = value
    for item in overrides:
        key, value = parse_override(item)
        top = key.split(".")[0]
        if top not in allowed or (top == "name" and "." in key):
            raise ConfigError(f"--set {item}", key, f"unknown section; allowed: "
                                                    f"{', '.join(allowed)}")
        _set_path(data, key, value, f"--set {item}")
        origins[key] = f"--set {item}"
    return data, _Ctx(origins, label)


def load(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Read, resolve and validate an experiment config. Raises ConfigError."""
    path = Path(path)
    label = str(path)
    data, ctx = read_sections(path, ["name", *SECTIONS], list(SECTIONS), overrides)
    name = data.get("name", path.stem)
    if not isinstance(name, str):
        raise ctx.error("name", f"expected a string, got {_describe(name)}")
    sections = {}
    for key, cls in SECTIONS.items():
        sections[key] = _parse_section(cls, data.get(key) or {}, ctx, key)
    cfg = Config(name=name, **sections, source=label, text="", base_dir=str(path.parent))
    cfg = _validate(cfg, ctx)
    resolved = {"name": name, **{k: _plain(getattr(cfg, k)) for k in SECTIONS}}
    text = yaml.safe_dump(resolved, sort_keys=False, default_flow_style=None, width=100)
    return dataclasses.replace(cfg, text=text)


def _plain(obj: Any) -> Any:
    """Dataclass -> plain dict/list structure for YAML."""
    if dataclasses.is_dataclass(obj):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [_plain(x) for x in obj]
    return obj


def from_text(text: str, base_dir: str = ".", label: str = "<stored config>") -> Config:
    """Re-load a resolved config text (as stored in a result file)."""
    import tempfile

    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as fh:
        fh.write(text)
        tmp = fh.name
    try:
        cfg = load(tmp)
    finally:
        Path(tmp).unlink(missing_ok=True)
    return dataclasses.replace(cfg, source=label, base_dir=base_dir)
