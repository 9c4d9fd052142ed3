"""Minimum-time and minimum-settling OCPs (flexjoint.limits) on the report's case 1.

The grids are coarse (20 intervals) so the file runs in well under a minute; the anchors
(T* = 0.471 s, settling 0.400 s at 1e-2 rad, total-torque bound T* = 0.485 s) were measured
on fine grids and must agree within one interval of the coarse grid.
"""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest

from flexjoint import SCHEMA_VERSION
from flexjoint.experiments.metrics import settling_time
from flexjoint.limits import LimitsError, MinTimeResult, SettlingResult, min_settling, min_time
from flexjoint.limits.command import limits_command
from flexjoint.limits.store import read_limits, write_limits
from flexjoint.model import build_robot
from flexjoint.model.integrators import discretize

Q_START = (0.0, 0.0)
Q_GOAL = (math.pi / 4, math.pi / 4)
U_MAX = 100.0
N = 20  # coarse grid: T*/N ~ 24 ms

# Re-simulating the optimal input reaches the target rest state up to the OCP's own RK4
# discretisation error (4 sub-steps of ~6 ms per interval; about 3e-4 measured): 2e-3 in the
# inf-norm of (q, theta, qdot, thetadot) leaves margin while catching any wrong plan (an
# input off by one interval misses by ~1e-1).
RESIM_TOL = 2e-3
# IPOPT's default bound_relax_factor 1e-8 widens each bound by 1e-8 * max(1, |bound|) and its
# iterates stay inside the widened box; the OCP's input is scaled to |V| <= 1 (u = U_MAX V), so
# the solver's own, unclipped u may leave |u| <= U_MAX by at most 1e-8 * U_MAX (1e-6 Nm).
IPOPT_BOUND_RELAX = 1e-8 * U_MAX
# The end state is a linear equality constraint of the NLP, met to IPOPT's tol (1e-9) or better
# (measured 1e-27): 1e-9 in the inf-norm of the state.
TERMINAL_TOL = 1e-9
# interval lengths from node times: round-off of sums of ~0.5 s (measured 2e-17 s)
GRID_TOL = 1e-12

T_STAR_ANCHOR = 0.471
SETTLE_ANCHOR_1E2 = 0.400
T_STAR_TOTAL_ANCHOR = 0.485


@pytest.fixture(scope="module")
def robot():
    return build_robot()


@pytest.fixture(scope="module")
def mt(robot) -> MinTimeResult:
    return min_time(robot, Q_START, Q_GOAL, U_MAX, "mpc", n_intervals=N)


@pytest.fixture(scope="module")
def st(robot, mt) -> SettlingResult:
    return min_settling(robot, Q_START, Q_GOAL, U_MAX, tol=1e-2, init=mt, n1=N, dt2=0.02)


def test_min_time_converges_near_anchor(mt):
    assert mt.success, mt.status
    assert mt.x.shape == (N + 1, 8) and mt.u.shape == (N, 2) and mt.t.shape == (N + 1,)
    # N equal intervals of T / N
    np.testing.assert_allclose(np.diff(mt.t), mt.T / N, rtol=0, atol=GRID_TOL)
    # within the grid's resolution (one interval) of the fine-grid anchor
    assert abs(mt.T - T_STAR_ANCHOR) <= mt.resolution


def test_min_time_resimulation_reaches_target(robot, mt):
    # an independent re-simulation with the package's own RK4 step, 50 steps per interval
    F = discretize(robot.dynamics(), mt.resolution / 50, "rk4", 1)
    x = robot.rest_state(Q_START)
    for k in range(N):
        for _ in range(50):
            x = np.asarray(F(x, mt.tau[k], np.zeros(0))).reshape(-1)
    x_goal = robot.rest_state(Q_GOAL)
    assert np.max(np.abs(x - x_goal)) <= RESIM_TOL
    assert mt.verify_error <= RESIM_TOL
    assert mt.verify_error_ts <= RESIM_TOL  # replayed on a 1 ms zero-order hold
    # the OCP's shooting nodes agree with the package's re-simulation at every interval
    # boundary (the samples at multiples of T / N), not only at the end
    idx = np.array([np.argmin(np.abs(mt.sim_t - tk)) for tk in mt.t])
    np.testing.assert_allclose(mt.sim_t[idx], mt.resolution * np.arange(N + 1), atol=GRID_TOL)
    assert np.max(np.abs(mt.x - mt.sim_x[idx])) <= RESIM_TOL
    # and the last node is the target rest state (the OCP's terminal constraint)
    assert np.max(np.abs(mt.x[-1] - x_goal)) <= TERMINAL_TOL


def test_min_time_respects_input_bound(robot, mt):
    # IPOPT's own solution, before the plan is clipped to the bound
    assert mt.max_tau_violation <= IPOPT_BOUND_RELAX
    np.testing.assert_allclose(mt.tau - mt.u, np.tile(robot.gravity(Q_GOAL), (N, 1)), atol=1e-12)
    # minimum time is bang-bang: the bound is active on a good share of the intervals
    assert np.mean(np.abs(mt.u) > 0.99 * U_MAX) > 0.3


def test_min_time_without_gravity_compensation(robot):
    """gravity_compensation=False: the applied torque is the bounded input itself."""
    ng = min_time(robot, Q_START, Q_GOAL, U_MAX, "mpc", n_intervals=N, gravity_compensation=False)
    assert ng.success, ng.status
    np.testing.assert_array_equal(ng.tau_offset, 0.0)
    np.testing.assert_array_equal(ng.tau, ng.u)
    assert ng.max_tau_violation <= IPOPT_BOUND_RELAX


