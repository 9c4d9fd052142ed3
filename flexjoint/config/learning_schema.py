"""The fields of a learning config's ``collect:`` and ``train:`` sections (:mod:`flexjoint.
config.learning` loads and checks them): frozen dataclasses whose ``spec`` metadata give each
field's unit, range and help, as :mod:`flexjoint.config.experiment`'s sections do. (Moved out
of learning.py at stop 38: the same fields.)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from .experiment import MAX_ANGLE
from .robot import MAX_GP_POINTS, PriorConfig
from .schema import Vec, spec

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
]
