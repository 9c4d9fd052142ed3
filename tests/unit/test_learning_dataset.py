"""Data collection: labels from the motor equation (eq. 13), determinism, noise, HDF5 file."""

from __future__ import annotations

import dataclasses

import h5py
import numpy as np
import pytest

from flexjoint.config.learning import (
    CollectConfig,
    ExcitingSource,
    ExtremeSource,
    FilterConfig,
    HoldoutSource,
    NoiseConfig,
    OpenLoopSource,
    default_collect,
)
from flexjoint.io.h5 import FileFormatError
from flexjoint.learning.dataset import (
    collect_dataset,
    exciting_test_set,
    misaligned_labels,
    motor_labels,
)
from flexjoint.learning.dataset_file import read_dataset, write_dataset
from flexjoint.learning.excitation import rigid_inverse_dynamics, rollout
from flexjoint.model import build_robot

# On an explicit-Euler plant the backward-difference label paired with sample k-1 is exact up
# to rounding: |error| ~ eps * |B thd| / Ts ~ 1e-13 Nm for psi ~ 10-100 Nm.
TOL_LABEL_REL = 1e-12
# Gaussian noise of std s on thetadot gives a label error of std sqrt(2) B s / Ts (backward
# difference of two independent samples; the D_m thd term adds D_m s, 1 % here). With 2000
# samples the RMS estimate is within about 3 % (1 / sqrt(2 m)); allow 10 %.
TOL_NOISE_REL = 0.10


@pytest.fixture(scope="module")
def robot():
    return build_robot()


def small_cfg(**changes) -> CollectConfig:
    base = dict(
        open_loop=OpenLoopSource(n_points=10, n_trajectories=1, duration=0.3),
        exciting=ExcitingSource(n_points=10, n_trajectories=1, duration=0.3, amplitude=60.0),
        extreme=ExtremeSource(n_points=10, n_trajectories=1, duration=0.3),
        test=HoldoutSource(n_trajectories=1, duration=0.3, stride=10),
    )
    base.update(changes)
    return default_collect(**base)


@pytest.fixture(scope="module")
def ds(robot):
    return collect_dataset(small_cfg(), robot)


def test_motor_label_known_answer():
    """Hand-made samples: B = 2, D = 3, thd goes 1 -> 1.5 over dt = 0.1 with tau = 4:
    psi = B (1.5 - 1) / 0.1 + D * 1 - 4 = 10 + 3 - 4 = 9, paired with z of the first sample."""
    x = np.array(
        [
            [0.3, 0.1, 0.0, 1.0],  # q, theta, qdot, thetadot (n = 1)
            [0.4, 0.25, 0.0, 1.5],
        ]
    )
    Z, Y = motor_labels(x, np.array([[4.0]]), 0.1, [2.0], [3.0])
    assert Z.shape == Y.shape == (1, 1)
    assert Z[0, 0] == pytest.approx(0.2, abs=1e-15)  # z_{k-1} = q_0 - theta_0
    assert Y[0, 0] == pytest.approx(9.0, abs=1e-12)


def test_labels_exact_on_euler_plant_and_misalignment_is_not(robot, ds):
    for tag, chk in ds.label_check.items():
        assert chk["relative"] < TOL_LABEL_REL, (tag, chk)
    # the sampled points carry the same exact labels
    err = np.abs(ds.Y - ds.psi_true).max()
    assert err < TOL_LABEL_REL * np.abs(ds.psi_true).max()
    # pairing the difference with sample k instead is visibly wrong on every source
    for tag in ("exciting", "extreme"):
        assert ds.label_check[tag]["relative_misaligned"] > 1e-3
    # and on a raw trajectory
    tr = ds.trajectories[0]
    Zm, Ym = misaligned_labels(
        tr.x, tr.tau, ds.dt, robot.params.motor_inertia, robot.params.damping_motor
    )
    assert np.abs(Ym - robot.law.numpy(Zm)).max() > 1e3 * TOL_LABEL_REL * np.abs(Ym).max()


