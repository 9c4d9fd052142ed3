"""Reliability II: what an adversarial user broke, one test (or more) per class of defect.

Each user error must exit with 2 and one line naming the file or --set item, the field and
what is allowed, before any work; nothing is written or damaged. A valid input that fails at
run time (a diverging plant) runs and records the failure in a valid file.
"""

import os
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest

from flexjoint.config import ConfigError, load
from flexjoint.experiments.results import read_run, write_run
from flexjoint.experiments.simulate import run
from flexjoint.io.h5 import OutputError, atomic_h5, clean_stale_temporaries

# a user error is found before the closed loop starts: building the robot and the problem
# takes well under this on the 2-core CI machine (a 1 s closed loop alone takes about 1 s)
BEFORE_ANY_WORK_S = 1.5


def _no_h5_under(folder):
    return not any(p.suffix == ".h5" for p in folder.rglob("*"))


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


# ---- 1. a corrupt compile cache -----------------------------------------------------------

_RUN_TINY = textwrap.dedent("""
    import sys, flexjoint
    cfg = flexjoint.load(sys.argv[1], set=["sim.duration=0.03"])
    res = flexjoint.simulate(cfg)
    print(all(res.solver.jit_used.values()), res.solver.jit_error)
""")


def test_truncated_cached_library_is_compiled_again(tiny_experiment, tmp_path):
    cache = tmp_path / "cache"
    env = {**os.environ, "FLEXJOINT_CACHE": str(cache)}
    cfg = tiny_experiment()
    first = subprocess.run(
        [sys.executable, "-c", _RUN_TINY, str(cfg)], env=env, capture_output=True, text=True
    )
    assert first.returncode == 0, first.stderr
    if not first.stdout.startswith("True"):
        pytest.skip(f"no C compiler here: {first.stdout}")
    libs = sorted(cache.glob("*.so"))  # rti_lin, rti_grad and (since stop 37: each step's
    # QP check in C with mpc.jit) the condensing kernel's library
    assert len(libs) == 3 and all(lib.with_name(lib.name + ".sha256").exists() for lib in libs)
    for lib in libs:  # a library cut off mid-write (it used to give a Bus error on load)
        data = lib.read_bytes()
        lib.write_bytes(data[:1024])
    again = subprocess.run(
        [sys.executable, "-c", _RUN_TINY, str(cfg)], env=env, capture_output=True, text=True
    )
    assert again.returncode == 0, again.stderr
    assert again.stdout.startswith("True")
    assert all(lib.stat().st_size == len(data) or lib.stat().st_size > 1024 for lib in libs)


def test_a_killed_compilation_leaves_no_litter(tiny_experiment, tmp_path):
    from flexjoint.control.functions import compiled

    cache = tmp_path / "cache"
    cache.mkdir()
    dead = _dead_pid()
    litter = [cache / f".{dead}-rti_lin.c", cache / f".{dead}-rti_lin_0123.so.tmp"]
    for p in litter:
        p.write_text("half")
    import casadi as ca

    x = ca.SX.sym("x")
    os.environ["FLEXJOINT_CACHE"] = str(cache)
    try:
        compiled(ca.Function("litter_test", [x], [2 * x]))
    finally:
        del os.environ["FLEXJOINT_CACHE"]
    assert not any(p.exists() for p in litter)
    assert not [p for p in cache.iterdir() if p.name.startswith(".")]


# ---- 2. unwritable outputs are refused before the work --------------------------------------


@pytest.mark.parametrize("where", ["under_a_file", "proc", "a_directory"])
def test_unwritable_run_output(cli, error_line, tiny_experiment, tmp_path, where):
    cfg = tiny_experiment(duration=1.0)
    (tmp_path / "plain").write_text("x")
    (tmp_path / "dir.h5").mkdir()
    out = {
        "under_a_file": tmp_path / "plain" / "r.h5",
        "proc": "/proc/flexjoint_r.h5",
        "a_directory": tmp_path / "dir.h5",
    }[where]
    t0 = time.perf_counter()
    line = error_line(cli("simulate", cfg, "--out", out, "--force", "-q"))
    assert time.perf_counter() - t0 < BEFORE_ANY_WORK_S
    assert str(out) in line


def test_unwritable_report_and_study_outputs(cli, error_line, tiny_experiment, tmp_path):
    res = tmp_path / "res"
    write_run(res / "a.h5", run(load(tiny_experiment(duration=0.03))))
    (tmp_path / "rep").write_text("a file")
    assert "is not a directory" in error_line(cli("report", res, "--out", tmp_path / "rep"))
    study = tmp_path / "study.yaml"
    (tmp_path / "results_file").write_text("x")
    study.write_text(f"results: results_file\nexperiments: [{tiny_experiment()}]\n")
    assert "results_file" in error_line(cli("reproduce", study, "--jobs", "1"))
    assert (tmp_path / "results_file").read_text() == "x"


