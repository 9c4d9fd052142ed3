import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

# as the CLI does: single-threaded BLAS for the small NMPC matrices
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
# as flexjoint.cli.main() does: figures go to files (in-process CLI tests call `app` directly)
os.environ.setdefault("MPLBACKEND", "Agg")
# the Ctrl-C tests send SIGINT to a child as a terminal does: a test run started in the
# background of a non-interactive shell ignores SIGINT, and an ignored signal stays ignored
# across exec, so its children would never see it (Python installs its KeyboardInterrupt
# handler only where SIGINT is not ignored); caught here, it is the default again in a child
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

from typer.testing import CliRunner, Result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


@pytest.fixture
def configs_dir() -> Path:
    return CONFIGS


def experiment(case="case1", scenario="nominal", design="report", sets=()):
    """A config of the study's matrices without a file of its own: the base experiment of a
    design with the case and scenario set by file (as the study does)."""
    from flexjoint.config import load

    base = "case1_nominal.yaml" if design == "report" else "case1_nominal_near_limit.yaml"
    name = f"{case}_{scenario}" + ("" if design == "report" else "_near_limit")
    return load(
        CONFIGS / "experiments" / base,
        [
            f"case={CONFIGS / 'cases' / (case + '.yaml')}",
            f"scenario={CONFIGS / 'scenarios' / (scenario + '.yaml')}",
            f"name={name}",
            *sets,
        ],
    )


@pytest.fixture
def tiny_experiment(tmp_path):
    """Write a short experiment config (case 1, nominal) into tmp_path; returns a writer."""

    def make(name="tiny", duration=0.05, scenario="nominal", case="case1", extra=""):
        p = tmp_path / f"{name}.yaml"
        p.write_text(
            f"name: {name}\n"
            f"robot: {CONFIGS / 'robot/2r_table1.yaml'}\n"
            f"mpc: {CONFIGS / 'mpc/report.yaml'}\n"
            f"case: {CONFIGS / 'cases' / (case + '.yaml')}\n"
            f"scenario: {CONFIGS / 'scenarios' / (scenario + '.yaml')}\n"
            f"sim: {{duration: {duration}, dt: 0.001, seed: 0}}\n" + extra
        )
        return p

    return make


@pytest.fixture(scope="session")
def cli():
    """Run the flexjoint CLI in this process: ``cli("simulate", cfg, "--out", out, cwd=tmp)``.

    Arguments may be paths; returns typer's ``Result`` (``exit_code``, ``stdout``, ``stderr``,
    ``exception``). ``cwd`` is the working directory during the call (default: unchanged).
    """
    from flexjoint.cli import app

    runner = CliRunner()

    def invoke(*args: object, cwd: Path | None = None) -> Result:
        before = os.getcwd()
        if cwd is not None:
            os.chdir(cwd)
        try:
            return runner.invoke(app, [str(a) for a in args])
        finally:
            os.chdir(before)

    return invoke


@pytest.fixture(scope="session")
def error_line():
    """Check a CLI ``Result`` is a user error and return its message.

    A user error exits with 2, prints one line ``error: ...`` on stderr and no traceback (the
    command ended by ``SystemExit``, not by an escaped exception).
    """

    def check(r: Result) -> str:
        assert r.exit_code == 2, (r.exit_code, r.stdout, r.stderr, r.exception)
        assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
        assert "Traceback" not in r.output
        line = r.stderr.strip()
        assert line.startswith("error: ") and "\n" not in line, line
        return line

    return check


@pytest.fixture(scope="session")
def flexjoint_process():
    """Run the installed ``flexjoint`` console script (flexjoint.cli:main) as a separate process.

    For the few smoke tests of the real entry point; everything else uses ``cli``.
    """
    script = Path(sys.executable).with_name("flexjoint")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "flexjoint.cli"]

    def run(*args: object, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [*cmd, *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=300
        )

    return run


@pytest.fixture(scope="session")
def model_and_data(tmp_path_factory):
    from flexjoint.learning.commands import collect, train

    d = tmp_path_factory.mktemp("learn")
    cfg = d / "c.yaml"
    cfg.write_text(
        "collect:\n  open_loop: {n_points: 12, n_trajectories: 1, duration: 0.2}\n"
        "  test: {n_trajectories: 1, duration: 0.1}\n"
    )
    tr = d / "t.yaml"
    tr.write_text(
        "train:\n  sizes: [12]\n  compare_structures: false\n"
        "  gp: {n_restarts: 0}\n  nn: {max_iter: 50}\n"
    )
    collect(cfg, d / "data.h5", quiet=True)
    train(tr, d / "data.h5", d / "model.h5", quiet=True)
    return d / "model.h5", d / "data.h5", tr


def loop_variant_sets(variant: str, configs_dir: Path, model: Path) -> list[str]:
    """--set items of the closed loops the worker-thread tests compare (test_realtime,
    test_background): the report design with an RK4 plant, zero-order back-offs with a GP,
    online retrains, and tracking."""
    gp = f"scenario.predictor.model={model}"
    return {
        "report_rk4": ["sim.duration=0.3", "sim.plant_integrator=rk4"],
        "zero_order": [
            f"scenario={configs_dir / 'scenarios' / 'offline_gp_small.yaml'}",
            gp,
            "mpc.uncertainty.mode=zero_order",
            "mpc.link_limits.upper=[0.80, 3.1416]",
            "sim.duration=0.3",
        ],
        "online": [
            f"scenario={configs_dir / 'scenarios' / 'online_gp.yaml'}",
            gp,
            "scenario.online.max_points=112",
            "mpc.uncertainty.mode=zero_order",
            "sim.duration=0.3",
        ],
        "tracking": [
            f"case={configs_dir / 'cases' / 'track_circle_fast.yaml'}",
            "sim.duration=0.2",
        ],
    }[variant]


def assert_same_loop(a, b) -> None:
    """Two runs' closed loops and solver records equal bit for bit: q, tau, each step's
    cost, iterations and status, and the zero-order back-offs where there are any."""
    import numpy as np

    np.testing.assert_array_equal(a.trajectory.q, b.trajectory.q)
    np.testing.assert_array_equal(a.trajectory.tau, b.trajectory.tau)
    for name in ("cost", "iterations", "status"):
        np.testing.assert_array_equal(getattr(a.solver, name), getattr(b.solver, name))
    if "backoff" in a.solver.extra:
        np.testing.assert_array_equal(a.solver.extra["backoff"], b.solver.extra["backoff"])
