"""The review items of the architecture issue, each with a test that fails if it comes back."""

import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

import flexjoint
from flexjoint.config import ConfigError, load
from flexjoint.control import FALLBACK_PLAN, OK, build_controller, build_problem
from flexjoint.control.base import SolveResult
from flexjoint.experiments.results import read_run, write_run
from flexjoint.experiments.simulate import run
from flexjoint.model import StateLayout, build_robot
from flexjoint.model.elastic import CubicLaw


def _cfg(configs_dir, *sets, exp="case1_nominal"):
    from conftest import experiment

    case, _, scenario = exp.partition("_")
    return experiment(case, scenario, sets=sets)


def test_failed_step_messages_reach_the_file(configs_dir, tmp_path):
    """A QP capped at one iteration fails; the solver's message is stored per step."""
    res = run(_cfg(configs_dir, "sim.duration=0.03", "mpc.qp_max_iter=1"))
    failed = ~res.solver.solver_ok
    assert failed.any()
    back = read_run(write_run(tmp_path / "r.h5", res))
    assert back.solver.message.shape == res.solver.status.shape
    assert all("daqp exit flag" in m for m in back.solver.message[failed])
    assert all(m == "" for m in back.solver.message[~failed])


def test_programming_errors_raise_numerical_failures_are_recorded(configs_dir):
    cfg = _cfg(configs_dir)
    robot = build_robot(cfg.robot)
    ctrl = build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, cfg.case.q_goal)
    x = robot.rest_state(cfg.case.q_start)
    ctrl.reset(x)
    assert ctrl.step(x).status == OK

    def singular(*args):
        raise np.linalg.LinAlgError("singular matrix")

    ctrl.solve = singular
    info = ctrl.step(x)  # bad numbers: a recorded failure, the shifted plan is applied
    assert info.status == FALLBACK_PLAN and "LinAlgError: singular matrix" in info.message
    assert np.all(np.isfinite(info.tau))

    def bug(*args):
        raise TypeError("a bug, not a bad number")

    ctrl.solve = bug
    with pytest.raises(TypeError, match="a bug"):
        ctrl.step(x)


def _stepped(configs_dir, *sets):
    """An RTI controller of case 1 (``sets`` applied) reset at the start and stepped once:
    (ctrl, x)."""
    cfg = _cfg(configs_dir, *sets)
    robot = build_robot(cfg.robot)
    ctrl = build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, cfg.case.q_goal)
    x = robot.rest_state(cfg.case.q_start)
    ctrl.reset(x)
    assert ctrl.step(x).status == OK
    return ctrl, x


@pytest.mark.parametrize(
    "bad, why",
    [
        (np.nan, "non-finite"),
        (np.inf, "non-finite"),
        (-np.inf, "non-finite"),
        (1e3, "violates constraints by"),  # finite, far outside |u| <= 100 Nm
        (None, ""),  # the QP's own solution: accepted
    ],
)
@pytest.mark.parametrize("jit", [True, False])
def test_a_qp_solution_is_checked_before_it_is_applied(configs_dir, bad, why, jit):
    """The RTI step's check of a QP solution that its solver called a success (since stop
    37 in C with ``mpc.jit``, the kernel's fj_violation, else in numpy with one maximum
    over both sides of every bound and row): a non-finite or violating solution is a
    failure with its reason, the QP's own is accepted; no warning either way."""
    from flexjoint.control.qp import QPResult

    ctrl, x = _stepped(configs_dir, f"mpc.jit={str(jit).lower()}")
    if jit and ctrl.jit_error == "":  # (a machine with a C compiler: the kernel's check)
        assert ctrl.qp._check is not None
    if not jit:
        assert ctrl.qp._check is None
    Ubar = ctrl.shifted(ctrl.U)
    ctrl.gradient(x, Ubar)
    res = ctrl.backend.solve(ctrl.qp, False)
    assert res.ok
    sol = res.x.copy()
    if bad is not None:
        sol[3] = bad  # (an input of the first stages: a box bound, and rows of the box)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # (inf - inf in a bound's check would warn)
        out = ctrl._finish(QPResult(sol, res.cost, True, res.iterations), Ubar, 0.0)
    assert out.ok == (bad is None) and why in out.message


@pytest.mark.parametrize("factorization", ["daqp", "lapack"])
def test_daqp_takes_infinite_bounds_as_none(configs_dir, factorization):
    """DAQP gets the QP's bounds as they are, +-inf where there is none (the soft box's other
    half, the slacks' upper bounds; unclipped since stop 37): the same solution, bit for
    bit, and the same iterations as with those bounds at DAQP's +-1e30, cold and warm."""
    import copy

    from flexjoint.control.qp import BIG, DAQPBackend

    qp = _stepped(configs_dir)[0].qp
    assert np.isinf(qp._ub_all).any() and np.isinf(qp._lb_all).any()
    clipped = copy.copy(qp)  # (its own bound buffers, clipped; the rest shared)
    clipped._lb_all = np.maximum(qp._lb_all, -BIG)
    clipped._ub_all = np.minimum(qp._ub_all, BIG)
    a, b = (DAQPBackend(qp, factorization=factorization) for _ in range(2))
    for refresh in (True, False):  # a cold solve, then one warm from its working set
        ra, rb = a.solve(qp, refresh), b.solve(clipped, refresh)
        assert ra.ok and rb.ok and ra.iterations == rb.iterations
        assert np.array_equal(ra.x, rb.x)
        qp.g[:2] += 5.0  # (another gradient, in the array both share: work for the warm one)


def test_the_kernels_violation_is_numpys(configs_dir):
    """fj_violation (the check with ``mpc.jit``) against the numpy check on the same QP
    and solutions inside, on and outside the bounds and rows: equal to rounding (A v
    summed in another order; 1e-12 relative to the rows' values, about 1e3 ulps)."""
    from flexjoint.control.native import condense_kernel

    if condense_kernel()[0] is None:
        pytest.skip("no C compiler: no kernel")
    qp = _stepped(configs_dir)[0].qp
    assert qp._check is not None and qp.ncon > 0
    check = qp._check
    rng = np.random.default_rng(0)
    for scale in (0.0, 1e-3, 10.0, 300.0):  # inside, near and far outside |u| <= 100 Nm
        v = scale * rng.standard_normal(qp.nv)
        qp._check = check
        c = qp.violation(v)
        qp._check = None
        n = qp.violation(v)
        assert c == pytest.approx(n, rel=1e-12, abs=1e-12)
    assert scale > 0 and n > 1.0  # (the last one outside)


@pytest.mark.parametrize("jit", [False, True])
def test_jit_use_is_recorded_per_function(configs_dir, tmp_path, jit):
    res = run(_cfg(configs_dir, "sim.duration=0.03", f"mpc.jit={str(jit).lower()}"))
    back = read_run(write_run(tmp_path / "r.h5", res))
    assert set(back.solver.jit_used) == {"rti_lin", "rti_grad"}
    if jit and back.solver.jit_error == "":  # a machine with a C compiler
        assert all(back.solver.jit_used.values())
    if not jit:
        assert not any(back.solver.jit_used.values()) and "jit off" in back.solver.jit_error


