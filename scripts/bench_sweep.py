"""Scale of the sweep engine, measured: parallel efficiency, per-task overhead, driver memory.

    .venv/bin/python scripts/bench_sweep.py [--points 100] [--duration 1.5] [--big 0]

A set-point sweep (case-1 start, goals on a grid across the workspace, near-limit design,
``--duration`` s closed loops) is run three ways in one process, one after the other:

1. serially in this process, without Dask (the baseline: the work itself);
2. on an embedded LocalCluster of 1 worker;
3. on an embedded LocalCluster of 2 workers.

Every process builds the design's solver functions once before the clock starts (a worker's
one-time start-up, not a per-task cost; the big sweep below includes it).

A fourth measurement, two plain processes without Dask (each half of the points), gives the
machine's own ceiling: on a VM two vCPUs may be hyperthreads of one core.

Printed: wall times, parallel efficiency T1 / (2 T2) (target >= 90 %), the engine's overhead
per task (T1 - T_serial) / tasks as a share of a task (target <= 5 %), and the driver's
resident memory after each sweep. ``--big 1000`` then runs a sweep of that many points on 2
workers and prints its wall time and the driver's memory again (flat: results are files).
Result files go to a temporary folder that is removed at the end.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def rss_mib() -> float:
    """Resident memory of this process [MiB] (Linux /proc; NaN elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        return float("nan")


def goals(k: int) -> list[list[float]]:
    """k set points on a grid across the workspace (joint 1 in [-1.2, 1.2], joint 2 in
    [-1, 1] rad), in a fixed order."""
    side = int(np.ceil(np.sqrt(k)))
    g1, g2 = np.linspace(-1.2, 1.2, side), np.linspace(-1.0, 1.0, side)
    pts = [[round(float(a), 6), round(float(b), 6)] for a in g1 for b in g2]
    return pts[:k]


def sweep_points(k: int, duration: float, out_dir: Path):
    from flexjoint.config.sweep import parse_sweep, validate
    from flexjoint.experiments.sweep import plan

    data = {
        "name": "bench",
        "base": "experiments/case1_nominal_near_limit.yaml",
        "set": [f"sim.duration={duration}"],
        "run_name": "bench_{case_q_goal}",
        "axes": {"case.q_goal": {"values": goals(k), "labels": [f"g{i:04d}" for i in range(k)]}},
    }
    sweep = parse_sweep(data, "<bench_sweep>", ROOT / "configs", "bench")
    points = list(validate(sweep))
    jobs, secs, _ = plan(points, out_dir, force=True, echo=lambda s: None)
    return jobs, secs


def timed_engine(jobs, secs, workers: int, warm: bool = True) -> tuple[float, int, list]:
    from flexjoint.experiments.sweep import Engine, batches, run_batch, run_points

    with Engine(workers) as engine:
        if warm:  # each worker builds the design's solver functions once, before the clock
            engine.client.run(run_batch, jobs[:1])
        n_tasks = len(batches(jobs, secs, engine.workers))
        t0 = time.perf_counter()
        rows = run_points(jobs, secs, engine, echo=lambda s: None, quiet=True)
        wall = time.perf_counter() - t0
    return wall, n_tasks, rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100)
    ap.add_argument("--duration", type=float, default=1.5, help="closed loop [s]")
    ap.add_argument("--big", type=int, default=0, help="then a sweep of this many points")
    a = ap.parse_args()
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    from flexjoint.experiments.sweep import batches, run_batch

    tmp = Path(tempfile.mkdtemp(prefix="flexjoint-bench-sweep-"))
    try:
        jobs, secs = sweep_points(a.points, a.duration, tmp)
        run_batch(jobs[:1])  # compile (or load) the solver functions once, outside the clock
        print(f"{len(jobs)} points, {a.duration:g} s closed loops (near-limit design)")
        print(f"driver memory at start: {rss_mib():.0f} MiB")

        tasks_1 = batches(jobs, secs, 1)
        t0 = time.perf_counter()
        serial = [r for t in tasks_1 for r in run_batch(t)]
        t_serial = time.perf_counter() - t0
        failed = sum(str(r["status"]).startswith("failed") for r in serial)
        print(f"serial, no Dask:     {t_serial:7.1f} s  ({failed} failed)")

        t1, n1, _ = timed_engine(jobs, secs, 1)
        print(f"Dask, 1 worker:      {t1:7.1f} s  ({n1} tasks), driver {rss_mib():.0f} MiB")
        t2, n2, rows = timed_engine(jobs, secs, 2)
        print(f"Dask, 2 workers:     {t2:7.1f} s  ({n2} tasks), driver {rss_mib():.0f} MiB")

        # the machine's own ceiling: two plain processes, no Dask (two vCPUs may share a core)
        import multiprocessing as mp

        halves = [[j for i, j in enumerate(jobs) if i % 2 == k] for k in (0, 1)]
        with mp.get_context("spawn").Pool(2) as pool:
            pool.map(run_batch, [jobs[:1], jobs[1:2]])  # start-up and compile cache, unclocked
            t0 = time.perf_counter()
            pool.map(run_batch, halves)
            t_pool = time.perf_counter() - t0
        ceiling = t_serial / (2 * t_pool)
        print(f"2 plain processes:   {t_pool:7.1f} s  (machine ceiling {100 * ceiling:.1f} %)")

        eff = t1 / (2 * t2)
        per_task = t_serial / max(n1, 1)
        overhead = (t1 - t_serial) / max(n1, 1)
        print(
            f"parallel efficiency 1 -> 2 workers: {100 * eff:.1f} % (target >= 90 %; "
            f"{100 * eff / ceiling:.1f} % of the machine's ceiling)\n"
            f"engine overhead per task: {1e3 * overhead:.1f} ms of a {per_task:.2f} s task "
            f"= {100 * overhead / per_task:.1f} % (target <= 5 %)"
        )
        same = all(
            r["final_error"] == s["final_error"]
            for r, s in zip(
                sorted(rows, key=lambda r: r["name"]), sorted(serial, key=lambda r: r["name"])
            )
        )
        print(f"Dask rows equal the serial rows: {same}")

        if a.big:
            shutil.rmtree(tmp)
            tmp.mkdir()
            jobs, secs = sweep_points(a.big, a.duration, tmp)
            tb, nb, rows = timed_engine(jobs, secs, 2, warm=False)
            failed = sum(str(r["status"]).startswith("failed") for r in rows)
            print(
                f"{a.big} points on 2 workers: {tb:.1f} s ({nb} tasks, {failed} failed), "
                f"driver {rss_mib():.0f} MiB"
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
