"""Reliability II, second round: what the adversarial review of the CLI broke (one test per
class). Each user error exits with 2 and one line, before any work; nothing is left behind.
"""

import os
import shutil
import threading
import time

import h5py
import numpy as np
import pytest

# an input that used to take unbounded time or memory must now be refused at once: loading
# and checking a config takes well under this on the 2-core CI machine
REFUSED_WITHIN_S = 5.0


# ---- unbounded memory or time ---------------------------------------------------------------


def test_a_device_as_config_is_refused(cli, error_line, tmp_path):
    link = tmp_path / "zero.yaml"
    link.symlink_to("/dev/zero")  # its size is 0; reading it never ends
    t0 = time.perf_counter()
    assert "not a regular file" in error_line(cli("check-config", link))
    assert time.perf_counter() - t0 < REFUSED_WITHIN_S


def test_a_fifo_as_config_or_model_does_not_hang(cli, error_line, tiny_experiment, tmp_path):
    fifo = tmp_path / "f.yaml"
    os.mkfifo(fifo)
    # if the check were missing, open() would block: a writer thread unblocks it after the
    # test's limit so that a failure is an assertion, not a hung CI job
    unblock = threading.Timer(3 * REFUSED_WITHIN_S, lambda: open(fifo, "w").close())
    unblock.start()
    try:
        t0 = time.perf_counter()
        assert "not a regular file" in error_line(cli("check-config", fifo))
        line = error_line(
            cli(
                "check-config",
                tiny_experiment(scenario="online_gp"),
                "--set",
                f"scenario.predictor.model={fifo}",
            )
        )
        assert "not a regular file" in line
        assert time.perf_counter() - t0 < REFUSED_WITHIN_S
    finally:
        unblock.cancel()


@pytest.mark.parametrize(
    "item, words",
    [
        ("scenario.online.max_points=100000000", "must be <= 5000"),
        ("case.q_goal=[1e308, 1]", "must be <= 12.5664 rad"),
        ("sim.duration=1:30", "expected a number"),  # not YAML 1.1's base 60 (= 90 s)
        ("sim.seed=" + "9" * 5000, "unreadable YAML"),
    ],
)
def test_unbounded_values_are_refused(cli, error_line, tiny_experiment, item, words):
    cfg = tiny_experiment(scenario="online_gp" if "online" in item else "nominal")
    t0 = time.perf_counter()
    line = error_line(cli("check-config", cfg, "--set", item))
    assert words in line and time.perf_counter() - t0 < REFUSED_WITHIN_S


@pytest.mark.parametrize(
    "item, field",
    [
        ("collect.dt=1e-9", "collect.dt"),  # 1e9 steps: used to be OOM-killed
        ("collect.open_loop.amplitude=1e300", "collect.open_loop.amplitude"),
        ("collect.extreme.amplitude=1e6", "collect.extreme.amplitude"),
    ],
)
def test_collect_refuses_unbounded_runs(cli, error_line, configs_dir, tmp_path, item, field):
    line = error_line(
        cli(
            "collect",
            configs_dir / "learning/collect_small.yaml",
            "--out",
            tmp_path / "d.h5",
            "--set",
            item,
        )
    )
    assert field in line
    assert not (tmp_path / "d.h5").exists()


def test_a_diverging_collection_names_the_source(cli, error_line, tmp_path, configs_dir):
    """Within the bounds, a plant can still diverge (a huge pulse on a stiff joint at a coarse
    step): one line naming the source's amplitude, no dataset."""
    cfg = tmp_path / "c.yaml"
    cfg.write_text(
        "collect:\n  dt: 0.01\n  extreme: {n_points: 10, n_trajectories: 1, duration: 0.5, "
        "amplitude: 10000}\n  test: {n_trajectories: 0}\n"
    )
    r = cli("collect", cfg, "--out", tmp_path / "d.h5")
    if r.exit_code == 0:
        pytest.skip("this plant did not diverge under the pulse")
    assert "collect.extreme.amplitude" in error_line(r)
    assert not (tmp_path / "d.h5").exists()


