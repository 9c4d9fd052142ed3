"""NN export: the CasADi network equals scikit-learn's predict; weights round trip."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from flexjoint.config.learning import NNConfig
from flexjoint.learning.models import read_model, write_model
from flexjoint.learning.nn import NNLaw, export_sklearn, fit_nn, fit_sklearn, sklearn_predict
from flexjoint.model.elastic import ElasticLaw

# A 10-unit tanh layer: sums of 10 terms of size ~1 in standardised units, times y_scale
# ~100 Nm: rounding ~1e-13 Nm between CasADi and numpy.
TOL_CASADI = 1e-10
TOL_NUMPY = 1e-12  # numpy follows scikit-learn's order of operations
TOL_ROUND_TRIP = 1e-12
FAST = NNConfig(hidden=10, max_iter=300)


def data(m=30, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-0.1, 0.1, (m, 2))
    Y = np.column_stack([1e3 * X[:, 0] + 1e2 * X[:, 0] ** 3, 1e3 * X[:, 1] + 30 * X[:, 0]])
    return X, Y, rng.uniform(-0.1, 0.1, (40, 2))


@pytest.mark.parametrize("structure", ["full", "per_joint"])
def test_casadi_network_equals_sklearn_predict(structure):
    X, Y, Z = data()
    models = fit_sklearn(X, Y, FAST, structure, seed=0)
    law = NNLaw(export_sklearn(models, structure, 2))
    ref = sklearn_predict(models, structure, Z)
    np.testing.assert_allclose(law.numpy(Z), ref, rtol=0, atol=TOL_NUMPY)
    got = np.asarray(law.function().map(len(Z))(Z.T, law.params())).T
    np.testing.assert_allclose(got, ref, rtol=0, atol=TOL_CASADI)
    z = ca.SX.sym("z", 2)
    p = ca.SX.sym("p", law.n_params)
    G = ca.Function("G", [z, p], [law.casadi(z, p)])
    np.testing.assert_allclose(np.asarray(G(Z[1], law.params())).ravel(), ref[1], atol=TOL_CASADI)
    assert isinstance(law, ElasticLaw) and law.n == 2
    # architecture: one hidden layer of 10 tanh units per network
    n_nets = 1 if structure == "full" else 2
    d = 2 if structure == "full" else 1
    assert law.n_params == n_nets * (2 * d + d * 10 + 10 + 10 * d + d + 2 * d)


def test_network_learns_the_elastic_law_roughly():
    X, Y, Z = data(m=60)
    law = fit_nn(X, Y, NNConfig(hidden=10, max_iter=2000), "full", seed=0)
    truth = np.column_stack([1e3 * Z[:, 0] + 1e2 * Z[:, 0] ** 3, 1e3 * Z[:, 1] + 30 * Z[:, 0]])
    assert np.linalg.norm(law.numpy(Z) - truth) < 0.05 * np.linalg.norm(truth)


def test_deterministic_in_seed():
    X, Y, Z = data()
    a = fit_nn(X, Y, FAST, "full", seed=4).params()
    b = fit_nn(X, Y, FAST, "full", seed=4).params()
    np.testing.assert_array_equal(a, b)
    # the seed is used: another one starts from other weights and ends elsewhere
    c = fit_nn(X, Y, FAST, "full", seed=5).params()
    assert c.shape == a.shape and not np.allclose(c, a)


def test_weights_round_trip(tmp_path):
    X, Y, Z = data()
    for structure in ("full", "per_joint"):
        law = fit_nn(X, Y, FAST, structure)
        p = tmp_path / f"{structure}.h5"
        write_model(p, {f"nn_{structure}": law})
        back = read_model(p)[0][f"nn_{structure}"]
        np.testing.assert_allclose(back.numpy(Z), law.numpy(Z), rtol=0, atol=TOL_ROUND_TRIP)
        np.testing.assert_array_equal(back.params(), law.params())
        assert back.data.structure == structure and back.hidden == 10
