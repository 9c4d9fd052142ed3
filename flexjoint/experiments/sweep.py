"""Many closed loops on Dask: an embedded LocalCluster by default, or an existing cluster.

:func:`run_points` takes validated points (a name, a base config, overrides), reuses every
point whose result file holds the same inputs digest, batches the rest into tasks of about a
second of work (neighbours share a design, so a worker's in-process cache of compiled solver
functions serves the next point), runs them on the workers, each writing its HDF5 file
atomically to a folder every worker can see, and returns one manifest row per point. Results
are files, not futures held in memory: each task returns a few numbers per point and is
released when done. A worker that dies mid-task has its task retried by Dask (the points of a
killed task that already finished are kept: their files hold the same digest and are reused).

The manifest (``manifest.csv`` and ``manifest.h5`` in the output folder: the axes values,
status, key metrics and file of every point) is written at the end and on Ctrl-C.
"""

from __future__ import annotations

import csv
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

Echo = Callable[[str], None]
TASK_SECONDS = 1.0  # aim for at least this much work per task (engine overhead stays small)
WALL_PER_SIM_SECOND = 0.4  # rough wall time of one simulated second of a closed loop [s]
MANIFEST_METRICS = (
    "final_error",
    "settling_time",
    "settling_time_2pct",
    "rms_error",
    "max_abs_tau",
    "solve_time_p50",
    "solve_time_p99",
    "n_solver_fail",
    "psi_rmse",
    "real_time_factor",
)


@dataclass(frozen=True)
class Job:
    """One point to run: its name, base config, overrides, result file and the manifest
    fields of its axes."""

    name: str
    base: str
    overrides: tuple[str, ...]
    out: str
    axes: tuple[tuple[str, Any], ...] = ()


def run_job(job: Job) -> dict[str, Any]:
    """Load, run, write one point (in a worker). Failures of the run are recorded in the row,
    never raised: one bad point does not stop a sweep."""
    from ..config import load
    from .results import write_run
    from .simulate import run

    t0 = time.perf_counter()
    row: dict[str, Any] = {"name": job.name, "file": job.out, **dict(job.axes)}
    try:
        cfg = load(job.base, [*job.overrides, f"name={job.name}"])
        res = run(cfg)
        write_run(job.out, res)
        row["status"] = str(res.metrics.get("status", "completed"))
        row.update({k: res.metrics.get(k, float("nan")) for k in MANIFEST_METRICS})
    except Exception as e:  # recorded, with its message: the sweep goes on  # noqa: BLE001
        row["status"] = f"failed: {type(e).__name__}: {e}"[:300]
    row["wall_s"] = time.perf_counter() - t0
    return row


def run_batch(jobs: list[Job]) -> list[dict[str, Any]]:
    """A task: a few neighbouring points, one after the other, in one worker process."""
    return [run_job(j) for j in jobs]


def batches(jobs: list[Job], seconds: list[float], workers: int) -> list[list[Job]]:
    """Consecutive jobs grouped into tasks of >= TASK_SECONDS of estimated work, but at least
    2 tasks per worker while there are enough jobs (so no worker idles at the end)."""
    if not jobs:
        return []
    total = sum(seconds)
    target = max(TASK_SECONDS, 0.0)
    if len(jobs) >= 2 * workers:
        target = min(target, total / (2 * workers))
    out, cur, acc = [], [], 0.0
    for j, s in zip(jobs, seconds):
        cur.append(j)
        acc += s
        if acc >= target:
            out.append(cur)
            cur, acc = [], 0.0
    if cur:
        out.append(cur)
    return out


def _ignore_sigint() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


