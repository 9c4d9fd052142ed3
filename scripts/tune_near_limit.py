"""Tuning record of the near-limit NMPC design (configs/mpc/near_limit.yaml).

    .venv/bin/python scripts/tune_near_limit.py [--cases case1,case2] [--only NAME,...]
                                                [--poles] [--duration 1.5]

Runs each candidate below (``--set`` overrides on top of configs/mpc/near_limit.yaml, through
the case{1,2}_nominal_near_limit experiments) in closed loop and prints, per case, the
settling time to sim.settle_tol = 1e-3 rad, its ratio to the minimum settling time (0.422 s /
0.909 s, flexjoint.limits at 1e-3 rad, |u| <= 100 Nm), max |tau_MPC| and the solve-time
percentiles. The targets are ratio <= 1.25 (case 1 <= 0.53 s, case 2 <= 1.14 s).

With ``--poles``, it also prints the slowest closed-loop pole of the controller linearised at
the set point (u = Kx dx + Ku u_prev by finite differences of the first move, plant at Ts):
the tail of the settling is set by that pole, the arrival by the transient, and both matter.

The candidates document the search (see the comments at CANDIDATES; solve times depend on
the load of the machine); ``chosen`` is configs/mpc/near_limit.yaml as it stands.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MIN_SETTLING = {"case1": 0.422, "case2": 0.909}  # [s], 1e-3 rad, |u| <= 100 Nm (issue 5)


def w(link, linkdot, thetadot, smooth, theta=0.0) -> list[str]:
    """Stage-cost overrides (weights.*)."""
    return [
        f"mpc.weights.link={link}",
        f"mpc.weights.linkdot={linkdot}",
        f"mpc.weights.thetadot={thetadot}",
        f"mpc.weights.smooth={smooth}",
        f"mpc.weights.theta={theta}",
    ]


REPORT_LQR = ["mpc.lqr.Q=[10,10,1,1,0,0,0,0]", "mpc.lqr.R=[1,1]"]

# Each candidate: overrides on top of configs/mpc/near_limit.yaml ("chosen" is the file).
# Numbers in the comments: settling to 1e-3 rad, case 1 / case 2 (nominal), measured with this
# script (Euler plant at 1 ms, as in the report). What the search found:
#  * the report's weights with the link cost and the coarse grid ring at 5-9 Hz after the
#    arrival: the slowest closed-loop pole stays near -11 +- 31j 1/s whatever the horizon or
#    the terminal cost (IPOPT gives the same settling as RTI: the cost, not the solver);
#  * the ringing is set by the ratio of the link weight to the input-smoothing weight: a
#    cheap input (smooth 1e-5) under a heavy link weight (1e6) moves the pole to about -20;
#  * a link-velocity weight of 5e-4 s^2 times the link weight removes the overshoot at the
#    arrival (1e-4 overshoots, 2e-3 creeps); the motor velocity weight only slows it down;
#  * then the result depends only on that ratio and on dt_pred: scaling all weights, the
#    smoothing weight (0 .. 1e-4), the horizon (20 .. 50 intervals), the terminal cost and
#    the soft terminal box change the settling by < 1 ms. 5 ms intervals help case 1 (0.469)
#    but not case 2 (1.059) and are more sensitive to linkdot; 10 ms is kept.
CANDIDATES: dict[str, list[str]] = {
    "chosen": [],  # 0.501 / 1.041
    # link-error cost on the report's grid (30 x 1 ms Euler): a 30 ms horizon leaves the set
    # point lightly damped (pole -1.1+16.3j): not settled in 1.0 / 1.5 s. (The colleague's
    # 0.65 / 1.32 s for "link cost alone, 30 x 1 ms" used weights not recorded here.)
    "link_only_30x1ms": [
        "mpc.horizon=30",
        "mpc.dt_pred=0.001",
        "mpc.integrator=euler",
        "mpc.terminal_box.steps=5",
        *REPORT_LQR,
        *w(1000, 0, 1, 0.001),
    ],
    # the chosen design on 30 x 1 ms RK4: 0.601 / not settled in 2 s -- the grid matters too
    "chosen_weights_30x1ms": ["mpc.dt_pred=0.001"],
    # the same cost on 30 x 10 ms RK4
    "link1e3_report_weights": [*REPORT_LQR, *w(1000, 0, 1, 0.001)],  # 0.763 (case 1)
    "link1e4_report_weights": [*REPORT_LQR, *w(1e4, 0, 1, 0.001)],  # 0.674
    "link1e6_smooth1e-5": [*REPORT_LQR, *w(1e6, 0, 1, 1e-5)],  # 0.531
    "linkdot100": w(1e6, 100, 1, 1e-5),  # 0.523
    "linkdot1000": w(1e6, 1000, 1, 1e-5),  # 0.515
    "linkdot2000": w(1e6, 2000, 0, 1e-5),  # 0.581
    "thetadot10": w(1e6, 500, 10, 1e-5),  # 0.528
    "scaled_down_1e5": w(1e5, 50, 0, 1e-5),  # 0.502 / 1.042
    "smooth0": w(1e6, 500, 0, 0.0),  # 0.501 / 1.041
    "dt_pred_5ms": ["mpc.dt_pred=0.005"],  # 0.469 / 1.059
    "dt_pred_20ms": ["mpc.dt_pred=0.02"],  # 0.500 / 1.072
    "horizon20": ["mpc.horizon=20"],  # 0.501 / 1.043
    "soft_box_5": ["mpc.terminal_box.steps=5"],  # 0.501 / 1.041
}


def slowest_pole(cfg) -> complex:
    """Slowest pole [1/s] of the closed loop linearised at the set point."""
    from flexjoint.control import build_controller
    from flexjoint.model import build_robot
    from flexjoint.model.equilibrium import linearize
    from flexjoint.model.integrators import discretize

    robot = build_robot(cfg.robot)
    n = robot.n
    q_d = np.array(cfg.case.q_goal)
    ctrl = build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, q_d)
    xd, eps = ctrl.prob.x_d, 1e-6

    def first_move(x, u_prev):
        ctrl.reset(x)
        ctrl.u_prev[:] = u_prev
        U, ok, *_ = ctrl._solve(x)
        return U[0]

    u0 = first_move(xd, np.zeros(n))
    Kx = np.column_stack(
        [(first_move(xd + eps * e, np.zeros(n)) - u0) / eps for e in np.eye(4 * n)]
    )
    Ku = np.column_stack([(first_move(xd, eps * e) - u0) / eps for e in np.eye(n)])
    F = discretize(robot.dynamics(), cfg.sim.dt, cfg.sim.plant_integrator, cfg.sim.plant_substeps)
    A, B = linearize(F, xd, ctrl.prob.tau_g)
    Acl = np.block([[A + B @ Kx, B @ Ku], [Kx, Ku]])
    ev = np.linalg.eigvals(Acl).astype(complex)
    ev = ev[np.abs(ev) > 1e-12]
    s = np.log(ev) / cfg.sim.dt
    return complex(s[np.argmax(s.real)])


def main(argv=None) -> int:
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="case1,case2")
    ap.add_argument("--scenario", default="nominal", help="nominal or wrong_stiffness")
    ap.add_argument("--only", default="", help="comma-separated candidate names")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        dest="extra",
        help="an extra override for every candidate (repeatable)",
    )
    ap.add_argument("--duration", type=float, default=None, help="sim.duration [s]")
    ap.add_argument("--poles", action="store_true")
    a = ap.parse_args(argv)
    names = [s for s in a.only.split(",") if s] or list(CANDIDATES)
    print(
        f"{'candidate':34} {'case':6} {'settle':>7} {'ratio':>6} {'max|u|':>7} "
        f"{'p50':>6} {'p99':>6} {'fail':>4} {'pole':>16} {'wall':>5}"
    )
    for name in names:
        sets = CANDIDATES[name] + a.extra
        for case in a.cases.split(","):
            dur = a.duration if a.duration else (1.0 if case == "case1" else 1.5)
            cfg = load(
                ROOT / "configs" / "experiments" / f"{case}_{a.scenario}_near_limit.yaml",
                sets + [f"sim.duration={dur}"],
            )
            t0 = time.perf_counter()
            m = run(cfg).metrics
            wall = time.perf_counter() - t0
            st = m["settling_time"]
            ratio = st / MIN_SETTLING[case] if st == st else math.nan
            pole = ""
            if a.poles:
                p = slowest_pole(cfg)
                pole = f"{p.real:.1f}{p.imag:+.1f}j"
            print(
                f"{name:34} {case:6} {st:7.3f} {ratio:6.3f} {m['max_abs_tau_mpc']:7.2f} "
                f"{m['solve_time_p50'] * 1e3:6.2f} {m['solve_time_p99'] * 1e3:6.2f} "
                f"{m['n_solver_fail']:4d} {pole:>16} {wall:5.1f}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