@pytest.mark.parametrize(
    "args, words",
    [
        (["--n-intervals", "1000000"], "2000"),
        (["--tol", "1e300"], "tolerances must be in (0, 1] rad"),
    ],
)
def test_limits_options_are_bounded(cli, tiny_experiment, tmp_path, args, words):
    r = cli("limits", tiny_experiment(), "--out", tmp_path / "l.h5", *args)
    assert r.exit_code == 2 and words in r.output, r.output
    assert "Traceback" not in r.output and not (tmp_path / "l.h5").exists()


def test_limits_entry_in_a_study_is_bounded(cli, error_line, tmp_path, configs_dir):
    study = tmp_path / "study.yaml"
    study.write_text(
        f"results: out\nlimits:\n  - {{config: {configs_dir / 'experiments/case1_nominal.yaml'}"
        ", n_intervals: 100000000}\n"
    )
    assert "expected an integer in 4..2000" in error_line(cli("reproduce", study))


@pytest.mark.parametrize(
    "template, words",
    [
        ("{case:>1000000000}", "not a plain {axis} placeholder"),  # used to fill memory
        ("{case.__class__}", "not a plain {axis} placeholder"),  # attribute lookup
        ("{case!r}", "not a plain {axis} placeholder"),
    ],
)
def test_run_names_are_templates_not_code(cli, error_line, tmp_path, configs_dir, template, words):
    sweep = tmp_path / "sw.yaml"
    sweep.write_text(
        f"name: sw\nbase: {configs_dir / 'experiments/case1_nominal.yaml'}\n"
        f"run_name: '{template}'\naxes:\n  case: [{configs_dir / 'cases/case1.yaml'}]\n"
    )
    t0 = time.perf_counter()
    assert words in error_line(cli("sweep", sweep, "--out", tmp_path / "o"))
    assert time.perf_counter() - t0 < REFUSED_WITHIN_S


def test_digit_names_are_names(cli, tiny_experiment):
    """--set name=007 is the name '007' (not YAML's integer 7, not an error)."""
    r = cli("check-config", tiny_experiment(), "--set", "name=007")
    assert r.exit_code == 0 and "(007:" in r.stdout, r.output


# ---- tracebacks that became one line ----------------------------------------------------------


def test_a_long_output_name_is_refused_before_the_run(cli, error_line, tiny_experiment, tmp_path):
    too_long = tmp_path / ("a" * 300 + ".h5")
    assert "longer than 255 bytes" in error_line(
        cli("simulate", tiny_experiment(), "--out", too_long)
    )


def test_a_legal_long_output_name_is_written(cli, tiny_experiment, tmp_path):
    """A 253-character name is legal; the temporary name must not push it past 255."""
    out = tmp_path / ("a" * 250 + ".h5")
    r = cli("simulate", tiny_experiment(duration=0.04), "--out", out, "-q")
    assert r.exit_code == 0, r.output
    assert out.exists() and not list(tmp_path.glob(".*.tmp.h5"))


def test_a_scheduler_that_is_not_an_address(cli, error_line, tmp_path, configs_dir):
    line = error_line(
        cli(
            "sweep",
            configs_dir / "sweeps/quick.yaml",
            "--out",
            tmp_path / "s",
            "--scheduler",
            "nonsense",
        )
    )
    assert "not a scheduler address" in line


def test_training_on_data_of_another_robot(cli, error_line, model_and_data, tmp_path):
    _, data, train_cfg = model_and_data
    line = error_line(
        cli(
            "train",
            train_cfg,
            "--data",
            data,
            "--out",
            tmp_path / "m.h5",
            "--set",
            "robot.n_links=3",
        )
    )
    assert "2-joint data" in line and "3 links" in line
    assert not (tmp_path / "m.h5").exists()


def test_a_dataset_of_huge_finite_values_is_refused(cli, error_line, model_and_data, tmp_path):
    _, data, train_cfg = model_and_data
    bad = tmp_path / "huge.h5"
    shutil.copy(data, bad)
    with h5py.File(bad, "r+") as f:
        f["points/Y"][...] = 1e308  # finite, but the GP's algebra overflows to NaN
    line = error_line(cli("train", train_cfg, "--data", bad, "--out", tmp_path / "m.h5"))
    assert "/points/Y" in line and "not a deflection / torque dataset" in line


