"""Fault injection: every run completes with finite, bounded torques and records failures."""

import dataclasses

import casadi as ca
import numpy as np

from flexjoint.config import load
from flexjoint.control import FALLBACK_GRAVITY, FALLBACK_PLAN
from flexjoint.experiments.simulate import run
from flexjoint.model.elastic import CubicLaw

U_MAX = 100.0


@dataclasses.dataclass(frozen=True)
class NaNOutsideLaw(CubicLaw):
    """The true cubic law, but NaN wherever some |z_i| exceeds z_max (a broken learned model)."""

    z_max: float = 0.03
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


def _check_safe(res):
    tau = res.trajectory.tau
    assert np.all(np.isfinite(tau))
    assert np.all(np.abs(res.trajectory.tau_mpc) <= U_MAX + 1e-9)
    assert np.all(np.isfinite(res.trajectory.q))
    assert res.metrics["n_fallback"] == np.count_nonzero(res.solver.status != 0)


def test_learned_model_with_nan_region(configs_dir):
    law = NaNOutsideLaw((1e3, 1e3), (1e2, 1e2))
    res = run(_cfg(configs_dir), law=law)
    _check_safe(res)
    # the deflection leaves the valid region during the fast motion: failures are recorded
    assert res.metrics["n_solver_fail"] > 0
    assert set(np.unique(res.solver.status)) <= {0, FALLBACK_PLAN, FALLBACK_GRAVITY}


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
    _check_safe(res)
    assert res.metrics["n_solver_fail"] > 0


def test_fallback_counts_reach_the_file(configs_dir, tmp_path):
    from flexjoint.experiments.results import read_run, write_run

    res = run(_cfg(configs_dir, "mpc.qp_max_iter=1", "sim.duration=0.05"))
    back = read_run(write_run(tmp_path / "r.h5", res))
    assert back.metrics["n_solver_fail"] == res.metrics["n_solver_fail"] > 0
    np.testing.assert_array_equal(back.solver.status, res.solver.status)
