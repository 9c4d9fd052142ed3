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
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from .reference import ReferenceConfig, reference_case, resolve_reference
from .robot import (  # the robot section
    MAX_GP_POINTS,
    ElasticConfig,
    RobotConfig,
    resolve_law,
    validate_robot,
)
from .schema import (
    ConfigError,
    Context,
    Vec,
    apply_overrides,
    broadcast,
    check_name,
    parse_section,
    plain,
    read_sections,
    spec,
    weight_matrix,
)

PD_KP, PD_KD = 500.0, 80.0  # the baseline's default gains (tuned: see PDConfig's docstring)
MAX_ANGLE = 4 * math.pi  # rad: set points within two turns either way
MAX_STEPS = 2_000_000  # control steps of one run (600 s at 0.3 ms): the trajectory fits memory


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


@dataclass(frozen=True)
class MPCConfig:
    """NMPC set-point regulator (report sec. 3 and Table 2)."""

    design: str = spec(
        "report", name=True, doc="label of this NMPC design in reports (report, near_limit, ...)"
    )
    solver: Literal["rti", "ipopt", "pd"] = spec(
        "rti",
        doc="rti: one Gauss-Newton QP per step (daqp); ipopt: converged multiple shooting; "
        "pd: the classical baseline (PD on the motor angle + gravity compensation, no "
        "optimisation: the cost, horizon and box are not used)",
    )
    horizon: int = spec(30, ge=1, le=500, doc="prediction steps p")
    dt_pred: float | None = spec(
        None, gt=0, unit="s", doc="prediction interval; default the control period"
    )
    integrator: Literal["euler", "rk4"] = "euler"
    u_max: Vec = spec(100.0, gt=0, per_joint=True, unit="Nm")
    bound_on: Literal["mpc", "total"] = spec("mpc", doc="bound tau_MPC or tau = tau_MPC + g(q_d)")
    gravity_compensation: bool = True
    weights: WeightsConfig = spec(factory=WeightsConfig)
    lqr: LQRConfig = spec(factory=LQRConfig)
    terminal_box: TerminalBoxConfig = spec(factory=TerminalBoxConfig)
    ipopt: IpoptConfig = spec(factory=IpoptConfig)
    qp_solver: Literal["daqp", "qpoases", "osqp"] = spec(
        "daqp",
        doc="daqp: DAQP, its working set kept from the previous step; qpoases/osqp: "
        "CasADi plugins (cold-started, slower; need hessian_refresh 1)",
    )
    qp_max_iter: int = spec(1000, ge=1, doc="iteration cap of the QP solver (rti)")
    hessian_refresh: int = spec(
        10,
        ge=1,
        le=1000,
        doc="rti: rebuild the QP Hessian and constraint Jacobian every "
        "k steps; in between, only the gradient and bounds change",
    )
    split_phases: bool | None = spec(
        None,
        omit_if_none=True,
        doc="rti: prepare each refresh step (linearise at the predicted state, condense, "
        "factorise) after the torque is applied; at the measurement only a first-order "
        "correction and the QP solve remain (acados' rti_phase 1 / 2)",
    )
    prepare_every_step: bool | None = spec(
        None,
        omit_if_none=True,
        doc="rti + split_phases: prepare the gradient steps too (rollout and adjoint at the "
        "predicted state after the torque is applied; at the measurement a first-order "
        "correction from the last refresh's sensitivities and the QP): the latency no "
        "longer grows with the model's cost (a GP inside RK4)",
    )
    refresh_thread: bool | None = spec(
        None,
        omit_if_none=True,
        doc="rti + prepare_every_step, hessian_refresh >= 3: a refresh's rollout with "
        "Jacobians runs on a second thread, beside the gradient step of the period before "
        "it, instead of after it on the control thread (the zero-order propagation stays in "
        "the refresh's preparation); the same numbers, bit for bit (two cores: CasADi "
        "releases the GIL while its functions run)",
    )
    background_refresh: int | None = spec(
        None,
        omit_if_none=True,
        doc="rti + prepare_every_step: L (1 <= L < hessian_refresh) builds each refresh on a "
        "worker thread (prediction L periods ahead, rollout with Jacobians, zero-order "
        "propagation, condensing, DAQP's factorisation and one solve there), taken up L "
        "steps after it starts; the step that takes it up is a gradient step with the new "
        "Hessian (multi-level RTI: the Hessian and rows L periods older, the gradient exact "
        "in every step); not with refresh_thread or variance_cost",
    )
    background_worker: Literal["thread", "process", "interleaved"] | None = spec(
        None,
        omit_if_none=True,
        doc="rti + background_refresh: where the refresh's prediction, rollout, propagation "
        "and condensing run: a thread (default), a forked worker process, which does not "
        "share Python's GIL with the control thread (DAQP's factorisation stays on a helper "
        "thread here; a retrained GP's parameters go with every job, its variance with the "
        "first job after the retrain; on a thread where no child process can be made, as in "
        "a daemonic Dask worker), or interleaved: on the control thread, in pieces "
        "(prediction, rollout, propagation, condensing, sensitivities, factorisation, solve) "
        "run in the periods' preparations after their own gradient steps, where the period "
        "has room (one core, no lock shared; the same numbers as the thread)",
    )
    stage_jacobians: Literal["ad", "chained"] | None = spec(
        None,
        omit_if_none=True,
        doc="rti: how the derivatives of a prediction step are formed: ad (CasADi's AD of "
        "the whole step, the default) or chained (the elastic law's Jacobian formed once per "
        "evaluation, with its value: a refresh's A, B (and the zero-order G) chained through "
        "the integrator's stages, the gradient step's adjoint through the law's tangent, so "
        "a GP's kernel sums are neither differentiated once per direction nor evaluated "
        "twice; the same rollout bit for bit, derivatives a few ulp apart)",
    )
    condensing: Literal["numpy", "compiled"] | None = spec(
        None,
        omit_if_none=True,
        doc="rti: where a refresh condenses the QP (the sensitivities G, the Hessian, the "
        "gradient, the sensitivities to x_0): numpy (the default) or compiled, a C kernel "
        "built once per machine with -O3 -march=native (the Hessian by a backward recursion, "
        "no Y'Y product; the same QP to rounding, 1e-15 relative: closed loops within 1e-11 "
        "rad of numpy's, except with a cautious cost, whose gradient amplifies rounding to "
        "1e-6-1e-5 rad; numpy again, said in jit_error, without a compiler)",
    )
    qp_factorization: Literal["daqp", "lapack"] | None = spec(
        None,
        omit_if_none=True,
        doc="rti + daqp: who factorises the QP's Hessian at a refresh: daqp (its own "
        "loops, O(nv^3)) or lapack (H = LL' by LAPACK, DAQP given the QP with an identity "
        "Hessian; a few us more per solve in between); unset: lapack where refreshes "
        "dominate (hessian_refresh 1, or n x horizon >= 100 inputs), else daqp",
    )
    jit: bool = spec(
        True,
        doc="compile the rti rollout and Jacobians to C (cached; falls "
        "back to CasADi's virtual machine without a compiler)",
    )
    pd: PDConfig | None = spec(None, omit_if_none=True, doc="solver pd: its gains")
    link_limits: LinkLimitsConfig | None = spec(
        None, omit_if_none=True, doc="soft limits on the link positions over the horizon (rti)"
    )
    uncertainty: UncertaintyConfig | None = spec(
        None, omit_if_none=True, doc="the GP's variance in the loop (rti, predictor law gp)"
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
        doc="pace the loop on the wall clock: each step sleeps until its sample instant "
        "k Ts, as on a robot (idle time between steps as there); the numbers are the same",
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
BYTES_PER_STEP_AND_LINK = 80  # states, torques and the per-step solver log, per link


def state_weight(Q: Any, n: int, ctx: Context | None = None, path: str = "") -> np.ndarray:
    """The 4n x 4n state weight of a ``StateWeights`` block form, a diagonal or a matrix."""
    if isinstance(Q, StateWeights):
        return np.diag(Q.diagonal())
    return weight_matrix(Q, 4 * n, ctx, path)


def input_weight(R: Any, n: int, ctx: Context | None = None, path: str = "") -> np.ndarray:
    """The n x n (positive definite) input weight of a diagonal or a matrix."""
    return weight_matrix(R, n, ctx, path, definite=True)


def _validate_limits(mpc: MPCConfig, case: CaseConfig, pred: Any, ctx: Context) -> None:
    """Link limits and the uncertainty mode: what they need and where the robot starts."""
    lim = mpc.link_limits
    if lim is not None:
        if mpc.solver != "rti":
            raise ctx.error("mpc.link_limits", "link limits need solver rti", other="mpc.solver")
        for i, (lo, hi) in enumerate(zip(lim.lower, lim.upper)):
            if not lo < hi:
                raise ctx.error(
                    "mpc.link_limits.lower",
                    f"joint {i + 1}: lower {lo:g} rad must be below upper {hi:g} rad",
                )
        for key, q in (("q_start", case.q_start), ("q_goal", case.q_goal)):
            for i, (lo, hi, v) in enumerate(zip(lim.lower, lim.upper, q)):
                if not lo <= v <= hi:
                    raise ctx.error(
                        f"case.{key}",
                        f"joint {i + 1}: {v:g} rad is outside the link limits [{lo:g}, {hi:g}]",
                        other="mpc.link_limits.lower",
                    )
    if mpc.split_phases and (mpc.solver != "rti" or mpc.qp_solver != "daqp"):
        raise ctx.error(
            "mpc.split_phases",
            "split phases need solver rti with qp_solver daqp (its factorisation is kept)",
            other="mpc.solver",
        )
    if mpc.prepare_every_step and not mpc.split_phases:
        raise ctx.error(
            "mpc.prepare_every_step",
            "preparing every step needs split_phases: true",
            other="mpc.split_phases",
        )
    if mpc.refresh_thread and not (mpc.prepare_every_step and mpc.hessian_refresh >= 3):
        raise ctx.error(
            "mpc.refresh_thread",
            "a refresh's rollout on a second thread needs prepare_every_step: true and "
            f"hessian_refresh >= 3 (got {mpc.hessian_refresh})",
            other="mpc.prepare_every_step",
        )
    if mpc.background_refresh is not None:
        L = mpc.background_refresh
        if L < 1 or not mpc.prepare_every_step or L >= mpc.hessian_refresh:
            raise ctx.error(
                "mpc.background_refresh",
                f"a refresh built on a worker L = {L} steps ahead needs prepare_every_step: "
                f"true and 1 <= L < hessian_refresh (got hessian_refresh = "
                f"{mpc.hessian_refresh})",
                other="mpc.prepare_every_step",
            )
        if mpc.refresh_thread:
            raise ctx.error(
                "mpc.background_refresh",
                "background_refresh builds the whole refresh on the worker: drop "
                "refresh_thread (its rollout only)",
                other="mpc.refresh_thread",
            )
        if mpc.uncertainty is not None and (mpc.uncertainty.variance_cost or 0) > 0:
            raise ctx.error(
                "mpc.background_refresh",
                "background_refresh does not take the cautious cost (variance_cost > 0)",
                other="mpc.uncertainty.variance_cost",
            )
    if mpc.background_worker is not None and mpc.background_refresh is None:
        raise ctx.error(
            "mpc.background_worker",
            "where the background refresh runs: needs background_refresh",
            other="mpc.background_refresh",
        )
    if mpc.pd is not None and mpc.solver != "pd":
        raise ctx.error(
            "mpc.pd", "gains of the baseline: only solver pd takes them", other="mpc.solver"
        )
    unc = mpc.uncertainty
    if unc is not None and unc.variance_cost:
        if mpc.solver != "rti":
            raise ctx.error("mpc.uncertainty.variance_cost", "needs solver rti", other="mpc.solver")
        if pred is None or pred.law != "gp":
            raise ctx.error(
                "mpc.uncertainty.variance_cost",
                "needs a GP predictor (scenario.predictor.law: gp): its variance is the cost",
            )
    if unc is not None and unc.mode == "zero_order":
        if mpc.solver != "rti":
            raise ctx.error(
                "mpc.uncertainty.mode", "zero_order needs solver rti", other="mpc.solver"
            )
        if pred is None or pred.law != "gp":
            raise ctx.error(
                "mpc.uncertainty.mode",
                "zero_order needs a GP predictor (scenario.predictor.law: gp): its variance "
                "is what is propagated",
            )


def _validate(cfg: Config, ctx: Context, case_keys: set | None = None) -> Config:
    n = cfg.robot.n_links
    robot = validate_robot(cfg.robot, ctx)
    mpc = broadcast(cfg.mpc, n, ctx, "mpc")
    case = broadcast(cfg.case, n, ctx, "case")
    if case.reference is not None:
        case = dataclasses.replace(case, reference=resolve_reference(case.reference, n, ctx))
        case = reference_case(case, robot, case_keys or set(), ctx)
    scenario = broadcast(cfg.scenario, n, ctx, "scenario")
    if scenario.online.retrain_worker is not None and scenario.online.retrain_delay is None:
        raise ctx.error(
            "scenario.online.retrain_worker",
            "where the retrains run off the control path: needs retrain_delay",
            other="scenario.online.retrain_delay",
        )
    state_weight(mpc.lqr.Q, n, ctx, "mpc.lqr.Q")
    input_weight(mpc.lqr.R, n, ctx, "mpc.lqr.R")
    pred = scenario.predictor
    if pred is not None:
        pred = resolve_law(pred, n, ctx, "scenario.predictor")
        if pred.prior is not None:
            if pred.law != "gp":
                raise ctx.error(
                    "scenario.predictor.prior",
                    "only law gp takes a prior (its residual is learned)",
                )
            pred = dataclasses.replace(
                pred, prior=resolve_law(pred.prior, n, ctx, "scenario.predictor.prior")
            )
        scenario = dataclasses.replace(scenario, predictor=pred)
    if pred is not None and pred.law in ("gp", "nn"):
        if not pred.model:
            raise ctx.error("scenario.predictor.model", f"law {pred.law} needs a model file")
        if pred.subset_seed is not None and pred.n_points is None:
            raise ctx.error("scenario.predictor.subset_seed", "needs n_points (how many to draw)")
        if pred.n_points == 0 and pred.prior is None:
            raise ctx.error(
                "scenario.predictor.n_points",
                "0 points needs a prior (the GP alone would predict zero)",
            )
    elif pred is not None and pred.model is not None:
        raise ctx.error("scenario.predictor.model", "only laws gp and nn take a model file")
    if pred is not None and pred.sparse is not None and scenario.online.enabled:
        raise ctx.error(
            "scenario.predictor.sparse",
            "not with online learning (a retrain would refit a plain GP on the pseudo-labels)",
            other="scenario.online.enabled",
        )
    if pred is not None and pred.law != "gp":
        for key in ("n_points", "subset_seed", "max_points", "sparse", "structure"):
            if getattr(pred, key) is not None:
                raise ctx.error(f"scenario.predictor.{key}", "only law gp takes it")
    if scenario.online.enabled and (pred is None or pred.law != "gp"):
        raise ctx.error("scenario.online.enabled", "online learning needs predictor law gp")
    if mpc.solver == "rti" and mpc.qp_solver != "daqp" and mpc.hessian_refresh > 1:
        raise ctx.error(
            "mpc.hessian_refresh",
            f"must be 1 with qp_solver {mpc.qp_solver} (the fixed-Hessian steps need daqp)",
            other="mpc.qp_solver",
        )
    _validate_limits(mpc, case, pred, ctx)
    sim = cfg.sim
    dt_pred = mpc.dt_pred if mpc.dt_pred is not None else sim.dt
    if dt_pred < sim.dt * (1 - 1e-9):
        raise ctx.error(
            "mpc.dt_pred", f"must be >= the control period sim.dt = {sim.dt:g} s", other="sim.dt"
        )
    if mpc.horizon * dt_pred > sim.duration + 1e-12:
        raise ctx.error(
            "mpc.horizon",
            f"horizon {mpc.horizon} x {dt_pred:g} s is longer than "
            f"the run (sim.duration = {sim.duration:g} s)",
            other="sim.duration",
        )
    if case.reference is not None:
        m = dt_pred / sim.dt
        if abs(m - round(m)) > 1e-9 * m:
            raise ctx.error(
                "mpc.dt_pred",
                f"tracking needs a whole number of control periods per prediction interval "
                f"(dt_pred / sim.dt = {m:.6g})",
                other="case.reference",
            )
    if mpc.terminal_box.steps > mpc.horizon:
        raise ctx.error(
            "mpc.terminal_box.steps", f"must be <= mpc.horizon = {mpc.horizon}", other="mpc.horizon"
        )
    steps = sim.duration / sim.dt
    if steps > MAX_STEPS:
        raise ctx.error(
            "sim.dt",
            f"{steps:.3g} control steps (sim.duration / sim.dt) exceed {MAX_STEPS:.0e}: about "
            f"{steps * BYTES_PER_STEP_AND_LINK * n / 2**30:.3g} GiB of trajectory; use a "
            f"larger sim.dt or a shorter run",
            other="sim.duration",
        )
    if abs(steps - round(steps)) > 1e-6 * steps:
        raise ctx.error(
            "sim.duration", f"must be a whole number of control periods sim.dt = {sim.dt:g} s"
        )
    return dataclasses.replace(cfg, robot=robot, mpc=mpc, case=case, scenario=scenario)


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
    cfg = _validate(cfg, ctx, set(raw_case) if isinstance(raw_case, dict) else set())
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
