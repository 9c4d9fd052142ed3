"""Elastic laws of real joints and the prior + residual GP: known answers."""

import numpy as np
import pytest
from scipy.optimize import brentq

from flexjoint.config import ConfigError, load
from flexjoint.model import build_robot
from flexjoint.model.elastic import BacklashLaw, CubicLaw, HarmonicDriveLaw
from flexjoint.model.laws import law_from_parameters, law_parameters

HD = HarmonicDriveLaw((550.0, 550.0), (880.0, 880.0), (1e3, 1e3), (20.0, 20.0), (70.0, 70.0))
LAWS = {
    "cubic": CubicLaw((1e3, 1e3), (1e2, 1e2)),
    "hardening": CubicLaw((1e3, 1e3), (1.5e5, 1.5e5), name="hardening"),
    "harmonic_drive": HD,
    "backlash": BacklashLaw((1e3, 1e3), (1e-3, 1e-3), (1.0, 1.0)),
}
# central differences of step h on these laws (curvature ~ K / w, w >= 1e-4 rad): error
# ~ h^2 |psi'''| / 6 << FD_TOL relative to the stiffness
FD_STEP = 1e-7
FD_TOL = 1e-5
INVERSE_TOL = 1e-12  # [rad] the inverse against a bracketing root finder
Z = np.linspace(-0.3, 0.3, 1201)  # beyond every break (z2 = 0.093 rad of the harmonic drive)


@pytest.mark.parametrize("name", LAWS)
def test_value_derivative_inverse(name):
    law = LAWS[name]
    z = np.column_stack([Z, -0.5 * Z])
    psi = law.numpy(z)
    np.testing.assert_allclose(law.numpy(-z), -psi, atol=1e-12)  # odd
    fd = (law.numpy(z + FD_STEP) - law.numpy(z - FD_STEP)) / (2 * FD_STEP)
    k = law.derivative(z)
    np.testing.assert_allclose(fd, k, rtol=FD_TOL, atol=FD_TOL * np.abs(k).max())
    assert np.all(k > 0)  # strictly increasing: the inverse exists
    for tau in (-90.0, -15.0, -0.3, 0.0, 1e-4, 7.0, 45.0, 95.0):
        got = law.invert(np.array([tau, tau / 2]))
        for i in range(2):
            ref = brentq(
                lambda s, i=i, tau=tau: law.numpy(np.eye(2)[i] * s)[i] - [tau, tau / 2][i],
                -1.0,
                1.0,
                xtol=1e-15,
            )
            assert abs(got[i] - ref) <= INVERSE_TOL


def test_casadi_equals_numpy():
    import casadi as ca

    zs = ca.SX.sym("z", 2)
    for law in LAWS.values():
        f = ca.Function("f", [zs], [law.casadi(zs)])
        for zz in (np.array([0.01, -0.2]), np.array([0.0364, 0.0932]), np.array([-1e-3, 2e-3])):
            np.testing.assert_allclose(
                np.asarray(f(zz)).ravel(), law.numpy(zz), rtol=1e-14, atol=1e-12
            )


def test_harmonic_drive_segments_and_smoothness():
    """Slopes k1, k2, k3 away from the breaks; the slope is continuous through them (C1:
    it changes over a few smoothing widths, no jump)."""
    z1, z2 = HD.breaks
    np.testing.assert_allclose(z1, 20 / 550)
    np.testing.assert_allclose(z2, 20 / 550 + 50 / 880)
    k = lambda s: HD.derivative(np.array([s, 0.0]))[0]  # noqa: E731
    assert k(0.3 * z1[0]) == pytest.approx(550, rel=1e-3)
    assert k(0.5 * (z1[0] + z2[0])) == pytest.approx(880, rel=1e-3)
    assert k(2 * z2[0]) == pytest.approx(1000, rel=1e-3)
    s = np.linspace(z1[0] - 1e-3, z1[0] + 1e-3, 20001)
    slope = HD.derivative(np.column_stack([s, s]))[:, 0]
    assert np.max(np.abs(np.diff(slope))) < 0.05  # Nm/rad per 0.1 urad: no jump
    # the torque at the breaks is the catalogue's, up to the smoothing
    assert HD.numpy(np.array([z2[0], 0.0]))[0] == pytest.approx(70.0, rel=0.02)


def test_backlash_dead_zone():
    law = LAWS["backlash"]
    inside = law.derivative(np.array([[0.0, 0.0]]))[0, 0]
    outside = law.derivative(np.array([[3e-3, 3e-3]]))[0, 0]
    assert inside < 5.0 and outside == pytest.approx(1000, rel=1e-3)
    # a tiny torque moves the equilibrium across the dead zone
    assert abs(law.invert(np.array([0.5, 0.0]))[0]) > 0.3e-3


def test_parameters_round_trip():
    for law in LAWS.values():
        assert law_from_parameters(law_parameters(law)) == law


