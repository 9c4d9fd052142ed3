"""Sweeps: the matrix expansion, the Dask engine (embedded and external), resilience."""

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import pytest

from flexjoint.config import ConfigError
from flexjoint.config.sweep import load_sweep, parse_sweep, validate

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"


def _sweep(tmp_path, text: str) -> Path:
    p = tmp_path / "sweep.yaml"
    p.write_text(text)
    return p


TINY = f"""name: tiny
base: {CONFIGS / "experiments/case1_nominal.yaml"}
set: [sim.duration=0.03]
"""


def test_product_zip_and_value_forms(tmp_path):
    s = load_sweep(
        _sweep(
            tmp_path,
            TINY
            + f"""axes:
  - case: [{CONFIGS / "cases/case1.yaml"}, {CONFIGS / "cases/case2.yaml"}]
  - scenario.predictor.k1: {{linspace: [900, 1100, 3]}}
    scenario.predictor.k2: {{geomspace: [10, 1000, 3]}}
  - sim.seed: {{seeds: 2}}
""",
        )
    )
    pts = s.points()
    assert len(s) == len(pts) == 2 * 3 * 2
    assert pts[0].axes["scenario.predictor.k1"] == 900.0
    assert pts[0].axes["scenario.predictor.k2"] == pytest.approx(10.0)
    assert pts[2].axes["scenario.predictor.k2"] == pytest.approx(100.0)  # zipped with k1
    assert pts[1].axes["sim.seed"] == 1  # the last axis varies fastest
    assert len({p.name for p in pts}) == len(pts)
    assert pts[0].name == "tiny_case1_900_10_0"


@pytest.mark.parametrize(
    "axes, field, words",
    [
        ("axes: {sim.nope: [1, 2]}", "point", "sim.nope: unknown key"),
        ("axes: {foo.bar: [1]}", "axes.foo.bar", "unknown config path"),
        ("axes: {sim.seed: []}", "axes.sim.seed", "at least one value"),
        ("axes: {sim.dt: [0.001, -1]}", "point tiny_-1", "must be > 0"),
        ("axes: [{sim.seed: [1, 2], sim.settle_tol: [0.1]}]", "axes[0]", "same number"),
        ("axes: {sim.seed: {linspace: [0, 1]}}", "axes.sim.seed.linspace", "[start, stop, num]"),
        ("run_name: same\naxes: {sim.seed: [1, 2]}", "run_name", "both named 'same'"),
        ("run_name: '{nope}'\naxes: {sim.seed: [1, 2]}", "run_name", "unknown placeholder"),
    ],
)
def test_bad_sweeps_are_refused_before_any_task(tmp_path, axes, field, words):
    p = _sweep(tmp_path, TINY + axes + "\n")
    with pytest.raises(ConfigError) as e:
        list(validate(load_sweep(p)))
    msg = str(e.value)
    assert msg.startswith(f"{p}: {field}") and words in msg and "\n" not in msg


def test_cli_errors_and_unreachable_scheduler(cli, error_line, tmp_path):
    p = _sweep(tmp_path, TINY + "axes: {sim.seed: [0, 1]}\n")
    line = error_line(
        cli(
            "sweep",
            p,
            "--out",
            tmp_path / "out",
            "--scheduler",
            "tcp://127.0.0.1:9",
            "--scheduler-timeout",
            "1",
            "-q",
        )  # fmt: skip
    )
    assert "tcp://127.0.0.1:9" in line and "no Dask scheduler reachable" in line
    assert not list((tmp_path / "out").glob("*.h5")) if (tmp_path / "out").exists() else True
    bad = _sweep(tmp_path, TINY + "axes: {sim.seed: [0, -1]}\n")
    assert "must be >= 0" in error_line(cli("sweep", bad, "--out", tmp_path / "o2"))
    assert not (tmp_path / "o2").exists() or not list((tmp_path / "o2").iterdir())


def _manifest(folder):
    with open(folder / "manifest.csv") as fh:
        return list(csv.DictReader(fh))


def test_embedded_cluster_runs_writes_manifest_and_reuses(cli, tmp_path):
    p = _sweep(tmp_path, TINY + "axes: {sim.seed: {seeds: 3}}\n")
    out = tmp_path / "out"
    r = cli("sweep", p, "--out", out, "--jobs", "2", "-q")
    assert r.exit_code == 0, (r.stdout, r.stderr, r.exception)
    rows = _manifest(out)
    assert [x["name"] for x in rows] == ["tiny_0", "tiny_1", "tiny_2"]
    assert all(x["status"] == "completed" and Path(x["file"]).exists() for x in rows)
    with h5py.File(out / "manifest.h5") as f:
        assert f.attrs["sweep"] == "tiny" and f["points/final_error"].shape == (3,)
    mtimes = [Path(x["file"]).stat().st_mtime_ns for x in rows]
    r = cli("sweep", p, "--out", out, "-q")
    assert r.exit_code == 0 and "3 points (3 reused)" in r.stdout
    assert [Path(x["file"]).stat().st_mtime_ns for x in _manifest(out)] == mtimes


