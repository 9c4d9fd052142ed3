"""The condensing kernel in C (``mpc.condensing: compiled``; :mod:`flexjoint.control.condense`).

Its functions: ``fj_condense`` and ``fj_sensitivities`` (the refresh's QP and its
sensitivities to x_0, called by :class:`~flexjoint.control.condense.CondensedQP`) and
``fj_factor`` (H = LL', L^-1 and L^-T, the bound rows of the QP in w = L'v, called by
:class:`~flexjoint.control.qp.DAQPBackend` with ``qp_factorization: lapack`` in place of
LAPACK).

:func:`condense_kernel` compiles ``condense_kernel.c`` (shipped with the package) once per
machine with the system compiler into the cache folder of the CasADi functions
(:func:`flexjoint.control.functions.cache_dir`), with ``-O3 -march=native``: the kernel's
small loops vectorise (at N = 30 the refresh's condensing and sensitivities 55 us against
180 us in numpy, measured in one process; without ``-march`` 90 us). The library's name
holds a hash of the source, the flags, the compiler and this CPU's model and instruction-set
flags (x86's or Arm's lines of /proc/cpuinfo; where there are none, no -march=native build
is made), so a cache shared by different machines (a home folder on a cluster) never hands
one a library built for another. Written like the CasADi libraries: under a name tagged with
the writer's pid and the library's key, then renamed into place complete (nothing is deleted
first, so a process loading it while another builds it loads a whole library), with a
SHA-256 beside it written last (a library without its checksum, or whose checksum differs, is
compiled again, never loaded).

Without a compiler (or when compilation fails) there is no kernel, and the reason is
returned: the controller then condenses in numpy and says so in ``jit_error``; a kernel built
without -march=native (the flag refused, or no CPU tag) says that there too. A failed build
is not rerun in the same process.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
from importlib import resources
from pathlib import Path

SOURCE = "condense_kernel.c"
FLAGS = ["-O3", "-march=native", "-fPIC", "-shared", "-w"]
FALLBACK_FLAGS = ["-O3", "-fPIC", "-shared", "-w"]  # no -march=native (or no CPU tag)
CPU_KEYS = (
    "model name",
    "flags",
    "Features",
    "CPU implementer",
    "CPU architecture",
    "CPU variant",
    "CPU part",
    "CPU revision",
)  # x86 and Arm lines of /proc/cpuinfo

_loaded: dict[str, ctypes.CDLL] = {}
_failed: dict[str, str] = {}  # this process's failed builds (by library name): not rerun


def _cpu_tag(cpuinfo: str | None = None) -> str:
    """This machine's CPU: the first line of each of CPU_KEYS in /proc/cpuinfo (its model and
    instruction-set flags, x86 or Arm; ``cpuinfo``: that file's text) and the machine type; ""
    where there is none (then no -march=native build: a library keyed by nothing could meet
    another CPU)."""
    try:
        text = Path("/proc/cpuinfo").read_text() if cpuinfo is None else cpuinfo
    except OSError:
        return ""
    lines = text.splitlines()
    seen: dict[str, str] = {}
    for ln in lines:
        key = ln.split(":", 1)[0].strip()
        if key in CPU_KEYS and key not in seen:
            seen[key] = ln
    return "\n".join([platform.machine(), *seen.values()]) if seen else ""


def _declare(lib: ctypes.CDLL) -> ctypes.CDLL:
    i, p = ctypes.c_int, ctypes.c_void_p
    lib.fj_condense.argtypes = [i, i, i, p, p, p, p, p, p, p, i, p, p, p, p, p]
    lib.fj_condense.restype = None
    lib.fj_sensitivities.argtypes = [i, i, i, p, p, p, p]
    lib.fj_sensitivities.restype = None
    lib.fj_factor.argtypes = [i, p, p, p, p]
    lib.fj_factor.restype = i
    return lib


def condense_kernel() -> tuple[ctypes.CDLL | None, str]:
    """(the loaded kernel, "") or (None, why there is none); (the kernel, a note) where it
    was built without -march=native (slower: the note says why)."""
    from .functions import compiler_and_cache

    cc, cache, why = compiler_and_cache()
    if why:
        return None, why
    src = (resources.files("flexjoint.control") / SOURCE).read_text()
    cpu = _cpu_tag()
    notes = [] if cpu else ["no CPU model to key a -march=native build by"]
    for flags in (FLAGS, FALLBACK_FLAGS) if cpu else (FALLBACK_FLAGS,):
        key = hashlib.sha256("\0".join([src, " ".join(flags), cc, cpu]).encode())
        lib = cache / f"fj_condense_{key.hexdigest()[:20]}.so"
        note = "; ".join(notes)
        if str(lib) in _loaded:
            return _loaded[str(lib)], note
        why = _failed.get(str(lib)) or _build(cc, flags, src, lib, cache)
        if not why:
            try:
                loaded = _declare(ctypes.CDLL(str(lib)))
            except OSError as e:  # its checksum dropped: the next process builds it again
                lib.with_name(lib.name + ".sha256").unlink(missing_ok=True)
                why = f"loading {lib} failed: {e}"
            else:
                _loaded[str(lib)] = loaded
                return loaded, note
        _failed[str(lib)] = why
        notes.append(f"built without -march=native ({why})" if flags is FLAGS else why)
    return None, "; ".join(notes)


def _build(cc: str, flags: list[str], src: str, lib: Path, cache: Path) -> str:
    """Compile ``src`` into ``lib`` unless a verified one is there; "" or why it failed
    (:func:`~flexjoint.control.functions.build_library`: nothing deleted first, the library
    renamed into place whole, its checksum last)."""
    from .functions import _verified, build_library

    if _verified(lib):
        return ""
    tag = f".{os.getpid()}-"  # (the writer's pid, for _clean_stale) + the library's key
    c_path = cache / f"{tag}{lib.stem}.c"
    try:
        c_path.write_text(src)
    except OSError as e:  # (a disk full part-way: no partial source left behind)
        c_path.unlink(missing_ok=True)
        return f"compilation failed: {e}"
    return build_library(cc, flags, c_path, lib, tag, timeout=120)


__all__ = ["condense_kernel"]
