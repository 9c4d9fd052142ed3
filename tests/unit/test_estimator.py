"""Known answers for the encoders and the state estimators (EKF, filtered difference)."""

from pathlib import Path

import numpy as np
import pytest

from flexjoint.control.difference_estimator import DifferenceEstimator
from flexjoint.control.estimator import KalmanEstimator
from flexjoint.control.functions import Buffered
from flexjoint.control.zero_order import DisturbedLaw
from flexjoint.model import build_robot
from flexjoint.model.integrators import discretize
from flexjoint.model.sensors import VARIANCE_FLOOR, Encoders

ROBOT_FILE = Path(__file__).resolve().parents[2] / "configs" / "robot" / "2r_table1.yaml"
N, DT, STEPS = 2, 1e-3, 500  # 2R arm, 1 ms control period, 0.5 s runs
NO_P = np.zeros(0)  # the analytic law has no parameters
# the torque that moves the arm: gravity compensation of the current link angles plus sines
AMP, FREQ = np.array([30.0, 15.0]), np.array([1.5, 2.5])  # [Nm], [Hz]
# the EKF's estimate is the plant's own computation when the model is exact: round-off only
EXACT_TOL = 1e-9  # [rad, rad/s]
# 17-bit encoders + 1e-5 rad noise: RMS velocity errors measured 0.007 (EKF) vs 0.025 rad/s
# (raw difference) over seeds 0-4; require at most half the difference's error
RMS_RATIO = 0.5
EKF_MAX_VEL_ERR = 0.05  # [rad/s] after the transient (measured <= 0.028, difference 0.08-0.09)
V0_ERR = 0.5  # [rad/s] error of the initial velocity estimate
CONVERGED_STEPS, CONVERGED_ERR = 20, 0.05  # within 20 ms below 0.05 rad/s (measured ~0.015)
TRANSIENT = 50  # [steps] left out of the RMS comparisons


@pytest.fixture(scope="module")
def robot():
    return build_robot(ROBOT_FILE)


@pytest.fixture(scope="module")
def euler(robot):
    return discretize(robot.dynamics(), DT, "euler")


def simulate(robot, plant, enc: Encoders, seed: int = 0):
    """(X (T, 4n) true states, Y (T, 2n) measurements, U (T, n) torques) from rest at q0."""
    rng = np.random.default_rng(seed)
    step = Buffered(plant)
    x = robot.rest_state([0.2, 0.3])
    X, Y, U = np.zeros((STEPS, 4 * N)), np.zeros((STEPS, 2 * N)), np.zeros((STEPS, N))
    for k in range(STEPS):
        X[k], Y[k] = x, enc.measure(x, rng)
        U[k] = robot.gravity(x[:N]) + AMP * np.sin(2 * np.pi * FREQ * k * DT)
        x = step(x, U[k], NO_P)[0].copy()
    return X, Y, U


def estimate(est, Y, U) -> np.ndarray:
    """The loop: x_est = correct(y_k); apply tau_k; predict(tau_k). Returns (T, 4n)."""
    E = np.zeros((len(Y), 4 * N))
    for k in range(len(Y)):
        E[k] = est.correct(Y[k])
        est.predict(U[k])
    return E


# --- encoders -----------------------------------------------------------------------------------
def test_quantisation_to_nearest_count():
    enc = Encoders(2**17)
    x = np.random.default_rng(1).uniform(-4, 4, (200, 4 * N))
    Y = np.array([enc.measure(xi, np.random.default_rng(0)) for xi in x])
    assert enc.step == pytest.approx(2 * np.pi / 2**17)
    counts = Y / enc.step
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)  # whole counts
    assert np.abs(Y - x[:, : 2 * N]).max() <= enc.step / 2 * (1 + 1e-9)  # the nearest one


def test_noise_free_measurement_is_the_quantised_positions():
    x = np.random.default_rng(2).uniform(-2, 2, 4 * N)
    enc = Encoders(2**17)
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(enc.measure(x, rng), np.round(x[: 2 * N] / enc.step) * enc.step)
    ideal = Encoders(None)
    assert ideal.step == 0.0
    np.testing.assert_array_equal(ideal.measure(x, rng), x[: 2 * N])


