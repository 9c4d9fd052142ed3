"""The whole study from one file: collect, train, simulate every experiment, limits, report.

The study file is described in :mod:`flexjoint.config.study`. Resumable: an output whose
stored digest equals the current one is reused (for a run: its resolved config and, with a
learned predictor, the model's training and dataset digests); a changed config or a retrained
model re-runs. Every stage says what it ran and what it reused.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from ..config.study import load_study


def _simulate_one(config_path: str, out_path: str) -> dict[str, Any]:
    """Worker: run one experiment and write its result (in a separate process)."""
    from ..config import load
    from .results import write_run
    from .simulate import run

    cfg = load(config_path)
    t0 = time.perf_counter()
    res = run(cfg)
    write_run(out_path, res)
    return {
        "name": cfg.name,
        "out": out_path,
        "wall": time.perf_counter() - t0,
        "metrics": res.metrics,
    }


def run_study(
    path: str | Path, jobs: int = 1, echo: Callable[[str], None] = print, force: bool = False
) -> dict[str, Any]:
    """Run every stage of the study; returns what ran and what was reused. (Long: the stages
    in their order, each a few lines.)"""
    from ..config import ConfigError, load
    from ..io.h5 import check_output_dir
    from .results import stored_digest
    from .simulate import inputs_digest

    study = load_study(path)
    check_output_dir(study.results)
    # every experiment is loaded and checked before any work; each run file is its own
    configs: list = []
    names: dict[str, int] = {}
    for i, exp in enumerate(study.experiments):
        cfg = load(exp)
        if cfg.name in names:
            raise ConfigError(
                str(study.source),
                f"experiments[{i}]",
                f"{exp} and {study.experiments[names[cfg.name]]} (experiments"
                f"[{names[cfg.name]}]) are both named {cfg.name!r}: both would "
                f"write {study.results / (cfg.name + '.h5')}",
            )
        names[cfg.name] = i
        configs.append(cfg)
    study.results.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"ran": [], "reused": []}
    t_start = time.perf_counter()

    # 1-2. datasets and models (sequential: later stages depend on them)
    if study.collect or study.train:
        from ..learning import commands as lc

        for it in study.collect:
            out = study.results / it["out"]
            cfg_path = study.source.parent / it["config"]
            if not force and lc.is_current(out, cfg_path, kind="dataset"):
                echo(f"reuse   collect {it['config']} -> {out}")
                summary["reused"].append(str(out))
                continue
            echo(f"run     collect {it['config']} -> {out}")
            lc.collect(cfg_path, out)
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
            lc.train(cfg_path, data, out)
            summary["ran"].append(str(out))

    # 3. experiments, in parallel
    todo: list[tuple[str, str]] = []
    for exp, cfg in zip(study.experiments, configs):
        out = study.results / f"{cfg.name}.h5"
        if not force and out.exists() and stored_digest(out, "inputs_digest") == inputs_digest(cfg):
            echo(f"reuse   simulate {cfg.name} -> {out}")
            summary["reused"].append(str(out))
        else:
            todo.append((str(exp), str(out)))
    if todo:
        echo(f"running {len(todo)} experiment(s) on {max(1, jobs)} worker(s)")
        if jobs <= 1:
            for exp_s, out_s in todo:
                r = _simulate_one(exp_s, out_s)
                _echo_run(echo, r)
                summary["ran"].append(out_s)
        else:
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                futs = [pool.submit(_simulate_one, e, o) for e, o in todo]
                for fut in as_completed(futs):
                    r = fut.result()
                    _echo_run(echo, r)
                    summary["ran"].append(r["out"])

    # 4. limits (optional) and report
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
        f"{len(summary['reused'])} reused"
    )
    return summary


def _echo_run(echo, r):
    m = r["metrics"]
    st = m["settling_time"]
    st_s = "not settled" if st != st else f"{st:.3f} s"
    echo(
        f"done    simulate {r['name']}: final ||q - q_d|| {m['final_error']:.2e} rad, "
        f"settling {st_s}, max |tau| {m['max_abs_tau']:.1f} Nm, solve p50 "
        f"{m['solve_time_p50'] * 1e3:.3f} ms, {r['wall']:.1f} s wall -> {r['out']}"
    )