def test_failed_first_convergence_is_tried_again(configs_dir):
    """The arming iterations of the first step fail once: the next step arms again (it used
    to skip to a plain RTI step on an unconverged plan)."""
    cfg = _cfg(configs_dir)
    robot = build_robot(cfg.robot)
    ctrl = build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, cfg.case.q_goal)
    x = robot.rest_state(cfg.case.q_start)
    ctrl.reset(x)
    real = ctrl.qp_step
    calls = []

    def flaky(x0, Ubar, refresh=True):
        calls.append(refresh)
        if len(calls) == 1:
            return SolveResult(None, False, message="injected failure")
        return real(x0, Ubar, refresh)

    ctrl.qp_step = flaky
    assert ctrl.step(x).status != OK
    n_first = len(calls)
    info = ctrl.step(x)
    assert info.status == OK
    assert len(calls) - n_first >= 2  # Gauss-Newton iterations to convergence, not one RTI step


class ScaledCubic(CubicLaw):
    """psi = p[0] (k1 z + k2 z^3): a law whose parameter changes the set point."""

    @property
    def n_params(self):
        return 1

    def params(self):
        return np.array([1.0])

    def casadi(self, z, p=None):
        return (1.0 if p is None else p[0]) * super().casadi(z)


def test_set_point_uses_the_given_parameters(configs_dir):
    cfg = _cfg(configs_dir)
    robot = build_robot(cfg.robot)
    law = ScaledCubic((1e3, 1e3), (1e2, 1e2))
    q_d = np.array(cfg.case.q_goal)
    own = build_problem(robot, law, cfg.mpc, cfg.sim.dt, q_d)
    soft = build_problem(robot, law, cfg.mpc, cfg.sim.dt, q_d, p=np.array([0.5]))
    # half the stiffness: about twice the deflection g(q_d) / K
    z_own, z_soft = q_d - own.theta_d, q_d - soft.theta_d
    np.testing.assert_allclose(z_soft, 2 * z_own, rtol=1e-3)
    np.testing.assert_allclose(soft.x_d[StateLayout(2).theta], soft.theta_d)


def test_with_overrides_revalidates_and_updates_text(configs_dir):
    path = configs_dir / "experiments" / "case1_nominal.yaml"
    cfg = load(path)
    ref = cfg.with_overrides("mpc.solver=ipopt")
    assert ref.mpc.solver == "ipopt" and "solver: ipopt" in ref.text
    assert ref.digest != cfg.digest
    assert ref.text == load(path, ["mpc.solver=ipopt"]).text
    with pytest.raises(ConfigError) as e:
        cfg.with_overrides("mpc.horizon=0")
    assert str(e.value).startswith("--set mpc.horizon=0: mpc.horizon: must be >= 1")


def test_every_robot_entry_point_validates(tmp_path):
    bad = tmp_path / "robot.yaml"
    bad.write_text("n_links: 2\ncom: 1.5\n")  # CoM beyond a 1 m link
    with pytest.raises(ConfigError, match="CoM distance 1.5 m of link 1 exceeds"):
        build_robot(bad)
    from flexjoint.config import RobotConfig

    with pytest.raises(ConfigError, match="exceeds its length"):
        build_robot(RobotConfig(com=(1.5,)))