@pytest.mark.parametrize(
    "attr, value", [("jitter", np.nan), ("max_points", 10**12), ("noise_bounds", [1.0, -1.0])]
)
def test_gp_attributes_are_checked(
    cli, error_line, tiny_experiment, model_and_data, tmp_path, attr, value
):
    model, _, _ = model_and_data
    bad = tmp_path / "bad.h5"
    shutil.copy(model, bad)
    with h5py.File(bad, "r+") as f:
        f["models/gp_full"].attrs[attr] = value
    line = error_line(
        cli(
            "check-config",
            tiny_experiment(scenario="online_gp"),
            "--set",
            f"scenario.predictor.model={bad}",
        )
    )
    assert attr in line


def test_gravity_without_compensation_beyond_the_bound(cli, error_line, tiny_experiment):
    """1 Nm cannot hold case 1's q_d against ~9.7 Nm of gravity without the feedforward."""
    line = error_line(
        cli(
            "check-config",
            tiny_experiment(),
            "--set",
            "mpc.gravity_compensation=false",
            "--set",
            "mpc.u_max=1",
        )
    )
    assert "cannot be held" in line and "9.71" in line


# ---- the report: all or nothing ---------------------------------------------------------------


@pytest.mark.parametrize("damage", ["config", "metric", "short_q", "scalar_q"])
def test_a_damaged_run_file_is_skipped_and_the_report_is_whole(
    cli, tiny_experiment, tmp_path, damage
):
    res = tmp_path / "res"
    res.mkdir()
    for name in ("good", "bad"):
        assert (
            cli(
                "simulate",
                tiny_experiment(name=name, duration=0.04),
                "--out",
                res / f"{name}.h5",
                "-q",
            ).exit_code
            == 0
        )
    with h5py.File(res / "bad.h5", "r+") as f:
        if damage == "config":
            f.attrs["config"] = "{{{: x"
        elif damage == "metric":
            f["metrics"].attrs["final_error"] = "abc"
        else:
            q = f["trajectory/q"][()]
            del f["trajectory/q"]
            f["trajectory/q"] = q[:3] if damage == "short_q" else 1.0
    r = cli("report", res, "--out", tmp_path / "rep")
    assert r.exit_code == 0, r.output
    assert "skip" in r.output and "bad.h5" in r.output
    rows = (tmp_path / "rep" / "summary.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].endswith(",good.h5")  # the header and the good run


def test_a_failing_report_leaves_the_folder_as_it_was(tiny_experiment, tmp_path, monkeypatch):
    from flexjoint.report import make

    res, rep = tmp_path / "res", tmp_path / "rep"
    res.mkdir()
    rep.mkdir()
    (rep / "keep.txt").write_text("an earlier report")
    import flexjoint

    flexjoint.simulate(tiny_experiment(duration=0.04), out=res / "r.h5")

    def broken(*a, **k):
        raise RuntimeError("a figure failed halfway")

    monkeypatch.setattr(make, "write_tables", broken)  # after the figures were written
    with pytest.raises(RuntimeError):
        make.make_report(res, rep, echo=lambda s: None)
    assert sorted(p.name for p in rep.iterdir()) == ["keep.txt"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".rep.")]


# ---- the Python API -------------------------------------------------------------------------


def test_the_api_takes_paths_and_single_set_items(tiny_experiment):
    import flexjoint

    cfg = tiny_experiment()
    assert flexjoint.load(cfg, set="sim.duration=0.04").sim.duration == 0.04
    assert flexjoint.load(cfg).with_overrides(["sim.duration=0.06"]).sim.duration == 0.06
    res = flexjoint.simulate(str(cfg))
    assert res.trajectory.t.shape == (51,)
    with pytest.raises(TypeError, match="key.path=value"):
        flexjoint.load(cfg, set=[None])
    with pytest.raises(TypeError, match="Config or a config path"):
        flexjoint.simulate(42)


def test_metrics_agree_when_nothing_settles():
    """An error that is NaN or inf never counts as settled (it used to give 0 s)."""
    from flexjoint.experiments.metrics import settling_time

    t = np.linspace(0.0, 1.0, 11)
    assert np.isnan(settling_time(t, np.full(11, np.inf), 1e-3))
    assert np.isnan(settling_time(t, np.r_[np.ones(5), np.full(6, np.nan)], 1e-3))
    assert np.isnan(settling_time(t, np.zeros(11), np.inf))
    assert settling_time(t, np.r_[np.ones(5), np.zeros(6)], 1e-3) == pytest.approx(0.5)