# ---- 3. configs the schema accepted but the run crashed on ----------------------------------


def test_a_diverging_plant_is_recorded_not_a_traceback(cli, tiny_experiment, tmp_path):
    cfg = tiny_experiment(duration=3.0, extra="")
    out = tmp_path / "div.h5"
    r = cli("simulate", cfg, "--set", "sim.dt=0.1", "--set", "mpc.horizon=5", "--out", out, "-q")
    assert r.exit_code == 0, (r.stdout, r.stderr, r.exception)
    assert "diverged" in r.stdout
    back = read_run(out)  # a valid file
    assert back.metrics["status"] == "diverged" and 0 < back.metrics["diverged_at"] < 3.0
    assert np.all(np.isfinite(back.trajectory.q)) and np.all(np.isfinite(back.trajectory.tau))
    assert back.trajectory.t.size == back.trajectory.tau.shape[0] + 1


@pytest.mark.parametrize(
    "sets, field",
    [
        (["sim.dt=1e-12"], "sim.dt"),  # used to allocate terabytes
        (["robot.inertia=0", "robot.mass=1e-9"], "mpc.lqr"),  # used to raise LinAlgError
        (["mpc.bound_on=total", "mpc.u_max=5"], "mpc.u_max"),  # g(q_d) beyond the bound
    ],
)
def test_check_config_refuses_what_simulate_refuses(cli, error_line, tiny_experiment, sets, field):
    cfg = tiny_experiment()
    args = [a for s in sets for a in ("--set", s)]
    line_check = error_line(cli("check-config", cfg, *args))
    line_sim = error_line(cli("simulate", cfg, *args, "--out", cfg.with_suffix(".h5"), "-q"))
    assert f": {field}: " in line_check and line_check == line_sim
    assert not cfg.with_suffix(".h5").exists()


def test_a_config_without_a_set_point_is_an_error(cli, error_line, tmp_path):
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert "case: missing required section" in error_line(cli("check-config", empty))


# ---- 4. two experiments of a study with the same name ---------------------------------------


def test_duplicate_outputs_in_a_study(cli, error_line, tiny_experiment, tmp_path):
    a = tiny_experiment(name="same")
    b = tmp_path / "copy.yaml"
    b.write_text(a.read_text())
    study = tmp_path / "study.yaml"
    study.write_text(f"results: out\nexperiments: [{a}, {b}]\n")
    line = error_line(cli("reproduce", study, "--jobs", "1"))
    assert "experiments[1]" in line and str(a) in line and str(b) in line
    assert not (tmp_path / "out").exists()
    study.write_text(
        "results: out\ncollect:\n  - {config: x.yaml, out: d.h5}\n"
        "  - {config: y.yaml, out: ./d.h5}\n"
    )
    assert "collect[1].out" in error_line(cli("reproduce", study))


# ---- 5-9. numbers, --set origins, names, duplicate keys, resource bombs ---------------------


@pytest.mark.parametrize(
    "item, words",
    [
        ("sim.seed=18446744073709551616", "integer out of range"),
        ("sim.seed=1e30", "expected an integer"),
        ("sim.duration=" + "9" * 400, "number out of range"),
        ("case.q_goal=[.nan, 0]", "expected a finite number"),
        ("name=../../x", "not a valid name"),
        ("name=a/b", "not a valid name"),
        ("case.name=/abs", "not a valid name"),
        ('scenario.name="a\\0b"', "not a valid name"),
        ("case.q_goal=" + "-" * 50000 + "1", "expected a number"),
    ],
)
def test_out_of_range_numbers_names_and_bombs_in_set(cli, error_line, tiny_experiment, item, words):
    line = error_line(cli("check-config", tiny_experiment(), "--set", item))
    assert words in line
    assert line.startswith("error: --set ")  # blamed on the --set item, not on a file
    assert len(line) < 400  # the message is bounded, whatever the value


def test_duplicate_yaml_keys_name_the_line(cli, error_line, tiny_experiment, tmp_path):
    cfg = tiny_experiment()
    bad = tmp_path / "dup.yaml"
    bad.write_text(cfg.read_text() + "sim: {duration: 0.1, dt: 0.001, seed: 5}\n")
    line = error_line(cli("check-config", bad))
    assert "duplicate key 'sim'" in line and "line 7" in line and "first at line 6" in line


def test_a_yaml_alias_bomb_fails_fast(cli, error_line, tiny_experiment, tmp_path):
    levels = ["a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for i in range(1, 10):
        levels.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(levels) + "\nname: x\n")
    t0 = time.perf_counter()
    line = error_line(cli("check-config", bomb))
    assert time.perf_counter() - t0 < 5.0
    assert "expands to more than" in line