def test_sources_and_sampling(ds):
    assert ds.counts() == {"open_loop": 10, "exciting": 10, "extreme": 10, "test": 30}
    assert len(ds.train()) == 30 and set(ds.test().source) == {"test"}
    # spread sampling: evenly spaced steps, including the first one
    ol = ds.select("open_loop")
    assert ol.step[0] == 0 and np.all(np.diff(ol.step) > 0)
    # extreme configurations give large deflections, exciting ones moderate
    assert np.abs(ds.select("extreme").X).max() > 0.1
    assert np.abs(ds.select("exciting").X).max() < np.abs(ds.select("extreme").X).max()
    # t, step and traj agree with the raw trajectories
    i = 5
    tr = ds.trajectories[ds.traj[i]]
    k = ds.step[i]
    assert ds.t[i] == pytest.approx(tr.t[k])
    np.testing.assert_allclose(ds.X[i], tr.x[k, :2] - tr.x[k, 2:4], rtol=0, atol=0)


def test_deterministic_and_streams_independent(robot, ds):
    again = collect_dataset(small_cfg(), robot)
    for f in ("X", "Y", "psi_true", "t"):
        np.testing.assert_array_equal(getattr(ds, f), getattr(again, f))
    # changing one source leaves the others' data untouched
    other = collect_dataset(
        small_cfg(
            extreme=ExtremeSource(n_points=4, n_trajectories=1, duration=0.3, amplitude=50.0)
        ),
        robot,
    )
    for tag in ("open_loop", "exciting", "test"):
        np.testing.assert_array_equal(ds.select(tag).X, other.select(tag).X)
    assert not np.array_equal(ds.select("extreme").X[:4], other.select("extreme").X)
    # another seed changes everything
    seeded = collect_dataset(dataclasses.replace(small_cfg(), seed=1), robot)
    assert not np.array_equal(seeded.select("exciting").X, ds.select("exciting").X)
    # random sampling is seeded too
    r1 = collect_dataset(dataclasses.replace(small_cfg(), sampling="random"), robot)
    r2 = collect_dataset(dataclasses.replace(small_cfg(), sampling="random"), robot)
    np.testing.assert_array_equal(r1.step, r2.step)


def test_exciting_test_set_matches_collect_test_source(robot, ds):
    te = exciting_test_set(
        robot, HoldoutSource(n_trajectories=1, duration=0.3, stride=10), dt=1e-3, seed=0
    )
    np.testing.assert_array_equal(te.X, ds.test().X)


def test_velocity_noise_gives_the_predicted_label_error(robot):
    s = 1e-4  # rad/s
    cfg = default_collect(
        exciting=ExcitingSource(n_points=5, n_trajectories=1, duration=2.0),
        test=HoldoutSource(n_trajectories=0),
        noise=NoiseConfig(thetadot=s),
    )
    d = collect_dataset(cfg, robot)
    chk = d.label_check["exciting"]
    B, Dm, dt = 1.0, 10.0, cfg.dt
    predicted = np.sqrt(2 * (B * s / dt) ** 2 + (Dm * s) ** 2)
    np.testing.assert_allclose(chk["rms_error"], predicted, rtol=TOL_NOISE_REL)
    # a Savitzky-Golay filter on thetadot before differencing cuts that error
    cfg_f = dataclasses.replace(cfg, filter=FilterConfig(method="savgol", window=21, order=2))
    df = collect_dataset(cfg_f, robot).label_check["exciting"]
    assert np.all(df["rms_error"] < 0.5 * chk["rms_error"])
    # the raw trajectory keeps the truth and the measurement separately
    tr = collect_dataset(cfg, robot).trajectories[0]
    assert tr.x_measured is not None
    assert np.std(tr.x_measured[:, 6:] - tr.x[:, 6:]) == pytest.approx(s, rel=0.1)