def test_total_torque_bound_is_slower(robot, mt):
    tot = min_time(robot, Q_START, Q_GOAL, U_MAX, "total", n_intervals=N)
    assert tot.success, tot.status
    # bound_on total: u in [-U_MAX - g, U_MAX - g], scaled by max |bound| = U_MAX + |g|, so
    # IPOPT's relaxation is 1e-8 of that (measured 1.05e-6 Nm, above 1e-8 * U_MAX)
    relax_total = 1e-8 * (U_MAX + np.abs(robot.gravity(Q_GOAL)).max())
    assert tot.max_tau_violation <= relax_total
    assert abs(tot.T - T_STAR_TOTAL_ANCHOR) <= tot.resolution
    assert tot.T > mt.T


def test_min_settling_below_min_time(mt, st):
    assert st.success, st.status
    assert st.t1 <= mt.T
    assert abs(st.t1 - SETTLE_ANCHOR_1E2) <= st.resolution
    # the re-simulation stays in the band after t1 and ends at rest at the target
    assert st.max_band_excess <= st.band_slack * st.tol
    assert st.sim_settling_time <= st.t1 + 1e-9
    assert st.verify_error <= RESIM_TOL
    assert st.max_tau_violation <= IPOPT_BOUND_RELAX
    # phase 1: n1 intervals of t1 / n1; phase 2: n2 intervals of (T_end - t1) / n2
    np.testing.assert_allclose(np.diff(st.t[: st.n1 + 1]), st.t1 / st.n1, rtol=0, atol=GRID_TOL)
    h2 = (st.T_end - st.t1) / st.n2
    np.testing.assert_allclose(np.diff(st.t[st.n1 :]), h2, rtol=0, atol=GRID_TOL)
    assert st.t.shape == (st.n1 + st.n2 + 1,)


def test_settling_time_rule():
    """One rule for the closed loop and the limits' re-simulation: the first sample after
    the last one outside the band; the start if never outside; NaN if still outside at the
    end (the limits' own copy used to return the last sample then)."""
    t = np.linspace(0, 1, 11)
    err = np.zeros(11)
    err[:4] = 1.0  # outside until t = 0.3, inside from t = 0.4
    assert settling_time(t, err, 0.1) == pytest.approx(0.4)
    assert settling_time(t, np.zeros(11), 0.1) == 0.0
    err[-1] = 1.0
    assert math.isnan(settling_time(t, err, 0.1))


def test_hdf5_round_trip(tmp_path, mt, st):
    path = tmp_path / "sub" / "limits.h5"
    write_limits(path, [mt, st], {"config_digest": "abc", "n": N, "arr": np.arange(2)})
    assert not list(path.parent.glob("*.tmp"))  # atomic: no temp file left behind
    data = read_limits(path)
    prov = data["provenance"]
    assert prov["config_digest"] == "abc" and prov["n"] == N
    np.testing.assert_array_equal(prov["arr"], [0, 1])
    # the common provenance of every flexjoint file
    assert {"git_revision", "created", "version_casadi", "flexjoint_version"} <= set(prov)
    got_mt = data["results"]["min_time"]
    got_st = data["results"]["settling_tol_1e-02"]
    assert isinstance(got_mt, MinTimeResult) and isinstance(got_st, SettlingResult)
    assert got_mt.T == mt.T and got_mt.bound_on == "mpc" and got_mt.success is True
    np.testing.assert_array_equal(got_mt.u, mt.u)
    np.testing.assert_array_equal(got_st.x, st.x)
    assert got_st.t1 == st.t1 and got_st.tol == st.tol
    assert data["summary"]["T_star"] == mt.T
    assert data["summary"]["settling"]["0.01"]["t1"] == st.t1


def test_reader_rejects_wrong_schema_and_kind(tmp_path, mt):
    path = tmp_path / "limits.h5"
    write_limits(path, {"min_time": mt}, {})
    with h5py.File(path, "a") as fh:
        fh.attrs["schema_version"] = 99
    with pytest.raises(LimitsError, match="schema_version 99") as e:
        read_limits(path)
    assert "\n" not in str(e.value)
    with h5py.File(path, "a") as fh:
        fh.attrs["schema_version"] = SCHEMA_VERSION
        fh.attrs["kind"] = "run"
    with pytest.raises(LimitsError, match="found kind 'run', expected 'limits'"):
        read_limits(path)
    with pytest.raises(LimitsError, match="file not found"):
        read_limits(tmp_path / "missing.h5")


def test_limits_command(tmp_path):
    from flexjoint.config import load

    cfg_path = tmp_path / "exp.yaml"
    cfg_path.write_text(
        "name: lim\ncase: {name: case1, q_start: [0, 0], "
        "q_goal: [pi/4, pi/4]}\nmpc: {u_max: 100, bound_on: mpc}\n"
    )
    cfg = load(cfg_path)
    out = tmp_path / "lim.h5"
    s = limits_command(cfg, tol_list=(1e-2,), out=out, n_intervals=N)
    assert abs(s["T_star"] - T_STAR_ANCHOR) <= s["T_star_resolution"]
    assert s["settling"]["0.01"]["t1"] <= s["T_star"]
    assert s["T_star_verify_error"] <= RESIM_TOL and s["case"] == "case1"
    data = read_limits(out)
    assert data["provenance"]["config_digest"] == cfg.digest
    assert set(data["results"]) == {"min_time", "settling_tol_1e-02"}
