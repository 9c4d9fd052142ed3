"""GP export: the CasADi mean equals scikit-learn's predict, its Jacobian matches finite
differences, retrains change numbers only, awkward data still fits, the model file round
trips."""

from __future__ import annotations

import casadi as ca
import h5py
import numpy as np
import pytest

from flexjoint.config.learning import (
    ExcitingSource,
    ExtremeSource,
    GPConfig,
    HoldoutSource,
    NNConfig,
    OpenLoopSource,
    default_collect,
)
from flexjoint.io.h5 import FileFormatError
from flexjoint.learning.dataset import collect_dataset
from flexjoint.learning.gp import log_marginal_likelihood, mean_rounding_bound
from flexjoint.learning.gp_law import GPLaw, fit_gp
from flexjoint.learning.gp_sklearn import export_sklearn, fit_sklearn, sklearn_predict
from flexjoint.learning.gp_variance import cholesky_factors
from flexjoint.learning.models import load_law, read_model, write_model
from flexjoint.learning.nn import fit_nn
from flexjoint.model import build_robot
from flexjoint.model.elastic import ElasticLaw

# CasADi and scikit-learn evaluate the same sum in a different order; on well-conditioned
# data (dual weights of moderate size) they agree to rounding, far inside 1e-10 Nm.
TOL_CASADI = 1e-10
# On noise-free elastic-torque data the optimum sits at long lengthscales with dual weights
# that cancel (sum_i |s2 k_i alpha_i| y_std ~ 1e6 x |psi|): any two summation orders then
# differ by up to the dot-product rounding bound (m + 4) eps sum_i |s2 k_i alpha_i| y_std
# (m terms, plus the exp and scalings), which is what those comparisons allow.


def rounding_bound(law, Z):
    return mean_rounding_bound(law.data, Z)


# Central differences with step h: truncation h^2 |f'''| / 6 plus rounding eps |f| / h, about
# 1e-8 of |J| for h = 1e-6 rad here; allow 1e-6.
FD_STEP = 1e-6
TOL_FD_REL = 1e-6
# The file stores exact doubles, so loading reproduces every prediction bit for bit; the issue
# asks for 1e-12.
TOL_ROUND_TRIP = 1e-12

FAST = GPConfig(n_restarts=0)