def test_names_stay_inside_the_study_results(cli, error_line, tmp_path):
    study = tmp_path / "study.yaml"
    study.write_text("results: out\ncollect:\n  - {config: x.yaml, out: ../../escape.h5}\n")
    assert "leaves the study's results folder" in error_line(cli("reproduce", study))


# ---- 10-11. learned models that do not fit, datasets with NaN -------------------------------


def test_a_model_of_another_robot_is_refused(
    cli, error_line, tiny_experiment, model_and_data, configs_dir
):
    model, _, _ = model_and_data
    cfg = tiny_experiment()
    text = cfg.read_text().replace(
        str(configs_dir / "robot/2r_table1.yaml"), str(configs_dir / "robot/3r.yaml")
    )
    text = text.replace(
        str(configs_dir / "cases/case1.yaml"), str(configs_dir / "cases/3r_case1.yaml")
    )
    text = text.replace(
        str(configs_dir / "scenarios/nominal.yaml"),
        f"{{name: gp, predictor: {{law: gp, model: {model}}}}}",
    )
    cfg.write_text(text)
    line = error_line(cli("check-config", cfg))
    assert str(model) in line and "for 2 joints" in line and "has 3" in line


@pytest.mark.parametrize("corrupt", ["nan", "zero"])
def test_corrupt_gp_weights_are_refused(
    cli, error_line, tiny_experiment, model_and_data, tmp_path, corrupt, configs_dir
):
    model, _, _ = model_and_data
    bad = tmp_path / "bad.h5"
    bad.write_bytes(model.read_bytes())
    with h5py.File(bad, "a") as f:
        a = f["models/gp_full/alpha"]
        a[...] = np.nan if corrupt == "nan" else 0.0
    cfg = tiny_experiment()
    cfg.write_text(
        cfg.read_text().replace(
            str(configs_dir / "scenarios/nominal.yaml"),
            f"{{name: gp, predictor: {{law: gp, model: {bad}}}}}",
        )
    )
    line = error_line(cli("check-config", cfg))
    assert str(bad) in line and "gp_full" in line
    assert ("non-finite" in line) if corrupt == "nan" else ("dual weights are zero" in line)


def test_a_dataset_with_nan_is_refused(cli, error_line, model_and_data, tmp_path):
    _, data, train_cfg = model_and_data
    bad = tmp_path / "bad_data.h5"
    bad.write_bytes(data.read_bytes())
    with h5py.File(bad, "a") as f:
        y = f["points/Y"]
        v = y[()]
        v[3, 1] = np.nan
        y[...] = v
    out = tmp_path / "m.h5"
    line = error_line(cli("train", train_cfg, "--data", bad, "--out", out, "-q"))
    assert str(bad) in line and "/points/Y row 3" in line
    assert not out.exists()


# ---- 12. command-line options go through the same validation --------------------------------


@pytest.mark.parametrize("value", ["-1", "0", "nan"])
def test_bench_duration_is_validated(cli, error_line, value):
    line = error_line(cli("bench", "--duration", value, "--no-extra"))
    assert line.startswith("error: --duration: sim.duration")


# ---- 13-14. the check-then-write race, litter of killed writers -----------------------------


def test_a_result_that_appeared_meanwhile_is_not_replaced(tiny_experiment, tmp_path):
    out = tmp_path / "r.h5"
    res = run(load(tiny_experiment(duration=0.03)))
    other = run(load(tiny_experiment(name="other", duration=0.04)))

    def same_config(p):  # what simulate passes without --force
        from flexjoint.experiments.results import stored_digest

        return stored_digest(p) == res.provenance["config_digest"]

    write_run(out, other)  # written by a concurrent run after our check, before our rename
    before = out.read_bytes()
    with pytest.raises(OutputError, match="written by another run while this one"):
        write_run(out, res, replace_ok=same_config)
    assert out.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir() if p.suffix == ".h5"] == ["r.h5"]
    write_run(out, res, replace_ok=lambda p: True)  # --force
    assert read_run(out).trajectory.t.size == 31


def test_temporary_files_of_killed_writers_are_cleaned(tmp_path):
    dead = _dead_pid()
    stale = tmp_path / f".r.h5.{dead}-abcd.tmp.h5"
    mine = tmp_path / f".r.h5.{os.getpid()}-abcd.tmp.h5"  # a writer that is alive: kept
    stale.write_bytes(b"x")
    mine.write_bytes(b"x")
    with atomic_h5(tmp_path / "r.h5", "run") as f:
        f.attrs["x"] = 1
    assert not stale.exists() and mine.exists()
    mine.unlink()
    assert clean_stale_temporaries(tmp_path) == []


def test_config_errors_in_the_api_are_the_same(tiny_experiment):
    with pytest.raises(ConfigError, match="--set sim.seed=-1: sim.seed: must be >= 0"):
        load(tiny_experiment(), ["sim.seed=-1"])
