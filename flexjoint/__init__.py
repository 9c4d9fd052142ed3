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


def _sets(set: str | Sequence[str] | None) -> list[str]:  # noqa: A002
    """``--set`` items as a list: one string is one item (not its characters)."""
    if set is None:
        return []
    items = [set] if isinstance(set, str) else list(set)
    bad = [x for x in items if not isinstance(x, str)]
    if bad:
        raise TypeError(f"set: expected 'key.path=value' strings, got {bad[0]!r}")
    return items


def load(path: Any, set: str | Sequence[str] | None = ()) -> Config:  # noqa: A002 - the CLI's
    """Read and validate an experiment config (a path), with ``--set``-style overrides (one
    ``"key.path=value"`` string or a list of them)."""
    from .config import load as _load

    return _load(path, _sets(set))


def simulate(
    cfg: Config | Any, out: Any = None, progress: Any = None, force: bool = False
) -> RunResult:
    """Run the closed loop of ``cfg`` (a loaded Config, or the path of an experiment YAML);
    write the result file only if ``out`` is given."""
    from .config import Config as _Config
    from .experiments.simulate import simulate as _simulate

    if not isinstance(cfg, _Config):
        if isinstance(cfg, str) or hasattr(cfg, "__fspath__"):
            cfg = load(cfg)
        else:
            raise TypeError(
                f"simulate: expected a Config or a config path, got {type(cfg).__name__}"
            )
    return _simulate(cfg, out=out, progress=progress, force=force)


def read_run(path: Any) -> RunResult:
    """Read a run file (kind and schema checked)."""
    from .experiments.results import read_run as _read_run

    return _read_run(path)


__all__ = ["load", "simulate", "read_run", "__version__", "SCHEMA_VERSION"]