def test_import_loads_nothing_heavy_and_keeps_the_backend(tmp_path):
    code = textwrap.dedent("""
        import sys, matplotlib
        matplotlib.use("template")
        import flexjoint
        heavy = [m for m in ("casadi", "matplotlib.pyplot", "sklearn", "daqp", "h5py")
                 if m in sys.modules]
        assert not heavy, heavy
        import flexjoint.report.figures
        assert matplotlib.get_backend() == "template", matplotlib.get_backend()
        print("ok")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_python_api(configs_dir, tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)
    cfg = flexjoint.load(configs_dir / "experiments/case1_nominal.yaml", set=["sim.duration=0.05"])
    threads = []

    def progress(k, total):
        from threadpoolctl import threadpool_info

        threads.extend(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")

    res = flexjoint.simulate(cfg, progress=progress)
    assert res.metrics["final_error"] > 0 and res.trajectory.q.shape == (51, 2)
    assert threads and set(threads) == {1}  # single-threaded BLAS on the API path too
    ax = res.plot()
    assert len(ax.get_lines()) >= 2
    assert list(tmp_path.iterdir()) == []  # nothing written unless asked
    out = tmp_path / "r.h5"
    flexjoint.simulate(cfg, out=out)
    np.testing.assert_array_equal(flexjoint.read_run(out).trajectory.q, res.trajectory.q)
    from flexjoint.io.h5 import OutputError

    with pytest.raises(OutputError, match="holds a run of a different config"):
        flexjoint.simulate(cfg.with_overrides("sim.duration=0.04"), out=out)


def test_one_mpc_file_serves_any_number_of_links(configs_dir):
    cfg = load(configs_dir / "experiments/3r_nominal.yaml", ["sim.duration=0.03"])
    robot = build_robot(cfg.robot)
    ctrl = build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, cfg.case.q_goal)
    assert ctrl.prob.S.shape == (12, 12) and ctrl.prob.K_lqr.shape == (3, 12)
    res = run(cfg)
    assert res.metrics["n_solver_fail"] == 0 and res.trajectory.tau.shape == (30, 3)


def test_state_layout_names_the_blocks():
    lay = StateLayout(3)
    x = np.arange(12.0)
    q, th, qd, thd = lay.split(x)
    np.testing.assert_array_equal(q, [0, 1, 2])
    np.testing.assert_array_equal(thd, [9, 10, 11])
    np.testing.assert_array_equal(lay.deflection(x), q - th)
    np.testing.assert_array_equal(lay.split_rows(np.vstack([x, x]))[2], [qd, qd])


def test_bench_leaves_no_temporary_folder(configs_dir, monkeypatch, tmp_path):
    import tempfile

    from flexjoint.experiments import bench

    made = []
    real = tempfile.mkdtemp

    def mkdtemp(**kw):
        made.append(real(dir=tmp_path, **kw))
        return made[-1]

    monkeypatch.setattr(bench.tempfile, "mkdtemp", mkdtemp)

    def no_rows(*a, **k):
        raise ConfigError("x.yaml", "mpc", "injected")

    monkeypatch.setattr(bench, "run_bench", lambda cfg, **k: {})
    monkeypatch.setattr(bench, "fast_row", no_rows)
    lines = []
    bench.bench_command(_cfg(configs_dir), echo=lines.append)
    assert made and not any(p.exists() for p in map(__import__("pathlib").Path, made))
    assert any("extra rows skipped" in s for s in lines)
    assert (bench.packaged_configs() / "experiments" / "case1_nominal.yaml").is_file()


def test_bench_only_runs_the_rows_it_names(configs_dir, monkeypatch, tmp_path):
    """``flexjoint bench --only``: of the extra rows only those whose label holds the text
    (any case), in their order; the first row (the baseline) runs anyway."""
    from flexjoint.experiments import bench, bench_gp  # (bench_gp: the rows with a GP)

    ran = []
    monkeypatch.setattr(bench, "run_bench", lambda cfg, **k: {"fast_deadline_misses": 0})
    monkeypatch.setattr(
        bench, "machine_stalls", lambda **k: {"stalls": 0, "max_gap_ms": 0.0, "seconds": 1.0}
    )
    priority: dict[str, int | None] = {}  # each row's sim.realtime_priority

    def fast_row(c, label, *a):
        priority[label] = c.sim.realtime_priority
        return ran.append(label) or {"label": label}

    monkeypatch.setattr(bench, "fast_row", fast_row)
    monkeypatch.setattr(bench_gp, "gp_model_for_bench", lambda *a, **k: tmp_path / "none.h5")
    summary = bench.bench_command(_cfg(configs_dir), echo=lambda s: None, only=("3r ARM",))
    assert ran == [
        "3R arm (N = 30)",
        "3R arm, every step prepared",
        "3R arm, background",
        "3R arm, background interleaved",
        "3R arm, background interleaved, compiled condensing",
        "3R arm, background interleaved, compiled condensing, FIFO",  # (its twin, stop 41)
        "3R arm, background idle, paced (spin_c), pinned",
        "3R arm, background 10 idle, paced (spin_c), pinned",
        "3R arm, background, paced (spin)",  # (the paced rows come last)
        "3R arm, background, paced (spin), pinned",  # (and their pinned twins after them)
        "3R arm, background, paced (spin_c), pinned",  # (then those with the wait in C)
    ]
    assert [r["label"] for r in summary["rows"]] == ran
    prov = summary["provenance"]  # where and on what the numbers were measured
    assert prov["bench_only"] == ["3r ARM"] and prov["bench_targets"] is False
    assert prov["git_revision"] and prov["version_numpy"] and prov["config"]
    assert prov["machine_logical_cpus"] >= 1 and prov["machine_cpu"]
    ran.clear()
    said: list[str] = []
    monkeypatch.setattr(bench_gp, "refit_row", lambda m, echo: {"label": "online retrain"})
    monkeypatch.setattr(bench_gp, "shared_model_for_bench", lambda *a, **k: tmp_path / "s.h5")
    bench.bench_command(_cfg(configs_dir), echo=said.append)
    assert len(ran) > 10 and "3R arm (N = 30)" in ran  # no filter: every row
    assert set(bench.PACED_LABELS) <= set(ran)  # the paced rows too, each built
    assert not any("skipped" in s for s in said), said
    assert set(bench.RECOMMENDED) <= set(ran)  # every target's recommended row is a row
    every = list(ran)
    bases = [rec.removesuffix(", FIFO") for rec in bench.RECOMMENDED]  # (N = 100's: its twin)
    assert sum(rec.endswith(", FIFO") for rec in bench.RECOMMENDED) == 1
    from flexjoint.experiments.targets import FORMER_RECOMMENDED  # (their twins kept)

    assert FORMER_RECOMMENDED and not set(FORMER_RECOMMENDED) & set(bases)
    bases += FORMER_RECOMMENDED
    for base in bases:  # each followed by its twin at SCHED_FIFO, and only they
        assert every[every.index(base) + 1] == f"{base}, FIFO"
        assert priority[base] is None and priority[f"{base}, FIFO"] == 50
    assert sum(p is not None for p in priority.values()) == len(bases)
    ran.clear()  # --only FIFO: the twins, the GP rows among them (their models loaded)
    bench.bench_command(_cfg(configs_dir), echo=lambda s: None, only=("fifo",))
    assert ran == [f"{label}, FIFO" for label in every if label in bases]
    ran.clear()  # --targets: only the recommended rows, in the catalogue's order
    bench.bench_command(_cfg(configs_dir), echo=lambda s: None, targets=True)
    assert ran == [label for label in every if label in bench.RECOMMENDED]
    assert len(ran) == len(bench.RECOMMENDED)


def test_bench_only_that_names_no_row_is_an_error(configs_dir, monkeypatch, tmp_path):
    """An ``--only`` text that no row's label holds (a typo) is the user's mistake: one line
    naming it, exit 2, no summary file, before any row runs (the baseline included); before
    this the run passed its deadline check on the baseline alone. With ``--targets`` a text
    must name a recommended row."""
    from typer.testing import CliRunner

    from flexjoint.cli import app
    from flexjoint.experiments import bench, bench_gp

    ran: list[str] = []
    monkeypatch.setattr(
        bench, "run_bench", lambda cfg, **k: ran.append("baseline") or {"fast_deadline_misses": 0}
    )
    monkeypatch.setattr(
        bench, "machine_stalls", lambda **k: {"stalls": 0, "max_gap_ms": 0.0, "seconds": 1.0}
    )
    monkeypatch.setattr(
        bench, "fast_row", lambda c, label, *a: ran.append(label) or {"label": label}
    )
    monkeypatch.setattr(bench_gp, "gp_model_for_bench", lambda *a, **k: tmp_path / "none.h5")
    with pytest.raises(ConfigError, match="'exact rti x': no row's label holds it"):
        bench.bench_command(_cfg(configs_dir), echo=lambda s: None, only=("3r arm", "exact rti x"))
    assert ran == []  # (before any row: the labels listed without running one)
    with pytest.raises(ConfigError, match="no recommended row's label holds it"):
        bench.bench_command(  # a row, but not a recommended one
            _cfg(configs_dir), echo=lambda s: None, only=("3R arm (N = 30)",), targets=True
        )
    assert ran == []
    bench.bench_command(_cfg(configs_dir), echo=lambda s: None, only=("EXACT rti",))  # fine
    assert ran[0] == "baseline" and ran[1:] and all("exact rti" in r.lower() for r in ran[1:])
    out = tmp_path / "bench.json"
    res = CliRunner().invoke(app, ["bench", "--only", "no such row", "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert "error: --only: 'no such row': no row's label holds it" in res.output
    assert "Traceback" not in res.output and not out.exists()
    res = CliRunner().invoke(app, ["bench", "--only", "exact RTI", "--no-extra"])
    assert res.exit_code == 2 and "error: --only: --no-extra:" in res.output, res.output


def test_the_paced_rows_are_the_unpaced_ones_paced(configs_dir, tmp_path):
    """Each paced bench row is a background row with sim.realtime and a spinning wait; the
    report design's and the exact RTI's are built on the bench's own config (its --set items
    reach them, as the unpaced rows'), and PACED_LABELS names exactly the rows built."""
    from flexjoint.experiments import bench, bench_gp  # (bench_gp: the rows with a GP)

    cfg = _cfg(configs_dir).with_overrides("mpc.horizon=20")
    root = bench.packaged_configs() / "experiments"
    near = f"mpc={bench.packaged_configs() / 'mpc' / 'near_limit.yaml'}"
    online = [  # (as bench_command's online rows)
        f"scenario={bench.packaged_configs() / 'scenarios' / 'online_gp.yaml'}",
        near,
        "scenario.predictor.model=",
        "scenario.online.retrain_delay=10",
        *bench.EVERY,
        *bench_gp.CHAINED,
    ]
    rows = bench.paced_rows(cfg, root, tmp_path / "m.h5", tmp_path / "s.h5", near, [], online)
    assert tuple(label for label, _, _ in rows) == bench.PACED_LABELS
    for label, c, _ in rows:
        wait = "spin_c" if "paced (spin_c)" in label else "spin"  # (the pinned rows' twins)
        assert c.sim.realtime and c.sim.realtime_wait == wait, label
        assert bool(c.sim.pin_threads) == label.endswith(", pinned"), label  # (the twins)
        assert c.mpc.split_phases and c.mpc.prepare_every_step, label
    by = {label: c for label, c, _ in rows}
    for label, c in by.items():  # each spin_c row: its pinned row with the wait in C, no more
        if "paced (spin_c)" in label:
            twin = by[label.replace("paced (spin_c)", "paced (spin)")]
            assert c.with_overrides("sim.realtime_wait=spin").text == twin.text, label
    assert by["report design, background, paced (spin)"].mpc.horizon == 20
    assert by["exact RTI, every step prepared, compiled condensing, paced (spin)"].mpc.horizon == 20


def test_bench_deadline_check_names_the_rows_that_missed():
    """The bench's own check (issue 13): every row's steps over the period counted."""
    from flexjoint.experiments.bench import deadline_check

    ok = {"fast_deadline_misses": 0, "rows": [{"label": "a", "deadline_misses": 0}]}
    assert deadline_check(ok) == []
    bad = {
        "fast_deadline_misses": 2,
        "rows": [{"label": "a ", "deadline_misses": 0}, {"label": "zo", "deadline_misses": 7}],
    }
    assert deadline_check(bad) == ["fast (rti) (2 steps)", "zo (7 steps)"]
    assert deadline_check({"rows": [{"label": "retrain", "median_ms": 0.3}]}) == []
    bad["rows"][1].update(off_cpu_misses=5, cpu_over=2)
    assert deadline_check(bad)[1] == "zo (7 steps, 5 off-CPU)"


def test_misses_split_by_the_control_thread_cpu_time():
    """A step over the period is 'off-CPU' when its thread ran for under half its wall time
    (descheduled, or waiting for the GIL); 'cpu_over' when its CPU time alone is over."""
    from types import SimpleNamespace

    from flexjoint.experiments.bench import miss_counts, work_check

    wall = np.array([0.5, 1.5, 2.0, 1.1])  # [ms] the rows' work (solve + preparation)
    ex = {  # [s] the loop's window per step, from step 0 (the first is skipped)
        "work_time": np.array([9.0, 0.5, 1.6, 2.1, 1.2]) * 1e-3,
        "cpu_time": np.array([9.0, 0.4, 1.2, 0.3, 1.05]) * 1e-3,
    }
    res = SimpleNamespace(solver=SimpleNamespace(extra=ex))
    m = miss_counts(wall, 1.0, res)
    steps = [2, 3, 4]  # (the steps k over the period: wall[0] is step 1's)
    assert m == {"deadline_misses": 3, "over_steps": steps, "off_cpu_misses": 1, "cpu_over": 2,
                 "off_cpu_steps": [3]}  # fmt: skip
    assert miss_counts(wall, 1.0) == {"deadline_misses": 3, "over_steps": steps}
    ex["worker_wait"] = np.array([0.0, 0.0, 0.0, 1.5, 0.0]) * 1e-3  # step 3 waited on a job
    assert miss_counts(wall, 1.0, res) == {
        "deadline_misses": 3, "over_steps": steps, "off_cpu_misses": 0, "cpu_over": 3,
        "off_cpu_steps": [], "helper_misses": 1, "helper_steps": [3],  # (2.0 - 1.5 ms fits)
    }  # fmt: skip
    summary = {"fast_cpu_over": 0, "rows": [{"label": "a", **m}, {"label": "b", "cpu_over": 0}]}
    assert work_check(summary) == ["a (2 steps)"]


def test_steps_over_split_by_the_threads_context_switches():
    """/solver/context_switches (voluntary, involuntary) per step: a step over with a
    voluntary switch 'waited' (the GIL, a lock), with only involuntary ones 'preempted';
    a step within the period is not counted, whatever its switches."""
    from types import SimpleNamespace

    from flexjoint.experiments.deadlines import deadline_check, miss_counts, off_cpu_note

    wall = np.array([1.5, 0.5, 2.0, 1.1, 1.3])  # [ms] steps 1-5: 1, 3, 4 and 5 over
    sw = np.array([[0, 0], [2, 1], [3, 0], [0, 4], [0, 0], [0, 0]])  # from step 0
    res = SimpleNamespace(solver=SimpleNamespace(extra={"context_switches": sw}))
    m = miss_counts(wall, 1.0, res)
    assert m["waited_steps"] == [1] and m["preempted_steps"] == [3]  # (step 2: within Ts)
    assert (m["waited_misses"], m["preempted_misses"]) == (1, 1)  # steps 4, 5: neither
    row = {"label": "r", "deadline_misses": 4, "off_cpu_misses": 2, **m}
    assert deadline_check({"rows": [row]}) == ["r (4 steps, 2 off-CPU, 1 waited, 1 preempted)"]
    assert off_cpu_note(row) == " (2 off-CPU, 1 waited, 1 preempted)"
    row["off_cpu_misses"] = 0  # a waited step whose thread stayed on the CPU: still named
    assert off_cpu_note(row) == " (1 waited, 1 preempted)"
    assert off_cpu_note({"off_cpu_misses": 0}) == ""
    # with the CPU times: a step whose CPU time alone is over Ts is not the switch's
    res.solver.extra["cpu_time"] = np.array([0.1, 1.2, 0.3, 0.5, 0.4, 0.4]) * 1e-3  # [s]
    res.solver.extra["work_time"] = np.array([0.1, 1.5, 0.5, 2.0, 1.1, 1.3]) * 1e-3
    m = miss_counts(wall, 1.0, res)
    assert m["cpu_over"] == 1 and m["waited_steps"] == [] and m["preempted_steps"] == [3]


def test_a_step_over_behind_a_late_helper_is_the_helpers():
    """A step over the period that would have fitted but for its wait for a helper (the
    background worker's job at its take-up, /solver/worker_wait; a retrain's reply at its
    hand-over, /learning/handover_wait_s) is counted ``helper`` (since stop 42), not waited
    nor preempted whatever its switches, nor among the steps on the CPU at full speed; a step
    whose wait does not cover its excess stays the work's."""
    from types import SimpleNamespace

    from flexjoint.experiments.deadlines import miss_counts, off_cpu_note, with_deadline_check
    from flexjoint.experiments.target_runs import _unexplained
    from flexjoint.experiments.targets import RECOMMENDED

    wall = np.array([1.5, 0.5, 2.0, 1.1, 1.4])  # [ms] steps 1-5: 1, 3, 4 and 5 over
    sw = np.array([[0, 0], [2, 0], [0, 0], [3, 0], [1, 0], [0, 1]])  # from step 0
    ww = np.array([0.0, 0.6, 0.0, 0.5, 0.0, 0.0]) * 1e-3  # [s] step 1's 0.6 ms: fits without
    hand = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.45]) * 1e-3  # step 5: a late retrain's reply
    res = SimpleNamespace(solver=SimpleNamespace(extra={"context_switches": sw,
                          "worker_wait": ww}), learning={"handover_wait_s": hand})  # fmt: skip
    m = miss_counts(wall, 1.0, res)
    # step 3 waited 0.5 ms but needed 1.0 less: the work's (a voluntary switch: waited)
    assert m["helper_steps"] == [1, 5] and m["helper_misses"] == 2
    assert m["waited_steps"] == [3, 4] and m["preempted_steps"] == []
    assert off_cpu_note({"off_cpu_misses": 0, **m}) == " (2 waited, 2 helper late)"
    runs = [{"over_steps": m["over_steps"], "off_cpu_steps": [], **m}]
    assert _unexplained(runs, None) == [[1, 3], [1, 4]]  # (the helpers' left out)
    lines: list[str] = []
    row = {"label": RECOMMENDED[0], "p50_ms": 0.02, "p99_ms": 0.05, "max_ms": 1.3,
           "deadline_misses": 4, **m}  # fmt: skip
    s = with_deadline_check({"rows": [row]}, lines.append)
    assert s["over_switches"]["helper"] == 2
    (line,) = [x for x in lines if "by the control thread's context switches" in x]
    assert "2 behind a late helper" in line and "0 with neither" in line


