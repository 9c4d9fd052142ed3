"""``mpc.condensing: compiled``: the refresh's condensing in C (control/condense_kernel.c).

What is checked: the kernel forms the numpy path's QP (Hessian, gradient, rows and their
bounds, the sensitivities to x_0) to rounding, its closed loops stay next to numpy's, and
where no kernel can be built the controller condenses in numpy and says why. Speed:
``flexjoint bench`` (the exact RTI rows) and ``scripts/bench_scaling.py --compiled``.
"""

import numpy as np
import pytest

# The two paths sum the same products in other orders (numpy's BLAS against the kernel's
# loops, the Hessian by the backward recursion instead of Y'Y): measured 4e-16 relative on
# the report design, 2e-15 at N = 100; 1e-12 leaves room for the conditioning of larger
# entries without letting a wrong index (an O(1) error) through
QP_REL_TOL = 1e-12
# The closed loops amplify those differences through the near-limit design's stiff plant:
# measured 4e-12 rad at most over 19 configurations (link limits, zero-order back-offs,
# background refresh on a thread, a process, interleaved)
LOOP_TOL = 1e-9  # [rad]


def _pair(configs_dir, design, sets):
    """Two controllers of one config: numpy and compiled condensing."""
    from flexjoint.config import load
    from flexjoint.control import build_controller
    from flexjoint.model import build_robot

    out = []
    for how in ("numpy", "compiled"):
        cfg = load(configs_dir / "experiments" / design, [*sets, f"mpc.condensing={how}"])
        robot = build_robot(cfg.robot)
        q_d = np.asarray(cfg.case.q_goal)
        out.append(build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, q_d))
    return cfg, robot, out


def _kernel_or_skip(ctrl):
    if ctrl.qp.kernel is None:
        pytest.skip(f"no condensing kernel here: {ctrl.jit_error}")


def _rel(a, b):
    """Largest difference relative to b's largest entry, over the finite entries (the
    infinite bounds must be the same)."""
    fin = np.isfinite(b)
    np.testing.assert_array_equal(a[~fin], b[~fin])
    return float(np.abs(a[fin] - b[fin]).max() / max(np.abs(b[fin]).max(), 1e-300))


@pytest.mark.parametrize(
    ("design", "sets"),
    [
        ("case1_nominal.yaml", []),  # the report's design: soft terminal box
        ("case1_nominal.yaml", ["mpc.terminal_box.mode=hard", "mpc.horizon=12"]),
        ("case1_nominal_near_limit.yaml", ["mpc.link_limits.upper=[0.8, 1.0]"]),
        ("3r_nominal.yaml", ["mpc.weights.link=3.0"]),  # n = 3, a general stage weight
    ],
)
def test_the_kernel_forms_the_numpy_qp(configs_dir, design, sets):
    """At the same rollout both QPs (every array the solver or the feedback reads) agree to
    QP_REL_TOL, and so do their first-order moves to another x_0 (feedback, and a prepared
    gradient step's feedback_prepared)."""
    from flexjoint.control.condense import stage_matrices

    cfg, robot, (a, b) = _pair(configs_dir, design, sets)
    _kernel_or_skip(b)
    assert a.qp.kernel is None
    pr = a.prob
    x0 = robot.rest_state(cfg.case.q_start)
    rng = np.random.default_rng(1)
    U = rng.uniform(-20.0, 20.0, (pr.N, pr.n))
    dx = 1e-3 * rng.standard_normal(4 * pr.n)
    for ctrl in (a, b):
        ctrl.qp.sensitivity = ctrl.qp.prepared_steps = True
        stages = stage_matrices(ctrl.rollout(x0, U, copy=True), pr.n, pr.N)
        ctrl.qp.cost0 = ctrl.qp.linearised(*stages, U, ctrl.u_prev)
    qa, qb = a.qp, b.qp
    assert qb.cost0 == pytest.approx(qa.cost0, rel=QP_REL_TOL)
    np.testing.assert_array_equal(qb.H, qb.H.T)  # exactly symmetric, as DAQP's data must be
    for name in ("H", "g", "A", "_lb_all", "_ub_all", "_G", "_Gx", "_Arx"):
        assert _rel(getattr(qb, name), getattr(qa, name)) < QP_REL_TOL, name
    for qp in (qa, qb):
        qp.feedback(dx)
    assert _rel(qb.g, qa.g) < QP_REL_TOL
    assert _rel(qb._lb_all, qa._lb_all) < QP_REL_TOL
    for qp in (qa, qb):
        qp.keep_prepared()
        qp.feedback_prepared(dx)
    assert _rel(qb.g, qa.g) < QP_REL_TOL
    assert _rel(qb._ub_all, qa._ub_all) < QP_REL_TOL


