"""The GP's variance in the loop: its value, its propagation, the back-offs, link limits."""

import dataclasses

import numpy as np
import pytest

from flexjoint.config import ConfigError, load

# the variance is a difference of O(s2 y_std^2) numbers (~1e2 Nm^2 here) that is small near
# the data: two correct implementations agree to a few ulps of that scale
VARIANCE_ATOL = 1e-9  # [Nm^2]


def GP_SCENARIO(configs_dir):  # noqa: N802 - a constant-like helper
    """A GP predictor for the config (the law itself is passed to the builders)."""
    return f"scenario={configs_dir / 'scenarios/offline_gp_small.yaml'}"


@pytest.fixture(scope="module")
def gp(model_and_data):
    from flexjoint.learning.models import load_law

    model, _, _ = model_and_data
    return load_law(model, "gp")


def test_variance_equals_sklearn(gp):
    """sklearn's predictive variance is the latent variance plus the label noise."""
    from sklearn.gaussian_process import GaussianProcessRegressor

    from flexjoint.learning.gp_sklearn import sk_kernel

    d = gp.data
    Z = np.random.default_rng(1).uniform(-0.05, 0.05, (9, d.n))
    Z[0] = d.X[0]  # at a training input
    var = gp.variance(Z)
    for j in range(d.n):
        k = sk_kernel(
            d.kernel,
            d.n,
            d.lengthscales[j],
            d.signal_variance[j],
            d.noise[j],
            d.lengthscale_bounds,
            d.signal_variance_bounds,
            d.noise_bounds,
            d.ard,
        )
        reg = GaussianProcessRegressor(
            kernel=k, alpha=d.jitter, normalize_y=d.normalize_y, optimizer=None
        ).fit(d.X, d.Y[:, j])
        _, std = reg.predict(Z, return_std=True)
        np.testing.assert_allclose(
            var[:, j] + d.y_std[j] ** 2 * d.noise[j], std**2, rtol=0, atol=VARIANCE_ATOL
        )


def test_variance_evaluator_equals_variance(gp):
    """The propagation's fast evaluator (cached Cholesky factors) is the same computation."""
    Z = np.random.default_rng(3).uniform(-0.05, 0.05, (30, gp.n))
    np.testing.assert_allclose(gp.variance_evaluator()(Z), gp.variance(Z), rtol=1e-12, atol=0)


def _synthetic_gp(kernel, structure, n=2, m=15, seed=4):
    """A GP of random numbers in the study's scale (no training): what the variance's
    closed-form gradient must hold for, whatever the kernel and structure."""
    from flexjoint.learning.gp import GPData, input_dims

    rng = np.random.default_rng(seed)
    d = input_dims(structure, n)
    ls = rng.uniform(0.02, 0.08, (n, d))
    sv, noise = rng.uniform(0.5, 2.0, n), rng.uniform(1e-4, 1e-2, n)
    if structure == "shared":
        ls[:], sv[:], noise[:] = ls[0], sv[0], noise[0]
    X = rng.uniform(-0.1, 0.1, (m, n))
    return GPData(structure, kernel, X, rng.standard_normal((m, n)), rng.standard_normal((m, n)),
                  ls, sv, noise, np.zeros(n), rng.uniform(0.5, 3.0, n)).check()  # fmt: skip


# central differences at h = 1e-5 rad of a smooth function of curvature ~ s2 y_std^2 / l^2:
# truncation ~ h^2 times its third derivative, ~1e-7 relative; rounding ~ eps s2 y_std^2 / h,
# ~1e-10 Nm^2/rad
GRADIENT_FD_STEP = 1e-5  # [rad]
GRADIENT_RTOL = 1e-5


@pytest.mark.parametrize("kernel", ["rbf", "matern32", "matern52"])
@pytest.mark.parametrize("structure", ["full", "per_joint", "shared"])
def test_variance_trace_gradient_is_its_derivative(kernel, structure):
    """VarianceEvaluator.trace_gradient (closed form) against central differences of the
    variance's trace, away from the data and next to a training input (where the variance is
    smallest and its differences lose the most)."""
    from flexjoint.learning.gp_variance import variance_evaluator

    data = _synthetic_gp(kernel, structure)
    ev = variance_evaluator(data)
    Z = np.random.default_rng(5).uniform(-0.12, 0.12, (12, data.n))
    Z[0] = data.X[0] + 1e-3  # next to a training input
    g = ev.trace_gradient(Z)
    h = GRADIENT_FD_STEP
    fd = np.empty_like(g)
    for i in range(data.n):
        e = np.zeros(data.n)
        e[i] = h
        fd[:, i] = (ev(Z + e).sum(1) - ev(Z - e).sum(1)) / (2 * h)
    scale = np.abs(fd).max()
    assert scale > 0
    np.testing.assert_allclose(g, fd, rtol=0, atol=GRADIENT_RTOL * scale)


