"""The near-limit NMPC design (configs/mpc/near_limit.yaml) and the limits command wiring.

* Near the set point, with the LQR stage cost and no other term, the NMPC's first move is the
  LQR's, u = -K dx, where K is the gain of the *prediction* model: the design predicts on
  30 intervals of dt_pred = 10 ms with RK4, so flexjoint computes S and K on that
  discretisation, not on the 1 ms control period.
* In closed loop, the design settles to 1e-3 rad within 1.25x the minimum settling time
  (0.422 s case 1, 0.909 s case 2; flexjoint.limits at 1e-3 rad, |u| <= 100 Nm).
* ``limits:`` entries of a study file compute, store and then reuse the limits.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexjoint.control import OK, build_controller
from flexjoint.control.rti import RTIController
from flexjoint.experiments.simulate import run
from flexjoint.model import build_robot
from flexjoint.model.equilibrium import dlqr_terminal, linearize
from flexjoint.model.integrators import discretize

# First move vs -K dx for a 1e-5 perturbation of every state: the model's nonlinearity makes
# the difference second order in dx (measured 1e-7 relative, RTI and IPOPT alike); the QP's
# 1e-9 regularisation is far below. 1e-3 relative (of the largest entry) leaves margin, as in
# test_mpc.py, and is far tighter than the gap to the gain of the 1 ms model with the same
# Q, R (measured 150 %; the test asserts > 10 %).
LQR_REL_TOL = 1e-3
# min settling to 1e-3 rad [s] (issue 5 anchors; reproduced by flexjoint.limits on 60
# intervals) and the target ratio
MIN_SETTLING = {"case1": 0.422, "case2": 0.909}
TARGET_RATIO = 1.25
# the design's torque bound [Nm] (configs/mpc/near_limit.yaml)
U_MAX = 100.0
# the RTI accepts a QP solution violating its constraints by FEAS_TOL relative to the bound,
# so the solver's own plan (before the controller clips it) leaves the bound by no more
RTI_BOUND_TOL = RTIController.FEAS_TOL * U_MAX


def _cfg(configs_dir, case="case1", scenario="nominal", *sets):
    from conftest import experiment

    return experiment(case, scenario, "near_limit", sets)


def test_design_uses_coarse_grid_and_link_cost(configs_dir):
    cfg = _cfg(configs_dir)
    m = cfg.mpc
    assert m.dt_pred is not None and m.dt_pred > cfg.sim.dt  # coarser than the control rate
    assert m.integrator == "rk4"
    assert m.weights.link > 0 and m.weights.theta == 0
    assert m.bound_on == "mpc" and all(u == 100.0 for u in m.u_max)
    assert m.horizon * m.dt_pred <= cfg.sim.duration


@pytest.mark.parametrize("solver", ["rti", "ipopt"])
def test_first_move_matches_lqr_of_prediction_grid(configs_dir, solver):
    # the design's own LQR weights (its terminal cost) as the whole stage cost
    cfg = _cfg(
        configs_dir,
        "case1",
        "nominal",
        f"mpc.solver={solver}",
        "mpc.weights.theta=0",
        "mpc.weights.thetadot=0",
        "mpc.weights.smooth=0",
        "mpc.weights.link=0",
        "mpc.weights.linkdot=0",
        "mpc.weights.lqr_stage=true",
        "mpc.terminal_box.steps=0",
    )
    robot = build_robot(cfg.robot)
    q_d = np.array(cfg.case.q_goal)
    ctrl = build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, q_d)
    pr = ctrl.prob
    assert pr.dt_pred == pytest.approx(cfg.mpc.dt_pred) and pr.dt == pytest.approx(cfg.sim.dt)
    # K is the LQR gain of the prediction model's own discretisation (RK4 over dt_pred)
    F = discretize(robot.dynamics(robot.law), cfg.mpc.dt_pred, cfg.mpc.integrator, 1)
    A, B = linearize(F, pr.x_d, pr.tau_g)
    # the file's per-block weights: q 1e6, qdot 500 (state order q, theta, qdot, thetadot)
    Q = np.diag([1e6, 1e6, 0, 0, 500, 500, 0, 0])
    R = np.diag([1e-4, 1e-4])
    _, K_pred = dlqr_terminal(A, B, Q, R)
    np.testing.assert_allclose(pr.K_lqr, K_pred, rtol=1e-8, atol=1e-10 * np.abs(K_pred).max())
    dx = 1e-5 * np.array([1.0, -0.5, 0.8, -0.3, 2.0, 1.0, -1.0, 0.5])
    x = pr.x_d + dx
    ctrl.reset(x)
    info = ctrl.step(x)
    u_lqr = -K_pred @ dx
    assert info.status == OK
    np.testing.assert_allclose(
        info.u_mpc, u_lqr, rtol=LQR_REL_TOL, atol=LQR_REL_TOL * np.abs(u_lqr).max()
    )
    # the test discriminates: the gain of the 1 ms model is a different controller
    F1 = discretize(robot.dynamics(robot.law), cfg.sim.dt, cfg.mpc.integrator, 1)
    A1, B1 = linearize(F1, pr.x_d, pr.tau_g)
    _, K_1ms = dlqr_terminal(A1, B1, Q, R)
    u_1ms = -K_1ms @ dx
    assert np.abs(u_1ms - u_lqr).max() > 0.1 * np.abs(u_lqr).max()


@pytest.mark.parametrize("case,duration", [("case1", 0.7), ("case2", 1.2)])
def test_closed_loop_settles_near_limit(configs_dir, case, duration):
    cfg = _cfg(configs_dir, case, "nominal", f"sim.duration={duration}")
    res = run(cfg)
    m = res.metrics
    assert m["n_solver_fail"] == 0 and m["n_fallback"] == 0
    assert cfg.mpc.solver == "rti" and all(u == U_MAX for u in cfg.mpc.u_max)
    # the solver's own plans respect the bound before they are clipped
    assert m["max_bound_violation"] <= RTI_BOUND_TOL, m["max_bound_violation"]
    st = m["settling_time"]
    assert not math.isnan(st)
    assert st <= TARGET_RATIO * MIN_SETTLING[case], (case, st)


# ---------------------------------------------------------------------------------------------
# limits: study entry, command, ratios
# ---------------------------------------------------------------------------------------------

N_COARSE = 12  # 12 intervals: about 4 s for T* and one settling OCP; T*/N ~ 39 ms


@pytest.fixture(scope="module")
def limits_study(tmp_path_factory):
    """A study of one limits entry (case 1, coarse grid), run once for this module's tests
    (the OCPs cost seconds): (study file, the stored limits file, what the first run said)."""
    from conftest import CONFIGS

    from flexjoint.experiments.reproduce import run_study

    d = tmp_path_factory.mktemp("limits_study")
    exp = d / "c1.yaml"
    exp.write_text(
        f"name: c1\nrobot: {CONFIGS / 'robot/2r_table1.yaml'}\nmpc: {CONFIGS / 'mpc/report.yaml'}\n"
        f"case: {CONFIGS / 'cases/case1.yaml'}\nscenario: {CONFIGS / 'scenarios/nominal.yaml'}\n"
        "sim: {duration: 0.05, dt: 0.001, seed: 0}\n"
    )
    study = d / "study.yaml"
    study.write_text(
        f"results: out\nlimits:\n  - {{config: {exp.name}, tol: [0.01], n_intervals: {N_COARSE}}}\n"
    )
    said: list[str] = []
    summary = run_study(study, echo=said.append)
    return study, d / "out" / "limits" / "case1.h5", said, summary


def test_study_limits_round_trip(limits_study):
    from flexjoint.experiments.reproduce import run_study
    from flexjoint.limits.command import limit_ratios
    from flexjoint.limits.store import read_limits

    study, out, said, s1 = limits_study
    assert s1["limits"] == [str(out)] and out.exists()
    assert any(line.startswith("run     limits") for line in said)
    lim = read_limits(out)
    summ = lim["summary"]
    assert summ["T_star_success"]
    assert abs(summ["T_star"] - 0.471) <= summ["T_star_resolution"]  # within one interval
    assert set(summ["settling"]) == {"0.01"}
    assert lim["provenance"]["n_intervals"] == N_COARSE

    again: list[str] = []
    mtime = out.stat().st_mtime_ns
    run_study(study, echo=again.append)
    assert any(line.startswith("reuse   limits") for line in again)
    assert out.stat().st_mtime_ns == mtime  # not rewritten

    # the report's ratios, from the stored summary
    t1 = summ["settling"]["0.01"]["t1"]
    r = limit_ratios({"settling_time": 2 * t1, "settle_tol": 0.01}, lim)
    assert r["settle_over_min_settling"] == pytest.approx(2.0)
    assert r["settle_over_T_star"] == pytest.approx(2 * t1 / summ["T_star"])


def test_limits_main_reuses_and_refuses_foreign(limits_study, tmp_path, tiny_experiment):
    from flexjoint.limits import LimitsError
    from flexjoint.limits.command import limits_main

    stored = limits_study[1]
    mtime = stored.stat().st_mtime_ns
    # another experiment of the same case and torque bound (other scenario): same limits
    other = tiny_experiment(name="c1_ws", scenario="wrong_stiffness")
    lines: list[str] = []
    s = limits_main(other, [], stored, (0.01,), echo=lines.append, n_intervals=N_COARSE)
    assert s["reused"] and lines[-1] == f"reused {stored}"
    assert lines[0].startswith("case1: T* = ")
    assert any("minimum settling to 0.01 rad" in ln for ln in lines)
    # another torque bound: not the same limits, never overwritten silently
    with pytest.raises(LimitsError, match="another robot, case or torque bound"):
        limits_main(
            other, ["mpc.u_max=90"], stored, (0.01,), echo=lines.append, n_intervals=N_COARSE
        )
    assert stored.stat().st_mtime_ns == mtime
    foreign = tmp_path / "foreign.h5"
    foreign.write_bytes(b"not hdf5")
    with pytest.raises(LimitsError, match="not a limits file"):
        limits_main(other, [], foreign, (0.01,), echo=lines.append, n_intervals=N_COARSE)
    assert foreign.read_bytes() == b"not hdf5"


def test_limit_ratios_pure():
    from flexjoint.limits.command import limit_ratios

    summ = {
        "T_star": 0.5,
        "settling": {"0.01": {"tol": 0.01, "t1": 0.4}, "0.001": {"tol": 0.001, "t1": 0.42}},
    }
    r = limit_ratios({"settling_time": 0.504, "settle_tol": 1e-3}, summ)
    assert r["min_settling"] == 0.42 and r["T_star"] == 0.5
    assert r["settle_over_min_settling"] == pytest.approx(1.2)
    assert r["settle_over_T_star"] == pytest.approx(1.008)
    # unsettled run, or a tolerance the limits file lacks: NaN, no exception
    assert math.isnan(
        limit_ratios({"settling_time": float("nan"), "settle_tol": 1e-3}, summ)[
            "settle_over_min_settling"
        ]
    )
    r = limit_ratios({"settling_time": 0.5, "settle_tol": 5e-3}, summ)
    assert math.isnan(r["settle_over_min_settling"]) and r["settle_over_T_star"] == 1.0