@pytest.mark.parametrize(
    ("design", "sets"),
    [
        ("case1_nominal.yaml", ["mpc.hessian_refresh=1", "mpc.split_phases=true",
                                "mpc.prepare_every_step=true"]),
        ("case1_nominal_near_limit.yaml", ["mpc.split_phases=true", "mpc.prepare_every_step=true",
                                           "mpc.background_refresh=7",
                                           "mpc.background_worker=interleaved"]),
    ],
)  # fmt: skip
def test_compiled_condensing_keeps_the_closed_loop(configs_dir, design, sets):
    """Exact RTI with every step prepared, and the near-limit design with the refresh
    interleaved in the slack (the worker's own QP condenses with the kernel too): the closed
    loop stays within LOOP_TOL of numpy's, with no solver failure."""
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / design
    a = run(load(base, [*sets, "sim.duration=0.3"]))
    b = run(load(base, [*sets, "sim.duration=0.3", "mpc.condensing=compiled"]))
    if not b.solver.jit_used.get("condense_kernel"):
        pytest.skip(f"no condensing kernel here: {b.solver.jit_error}")
    assert np.abs(a.trajectory.q - b.trajectory.q).max() < LOOP_TOL
    assert a.metrics["n_solver_fail"] == b.metrics["n_solver_fail"] == 0


def test_without_a_compiler_the_refresh_condenses_in_numpy(configs_dir, monkeypatch):
    """No C compiler: no kernel, the reason in jit_error, and the numpy path's numbers."""
    from flexjoint.control import compile_cache, native

    monkeypatch.setattr(compile_cache, "_compiler", lambda: None)
    monkeypatch.setattr(native, "_loaded", {})
    cfg, robot, (a, b) = _pair(configs_dir, "case1_nominal.yaml", ["mpc.jit=false"])
    assert b.qp.kernel is None and b.jit_used["condense_kernel"] is False
    assert "condense_kernel: no C compiler" in b.jit_error and "numpy" in b.jit_error
    x0 = robot.rest_state(cfg.case.q_start)
    for ctrl in (a, b):
        ctrl.reset(x0)
    for _ in range(3):  # arming, then refreshes (hessian_refresh 10: the first is one)
        np.testing.assert_array_equal(a.step(x0).tau, b.step(x0).tau)
    np.testing.assert_array_equal(a.U, b.U)


def test_a_truncated_kernel_library_is_built_again(monkeypatch, tmp_path):
    """A cached kernel cut off mid-write (its checksum no longer matches) is compiled again,
    never loaded."""
    from flexjoint.control import compile_cache, native

    if compile_cache._compiler() is None:
        pytest.skip("no C compiler here")
    monkeypatch.setenv("FLEXJOINT_CACHE", str(tmp_path))
    monkeypatch.setattr(native, "_loaded", {})
    lib, why = native.condense_kernel()
    assert lib is not None, why
    (so,) = tmp_path.glob("fj_condense_*.so")
    size = so.stat().st_size
    cut = tmp_path / "cut"  # (a new file renamed over it: this process maps the loaded one)
    cut.write_bytes(so.read_bytes()[:512])
    cut.replace(so)
    monkeypatch.setattr(native, "_loaded", {})
    again, why = native.condense_kernel()
    assert again is not None, why
    assert so.stat().st_size == size and compile_cache._verified(so)


def test_the_kernels_factorisation_is_lapacks(configs_dir):
    """With the kernel, DAQPBackend's LAPACK step (H = LL', L^-1, the rows [L^-T; A L^-T])
    runs in C: the same L^-1 and rows as LAPACK's to QP_REL_TOL on a refreshed QP, and a
    Hessian that is not positive definite is refused as LAPACK's is."""
    from flexjoint.control.condense import stage_matrices
    from flexjoint.control.qp import DAQPBackend

    cfg, robot, (_, b) = _pair(configs_dir, "case1_nominal.yaml", ["mpc.hessian_refresh=1"])
    _kernel_or_skip(b)
    pr, qp = b.prob, b.qp
    x0 = robot.rest_state(cfg.case.q_start)
    U = np.random.default_rng(2).uniform(-20.0, 20.0, (pr.N, pr.n))
    qp.linearised(*stage_matrices(b.rollout(x0, U, copy=True), pr.n, pr.N), U, b.u_prev)
    c, ref = DAQPBackend(qp, factorization="lapack"), DAQPBackend(qp, factorization="lapack")
    assert c._factor(qp, qp.A)
    kernel, qp.kernel = qp.kernel, None  # the same QP through LAPACK
    try:
        assert ref._factor(qp, qp.A)
        assert _rel(c._Li, ref._Li) < QP_REL_TOL
        assert _rel(c._M, ref._M) < QP_REL_TOL
        qp.H[3, 3] = -1.0  # not positive definite
        assert not ref._factor(qp, qp.A)
    finally:
        qp.kernel = kernel
    assert not c._factor(qp, qp.A)


