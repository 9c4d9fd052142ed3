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
    from conftest import experiment

    cfg = experiment("case2", "wrong_stiffness", sets=["sim.duration=0.08"])
    a, b = run(cfg), run(cfg)
    for key in ("q", "theta", "qdot", "thetadot", "tau", "tau_mpc"):
        np.testing.assert_array_equal(getattr(a.trajectory, key), getattr(b.trajectory, key))
    np.testing.assert_array_equal(a.solver.iterations, b.solver.iterations)
    np.testing.assert_array_equal(a.solver.status, b.solver.status)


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


# A run whose writer stops halfway through the result file (after /solver is written) and
# waits to be killed there; "naive" swaps the atomic writer for one that writes in place.
_WRITER = """
import contextlib, pathlib, sys, time
import h5py
import flexjoint
import flexjoint.io.h5 as h5

marker, mode = pathlib.Path(sys.argv[1]), sys.argv[2]
real_write_group = h5.write_group


def write_group_then_wait(parent, name, content):
    g = real_write_group(parent, name, content)
    if name == "solver":
        parent.file.flush()
        marker.write_text("inside the write")
        time.sleep(120)
    return g


@contextlib.contextmanager
def naive_h5(path, kind, *_args, **_kwargs):  # the writer's other options are ignored
    with h5py.File(path, "w") as f:
        f.attrs["kind"] = kind
        f.attrs["schema_version"] = flexjoint.SCHEMA_VERSION
        yield f


h5.write_group = write_group_then_wait
if mode == "naive":
    h5.atomic_h5 = naive_h5
from flexjoint.cli import main

sys.argv = ["flexjoint", "simulate", *sys.argv[3:]]
main()
"""


def _kill_inside_the_write(tiny_experiment, tmp_path, sig, mode):
    """Write a short run to out, then start a second run into out and kill it while it
    writes; returns (bytes before, bytes after, returncode, stderr)."""
    out = tmp_path / "r.h5"
    short = tiny_experiment(name="short", duration=0.03)
    write_run(out, run(load(short)))
    before = out.read_bytes()
    marker = tmp_path / "marker"
    other = tiny_experiment(name="other", duration=0.04)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            _WRITER,
            str(marker),
            mode,
            str(other),
            "--out",
            str(out),
            "--quiet",
            "--force",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not marker.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the writer never reached the write"
        time.sleep(0.05)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    return before, out.read_bytes(), proc.returncode, err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_killed_write_leaves_the_earlier_result(tiny_experiment, tmp_path, sig):
    before, after, rc, err = _kill_inside_the_write(tiny_experiment, tmp_path, sig, "atomic")
    assert rc != 0
    assert after == before  # killed inside the write: the earlier result is intact
    assert read_run(tmp_path / "r.h5").trajectory.t.size == 31
    if sig == signal.SIGINT:
        assert rc == 130 and "interrupted" in err and "Traceback" not in err


def test_the_kill_test_catches_a_naive_writer(tiny_experiment, tmp_path):
    """The same kill with a writer that writes in place damages the earlier result: the
    test above can fail for its stated reason."""
    before, after, rc, _ = _kill_inside_the_write(
        tiny_experiment, tmp_path, signal.SIGKILL, "naive"
    )
    assert rc != 0 and after != before
