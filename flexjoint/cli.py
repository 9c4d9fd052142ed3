"""The flexjoint command line: a thin Typer app; every command's body lives with its concept.

Every user error (bad config, missing or foreign file, refused output) prints one line
``error: ...`` and exits with code 2, without a traceback and without writing anything.
Ctrl-C exits with 130 and says what was (not) written.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Learning-based NMPC experiments for robots with nonlinear elastic joints.",
)

EXIT_USER_ERROR = 2
SET_HELP = "override: key.path=value (repeatable)"


def _user_errors() -> tuple[type[BaseException], ...]:
    """Exception types that are the user's input, reported in one line."""
    from .config import ConfigError
    from .io.h5 import FileFormatError, OutputError
    from .limits.results import LimitsError

    return (ConfigError, FileFormatError, LimitsError, OutputError)


@contextmanager
def _cli_errors(
    what: str = "result", out: Path | None = None, kept: bool = False
) -> Iterator[None]:
    """User errors -> one line and exit 2; Ctrl-C -> exit 130, saying nothing was written
    (``kept``: ``what`` is the whole message: what was kept)."""
    try:
        yield
    except _user_errors() as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(EXIT_USER_ERROR) from None
    except KeyboardInterrupt:
        where = f" ({out} is unchanged)" if out is not None else ""
        msg = what if kept else f"no {what} was written{where}"
        typer.echo(f"interrupted: {msg}", err=True)
        raise typer.Exit(130) from None


@app.command()
def simulate(
    config: Path = typer.Argument(..., help="experiment YAML"),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="result file (default results/<name>.h5)"
    ),
    set_: list[str] = typer.Option([], "--set", help=SET_HELP),
    force: bool = typer.Option(False, "--force", help="overwrite a result of another config"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress bar"),
) -> None:
    """Run one closed-loop experiment and write one HDF5 result file."""
    from .config import load
    from .experiments.commands import check_overwrite, print_summary, run_replace_ok

    with _cli_errors("result"):
        cfg = load(config, set_)
        out = out or Path("results") / f"{cfg.name}.h5"
        check_overwrite(out, cfg.digest, force, cfg.text)
    with _cli_errors("result", out):
        from .experiments.results import write_run
        from .experiments.simulate import run
        from .io.progress import step_progress

        with step_progress(f"simulate {cfg.name}", quiet) as cb:
            res = run(cfg, progress=cb)
        write_run(out, res, replace_ok=run_replace_ok(cfg.digest, force))
    print_summary(res)
    typer.echo(f"wrote {out}")


@app.command("check-config")
def check_config(
    config: Path = typer.Argument(..., help="experiment YAML"),
    set_: list[str] = typer.Option([], "--set", help=SET_HELP),
    show: bool = typer.Option(False, "--show", help="print the resolved config"),
) -> None:
    """Validate a config (and overrides) without running anything."""
    from .experiments.commands import check_config_command

    with _cli_errors("file"):
        check_config_command(config, set_, show, echo=typer.echo)


