"""Trajectory tracking: references, flatness feedforward, tracking NMPC and PD, encoders in
the loop (issue 15)."""

import numpy as np
import pytest

from flexjoint.config import ConfigError, from_text, load

# The feedforward sampled at the middle of each zero-order-hold interval is second-order
# accurate: open loop on the same (RK4) model it reproduces q_ref to O(dt^2). Measured at
# dt = 1 ms over 2 s: 3.3e-7 rad (rest-to-rest) and 2.8e-7 rad (circle); 1e-6 leaves 3x.
FF_OPEN_LOOP_TOL = 1e-6  # [rad]
FF_ORDER_RATIO = (3.5, 4.5)  # halving dt divides the error by ~4 (second order; measured 4.0)
# the references' derivatives against central differences of the next lower one (step 1e-5 s:
# truncation ~h^2 q''' ~ 1e-7 relative, rounding 1e-16 / 1e-5 per level)
FD_REL_TOL = 1e-5
RTI_VS_IPOPT_TOL = 1e-3  # [rad] the repo's agreement bound between the two solvers (issue 15)
# a noise-free EKF on its own model: the estimate is the state, to rounding (measured 0)
ESTIMATE_TOL = 1e-9  # [rad, rad/s]


def _cfg(configs_dir, case, sets=()):
    return load(
        configs_dir / "experiments/case1_nominal.yaml",
        [f"case={configs_dir / 'cases' / case}.yaml", *sets],
    )


@pytest.mark.parametrize("case", ["track_rest_to_rest", "track_circle_fast", "track_chirp"])
def test_reference_derivatives_are_exact(configs_dir, case):
    from flexjoint.model.reference import reference_function, sample

    cfg = _cfg(configs_dir, case, ["sim.duration=4.2"])
    fn = reference_function(cfg.case, 2, cfg.robot.length)
    t = np.linspace(0.05, 3.0, 40)
    h = 1e-5
    mid, lo, hi = sample(fn, t), sample(fn, t - h), sample(fn, t + h)
    for d in range(4):
        fd = (hi[d] - lo[d]) / (2 * h)
        scale = max(1.0, np.abs(mid[d + 1]).max())
        assert np.abs(fd - mid[d + 1]).max() < FD_REL_TOL * scale * max(1.0, 10.0**d)


def test_reference_starts_at_rest(configs_dir):
    from flexjoint.model.reference import reference_function, sample

    for case in ("track_rest_to_rest", "track_circle_slow", "track_chirp"):
        cfg = _cfg(configs_dir, case, ["sim.duration=4.2"])
        q, *ders = sample(reference_function(cfg.case, 2, cfg.robot.length), np.array([0.0]))
        np.testing.assert_allclose(q[0], cfg.case.q_start, atol=1e-12)
        for d in ders[:3]:  # velocity, acceleration, jerk vanish at the start
            assert np.abs(d).max() < 1e-9


def test_circle_inverse_kinematics_puts_the_tip_on_the_circle(configs_dir):
    from flexjoint.model.reference import forward_kinematics_2r, reference_function, sample

    cfg = _cfg(configs_dir, "track_circle_fast")
    q = sample(reference_function(cfg.case, 2, cfg.robot.length), np.linspace(0.6, 1.6, 50))[0]
    tip = forward_kinematics_2r(q, *cfg.robot.length)
    r = np.linalg.norm(tip - np.array([1.2, 0.6]), axis=1)
    np.testing.assert_allclose(r, 0.2, atol=1e-12)


def _open_loop_error(robot, case, dt, T=2.0):
    from flexjoint.control.functions import Buffered
    from flexjoint.control.tracking import sample_reference
    from flexjoint.model.integrators import discretize

    n = int(round(T / dt))
    t = np.arange(n + 1) * dt
    _, X, _ = sample_reference(case, robot, robot.law, t)
    _, _, tau = sample_reference(case, robot, robot.law, t + dt / 2)
    F = Buffered(discretize(robot.dynamics(), dt, "rk4", 1))
    x, err = X[0].copy(), 0.0
    for k in range(n):
        x = F(x, tau[k], np.zeros(0))[0].copy()
        err = max(err, float(np.abs(x[:2] - X[k + 1, :2]).max()))
    return err


@pytest.mark.parametrize("case", ["track_rest_to_rest", "track_circle_slow"])
def test_flatness_feedforward_tracks_open_loop(configs_dir, case):
    """The known answer of flatness: on the true law the feedforward alone tracks q_ref, to
    the integration accuracy (second order in dt with the midpoint hold)."""
    from flexjoint.model import build_robot

    cfg = _cfg(configs_dir, case)
    robot = build_robot(cfg.robot)
    e1 = _open_loop_error(robot, cfg.case, 1e-3)
    e2 = _open_loop_error(robot, cfg.case, 5e-4)
    assert e1 < FF_OPEN_LOOP_TOL
    assert FF_ORDER_RATIO[0] < e1 / e2 < FF_ORDER_RATIO[1]


def test_flatness_at_rest_is_the_static_equilibrium(configs_dir):
    """At rest the feedforward is the set point's: theta = theta_d(q), tau = g(q)."""
    from flexjoint.model import build_robot
    from flexjoint.model.flatness import feedforward

    robot = build_robot(configs_dir / "robot/2r_harmonic_drive.yaml")
    q = np.array([[0.3, -0.4]])
    zero = np.zeros_like(q)
    X, tau = feedforward(robot, robot.law, [q, zero, zero, zero, zero])
    np.testing.assert_allclose(X[0, 2:4], robot.theta_d(q[0]), atol=1e-10)
    np.testing.assert_allclose(tau[0], robot.gravity(q[0]), atol=1e-9)