def smooth_data(m=40, noise=0.5, seed=0):
    """A clearly nonlinear coupled test function on z in [-0.3, 0.3]^2 [Nm] with label noise
    (so the fitted noise sits above its bound and the problem is well conditioned)."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-0.3, 0.3, (m, 2))
    f = np.column_stack(
        [100 * np.sin(8 * X[:, 0]) * np.cos(5 * X[:, 1]), 50 * np.sin(6 * X[:, 1] + 4 * X[:, 0])]
    )
    return X, f + rng.normal(0, noise, f.shape), rng.uniform(-0.3, 0.3, (60, 2))


def casadi_eval(law, Z):
    F = law.function()
    return np.asarray(F.map(Z.shape[0])(Z.T, law.params())).T


@pytest.fixture(scope="module")
def robot():
    return build_robot()


@pytest.fixture(scope="module")
def elastic_data(robot):
    cfg = default_collect(
        open_loop=OpenLoopSource(n_points=10, n_trajectories=1, duration=0.5),
        exciting=ExcitingSource(n_points=20, n_trajectories=1, duration=0.5, amplitude=60.0),
        extreme=ExtremeSource(n_points=20, n_trajectories=1, duration=0.3),
        test=HoldoutSource(n_trajectories=1, duration=0.5, stride=5),
    )
    return collect_dataset(cfg, robot)


@pytest.mark.parametrize("kernel", ["rbf", "matern32", "matern52"])
@pytest.mark.parametrize("structure", ["full", "per_joint", "shared"])
def test_casadi_mean_equals_sklearn_predict(kernel, structure):
    X, Y, Z = smooth_data()
    cfg = GPConfig(kernel=kernel, n_restarts=0)
    models = fit_sklearn(X, Y, cfg, structure, seed=0)
    law = GPLaw(export_sklearn(models, X, Y, cfg, structure), max_points=64)
    ref = sklearn_predict(models, structure, Z)
    np.testing.assert_allclose(casadi_eval(law, Z), ref, rtol=0, atol=TOL_CASADI)
    # the numpy path follows scikit-learn's order of operations
    np.testing.assert_allclose(law.numpy(Z), ref, rtol=0, atol=TOL_CASADI)
    # the symbolic route gives the same numbers
    z = ca.SX.sym("z", 2)
    p = ca.SX.sym("p", law.n_params)
    G = ca.Function("G", [z, p], [law.casadi(z, p)])
    np.testing.assert_allclose(np.asarray(G(Z[0], law.params())).ravel(), ref[0], atol=TOL_CASADI)
    assert isinstance(law, ElasticLaw)


@pytest.mark.parametrize("structure", ["full", "per_joint", "shared"])
def test_casadi_mean_on_collected_elastic_data(elastic_data, structure):
    tr, te = elastic_data.train(), elastic_data.test()
    models = fit_sklearn(tr.X, tr.Y, FAST, structure, seed=0)
    law = GPLaw(export_sklearn(models, tr.X, tr.Y, FAST, structure), max_points=100)
    ref = sklearn_predict(models, structure, te.X)
    diff = np.abs(casadi_eval(law, te.X) - ref)
    assert np.all(diff <= rounding_bound(law, te.X)), diff.max()
    assert np.abs(law.numpy(te.X) - ref).max() <= TOL_CASADI  # same order as scikit-learn
    # and the GP is a good model of the truth (known answer: psi = K1 z + K2 z^3). A shared
    # kernel is a worse one (measured 3.9e-3 here): psi_j depends on z_j alone, which the
    # full GP's per-output lengthscales learn and one kernel for both outputs cannot
    rel = np.linalg.norm(ref - te.psi_true) / np.linalg.norm(te.psi_true)
    assert rel < (1e-2 if structure == "shared" else 1e-3)


@pytest.mark.parametrize("kernel", ["rbf", "matern32", "matern52"])
def test_jacobian_matches_finite_differences(kernel):
    X, Y, Z = smooth_data()
    law = fit_gp(X, Y, GPConfig(kernel=kernel, n_restarts=0), "full", max_points=50)
    z = ca.SX.sym("z", 2)
    J = ca.Function("J", [z], [ca.jacobian(law.casadi(z, ca.DM(law.params())), z)])
    # random points, an exact training input (Matern's r = 0) and z = 0 (masked slots' X)
    for z0 in [*Z[:5], X[3], np.zeros(2)]:
        Jc = np.asarray(J(z0))
        assert np.all(np.isfinite(Jc))
        Jfd = np.column_stack(
            [
                (law.numpy(z0 + FD_STEP * e) - law.numpy(z0 - FD_STEP * e)) / (2 * FD_STEP)
                for e in np.eye(2)
            ]
        )
        np.testing.assert_allclose(Jc, Jfd, rtol=0, atol=TOL_FD_REL * np.abs(Jc).max())


def test_retrain_changes_numbers_not_the_expression(elastic_data):
    tr = elastic_data.train()
    law = fit_gp(tr.X[:10], tr.Y[:10], FAST, "full", max_points=60)
    # a "solver" built once on symbolic parameters
    z = ca.SX.sym("z", 2)
    p = ca.SX.sym("p", law.n_params)
    solver_like = ca.Function("S", [z, p], [law.casadi(z, p)])
    bigger = law.with_data(tr.X, tr.Y)
    assert bigger.n_params == law.n_params and bigger.max_points == 60
    assert bigger.function() is law.function()
    assert bigger.n_points == len(tr) and law.n_points == 10
    Z = elastic_data.test().X[:20]
    got = np.vstack([np.asarray(solver_like(zz, bigger.params())).ravel() for zz in Z])
    assert np.all(np.abs(got - bigger.numpy(Z)) <= rounding_bound(bigger, Z))
    # masked slots are zero and change nothing: the CasADi expression with 60 slots (50 of
    # them masked) gives the numbers of the expression of the same data with 10 tight slots
    assert np.all(law.params()[10 * 2 : 60 * 2] == 0.0)
    tight = GPLaw(law.data, max_points=law.n_points)
    assert tight.max_points == 10 and tight.n_params < law.n_params
    diff = np.abs(casadi_eval(law, Z) - casadi_eval(tight, Z))
    assert np.all(diff <= rounding_bound(law, Z)), diff.max()
    with pytest.raises(ValueError, match="max_points"):
        law.with_data(np.zeros((61, 2)), np.zeros((61, 2)))


def test_fast_refit_equals_sklearn_on_the_same_data(elastic_data):
    tr = elastic_data.train()
    models = fit_sklearn(tr.X, tr.Y, FAST, "full", seed=0)
    law = GPLaw(export_sklearn(models, tr.X, tr.Y, FAST, "full"), max_points=120)
    again = law.with_data(tr.X, tr.Y)  # Cholesky with the fitted hyperparameters
    Z = elastic_data.test().X
    ref = sklearn_predict(models, "full", Z)
    # the dual weights come from another (equivalent) Cholesky call: same rounding scale
    assert np.all(np.abs(again.numpy(Z) - ref) <= 1e3 * rounding_bound(law, Z))
    np.testing.assert_allclose(again.numpy(Z), ref, rtol=0, atol=1e-6 * np.abs(ref).max())


def test_duplicated_and_collinear_points_still_fit():
    rng = np.random.default_rng(1)
    base = rng.uniform(-0.1, 0.1, (15, 2))
    law_true = build_robot().law
    # every point three times, plus points on a line (z2 = 2 z1) up to 1e-13 rad
    t = rng.uniform(-0.1, 0.1, 15)
    line = np.column_stack([t, 2 * t + 1e-13 * rng.normal(size=15)])
    X = np.vstack([base, base, base, line, line])
    Y = law_true.numpy(X)
    for structure in ("full", "per_joint"):
        law = fit_gp(X, Y, FAST, structure)
        assert np.all(law.data.noise >= FAST.noise_bounds[0] * (1 - 1e-12))
        pred = law.numpy(X)
        assert np.all(np.isfinite(pred))
        assert np.abs(pred - Y).max() < 1e-2 * np.abs(Y).max()
        # the fast refit on the same awkward data works too
        assert np.all(np.isfinite(law.with_data(X, Y).params()))


def test_refit_with_hyperparameter_optimisation(elastic_data):
    tr = elastic_data.train()
    law = fit_gp(
        tr.X[:10], tr.Y[:10], GPConfig(n_restarts=0, lengthscale=0.5), "per_joint", max_points=80
    )
    new = law.refit(tr.X, tr.Y, optimize=True, seed=3)
    assert new.n_params == law.n_params and new.function() is law.function()
    assert not np.allclose(new.data.lengthscales, law.data.lengthscales)
    # known answer: the search raises the marginal likelihood on the new data above that of
    # the old hyperparameters (it starts from them)
    fixed = law.with_data(tr.X, tr.Y)
    assert np.all(log_marginal_likelihood(new.data) >= log_marginal_likelihood(fixed.data) - 1e-8)
    # and our likelihood is scikit-learn's
    models = fit_sklearn(tr.X, tr.Y, FAST, "per_joint", seed=0)
    exp = export_sklearn(models, tr.X, tr.Y, FAST, "per_joint")
    np.testing.assert_allclose(
        log_marginal_likelihood(exp), [m.log_marginal_likelihood_value_ for m in models], rtol=1e-8
    )
    te = elastic_data.test()
    assert np.linalg.norm(new.numpy(te.X) - te.psi_true) < 1e-3 * np.linalg.norm(te.psi_true)


def test_model_file_round_trip(tmp_path, elastic_data):
    tr, te = elastic_data.train(), elastic_data.test()
    gp = fit_gp(tr.X, tr.Y, GPConfig(kernel="matern52", n_restarts=0), "full", max_points=120)
    gpj = fit_gp(tr.X, tr.Y, FAST, "per_joint", max_points=120)
    nn = fit_nn(tr.X, tr.Y, NNConfig(hidden=6, max_iter=300), "full")
    path = tmp_path / "m.h5"
    write_model(
        path,
        {"gp_full": gp, "gp_per_joint": gpj, "nn_full": nn},
        {"seed": 0},
        evaluation={"rmse": np.array([1.0, 2.0]), "note": "x"},
    )
    models, info = read_model(path)
    assert info["primary_structure"] == "full" and info["provenance"]["seed"] == 0
    assert info["evaluation"]["note"] == "x"
    for name, law in (("gp_full", gp), ("gp_per_joint", gpj), ("nn_full", nn)):
        back = models[name]
        np.testing.assert_allclose(back.numpy(te.X), law.numpy(te.X), rtol=0, atol=TOL_ROUND_TRIP)
        np.testing.assert_array_equal(back.params(), law.params())
        np.testing.assert_allclose(
            casadi_eval(back, te.X[:10]), casadi_eval(law, te.X[:10]), rtol=0, atol=TOL_ROUND_TRIP
        )
    # the short names, truncation and slot resizing
    assert load_law(path, "gp").data.structure == "full"
    small = load_law(path, "gp", n_points=10, max_points=200)
    assert small.n_points == 10 and small.max_points == 200
    np.testing.assert_array_equal(small.data.X, gp.data.X[:10])
    with pytest.raises(FileFormatError, match="no model 'svm'"):
        load_law(path, "svm")
    with pytest.raises(ValueError, match="GP models only"):
        load_law(path, "nn", n_points=3)
    assert [q.name for q in tmp_path.iterdir()] == ["m.h5"]


def test_model_file_errors(tmp_path, elastic_data):
    with pytest.raises(FileFormatError, match="file not found"):
        read_model(tmp_path / "none.h5")
    p = tmp_path / "m.h5"
    tr = elastic_data.train()
    write_model(p, {"gp_full": fit_gp(tr.X[:5], tr.Y[:5], FAST)})
    with h5py.File(p, "r+") as f:
        f.attrs["kind"] = "dataset"
    with pytest.raises(FileFormatError, match="found kind 'dataset', expected 'model'"):
        read_model(p)
    with h5py.File(p, "r+") as f:
        f.attrs["kind"] = "model"
        f.attrs["schema_version"] = 0
    with pytest.raises(FileFormatError, match="found schema_version 0, expected 2"):
        read_model(p)
    p.write_bytes(p.read_bytes()[:100])  # truncated
    with pytest.raises(FileFormatError, match="not a readable HDF5"):
        read_model(p)


def test_numpy_with_parameters_matches_the_expression(elastic_data):
    tr, te = elastic_data.train(), elastic_data.test()
    for kernel in ("rbf", "matern32"):
        law = fit_gp(
            tr.X[:12], tr.Y[:12], GPConfig(kernel=kernel, n_restarts=0), "full", max_points=60
        )
        new = law.with_data(tr.X, tr.Y)
        # the initial law evaluated with the retrained parameters is the retrained GP
        got = law.numpy_with(te.X, new.params())
        assert np.all(np.abs(got - new.numpy(te.X)) <= rounding_bound(new, te.X))
        assert np.all(np.abs(got - casadi_eval(new, te.X)) <= rounding_bound(new, te.X))
        with pytest.raises(ValueError, match="entries"):
            law.numpy_with(te.X, np.zeros(3))


# subset of regressors with every training input as inducing point is the full GP (the
# stable form through K_uu's Cholesky factor: measured 1e-9 relative on the study's rich
# model, 7e-7 on the harmonic-drive one, whose K is worse conditioned)
SOR_FULL_RTOL = 1e-5


def test_sparse_gp_with_all_points_is_the_full_gp(model_and_data):
    from flexjoint.learning.models import load_law

    model, _, _ = model_and_data
    law = load_law(model, "gp")
    Z = np.random.default_rng(3).uniform(-0.05, 0.05, (50, law.n))
    full = law.numpy(Z)
    same = law.sparse(law.n_points).numpy(Z)
    assert np.abs(same - full).max() <= SOR_FULL_RTOL * np.abs(full).max()
    small = load_law(model, "gp", sparse=4)
    assert small.n_points == 4 and small.max_points == 4  # the cost of a 4-point GP
    assert np.all(np.isfinite(small.numpy(Z)))


def test_inducing_points_spread_and_repeat(model_and_data):
    from flexjoint.learning.gp import inducing_subset
    from flexjoint.learning.models import load_law

    model, _, _ = model_and_data
    d = load_law(model, "gp").data
    a, b = inducing_subset(d, 6), inducing_subset(d, 6)
    np.testing.assert_array_equal(a, b)  # deterministic
    assert len(set(a.tolist())) == 6  # distinct training inputs
    with pytest.raises(ValueError, match="inducing points must be in"):
        inducing_subset(d, d.m + 1)


def test_sparse_config_rules(configs_dir):
    from flexjoint.config import ConfigError, load

    with pytest.raises(ConfigError, match="only law gp takes it"):
        load(configs_dir / "experiments/case1_nominal.yaml", ["scenario.predictor.sparse=5"])
    with pytest.raises(ConfigError, match="not with online learning"):
        load(configs_dir / "experiments/case2_online_gp.yaml", ["scenario.predictor.sparse=5"])


def test_predictor_structure_picks_the_model_files_gp(configs_dir, model_and_data):
    """scenario.predictor.structure loads that GP of the model file (the fixture stores only
    its primary, full one); a structure for a non-GP law is refused."""
    from flexjoint.config import ConfigError, load
    from flexjoint.experiments.simulate import predictor_law
    from flexjoint.model import build_robot

    model, _, _ = model_and_data
    cfg = load(
        configs_dir / "experiments/case1_offline_gp_rich.yaml",
        [f"scenario.predictor.model={model}", "scenario.predictor.structure=full"],
    )
    law = predictor_law(cfg, build_robot(cfg.robot))
    assert law.data.structure == "full"
    with pytest.raises(ConfigError, match="only law gp takes it"):
        load(configs_dir / "experiments/case1_nominal.yaml", ["scenario.predictor.structure=full"])


def test_a_shared_kernel_is_one_fit_and_one_kernel_row_in_the_expression():
    """structure shared: scikit-learn's multi-output fit (one kernel, each output normalised
    on its own) exported with the same hyperparameters in every output's row; the posterior
    variance equals scikit-learn's (latent part); the NMPC's expression evaluates the kernel
    once (half the exponentials of full at n = 2), with the same numbers; a refit keeps it
    shared; a shared model whose rows differ is refused."""
    import dataclasses

    from flexjoint.learning.gp_variance import gp_variance_numpy

    X, Y, Z = smooth_data()
    cfg = GPConfig(n_restarts=0, shared_kernel=True)
    law = fit_gp(X, Y, cfg, "full", max_points=64)  # (full + shared_kernel -> shared)
    d = law.data
    assert d.structure == "shared" and np.array_equal(d.lengthscales[0], d.lengthscales[1])
    models = fit_sklearn(X, Y, cfg, "shared", seed=0)
    assert len(models) == 1
    # one kernel matrix and one product, scikit-learn's order: bit for bit its prediction
    np.testing.assert_array_equal(law.numpy(Z), sklearn_predict(models, "shared", Z))
    factors = cholesky_factors(d)
    assert factors[0] is factors[1]  # one factor (the variance's single solve relies on it)
    _, std = models[0].predict(Z, return_std=True)  # (k, n): latent + label noise
    var = gp_variance_numpy(d, Z) + d.y_std**2 * d.noise
    np.testing.assert_allclose(var, std**2, rtol=0, atol=1e-9 * float(np.max(std**2)))
    # the expression: one exp per slot for both outputs (full: one per slot and output)
    full = fit_gp(X, Y, GPConfig(n_restarts=0), "full", max_points=64)

    def exps(g):
        F = g.function()
        return sum(1 for i in range(F.n_instructions()) if F.instruction_id(i) == ca.OP_EXP)

    assert exps(law) == 64 and exps(full) == 128
    np.testing.assert_allclose(casadi_eval(law, Z), law.numpy(Z), rtol=0, atol=TOL_CASADI)
    for again in (law.with_data(X[:30], Y[:30]), law.refit(X[:30], Y[:30], optimize=True)):
        assert again.data.structure == "shared" and again.n_params == law.n_params
        again.data.check()  # (the re-optimised kernel is one for both outputs too)
        np.testing.assert_allclose(casadi_eval(again, Z), again.numpy(Z), rtol=0, atol=TOL_CASADI)
    bad = dataclasses.replace(d, noise=np.array([d.noise[0], 2 * d.noise[0]]))
    with pytest.raises(ValueError, match="same hyperparameters for every output"):
        bad.check()
    with pytest.raises(ValueError, match="same hyperparameters for every output"):
        GPLaw(bad)


def test_a_shared_kernel_model_file_round_trip(tmp_path):
    """A shared GP written to a model file and read back: the same structure and numbers."""
    X, Y, Z = smooth_data()
    law = fit_gp(X, Y, GPConfig(n_restarts=0, shared_kernel=True), "full", max_points=64)
    path = tmp_path / "m.h5"
    write_model(path, {"gp_full": law}, {})
    back = load_law(path, "gp")
    assert back.data.structure == "shared"
    np.testing.assert_array_equal(back.numpy(Z), law.numpy(Z))


def test_a_shared_kernel_needs_a_full_gp(configs_dir):
    """shared_kernel with per_joint GPs only: refused, naming both fields."""
    from flexjoint.config import ConfigError
    from flexjoint.config.learning import load_train_config

    path = configs_dir / "learning" / "train.yaml"
    sets = ["train.gp.shared_kernel=true", "train.structure=per_joint"]
    with pytest.raises(ConfigError, match="shared_kernel.*train.structure|shared_kernel.*full"):
        load_train_config(path, [*sets, "train.compare_structures=false"])
    load_train_config(path, sets)  # (per_joint primary, full compared: the full one shares)