def test_rk4_plant_labels_are_approximate(robot):
    cfg = default_collect(
        exciting=ExcitingSource(n_points=5, n_trajectories=1, duration=0.5),
        test=HoldoutSource(n_trajectories=0),
        plant_integrator="rk4",
    )
    chk = collect_dataset(cfg, robot).label_check["exciting"]
    assert TOL_LABEL_REL < chk["relative"] < 0.05


def test_rigid_inverse_dynamics_known_answers(robot):
    q = np.array([[0.3, -0.4], [1.0, 0.2]])
    zero = np.zeros_like(q)
    # at rest the torque is the gravity torque
    np.testing.assert_allclose(
        rigid_inverse_dynamics(robot, q, zero, zero),
        np.vstack([robot.gravity(r) for r in q]),
        atol=1e-12,
    )
    # pure acceleration: (M(q) + B) qdd
    qdd = np.array([[1.0, 2.0], [-0.5, 0.3]])
    tau = rigid_inverse_dynamics(robot, q, zero, qdd) - rigid_inverse_dynamics(robot, q, zero, zero)
    for k in range(2):
        np.testing.assert_allclose(tau[k], (robot.inertia(q[k]) + np.eye(2)) @ qdd[k], atol=1e-12)


def test_rollout_holds_the_equilibrium(robot):
    x0 = robot.rest_state([0.4, -0.2])
    tau = np.tile(robot.gravity([0.4, -0.2]), (50, 1))
    x, t_applied = rollout(robot, x0, tau, 1e-3)
    assert x.shape == (51, 8) and t_applied.shape == (50, 2)
    np.testing.assert_allclose(x, np.tile(x0, (51, 1)), atol=1e-9)


def test_dataset_file_round_trip(tmp_path, ds):
    p = tmp_path / "d.h5"
    write_dataset(p, ds, {"seed": 0, "config": "collect: {}"})
    back, prov = read_dataset(p)
    for f in ("X", "Y", "psi_true", "t", "traj", "step"):
        np.testing.assert_array_equal(getattr(back, f), getattr(ds, f))
    assert list(back.source) == list(ds.source)
    assert len(back.trajectories) == len(ds.trajectories)
    np.testing.assert_array_equal(back.trajectories[2].x, ds.trajectories[2].x)
    assert back.label_check["all"]["relative"] == ds.label_check["all"]["relative"]
    assert prov["seed"] == 0 and prov["config"] == "collect: {}"
    assert [q.name for q in tmp_path.iterdir()] == ["d.h5"]  # no temporary file left


def test_dataset_file_errors(tmp_path, ds):
    with pytest.raises(FileFormatError, match="file not found"):
        read_dataset(tmp_path / "none.h5")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not an hdf5 file at all")
    with pytest.raises(FileFormatError, match="not a readable HDF5"):
        read_dataset(bad)
    p = tmp_path / "d.h5"
    write_dataset(p, ds)
    with h5py.File(p, "r+") as f:
        f.attrs["schema_version"] = 99
    with pytest.raises(FileFormatError) as e:
        read_dataset(p)
    assert "found schema_version 99, expected 2" in str(e.value) and "\n" not in str(e.value)
    with h5py.File(p, "r+") as f:
        f.attrs["schema_version"] = 2
        f.attrs["kind"] = "model"
    with pytest.raises(FileFormatError, match="found kind 'model', expected 'dataset'"):
        read_dataset(p)
    with h5py.File(p, "r+") as f:
        f.attrs["kind"] = "dataset"
        del f["points/Y"]
    with pytest.raises(FileFormatError, match="incomplete or corrupt"):
        read_dataset(p)
    assert isinstance(FileFormatError("x", "y"), ValueError)


def test_interrupted_write_leaves_earlier_file_intact(tmp_path, ds):
    p = tmp_path / "d.h5"
    write_dataset(p, ds, {"seed": 0})
    before = p.read_bytes()

    class Boom:  # a provenance value h5py cannot store -> the write fails midway
        pass

    with pytest.raises(TypeError):
        write_dataset(p, ds, {"bad": Boom()})
    assert p.read_bytes() == before
    assert sorted(q.name for q in tmp_path.iterdir()) == ["d.h5"]