class Engine:
    """A Dask client: an embedded LocalCluster of ``jobs`` single-threaded worker processes,
    or the cluster at ``scheduler`` (``tcp://host:8786``)."""

    CONNECT_TIMEOUT = 10.0  # [s] to reach an existing scheduler (``--scheduler-timeout``)

    def __init__(self, jobs: int = 0, scheduler: str | None = None, timeout: float | None = None):
        from dask.distributed import Client, LocalCluster

        self.cluster = None
        if scheduler:
            wait = self.CONNECT_TIMEOUT if timeout is None else float(timeout)
            try:
                self.client = Client(scheduler, timeout=f"{wait:g}s")
            except ValueError as e:  # not an address at all
                from ..config import ConfigError

                raise ConfigError(
                    "--scheduler",
                    "",
                    f"{scheduler!r} is not a scheduler address ({e}); expected tcp://host:port",
                ) from None
            except (OSError, TimeoutError) as e:
                from ..io.h5 import OutputError

                raise OutputError(
                    scheduler,
                    f"no Dask scheduler reachable there ({e}); start "
                    f"one with `dask scheduler` or drop --scheduler",
                ) from None
        else:
            n = jobs or (os.cpu_count() or 1)
            os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
            os.environ.setdefault("OMP_NUM_THREADS", "1")
            os.environ.setdefault("MKL_NUM_THREADS", "1")
            self.cluster = LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                # its HTTP server on a free port: with None this Dask still served it on
                # :8787 and warned on stderr where that port was taken (another sweep, or a
                # test beside it: the Ctrl-C test's stderr began with that warning, stop 39)
                dashboard_address=":0",
                # Dask's own log lines up to ERROR silenced: after a Ctrl-C a worker's
                # heartbeat racing the closing scheduler logged a traceback at ERROR (2 of ~8
                # full test runs, stop 38: the Ctrl-C test's flake since stop 36); the sweep
                # reports each point's failure itself (its manifest, its summary)
                silence_logs=logging.CRITICAL,
            )
            self.client = Client(self.cluster)
            # Ctrl-C reaches the whole process group: only the driver handles it (it writes
            # the manifest and closes the cluster); workers would print KeyboardInterrupt
            # tracebacks of their running tasks otherwise
            self.client.run(_ignore_sigint)

    @property
    def workers(self) -> int:
        return max(1, len(self.client.scheduler_info().get("workers", {})))

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def run_points(
    jobs: list[Job],
    seconds: list[float],
    engine: Engine,
    echo: Echo = print,
    quiet: bool = False,
    manifest_dir: Path | None = None,
    done: list[dict[str, Any]] | None = None,
    sweep: str = "",
) -> list[dict[str, Any]]:
    """Run ``jobs`` (estimated wall seconds each) on the engine with a progress bar; returns
    the manifest rows (in the order of the jobs). With manifest_dir, the manifest (the rows
    ``done`` before, then these) is written there at the end and on Ctrl-C."""
    from dask.distributed import as_completed
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    rows: dict[str, dict[str, Any]] = {}
    tasks = batches(jobs, seconds, engine.workers)
    failures = 0
    try:
        with Progress(
            TextColumn("[bold]runs"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[failed]} failed"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            disable=quiet,
            transient=True,
        ) as prog:
            bar = prog.add_task("runs", total=len(jobs), failed=0)
            futures = engine.client.map(run_batch, tasks, pure=False, retries=2)
            for fut in as_completed(futures):
                for row in fut.result():
                    rows[row["name"]] = row
                    if str(row["status"]).startswith("failed"):
                        failures += 1
                        echo(f"failed  {row['name']}: {row['status']}")
                    prog.update(bar, advance=1, failed=failures)
                fut.release()
    finally:
        ordered = [rows[j.name] for j in jobs if j.name in rows]
        if manifest_dir is not None:
            write_manifest(manifest_dir, [*(done or []), *ordered], sweep)
    return ordered


def write_manifest(folder: Path, rows: list[dict[str, Any]], sweep: str = "") -> None:
    """manifest.csv and manifest.h5 in folder: one row per point (axes, status, metrics,
    file), both written atomically; ``sweep`` names the sweep the folder holds ('' for a
    study's results folder)."""
    from ..io.h5 import atomic_h5, str_array

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    tmp = folder / f".manifest.{os.getpid()}.csv.tmp"
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        for r in rows:
            w.writerow(["" if r.get(k) is None else r.get(k) for k in keys])
    os.replace(tmp, folder / "manifest.csv")
    with atomic_h5(folder / "manifest.h5", "manifest") as f:
        g = f.create_group("points")
        for k in keys:
            col = [r.get(k) for r in rows]
            if all(
                isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
                for v in col
            ):
                g.create_dataset(k, data=np.asarray(col, dtype=float))
            else:
                g.create_dataset(k, data=str_array(["" if v is None else v for v in col]))
        f.attrs["n_points"] = len(rows)
        f.attrs["sweep"] = sweep


