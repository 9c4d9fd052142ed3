"""The classical baseline: Tomei's PD on the motor angle with gravity compensation."""

import numpy as np
import pytest

from flexjoint.config import ConfigError, load

# the PD regulator's equilibrium is exact (theta = theta_d, q = q_d): after 3 s of case 1 the
# link is within the NMPC's settling band by three orders of magnitude (measured 3e-8 rad)
PD_FINAL_TOL = 1e-6  # [rad]


def test_pd_converges_to_its_equilibrium(configs_dir):
    """The known answer: at rest, tau = g(q_d) needs theta = theta_d, and the link equation
    g(q) + psi(q - theta_d) = 0 then has q = q_d as its solution (eq. 41-42)."""
    from flexjoint.experiments.simulate import run

    cfg = load(configs_dir / "experiments/case1_nominal.yaml", ["mpc.solver=pd", "sim.duration=3"])
    res = run(cfg)
    tr = res.trajectory
    assert np.abs(tr.q[-1] - tr.q_d).max() < PD_FINAL_TOL
    assert np.abs(tr.theta[-1] - tr.theta_d).max() < PD_FINAL_TOL
    # bounded like the NMPC: |tau - g(q_d)| <= u_max, never a failed step
    assert np.abs(tr.tau_mpc).max() <= 100.0 + 1e-12
    assert res.metrics["n_solver_fail"] == 0


def test_pd_law_by_hand(configs_dir):
    from flexjoint.control import build_controller
    from flexjoint.model import build_robot

    cfg = load(
        configs_dir / "experiments/case1_nominal.yaml",
        ["mpc.solver=pd", "mpc.pd.kp=[10, 20]", "mpc.pd.kd=[1, 2]"],
    )
    robot = build_robot(cfg.robot)
    ctrl = build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, np.asarray(cfg.case.q_goal))
    x = robot.rest_state([0.1, -0.2])
    x[6:8] = [0.5, -1.0]  # motor velocities
    info = ctrl.step(x)
    th_d = ctrl.prob.theta_d
    want = np.array([10.0, 20.0]) * (th_d - x[2:4]) - np.array([1.0, 2.0]) * x[6:8]
    np.testing.assert_allclose(info.u_mpc, np.clip(want, -100, 100), rtol=1e-12)
    np.testing.assert_allclose(info.tau, info.u_mpc + robot.gravity(cfg.case.q_goal), rtol=1e-12)


def test_pd_gains_need_solver_pd(configs_dir):
    with pytest.raises(ConfigError, match="only solver pd takes them"):
        load(configs_dir / "experiments/case1_nominal.yaml", ["mpc.pd.kp=100"])
    with pytest.raises(ConfigError, match="must be > 0"):
        load(configs_dir / "experiments/case1_nominal.yaml", ["mpc.solver=pd", "mpc.pd.kd=0"])