def test_a_killed_worker_does_not_lose_the_sweep(tmp_path):
    """A LocalCluster of 2 workers, one killed while the tasks run: Dask retries its task,
    every point ends with a file, finished ones are kept."""
    from flexjoint.experiments.sweep import Engine, plan, run_points

    p = _sweep(tmp_path, TINY.replace("0.03", "0.3") + "axes: {sim.seed: {seeds: 6}}\n")
    points = list(validate(load_sweep(p)))
    out = tmp_path / "out"
    jobs, secs, _ = plan(points, out, force=False, echo=lambda s: None)
    with Engine(2) as engine:
        pids = list(engine.client.run(os.getpid).values())
        killer = threading.Timer(3.0, lambda: os.kill(pids[0], signal.SIGKILL))
        killer.start()
        rows = run_points(jobs, [10.0] * len(jobs), engine, quiet=True)  # one task per point
        killer.cancel()
    assert len(rows) == 6 and all(r["status"] == "completed" for r in rows)
    assert all(Path(r["file"]).exists() for r in rows)


def test_ctrl_c_keeps_the_manifest_and_prints_no_worker_tracebacks(tmp_path):
    """Ctrl-C reaches the whole process group (driver and workers): exit 130, one line, the
    manifest of the finished points written, no KeyboardInterrupt tracebacks of the workers."""
    # (200 points, not 12: still running at the interrupt whatever the machine's speed; with
    # 12 this test failed in 2 of 6 full-suite runs at stop 36, message not kept, and passed
    # in every run alone; at stop 38 it failed in 2 of ~8 full runs with 200, the message
    # kept: a Dask worker's heartbeat racing the closing scheduler, logged with a traceback at
    # ERROR; the embedded cluster's logs are silenced up to ERROR since, experiments/sweep.py)
    p = _sweep(tmp_path, TINY.replace("0.03", "0.3") + "axes: {sim.seed: {seeds: 200}}\n")
    out = tmp_path / "out"
    script = Path(sys.executable).with_name("flexjoint")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "flexjoint.cli"]
    proc = subprocess.Popen(
        [*cmd, "sweep", str(p), "--out", str(out), "--jobs", "2", "-q"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's job
    )
    assert proc.stdout is not None
    for line in proc.stdout:  # the workers are up and running points
        if line.startswith("running"):
            break
    time.sleep(1.0)  # the workers are inside their first tasks (building the solvers)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().startswith("interrupted: the finished points and the manifest are kept")
    assert (out / "manifest.csv").exists()


def test_an_external_scheduler_runs_the_same_sweep(cli, tmp_path):
    bin_dir = Path(sys.executable).parent
    dask = (
        [str(bin_dir / "dask")]
        if (bin_dir / "dask").exists()
        else [sys.executable, "-m", "distributed.cli.dask_spec"]
    )
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    sched = subprocess.Popen(
        [*dask, "scheduler", "--scheduler-file", str(sched_file), "--port", "0", "--no-dashboard"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    worker = None
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists():
            assert time.monotonic() < deadline and sched.poll() is None
            time.sleep(0.1)
        time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        worker = subprocess.Popen(
            [
                *dask,
                "worker",
                "--scheduler-file",
                str(sched_file),
                "--nthreads",
                "1",
                "--no-dashboard",
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        p = _sweep(tmp_path, TINY + "axes: {sim.seed: [0, 1]}\n")
        out = tmp_path / "out"
        r = cli("sweep", p, "--out", out, "--scheduler", address, "-q")
        assert r.exit_code == 0, (r.stdout, r.stderr, r.exception)
        assert f"at {address}" in r.stdout
        assert all(x["status"] == "completed" for x in _manifest(out))
    finally:
        for proc in (worker, sched):
            if proc is not None:
                proc.terminate()
                proc.wait(timeout=30)


def test_the_study_matrices_name_the_report_runs():
    from flexjoint.config.study import load_study

    study = load_study(CONFIGS / "study.yaml")
    names = [pt.name for m in study.matrices for pt in m.points()]
    for expected in (
        "case1_nominal",
        "case2_online_gp",
        "case1_nominal_3s",
        "case2_wrong_stiffness_near_limit",
        "hd_case3_online_prior_near_limit",
    ):
        assert expected in names
    assert len(names) == len(set(names))
    assert parse_sweep({"base": "x.yaml", "axes": {"sim.seed": [1]}}, "f", Path("."), "d")


def test_the_embedded_cluster_takes_no_fixed_port(tmp_path):
    """The embedded cluster's HTTP server goes on a free port: with Dask's default (8787)
    taken, by another sweep or anything else, a second one warned on stderr (the Ctrl-C
    test's flake of stop 39: its stderr began with that warning). A subprocess, so that the
    warning, printed by Dask once per process, is seen."""
    code = (
        "import socket, warnings\n"
        "s = socket.socket()\n"
        "try:\n"
        "    s.bind(('', 8787)); s.listen()\n"
        "except OSError:\n"
        "    pass  # (taken already: the same test)\n"
        "from flexjoint.experiments.sweep import Engine\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    with Engine(jobs=1) as e:\n"
        "        assert e.workers == 1\n"
        "print([str(x.message) for x in w if 'in use' in str(x.message)])\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout
    assert "already in use" not in r.stderr, r.stderr
