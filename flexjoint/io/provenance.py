"""What every result file carries about where its numbers came from (:func:`provenance`): the
package's and its dependencies' versions, the git revision of the checkout and a UTC time
stamp, plus the caller's fields (the config text, the seed, the machine). Moved out of
:mod:`.h5` at stop 39: the same code.
"""

from __future__ import annotations

import datetime as _dt
import subprocess
from pathlib import Path
from typing import Any

from .. import SCHEMA_VERSION


def package_versions() -> dict[str, str]:
    """Versions of flexjoint's dependencies and of Python."""
    import importlib.metadata as md
    import platform

    out = {}
    for pkg in (
        "flexjoint",
        "casadi",
        "daqp",
        "numpy",
        "scipy",
        "scikit-learn",
        "h5py",
        "pyyaml",
        "typer",
        "matplotlib",
    ):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    out["python"] = platform.python_version()
    return out


def provenance(extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Package versions, git revision (or 'unknown') and a UTC time stamp, plus ``extra``."""
    import flexjoint

    out: dict[str, Any] = {
        "flexjoint_version": flexjoint.__version__,
        "schema_version": SCHEMA_VERSION,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    for pkg, v in package_versions().items():
        out[f"version_{pkg}"] = v
    out["git_revision"] = git_revision()
    if extra:
        out.update(extra)
    return out


def git_revision() -> str:
    """The git revision of the flexjoint checkout ('-dirty' if modified), or 'unknown'."""
    here = Path(__file__).resolve().parent
    try:
        r = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5
        )
        if r.returncode != 0 or not r.stdout.strip():
            return "unknown"
        d = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return r.stdout.strip() + ("-dirty" if d.stdout.strip() else "")


__all__ = ["provenance", "package_versions", "git_revision"]
