"""HDF5 helpers shared by every file flexjoint writes (runs, datasets, models, limits).

* :func:`atomic_h5` writes through a temporary file in the destination folder and renames it
  into place only when the block finished without error, so an interrupted write never leaves
  a file under the final name (and an earlier file stays intact).
* :func:`open_checked` opens a file for reading and checks its ``kind`` and
  ``schema_version`` attributes; every problem (missing, not HDF5, other kind, other version)
  raises :class:`FileFormatError`, a ``ValueError`` whose ``str`` is one line.
* :func:`provenance` collects package versions, the git revision and a time stamp.
* :func:`check_output_file` / :func:`check_output_dir`: before any work, is the output
  writable (:class:`OutputError` otherwise)?

No pickles: everything is stored as numeric arrays, strings and attributes.
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from collections.abc import Callable, Iterator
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


class OutputError(ValueError):
    """An output path that cannot take a result (a directory, an unwritable place, a file
    that holds something else): ``path: why`` on one line, raised before any work is done
    or, for a file that appeared meanwhile, instead of replacing it."""

    def __init__(self, path: str | Path, message: str):
        self.path, self.message = str(path), message
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.path}: {self.message}".replace("\n", " ")


def _existing_ancestor(folder: Path) -> Path:
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


NAME_MAX = 255  # bytes in one path component on Linux, macOS and Windows file systems


def _check_names(path: Path) -> None:
    for part in path.parts:
        if len(part.encode("utf-8", "surrogateescape")) > NAME_MAX:
            raise OutputError(
                f"{str(path)[:60]}...",
                f"a name in this path is longer than {NAME_MAX} bytes; choose a shorter one",
            )


def _probe(folder: Path, path: Path) -> None:
    """Create and remove a file in folder (or its nearest existing ancestor)."""
    anc = _existing_ancestor(folder)
    if not anc.is_dir():
        raise OutputError(path, f"{anc} is not a directory")
    try:
        fd, probe = tempfile.mkstemp(prefix=".flexjoint-probe.", dir=anc)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputError(path, f"cannot write into {anc}: {e.strerror or e}") from None


def check_output_file(path: str | Path) -> Path:
    """Before any work: ``path`` can take a result file (not a directory; its folder is, or
    can be made, a directory where new files can be written). Writes nothing; raises
    OutputError."""
    path = Path(path)
    _check_names(path)
    if path.is_dir():
        raise OutputError(path, "is a directory; expected the path of a result file")
    _probe(path.parent if str(path.parent) else Path("."), path)
    return path


def check_output_dir(path: str | Path) -> Path:
    """Before any work: ``path`` is, or can be made, a writable directory."""
    path = Path(path)
    _check_names(path)
    if path.exists() and not path.is_dir():
        raise OutputError(path, "exists and is not a directory; expected an output folder")
    _probe(path, path)
    return path


_TMP = re.compile(r"\.(\d+)-[^/]*\.tmp\.(h5|txt)$")


def process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_temporaries(folder: Path) -> list[Path]:
    """Remove the temporary files that killed writers left in folder (their pid is gone)."""
    removed = []
    for p in [*folder.glob(".*.tmp.h5"), *folder.glob(".*.tmp.txt")]:
        m = _TMP.search(p.name)
        if m and int(m.group(1)) != os.getpid() and not process_alive(int(m.group(1))):
            with contextlib.suppress(OSError):
                p.unlink()
                removed.append(p)
    return removed


@contextlib.contextmanager
def _folder_lock(folder: Path) -> Iterator[None]:
    """An exclusive advisory lock on a folder (all flexjoint writers into it take it for the
    final check-and-rename)."""
    import fcntl

    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _temporary_beside(path: Path, suffix: str) -> tuple[Path, int, str]:
    """(folder, fd, name) of a new temporary file ``.<name>.<pid>-<random><suffix>`` in
    ``path``'s folder (made if missing), after removing the temporaries of killed writers."""
    folder = path.parent if str(path.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    clean_stale_temporaries(folder)
    # the name is shortened in the prefix: a legal 250-character name must stay legal here
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name[:80]}.{os.getpid()}-", suffix=suffix, dir=folder
    )
    return folder, fd, tmp


@contextlib.contextmanager
def atomic_h5(
    path: str | Path, kind: str, replace_ok: Callable[[Path], bool] | None = None
) -> Iterator[Any]:
    """Context manager yielding an open, writable ``h5py.File`` whose content appears under
    ``path`` only if the block completes. Root attributes ``kind`` and ``schema_version`` are
    set here.

    The temporary file (``.<name>.<pid>-<random>.tmp.h5`` in the same folder) takes the final
    name by ``os.replace`` under the folder's lock, after ``replace_ok(path)`` agreed if a file
    is there by then (another run may have written it meanwhile): otherwise OutputError and
    that file stays. Temporary files of writers that were killed are removed on the way."""
    import h5py

    path = Path(path)
    folder, fd, tmp = _temporary_beside(path, ".tmp.h5")
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["kind"] = kind
            f.attrs["schema_version"] = SCHEMA_VERSION
            yield f
        with open(tmp, "rb") as fh:  # on disk before it takes the final name
            os.fsync(fh.fileno())
        with _folder_lock(folder):
            if path.exists() and replace_ok is not None and not replace_ok(path):
                raise OutputError(
                    path,
                    "was written by another run while this one was computing and holds "
                    "something else; it is kept and this result was not written (use --force "
                    "to replace)",
                )
            os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (a temporary file in the same folder, synced,
    then renamed under the folder's lock, as :func:`atomic_h5`); returns the path. A text
    result (``flexjoint bench --out``) either appears whole or not at all."""
    path = Path(path)
    folder, fd, tmp = _temporary_beside(path, ".tmp.txt")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        with _folder_lock(folder):
            os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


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
    if not path.is_file():  # a device or FIFO: reading it may never end
        raise FileFormatError(path, f"is not a regular file (expected a {kind} file)")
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
