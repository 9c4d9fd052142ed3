"""Known answers for the Euler-Lagrange Spong model."""

import dataclasses

import numpy as np
import pytest

from flexjoint.config import RobotConfig
from flexjoint.model import build_robot
from flexjoint.model.integrators import discretize

# RK4 with h = 1e-4 s over 1 s: local error ~ h^5 * |f^(5)|; the stiff elastic mode (~40 rad/s)
# gives a relative energy drift well below 1e-7. We allow 1e-6 of the initial energy scale.
ENERGY_RTOL = 1e-6
# closed-form vs symbolic: both are exact, differences are round-off only
EXACT_TOL = 1e-10


def closed_form_2r(
    q,
    qd,
    m=(1.0, 1.0),
    l=(1.0, 1.0),  # noqa: E741
    d=(0.4, 0.4),
    I=(1.0, 1.0),  # noqa: E741
    g0=9.81,
):
    """Standard planar 2R rigid dynamics (Siciliano et al., sec. 7.3.2): M, c, g."""
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    M11 = I[0] + m[0] * d[0] ** 2 + I[1] + m[1] * (l[0] ** 2 + d[1] ** 2 + 2 * l[0] * d[1] * c2)
    M12 = I[1] + m[1] * (d[1] ** 2 + l[0] * d[1] * c2)
    M22 = I[1] + m[1] * d[1] ** 2
    h = -m[1] * l[0] * d[1] * s2
    c = np.array([h * (2 * qd[0] * qd[1] + qd[1] ** 2), -h * qd[0] ** 2])
    g = g0 * np.array(
        [
            (m[0] * d[0] + m[1] * l[0]) * np.cos(q[0]) + m[1] * d[1] * np.cos(q[0] + q[1]),
            m[1] * d[1] * np.cos(q[0] + q[1]),
        ]
    )
    return np.array([[M11, M12], [M12, M22]]), c, g


def test_euler_lagrange_equals_closed_form_2r():
    robot = build_robot()
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 2)
        qd = rng.uniform(-3, 3, 2)
        M, c, g = closed_form_2r(q, qd)
        np.testing.assert_allclose(robot.inertia(q), M, atol=EXACT_TOL)
        np.testing.assert_allclose(np.asarray(robot.c_fn(q, qd)).ravel(), c, atol=EXACT_TOL)
        np.testing.assert_allclose(robot.gravity(q), g, atol=EXACT_TOL)


def test_xdot_matches_spong_equations():
    robot = build_robot()
    rng = np.random.default_rng(2)
    x = rng.uniform(-1, 1, 8)
    u = rng.uniform(-50, 50, 2)
    q, th, qd, thd = x[:2], x[2:4], x[4:6], x[6:]
    M, c, g = closed_form_2r(q, qd)
    z = q - th
    psi = 1e3 * z + 1e2 * z**3
    qdd = np.linalg.solve(M, -c - g - psi - 10 * qd)
    thdd = u + psi - 10 * thd  # B = I
    np.testing.assert_allclose(
        robot.xdot(x, u), np.concatenate([qd, thd, qdd, thdd]), rtol=1e-12, atol=1e-9
    )


@pytest.mark.parametrize("q_d", [[np.pi / 4, np.pi / 4], [np.pi / 2, 0.0], [-1.0, 2.0]])
def test_equilibrium_is_a_rest_point(q_d):
    robot = build_robot()
    x_d = robot.rest_state(q_d)
    # f(x_d, g(q_d)) = 0: the motor holds the link at q_d (eqs. 41-42)
    np.testing.assert_allclose(robot.xdot(x_d, robot.gravity(q_d)), 0.0, atol=1e-10)
    z = np.asarray(q_d) - x_d[2:4]
    np.testing.assert_allclose(robot.law.numpy(z), -robot.gravity(q_d), atol=1e-9)


def _energy_drift(robot, x0, T=1.0, h=1e-4):
    F = discretize(robot.dynamics(), h, "rk4")
    x = x0.copy()
    E0 = robot.energy(x)
    Es = [E0]
    for _ in range(int(T / h)):
        x = np.asarray(F(x, np.zeros(robot.n), np.zeros(0))).ravel()
        Es.append(robot.energy(x))
    Es = np.array(Es)
    return np.abs(Es - E0).max(), np.abs(Es).max()


def _undamped(cfg: RobotConfig) -> RobotConfig:
    return dataclasses.replace(cfg, damping_link=0.0, damping_motor=0.0)