ARM_CPUINFO = """processor\t: 0
BogoMIPS\t: 50.00
Features\t: fp asimd evtstrm aes pmull sha1 sha2 crc32 atomics fphp asimdhp cpuid asimdrdm
CPU implementer\t: 0x41
CPU architecture: 8
CPU variant\t: 0x3
CPU part\t: 0xd0c
CPU revision\t: 1
"""


def test_the_kernels_cpu_tag_names_x86_and_arm_cpus():
    """The library's key holds the CPU (x86's model and flags, Arm's features and part), so a
    -march=native build is never loaded on another CPU; with no CPU lines there is no tag
    (and no -march=native build)."""
    from flexjoint.control import native

    arm = native._cpu_tag(ARM_CPUINFO)
    assert "Features" in arm and "0xd0c" in arm
    assert native._cpu_tag(ARM_CPUINFO.replace("0xd0c", "0xd40")) != arm  # another core
    x86 = native._cpu_tag("model name\t: Some CPU\nflags\t\t: fpu sse2 avx2\nflags\t: again\n")
    assert "avx2" in x86 and "again" not in x86
    assert native._cpu_tag("processor\t: 0\n") == ""


def test_a_refused_march_native_builds_without_it_and_says_so(monkeypatch, tmp_path):
    """A compiler that refuses -march=native: the kernel is built without it, its note (the
    controller's jit_error) says so, and the failing build is not rerun in this process.
    Nothing is deleted before a build: a library another process loads meanwhile stays
    whole."""
    import subprocess

    from flexjoint.control import compile_cache, native

    if compile_cache._compiler() is None:
        pytest.skip("no C compiler here")
    monkeypatch.setenv("FLEXJOINT_CACHE", str(tmp_path))
    monkeypatch.setattr(native, "_loaded", {})
    monkeypatch.setattr(native, "_failed", {})
    monkeypatch.setattr(native, "FLAGS", [*native.FALLBACK_FLAGS, "-mno-such-flag-here"])
    calls = []
    real = subprocess.run

    def run(cmd, **kw):
        calls.append(cmd)
        return real(cmd, **kw)

    monkeypatch.setattr(compile_cache.subprocess, "run", run)  # (the build: build_library)
    lib, note = native.condense_kernel()
    assert lib is not None and "built without -march=native" in note, note
    assert len(calls) == 2  # the refused build, then the plain one
    (so,) = tmp_path.glob("fj_condense_*.so")
    so.with_name(so.name + ".sha256").unlink()  # as a reader sees a library mid-write
    monkeypatch.setattr(native, "_loaded", {})

    def run_checking(cmd, **kw):  # the library is still there while it is built again
        assert so.is_file()
        return run(cmd, **kw)

    monkeypatch.setattr(compile_cache.subprocess, "run", run_checking)
    again, note = native.condense_kernel()
    assert again is not None and "built without -march=native" in note
    assert len(calls) == 3  # only the plain build again: the refused one is remembered
    assert compile_cache._verified(so)


_KERNEL_PROBE = (
    "from flexjoint.control.native import condense_kernel\n"
    "lib, note = condense_kernel()\n"
    "print(lib is not None, repr(note))\n"
)


def test_a_verified_kernel_that_does_not_load_is_built_again(tmp_path):
    """A library whose checksum matches but which does not load (built elsewhere, damaged
    after its checksum): that process falls back (and says why) and drops the checksum, so
    the next process builds it again instead of failing on it forever. (Fresh processes: a
    process that loaded a library gets it back from the loader by name.)"""
    import os
    import subprocess
    import sys

    from flexjoint.control import compile_cache

    if compile_cache._compiler() is None:
        pytest.skip("no C compiler here")
    env = {**os.environ, "FLEXJOINT_CACHE": str(tmp_path)}

    def probe():
        r = subprocess.run([sys.executable, "-c", _KERNEL_PROBE], env=env, capture_output=True,
                           text=True, timeout=120)  # fmt: skip
        assert r.returncode == 0, r.stderr
        return r.stdout.strip()

    assert probe() == "True ''"
    libs = sorted(tmp_path.glob("fj_condense_*.so"))
    assert len(libs) == 1
    so = libs[0]
    so.write_bytes(b"not a library" * 100)
    so.with_name(so.name + ".sha256").write_text(compile_cache._sha256(so) + "\n")
    assert compile_cache._verified(so)
    out = probe()  # falls back to the build without -march=native, says why
    assert out.startswith("True") and "loading" in out, out
    assert not so.with_name(so.name + ".sha256").exists()
    assert probe() == "True ''"  # the next process: built again and loaded
    assert compile_cache._verified(so)
