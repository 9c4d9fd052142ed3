"""The collect and train jobs end to end on a tiny config in a temporary folder."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flexjoint.config import ConfigError
from flexjoint.io.h5 import FileFormatError
from flexjoint.learning.commands import collect, train
from flexjoint.learning.dataset_file import read_dataset
from flexjoint.learning.models import load_law, read_model
from flexjoint.model import build_robot

TINY = """
name: tiny
collect:
  seed: 3
  open_loop: {n_points: 6, n_trajectories: 1, duration: 0.2}
  exciting: {n_points: 6, n_trajectories: 1, duration: 0.2, amplitude: 60}
  extreme: {n_points: 4, n_trajectories: 1, duration: 0.2}
  test: {n_trajectories: 1, duration: 0.2, stride: 10}
train:
  sizes: [4, 16, 500]
  max_points: 500
  gp: {n_restarts: 0}
  nn: {hidden: 5, max_iter: 200}
"""
# the true law at the stored deflections vs the stored psi_true: the same law at the same
# points (no measurement noise in TINY, so z_measured = z_true), round-off only (measured 0)
PSI_TRUE_RTOL = 1e-12


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    d = tmp_path_factory.mktemp("job")
    cfg = d / "tiny.yaml"
    cfg.write_text(TINY)
    s_collect = collect(cfg, d / "data.h5", quiet=True)
    s_train = train(cfg, d / "data.h5", d / "model.h5", quiet=True)
    return d, cfg, s_collect, s_train


def test_collect_summary_and_file(job):
    d, _, s, _ = job
    assert s["counts"] == {"open_loop": 6, "exciting": 6, "extreme": 4, "test": 20}
    assert s["n_train"] == 16 and s["n_test"] == 20
    assert s["label_check"]["all"]["relative"] < 1e-12  # exact labels on the Euler plant
    json.dumps(s)  # JSON-friendly
    ds, prov = read_dataset(d / "data.h5")
    assert len(ds) == 36 and prov["seed"] == 3 and "open_loop" in prov["config"]
    assert prov["command"] == "collect" and prov["git_revision"]


def test_train_summary_and_model_file(job):
    d, _, _, s = job
    json.dumps(s)
    assert set(s["models"]) == {"gp_full", "nn_full", "gp_per_joint", "nn_per_joint"}
    # the table: sizes 4 and 16 for both structures; 500 > 16 points is skipped
    assert [(r["size"], r["structure"]) for r in s["table"]] == [
        (4, "full"),
        (4, "per_joint"),
        (16, "full"),
        (16, "per_joint"),
    ]
    models, info = read_model(d / "model.h5")
    ev = info["evaluation"]
    assert ev["err_gp_full"].shape == (20, 2) and list(ev["curve_size"]) == [4, 4, 16, 16]
    assert info["provenance"]["dataset"] == str(d / "data.h5")
    # the stored test set is the dataset's held-out test set, labelled by the true law
    np.testing.assert_array_equal(ev["test_X"], read_dataset(d / "data.h5")[0].test().X)
    np.testing.assert_allclose(
        ev["test_psi_true"], build_robot().law.numpy(ev["test_X"]), rtol=PSI_TRUE_RTOL, atol=0
    )
    # the stored errors are what the loaded model predicts
    gp = load_law(d / "model.h5", "gp")
    np.testing.assert_allclose(
        gp.numpy(ev["test_X"]) - ev["test_psi_true"], ev["err_gp_full"], rtol=0, atol=1e-12
    )
    assert gp.max_points == gp.n_points == 16  # tight slots; load_law(max_points=) resizes
    assert load_law(d / "model.h5", "gp", max_points=40).n_params > gp.n_params
    assert s["models"]["gp_full"]["relative"] < 0.05


def test_deterministic(job, tmp_path):
    d, cfg, _, _ = job
    collect(cfg, tmp_path / "again.h5", quiet=True)
    a, _ = read_dataset(d / "data.h5")
    b, _ = read_dataset(tmp_path / "again.h5")
    np.testing.assert_array_equal(a.X, b.X)
    np.testing.assert_array_equal(a.Y, b.Y)


def test_errors_write_nothing(job, tmp_path):
    d, cfg, _, _ = job
    with pytest.raises(ConfigError, match="collect.open_loop.n_points: must be >= 0"):
        collect(cfg, tmp_path / "x.h5", ["collect.open_loop.n_points=-1"], quiet=True)
    bad = tmp_path / "bad.h5"
    bad.write_text("not hdf5")
    with pytest.raises(FileFormatError, match="not a readable HDF5"):
        train(cfg, bad, tmp_path / "m.h5", quiet=True)
    with pytest.raises(FileFormatError, match="found kind 'model', expected 'dataset'"):
        train(cfg, d / "model.h5", tmp_path / "m.h5", quiet=True)
    with pytest.raises(FileFormatError, match="exceed train.max_points = 8"):
        train(
            cfg,
            d / "data.h5",
            tmp_path / "m.h5",
            ["train.max_points=8", "train.sizes=[4]"],
            quiet=True,
        )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.h5"]


def test_prints_a_table(job, tmp_path):
    from rich.console import Console

    d, cfg, _, _ = job
    con = Console(record=True, width=120)
    train(
        cfg,
        d / "data.h5",
        tmp_path / "m.h5",
        ["train.sizes=[4]", "train.compare_structures=false"],
        console=con,
    )
    text = con.export_text()
    assert "GP vs NN" in text and "GP RMSE" in text and "wrote" in text


def test_is_current(job, tmp_path):
    from flexjoint.learning.commands import is_current

    d, cfg, _, _ = job
    assert is_current(d / "data.h5", cfg, "dataset")
    assert is_current(d / "model.h5", cfg, "model", data=d / "data.h5")
    assert not is_current(d / "data.h5", cfg, "dataset", overrides=["collect.seed=4"])
    assert not is_current(tmp_path / "missing.h5", cfg, "dataset")
    assert not is_current(d / "model.h5", cfg, "dataset")  # wrong kind
    # a dataset re-collected from another config makes the model stale
    other = tmp_path / "other.h5"
    collect(cfg, other, ["collect.seed=9"], quiet=True)
    assert not is_current(d / "model.h5", cfg, "model", data=other)
