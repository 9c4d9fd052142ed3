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


def _datasets(f) -> list[str]:
    names: list[str] = []
    f.visititems(lambda name, o: names.append(name) if isinstance(o, h5py.Dataset) else None)
    return names


# the clock's fields of each variant's files: each must be present and differ between the two
# runs (else the test would not show that the comparer leaves them out)
CLOCK_VARIANTS = {
    "background": ["/solver/preparation_time", "/solver/work_time", "/solver/cpu_time"],
    "encoders": ["/estimator/time", "/metrics@estimator_time_max"],
    "online": ["/learning/loop_time_s", "/solver/backoff_time", "/metrics@standby_time"],
}


@pytest.mark.parametrize("variant", sorted(CLOCK_VARIANTS))
def test_two_runs_differ_only_on_the_clock(variant, configs_dir, model_and_data, tmp_path):
    """The same config and seed twice, written to two folders: scripts/compare_results.py
    (flexjoint.io.compare) finds them equal, which holds only if every field that differs is
    one of the clock's it leaves out (WALL_CLOCK): a nondeterministic number, or a new clock
    field it does not know, fails here. The clock's fields are there and do differ."""
    from conftest import loop_variant_sets

    from flexjoint.experiments.bench_options import BACKGROUND, EVERY, INTERLEAVED
    from flexjoint.io.compare import compare_folders, numbers, on_the_clock

    sets = {
        "background": [*EVERY, *BACKGROUND, *INTERLEAVED, "sim.duration=0.1"],
        "encoders": ["sim.sensors={counts_per_rev: 131072}", "sim.duration=0.05"],
        "online": [*loop_variant_sets("online", configs_dir, model_and_data[0])[:-1],
                   "sim.duration=0.2"],
    }[variant]  # fmt: skip
    cfg = load(configs_dir / "experiments/case1_nominal.yaml", sets)
    for side in ("a", "b"):
        write_run(tmp_path / side / "r.h5", run(cfg))
    cmp = compare_folders(tmp_path / "a", tmp_path / "b")
    assert cmp.compared == 1 and cmp.same, cmp.lines
    raw = []  # every float field, the clock's included
    for side in ("a", "b"):
        with h5py.File(tmp_path / side / "r.h5") as f:
            got = {f"/metrics@{k}": v for k, v in f["metrics"].attrs.items()}
            for name in _datasets(f):
                if f[name].dtype.kind == "f":
                    got[f"/{name}"] = f[name][()]
            raw.append(got)
            assert len(numbers(f)) > 10  # (the comparer sees the run's numbers)
    for key in CLOCK_VARIANTS[variant]:
        assert on_the_clock(key.replace("/metrics@", ""))
        assert not np.array_equal(raw[0][key], raw[1][key]), key  # measured anew each run


def test_the_comparer_finds_a_moved_number(configs_dir, tmp_path):
    """A result file with one link angle moved by 1e-8 rad, a metric by 1e-6 and a file on
    one side only: each reported; the tolerance lets the smaller through."""
    import shutil

    from flexjoint.io.compare import compare_folders

    res = run(load(configs_dir / "experiments/case1_nominal.yaml", ["sim.duration=0.03"]))
    for name in ("x.h5", "y.h5"):
        write_run(tmp_path / "a" / name, res)
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    assert compare_folders(tmp_path / "a", tmp_path / "b").same
    with h5py.File(tmp_path / "b" / "x.h5", "a") as f:
        f["trajectory/q"][5, 0] += 1e-8
        f["metrics"].attrs["final_error"] += 1e-6
    write_run(tmp_path / "b" / "z.h5", res)
    cmp = compare_folders(tmp_path / "a", tmp_path / "b")
    assert cmp.compared == 2 and not cmp.same
    assert cmp.lines[0] == "only in after: z.h5"
    assert cmp.lines[1].startswith("differs: x.h5: max |diff| 1e-06 at /metrics@final_error")
    loose = compare_folders(tmp_path / "a", tmp_path / "b", tol=1e-7)  # the 1e-8 is let through
    assert loose.lines[1].startswith("differs: x.h5: max |diff| 1e-06")
    assert compare_folders(tmp_path / "a", tmp_path / "b", tol=1e-5).lines == cmp.lines[:1]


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