def test_tracking_rti_agrees_with_ipopt(configs_dir):
    from flexjoint.experiments.simulate import run

    sets = ["sim.duration=0.3", "mpc.horizon=20"]
    rti = run(_cfg(configs_dir, "track_circle_fast", sets))
    ipo = run(_cfg(configs_dir, "track_circle_fast", [*sets, "mpc.solver=ipopt"]))
    assert np.abs(rti.trajectory.q - ipo.trajectory.q).max() < RTI_VS_IPOPT_TOL
    assert rti.metrics["n_solver_fail"] == 0 and ipo.metrics["n_solver_fail"] == 0


def test_tracking_nmpc_and_pd_follow_the_reference(configs_dir):
    """Both controllers track; the stored reference is the one sampled; the tip error is the
    forward kinematics of the link error (2R)."""
    from flexjoint.experiments.simulate import run

    sets = ["sim.duration=1.5"]
    for extra in ([], ["mpc.solver=pd"]):
        res = run(_cfg(configs_dir, "track_circle_fast", [*sets, *extra]))
        m, ref = res.metrics, res.extra["reference"]
        assert ref["q_ref"].shape == res.trajectory.q.shape
        assert m["tracking_rms"] < 2e-3  # [rad] measured 0.3 (NMPC) / 0.5 (PD) mrad
        assert m["tip_rms"] < 3e-3  # [m]
        assert np.all(np.isfinite(res.trajectory.tau))
        e = np.linalg.norm(res.trajectory.q - ref["q_ref"], axis=1)
        assert m["tracking_max"] == pytest.approx(e.max())


def test_reference_changes_no_solver(configs_dir):
    """The reference enters as parameters: a step moves X_ref / T_ff, the functions stay."""
    from flexjoint.control import build_controller
    from flexjoint.model import build_robot

    cfg = _cfg(configs_dir, "track_circle_fast", ["sim.duration=1.0"])
    robot = build_robot(cfg.robot)
    ctrl = build_controller(
        robot, robot.law, cfg.mpc, cfg.sim.dt, np.asarray(cfg.case.q_goal), None, cfg.case, 1000
    )
    fns = (ctrl._rollout.fn, ctrl._grad.fn)
    ctrl.prob.at_step(0)
    X0 = ctrl.prob.X_ref.copy()
    ctrl.step(robot.rest_state(cfg.case.q_start), 600)
    assert not np.allclose(ctrl.prob.X_ref, X0)
    assert (ctrl._rollout.fn, ctrl._grad.fn) == fns


def test_reference_config_errors(configs_dir):
    base = configs_dir / "experiments/case1_nominal.yaml"
    with pytest.raises(ConfigError, match="not a parameter of a circle reference"):
        load(base, ["case.reference={kind: circle, order: 7}"])
    with pytest.raises(ConfigError, match="workspace"):
        load(base, ["case.reference={kind: circle, radius: 1.5}"])
    with pytest.raises(ConfigError, match="leave q_start"):
        load(base, ["case.reference={kind: chirp}", "case.q_goal=[0.5, 0.5]"])
    with pytest.raises(ConfigError, match="needs a 2R arm"):
        load(
            configs_dir / "experiments/3r_nominal.yaml",
            ["case.reference={kind: circle}", "case.q_start=0", "case.q_goal=0"],
        )
    with pytest.raises(ConfigError, match="whole number of control periods"):
        load(
            base,
            ["case.reference={kind: rest_to_rest}", "mpc.dt_pred=0.0015", "mpc.horizon=10"],
        )
    with pytest.raises(ConfigError, match="must be 7 or 9"):
        load(base, ["case.reference={kind: rest_to_rest, order: 8}"])


def test_reference_config_round_trips(configs_dir):
    cfg = _cfg(configs_dir, "track_circle_slow")
    again = from_text(cfg.text, base_dir=str(configs_dir / "experiments"))
    assert again.case == cfg.case and again.digest == cfg.digest


def test_noise_free_estimator_sees_the_state(configs_dir):
    """Exact encoders (no quantisation, no noise) and an EKF on the plant's own model (Euler
    at Ts, the true law): the estimate is the state and the loop is the exact-state loop."""
    from flexjoint.experiments.simulate import run

    sets = ["sim.duration=0.2", "case.reference={kind: rest_to_rest, t_start: 0.0}"]
    exact = run(_cfg(configs_dir, "case1", sets))
    sensed = run(_cfg(configs_dir, "case1", [*sets, "sim.sensors={}"]))
    est = sensed.extra["estimator"]
    tr = sensed.trajectory
    X = np.hstack([tr.q, tr.theta, tr.qdot, tr.thetadot])
    assert np.abs(est["x_est"] - X).max() < ESTIMATE_TOL
    assert np.abs(sensed.trajectory.q - exact.trajectory.q).max() < ESTIMATE_TOL


def test_encoders_in_the_loop_are_seeded(configs_dir):
    from flexjoint.experiments.simulate import run

    sets = [
        "sim.duration=0.1",
        "sim.sensors={counts_per_rev: 131072, noise_q: 1.0e-5, noise_theta: 1.0e-5}",
    ]
    a, b = run(_cfg(configs_dir, "case1", sets)), run(_cfg(configs_dir, "case1", sets))
    np.testing.assert_array_equal(a.extra["estimator"]["y"], b.extra["estimator"]["y"])
    np.testing.assert_array_equal(a.trajectory.tau, b.trajectory.tau)
    c = run(_cfg(configs_dir, "case1", [*sets, "sim.seed=1"]))
    assert not np.array_equal(a.extra["estimator"]["y"], c.extra["estimator"]["y"])
    step = 2 * np.pi / 131072  # readings are whole counts
    y = a.extra["estimator"]["y"]
    np.testing.assert_allclose(y / step, np.round(y / step), atol=1e-6)
