"""What the bench's rows need besides their configs: the configs shipped with the package and
the GP models of the GP rows (the study's, where ``results/`` has them, else trained in the
bench's temporary folder, once per run)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from .deadlines import Echo


def packaged_configs() -> Path:
    """The ``configs/`` folder shipped with the package."""
    return Path(str(resources.files("flexjoint") / "configs"))


def gp_model_for_bench(
    results_dir: Path, tmp: Path, echo: Echo = print, name: str = "rich"
) -> Path:
    """The GP model ``name`` (rich: 100 points, small: 20) of the report's study:
    ``results_dir``/models/<name>.h5, or trained now in ``tmp`` (which the caller removes)."""
    from ..learning.commands import collect, train

    p = Path(results_dir) / "models" / f"{name}.h5"
    if p.exists():
        return p
    if (tmp / f"{name}.h5").exists():  # (trained by an earlier row of this bench run)
        return tmp / f"{name}.h5"
    root = packaged_configs() / "learning"
    echo(f"  (no {p}: collecting and training the {name} GP in a temporary folder)")
    collect(root / f"collect_{name}.yaml", tmp / f"{name}_data.h5", quiet=True)
    train(root / "train.yaml", tmp / f"{name}_data.h5", tmp / f"{name}.h5", quiet=True)
    return tmp / f"{name}.h5"


def shared_model_for_bench(
    results_dir: Path, tmp: Path, echo: Echo = print, name: str = "rich", size: int = 100
) -> Path:
    """The ``size``-point GP of the study's dataset ``name`` (rich, small) with one kernel for
    both outputs (``train.gp.shared_kernel``), trained now in ``tmp`` (under a second) from
    ``results_dir``/data/<name>.h5 (collected in ``tmp`` first when missing)."""
    from ..learning.commands import collect, train

    root = packaged_configs() / "learning"
    data = Path(results_dir) / "data" / f"{name}.h5"
    if not data.exists():
        data = tmp / f"{name}_data.h5"
        if not data.exists():
            collect(root / f"collect_{name}.yaml", data, quiet=True)
    out = tmp / f"{name}_shared.h5"
    echo(f"  (training the {size}-point GP with one kernel for both outputs: about a second)")
    sets = ["train.gp.shared_kernel=true", "train.compare_structures=false"]
    sets.append(f"train.sizes=[{size}]")
    train(root / "train.yaml", data, out, sets, quiet=True)  # (the full GP alone)
    return out


__all__ = ["packaged_configs", "gp_model_for_bench", "shared_model_for_bench"]