def test_the_per_run_line_counts_the_steps_over_by_their_switches():
    """The bench's per-run line: the recommended rows' steps over Ts by the control
    thread's context switches (into the summary as ``over_switches``); no line without a
    step over, none where no row carries the record."""
    from flexjoint.experiments.deadlines import with_deadline_check
    from flexjoint.experiments.targets import RECOMMENDED

    rec = {"label": RECOMMENDED[0], "p50_ms": 0.02, "p99_ms": 0.05, "max_ms": 1.3,
           "deadline_misses": 3, "waited_misses": 1, "preempted_misses": 1}  # fmt: skip
    lines: list[str] = []
    s = with_deadline_check({"rows": [rec, {"label": "other", "deadline_misses": 5,
                                            "waited_misses": 5}]}, lines.append)  # fmt: skip
    assert s["over_switches"] == {"over": 3, "waited": 1, "preempted": 1, "helper": 0,
                                  "scope": "recommended"}  # fmt: skip
    (line,) = [x for x in lines if "by the control thread's context switches" in x]
    assert (
        line.startswith("the 3 steps over Ts of the recommended rows") and "1 with neither" in line
    )
    assert line.endswith("keeps normal threads and processes off its CPU")  # (1 preempted)
    lines.clear()
    with_deadline_check({"rows": [{**rec, "preempted_misses": 0}]}, lines.append)
    (line,) = [x for x in lines if "by the control thread's context switches" in x]
    assert "realtime_priority" not in line  # (none preempted: no hint)
    lines.clear()
    s = with_deadline_check({"rows": [{**rec, "deadline_misses": 0, "waited_misses": 0,
                                       "preempted_misses": 0}]}, lines.append)  # fmt: skip
    assert s["over_switches"]["over"] == 0
    assert not any("context switches" in x for x in lines)
    lines.clear()
    s = with_deadline_check({"rows": [{k: v for k, v in rec.items() if "_misses" not in k
                                       or k == "deadline_misses"}]}, lines.append)  # fmt: skip
    assert "over_switches" not in s and not any("context switches" in x for x in lines)
    # the machine's other tasks over the rows, when the bench measured them
    lines.clear()
    others = {"seconds": 30.0, "tasks": [{"name": "kdamond.0", "pid": 350, "tid": 350,
                                          "ms": 120.0}]}  # fmt: skip
    with_deadline_check({"rows": [rec], "machine_others": others}, lines.append)
    assert lines[-1].endswith("kdamond.0 (pid 350) 120.0 ms of CPU time in 30.0 s")


