"""The CLI as a user runs it: simulate writes a complete result, errors write nothing."""

import subprocess
import sys

import h5py
import numpy as np


def flexjoint(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "flexjoint.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def test_simulate_writes_result_with_provenance(tmp_path, tiny_experiment):
    cfg = tiny_experiment(duration=0.05)
    out = tmp_path / "run.h5"
    r = flexjoint("simulate", str(cfg), "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    assert "final ||q - q_d||" in r.stdout and "real-time factor" in r.stdout
    with h5py.File(out) as f:
        for key in ("t", "q", "theta", "qdot", "thetadot", "tau", "tau_mpc", "q_d", "theta_d"):
            assert key in f["trajectory"]
        assert f["trajectory/q"].attrs["units"] == "rad"
        assert f["trajectory/q"].shape == (51, 2) and f["trajectory/tau"].shape == (50, 2)
        assert f["solver/solve_time"].shape == (50,)
        for key in (
            "config",
            "seed",
            "git_revision",
            "schema_version",
            "version_casadi",
            "config_digest",
        ):
            assert key in f.attrs
        assert "horizon: 30" in f.attrs["config"]
        assert np.isfinite(f["metrics"].attrs["final_error"])


def test_bad_config_exit_2_and_nothing_written(tmp_path, tiny_experiment):
    cfg = tiny_experiment()
    out = tmp_path / "run.h5"
    r = flexjoint("simulate", str(cfg), "--out", str(out), "--set", "mpc.horizon=-3")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
    assert "mpc.horizon" in r.stderr and ">= 1" in r.stderr
    assert not out.exists() and list(tmp_path.glob("*.h5")) == []


def test_refuses_to_overwrite_other_config(tmp_path, tiny_experiment):
    cfg = tiny_experiment(duration=0.04)
    out = tmp_path / "run.h5"
    assert flexjoint("simulate", str(cfg), "--out", str(out), "-q").returncode == 0
    before = out.read_bytes()
    r = flexjoint("simulate", str(cfg), "--out", str(out), "-q", "--set", "sim.seed=5")
    assert r.returncode == 2 and "--force" in r.stderr
    assert out.read_bytes() == before
    r = flexjoint("simulate", str(cfg), "--out", str(out), "-q", "--set", "sim.seed=5", "--force")
    assert r.returncode == 0


def test_check_config(configs_dir):
    r = flexjoint("check-config", str(configs_dir / "experiments/case2_wrong_stiffness.yaml"))
    assert r.returncode == 0 and r.stdout.startswith("ok:")
