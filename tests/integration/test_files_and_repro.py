"""Files: atomic writes, interrupted runs, schema checks; reproducibility."""

import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from flexjoint.config import load
from flexjoint.experiments.results import ResultFileError, read_run, write_run
from flexjoint.experiments.simulate import run


def test_same_config_same_numbers(configs_dir):
    cfg = load(configs_dir / "experiments/case2_wrong_stiffness.yaml", ["sim.duration=0.08"])
    a, b = run(cfg), run(cfg)
    for key in ("q", "theta", "qdot", "thetadot", "tau", "tau_mpc"):
        np.testing.assert_array_equal(getattr(a.trajectory, key), getattr(b.trajectory, key))
    np.testing.assert_array_equal(a.solver.iterations, b.solver.iterations)
    np.testing.assert_array_equal(a.solver.status, b.solver.status)
    assert a.provenance["config"] == b.provenance["config"]
    assert a.provenance["seed"] == b.provenance["seed"] == 0


def test_round_trip_and_schema_check(configs_dir, tmp_path):
    res = run(load(configs_dir / "experiments/case1_nominal.yaml", ["sim.duration=0.03"]))
    p = write_run(tmp_path / "r.h5", res)
    back = read_run(p)
    np.testing.assert_array_equal(back.trajectory.q, res.trajectory.q)
    assert back.metrics["final_error"] == res.metrics["final_error"]
    with h5py.File(p, "a") as f:
        f.attrs["schema_version"] = 99
    with pytest.raises(ResultFileError, match="found schema_version 99, expected 2"):
        read_run(p)
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(ResultFileError, match="not a readable HDF5"):
        read_run(junk)
    with pytest.raises(ResultFileError, match="file not found"):
        read_run(tmp_path / "missing.h5")


def test_failed_write_leaves_earlier_result(configs_dir, tmp_path):
    res = run(load(configs_dir / "experiments/case1_nominal.yaml", ["sim.duration=0.03"]))
    p = write_run(tmp_path / "r.h5", res)
    before = p.read_bytes()
    res.metrics["bad"] = object()  # h5py cannot store this: the write fails midway
    with pytest.raises(TypeError):
        write_run(p, res)
    assert p.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["r.h5"]  # no temp file left


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_killed_run_leaves_no_partial_file(tiny_experiment, tmp_path, sig):
    cfg = tiny_experiment(name="long", duration=60.0)
    out = tmp_path / "long.h5"
    # an earlier, finished result of a short run sits under the final name
    short = tiny_experiment(name="short", duration=0.03)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "flexjoint.cli",
            "simulate",
            str(short),
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    before = out.read_bytes()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "flexjoint.cli",
            "simulate",
            str(cfg),
            "--out",
            str(out),
            "--quiet",
            "--force",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(6.0)  # well into the closed loop (building takes ~2 s)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert out.read_bytes() == before  # the earlier result is intact, nothing partial
    assert read_run(out).trajectory.t.size == 31
    if sig == signal.SIGINT:
        assert proc.returncode == 130
        assert "interrupted" in err and "Traceback" not in err