# what is left is the variance's own rounding, cond(L) eps relative (variance_rounding_bound;
# this GP's nearly linear data make L badly conditioned): measured 3e-7 here and 3e-6 on the
# study's 20-point GP; with central differences at 1e-6 rad 1e-3 here and 0.12-0.19 there
CAUTIOUS_SMOOTH_RTOL = 1e-5


def test_the_cautious_cost_is_smooth_in_the_plan(gp, configs_dir):
    """The cautious cost's Gauss-Newton terms at a refresh move continuously with the plan: a
    1e-12 change of the torques changes its gradient by no more than the variance's own
    rounding, not by the rounding of differenced variances (CAUTIOUS_SMOOTH_RTOL)."""
    from flexjoint.control import build_controller
    from flexjoint.control.condense import stage_matrices
    from flexjoint.model import build_robot

    sets = [GP_SCENARIO(configs_dir), "mpc.uncertainty={mode: none, variance_cost: 1.0e6}"]
    cfg = load(configs_dir / "experiments/case1_nominal_near_limit.yaml", sets)
    robot = build_robot(cfg.robot)
    ctrl = build_controller(robot, gp, cfg.mpc, cfg.sim.dt, np.asarray(cfg.case.q_goal))
    pr = ctrl.prob
    x0 = robot.rest_state(cfg.case.q_start)
    U = np.full((pr.N, pr.n), 3.0)
    grads = []
    for dU in (0.0, 1e-12):
        X = stage_matrices(ctrl.rollout(x0, U + dU, copy=True), pr.n, pr.N)[0]
        ctrl.linearise(x0, U + dU)
        ctrl.variance_gradient(X)
        grads.append(ctrl._var_g.copy())
    rel = np.abs(grads[1] - grads[0]).max() / np.abs(grads[0]).max()
    assert rel < CAUTIOUS_SMOOTH_RTOL


def test_casadi_variance_equals_numpy_and_follows_retrains(gp):
    """The CasADi expression (explicit inverse Cholesky factor) and the numpy one (triangular
    solve) agree within the variance's rounding bound: y_std^2 s2 m cond(L) eps. (This tiny
    GP of nearly linear data is badly conditioned: the bound is ~1e-4 Nm^2 on a scale of
    ~1e5; measured differences are ~1e-7.)"""
    from flexjoint.learning.gp_variance import variance_rounding_bound

    f = gp.variance_function()
    Z = np.random.default_rng(2).uniform(-0.05, 0.05, (6, gp.n))
    for law in (gp, gp.first(5).resized(gp.max_points)):
        v = np.array([np.asarray(f(z, law.params(), law.variance_params())).ravel() for z in Z])
        bound = variance_rounding_bound(law.data)
        assert np.all(np.abs(v - law.variance(Z)) <= bound[None, :])
    # fewer points, more variance (same hyperparameters): the data are what shrinks it. In
    # the GP's normalised units: with normalize_y the scale y_std^2 follows the labels' spread
    few = gp.first(5)
    assert np.all(few.variance(Z) / few.data.y_std**2 >= gp.variance(Z) / gp.data.y_std**2)


def _zo_setup(gp, configs_dir, horizon=None, extra=()):
    """A near-limit problem on the Table-1 arm with ``gp`` as predictor and zero-order mode."""
    from flexjoint.control import build_problem
    from flexjoint.model import build_robot

    cfg = load(
        configs_dir / "experiments/case1_nominal_near_limit.yaml",
        [GP_SCENARIO(configs_dir), "mpc.uncertainty.mode=zero_order", *extra]
        + ([f"mpc.horizon={horizon}"] if horizon else []),
    )
    robot = build_robot(cfg.robot)
    prob = build_problem(robot, gp, cfg.mpc, cfg.sim.dt, np.asarray(cfg.case.q_goal))
    return cfg, robot, prob


