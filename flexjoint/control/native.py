"""The condensing kernel in C (``mpc.condensing: compiled``; :mod:`flexjoint.control.condense`).

Its functions: ``fj_condense`` and ``fj_sensitivities`` (the refresh's QP and its
sensitivities to x_0, called by :class:`~flexjoint.control.condense.CondensedQP`) and
``fj_factor`` (H = LL', L^-1 and the rows [L^-T; A L^-T] of the QP in w = L'v, called by
:class:`~flexjoint.control.qp.DAQPBackend` with ``qp_factorization: lapack`` in place of
LAPACK).

:func:`condense_kernel` compiles ``condense_kernel.c`` (shipped with the package) once per
machine with the system compiler into the cache folder of the CasADi functions
(:func:`flexjoint.control.functions.cache_dir`), with ``-O3 -march=native``: the kernel's
small loops vectorise (at N = 30 the refresh's condensing and sensitivities 55 us against
180 us in numpy, measured in one process; without ``-march`` 90 us). The library's name
holds a hash of the source, the flags, the compiler and this CPU's model and instruction-set
flags, so a cache shared by different machines (a home folder on a cluster) never hands one
a library built for another. Written as the CasADi libraries are: under a name tagged with
the writer's pid, then renamed, with a SHA-256 beside it written last (a library without its
checksum, or whose checksum differs, is compiled again, never loaded).

Without a compiler (or when compilation fails) there is no kernel, and the reason is
returned: the controller then condenses in numpy and says so in ``jit_error``.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import subprocess
from importlib import resources
from pathlib import Path

SOURCE = "condense_kernel.c"
FLAGS = ["-O3", "-march=native", "-fPIC", "-shared", "-w"]
FALLBACK_FLAGS = ["-O3", "-fPIC", "-shared", "-w"]  # a compiler without -march=native

_loaded: dict[str, ctypes.CDLL] = {}


def _cpu_tag() -> str:
    """This machine's CPU model and instruction-set flags (Linux), else its platform."""
    try:
        text = Path("/proc/cpuinfo").read_text()
        keep = [ln for ln in text.splitlines() if ln.startswith(("model name", "flags"))][:2]
        return "\n".join(keep) or platform.processor()
    except OSError:
        return platform.platform() + platform.processor()


def _declare(lib: ctypes.CDLL) -> ctypes.CDLL:
    i, p = ctypes.c_int, ctypes.c_void_p
    lib.fj_condense.argtypes = [i, i, i, p, p, p, p, p, p, p, i, p, p, p, p, p]
    lib.fj_condense.restype = None
    lib.fj_sensitivities.argtypes = [i, i, i, p, p, p, p]
    lib.fj_sensitivities.restype = None
    lib.fj_factor.argtypes = [i, i, p, p, p, p, p]
    lib.fj_factor.restype = i
    return lib


def condense_kernel() -> tuple[ctypes.CDLL | None, str]:
    """(the loaded kernel, "") or (None, why there is none)."""
    from .functions import _clean_stale, _compiler, cache_dir

    cc = _compiler()
    if cc is None:
        return None, "no C compiler found (gcc, cc or clang)"
    src = (resources.files("flexjoint.control") / SOURCE).read_text()
    cache = cache_dir()
    try:
        cache.mkdir(parents=True, exist_ok=True)
        _clean_stale(cache)
    except OSError as e:
        return None, f"cache folder {cache}: {e}"
    why = ""
    for flags in (FLAGS, FALLBACK_FLAGS):
        key = hashlib.sha256("\0".join([src, " ".join(flags), cc, _cpu_tag()]).encode())
        lib = cache / f"fj_condense_{key.hexdigest()[:20]}.so"
        if str(lib) in _loaded:
            return _loaded[str(lib)], ""
        why = _build(cc, flags, src, lib, cache)
        if why:
            continue
        try:
            loaded = _declare(ctypes.CDLL(str(lib)))
        except OSError as e:  # a foreign or broken library: rebuilt next time
            lib.unlink(missing_ok=True)
            why = f"loading {lib} failed: {e}"
            continue
        _loaded[str(lib)] = loaded
        return loaded, ""
    return None, why


def _build(cc: str, flags: list[str], src: str, lib: Path, cache: Path) -> str:
    """Compile ``src`` into ``lib`` unless a verified one is there; "" or why it failed."""
    from .functions import _sha256, _verified

    if _verified(lib):
        return ""
    tag = f".{os.getpid()}-"
    c_path, part = cache / f"{tag}{SOURCE}", cache / f"{tag}{lib.name}.tmp"
    check = lib.with_name(lib.name + ".sha256")
    try:
        lib.unlink(missing_ok=True)
        check.unlink(missing_ok=True)
        c_path.write_text(src)
        r = subprocess.run(
            [cc, *flags, str(c_path), "-o", str(part), "-lm"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        if r.returncode != 0:
            return f"{cc} failed: {r.stderr.strip()[:200]}"
        digest = _sha256(part)
        os.replace(part, lib)
        check_part = cache / f"{tag}{check.name}.tmp"
        check_part.write_text(digest + "\n")
        os.replace(check_part, check)
        return ""
    except (OSError, subprocess.SubprocessError) as e:
        return f"compilation failed: {e}"
    finally:
        c_path.unlink(missing_ok=True)
        part.unlink(missing_ok=True)


__all__ = ["condense_kernel"]
