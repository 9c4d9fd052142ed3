"""The Spong elastic-joint model of a planar nR arm under gravity (report eqs. 12-13).

The rigid part (M, c, g) is derived symbolically with CasADi by Euler-Lagrange from the
kinetic and potential energy of links and rotors; the elastic torque psi(q - theta) enters as
a generalised force so that any law (analytic or learned) can be plugged in:

    M(q) qdd + c(q, qd) + g(q) + psi(q - theta) + D_l qd = 0
    B thdd - psi(q - theta) + D_m thd = tau

State x = (q, theta, qdot, thetadot), shape (4n,) [rad, rad, rad/s, rad/s]; input u = tau (n,)
[Nm]. Kinematics: q1 from the +x axis, q_i relative to link i-1, gravity g0 along -y; the CoM
of link i lies at distance com_i along it; rotor i (mass motor_mass_i) sits at joint i.

Public API (stable): ``build_robot()``, ``Robot.xdot(x, u)``, ``Robot.theta_d(q_d)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ..config import Context, RobotConfig, read_yaml, validate_robot
from ..config.schema import parse_section
from .elastic import AnalyticLaw, ElasticLaw
from .laws import law_from_config
from .layout import StateLayout


def rigid_terms(p: RobotConfig):
    """Symbolic rigid-arm terms by Euler-Lagrange.

    Returns CasADi SX expressions (q, qd, M, c, g, T, U) for symbols q, qd (n,): inertia M
    (n, n) [kg m^2], Coriolis/centrifugal c (n,) [Nm], gravity g (n,) [Nm], link + rotor
    translational kinetic energy T [J] and gravitational potential U [J].
    """
    n = p.n_links
    q = ca.SX.sym("q", n)
    qd = ca.SX.sym("qd", n)
    T: Any = 0
    U: Any = 0
    phi: Any = 0
    joint = ca.SX.zeros(2)  # position of joint i (start of link i)
    for i in range(n):
        # rotor i at joint i (carried by link i-1; fixed for i = 0)
        vj = ca.jtimes(joint, q, qd)
        T += 0.5 * p.motor_mass[i] * ca.dot(vj, vj)
        U += p.motor_mass[i] * p.gravity * joint[1]
        phi = phi + q[i]
        e = ca.vertcat(ca.cos(phi), ca.sin(phi))
        com = joint + p.com[i] * e
        vc = ca.jtimes(com, q, qd)
        phid = ca.sum1(qd[: i + 1])
        T += 0.5 * p.mass[i] * ca.dot(vc, vc) + 0.5 * p.inertia[i] * phid**2
        U += p.mass[i] * p.gravity * com[1]
        joint = joint + p.length[i] * e
    M = ca.hessian(T, qd)[0]
    dT_dqd = ca.gradient(T, qd)
    # d/dt(dT/dqd) = M qdd + (d(dT/dqd)/dq) qd ;  c = that second term - dT/dq
    c = ca.jtimes(dT_dqd, q, qd) - ca.gradient(T, q)
    g = ca.gradient(U, q)
    return q, qd, ca.simplify(M), c, g, T, U


@dataclass(frozen=True)
class Robot:
    """A built elastic-joint robot: parameters, the true elastic law and CasADi functions.

    Attributes
    ----------
    params: the validated robot parameters.
    law: the plant's elastic law.
    n: number of joints; the state has 4n entries.
    M_fn, c_fn, g_fn: CasADi Functions q -> M (n, n); (q, qd) -> c (n,); q -> g (n,).
    """

    params: RobotConfig
    law: AnalyticLaw
    n: int
    M_fn: ca.Function = field(repr=False)
    c_fn: ca.Function = field(repr=False)
    g_fn: ca.Function = field(repr=False)
    T_fn: ca.Function = field(repr=False)
    U_fn: ca.Function = field(repr=False)
    _f_true: ca.Function = field(repr=False)

    # --- symbolic building block ---------------------------------------------------------
    def xdot_expr(self, x, u, law: ElasticLaw | None = None, p=None):
        """Continuous dynamics xdot = f(x, u) as a CasADi expression, with elastic law
        ``law`` (default: the plant's) and its parameter vector p (symbolic or numeric)."""
        law = self.law if law is None else law
        q, th = self.layout.split(x)[:2]
        return self._xdot_given(x, u, law.casadi(q - th, p))

    def _xdot_given(self, x, u, psi):
        """xdot for the elastic torque psi (n,) given (the rest of :meth:`xdot_expr`)."""
        q, th, qd, thd = self.layout.split(x)
        Dl = ca.DM(self.params.damping_link)
        Dm = ca.DM(self.params.damping_motor)
        Binv = ca.DM(1.0 / np.asarray(self.params.motor_inertia))
        M = self.M_fn(q)
        rhs = -self.c_fn(q, qd) - self.g_fn(q) - psi - Dl * qd
        qdd = ca.solve(M, rhs) if self.n > 1 else rhs / M
        thdd = Binv * (u + psi - Dm * thd)
        return ca.vertcat(qd, thd, qdd, thdd)

    @property
    def layout(self) -> StateLayout:
        """Named slices of the state x (4n,)."""
        return StateLayout(self.n)

    def dynamics(self, law: ElasticLaw | None = None) -> ca.Function:
        """CasADi Function f(x (4n,), u (n,), p (n_params,)) -> xdot (4n,)."""
        law = self.law if law is None else law
        x = ca.SX.sym("x", 4 * self.n)
        u = ca.SX.sym("u", self.n)
        p = ca.SX.sym("p", law.n_params)
        return ca.Function(
            "f", [x, u, p], [self.xdot_expr(x, u, law, p)], ["x", "u", "p"], ["xdot"]
        )

    def given_psi(self) -> ca.Function:
        """SX Function f_psi(x (4n,), u (n,), psi (n,)) -> xdot: the dynamics with the
        elastic torque given (the operations of :meth:`xdot_expr` with psi a symbol)."""
        psi = ca.SX.sym("psi", self.n)
        x, u = ca.SX.sym("x", 4 * self.n), ca.SX.sym("u", self.n)
        return ca.Function("f_psi", [x, u, psi], [self._xdot_given(x, u, psi)])

    # --- numeric API ------------------------------------------------------------------------
    def xdot(self, x, u) -> np.ndarray:
        """Continuous-time dynamics with the plant's law: x (4n,), u = tau (n,) -> (4n,)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        u = np.asarray(u, dtype=float).reshape(-1)
        if x.size != 4 * self.n or u.size != self.n:
            raise ValueError(
                f"expected x of size {4 * self.n} and u of size {self.n}, got {x.size} and {u.size}"
            )
        return np.asarray(self._f_true(x, u, np.zeros(0))).reshape(-1)

    def gravity(self, q) -> np.ndarray:
        """g(q) (n,) [Nm]."""
        return np.asarray(self.g_fn(np.asarray(q, dtype=float))).reshape(-1)

    def inertia(self, q) -> np.ndarray:
        return np.asarray(self.M_fn(np.asarray(q, dtype=float)))

    def theta_d(self, q_d, law: ElasticLaw | None = None, p=None) -> np.ndarray:
        """Motor position that holds the link at rest at q_d (report eq. 41-42):
        g(q_d) + psi(q_d - theta_d) = 0, solved with ``law`` (default: the plant's) and its
        parameters ``p`` (default: the law's own)."""
        from .equilibrium import theta_equilibrium

        return theta_equilibrium(self, q_d, self.law if law is None else law, p)

    def rest_state(self, q, law: ElasticLaw | None = None) -> np.ndarray:
        """x = (q, theta_d(q), 0, 0): the static equilibrium holding q, (4n,)."""
        q = np.asarray(q, dtype=float).reshape(-1)
        return np.concatenate([q, self.theta_d(q, law), np.zeros(2 * self.n)])

    def energy(self, x) -> float:
        """Total energy with the plant's law [J]: links + rotors kinetic, gravity, elastic."""
        x = np.asarray(x, dtype=float).reshape(-1)
        q, th, qd, thd = self.layout.split(x)
        T = float(self.T_fn(q, qd)) + 0.5 * float(
            np.sum(np.asarray(self.params.motor_inertia) * thd**2)
        )
        return T + float(self.U_fn(q)) + self.law.potential(q - th)


def robot_config_from_file(path: str | Path) -> RobotConfig:
    """Load and validate a robot section file (or an experiment file's robot section)."""
    path = Path(path)
    data = read_yaml(path) or {}
    if isinstance(data, dict) and "robot" in data and isinstance(data["robot"], (dict, str)):
        if isinstance(data["robot"], str):
            path = path.parent / data["robot"]
            data = read_yaml(path) or {}
        else:
            data = data["robot"]
    ctx = Context({}, str(path))
    return validate_robot(parse_section(RobotConfig, data, ctx, "robot"), ctx)


def build_robot(config: RobotConfig | str | Path | None = None) -> Robot:
    """Build the robot: Table 1 2R by default, or from a RobotConfig / robot YAML path."""
    if config is None:
        cfg = validate_robot(RobotConfig(), Context({}, "<defaults>"))
    elif isinstance(config, (str, Path)):
        cfg = robot_config_from_file(config)
    elif isinstance(config, RobotConfig):
        cfg = validate_robot(config, Context({}, "<RobotConfig>"))
    else:
        raise TypeError(f"build_robot expects a RobotConfig or a path, got {type(config)}")
    q, qd, M, c, g, T, U = rigid_terms(cfg)
    law = law_from_config(cfg.elastic)
    fns = dict(
        M_fn=ca.Function("M", [q], [M]),
        c_fn=ca.Function("c", [q, qd], [c]),
        g_fn=ca.Function("g", [q], [g]),
        T_fn=ca.Function("T", [q, qd], [T]),
        U_fn=ca.Function("U", [q], [U]),
    )
    robot = Robot(params=cfg, law=law, n=cfg.n_links, _f_true=None, **fns)  # type: ignore
    object.__setattr__(robot, "_f_true", robot.dynamics(law))
    return robot


__all__ = ["Robot", "build_robot", "rigid_terms", "robot_config_from_file"]
