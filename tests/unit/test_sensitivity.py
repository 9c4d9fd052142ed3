"""``mpc.stage_jacobians: chained`` (control/sensitivity.py): the refresh's stage Jacobians
chained through the integrator's stages and the gradient step's adjoint through the law's
tangent, against CasADi's AD of the whole step."""

import numpy as np
import pytest

# the chained A, B, G sum the same derivatives in another order: measured 2e-16 (near-limit,
# true law), 1.5e-13 (harmonic drive with its 20-point GP, relative to max |A|; the test runs
# its true law), 5e-14 (100-point GP, zero-order)
JAC_REL_TOL = 1e-11
# the gradient: measured 7e-16 (zero-order GP 100 near-limit), 2.6e-15 (harmonic drive)
GRAD_REL_TOL = 1e-11
# closed loops, chained vs ad: measured 4.6e-12 rad (near-limit, 1.5 s), 7.3e-12 (harmonic
# drive), 8.5e-13 (zero-order GP 100 near-limit), 4.3e-12 (the same, every step prepared),
# 3.2e-12 (online GP)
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
        ("hd_limits.yaml", ["scenario=ORACLE"]),  # the harmonic drive's three-segment law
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
    sets = [v.replace("ORACLE", str(configs_dir / "scenarios" / "hd_oracle.yaml")) for v in sets]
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


@pytest.mark.parametrize("name", ["case1_nominal_near_limit.yaml", "hd_limits.yaml", "gp"])
def test_chained_adjoint_gives_the_gradient_step(configs_dir, model_and_data, name):
    """rti_grad with the adjoint through the law's tangent: the rollout's outputs (box
    values, cost, link angles) bit for bit, the gradient to rounding."""
    from flexjoint.control.functions import rti_functions

    sets = ["mpc.jit=false", "mpc.link_limits.upper=[0.80, 3.1416]"]
    if name == "hd_limits.yaml":  # the true law as the predictor (no study model needed)
        sets.append(f"scenario={configs_dir / 'scenarios' / 'hd_oracle.yaml'}")
    if name == "gp":
        name = "case1_nominal_near_limit.yaml"
        sets += [
            f"scenario={configs_dir / 'scenarios' / 'offline_gp_small.yaml'}",
            f"scenario.predictor.model={model_and_data[0]}",
        ]
    cfg, robot, prob = _problem(configs_dir, name, sets)
    rng = np.random.default_rng(4)
    x0 = robot.rest_state(np.asarray(cfg.case.q_start, float)) + 0.02 * rng.normal(size=4 * prob.n)
    U = rng.normal(size=(prob.n, prob.N))
    L = np.asarray(prob.cost.L)
    args = (x0, U, prob.p, prob.T_ff, prob.X_ref, L)
    a = [np.asarray(v) for v in rti_functions(prob)[1](*args)]
    c = [np.asarray(v) for v in rti_functions(prob, chained=True)[1](*args)]
    assert len(a) == len(c) == 4  # g, box values, cost, link angles
    for ai, ci in zip(a[1:], c[1:]):
        np.testing.assert_array_equal(ci, ai)
    assert np.abs(a[0]).max() > 0
    assert np.abs(c[0] - a[0]).max() <= GRAD_REL_TOL * np.abs(a[0]).max()


def test_chained_stage_jacobians_keep_the_closed_loop(configs_dir):
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal_near_limit.yaml"
    a = run(load(base, ["sim.duration=0.6"]))
    b = run(load(base, ["sim.duration=0.6", "mpc.stage_jacobians=chained"]))
    d = np.abs(a.trajectory.q - b.trajectory.q).max()
    assert d < LOOP_TOL
    assert b.metrics["settling_time"] == a.metrics["settling_time"]