def test_law_config_defaults_and_errors(tmp_path, configs_dir):
    cfg = load(configs_dir / "experiments/hd_base.yaml")
    e = cfg.robot.elastic
    assert (e.law, e.k1, e.k2, e.k3, e.t1, e.t2) == (
        "harmonic_drive",
        (550.0,) * 2,
        (880.0,) * 2,
        (1e3,) * 2,
        (20.0,) * 2,
        (70.0,) * 2,
    )
    with pytest.raises(ConfigError, match="robot.elastic.t1: not a parameter of law cubic"):
        load(configs_dir / "experiments/case1_nominal.yaml", ["robot.elastic.t1=3"])
    with pytest.raises(ConfigError, match="t1 = 80 Nm must be below t2 = 70 Nm"):
        load(configs_dir / "experiments/hd_base.yaml", ["robot.elastic.t1=80"])
    # a field the robot file sets keeps its value when the law changes (Table 1's k2 = 100)
    hard = load(configs_dir / "experiments/case1_nominal.yaml", ["robot.elastic.law=hardening"])
    assert hard.robot.elastic.k2 == (100.0, 100.0)
    # a field nobody sets takes the law's default, and the resolved text records it
    hd = load(
        configs_dir / "experiments/case1_nominal.yaml",
        [
            "robot.elastic.law=harmonic_drive",
            "robot.elastic.k1=[550,550]",
            "robot.elastic.k2=[880,880]",
        ],
    )
    assert hd.robot.elastic.t2 == (70.0, 70.0)
    assert "t2:" in hd.text


def test_equilibrium_with_the_harmonic_drive(configs_dir):
    """theta_d holds the link: g(q_d) + psi(q_d - theta_d) = 0 at rest (eq. 41), with the
    true law's larger deflection than the rated linear prior believes."""
    robot = build_robot(load(configs_dir / "experiments/hd_base.yaml").robot)
    q_d = np.array([np.pi / 4, np.pi / 4])
    x = robot.rest_state(q_d)
    np.testing.assert_allclose(robot.xdot(x, robot.gravity(q_d)), 0.0, atol=1e-9)
    z = q_d - robot.theta_d(q_d)
    g = robot.gravity(q_d)
    assert abs(z[0]) == pytest.approx(abs(g[0]) / 550, rel=0.02)  # first segment: ~K1
    assert abs(z[0]) > 1.7 * abs(g[0]) / 1000  # the prior's deflection is 45 % too small


# ---- prior + residual GP ------------------------------------------------------------------

# the CasADi export and numpy sum in different orders: round-off of |psi| ~ 100 Nm
EXPORT_TOL = 1e-9


@pytest.fixture(scope="module")
def residual_gp():
    from flexjoint.config.learning import GPConfig
    from flexjoint.learning.gp_law import fit_gp
    from flexjoint.learning.gp_sklearn import fit_sklearn, sklearn_predict

    rng = np.random.default_rng(3)
    X = rng.uniform(-0.15, 0.15, (40, 2))
    Y = HD.numpy(X)
    prior = CubicLaw((1e3, 1e3), (0.0, 0.0))
    cfg = GPConfig(n_restarts=0)
    law = fit_gp(X, Y, cfg, "full", seed=0, prior=prior)
    models = fit_sklearn(X, Y - prior.numpy(X), cfg, "full", 0)
    return law, prior, models, X, Y, sklearn_predict


def test_prior_plus_residual_export_equals_numpy_and_sklearn(residual_gp):
    import casadi as ca

    law, prior, models, X, Y, sklearn_predict = residual_gp
    Zq = np.random.default_rng(4).uniform(-0.2, 0.2, (50, 2))
    ref = prior.numpy(Zq) + sklearn_predict(models, "full", Zq)
    zs = ca.SX.sym("z", 2)
    f = ca.Function("f", [zs], [law.casadi(zs)])
    got = np.vstack([np.asarray(f(z)).ravel() for z in Zq])
    np.testing.assert_allclose(got, ref, rtol=0, atol=EXPORT_TOL * np.abs(ref).max())
    np.testing.assert_allclose(law.numpy(Zq), ref, rtol=0, atol=EXPORT_TOL * np.abs(ref).max())
    np.testing.assert_allclose(law.Y, Y, atol=1e-12)  # labels come back with the prior


def test_zero_data_residual_gp_is_the_prior_exactly(residual_gp):
    import casadi as ca

    law, prior, *_ = residual_gp
    empty = law.first(0)
    Zq = np.random.default_rng(5).uniform(-0.3, 0.3, (30, 2))
    np.testing.assert_array_equal(empty.numpy(Zq), prior.numpy(Zq))
    zs = ca.SX.sym("z", 2)
    p = ca.SX.sym("p", empty.n_params)
    f = ca.Function("f", [zs, p], [empty.casadi(zs, p)])
    g = ca.Function("g", [zs], [prior.casadi(zs)])
    for z in Zq[:5]:
        np.testing.assert_array_equal(np.asarray(f(z, empty.params())), np.asarray(g(z)))
    assert empty.n_params == law.n_params  # same slots: a solver built on it takes retrains


def test_residual_gp_file_round_trip(residual_gp, tmp_path):
    from flexjoint.learning.models import load_law, write_model

    law, prior, *_ = residual_gp
    write_model(tmp_path / "m.h5", {"gp_full": law})
    back = load_law(tmp_path / "m.h5", "gp")
    assert back.prior == prior
    Zq = np.random.default_rng(6).uniform(-0.2, 0.2, (10, 2))
    np.testing.assert_array_equal(back.numpy(Zq), law.numpy(Zq))
    assert load_law(tmp_path / "m.h5", "gp", n_points=0).n_points == 0


def test_oracle_predictor_is_the_nominal_closed_loop_bit_for_bit(configs_dir):
    """A predictor that names the plant's own law gives the very same closed loop as no
    predictor (the nominal scenario)."""
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments/hd_base.yaml"
    sets = ["sim.duration=0.06", f"scenario={configs_dir / 'scenarios/hd_oracle.yaml'}"]
    nominal = run(load(base, sets))
    oracle = run(load(base, [*sets, "scenario.predictor.law=harmonic_drive"]))
    for key in ("q", "theta", "tau"):
        np.testing.assert_array_equal(
            getattr(oracle.trajectory, key), getattr(nominal.trajectory, key)
        )
