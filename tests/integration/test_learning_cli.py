"""collect -> train -> simulate with the GP inside the NMPC, offline and online, via the CLI.

The CLI runs in process (the ``cli`` fixture).
"""

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
COLLECT = CONFIGS / "learning/collect_small.yaml"
TRAIN = CONFIGS / "learning/train.yaml"


def ok(r):
    """A CLI result that succeeded: exit 0 and no exception escaped."""
    assert r.exit_code == 0 and r.exception is None, (r.stderr, r.exception)
    return r


@pytest.fixture(scope="module")
def model(tmp_path_factory, cli):
    d = tmp_path_factory.mktemp("learn")
    data, model = d / "data.h5", d / "model.h5"
    ok(
        cli(
            "collect", COLLECT, "--out", data, "-q",
            "--set", "collect.open_loop.n_points=12",
            "--set", "collect.test.n_trajectories=1",
        )
    )  # fmt: skip
    ok(
        cli(
            "train", TRAIN, "--data", data, "--out", model, "-q",
            "--set", "train.sizes=[6, 12]",
            "--set", "train.gp.n_restarts=0",
            "--set", "train.compare_structures=false",
        )
    )  # fmt: skip
    return model


def _exp(tmp_path, model, scenario, extra=""):
    p = tmp_path / f"{scenario}.yaml"
    p.write_text(
        f"name: tiny_{scenario}\n"
        f"robot: {CONFIGS / 'robot/2r_table1.yaml'}\n"
        f"mpc: {CONFIGS / 'mpc/report.yaml'}\n"
        f"case: {CONFIGS / 'cases/case1.yaml'}\n"
        f"scenario:\n  name: {scenario}\n  predictor: {{law: gp, model: {model}}}\n{extra}"
        f"sim: {{duration: 0.15, dt: 0.001, seed: 0}}\n"
    )
    return p


def test_offline_gp_in_the_nmpc(tmp_path, model, cli):
    out = tmp_path / "off.h5"
    exp = _exp(tmp_path, model, "offline_gp_small")
    ok(cli("simulate", exp, "--out", out, "-q", "--set", "mpc.jit=false"))
    with h5py.File(out) as f:
        m = f["metrics"].attrs
        assert m["n_solver_fail"] == 0
        # the GP on 12 points predicts the elastic torque along the run to well under 1 Nm
        assert m["psi_rmse"] < 1.0
        assert f.attrs["scenario"] == "offline_gp_small"


def test_online_gp_retrains_without_rebuild(tmp_path, model, cli, monkeypatch):
    import flexjoint.control
    from flexjoint.control.base import Controller
    from flexjoint.learning.models import load_law

    # the CLI runs in this process: watch the controller being built and given new parameters
    built, updates = [], []
    real_build, real_set = flexjoint.control.build_controller, Controller.set_params

    def build_and_keep(*args, **kwargs):
        built.append(real_build(*args, **kwargs))
        return built[-1]

    def record_set_params(self, p, theta_d=None):
        updates.append((self, np.size(p)))
        real_set(self, p, theta_d)

    monkeypatch.setattr(flexjoint.control, "build_controller", build_and_keep)
    monkeypatch.setattr(Controller, "set_params", record_set_params)
    online = (
        "  online: {enabled: true, retrains: 3, points_per_retrain: 5, start: 0.03, "
        "period: 0.03, max_points: 30}\n"
    )
    out = tmp_path / "on.h5"
    exp = _exp(tmp_path, model, "online_gp", online)
    ok(cli("simulate", exp, "--out", out, "-q", "--set", "mpc.jit=false"))
    # no rebuild: one controller for the whole run; each retrain hands it a parameter vector
    # of the size of the slots its CasADi model was built with (30 GP points)
    assert len(built) == 1
    ctrl = built[0]
    slots = ctrl.prob.F.size1_in(2)
    assert slots == load_law(model, "gp", max_points=30).n_params
    assert len(updates) == 3
    assert all(c is ctrl and n == slots for c, n in updates), (slots, updates)
    with h5py.File(out) as f:
        lg = f["learning"]
        sizes = lg["dataset_size"][()]
        np.testing.assert_array_equal(sizes, [12, 17, 22, 27])
        assert lg["test_rmse"].shape == (4, 2)
        assert lg["retrain_time_s"].shape == (3,)  # recorded; its speed is in `make bench`
        assert f["metrics"].attrs["n_solver_fail"] == 0


def test_learning_file_errors(tmp_path, model, cli, error_line):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"garbage")
    m, s, d = tmp_path / "m.h5", tmp_path / "s.h5", tmp_path / "d.h5"
    cases = [
        (["train", TRAIN, "--data", tmp_path / "none.h5", "--out", m], "file not found"),
        (["train", TRAIN, "--data", junk, "--out", m], "not a readable HDF5"),
        # a model file where a dataset is expected: the kind is checked
        (["train", TRAIN, "--data", model, "--out", m], "expected 'dataset'"),
        (
            ["simulate", _exp(tmp_path, tmp_path / "missing.h5", "offline_gp_small"), "--out", s],
            "file not found",
        ),
        (["simulate", _exp(tmp_path, junk, "offline_gp_rich"), "--out", s], "not a readable HDF5"),
        (["collect", COLLECT, "--out", d, "--set", "collect.open_loop.n_points=-1"], "n_points"),
    ]
    for args, words in cases:
        line = error_line(cli(*args))
        assert words in line, (args, line)
    assert sorted(p.name for p in tmp_path.glob("*.h5")) == ["junk.h5"]


def test_retrained_model_changes_the_run_digest(tmp_path, model, cli):
    """reproduce reuses a run only if its inputs are unchanged, the model file included."""
    from flexjoint.config import load
    from flexjoint.experiments.simulate import inputs_digest

    mine = tmp_path / "model.h5"
    shutil.copy(model, mine)
    cfg = load(_exp(tmp_path, mine, "offline_gp_small"))
    before = inputs_digest(cfg)
    assert inputs_digest(cfg) == before  # deterministic
    data = tmp_path / "d.h5"
    ok(
        cli(
            "collect", COLLECT, "--out", data, "-q",
            "--set", "collect.open_loop.n_points=8",
            "--set", "collect.test.n_trajectories=1",
        )
    )  # fmt: skip
    ok(
        cli(
            "train", TRAIN, "--data", data, "--out", mine, "-q", "--force",
            "--set", "train.sizes=[8]",
            "--set", "train.gp.n_restarts=0",
            "--set", "train.compare_structures=false",
        )
    )  # fmt: skip
    assert inputs_digest(cfg) != before  # same config text, new model: the run is redone
