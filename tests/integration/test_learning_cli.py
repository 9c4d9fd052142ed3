"""collect -> train -> simulate with the GP inside the NMPC, offline and online, via the CLI."""

import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
RETRAIN_TARGET_S = 0.05  # issue 6: <= 50 ms per retrain (100 points, no hyperparameter search)


def fj(*args):
    return subprocess.run(
        [sys.executable, "-m", "flexjoint.cli", *args], capture_output=True, text=True, timeout=600
    )


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    d = tmp_path_factory.mktemp("learn")
    data, model = d / "data.h5", d / "model.h5"
    r = fj(
        "collect",
        str(CONFIGS / "learning/collect_small.yaml"),
        "--out",
        str(data),
        "-q",
        "--set",
        "collect.open_loop.n_points=12",
        "--set",
        "collect.test.n_trajectories=1",
    )
    assert r.returncode == 0, r.stderr
    r = fj(
        "train",
        str(CONFIGS / "learning/train.yaml"),
        "--data",
        str(data),
        "--out",
        str(model),
        "-q",
        "--set",
        "train.sizes=[6, 12]",
        "--set",
        "train.gp.n_restarts=0",
        "--set",
        "train.compare_structures=false",
    )
    assert r.returncode == 0, r.stderr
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


def test_offline_gp_in_the_nmpc(tmp_path, model):
    out = tmp_path / "off.h5"
    r = fj(
        "simulate",
        str(_exp(tmp_path, model, "offline_gp_small")),
        "--out",
        str(out),
        "-q",
        "--set",
        "mpc.jit=false",
    )
    assert r.returncode == 0, r.stderr
    with h5py.File(out) as f:
        m = f["metrics"].attrs
        assert m["n_solver_fail"] == 0
        # the GP on 12 points predicts the elastic torque along the run to well under 1 Nm
        assert m["psi_rmse"] < 1.0
        assert f.attrs["scenario"] == "offline_gp_small"


def test_online_gp_retrains_without_rebuild(tmp_path, model):
    online = (
        "  online: {enabled: true, retrains: 3, points_per_retrain: 5, start: 0.03, "
        "period: 0.03, max_points: 30}\n"
    )
    out = tmp_path / "on.h5"
    r = fj(
        "simulate",
        str(_exp(tmp_path, model, "online_gp", online)),
        "--out",
        str(out),
        "-q",
        "--set",
        "mpc.jit=false",
    )
    assert r.returncode == 0, r.stderr
    with h5py.File(out) as f:
        lg = f["learning"]
        sizes = lg["dataset_size"][()]
        np.testing.assert_array_equal(sizes, [12, 17, 22, 27])
        assert lg["test_rmse"].shape == (4, 2)
        assert np.all(lg["retrain_time_s"][()] < RETRAIN_TARGET_S)
        assert f["metrics"].attrs["n_solver_fail"] == 0


def test_learning_file_errors(tmp_path, model):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"garbage")
    cases = [
        (
            [
                "train",
                str(CONFIGS / "learning/train.yaml"),
                "--data",
                str(tmp_path / "none.h5"),
                "--out",
                str(tmp_path / "m.h5"),
            ],
            "file not found",
        ),
        (
            [
                "train",
                str(CONFIGS / "learning/train.yaml"),
                "--data",
                str(junk),
                "--out",
                str(tmp_path / "m.h5"),
            ],
            "not a readable HDF5",
        ),
        # a model file where a dataset is expected: the kind is checked
        (
            [
                "train",
                str(CONFIGS / "learning/train.yaml"),
                "--data",
                str(model),
                "--out",
                str(tmp_path / "m.h5"),
            ],
            "expected 'dataset'",
        ),
        (
            [
                "simulate",
                str(_exp(tmp_path, tmp_path / "missing.h5", "offline_gp_small")),
                "--out",
                str(tmp_path / "s.h5"),
            ],
            "file not found",
        ),
        (
            [
                "simulate",
                str(_exp(tmp_path, junk, "offline_gp_rich")),
                "--out",
                str(tmp_path / "s.h5"),
            ],
            "not a readable HDF5",
        ),
        (
            [
                "collect",
                str(CONFIGS / "learning/collect_small.yaml"),
                "--out",
                str(tmp_path / "d.h5"),
                "--set",
                "collect.open_loop.n_points=-1",
            ],
            "n_points",
        ),
    ]
    for args, words in cases:
        r = fj(*args)
        assert r.returncode == 2, (args, r.stderr)
        line = r.stderr.strip()
        assert line.startswith("error: ") and "\n" not in line and words in line, line
    assert sorted(p.name for p in tmp_path.glob("*.h5")) == ["junk.h5"]


def test_retrained_model_changes_the_run_digest(tmp_path, model):
    """reproduce reuses a run only if its inputs are unchanged, the model file included."""
    import shutil

    from flexjoint.config import load
    from flexjoint.experiments.simulate import inputs_digest

    mine = tmp_path / "model.h5"
    shutil.copy(model, mine)
    cfg = load(_exp(tmp_path, mine, "offline_gp_small"))
    before = inputs_digest(cfg)
    assert inputs_digest(cfg) == before  # deterministic
    data = tmp_path / "d.h5"
    assert (
        fj(
            "collect",
            str(CONFIGS / "learning/collect_small.yaml"),
            "--out",
            str(data),
            "-q",
            "--set",
            "collect.open_loop.n_points=8",
            "--set",
            "collect.test.n_trajectories=1",
        ).returncode
        == 0
    )
    r = fj(
        "train",
        str(CONFIGS / "learning/train.yaml"),
        "--data",
        str(data),
        "--out",
        str(mine),
        "-q",
        "--force",
        "--set",
        "train.sizes=[8]",
        "--set",
        "train.gp.n_restarts=0",
        "--set",
        "train.compare_structures=false",
    )
    assert r.returncode == 0, r.stderr
    assert inputs_digest(cfg) != before  # same config text, new model: the run is redone