def test_machine_probe_counts_gaps_of_a_clock_loop():
    """machine_stalls: a loop reading the clocks; a stall only where the thread was off the
    CPU for a gap over the period (not asserted to occur: that is the machine's)."""
    from flexjoint.experiments.bench import machine_stalls

    m = machine_stalls(seconds=0.05)
    assert m["seconds"] == 0.05 and m["stalls"] >= 0 and m["max_gap_ms"] > 0
    assert 0 <= m["gaps_charged"] <= m["gaps"] and m["gap_ms"] == pytest.approx(0.2)


def test_machine_probe_tells_charged_gaps_from_stalls(monkeypatch):
    """On scripted clocks [s]: a 0.5 ms gap whose CPU time advanced with it is a gap
    *charged* as CPU time (no stall: it is under the period, and the thread's clock ran); a
    2 ms gap without CPU time is a stall; a 0.1 ms gap is under the threshold (0.2 ms)."""
    from flexjoint.experiments import deadlines, machine_gaps  # (the clock loop's module)

    wall = iter([0.0, 0.0, 0.0001, 0.0006, 0.0007, 0.0027, 0.0028, 0.0032, 1.0])
    cpu = iter([0.0, 0.0, 0.0001, 0.0006, 0.0007, 0.0007, 0.0008, 0.0012, 0.0012])
    monkeypatch.setattr(machine_gaps.time, "perf_counter", lambda: next(wall))
    monkeypatch.setattr(machine_gaps.time, "thread_time", lambda: next(cpu))
    gaps, worst = deadlines.clock_gaps(seconds=0.5)
    # (the last turn: a 0.9968 s gap off the CPU ends the loop)
    assert [round(g[1] * 1e4) for g in gaps] == [5, 20, 4, 9968]
    assert worst == pytest.approx(1.0 - 0.0032)

    wall = iter([0.0, 0.0, 0.0001, 0.0006, 0.0007, 0.0027, 0.0028, 0.0032, 1.0])
    cpu = iter([0.0, 0.0, 0.0001, 0.0006, 0.0007, 0.0007, 0.0008, 0.0012, 0.0012])
    m = deadlines.machine_stalls(seconds=0.5, dt=1e-3)
    # charged: the 0.5 ms and the 0.4 ms gaps; stalls: the 2 ms gap and the last one
    assert (m["gaps"], m["gaps_charged"], m["stalls"]) == (4, 2, 2)
    lines: list[str] = []
    deadlines.with_deadline_check({"rows": [], "machine_stalls": [m]}, lines.append)
    assert "4 gaps over 0.2 ms, 2 of them charged as CPU time" in lines[-1]

    # the thread's context switches (voluntary, involuntary so far), read at the start and
    # after each gap over a quarter of the threshold: an involuntary one in the 0.1 ms gap
    # before the 2 ms one is that short gap's; the 2 ms gap's own makes it preempted
    switches = iter([(0, 0), (0, 0), (0, 0), (0, 1), (0, 2), (0, 2), (0, 2), (0, 2)])
    monkeypatch.setattr(machine_gaps, "THREAD_USAGE", 1)
    monkeypatch.setattr(machine_gaps, "thread_switches", lambda: next(switches))
    wall = iter([0.0, 0.0, 0.0001, 0.0006, 0.0007, 0.0027, 0.0028, 0.0032, 1.0])
    cpu = iter([0.0, 0.0, 0.0001, 0.0006, 0.0007, 0.0007, 0.0008, 0.0012, 0.0012])
    gaps, _ = deadlines.clock_gaps(seconds=0.5)
    assert [g[3:] for g in gaps] == [(0, 0), (0, 1), (0, 0), (0, 0)]
    assert [deadlines.preempted(g) for g in gaps] == [False, True, False, False]
    switches = iter([(0, 0), (0, 0), (0, 0), (0, 1), (0, 2), (0, 2), (0, 2), (0, 2)])
    wall = iter([0.0, 0.0, 0.0001, 0.0006, 0.0007, 0.0027, 0.0028, 0.0032, 1.0])
    cpu = iter([0.0, 0.0, 0.0001, 0.0006, 0.0007, 0.0007, 0.0008, 0.0012, 0.0012])
    m = deadlines.machine_stalls(seconds=0.5, dt=1e-3)
    assert m["gaps_preempted"] == 1
    lines.clear()
    deadlines.with_deadline_check({"rows": [], "machine_stalls": [m]}, lines.append)
    assert "4 gaps over 0.2 ms, 2 of them charged as CPU time, 1 preempted)" in lines[-1]


