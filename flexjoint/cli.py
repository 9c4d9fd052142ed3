"""The flexjoint command line: thin wrappers around the library, no numerics here.

Every user error (bad config, missing or foreign file) prints one line ``error: ...`` and exits
with code 2, without a traceback and without writing anything.
"""

from __future__ import annotations

import json
import math
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import List, Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Learning-based NMPC experiments for robots with nonlinear elastic "
                       "joints.")

EXIT_USER_ERROR = 2


def _fail(msg: str) -> None:
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(EXIT_USER_ERROR)


def _user_errors():
    """Exception types that are the user's input, reported in one line."""
    from .config import ConfigError
    from .results import ResultFileError

    errs = [ConfigError, ResultFileError]
    try:
        from .learning.errors import FileFormatError

        errs.append(FileFormatError)
    except ImportError:
        pass
    try:
        from .limits import LimitsError

        errs.append(LimitsError)
    except ImportError:
        pass
    return tuple(errs)


@contextmanager
def _cli_errors(what: str = "result", out: Path | None = None):
    """User errors -> one line and exit 2; Ctrl-C -> exit 130, saying nothing was written."""
    try:
        yield
    except _user_errors() as e:
        _fail(str(e))
    except KeyboardInterrupt:
        where = f" ({out} is unchanged)" if out is not None else ""
        typer.echo(f"interrupted: no {what} was written{where}", err=True)
        raise typer.Exit(130)


def _load(config: Path, overrides: list[str]):
    from .config import load

    return load(config, overrides or [])


def _fmt(v, unit="", scale=1.0, digits=4) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "not settled" if unit == "s" else "n/a"
    return f"{v * scale:.{digits}g} {unit}".strip()


def print_summary(res, console=None) -> None:
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    m = res.metrics
    tab = Table(title=f"{res.name}  ({res.provenance.get('scenario')}, "
                      f"{res.provenance.get('case')}, solver {res.provenance.get('solver')})",
                show_header=False)
    tab.add_column("metric")
    tab.add_column("value", justify="right")
    rows = [
        ("final ||q - q_d||", _fmt(m["final_error"], "rad")),
        (f"settling time ({m['settle_tol']:g} rad)", _fmt(m["settling_time"], "s")),
        ("settling time (2 % band)", _fmt(m["settling_time_2pct"], "s")),
        ("max |tau|", _fmt(m["max_abs_tau"], "Nm")),
        ("max |tau_MPC|", _fmt(m["max_abs_tau_mpc"], "Nm")),
        ("solve time p50 / p99", f"{m['solve_time_p50'] * 1e3:.3f} / "
                                 f"{m['solve_time_p99'] * 1e3:.3f} ms"),
        ("real-time factor", f"{m['real_time_factor']:.2f} x"),
        ("solver failures / fallbacks", f"{m['n_solver_fail']} / {m['n_fallback']}"),
    ]
    if "psi_rmse" in m:
        rows.append(("psi prediction RMSE", _fmt(m["psi_rmse"], "Nm")))
    for r in rows:
        tab.add_row(*r)
    console.print(tab)


def _check_overwrite(out: Path, digest: str, force: bool) -> None:
    from .results import stored_digest

    if out.exists() and not force:
        d = stored_digest(out)
        if d != digest:
            _fail(f"{out}: exists and holds a run of a different config "
                  f"(or is not a run file); use --force to overwrite")


@app.command()
def simulate(
    config: Path = typer.Argument(..., help="experiment YAML"),
    out: Optional[Path] = typer.Option(None, "--out", "-o",
                                       help="result file (default results/<name>.h5)"),
    set_: List[str] = typer.Option([], "--set", help="override: key.path=value (repeatable)"),
    force: bool = typer.Option(False, "--force", help="overwrite a result of another config"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress bar"),
):
    """Run one closed-loop experiment and write one HDF5 result file."""
    with _cli_errors("result"):
        cfg = _load(config, set_)
        out = out or Path("results") / f"{cfg.name}.h5"
        _check_overwrite(out, cfg.digest, force)
    with _cli_errors("result", out):
        from rich.progress import (BarColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)

        from .results import write_run
        from .simulate import run

        with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                      TextColumn("{task.completed}/{task.total} steps"), TimeElapsedColumn(),
                      TimeRemainingColumn(), disable=quiet, transient=True) as prog:
            task = prog.add_task(f"simulate {cfg.name}", total=1)

            def cb(k, total):
                prog.update(task, completed=k, total=total)

            res = run(cfg, progress=cb)
        write_run(out, res)
    print_summary(res)
    typer.echo(f"wrote {out}")


@app.command("check-config")
def check_config(
    config: Path = typer.Argument(..., help="experiment YAML"),
    set_: List[str] = typer.Option([], "--set", help="override: key.path=value (repeatable)"),
    show: bool = typer.Option(False, "--show", help="print the resolved config"),
):
    """Validate a config (and overrides) without running anything."""
    with _cli_errors("file"):
        cfg = _load(config, set_)
    if show:
        typer.echo(cfg.text)
    typer.echo(f"ok: {config} ({cfg.name}: {cfg.robot.n_links} links, scenario "
               f"{cfg.scenario.name}, case {cfg.case.name}, solver {cfg.mpc.solver})")


