"""Fault injection: every run completes with finite states, the solvers' plans within the
torque bound, and records failures."""

import dataclasses

import casadi as ca
import numpy as np

from flexjoint.config import load
from flexjoint.control import FALLBACK_GRAVITY, FALLBACK_PLAN, OK
from flexjoint.control.rti import RTIController
from flexjoint.experiments.simulate import run
from flexjoint.model.elastic import CubicLaw

U_MAX = 100.0
# how far a solver's own plan may leave |u| <= U_MAX before the controller clips it [Nm]:
# the RTI accepts QP solutions within FEAS_TOL relative to the bound (1e-4 Nm at 100 Nm) ...
RTI_BOUND_TOL = RTIController.FEAS_TOL * U_MAX
# ... IPOPT relaxes bounds by its default bound_relax_factor 1e-8 relative (1e-6 Nm)
IPOPT_BOUND_TOL = 1e-8 * U_MAX
# beyond this deflection [rad] the broken model returns NaN: the motion of case 1 needs more
# (the first failure comes after ~20 steps), while the start and the target rest states
# (|z| <= 0.018 rad) stay valid, so the controller can recover
NAN_Z_MAX = 0.1


@dataclasses.dataclass(frozen=True)
class NaNOutsideLaw(CubicLaw):
    """The true cubic law, but NaN wherever some |z_i| exceeds z_max (a broken learned model)."""

    z_max: float = NAN_Z_MAX
    name: str = "nan-outside"

    def casadi(self, z, p=None):
        psi = super().casadi(z, p)
        bad = ca.mmax(ca.fabs(z)) > self.z_max
        return ca.if_else(bad, ca.DM.nan(z.shape[0], 1), psi)

    def numpy(self, z):
        psi = super().numpy(z)
        psi[np.abs(z).max(axis=-1) > self.z_max] = np.nan
        return psi


def _cfg(configs_dir, *sets):
    return load(configs_dir / "experiments/case1_nominal.yaml", ["sim.duration=0.2", *sets])


def _check_safe(res, bound_tol=RTI_BOUND_TOL):
    assert np.all(np.isfinite(res.trajectory.q))
    s = res.solver
    # the solver's own plans (NaN on failed steps) stay within the bound before clipping
    assert np.array_equal(np.isnan(s.bound_violation), ~s.solver_ok)
    assert res.metrics["max_bound_violation"] <= bound_tol
    # a fallback is taken exactly on the steps where the solver failed
    assert np.array_equal(s.status != OK, ~s.solver_ok)
    assert res.metrics["n_fallback"] == res.metrics["n_solver_fail"]


def test_learned_model_with_nan_region(configs_dir):
    law = NaNOutsideLaw((1e3, 1e3), (1e2, 1e2))
    res = run(_cfg(configs_dir), law=law)
    _check_safe(res)
    # the deflection leaves the valid region during the fast motion: failures are recorded
    assert res.metrics["n_solver_fail"] > 0
    status = res.solver.status
    first = int(np.argmax(status != OK))
    assert first > 0  # the start is inside the valid region
    # both fallbacks are used, and the controller recovers: solved steps after the first failure
    assert {FALLBACK_PLAN, FALLBACK_GRAVITY} <= set(np.unique(status[first:]))
    assert np.any(status[first:] == OK)


def test_infeasible_hard_terminal_box(configs_dir):
    res = run(_cfg(configs_dir, "mpc.terminal_box.mode=hard", "mpc.terminal_box.eps=1e-4"))
    _check_safe(res)
    # from rest, theta cannot reach a 1e-4 rad box within 30 ms: infeasible QPs, recorded
    assert res.metrics["n_solver_fail"] > 10
    assert np.any(res.solver.status == FALLBACK_GRAVITY)


def test_iteration_cap_of_one_rti(configs_dir):
    res = run(_cfg(configs_dir, "mpc.qp_max_iter=1"))
    _check_safe(res)
    assert res.metrics["n_solver_fail"] > 0


def test_iteration_cap_of_one_ipopt(configs_dir):
    res = run(_cfg(configs_dir, "mpc.solver=ipopt", "mpc.ipopt.max_iter=1", "sim.duration=0.05"))
    _check_safe(res, bound_tol=IPOPT_BOUND_TOL)
    assert res.metrics["n_solver_fail"] > 0


def test_fallback_counts_reach_the_file(configs_dir, tmp_path):
    from flexjoint.experiments.results import read_run, write_run

    res = run(_cfg(configs_dir, "mpc.qp_max_iter=1", "sim.duration=0.05"))
    back = read_run(write_run(tmp_path / "r.h5", res))
    assert back.metrics["n_solver_fail"] == res.metrics["n_solver_fail"] > 0
    np.testing.assert_array_equal(back.solver.status, res.solver.status)