def test_an_online_rows_period_holds_the_loops_learning(monkeypatch):
    """A bench row of an online-learning run counts the loop's own learning time (observe,
    the hand-over of a retrained model: /learning/loop_time_s) in each step's period."""
    from types import SimpleNamespace

    from flexjoint.experiments import bench, simulate

    solve = np.array([0.0, 0.4, 0.5, 0.3]) * 1e-3  # [s] step 0 is not a row's
    learn = np.array([0.0, 0.1, 0.7, 0.05]) * 1e-3  # step 2: 0.5 + 0.7 ms > Ts
    res = SimpleNamespace(
        solver=SimpleNamespace(solve_time=solve, extra={}),
        metrics={"real_time_factor": 5.0, "n_solver_fail": 0, "settling_time": 0.5},
        extra={},
        learning={"loop_time_s": learn},
    )
    monkeypatch.setattr(simulate, "run", lambda cfg: res)
    cfg = SimpleNamespace(name="x", sim=SimpleNamespace(dt=1e-3))
    sink: list = []
    row = bench.fast_row(cfg, "online", lambda s: None, None, sink)  # type: ignore[arg-type]
    assert row["deadline_misses"] == 1
    (work,) = sink  # the per-step work the misses count, from step 1 [ms]
    np.testing.assert_allclose(work, [0.5, 1.2, 0.35])
    assert row["learning_max_ms"] == pytest.approx(0.7)
    # the period's margin: its worst and 99th percentile of the same work (numpy's linear
    # interpolation: 0.5 + 0.98 (1.2 - 0.5))
    assert row["period_max_ms"] == pytest.approx(1.2)
    assert row["period_p99_ms"] == pytest.approx(0.5 + 0.98 * 0.7)
    res.learning = {}  # without learning: the solve alone, no miss
    assert bench.fast_row(cfg, "plain", echo=lambda s: None)["deadline_misses"] == 0


# (recommended rows, test_bench_targets_are_judged_on_their_recommended_rows)
ZO100_REPORT = "zero-order GP 100, report, background interleaved, compiled + lapack"
ARM_3R = "3R arm, background interleaved, compiled condensing"


def test_bench_targets_are_judged_on_their_recommended_rows():
    """The bench's targets (issues 13 and 12): each judged on its recommended row, named in
    advance (limits and no step over Ts; latency and period apart), with the best of the
    target's other rows beside it when one did better; a target whose recommended row did
    not run is left out; each recommended row is one of its own target's rows."""
    from flexjoint.experiments.targets import TARGETS, print_targets, targets_check

    for name, takes, _, rec in TARGETS:
        assert takes(rec), name

    def row(label, p50, p99, mx, over):
        return {"label": label, "p50_ms": p50, "p99_ms": p99, "max_ms": mx,
                "deadline_misses": over}  # fmt: skip

    summary = {
        "rows": [
            row("report design, every step prepared", 0.044, 0.07, 0.09, 0),
            # the recommended row: 2 steps over, so not met, though another row met it
            row("report design, background interleaved ", 0.047, 0.08, 0.12, 2),
            row("exact RTI, split phases", 0.058, 0.12, 0.15, 1),
            row("exact RTI, every step prepared, compiled condensing", 0.05, 0.11, 0.17, 0),
            row("zero-order GP 100, report, every step", 0.06, 0.11, 0.2, 0),
            # the recommended row: its max is not < 1 ms
            row(ZO100_REPORT, 0.06, 0.11, 1.2, 0),
            # a target's rows without its recommended row: not judged
            row("zero-order GP 100 shared, near-limit, chained", 0.05, 0.10, 0.48, 0),
            row(ARM_3R, 0.07, 0.2, 0.3, 0),  # no latency limits
            # both met: the recommended row judges, the other's lower p99 is not "better"
            row("near-limit design, every step prepared", 0.03, 0.04, 0.05, 0),
            row("near-limit design, background interleaved", 0.03, 0.06, 0.1, 0),
            {"label": "online retrain (100 points)", "median_ms": 0.3},  # (not a loop row)
        ]
    }
    got = {t["target"]: t for t in targets_check(summary)}
    assert set(got) == {
        "report design, true law",
        "exact RTI",
        "zero-order GP 100, report (issue 12; full or shared kernel)",
        "3R arm, N = 30 (90 inputs)",
        "near-limit design, true law",
    }
    assert got["near-limit design, true law"]["met"]
    assert got["near-limit design, true law"]["best"] is None
    rep = got["report design, true law"]
    assert rep["label"] == "report design, background interleaved"
    assert rep["latency_met"] and not rep["met"] and rep["deadline_misses"] == 2
    assert rep["best"]["label"] == "report design, every step prepared" and rep["best"]["met"]
    ex = got["exact RTI"]  # the recommended row is the best: nothing beside it
    assert ex["met"] and ex["best"] is None
    rp = got["zero-order GP 100, report (issue 12; full or shared kernel)"]
    assert not rp["latency_met"] and not rp["met"]  # max 1.2 ms is not < 1
    assert rp["best"]["label"] == "zero-order GP 100, report, every step"
    assert got["3R arm, N = 30 (90 inputs)"]["met"]
    lines = []
    print_targets(targets_check(summary), lines.append)
    assert lines[0].endswith("3 of 5 met")
    (r,) = [s for s in lines if s.startswith("  report design")]
    assert "background interleaved, p50 0.047" in r and "over Ts 2: latency met, period not" in r
    assert "(better in this run: report design, every step prepared" in r
    assert any("(period only)" in s and s.endswith(": met") for s in lines)


