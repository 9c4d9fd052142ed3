"""Learning configs: shipped files load, every problem is a one-line ConfigError."""

from __future__ import annotations

from pathlib import Path

import pytest

from flexjoint.config import ConfigError
from flexjoint.config.learning import load_collect_config, load_train_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "learning"


def test_shipped_collect_configs_load():
    small = load_collect_config(CONFIGS / "collect_small.yaml").section
    rich = load_collect_config(CONFIGS / "collect_rich.yaml").section
    assert small.open_loop.n_points == 20
    assert sum(s.n_points for s in small.sources.values()) == 20
    assert sum(s.n_points for s in rich.sources.values()) == 100
    assert rich.extreme.n_points > 0 and rich.exciting.n_points > 0
    # per-joint values are broadcast to n = 2
    assert rich.exciting.amplitude == (60.0, 60.0)
    # the two files share the held-out test set (same seed and test section)
    assert small.seed == rich.seed and small.test == rich.test


def test_shipped_train_config_loads():
    t = load_train_config(CONFIGS / "train.yaml").section
    assert t.size_list == [10, 20, 50, 100]
    assert t.structures == ["full", "per_joint"]
    assert t.gp.noise_bounds[0] > 0


def _write(tmp_path: Path, text: str, name: str = "c.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD = """
collect:
  open_loop: {n_points: 5, n_trajectories: 1, duration: 0.1}
  test: {n_trajectories: 1, duration: 0.1}
train:
  sizes: [5]
"""


@pytest.mark.parametrize(
    "text, field, words",
    [
        (
            "collect:\n  open_loop: {n_point: 5}\n",
            "collect.open_loop.n_point",
            "did you mean n_points",
        ),
        ("colect: {}\n", "colect", "unknown key"),
        ("collect:\n  dt: -1\n  open_loop: {n_points: 5}\n", "collect.dt", "must be >"),
        ("collect:\n  dt: abc\n  open_loop: {n_points: 5}\n", "collect.dt", "expected a number"),
        (
            "collect:\n  open_loop: {n_points: 5, amplitude: [1, 2, 3]}\n",
            "collect.open_loop.amplitude",
            "expected 1 or 2 values",
        ),
        (
            "collect:\n  sampling: evenly\n  open_loop: {n_points: 5}\n",
            "collect.sampling",
            "must be one of spread, random",
        ),
        ("collect:\n  open_loop: {n_points: 0}\n", "collect", "no training points"),
        (
            "collect:\n  open_loop: {n_points: 5000, n_trajectories: 1, duration: 1.0}\n",
            "collect.open_loop.n_points",
            "only 1000 samples",
        ),
        (
            "collect:\n  filter: {method: savgol, window: 6}\n  open_loop: {n_points: 5}\n",
            "collect.filter.window",
            "must be odd",
        ),
        (
            "collect:\n  filter: {method: savgol, window: 5, order: 5}\n"
            "  open_loop: {n_points: 5}\n",
            "collect.filter.order",
            "must be < window",
        ),
        (
            "collect:\n  exciting: {n_points: 5, f_min: 6, f_max: 5}\n",
            "collect.exciting.f_min",
            "must be <= f_max",
        ),
        (
            "collect:\n  q0_low: 1\n  q0_high: 0\n  open_loop: {n_points: 5}\n",
            "collect.q0_low",
            "above",
        ),
        (
            "collect:\n  noise: {thetadot: -0.1}\n  open_loop: {n_points: 5}\n",
            "collect.noise.thetadot",
            "must be >=",
        ),
        (
            "robot: {n_links: 2, mass: [1, 1, 1]}\ncollect:\n  open_loop: {n_points: 5}\n",
            "robot.mass",
            "expected 1 or 2 values",
        ),
        (
            "robot: {elastic: {law: gp}}\ncollect:\n  open_loop: {n_points: 5}\n",
            "robot.elastic.law",
            "analytic",
        ),
        ("train: {}\n", "collect", "missing required section"),
    ],
)
def test_bad_collect_configs(tmp_path, text, field, words):
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_collect_config(p)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(str(p)) and f": {field}:" in msg and words in msg, msg


@pytest.mark.parametrize(
    "text, field, words",
    [
        ("train: {sizes: [5.5]}\n", "train.sizes", "integers"),
        ("train: {sizes: [500], max_points: 200}\n", "train.sizes", "max_points"),
        ("train: {gp: {noise_bounds: [1.0, 1.0e-3]}}\n", "train.gp.noise_bounds", "above"),
        (
            "train: {gp: {noise_bounds: [1.0e-6]}}\n",
            "train.gp.noise_bounds",
            "expected [low, high]",
        ),
        ("train: {gp: {lengthscale: 1.0e5}}\n", "train.gp.lengthscale", "outside the bounds"),
        ("train: {gp: {kernel: linear}}\n", "train.gp.kernel", "rbf, matern32, matern52"),
        ("train: {nn: {activation: relu}}\n", "train.nn.activation", "tanh"),
        ("train: {structure: both}\n", "train.structure", "full, per_joint"),
        ("train: {nn: {hidden: 0}}\n", "train.nn.hidden", "must be >= 1"),
    ],
)
def test_bad_train_configs(tmp_path, text, field, words):
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_train_config(p)
    msg = str(e.value)
    assert "\n" not in msg and f": {field}:" in msg and words in msg, msg


def test_overrides_are_validated_and_named(tmp_path):
    p = _write(tmp_path, GOOD)
    c = load_collect_config(p, ["collect.seed=7", "collect.exciting.n_points=3"]).section
    assert c.seed == 7 and c.exciting.n_points == 3
    with pytest.raises(ConfigError) as e:
        load_collect_config(p, ["collect.dt=0"])
    assert str(e.value).startswith("--set collect.dt=0: collect.dt: must be > 0")
    with pytest.raises(ConfigError) as e:
        load_collect_config(p, ["mpc.horizon=3"])
    assert "unknown section" in str(e.value)


def test_robot_section_from_a_relative_path(tmp_path):
    (tmp_path / "robots").mkdir()
    _write(tmp_path / "robots", "robot:\n  n_links: 3\n  motor_inertia: 0.5\n", "r3.yaml")
    p = _write(tmp_path, "robot: robots/r3.yaml\n" + GOOD)
    loaded = load_collect_config(p)
    assert loaded.robot.n_links == 3 and loaded.robot.motor_inertia == (0.5,) * 3
    assert loaded.section.q0_low == (loaded.section.q0_low[0],) * 3
    # an error inside the included file names that file
    _write(tmp_path / "robots", "robot:\n  n_links: 3\n  mass: -1\n", "bad.yaml")
    p2 = _write(tmp_path, "robot: robots/bad.yaml\n" + GOOD, "c2.yaml")
    with pytest.raises(ConfigError) as e:
        load_collect_config(p2)
    assert str(e.value).startswith(str(tmp_path / "robots" / "bad.yaml"))


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_collect_config(tmp_path / "nope.yaml")
    p = _write(tmp_path, "collect: [1, 2\n")
    with pytest.raises(ConfigError, match="unreadable YAML"):
        load_collect_config(p)


def test_resolved_text_round_trips(tmp_path):
    p = _write(tmp_path, GOOD)
    a = load_collect_config(p)
    again = _write(tmp_path, a.text, "resolved.yaml")
    b = load_collect_config(again)
    assert a.section == b.section and a.robot == b.robot