@app.command()
def bench(
    config: Path | None = typer.Argument(
        None, help="experiment YAML (default: case 1 nominal, shipped with the package)"
    ),
    set_: list[str] = typer.Option([], "--set", help=SET_HELP),
    duration: float | None = typer.Option(None, help="simulated time [s] (default config)"),
    extra: bool = typer.Option(
        True, "--extra/--no-extra", help="also time exact RTI, the near-limit design and the GP"
    ),
    check: bool = typer.Option(
        True,
        "--check/--no-check",
        help="exit 1 if a step of a target's recommended row ran over the period (with no "
        "recommended row in the run: of any row)",
    ),
    out: Path | None = typer.Option(
        None,
        "--out",
        help="also write the JSON summary (the last line printed, with its provenance: config, "
        "versions, git revision, machine) to this file, atomically",
    ),
    targets: bool = typer.Option(
        False,
        "--targets",
        help="run only the targets' recommended rows (and the first row, RTI against IPOPT): "
        "the real-time check of this machine, about a quarter of the bench's time once the "
        "study's GP models exist (results/models; else they are trained first); with --only, "
        "the recommended rows whose label holds the text",
    ),
    only: list[str] = typer.Option(
        [],
        "--only",
        help="run only the extra rows whose label contains this text (any case; repeatable; "
        "the fast-vs-reference row always runs, as the baseline; with --targets, of the "
        "recommended rows)",
    ),
    repeat: int = typer.Option(
        1,
        "--repeat",
        min=1,
        help="run the whole bench this many times, one after the other, and say in how many "
        "runs each target held (a machine's speed changes between runs)",
    ),
) -> None:
    """Fast solver vs converged reference on the same closed loop, in one process, then the
    bench's rows and the targets of issues 13 and 12, each judged on its recommended row.
    Exits 1 when a recommended row missed a deadline (a step over the control period; with
    no recommended row in the run, any row), unless --no-check; with --repeat K, when one
    missed in any run."""
    from .config import ConfigError, load
    from .experiments.bench import packaged_configs

    path = config or packaged_configs() / "experiments" / "case1_nominal.yaml"
    with _cli_errors("file"):
        cfg = load(path, set_)
        if duration is not None:  # validated like the config field it sets
            try:
                cfg = cfg.with_overrides(f"sim.duration={duration!r}")
            except ConfigError as e:
                raise ConfigError("--duration", e.field, e.message) from None
        if targets and not extra:
            raise ConfigError(
                "--targets", "--no-extra", "the recommended rows are extra rows: not both"
            )
        if only and not extra:
            raise ConfigError("--only", "--no-extra", "it picks among the extra rows: not both")
    if out is not None:
        from .io.h5 import check_output_file

        with _cli_errors("file"):
            check_output_file(out)  # before any row runs
    from .experiments.bench import bench_repeated

    with _cli_errors("bench summary", out):  # (an --only that names no row)
        runs, summary = bench_repeated(
            cfg, repeat, duration=duration, extra=extra, echo=typer.echo, only=tuple(only),
            targets=targets,
        )  # fmt: skip
    text = json.dumps(summary)
    typer.echo(text)
    if out is not None:
        from .io.h5 import atomic_text

        with _cli_errors("file", out):
            atomic_text(out, text + "\n")
        typer.echo(f"wrote {out}", err=True)
    if check and not all(r["deadline_check"]["passed"] for r in runs):
        raise typer.Exit(1)


def _refuse_foreign(
    out: Path, config: Path, kind: str, force: bool, set_: list[str], data: Path | None = None
) -> None:
    from .experiments.commands import OutputExistsError
    from .io.h5 import check_output_file
    from .learning.commands import is_current

    check_output_file(out)
    if out.exists() and not force and not is_current(out, config, kind, data=data, overrides=set_):
        raise OutputExistsError(
            out, f"exists and is not a {kind} of this config; use --force to overwrite"
        )


def _replace_ok(
    config: Path, kind: str, force: bool, set_: list[str], data: Path | None = None
) -> Callable[[Path], bool]:
    from .learning.commands import is_current

    return lambda p: force or is_current(p, config, kind, data=data, overrides=set_)


