"""The CLI as a user runs it: simulate writes a complete result, errors write nothing.

The first two tests run the installed console script in a separate process (the real entry
point); the others run the CLI in process.
"""

import h5py
import numpy as np


def test_simulate_writes_result_with_provenance(tmp_path, tiny_experiment, flexjoint_process):
    cfg = tiny_experiment(duration=0.05)
    out = tmp_path / "run.h5"
    r = flexjoint_process("simulate", cfg, "--out", out, "--quiet")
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


def test_bad_config_exit_2_and_nothing_written(tmp_path, tiny_experiment, flexjoint_process):
    cfg = tiny_experiment()
    out = tmp_path / "run.h5"
    r = flexjoint_process("simulate", cfg, "--out", out, "--set", "mpc.horizon=-3", cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
    assert r.stderr.startswith("error: ")
    assert "mpc.horizon" in r.stderr and ">= 1" in r.stderr
    assert not out.exists() and list(tmp_path.glob("*.h5")) == []


def test_refuses_to_overwrite_other_config(tmp_path, tiny_experiment, cli, error_line):
    cfg = tiny_experiment(duration=0.04)
    out = tmp_path / "run.h5"
    r = cli("simulate", cfg, "--out", out, "-q")
    assert r.exit_code == 0, (r.stderr, r.exception)
    before = out.read_bytes()
    r = cli("simulate", cfg, "--out", out, "-q", "--set", "sim.seed=5")
    assert "--force" in error_line(r)
    assert out.read_bytes() == before
    r = cli("simulate", cfg, "--out", out, "-q", "--set", "sim.seed=5", "--force")
    assert r.exit_code == 0, (r.stderr, r.exception)


def test_check_config(configs_dir, cli):
    r = cli(
        "check-config",
        configs_dir / "experiments/case1_nominal.yaml",
        "--set",
        f"case={configs_dir / 'cases/case2.yaml'}",
        "--set",
        f"scenario={configs_dir / 'scenarios/wrong_stiffness.yaml'}",
    )
    assert r.exit_code == 0 and r.stdout.startswith("ok:")