def test_energy_conserved_without_damping_2r():
    robot = build_robot(_undamped(RobotConfig()))
    x0 = np.array([0.3, -0.5, 0.25, -0.45, 1.0, -2.0, 0.5, 0.3])  # deflected and moving
    drift, scale = _energy_drift(robot, x0)
    assert drift < ENERGY_RTOL * max(1.0, scale)


def test_3r_builds_and_conserves_energy(configs_dir):
    from flexjoint.model import robot_config_from_file

    cfg = robot_config_from_file(configs_dir / "robot/3r.yaml")
    robot = build_robot(_undamped(cfg))
    assert robot.n == 3
    x0 = np.concatenate([[0.2, -0.3, 0.4], [0.15, -0.35, 0.45], [0.5, -1, 1.5], [0, 0, 0]])
    drift, scale = _energy_drift(robot, x0, T=0.5)
    assert drift < ENERGY_RTOL * max(1.0, scale)
    # and the 3R equilibrium holds too
    q_d = np.array([0.3, 0.4, -0.2])
    np.testing.assert_allclose(robot.xdot(robot.rest_state(q_d), robot.gravity(q_d)), 0, atol=1e-10)


def test_damping_dissipates_energy():
    robot = build_robot()
    F = discretize(robot.dynamics(), 1e-4, "rk4")
    x = np.array([0.3, -0.5, 0.25, -0.45, 1.0, -2.0, 0.5, 0.3])
    E0 = robot.energy(x)
    for _ in range(2000):
        x = np.asarray(F(x, np.zeros(2), np.zeros(0))).ravel()
    assert robot.energy(x) < E0


def test_stiff_limit_approaches_rigid_arm():
    """As K1 grows, the link motion approaches that of the rigid arm carrying the rotor inertia.

    With z -> 0, q = theta and the rigid model is (M + B) qdd + c + g + (D_l + D_m) qd = tau.
    """
    base = RobotConfig()
    q0 = np.array([0.2, -0.4])
    tau = np.array([5.0, -2.0])
    T, h = 0.2, 1e-5
    steps = int(T / h)
    u = None
    errs = []
    qr = None
    for k1 in (1e4, 1e5):
        cfg = dataclasses.replace(base, elastic=dataclasses.replace(base.elastic, k1=k1, k2=0.0))
        robot = build_robot(cfg)
        x = robot.rest_state(q0)
        # apply tau on top of the static holding torque; compare with the rigid arm
        u = robot.gravity(q0) + tau  # (the same for both: gravity is the rigid part's)
        F = discretize(robot.dynamics(), h, "rk4").mapaccum("roll", steps)  # one call
        x = np.asarray(F(x, np.tile(u[:, None], steps), np.zeros((0, steps))))[:, -1]
        if qr is None:  # the rigid arm by RK4 on the same grid (independent of K1)
            qr = _rigid_rk4(q0, u, h, steps)
        errs.append(np.abs(x[:2] - qr).max())
    # the gap shrinks at least 3x for a 10x stiffer joint (it scales like 1/K1; measured
    # 1.5e-4 -> 1.1e-5 rad)
    assert errs[1] < errs[0] / 3


def _rigid_rk4(q0: np.ndarray, u: np.ndarray, h: float, steps: int) -> np.ndarray:
    """(M + B) qdd + c + g + (D_l + D_m) qd = u (B = I, D_l + D_m = 20) by RK4: q at the end."""

    def fr(q, qd):
        M, c, g = closed_form_2r(q, qd)
        return qd, np.linalg.solve(M + np.eye(2), u - c - g - 20 * qd)

    qr, qdr = q0.copy(), np.zeros(2)
    for _ in range(steps):
        k1q, k1v = fr(qr, qdr)
        k2q, k2v = fr(qr + h / 2 * k1q, qdr + h / 2 * k1v)
        k3q, k3v = fr(qr + h / 2 * k2q, qdr + h / 2 * k2v)
        k4q, k4v = fr(qr + h * k3q, qdr + h * k3v)
        qr = qr + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        qdr = qdr + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return qr


def test_public_api_shapes_and_errors():
    robot = build_robot()
    assert robot.xdot(np.zeros(8), np.zeros(2)).shape == (8,)
    assert robot.theta_d([0.1, 0.2]).shape == (2,)
    with pytest.raises(ValueError):
        robot.xdot(np.zeros(7), np.zeros(2))
