"""Config loading: valid files, overrides and one-line errors."""

import math

import pytest

from flexjoint.config import ConfigError, load
from flexjoint.config.files import parse_override


def test_default_experiment_loads(configs_dir):
    cfg = load(configs_dir / "experiments/case1_nominal.yaml")
    assert cfg.robot.n_links == 2
    assert cfg.robot.mass == (1.0, 1.0)  # scalar broadcast to n
    assert cfg.case.q_goal == pytest.approx((math.pi / 4, math.pi / 4))  # "pi/4" parsed
    assert cfg.mpc.horizon == 30 and cfg.sim.dt == 1e-3
    assert "horizon: 30" in cfg.text and len(cfg.digest) == 64


def test_override_changes_value_and_digest(configs_dir):
    base = load(configs_dir / "experiments/case1_nominal.yaml")
    cfg = load(configs_dir / "experiments/case1_nominal.yaml", ["mpc.horizon=20", "sim.seed=3"])
    assert cfg.mpc.horizon == 20 and cfg.sim.seed == 3
    assert cfg.digest != base.digest


@pytest.mark.parametrize(
    "override, field, words",
    [
        ("mpc.horizon=abc", "mpc.horizon", "integer"),
        ("mpc.horizn=3", "mpc.horizn", "did you mean horizon"),
        ("mpc.horizon=0", "mpc.horizon", ">= 1"),
        ("robot.mass=[1, 2, 3]", "robot.mass", "1 or 2 values"),
        ("mpc.lqr.Q=[1, 2]", "mpc.lqr.Q", "8"),
        ("mpc.lqr.R=[[1, 2], [3, 4]]", "mpc.lqr.R", "symmetric"),
        ("mpc.lqr.R=[0, 1]", "mpc.lqr.R", "positive definite"),
        ("sim.dt=.nan", "sim.dt", "finite"),
        ("mpc.solver=acados", "mpc.solver", "one of rti, ipopt"),
        ("mpc.horizon=2000", "mpc.horizon", "<= 500"),
        ("case.q_goal=pi/", "case.q_goal", "expression of pi"),
    ],
)
def test_override_errors_are_one_line(configs_dir, override, field, words):
    with pytest.raises(ConfigError) as e:
        load(configs_dir / "experiments/case1_nominal.yaml", [override])
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(f"--set {override}: {field}:")
    assert words in msg


def test_errors_name_the_included_file(tmp_path, configs_dir):
    bad_mpc = tmp_path / "mpc.yaml"
    bad_mpc.write_text("horizon: 30\nweights: {theta: -1}\n")
    exp = tmp_path / "exp.yaml"
    exp.write_text(f"robot: {configs_dir / 'robot/2r_table1.yaml'}\nmpc: mpc.yaml\n")
    with pytest.raises(ConfigError) as e:
        load(exp)
    assert str(e.value).startswith(f"{bad_mpc}: mpc.weights.theta: must be >= 0")


def test_horizon_longer_than_run(configs_dir):
    with pytest.raises(ConfigError, match="longer than the run"):
        load(configs_dir / "experiments/case1_nominal.yaml", ["sim.duration=0.01"])


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load(tmp_path / "nope.yaml")
    p = tmp_path / "broken.yaml"
    p.write_text("robot: [1, 2\n")
    with pytest.raises(ConfigError, match="unreadable YAML at line"):
        load(p)


def test_parse_override():
    assert parse_override("a.b=3") == ("a.b", 3)
    assert parse_override("a=[1, 2]") == ("a", [1, 2])
    with pytest.raises(ConfigError):
        parse_override("novalue")
