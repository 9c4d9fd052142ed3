"""The parts of the ``mpc`` section (:class:`~flexjoint.config.mpc.MPCConfig` holds them):
the cost weights, the LQR terminal cost, the terminal box, IPOPT's settings, the link limits,
the GP's variance in the loop and the PD baseline's gains, each a frozen dataclass with its
fields' specs. (Moved out of mpc.py at stop 40: the same code; mpc.py re-exports them.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .schema import Vec, spec

MAX_ANGLE = 4 * math.pi  # rad: set points and limits within two turns either way
PD_KP, PD_KD = 500.0, 80.0  # the baseline's default gains (tuned: see PDConfig's docstring)


@dataclass(frozen=True)
class WeightsConfig:
    """Stage-cost weights (report eq. 19 plus optional link terms)."""

    theta: float = spec(1.0e3, ge=0, doc="alpha1, regulation |theta_d - theta|^2")
    thetadot: float = spec(1.0, ge=0, doc="alpha2, motor velocity |thetadot|^2")
    smooth: float = spec(1.0e-3, ge=0, doc="alpha3, input change |u_i - u_{i-1}|^2")
    link: float = spec(0.0, ge=0, doc="link error |q - q_d|^2 (not in the report)")
    linkdot: float = spec(0.0, ge=0, doc="link velocity |qdot|^2 (not in the report)")
    lqr_stage: bool = spec(
        False,
        doc="add the LQR stage cost dx' Q dx + u' R u (then the "
        "NMPC near the set point is the LQR)",
    )


@dataclass(frozen=True)
class StateWeights:
    """A diagonal state weight given per block of the state x = (q, theta, qdot, thetadot):
    each block a scalar (every joint) or a list of n values, so one file serves any n."""

    q: Vec = spec(10.0, ge=0, per_joint=True, unit="1/rad^2")
    theta: Vec = spec(1.0, ge=0, per_joint=True, unit="1/rad^2")
    qdot: Vec = spec(0.0, ge=0, per_joint=True, unit="s^2/rad^2")
    thetadot: Vec = spec(0.0, ge=0, per_joint=True, unit="s^2/rad^2")

    def diagonal(self) -> np.ndarray:
        """(4n,) in state order."""
        return np.concatenate(
            [np.asarray(v, dtype=float) for v in (self.q, self.theta, self.qdot, self.thetadot)]
        )


@dataclass(frozen=True)
class LQRConfig:
    """Terminal cost (x_N - x_d)' S (x_N - x_d), S from the discrete Riccati equation."""

    enabled: bool = True
    Q: StateWeights | tuple = spec(
        factory=StateWeights,
        doc="state weight: per block {q, theta, qdot, thetadot} (each a "
        "scalar or n values), or a diagonal of 4n, or a 4n x 4n matrix",
    )
    R: Vec = spec(
        1.0,
        per_joint=True,
        matrix=True,
        doc="input weight: a scalar, a diagonal of n, or an n x n matrix",
    )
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
    hessian: Literal["exact", "limited-memory"] = spec(
        "exact", doc="limited-memory: IPOPT's L-BFGS"
    )


@dataclass(frozen=True)
class LinkLimitsConfig:
    """Link position limits lower <= q_k <= upper on every prediction step, soft: one slack
    per joint (the largest violation over the horizon) with an exact penalty, so the QP is
    always feasible and the limits hold whenever they can."""

    lower: Vec = spec(-MAX_ANGLE, ge=-MAX_ANGLE, le=MAX_ANGLE, per_joint=True, unit="rad")
    upper: Vec = spec(MAX_ANGLE, ge=-MAX_ANGLE, le=MAX_ANGLE, per_joint=True, unit="rad")
    penalty_l1: float = spec(1.0e7, ge=0, doc="weight of sum(slack) [1/rad]")
    penalty_l2: float = spec(1.0e7, ge=0, doc="weight of sum(slack^2) [1/rad^2]")


@dataclass(frozen=True)
class UncertaintyConfig:
    """The GP's variance in the loop: zero-order tightening of the link limits and the
    terminal box (covariance propagated along the previous plan, outside the QP)."""

    mode: Literal["none", "zero_order"] = spec(
        "zero_order", doc="none: the GP's mean only; zero_order: back-offs from its variance"
    )
    probability: float = spec(
        0.95,
        ge=0.5,
        le=0.9999,
        doc="each limit holds with this probability under the Gaussian propagation "
        "(back-off = Phi^-1(probability) x standard deviation)",
    )
    feedback: Literal["none", "lqr"] = spec(
        "none",
        doc="propagate with the open-loop Jacobians (none) or with the LQR gain closing the "
        "loop (lqr: A - B K, the ancillary feedback of tube MPC)",
    )
    correlation: Literal["independent", "persistent"] = spec(
        "independent",
        doc="independent: a new GP error at every prediction interval (zoRO's propagation); "
        "persistent: one error for the whole horizon (a model error keeps its sign: the "
        "standard deviations add up instead of their squares)",
    )
    variance_cost: float | None = spec(
        None,
        omit_if_none=True,
        ge=0,
        le=1e6,
        unit="1/Nm^2",
        doc="cautious cost w sum_k trace Sigma_GP(z_k) along the plan (first order in the "
        "RTI: its gradient at each refresh, kept until the next); with mode none or zero_order",
    )


@dataclass(frozen=True)
class PDConfig:
    """Gains of the classical baseline (``solver: pd``): tau = kp (theta_d - theta) -
    kd thetadot + g(q_d) (Tomei 1991). Defaults 500 Nm/rad and 80 Nm s/rad: the fastest
    settling to 1e-3 rad of the Table-1 arm over kp in 100 .. 2000 and kd in 5 .. 320 (a grid,
    3 s runs, the 100 Nm bound), the same pair for case 1 (1.085 s) and case 2 (1.823 s);
    kp is far above the gravity gradient (~10 Nm/rad) that Tomei's stability condition needs."""

    kp: Vec = spec(PD_KP, gt=0, per_joint=True, unit="Nm/rad", doc="motor-angle stiffness")
    kd: Vec = spec(PD_KD, gt=0, per_joint=True, unit="Nm s/rad", doc="motor-velocity damping")
