"""Real time, the parts that are not timings: standby arming and the collector off in the loop
(speed itself is measured by `flexjoint bench`, never asserted in a test)."""

import gc

import numpy as np


def _controller(configs_dir):
    from flexjoint.config import load
    from flexjoint.control import build_controller
    from flexjoint.model import build_robot

    cfg = load(configs_dir / "experiments/case1_nominal_near_limit.yaml", ["sim.duration=0.3"])
    robot = build_robot(cfg.robot)
    return (
        cfg,
        robot,
        build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, np.asarray(cfg.case.q_goal)),
    )


def test_standby_is_the_first_step_done_early(configs_dir):
    """After standby(x0), step(x0) applies the armed plan without solving again, and the
    closed loop is bit for bit the one without standby."""
    from flexjoint.experiments.simulate import plant_step

    runs = []
    for use_standby in (False, True):
        cfg, robot, ctrl = _controller(configs_dir)
        step, x = plant_step(robot, cfg), robot.rest_state(cfg.case.q_start)
        ctrl.reset(x)
        if use_standby:
            ctrl.standby(x)
            calls = []
            solve = ctrl.solve
            ctrl.solve = lambda x_, calls=calls, solve=solve: calls.append(1) or solve(x_)
        X = [x]
        for _ in range(40):
            x = step(x, ctrl.step(x).tau)
            X.append(x)
        if use_standby:
            assert len(calls) == 39  # the first step was solved in standby
        runs.append(np.array(X))
    assert np.array_equal(runs[0], runs[1])


def test_standby_for_another_state_is_not_used(configs_dir):
    cfg, robot, ctrl = _controller(configs_dir)
    x0 = robot.rest_state(cfg.case.q_start)
    ctrl.reset(x0)
    ctrl.standby(x0)
    calls = []
    solve = ctrl.solve
    ctrl.solve = lambda x_: calls.append(1) or solve(x_)
    ctrl.step(x0 + 1e-6)  # the robot moved meanwhile: solve for what is measured now
    assert calls == [1]


def test_the_loop_restores_the_collector(tiny_experiment):
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    assert gc.isenabled()
    res = run(load(tiny_experiment(duration=0.04)))
    assert gc.isenabled() and res.metrics["standby_time"] > 0
