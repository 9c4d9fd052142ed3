"""The NMPC: fast RTI vs converged reference, LQR consistency, bounds."""

import numpy as np
import pytest

from flexjoint.control import OK, build_controller
from flexjoint.control.rti import RTIController
from flexjoint.experiments.simulate import run
from flexjoint.model import build_robot

# RTI tracks the converged solution within a few 1e-6 rad on this problem (measured 2e-6 on
# 100 steps of case 1); 1e-4 rad leaves margin for other BLAS / platforms.
RTI_VS_IPOPT_TOL = 1e-4
# first move vs -K dx for a 1e-5 rad perturbation: the difference is second order in dx
LQR_REL_TOL = 1e-3
# the torque bound used in test_torque_bounds_respected [Nm]
U_MAX_BOUND_TEST = 60.0
# the RTI accepts a QP solution violating its constraints by FEAS_TOL relative to the bound;
# the solver's own (unclipped) plan may leave the bound by that much, no more (measured 0)
RTI_BOUND_TOL = RTIController.FEAS_TOL * U_MAX_BOUND_TEST


def _cfg(configs_dir, *sets, exp="case1_nominal"):
    from conftest import experiment

    case, _, scenario = exp.partition("_")
    return experiment(case, scenario, sets=sets)


@pytest.mark.parametrize("refresh", [1, 10])
def test_rti_matches_ipopt_closed_loop(configs_dir, refresh):
    cfg = _cfg(configs_dir, "sim.duration=0.1", f"mpc.hessian_refresh={refresh}")
    fast = run(cfg)
    ref = run(cfg.with_overrides("mpc.solver=ipopt"))
    assert fast.metrics["n_solver_fail"] == 0 and ref.metrics["n_solver_fail"] == 0
    dq = np.abs(fast.trajectory.q - ref.trajectory.q).max()
    assert dq < RTI_VS_IPOPT_TOL
    dtau = np.abs(fast.trajectory.tau - ref.trajectory.tau).max()
    assert dtau < 0.05  # Nm: same torques to a small fraction of the 100 Nm bound


@pytest.mark.parametrize("solver", ["rti", "ipopt"])
def test_first_move_matches_lqr_near_set_point(configs_dir, solver):
    cfg = _cfg(
        configs_dir,
        f"mpc.solver={solver}",
        "mpc.weights.theta=0",
        "mpc.weights.thetadot=0",
        "mpc.weights.smooth=0",
        "mpc.weights.lqr_stage=true",
        "mpc.terminal_box.steps=0",
    )
    robot = build_robot(cfg.robot)
    q_d = np.array(cfg.case.q_goal)
    ctrl = build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, q_d)
    dx = 1e-5 * np.array([1.0, -0.5, 0.8, -0.3, 2.0, 1.0, -1.0, 0.5])
    x = ctrl.prob.x_d + dx
    ctrl.reset(x)
    info = ctrl.step(x)
    u_lqr = -ctrl.prob.K_lqr @ dx
    assert info.status == OK
    np.testing.assert_allclose(
        info.u_mpc, u_lqr, rtol=LQR_REL_TOL, atol=LQR_REL_TOL * np.abs(u_lqr).max()
    )


@pytest.mark.parametrize("bound_on", ["mpc", "total"])
def test_torque_bounds_respected(configs_dir, bound_on):
    cfg = _cfg(
        configs_dir,
        "sim.duration=0.1",
        f"mpc.bound_on={bound_on}",
        f"mpc.u_max={U_MAX_BOUND_TEST}",
        exp="case2_nominal",
    )
    res = run(cfg)
    assert res.metrics["n_solver_fail"] == 0
    # the solver's own plans, before the controller clips them, respect the bound
    assert res.metrics["max_bound_violation"] <= RTI_BOUND_TOL
    assert np.nanmax(res.solver.bound_violation) <= RTI_BOUND_TOL
    tr = res.trajectory
    bounded = tr.tau_mpc if bound_on == "mpc" else tr.tau
    assert np.abs(bounded).max() > U_MAX_BOUND_TEST - 1  # the bound is reached in this swing-up


def test_equilibrium_is_kept(configs_dir):
    """Started at the set point, the NMPC applies g(q_d) and stays there."""
    cfg = _cfg(configs_dir, "sim.duration=0.05", "case.q_start=[pi/4, pi/4]")
    res = run(cfg)
    assert res.metrics["final_error"] < 1e-9
    np.testing.assert_allclose(res.trajectory.tau_mpc, 0.0, atol=1e-6)


