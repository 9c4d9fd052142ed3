import os
from pathlib import Path

import pytest

# as the CLI does: single-threaded BLAS for the small NMPC matrices
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


@pytest.fixture
def configs_dir() -> Path:
    return CONFIGS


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
