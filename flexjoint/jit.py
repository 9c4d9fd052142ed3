"""Compile CasADi Functions to native code, with a cache keyed by the generated C source.

CasADi's virtual machine evaluates the NMPC's rollout and stage Jacobians at a few ns per
scalar instruction; compiled C code is about ten times faster. ``compiled(fn)`` generates C for
``fn``, compiles it once with the system C compiler into a cache folder
(``$FLEXJOINT_CACHE``, else ``$XDG_CACHE_HOME/flexjoint``, else ``~/.cache/flexjoint``), and
returns the loaded external Function. Identical sources (same model, law, horizon, step and
integrator) reuse the cached library. Nothing is written into the working directory. If no
compiler is available or compilation fails, the original Function is returned and the reason
is kept in ``LAST_ERROR`` (the NMPC still works, only slower).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

LAST_ERROR: str = ""
FLAGS = ["-fPIC", "-shared", "-w"]
BIG_SOURCE = 400_000  # bytes of C: above this, -O1 (half the compile time, same speed here)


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


def compiled(fn: ca.Function) -> ca.Function:
    """Native version of ``fn`` (same name, inputs and outputs), or ``fn`` on failure."""
    global LAST_ERROR
    cc = _compiler()
    if cc is None:
        LAST_ERROR = "no C compiler found (gcc, cc or clang)"
        return fn
    with tempfile.TemporaryDirectory(prefix="flexjoint-jit-") as tmp:
        cname = f"{fn.name()}.c"
        try:
            cg = ca.CodeGenerator(cname, {"with_header": False})
            cg.add(fn)
            cg.generate(tmp + os.sep)
            src = Path(tmp, cname).read_text()
        except Exception as e:  # codegen unsupported for some node: keep the VM
            LAST_ERROR = f"code generation failed: {e}"
            return fn
        flags = ["-O1" if len(src) > BIG_SOURCE else "-O2", *FLAGS]
        key = hashlib.sha256((src + " ".join(flags) + ca.__version__).encode()).hexdigest()[:20]
        cache = cache_dir()
        lib = cache / f"{fn.name()}_{key}.so"
        if not lib.exists():
            try:
                cache.mkdir(parents=True, exist_ok=True)
                part = cache / f".{lib.name}.{os.getpid()}.tmp"
                r = subprocess.run([cc, *flags, str(Path(tmp, cname)), "-o", str(part), "-lm"],
                                   capture_output=True, text=True, timeout=300)
                if r.returncode != 0:
                    LAST_ERROR = f"{cc} failed: {r.stderr.strip()[:200]}"
                    part.unlink(missing_ok=True)
                    return fn
                os.replace(part, lib)
            except (OSError, subprocess.SubprocessError) as e:
                LAST_ERROR = f"compilation failed: {e}"
                return fn
    try:
        return ca.external(fn.name(), str(lib))
    except Exception as e:  # a stale or foreign library: rebuild next time
        LAST_ERROR = f"loading {lib} failed: {e}"
        try:
            lib.unlink()
        except OSError:
            pass
        return fn