def test_bench_deadline_check_covers_the_recommended_rows():
    """The bench's deadline check (and its exit code) covers the recommended rows that ran;
    the other rows' misses are printed beside it; with none of them in the run, every row."""
    from flexjoint.experiments.deadlines import RECOMMENDED, with_deadline_check

    def row(label, over):
        return {"label": label, "p50_ms": 0.05, "p99_ms": 0.1, "max_ms": 0.2,
                "deadline_misses": over}  # fmt: skip

    rec = RECOMMENDED[0]
    lines: list[str] = []
    s = with_deadline_check(
        {"fast_deadline_misses": 3, "rows": [row(rec, 0), row("a comparison", 9)]}, lines.append
    )
    assert s["deadline_check"] == {"passed": True, "missed": [], "rows": [rec],
                                   "scope": "recommended"}  # fmt: skip
    assert s["every_row"]["missed"] == ["fast (rti) (3 steps)", "a comparison (9 steps)"]
    assert any(
        x.startswith("deadline check (the targets' 1 recommended row) passed") for x in lines
    )
    assert any(x.startswith("all 3 rows, the recommended ones included") for x in lines)
    s = with_deadline_check({"rows": [row(rec, 1)]}, lines.append)
    assert s["deadline_check"]["missed"] == [f"{rec} (1 steps)"]
    assert not s["deadline_check"]["passed"]
    lines.clear()
    s = with_deadline_check({"rows": [row("a comparison", 4)]}, lines.append)
    assert s["deadline_check"]["scope"] == "every row" and not s["deadline_check"]["passed"]
    assert lines[0].startswith("deadline check (no recommended row in this run: every row) FAILED")


def test_bench_targets_over_runs_count_the_runs_that_held(monkeypatch):
    """``flexjoint bench --repeat K``: per target, how many of the K runs met it and its
    recommended row's steps over Ts in each; the exit code fails if any run missed a
    deadline."""
    import json

    from typer.testing import CliRunner

    from flexjoint.cli import app
    from flexjoint.experiments import bench
    from flexjoint.experiments.target_runs import print_targets_over_runs, targets_over_runs
    from flexjoint.experiments.targets import targets_check

    def run_summary(over, steps=()):
        rows = [{"label": "exact RTI, every step prepared, compiled condensing", "p50_ms": 0.05,
                 "p99_ms": 0.1, "max_ms": 0.2, "deadline_misses": over,
                 "over_steps": list(steps)}]  # fmt: skip
        s = {"rows": rows}
        s["targets"] = targets_check(s)
        s["deadline_check"] = {"passed": over == 0, "missed": []}
        return s

    agg = targets_over_runs([run_summary(0), run_summary(3, [5, 9, 40]), run_summary(0)])
    (t,) = agg
    assert t["target"] == "exact RTI" and t["runs"] == 3 and t["met_runs"] == 2
    assert t["label"] == "exact RTI, every step prepared, compiled condensing"
    assert t["latency_met_runs"] == 3 and t["misses"] == [0, 3, 0]
    assert t["repeated"] == []  # (one run missed: no step over in two)
    lines = []
    print_targets_over_runs(agg, lines.append)
    assert lines[0] == "targets over 3 runs: 0 of 1 met in every run"
    assert "met in 2 of 3 runs" in lines[1] and "0 / 3 / 0" in lines[1]
    assert lines[1].endswith("the same step over in 2+ runs: none")
    assert lines[2].startswith("the same step over Ts in 2+ runs: in none of the 1 targets")
    # work that does not fit misses at the same steps in each run, the machine's gaps not
    again = [run_summary(2, [9, 40]), run_summary(1, [40]), run_summary(2, [9, 40]),
             run_summary(1, [7])]  # fmt: skip
    (t,) = targets_over_runs(again)
    assert t["repeated"] == [[40, 3], [9, 2]]
    lines.clear()
    print_targets_over_runs(targets_over_runs(again), lines.append)
    assert lines[1].endswith("the same step over in 2+ runs: k = 40 (3 runs), k = 9 (2 runs)")
    # each run's per-step work (step 1 on): the row's worst period with the machine's
    # transient gaps left out is the largest of each step's least work over the runs
    rec = "exact RTI, every step prepared, compiled condensing"
    work = {
        rec: [np.array([0.2, 1.5, 0.3]), np.array([0.2, 0.4, 1.2]), np.array([0.3, 0.5, 0.35, 9.0])]
    }
    (t,) = targets_over_runs(again[:3], work)
    assert t["best_of_runs"] == {"ms": pytest.approx(0.4), "step": 2, "runs": 3, "steps": 3}
    assert targets_over_runs(again[:1], {rec: work[rec][:1]})[0]["best_of_runs"] is None
    lines.clear()
    print_targets_over_runs([t], lines.append)
    assert lines[1].endswith("; worst period at best of the runs 0.400 ms (k = 2)")
    # a run without the row (its rows skipped): the figure says of how many runs it is
    (t4,) = targets_over_runs([*again[:3], {"targets": []}], work)
    lines.clear()
    print_targets_over_runs([t4], lines.append)
    assert lines[1].endswith("; worst period at best of the runs 0.400 ms (k = 2; of 3 runs)")
    assert lines[2].startswith("the same step over Ts in 2+ runs: in 1 of the 1 targets that "
                               "missed: exact RTI (")  # fmt: skip

    old = run_summary(2)  # a summary from before the steps were recorded: n/a, not "none"
    del old["rows"][0]["over_steps"]
    old["targets"] = targets_check(old)
    (t,) = targets_over_runs([old, old])
    assert t["repeated"] is None
    lines.clear()
    print_targets_over_runs([t], lines.append)
    assert lines[1].endswith("the same step over in 2+ runs: n/a (no steps recorded)")
    assert len(lines) == 2  # (no summary line: nothing recorded to judge)
    gap = targets_over_runs([run_summary(0), {"targets": []}, run_summary(1)])
    assert gap[0]["runs"] == 3 and gap[0]["met_runs"] == 1 and gap[0]["misses"] == [0, None, 1]
    lines.clear()
    print_targets_over_runs(gap, lines.append)
    assert lines[0].startswith("targets over 3 runs") and "0 / no row / 1" in lines[1]

    calls = iter([0, 2])
    monkeypatch.setattr(bench, "bench_command", lambda *a, **k: run_summary(next(calls)))
    res = CliRunner().invoke(app, ["bench", "--repeat", "2"])
    assert res.exit_code == 1, res.output  # the second run missed a deadline
    assert "== bench run 2 of 2" in res.output and "met in 1 of 2 runs" in res.output
    out = json.loads(res.output.strip().splitlines()[-1])
    assert len(out["runs"]) == 2 and out["targets_over_runs"][0]["misses"] == [0, 2]
    bad = CliRunner().invoke(app, ["bench", "--repeat", "0"])
    assert bad.exit_code == 2