@pytest.mark.parametrize("exp", ["case1_nominal", "case2_wrong_stiffness"])
def test_adjoint_gradient_equals_condensed_gradient(configs_dir, exp):
    """The fixed-Hessian steps use g from an adjoint sweep; it must equal 2 Y'r + smoothness
    from the condensed QP (both exact; differences are round-off)."""
    cfg = _cfg(configs_dir, exp=exp)
    robot = build_robot(cfg.robot)
    ctrl = build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, np.array(cfg.case.q_goal))
    rng = np.random.default_rng(0)
    x = robot.rest_state(cfg.case.q_start) + 1e-2 * rng.standard_normal(8)
    U = rng.uniform(-50, 50, (cfg.mpc.horizon, 2))
    ctrl.u_prev = rng.uniform(-5, 5, 2)
    c_full = ctrl.linearise(x, U)
    qp = ctrl.qp
    g_full, lbx_full, uba_full = qp.g.copy(), qp.lbx.copy(), qp.uba.copy()
    c_fast = ctrl.gradient(x, U)
    np.testing.assert_allclose(qp.g, g_full, rtol=1e-9, atol=1e-9 * np.abs(g_full).max())
    np.testing.assert_allclose(qp.lbx, lbx_full, rtol=0, atol=1e-12)
    np.testing.assert_allclose(qp.uba, uba_full, rtol=0, atol=1e-12)
    assert c_fast == pytest.approx(c_full, rel=1e-10)


# the same number summed in three orders (numpy, compiled C, CasADi's VM): round-off only
SAME_COST_RTOL = 1e-10


@pytest.mark.parametrize(
    "sets", [[], ["mpc.weights.lqr_stage=true"], ["mpc.weights.link=5", "mpc.weights.linkdot=0.5"]]
)
def test_every_solver_sees_the_same_cost(configs_dir, sets):
    """One cost object: the RTI's refresh and gradient paths, IPOPT's NLP objective and
    Cost.value (numpy) give the same number for the same plan. Fails if a solver drops or
    changes a term (e.g. the input weight of the LQR stage cost or the link weights)."""
    from flexjoint.control.ipopt import IpoptController

    cfg = _cfg(configs_dir, *sets)
    robot = build_robot(cfg.robot)
    q_d = np.array(cfg.case.q_goal)
    rti = build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, q_d)
    ref = build_controller(
        robot, robot.law, cfg.with_overrides("mpc.solver=ipopt").mpc, cfg.sim.dt, q_d
    )
    assert isinstance(ref, IpoptController)
    rng = np.random.default_rng(1)
    x = robot.rest_state(cfg.case.q_start) + 1e-2 * rng.standard_normal(8)
    U = rng.uniform(-50, 50, (cfg.mpc.horizon, 2))
    u_prev = rng.uniform(-5, 5, 2)
    rti.u_prev = ref.u_prev = u_prev
    c_refresh = rti.linearise(x, U)
    c_gradient = rti.gradient(x, U)
    w = ref.guess(x, U)  # the rollout of U, slacks 0: feasible for the dynamics
    c_ipopt = float(ref.objective(w, ref.parameters(x)))
    X = w[: ref._nX].reshape(-1, 8)[1:]  # x_1 .. x_N
    c_numpy = rti.prob.cost.value(X, U, u_prev, rti.prob.x_d)
    assert c_refresh == pytest.approx(c_numpy, rel=SAME_COST_RTOL)
    assert c_gradient == pytest.approx(c_numpy, rel=SAME_COST_RTOL)
    assert c_ipopt == pytest.approx(c_numpy, rel=SAME_COST_RTOL)


@pytest.mark.parametrize(
    "sets", [["mpc.lqr.enabled=false"], ["mpc.lqr.scale=0"], ["mpc.lqr.Q=[0, 0, 0, 0, 0, 0, 0, 0]"]]
)
def test_rank_deficient_terminal_weight(configs_dir, sets):
    """A singular (or zero) terminal weight works on the fixed-Hessian steps too (found in
    review: a rank-sized L broke the gradient path and every other step fell back)."""
    res = run(_cfg(configs_dir, "sim.duration=0.05", *sets))
    assert res.metrics["n_solver_fail"] == 0 and res.metrics["n_fallback"] == 0
