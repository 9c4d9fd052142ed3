"""Measure T* and the minimum settling times for the report's two set-point cases.

    .venv/bin/python scripts/limits_table.py [--n 60] [--substeps 4] [--total] [--out FILE]

Prints one row per case: T*, minimum settling at 1e-2 and 1e-3 rad (OCP t1 and the value seen
by the re-simulation), the verification errors and the solve times. With --out, the results
of every case are written to FILE_<case>.h5 with :func:`flexjoint.limits.write_limits`.
"""

from __future__ import annotations

import argparse
import math
import time

from flexjoint.limits import min_settling, min_time
from flexjoint.limits.store import write_limits
from flexjoint.model import build_robot

CASES = {
    "case1": ((0.0, 0.0), (math.pi / 4, math.pi / 4)),
    "case2": ((-math.pi / 2, 0.0), (math.pi / 2, 0.0)),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=60, help="intervals (phase 1 for settling)")
    ap.add_argument("--substeps", type=int, default=4)
    ap.add_argument("--u-max", type=float, default=100.0)
    ap.add_argument("--total", action="store_true", help="bound the total torque")
    ap.add_argument("--cases", default="case1,case2")
    ap.add_argument("--tols", default="1e-2,1e-3")
    ap.add_argument("--T-end", type=float, default=None)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    robot = build_robot()
    bound = "total" if a.total else "mpc"
    tols = [float(t) for t in a.tols.split(",")]
    print(f"bound_on={bound} u_max={a.u_max:g} N={a.n} substeps={a.substeps}")
    hdr = (
        f"{'case':6} {'T*':>7} {'h':>6} {'err_ocp':>8} {'err_1ms':>8} {'t_mt':>5} | "
        + " | ".join(f"tol {t:g}: {'t1':>6} {'sim':>6} {'err':>8} {'t':>5}" for t in tols)
    )
    print(hdr)
    for name in a.cases.split(","):
        qs, qg = CASES[name]
        t0 = time.perf_counter()
        mt = min_time(robot, qs, qg, a.u_max, bound, n_intervals=a.n, substeps=a.substeps)
        row = (
            f"{name:6} {mt.T:7.4f} {1e3 * mt.resolution:5.1f}m {mt.verify_error:8.1e} "
            f"{mt.verify_error_ts:8.1e} {mt.solve_time:5.1f}"
        )
        res = {"min_time": mt}
        if not mt.success:
            row += f" [{mt.status}]"
        for tol in tols:
            sr = min_settling(
                robot,
                qs,
                qg,
                a.u_max,
                tol=tol,
                bound_on=bound,
                init=mt,
                n1=a.n,
                substeps=a.substeps,
                T_end=a.T_end,
            )
            res[f"settling_tol_{tol:.0e}"] = sr
            flag = "" if sr.success else f" [{sr.status}]"
            row += (
                f" | {'':>{len(f'tol {tol:g}:')}} {sr.t1:6.4f} {sr.sim_settling_time:6.4f} "
                f"{sr.verify_error:8.1e} {sr.solve_time:5.1f}{flag}"
            )
        print(row, flush=True)
        if a.out:
            write_limits(
                f"{a.out}_{name}.h5",
                res,
                {
                    "case": name,
                    "n_intervals": a.n,
                    "bound_on": bound,
                    "wall_s": time.perf_counter() - t0,
                },
            )


if __name__ == "__main__":
    main()