@app.command()
def collect(
    config: Path = typer.Argument(..., help="collect YAML (configs/learning/collect_*.yaml)"),
    out: Path = typer.Option(..., "--out", "-o", help="dataset file to write (HDF5)"),
    set_: list[str] = typer.Option([], "--set", help=SET_HELP),
    force: bool = typer.Option(False, "--force", help="overwrite a dataset of another config"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Excite the true plant and write a dataset of (q - theta, psi) points."""
    from .learning.commands import collect as _collect

    with _cli_errors("dataset", out):
        _refuse_foreign(out, config, "dataset", force, set_)
        _collect(
            config, out, set_, quiet=quiet, replace_ok=_replace_ok(config, "dataset", force, set_)
        )


@app.command()
def train(
    config: Path = typer.Argument(..., help="train YAML (configs/learning/train.yaml)"),
    data: Path = typer.Option(..., "--data", "-d", help="dataset file (flexjoint collect)"),
    out: Path = typer.Option(..., "--out", "-o", help="model file to write (HDF5)"),
    set_: list[str] = typer.Option([], "--set", help=SET_HELP),
    force: bool = typer.Option(False, "--force", help="overwrite a model of another config"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Fit the GP and the shallow NN, compare them by training-set size, store both."""
    from .learning.commands import train as _train

    with _cli_errors("model", out):
        _refuse_foreign(out, config, "model", force, set_, data=data)
        _train(
            config,
            data,
            out,
            set_,
            quiet=quiet,
            replace_ok=_replace_ok(config, "model", force, set_, data),
        )


@app.command()
def limits(
    config: Path = typer.Argument(..., help="experiment YAML (robot, case, torque bound)"),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="limits file (default results/limits/<case>.h5)"
    ),
    tol: list[float] = typer.Option([1e-2, 1e-3], "--tol", help="settling tolerances [rad]"),
    set_: list[str] = typer.Option([], "--set", help=SET_HELP),
    n_intervals: int = typer.Option(
        60, "--n-intervals", min=4, max=2000, help="OCP grid intervals"
    ),
    force: bool = typer.Option(False, "--force", help="overwrite limits of another setting"),
) -> None:
    """Minimum rest-to-rest time T* and minimum settling times under the torque bound."""
    from .limits.command import limits_main

    with _cli_errors("limits file", out):
        limits_main(
            config, set_, out, tuple(tol), echo=typer.echo, force=force, n_intervals=n_intervals
        )


@app.command()
def report(
    results_dir: Path = typer.Argument(Path("results"), help="folder with result files"),
    out: Path = typer.Option(Path("results/report"), "--out", "-o", help="report folder"),
) -> None:
    """Figures and tables (Markdown, CSV) from result files; re-runs nothing."""
    from .report import make_report

    with _cli_errors("report"):
        make_report(results_dir, out, echo=typer.echo)


SCHEDULER_HELP = (
    "an existing Dask scheduler, tcp://host:8786 (default: an embedded "
    "LocalCluster of --jobs worker processes)"
)
TIMEOUT_HELP = "seconds to try to reach --scheduler before giving up"


@app.command()
def reproduce(
    study: Path = typer.Argument(Path("configs/study.yaml"), help="study YAML"),
    jobs: int = typer.Option(0, "--jobs", "-j", min=0, help="parallel runs (default: CPU count)"),
    force: bool = typer.Option(False, "--force", help="re-run everything"),
    scheduler: str | None = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
    scheduler_timeout: float = typer.Option(
        10.0, "--scheduler-timeout", min=0.1, help=TIMEOUT_HELP
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress bar"),
) -> None:
    """Collect, train, run every experiment and report: the whole study, resumable."""
    from .experiments.reproduce import run_study

    with _cli_errors("the finished runs are kept; no partial result was written", kept=True):
        s = run_study(
            study,
            jobs=jobs or (os.cpu_count() or 1),
            echo=typer.echo,
            force=force,
            scheduler=scheduler,
            quiet=quiet,
            scheduler_timeout=scheduler_timeout,
        )
    if s["failed"]:
        raise typer.Exit(1)


@app.command()
def sweep(
    sweep_file: Path = typer.Argument(..., help="sweep YAML (configs/sweeps/*.yaml)"),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="folder (default results/sweeps/<name>)"
    ),
    jobs: int = typer.Option(
        0, "--jobs", "-j", min=0, help="worker processes (default: CPU count)"
    ),
    scheduler: str | None = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
    scheduler_timeout: float = typer.Option(
        10.0, "--scheduler-timeout", min=0.1, help=TIMEOUT_HELP
    ),
    force: bool = typer.Option(False, "--force", help="re-run every point"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress bar"),
) -> None:
    """Run a sweep (a base experiment and axes) on Dask: one file per point + a manifest."""
    from .experiments.sweep import sweep_command

    with _cli_errors(
        "the finished points and the manifest are kept; no partial result was written", kept=True
    ):
        s = sweep_command(
            sweep_file,
            out,
            jobs,
            scheduler,
            force=force,
            echo=typer.echo,
            quiet=quiet,
            scheduler_timeout=scheduler_timeout,
        )
    if s["failed"]:
        raise typer.Exit(1)


def main() -> None:  # console script entry point
    # figures go to files: no display needed (a notebook using the API keeps its backend)
    os.environ.setdefault("MPLBACKEND", "Agg")
    # the NMPC's matrices are small: BLAS threads only add overhead and contention (set before
    # numpy loads, so training and worker processes run single-threaded too; the closed loop
    # also limits BLAS itself, for the Python API)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:
        app()
    except KeyboardInterrupt:
        typer.echo("interrupted: no result was written", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
