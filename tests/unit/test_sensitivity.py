"""``mpc.stage_jacobians: chained``: the refresh's stage Jacobians chained through the
integrator's stages (control/sensitivity.py) against CasADi's jacobian of the whole step."""

import numpy as np
import pytest

# the chained A, B, G sum the same derivatives in another order: measured 2e-16 (near-limit,
# true law), 1.5e-13 (harmonic drive, relative to max |A|), 5e-14 (100-point GP, zero-order)
JAC_REL_TOL = 1e-11
# closed loops, chained vs ad: measured 5.5e-12 rad (near-limit, 1.5 s), 9e-13 (harmonic
# drive), 2.7e-12 (zero-order GP 100 near-limit), 3.3e-12 (online GP)
LOOP_TOL = 1e-9  # [rad]


def _problem(configs_dir, name, sets):
    from flexjoint.config import load
    from flexjoint.experiments import simulate as S

    cfg = load(configs_dir / "experiments" / name, sets)
    robot, _, ctrl, _ = S._build(cfg, None, None)
    return cfg, robot, ctrl.prob


@pytest.mark.parametrize(
    ("name", "sets"),
    [
        ("case1_nominal_near_limit.yaml", []),  # RK4 over 10 ms
        ("hd_limits.yaml", []),  # the harmonic drive's three-segment law
        ("case1_nominal.yaml", []),  # Euler
        ("gp", ["mpc.uncertainty.mode=zero_order", "mpc.integrator=rk4"]),  # G too
    ],
)
def test_chained_stage_jacobians_equal_the_step_jacobians(configs_dir, model_and_data, name, sets):
    from flexjoint.control.functions import rti_functions

    if name == "gp":
        name = "case1_nominal.yaml"
        sets = [
            f"scenario={configs_dir / 'scenarios' / 'offline_gp_small.yaml'}",
            f"scenario.predictor.model={model_and_data[0]}",
            *sets,
        ]
    cfg, robot, prob = _problem(configs_dir, name, ["mpc.jit=false", *sets])
    rng = np.random.default_rng(3)
    x0 = robot.rest_state(np.asarray(cfg.case.q_start, float)) + 0.02 * rng.normal(size=4 * prob.n)
    U = rng.normal(size=(prob.n, prob.N))
    (ad, _), (ch, _) = rti_functions(prob), rti_functions(prob, chained=True)
    a = [np.asarray(v) for v in ad(x0, U, prob.p, prob.T_ff)]
    c = [np.asarray(v) for v in ch(x0, U, prob.p, prob.T_ff)]
    assert len(a) == len(c) == (4 if prob.zo_gamma > 0 else 3)
    np.testing.assert_array_equal(c[0], a[0])  # the rollout: the same operations
    for ai, ci in zip(a[1:], c[1:]):  # A, B (, G)
        assert np.abs(ai).max() > 0
        assert np.abs(ci - ai).max() <= JAC_REL_TOL * np.abs(ai).max()


def test_chained_stage_jacobians_keep_the_closed_loop(configs_dir):
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal_near_limit.yaml"
    a = run(load(base, ["sim.duration=0.6"]))
    b = run(load(base, ["sim.duration=0.6", "mpc.stage_jacobians=chained"]))
    d = np.abs(a.trajectory.q - b.trajectory.q).max()
    assert d < LOOP_TOL
    assert b.metrics["settling_time"] == a.metrics["settling_time"]