def test_no_random_draws_without_noise():
    rng = np.random.default_rng(3)
    before = rng.bit_generator.state
    Encoders(2**17).measure(np.ones(4 * N), rng)
    assert rng.bit_generator.state == before
    Encoders(2**17, noise_theta=1e-5).measure(np.ones(4 * N), rng)
    assert rng.bit_generator.state != before


def test_same_seed_same_numbers():
    enc = Encoders(2**17, noise_q=1e-4, noise_theta=2e-4)
    x = np.linspace(-1, 1, 4 * N)
    a = enc.measure(x, np.random.default_rng(7))
    np.testing.assert_array_equal(a, enc.measure(x, np.random.default_rng(7)))
    assert not np.array_equal(a, enc.measure(x, np.random.default_rng(8)))
    # the noise reaches each channel at its own scale: |e| < 6 sigma + step / 2
    e = a - x[: 2 * N]
    assert np.all(np.abs(e[:N]) < 6e-4 + enc.step) and np.all(np.abs(e[N:]) < 1.2e-3 + enc.step)


def test_measurement_variance():
    enc = Encoders(2**17, noise_q=1e-5, noise_theta=2e-5)
    r = enc.measurement_variance(N)
    quant = enc.step**2 / 12  # uniform on +-step/2
    np.testing.assert_allclose(r, [1e-10 + quant] * N + [4e-10 + quant] * N, rtol=1e-12)
    np.testing.assert_array_equal(Encoders(None).measurement_variance(N), VARIANCE_FLOOR)


def test_encoder_validation():
    with pytest.raises(ValueError, match="counts_per_rev"):
        Encoders(0)
    with pytest.raises(ValueError, match="noise_q"):
        Encoders(None, noise_q=-1.0)


# --- the extended Kalman filter -----------------------------------------------------------------
def test_ekf_is_exact_when_the_plant_is_its_model(robot, euler):
    X, Y, U = simulate(robot, euler, Encoders(None))
    assert np.ptp(X[:, 0]) > 0.1 and np.abs(X[:, 2 * N :]).max() > 0.5  # the arm moves
    r = Encoders(None).measurement_variance(N)
    est = KalmanEstimator(euler, N, NO_P, r, dt=DT, x0=X[0])
    E = estimate(est, Y, U)
    np.testing.assert_allclose(E, X, rtol=0, atol=EXACT_TOL)
    assert np.all(np.isfinite(est.P)) and np.all(np.linalg.eigvalsh(est.P) > 0)


def test_ekf_beats_the_raw_difference_and_converges(robot, euler):
    enc = Encoders(2**17, noise_q=1e-5, noise_theta=1e-5)
    X, Y, U = simulate(robot, discretize(robot.dynamics(), DT, "rk4", 10), enc)
    x0 = X[0].copy()
    x0[2 * N :] += V0_ERR * np.array([1, -1, 1, -1])  # a wrong initial velocity
    ekf = estimate(KalmanEstimator(euler, N, NO_P, enc.measurement_variance(N), dt=DT, x0=x0), Y, U)
    raw = estimate(DifferenceEstimator(N, DT, cutoff_hz=None, x0=X[0]), Y, U)
    ev = np.abs(ekf[:, 2 * N :] - X[:, 2 * N :])
    dv = np.abs(raw[:, 2 * N :] - X[:, 2 * N :])
    assert ev[0].max() >= V0_ERR - 1e-12
    assert ev[CONVERGED_STEPS:].max() < CONVERGED_ERR
    rms_ekf = np.sqrt(np.mean(ev[TRANSIENT:] ** 2))
    rms_raw = np.sqrt(np.mean(dv[TRANSIENT:] ** 2))
    assert rms_ekf < RMS_RATIO * rms_raw, (rms_ekf, rms_raw)
    assert ev[TRANSIENT:].max() < EKF_MAX_VEL_ERR
    # the positions stay within a few quantisation steps of the truth
    assert np.abs(ekf[TRANSIENT:, : 2 * N] - X[TRANSIENT:, : 2 * N]).max() < 5 * enc.step