def test_two_step_propagation_by_hand(gp, configs_dir):
    """Euler, 2 steps from rest: a disturbance w on psi changes qdot_1 by -dt M^-1 w and
    thetadot_1 by dt B^-1 w, so std(q_2) = dt^2 sqrt(diag(M^-1 S M^-T)), std(theta_2) =
    dt^2 sqrt(S) / B, with S = diag(var(z_0)); q_1, theta_1 do not see w at all."""
    from flexjoint.control.zero_order import zo_function

    cfg, robot, prob = _zo_setup(
        gp, configs_dir, horizon=2, extra=["mpc.integrator=euler", "mpc.dt_pred=0.001"]
    )
    from flexjoint.control.functions import rti_functions

    x0 = robot.rest_state([0.3, -0.2])
    U = np.zeros((2, 2))
    X, A, B, G = rti_functions(prob)[0](x0, U, prob.p, prob.T_ff)  # G: zero-order mode
    V = gp.variance(np.vstack([x0[:2] - x0[2:4], np.asarray(X)[:2, 0] - np.asarray(X)[2:4, 0]]))
    col = lambda M, rows: np.asarray(M).ravel(order="F").reshape((rows, 2), order="F")  # noqa: E731
    S = np.asarray(zo_function(prob)(col(A, 64), col(B, 16), col(G, 16), V.T))
    dt = prob.dt_pred
    Sig = np.diag(V[0])
    Minv = np.linalg.inv(robot.inertia(x0[:2]))
    B = np.asarray(robot.params.motor_inertia)
    np.testing.assert_allclose(S[:, 0], 0.0, atol=1e-15)
    np.testing.assert_allclose(S[:2, 1], dt**2 * np.sqrt(np.diag(Minv @ Sig @ Minv.T)), rtol=1e-9)
    np.testing.assert_allclose(S[2:, 1], dt**2 * np.sqrt(np.diag(Sig)) / B, rtol=1e-9)


def test_backoffs_grow_with_the_variance(gp, configs_dir):
    """Four times the variance, twice the back-offs (the propagation is linear in Sigma)."""
    from flexjoint.control import build_controller
    from flexjoint.model import build_robot

    cfg = load(
        configs_dir / "experiments/case1_nominal_near_limit.yaml",
        [
            GP_SCENARIO(configs_dir),
            "mpc.uncertainty.mode=zero_order",
            "mpc.link_limits.upper=[0.8, 1.0]",
            "mpc.jit=false",  # a few calls: compiling would cost more than it saves
        ],
    )
    robot = build_robot(cfg.robot)
    ctrl = build_controller(robot, gp, cfg.mpc, cfg.sim.dt, np.asarray(cfg.case.q_goal))
    x0 = robot.rest_state(cfg.case.q_start)
    U = np.full((ctrl.prob.N, 2), 5.0)
    ctrl.tighten(x0, U)
    b1 = ctrl.qp.backoff_q.copy()

    class Scaled:  # the same GP with four times its variance
        def variance_evaluator(self):
            v = gp.variance_evaluator()
            return lambda Z: 4.0 * v(Z)

    ctrl.set_variance_model(Scaled())
    ctrl.tighten(x0, U)
    assert b1.max() > 0
    np.testing.assert_allclose(ctrl.qp.backoff_q, 2.0 * b1, rtol=1e-9)


def test_zero_variance_is_the_mean_only_loop_bit_for_bit(gp, configs_dir):
    from flexjoint.control import build_controller
    from flexjoint.experiments.simulate import plant_step
    from flexjoint.model import build_robot

    sets = ["sim.duration=0.3", "mpc.link_limits.upper=[0.8, 1.0]", GP_SCENARIO(configs_dir)]
    sets.append("mpc.jit=false")  # 60 steps: compiling would cost more than it saves
    base = configs_dir / "experiments/case1_nominal_near_limit.yaml"
    runs = []
    for mode in ("none", "zero_order"):
        cfg = load(base, [*sets, f"mpc.uncertainty.mode={mode}"])
        robot = build_robot(cfg.robot)
        ctrl = build_controller(robot, gp, cfg.mpc, cfg.sim.dt, np.asarray(cfg.case.q_goal))
        if mode == "zero_order":

            class Certain:  # a GP that is sure of everything
                def variance_evaluator(self):
                    return lambda Z: np.zeros_like(np.atleast_2d(Z))

            ctrl.set_variance_model(Certain())
        step, x = plant_step(robot, cfg), robot.rest_state(cfg.case.q_start)
        ctrl.reset(x)
        X = [x]
        for _ in range(60):
            x = step(x, ctrl.step(x).tau)
            X.append(x)
        runs.append(np.array(X))
    assert np.array_equal(runs[0], runs[1])