@app.command()
def bench(
    config: Path = typer.Argument(Path("configs/experiments/case1_nominal.yaml"),
                                  help="experiment YAML (default: case 1 nominal)"),
    set_: List[str] = typer.Option([], "--set", help="override: key.path=value (repeatable)"),
    duration: Optional[float] = typer.Option(None, help="simulated time [s] (default config)"),
    extra: bool = typer.Option(True, "--extra/--no-extra",
                               help="also time exact RTI, the near-limit design and the GP"),
):
    """Fast solver vs converged reference on the same closed loop, in one process."""
    from .config import load

    with _cli_errors("file"):
        cfg = _load(config, set_)
    from .bench import fast_row, gp_model_for_bench, run_bench

    summary = run_bench(cfg, duration=duration, echo=typer.echo)
    if extra:
        typer.echo("more rows (fast solver only):")
        rows = []
        root = Path(__file__).resolve().parents[1] / "configs" / "experiments"
        try:
            rows.append(fast_row(load(config, [*set_, "mpc.hessian_refresh=1"]),
                                 "exact RTI (Hessian every step)", typer.echo, duration))
            nl = root / "case1_nominal_near_limit.yaml"
            if nl.exists():
                rows.append(fast_row(load(nl), "near-limit design (30 x 10 ms, RK4)",
                                     typer.echo))
            model = gp_model_for_bench(Path("results"), echo=typer.echo)
            gp_cfg = load(root / "case1_offline_gp_rich.yaml",
                          [f"scenario.predictor.model={model.resolve()}"])
            rows.append(fast_row(gp_cfg, "offline GP, 100 points", typer.echo, duration))
        except _user_errors() as e:
            typer.echo(f"  (extra rows skipped: {e})")
        summary["rows"] = rows
    typer.echo(json.dumps(summary))


def _refuse_foreign(out: Path, config: Path, kind: str, force: bool, set_, data=None):
    if out.exists() and not force:
        from .learning.commands import is_current

        if not is_current(out, config, kind, data=data, overrides=set_):
            _fail(f"{out}: exists and is not a {kind} of this config; use --force to overwrite")


@app.command()
def collect(
    config: Path = typer.Argument(..., help="collect YAML (configs/learning/collect_*.yaml)"),
    out: Path = typer.Option(..., "--out", "-o", help="dataset file to write (HDF5)"),
    set_: List[str] = typer.Option([], "--set", help="override: key.path=value (repeatable)"),
    force: bool = typer.Option(False, "--force", help="overwrite a dataset of another config"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
):
    """Excite the true plant and write a dataset of (q - theta, psi) points."""
    from .learning.commands import collect as _collect

    with _cli_errors("dataset", out):
        _refuse_foreign(out, config, "dataset", force, set_)
        _collect(config, out, set_, quiet=quiet)


@app.command()
def train(
    config: Path = typer.Argument(..., help="train YAML (configs/learning/train.yaml)"),
    data: Path = typer.Option(..., "--data", "-d", help="dataset file (flexjoint collect)"),
    out: Path = typer.Option(..., "--out", "-o", help="model file to write (HDF5)"),
    set_: List[str] = typer.Option([], "--set", help="override: key.path=value (repeatable)"),
    force: bool = typer.Option(False, "--force", help="overwrite a model of another config"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
):
    """Fit the GP and the shallow NN, compare them by training-set size, store both."""
    from .learning.commands import train as _train

    with _cli_errors("model", out):
        _refuse_foreign(out, config, "model", force, set_, data=data)
        _train(config, data, out, set_, quiet=quiet)


@app.command()
def limits(
    config: Path = typer.Argument(..., help="experiment YAML (robot, case, torque bound)"),
    out: Optional[Path] = typer.Option(None, "--out", "-o",
                                       help="limits file (default results/limits/<case>.h5)"),
    tol: List[float] = typer.Option([1e-2, 1e-3], "--tol", help="settling tolerances [rad]"),
    set_: List[str] = typer.Option([], "--set", help="override: key.path=value (repeatable)"),
    n_intervals: int = typer.Option(60, "--n-intervals", min=4, help="OCP grid intervals"),
    force: bool = typer.Option(False, "--force", help="overwrite limits of another setting"),
):
    """Minimum rest-to-rest time T* and minimum settling times under the torque bound."""
    from .limits_cli import limits_main

    with _cli_errors("limits file", out):
        limits_main(config, set_, out, tuple(tol), echo=typer.echo, force=force,
                    n_intervals=n_intervals)


@app.command()
def report(
    results_dir: Path = typer.Argument(Path("results"), help="folder with result files"),
    out: Path = typer.Option(Path("results/report"), "--out", "-o", help="report folder"),
):
    """Figures and tables (Markdown, CSV) from result files; re-runs nothing."""
    from .report import make_report

    with _cli_errors("report"):
        make_report(results_dir, out, echo=typer.echo)


@app.command()
def reproduce(
    study: Path = typer.Argument(Path("configs/study.yaml"), help="study YAML"),
    jobs: int = typer.Option(0, "--jobs", "-j", help="parallel runs (default: CPU count)"),
    force: bool = typer.Option(False, "--force", help="re-run everything"),
):
    """Collect, train, run every experiment and report: the whole study, resumable."""
    import os

    from .reproduce import run_study

    with _cli_errors("partial result (finished runs are kept)"):
        run_study(study, jobs=jobs or (os.cpu_count() or 1), echo=typer.echo, force=force)


def main() -> None:  # console script entry point
    import os

    # the NMPC's matrices are small: BLAS threads only add overhead and contention
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:
        app()
    except KeyboardInterrupt:
        typer.echo("interrupted: no result was written", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
