"""Compiled CasADi Functions and the cache of their libraries (moved out of
:mod:`.functions` at stop 39: the same code).

:func:`compiled`: C code of a Function, compiled once with the system compiler into a cache
folder (``$FLEXJOINT_CACHE``, else ``$XDG_CACHE_HOME/flexjoint``, else
``~/.cache/flexjoint``) keyed by the generated source; identical sources reuse the library.
Nothing is written into the working directory. Without a compiler (or if compilation
fails) the Function stays on CasADi's virtual machine (about 10x slower on these functions)
and the reason is returned.

:func:`build_library` and :func:`compiler_and_cache` serve the condensing kernel too
(:mod:`.native`): one cache folder, one rule for a library's completeness (its SHA-256
beside it, written after it) and for the temp files of writers that have gone.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import subprocess
from pathlib import Path

import casadi as ca

# -fno-semantic-interposition: the library's own functions may be inlined and called
# directly (-fPIC alone lets another library override any exported symbol, which blocks that).
# Measured on the gradient step of the near-limit design with the 100-point GP (707 kB of
# C), in one process, outputs identical bit for bit: -O1 1.08 ms, -O2 1.10, -O1 with the
# flag 0.97, -O2 with it 0.65 ms; the report design's 100-point GP 0.224 -> 0.130 ms;
# functions without a GP inside unchanged (their calls are few).
# -ffp-contract=off: no fused multiply-adds, where a target has them (aarch64 by default; x86-64
# without -march has none, so its code is unchanged): the native functions keep CasADi VM's
# rounding (the predictor's test checks it bit for bit)
FLAGS = ["-fPIC", "-shared", "-w", "-fno-semantic-interposition", "-ffp-contract=off"]
BIG_SOURCE = 1_000_000  # bytes of C: above this, -O1 (-O2 doubled the compile time of a
# 1.35 MB rollout with Jacobians, 22 -> 39 s, for 10 % of its time)


def cache_dir() -> Path:
    env = os.environ.get("FLEXJOINT_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "flexjoint"


def _compiler() -> str | None:
    for cc in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


_PID_TAGGED = re.compile(r"^\.(\d+)-")


def _clean_stale(cache: Path) -> None:
    """Remove what compilations killed midway left behind (their pid is gone)."""
    for p in cache.glob(".*-*"):
        m = _PID_TAGGED.match(p.name)
        if not m or int(m.group(1)) == os.getpid():
            continue
        try:
            os.kill(int(m.group(1)), 0)
        except ProcessLookupError:
            with contextlib.suppress(OSError):
                p.unlink()
        except PermissionError:
            pass


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _verified(lib: Path) -> bool:
    """The cached library is complete: its checksum, written after it, matches."""
    check = lib.with_name(lib.name + ".sha256")
    try:
        return lib.is_file() and check.read_text().strip() == _sha256(lib)
    except OSError:
        return False


def compiler_and_cache() -> tuple[str, Path, str]:
    """(the C compiler, the cache folder made and cleaned of dead writers' temp files, "") or
    ("", the folder, why a library cannot be built)."""
    cc = _compiler()
    cache = cache_dir()
    if cc is None:
        return "", cache, "no C compiler found (gcc, cc or clang)"
    try:
        cache.mkdir(parents=True, exist_ok=True)
        _clean_stale(cache)
    except OSError as e:
        return "", cache, f"cache folder {cache}: {e}"
    return cc, cache, ""


def build_library(
    cc: str, flags: list[str], src_path: Path, lib: Path, tag: str, timeout: float = 300
) -> str:
    """Compile the C file ``src_path`` into the shared library ``lib`` unless a verified one
    is there (its SHA-256 beside it matches); "" or why it failed. ``tag``: the writer's
    temp-file prefix (its pid, for :func:`_clean_stale`). Nothing is deleted first: the
    library appears by an atomic rename, complete, so a process loading it while another
    builds it again loads a whole library; the checksum is written after it. The source and
    the temp files are removed in any case."""
    check = lib.with_name(lib.name + ".sha256")
    part = lib.with_name(f"{tag}{lib.name}.tmp")
    check_part = lib.with_name(f"{tag}{check.name}.tmp")
    try:
        if _verified(lib):
            return ""
        r = subprocess.run(
            [cc, *flags, str(src_path), "-o", str(part), "-lm"],
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        if r.returncode != 0:
            return f"{cc} failed: {r.stderr.strip()[:200]}"
        digest = _sha256(part)
        os.replace(part, lib)
        check_part.write_text(digest + "\n")
        os.replace(check_part, check)  # the checksum exists only beside a whole library
        return ""
    except (OSError, subprocess.SubprocessError) as e:
        return f"compilation failed: {e}"
    finally:
        for p in (src_path, part, check_part):
            p.unlink(missing_ok=True)


def compiled(fn: ca.Function) -> tuple[ca.Function, str]:
    """(native version of ``fn``, "") or (``fn`` itself, the reason it stays on the VM).

    The cache holds ``<name>_<key>.so`` and its SHA-256 in ``<name>_<key>.so.sha256``,
    written after the library is complete; a library whose checksum is missing or differs
    (a kill mid-write, a truncated file) is compiled again, never loaded. Every temporary file
    is tagged with the pid of its writer and removed by the next compilation if that process
    is gone."""
    cc, cache, why = compiler_and_cache()
    if why:
        return fn, why
    tag = f".{os.getpid()}-"
    src_path = cache / f"{tag}{fn.name()}.c"
    try:
        cg = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
        cg.add(fn)
        cg.generate(str(cache / tag))
        src = src_path.read_text()
    except (RuntimeError, OSError) as e:  # codegen unsupported for some node: keep the VM
        src_path.unlink(missing_ok=True)
        return fn, f"code generation failed: {e}"
    flags = ["-O1" if len(src) > BIG_SOURCE else "-O2", *FLAGS]
    version = str(getattr(ca, "__version__", ""))
    key = hashlib.sha256((src + " ".join(flags) + version).encode()).hexdigest()[:20]
    lib = cache / f"{fn.name()}_{key}.so"
    why = build_library(cc, flags, src_path, lib, tag)
    if why:
        return fn, why
    try:
        return ca.external(fn.name(), str(lib)), ""
    except RuntimeError as e:  # a foreign library: rebuild next time
        lib.unlink(missing_ok=True)
        lib.with_name(lib.name + ".sha256").unlink(missing_ok=True)
        return fn, f"loading {lib} failed: {e}"


__all__ = ["FLAGS", "BIG_SOURCE", "cache_dir", "compiler_and_cache", "build_library", "compiled"]