def test_link_limits_hold_in_closed_loop(configs_dir):
    """The near-limit design overshoots case 1's joint 1 on the Table-1 arm; a soft limit
    just above q_d keeps the true plant below it (up to the plan's one-step lag)."""
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments/case1_nominal_near_limit.yaml"
    free = run(load(base, ["sim.duration=0.8", "mpc.link_limits.upper=[3.0, 3.0]"]))
    over = free.trajectory.q[:, 0].max() - np.pi / 4
    assert over > 3e-4, over  # the overshoot the limit is meant to stop (measured 5.3e-4 rad)
    lim = np.pi / 4 + over / 4
    held = run(load(base, ["sim.duration=0.8", f"mpc.link_limits.upper=[{lim}, 3.0]"]))
    assert held.metrics["max_link_limit_violation"] < 0.1 * (over - over / 4)
    assert held.metrics["final_error"] < 1e-3


@pytest.mark.parametrize(
    "sets, words",
    [
        (["mpc.solver=ipopt", "mpc.link_limits.upper=[1, 1]"], "link limits need solver rti"),
        (["mpc.uncertainty.mode=zero_order"], "zero_order needs a GP predictor"),
        (["mpc.link_limits.upper=[0.5, 1]"], "outside the link limits"),
        (["mpc.link_limits.lower=[1, 0]", "mpc.link_limits.upper=[0.9, 1]"], "must be below"),
        (["mpc.uncertainty.probability=0.2"], "must be >= 0.5"),
    ],
)
def test_bad_limits_and_uncertainty_settings(configs_dir, sets, words):
    with pytest.raises(ConfigError, match=words):
        load(configs_dir / "experiments/case1_nominal.yaml", sets)


def test_variance_selection_picks_uncertain_points(gp):
    """selection: variance takes the candidates where the GP knows least, not near its data."""
    from flexjoint.config import OnlineConfig
    from flexjoint.learning.online import OnlineLearner
    from flexjoint.model import build_robot

    cfg = dataclasses.replace(
        OnlineConfig(), enabled=True, retrains=1, points_per_retrain=2, selection="variance"
    )
    learner = OnlineLearner(gp, cfg, build_robot(), 1e-3, np.random.default_rng(0))
    near, far = gp.X[0] + 1e-4, np.full(gp.n, 0.2)
    learner._Z = [near, far, near + 1e-4, far + 0.01]
    learner._Y = [np.zeros(gp.n)] * 4
    assert list(learner._select(2)) == [1, 3]


def test_variance_cost_pulls_the_plan_towards_the_data(gp, configs_dir):
    """The cautious cost: the first plan with w > 0 passes through lower GP variance than the
    mean-only plan from the same state (its gradient enters the QP at each refresh)."""
    from flexjoint.control import build_controller
    from flexjoint.model import build_robot

    def first_plan_variance(w):
        sets = [GP_SCENARIO(configs_dir), "mpc.uncertainty.mode=none"]
        if w:
            sets.append(f"mpc.uncertainty.variance_cost={w}")
        cfg = load(configs_dir / "experiments/case1_nominal_near_limit.yaml", sets)
        robot = build_robot(cfg.robot)
        ctrl = build_controller(robot, gp, cfg.mpc, cfg.sim.dt, np.asarray(cfg.case.q_goal))
        x0 = robot.rest_state(cfg.case.q_start)
        ctrl.reset(x0)
        ctrl.step(x0)
        pr = ctrl.prob
        X, _, _ = ctrl._rollout(x0, ctrl.U.T, pr.p, pr.T_ff)
        X = X.reshape(pr.N, 4 * pr.n)
        Z = X[:, pr.layout.q] - X[:, pr.layout.theta]
        return float(gp.variance(Z).sum())

    v0, v1 = first_plan_variance(None), first_plan_variance(1e6)
    assert v1 < 0.9 * v0  # measured: the plan moves into the data


def test_variance_cost_needs_a_gp(configs_dir):
    with pytest.raises(ConfigError, match="needs a GP predictor"):
        load(
            configs_dir / "experiments/case1_nominal.yaml",
            ["mpc.uncertainty={mode: none, variance_cost: 1.0}"],
        )