def estimate_seconds(cfg: Any) -> float:
    """Rough wall time of a closed loop [s], for batching (GP predictors cost more)."""
    pred = cfg.scenario.predictor
    factor = 3.0 if pred is not None and pred.law in ("gp", "nn") else 1.0
    return 0.3 + WALL_PER_SIM_SECOND * factor * float(cfg.sim.duration)


def plan(
    points: list[Any], out_dir: Path, force: bool, echo: Echo = print, label: str = "simulate"
) -> tuple[list[Job], list[float], list[dict[str, Any]]]:
    """Validated (point, Config) pairs -> the jobs to run (with estimated seconds) and the
    manifest rows of the points whose file is current (reused)."""
    from .results import stored_digest
    from .simulate import inputs_digest

    todo, secs, reused = [], [], []
    for pt, cfg in points:
        out = out_dir / f"{cfg.name}.h5"
        axes = tuple((k, _plain(v)) for k, v in getattr(pt, "axes", {}).items())
        job = Job(cfg.name, str(pt.base), tuple(pt.overrides), str(out), axes)
        if not force and out.exists() and stored_digest(out, "inputs_digest") == inputs_digest(cfg):
            echo(f"reuse   {label} {cfg.name} -> {out}")
            reused.append(_row_from_file(job))
        else:
            todo.append(job)
            secs.append(estimate_seconds(cfg))
    return todo, secs, reused


def _plain(v: Any) -> Any:
    """A manifest value: a section file by its stem (``configs/mpc/report.yaml`` -> report)."""
    if isinstance(v, str) and (os.path.isabs(v) or v.endswith((".yaml", ".yml"))):
        return Path(v).stem
    return v


def _row_from_file(job: Job) -> dict[str, Any]:
    from .results import read_run

    res = read_run(job.out)
    row: dict[str, Any] = {
        "name": job.name,
        "file": job.out,
        **dict(job.axes),
        "status": str(res.metrics.get("status", "completed")),
    }
    row.update({k: res.metrics.get(k, float("nan")) for k in MANIFEST_METRICS})
    row["wall_s"] = 0.0
    return row


def sweep_command(
    path: Path,
    out: Path | None,
    jobs: int,
    scheduler: str | None,
    force: bool = False,
    echo: Echo = print,
    quiet: bool = False,
    scheduler_timeout: float | None = None,
) -> dict:
    """The body of ``flexjoint sweep``: validate every point, then run the rest on Dask
    (``scheduler_timeout`` [s]: how long to try to reach ``scheduler``)."""
    from ..config.sweep import load_sweep, validate
    from ..io.h5 import check_output_dir

    sweep = load_sweep(path)
    out_dir = Path(out) if out is not None else Path("results") / "sweeps" / sweep.name
    check_output_dir(out_dir)
    points = list(validate(sweep))  # every point, before any task starts
    todo, secs, reused = plan(points, out_dir, force, echo=lambda s: None)
    echo(f"sweep {sweep.name}: {len(points)} points ({len(reused)} reused) -> {out_dir}")
    t0 = time.perf_counter()
    rows = list(reused)
    if todo:
        with Engine(jobs, scheduler, scheduler_timeout) as engine:
            echo(
                f"running {len(todo)} point(s) on {engine.workers} worker(s)"
                + (f" at {scheduler}" if scheduler else "")
            )
            rows += run_points(
                todo,
                secs,
                engine,
                echo=echo,
                quiet=quiet,
                manifest_dir=out_dir,
                done=reused,
                sweep=sweep.name,
            )
    order = {pt.name: i for i, (pt, _) in enumerate(points)}
    rows.sort(key=lambda r: order.get(r["name"], math.inf))
    write_manifest(out_dir, rows, sweep.name)
    failed = [r for r in rows if str(r["status"]).startswith("failed")]
    wall = time.perf_counter() - t0
    echo(
        f"sweep done in {wall:.1f} s: {len(rows)} points, {len(failed)} failed; manifest in "
        f"{out_dir / 'manifest.csv'}"
    )
    return {"rows": rows, "failed": len(failed), "wall_s": wall, "out": str(out_dir)}


__all__ = [
    "Job",
    "Engine",
    "run_points",
    "run_job",
    "run_batch",
    "batches",
    "plan",
    "write_manifest",
    "sweep_command",
    "estimate_seconds",
]