def test_ekf_uses_new_parameters(robot):
    """set_params: the prediction takes the retrained law's parameters (here an additive
    disturbance w on psi, n parameters)."""
    F = discretize(robot.dynamics(DisturbedLaw(robot.law)), DT, "euler")
    x0 = robot.rest_state([0.2, 0.3])
    tau = robot.gravity(x0[:N])
    est = KalmanEstimator(F, N, np.zeros(N), np.full(2 * N, 1e-10), dt=DT, x0=x0)
    w = np.array([5.0, -3.0])  # [Nm]
    est.set_params(w)
    est.predict(tau)
    np.testing.assert_allclose(est.x, np.asarray(F(x0, tau, w)).ravel(), rtol=0, atol=1e-14)
    with pytest.raises(ValueError, match="p must have 2"):
        est.set_params(np.zeros(3))


def test_ekf_starts_from_the_first_measurement(euler):
    est = KalmanEstimator(euler, N, NO_P, np.full(2 * N, 1e-10), dt=DT)
    with pytest.raises(RuntimeError, match="predict before"):
        est.predict(np.zeros(N))
    y = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(est.correct(y), np.r_[y, np.zeros(2 * N)], atol=1e-12)
    with pytest.raises(ValueError, match="y must have shape"):
        est.correct(np.zeros(3))


# --- the filtered difference --------------------------------------------------------------------
def test_difference_recovers_a_constant_velocity():
    v = np.array([0.7, -1.2, 2.0, 0.5])  # [rad/s]
    y0 = np.array([0.1, -0.2, 0.3, 0.4])
    est = DifferenceEstimator(N, DT, x0=np.r_[y0, np.zeros(2 * N)])  # starts at velocity 0
    assert est.alpha == pytest.approx(1 - np.exp(-2 * np.pi * 100 * DT))  # 100 Hz default
    E = np.array([est.correct(y0 + v * (k + 1) * DT) for k in range(60)])
    # first-order transient: (1 - alpha)^k of the initial error; after 60 steps ~1e-16
    np.testing.assert_allclose(E[0, 2 * N :], est.alpha * v, rtol=1e-9)
    np.testing.assert_allclose(E[-1, 2 * N :], v, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(E[-1, : 2 * N], y0 + v * 60 * DT)  # positions as measured
    raw = DifferenceEstimator(N, DT, cutoff_hz=None, x0=np.r_[y0, np.zeros(2 * N)])
    np.testing.assert_allclose(raw.correct(y0 + v * DT)[2 * N :], v, rtol=1e-9)  # no lag


def test_difference_without_x0_starts_at_rest():
    est = DifferenceEstimator(N, DT)
    y = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(est.correct(y), np.r_[y, np.zeros(2 * N)])
    est.predict(np.zeros(N))  # no-ops
    est.set_params(np.zeros(0))
    np.testing.assert_array_equal(est.x, np.r_[y, np.zeros(2 * N)])


# the compiled filter is the same algebra (a symbolic solve instead of LAPACK's Cholesky):
# measured 4e-15 rad in x and 3e-20 in P (of 2e-4) after 500 noisy steps
COMPILED_TOL = 1e-12


def test_compiled_ekf_equals_the_numpy_filter(robot, euler):
    enc = Encoders(2**17, 1e-5, 1e-5)
    plant = discretize(robot.dynamics(), 1e-3, "rk4", 4)
    X, Y, U = simulate(robot, plant, enc)
    r = enc.measurement_variance(robot.n)
    x0 = X[0].copy()
    a = KalmanEstimator(euler, robot.n, np.zeros(0), r, dt=1e-3, x0=x0)
    b = KalmanEstimator(euler, robot.n, np.zeros(0), r, dt=1e-3, x0=x0, jit=True)
    if b.jit_error:
        pytest.skip(f"no compiled code here: {b.jit_error}")
    Ea, Eb = estimate(a, Y, U), estimate(b, Y, U)
    assert np.abs(Ea - Eb).max() < COMPILED_TOL
    assert np.abs(a.P - b.P).max() < COMPILED_TOL * np.abs(a.P).max()
