"""flexjoint: learning-based NMPC for robots with nonlinear elastic joints.

The Python API (everything imported on first use: ``import flexjoint`` loads no solver and no
plotting library)::

    import flexjoint
    cfg = flexjoint.load("configs/experiments/case1_nominal.yaml", set=["sim.duration=2"])
    res = flexjoint.simulate(cfg)          # a RunResult; nothing is written unless out=...
    res.metrics["settling_time"], res.plot()
    back = flexjoint.read_run("results/case1_nominal.h5")

Packages, lowest first: ``config`` <- ``model`` <- ``control`` / ``learning`` <-
``experiments`` <- ``limits`` / ``report`` <- ``cli``; ``io`` holds the file formats.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

__version__ = "0.2.0"
SCHEMA_VERSION = 2

if TYPE_CHECKING:  # pragma: no cover
    from .config import Config
    from .experiments.results import RunResult


def load(path: Any, set: Sequence[str] = ()) -> Config:  # noqa: A002 - the CLI's name
    """Read and validate an experiment config, with ``--set``-style overrides."""
    from .config import load as _load

    return _load(path, list(set))


def simulate(cfg: Config, out: Any = None, progress: Any = None, force: bool = False) -> RunResult:
    """Run the closed loop of ``cfg``; write the result file only if ``out`` is given."""
    from .experiments.simulate import simulate as _simulate

    return _simulate(cfg, out=out, progress=progress, force=force)


def read_run(path: Any) -> RunResult:
    """Read a run file (kind and schema checked)."""
    from .experiments.results import read_run as _read_run

    return _read_run(path)


__all__ = ["load", "simulate", "read_run", "__version__", "SCHEMA_VERSION"]
