"""HDF5 helpers shared by every file flexjoint writes (runs, datasets, models, limits).

* :func:`atomic_h5` writes through a temporary file in the destination folder and renames it
  into place only when the block finished without error, so an interrupted write never leaves
  a file under the final name (and an earlier file stays intact).
* :func:`open_checked` opens a file for reading and checks its ``kind`` and
  ``schema_version`` attributes; every problem (missing, not HDF5, other kind, other version)
  raises :class:`FileFormatError`, a ``ValueError`` whose ``str`` is one line.
* :func:`provenance` collects package versions, the git revision and a time stamp.

No pickles: everything is stored as numeric arrays, strings and attributes.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .. import SCHEMA_VERSION


class FileFormatError(ValueError):
    """A result, dataset, model or limits file that is missing, unreadable, of another kind or
    of another schema version. ``str`` is one line: ``path: what was found; what was
    expected``."""

    def __init__(self, path: str | Path, message: str):
        self.path, self.message = str(path), message
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.path}: {self.message}".replace("\n", " ")


@contextlib.contextmanager
def atomic_h5(path: str | Path, kind: str) -> Iterator[Any]:
    """Context manager yielding an open, writable ``h5py.File`` whose content appears under
    ``path`` only if the block completes. Root attributes ``kind`` and ``schema_version`` are
    set here."""
    import h5py

    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp.h5", dir=folder)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["kind"] = kind
            f.attrs["schema_version"] = SCHEMA_VERSION
            yield f
        with open(tmp, "rb") as fh:  # on disk before it takes the final name
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def open_checked(path: str | Path, kind: str) -> Iterator[Any]:
    """Open ``path`` read-only and check ``kind`` / ``schema_version``; a missing group or
    dataset inside the block is reported as a FileFormatError too."""
    import h5py

    path = Path(path)
    if not path.exists():
        raise FileFormatError(path, f"file not found (expected a {kind} file)")
    if path.is_dir():
        raise FileFormatError(path, f"is a directory (expected a {kind} file)")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise FileFormatError(
            path, f"not a readable HDF5 file (corrupt or truncated?); expected a {kind} file"
        ) from None
    try:
        found_kind = attr_str(f.attrs.get("kind"))
        if found_kind != kind:
            raise FileFormatError(path, f"found kind {found_kind!r}, expected {kind!r}")
        version = f.attrs.get("schema_version")
        if isinstance(version, np.generic):
            version = version.item()
        if isinstance(version, bytes):
            version = version.decode()
        try:
            version_i = int(version) if version is not None else None
        except (TypeError, ValueError):
            version_i = None
        if version_i != SCHEMA_VERSION:
            raise FileFormatError(
                path, f"found schema_version {version!r}, expected {SCHEMA_VERSION}"
            )
        try:
            yield f
        except (KeyError, OSError, ValueError, TypeError) as e:
            if isinstance(e, FileFormatError):
                raise
            detail = str(e.args[0]) if e.args else e.__class__.__name__
            raise FileFormatError(path, f"incomplete or corrupt {kind} file: {detail}") from None
    finally:
        f.close()


def read_provenance(path: str | Path, kind: str) -> dict[str, Any]:
    """Only the /provenance attributes of a checked file (cheap; for up-to-date checks)."""
    with open_checked(path, kind) as f:
        return read_dict_attrs(f["provenance"]) if "provenance" in f else {}


def attr_str(v: Any) -> str | None:
    """An HDF5 attribute as str (bytes decoded); None stays None."""
    if v is None:
        return None
    if isinstance(v, bytes):
        return v.decode()
    return str(v)


def write_dict_attrs(group: Any, d: dict[str, Any]) -> None:
    """Write a flat dict of str / number / bool values as attributes (None -> '')."""
    for k, v in d.items():
        if v is None:
            v = ""
        if isinstance(v, (list, tuple)):
            v = np.asarray(v)
        group.attrs[str(k)] = v


def read_dict_attrs(group: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in group.attrs.items():
        if isinstance(v, bytes):
            v = v.decode()
        elif isinstance(v, np.generic):
            v = v.item()
        out[k] = v
    return out


def write_group(parent: Any, name: str, content: dict[str, Any]) -> Any:
    """Create group ``name`` under ``parent`` from a dict: scalars and strings become
    attributes (None -> ''), arrays (and lists of numbers) datasets, dicts sub-groups.
    The one writer of every file kind (runs, datasets, models, limits)."""
    g = parent.create_group(name)
    for k, v in content.items():
        if isinstance(v, dict):
            write_group(g, str(k), v)
        elif v is None or isinstance(v, (str, bytes, bool, int, float, np.generic)):
            g.attrs[str(k)] = "" if v is None else v
        else:
            g.create_dataset(str(k), data=np.asarray(v))
    return g


def read_group(group: Any) -> dict[str, Any]:
    """The inverse of :func:`write_group`: attributes and datasets (as numpy arrays) of a
    group, sub-groups as nested dicts."""
    import h5py

    out = read_dict_attrs(group)
    for k, v in group.items():
        out[k] = read_group(v) if isinstance(v, h5py.Group) else np.asarray(v[()])
    return out


def str_array(values) -> np.ndarray:
    """Strings -> a fixed-width bytes array for HDF5."""
    vals = [str(v).encode() for v in values]
    width = max([1, *map(len, vals)])
    return np.array(vals, dtype=f"S{width}")


def from_str_array(a) -> np.ndarray:
    return np.array(
        [v.decode() if isinstance(v, bytes) else str(v) for v in np.asarray(a)], dtype=object
    )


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
