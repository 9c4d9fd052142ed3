"""The condensing kernel in C (``mpc.condensing: compiled``; :mod:`flexjoint.control.condense`).

Its functions: ``fj_condense`` and ``fj_sensitivities`` (the refresh's QP and its
sensitivities to x_0, called by :class:`~flexjoint.control.condense.CondensedQP`) and
``fj_factor`` (H = LL', L^-1 and L^-T, the bound rows of the QP in w = L'v, called by
:class:`~flexjoint.control.qp.DAQPBackend` with ``qp_factorization: lapack`` in place of
LAPACK); and, not the condensing's but built with it, ``fj_spin_for`` (the paced loop's busy
wait with the GIL released, ``sim.realtime_wait: spin_c``, :mod:`flexjoint.experiments.pacing`)
and ``fj_violation`` (each RTI step's check of its QP solution, with ``mpc.jit``:
:func:`violation_check`).

:func:`condense_kernel` compiles ``condense_kernel.c`` (shipped with the package) once per
machine with the system compiler into the cache folder of the CasADi functions
(:func:`flexjoint.control.compile_cache.cache_dir`), with ``-O3 -march=native``: the kernel's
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
from typing import Any

import numpy as np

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
_checks: dict[str, Any] = {}  # violation_check's functions, by library name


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
    lib.fj_spin_for.argtypes = [ctypes.c_double]
    lib.fj_spin_for.restype = None
    return lib


def violation_check(lib: ctypes.CDLL) -> Any:
    """The kernel's ``fj_violation`` (:meth:`CondensedQP.violation`), called with the GIL
    kept: a ctypes call of a CDLL releases it and takes it back, where a worker thread
    waiting for it would take it (a few microseconds of work here)."""
    fn = _checks.get(lib._name)
    if fn is None:  # (one per library and process: each controller built shares it)
        fn = _checks[lib._name] = ctypes.PyDLL(lib._name).fj_violation
        i, p = ctypes.c_int, ctypes.c_void_p
        fn.argtypes = [i, i, p, p, p, p]
        fn.restype = ctypes.c_double
    return fn


def condense_kernel() -> tuple[ctypes.CDLL | None, str]:
    """(the loaded kernel, "") or (None, why there is none); (the kernel, a note) where it
    was built without -march=native (slower: the note says why)."""
    from .compile_cache import compiler_and_cache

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
    (:func:`~flexjoint.control.compile_cache.build_library`: nothing deleted first, the library
    renamed into place whole, its checksum last)."""
    from .compile_cache import _verified, build_library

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


def address(a: np.ndarray) -> int:
    """The address of the data of ``a``, which the C kernel reads or writes."""
    if a.dtype != np.float64 or not a.flags.c_contiguous:
        raise TypeError(f"the kernel needs C-contiguous float64, got {a.dtype} {a.shape}")
    return a.ctypes.data


class CompiledCondensing:
    """The kernel's side of a :class:`~flexjoint.control.condense.CondensedQP` of ``prob``:
    its weights (C'C), its work buffers (P, W_k = B_k' P_{k+1}, the gradient's q_k) and the
    calls, on the QP's own buffers (whose addresses the QP looks up, :meth:`CondensedQP._ptr`:
    a background refresh swaps them between two QPs, each with one of these)."""

    def __init__(self, lib: ctypes.CDLL, prob: Any):
        self.lib = lib
        n, N, nx = prob.n, prob.N, 4 * prob.n
        cost = prob.cost
        C = np.asarray(cost.C, dtype=float)
        has_stage = cost.has_stage and N > 1
        self._Qs = np.ascontiguousarray(C.T @ C) if has_stage else np.zeros((nx, nx))
        self._QN, self._q = np.zeros((nx, nx)), np.zeros((N, nx))
        self._W = np.zeros((N, n, nx))
        self._Pw, self._Tw = np.zeros((nx, nx)), np.zeros((nx, nx))

    def condense(self, qp: Any, A: np.ndarray, B: np.ndarray, dX: np.ndarray) -> tuple:
        """The refresh (``fj_condense``): qp's G, H[:nU, :nU] with its constants and g[:nU]
        filled; returns (A (N, 4n, 4n) stage-major and contiguous, each stage A_k
        column-major as ``rti_lin`` gives it, for :meth:`sensitivities`; r'r)."""
        pr = qp.prob
        n, N, nx = pr.n, pr.N, 4 * pr.n
        cost = pr.cost
        Lt = cost.L
        Ak = np.ascontiguousarray(A.transpose(0, 2, 1), dtype=np.float64)  # (views: rti_lin's
        Bk = np.ascontiguousarray(B.transpose(0, 2, 1), dtype=np.float64)  # flat outputs)
        np.matmul(Lt.T, Lt, out=self._QN)
        q = self._q  # q_k = C'C (x_{k+1} - x_ref), L'L (x_N - x_ref) last
        rt = cost.terminal_residual(dX[:, -1])
        rr = float(rt @ rt)
        if cost.has_stage and N > 1:
            rs = cost.stage_residual(dX[:, :-1])
            rr += float(np.sum(rs * rs))
            np.matmul(self._Qs, dX[:, :-1], out=q[:-1].T)
        else:
            q[:-1] = 0.0
        np.matmul(Lt.T, rt, out=q[-1])
        ptr = qp._ptr
        self.lib.fj_condense(
            N, nx, n, Ak.ctypes.data, Bk.ctypes.data, ptr(q), ptr(self._Qs), ptr(self._QN),
            ptr(qp._G), ptr(qp.H), qp.nv, ptr(qp._Hconst), ptr(qp.g),
            ptr(self._W), ptr(self._Pw), ptr(self._Tw),
        )  # fmt: skip
        return Ak, rr

    def sensitivities(self, qp: Any, Ak: np.ndarray) -> None:
        """Gx and 2 Y'Yx = 2 W Gx (``fj_sensitivities``) into qp's buffers, from the A of
        the last :meth:`condense` (stage-major) and its W."""
        pr, ptr = qp.prob, qp._ptr
        self.lib.fj_sensitivities(
            pr.N, 4 * pr.n, pr.n, Ak.ctypes.data, ptr(self._W), ptr(qp._Gx), ptr(qp._Wx)
        )


__all__ = ["condense_kernel", "CompiledCondensing", "address"]
