"""The whole study from one file: collect, train, simulate every experiment, limits, report.

The study file is described in :mod:`flexjoint.config.study`. Resumable: an output whose
stored digest equals the current one is reused (for a run: its resolved config and, with a
learned predictor, the model's training and dataset digests); a changed config or a retrained
model re-runs. Every stage says what it ran and what it reused.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..config.study import load_study, validate_study


def _learning_stages(study, force: bool, echo, summary: dict) -> None:
    """Datasets and models, in order (later stages depend on them)."""
    from ..learning import commands as lc

    for it in study.collect:
        out = study.results / it["out"]
        cfg_path = study.source.parent / it["config"]
        if not force and lc.is_current(out, cfg_path, kind="dataset"):
            echo(f"reuse   collect {it['config']} -> {out}")
            summary["reused"].append(str(out))
            continue
        echo(f"run     collect {it['config']} -> {out}")
        lc.collect(cfg_path, out, quiet=True)
        summary["ran"].append(str(out))
    for it in study.train:
        out = study.results / it["out"]
        cfg_path = study.source.parent / it["config"]
        data = study.results / it["data"]
        if not force and lc.is_current(out, cfg_path, kind="model", data=data):
            echo(f"reuse   train {it['config']} ({it['data']}) -> {out}")
            summary["reused"].append(str(out))
            continue
        echo(f"run     train {it['config']} ({it['data']}) -> {out}")
        lc.train(cfg_path, data, out, quiet=True)
        summary["ran"].append(str(out))


def run_study(
    path: str | Path,
    jobs: int = 1,
    echo: Callable[[str], None] = print,
    force: bool = False,
    scheduler: str | None = None,
    quiet: bool = False,
    scheduler_timeout: float | None = None,
) -> dict[str, Any]:
    """Run every stage of the study; returns what ran and what was reused. Every run of the
    study is loaded and validated before any work; the runs go through the sweep engine
    (:mod:`flexjoint.experiments.sweep`: Dask, embedded or at ``scheduler``)."""
    from ..config.sweep import validate
    from ..io.h5 import check_output_dir
    from .sweep import Engine, plan, run_points, write_manifest

    study = load_study(path)
    check_output_dir(study.results)
    points = validate_study(study)
    sweep_points = [(s, list(validate(s))) for s in study.sweeps]  # all before any work
    study.results.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"ran": [], "reused": []}
    t_start = time.perf_counter()
    _learning_stages(study, force, echo, summary)
    todo, secs, reused = plan(points, study.results, force, echo)
    summary["reused"] += [r["file"] for r in reused]
    rows = list(reused)
    sweep_plans = []
    for s, pts in sweep_points:
        folder = study.results / "sweeps" / s.name
        check_output_dir(folder)
        sweep_plans.append((s, folder, *plan(pts, folder, force, lambda _: None)))
    summary["failed"] = []
    n_sweep = sum(len(t) for _, _, t, _, _ in sweep_plans)
    engine = Engine(jobs, scheduler, scheduler_timeout) if (todo or n_sweep) else None
    try:
        if todo and engine is not None:
            echo(f"running {len(todo)} experiment(s) on {engine.workers} worker(s)")
            done = run_points(
                todo, secs, engine, echo=echo, quiet=quiet, manifest_dir=study.results, done=reused
            )
            for r in done:
                _echo_run(echo, r)
                summary["ran"].append(r["file"])
            rows += done
        write_manifest(study.results, rows)
        summary["failed"] += [r["name"] for r in rows if str(r["status"]).startswith("failed")]
        for s, folder, s_todo, s_secs, s_reused in sweep_plans:
            echo(
                f"{'run' if s_todo else 'reuse':7s} sweep {s.name}: {len(s_todo)} to run, "
                f"{len(s_reused)} reused -> {folder}"
            )
            s_rows = list(s_reused)
            if s_todo and engine is not None:
                s_rows += run_points(
                    s_todo,
                    s_secs,
                    engine,
                    echo=echo,
                    quiet=quiet,
                    manifest_dir=folder,
                    done=s_reused,
                    sweep=s.name,
                )
            write_manifest(folder, s_rows, s.name)
            summary["ran"] += [r["file"] for r in s_rows[len(s_reused) :]]
            summary["reused"] += [r["file"] for r in s_reused]
            summary["failed"] += [
                r["name"] for r in s_rows if str(r["status"]).startswith("failed")
            ]
    finally:
        if engine is not None:
            engine.close()
    for it in study.limits:
        from ..limits.command import run_limits_entry

        out = run_limits_entry(study, it, echo=echo, force=force)
        summary.setdefault("limits", []).append(str(out))
    if study.report is not None:
        from ..report import make_report

        out_dir = study.results / str(study.report.get("out", "report"))
        echo(f"run     report {study.results} -> {out_dir}")
        make_report(study.results, out_dir, echo=echo)
        summary["report"] = str(out_dir)
    summary["wall_time"] = time.perf_counter() - t_start
    echo(
        f"study done in {summary['wall_time']:.1f} s: {len(summary['ran'])} ran, "
        f"{len(summary['reused'])} reused, {len(summary['failed'])} failed"
    )
    return summary


def _echo_run(echo, r):
    if str(r["status"]).startswith("failed"):
        return  # said when it happened
    st = r["settling_time"]
    st_s = "not settled" if st != st else f"{st:.3f} s"
    echo(
        f"done    simulate {r['name']}: final ||q - q_d|| {r['final_error']:.2e} rad, "
        f"settling {st_s}, max |tau| {r['max_abs_tau']:.1f} Nm, solve p50 "
        f"{r['solve_time_p50'] * 1e3:.3f} ms, {r['wall_s']:.1f} s wall -> {r['file']}"
    )