def test_bench_hands_each_recommended_rows_work_across_the_runs(configs_dir, monkeypatch, tmp_path):
    """``bench_command(step_work=...)`` gets one per-step work array per run for each
    recommended row that ran, and none for the others; ``flexjoint bench --repeat K``
    passes the same dict to each of its K runs, and its summary has the worst period at
    best of the runs."""
    import json

    from typer.testing import CliRunner

    from flexjoint.cli import app
    from flexjoint.experiments import bench, bench_gp  # (bench_gp: the rows with a GP)
    from flexjoint.experiments.targets import RECOMMENDED

    def row(c, label, echo=None, dur=None, work_out=None):
        if work_out is not None:
            work_out.append(np.full(3, 0.25))
        return {"label": label}

    monkeypatch.setattr(bench, "fast_row", row)
    monkeypatch.setattr(bench, "run_bench", lambda *a, **k: {"rows": []})
    monkeypatch.setattr(bench_gp, "refit_row", lambda m, echo: {"label": "online retrain"})
    monkeypatch.setattr(bench_gp, "shared_model_for_bench", lambda *a, **k: tmp_path / "s.h5")
    monkeypatch.setattr(bench_gp, "gp_model_for_bench", lambda *a, **k: tmp_path / "m.h5")
    monkeypatch.setattr(bench, "machine_stalls", lambda **k: {})
    monkeypatch.setattr(bench, "with_deadline_check", lambda s, echo: s)
    monkeypatch.setattr("flexjoint.experiments.simulate.run", lambda c: None)
    got: dict[str, list] = {}
    for _ in range(2):
        bench.bench_command(_cfg(configs_dir), echo=lambda s: None, step_work=got)
    assert set(got) == set(RECOMMENDED)  # every recommended row, no other
    assert all(len(v) == 2 for v in got.values())  # one array a run

    seen: list = []

    def fake(*a, **k):
        seen.append(k["step_work"])
        rec = "exact RTI, every step prepared, compiled condensing"
        k["step_work"].setdefault(rec, []).append(np.array([0.2, 0.3 + 0.1 * len(seen)]))
        rows = [{"label": rec, "p50_ms": 0.05, "p99_ms": 0.1, "max_ms": 0.2,
                 "deadline_misses": 0, "over_steps": []}]  # fmt: skip
        from flexjoint.experiments.targets import targets_check

        s = {"rows": rows}
        s["targets"] = targets_check(s)
        s["deadline_check"] = {"passed": True, "missed": []}
        return s

    monkeypatch.setattr(bench, "bench_command", fake)
    res = CliRunner().invoke(app, ["bench", "--repeat", "2"])
    assert res.exit_code == 0, res.output
    assert seen[0] is seen[1]  # the same dict across the runs
    out = json.loads(res.output.strip().splitlines()[-1])
    (t,) = out["targets_over_runs"]
    assert t["best_of_runs"] == {"ms": pytest.approx(0.4), "step": 2, "runs": 2, "steps": 2}
    assert "worst period at best of the runs 0.400 ms (k = 2)" in res.output


def test_bench_targets_flag_reaches_the_bench_and_refuses_no_extra(monkeypatch):
    """``flexjoint bench --targets`` runs the bench with ``targets=True``; with --no-extra
    (no extra rows, so no recommended row) it is refused: one line, exit 2, nothing run."""
    from typer.testing import CliRunner

    from flexjoint.cli import app
    from flexjoint.experiments import bench

    seen: list[dict] = []

    def fake(*a, **k):
        seen.append(k)
        return {"rows": [], "deadline_check": {"passed": True, "missed": []}}

    monkeypatch.setattr(bench, "bench_command", fake)
    res = CliRunner().invoke(app, ["bench", "--targets"])
    assert res.exit_code == 0, res.output
    assert seen[-1]["targets"] is True and seen[-1]["extra"] is True
    res = CliRunner().invoke(app, ["bench"])
    assert seen[-1]["targets"] is False
    n = len(seen)
    res = CliRunner().invoke(app, ["bench", "--targets", "--no-extra"])
    assert res.exit_code == 2 and len(seen) == n  # refused before any row
    (line,) = res.output.strip().splitlines()
    assert "--targets" in line and "--no-extra" in line


def test_bench_deadline_check_reads_padded_labels():
    """A row's label as printed (padded) still counts as its recommended row."""
    from flexjoint.experiments.deadlines import RECOMMENDED, with_deadline_check

    row = {"label": RECOMMENDED[-1] + "   ", "p50_ms": 0.05, "p99_ms": 0.1, "max_ms": 0.2,
           "deadline_misses": 2}  # fmt: skip
    s = with_deadline_check({"rows": [row]}, lambda line: None)
    assert s["deadline_check"]["scope"] == "recommended"
    assert s["deadline_check"]["missed"] == [f"{RECOMMENDED[-1]} (2 steps)"]
    assert s["every_row"]["missed"] == s["deadline_check"]["missed"]


def test_bench_out_writes_the_summary_atomically(monkeypatch, tmp_path):
    """``flexjoint bench --out FILE``: the JSON summary printed last, also in FILE (whole);
    an output path that cannot take a file is refused before any row runs (exit 2)."""
    import json

    from typer.testing import CliRunner

    from flexjoint.cli import app
    from flexjoint.experiments import bench

    calls: list[int] = []

    def fake(*a, **k):
        calls.append(1)
        return {"rows": [], "deadline_check": {"passed": True, "missed": []},
                "provenance": {"git_revision": "abc"}}  # fmt: skip

    monkeypatch.setattr(bench, "bench_command", fake)
    out = tmp_path / "sub" / "bench.json"
    res = CliRunner().invoke(app, ["bench", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert json.loads(out.read_text()) == fake()
    assert not [p for p in out.parent.iterdir() if p.name != "bench.json"]  # no temporaries
    res = CliRunner().invoke(app, ["bench", "--out", str(tmp_path), "--repeat", "2"])
    assert res.exit_code == 2 and len(calls) == 2  # (the first run's call, and fake() above)
    assert "is a directory" in res.output


def test_the_machine_probe_script_prints_its_counts():
    """scripts/machine_probe.py: a short loop prints the counts, the bins and the rates,
    then the machine's speed (its samples and a character per 0.1 s); bad arguments are
    refused (exit 2)."""
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "scripts" / "machine_probe.py"
    out = subprocess.run(
        [sys.executable, str(script), "--seconds", "0.2", "--speed-seconds", "0.3"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("0.2 s of a clock loop: ") and "charged as CPU time" in out.stdout
    assert "0.2-0.3 ms: " in out.stdout and "times a second" in out.stdout
    speed = out.stdout.splitlines()[-2:]
    assert speed[0].startswith("0.3 s of the machine's speed (") and "fastest" in speed[0]
    assert set(speed[1].strip()) <= {"f", "s"} and 3 <= len(speed[1].strip()) <= 4
    bad = subprocess.run(
        [sys.executable, str(script), "--seconds", "0"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "must be positive" in bad.stderr
