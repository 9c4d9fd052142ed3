"""Real time, the parts that are not timings: standby arming and the collector off in the loop
(speed itself is measured by `flexjoint bench`, never asserted in a test)."""

import gc

import numpy as np
import pytest


def _controller(configs_dir):
    from flexjoint.config import load
    from flexjoint.control import build_controller
    from flexjoint.model import build_robot

    cfg = load(configs_dir / "experiments/case1_nominal_near_limit.yaml", ["sim.duration=0.3"])
    robot = build_robot(cfg.robot)
    return (
        cfg,
        robot,
        build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, np.asarray(cfg.case.q_goal)),
    )


def test_standby_is_the_first_step_done_early(configs_dir):
    """After standby(x0), step(x0) applies the armed plan without solving again, and the
    closed loop is bit for bit the one without standby."""
    from flexjoint.experiments.simulate import plant_step

    runs = []
    for use_standby in (False, True):
        cfg, robot, ctrl = _controller(configs_dir)
        step, x = plant_step(robot, cfg), robot.rest_state(cfg.case.q_start)
        ctrl.reset(x)
        if use_standby:
            ctrl.standby(x)
            calls = []
            solve = ctrl.solve
            ctrl.solve = lambda x_, calls=calls, solve=solve: calls.append(1) or solve(x_)
        X = [x]
        for _ in range(40):
            x = step(x, ctrl.step(x).tau)
            X.append(x)
        if use_standby:
            assert len(calls) == 39  # the first step was solved in standby
        runs.append(np.array(X))
    assert np.array_equal(runs[0], runs[1])


def test_standby_for_another_state_is_not_used(configs_dir):
    cfg, robot, ctrl = _controller(configs_dir)
    x0 = robot.rest_state(cfg.case.q_start)
    ctrl.reset(x0)
    ctrl.standby(x0)
    calls = []
    solve = ctrl.solve
    ctrl.solve = lambda x_: calls.append(1) or solve(x_)
    ctrl.step(x0 + 1e-6)  # the robot moved meanwhile: solve for what is measured now
    assert calls == [1]


def test_the_loop_restores_the_collector(tiny_experiment):
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    assert gc.isenabled()
    res = run(load(tiny_experiment(duration=0.04)))
    assert gc.isenabled() and res.metrics["standby_time"] > 0


def _no_thread_usage() -> bool:
    from flexjoint.experiments.step_log import THREAD_USAGE

    return THREAD_USAGE is None


@pytest.mark.skipif(_no_thread_usage(), reason="per-thread usage: Linux only")
def test_the_loop_records_a_wait_in_a_step_as_a_voluntary_switch(
    tiny_experiment, monkeypatch, tmp_path
):
    """/solver/context_switches (steps, 2): the control thread's (voluntary, involuntary)
    context switches in each step's window; a step that blocks (here a 3 ms sleep, as a
    wait for the GIL or a lock would) has a voluntary one, and the bench names that step's
    miss 'waited'."""
    import time as _time

    from flexjoint.config import load
    from flexjoint.control.base import Controller
    from flexjoint.experiments.deadlines import miss_counts
    from flexjoint.experiments.simulate import run

    step = Controller.step

    def blocking(self, x, k=None):
        if k == 5:
            _time.sleep(3e-3)
        return step(self, x, k)

    monkeypatch.setattr(Controller, "step", blocking)
    res = run(load(tiny_experiment(duration=0.04)))
    sw = res.solver.extra["context_switches"]
    assert sw.shape == (40, 2) and sw.dtype.kind == "i"
    assert sw[5, 0] >= 1  # the sleep gave the CPU up
    work = np.asarray(res.solver.extra["work_time"])[1:] * 1e3  # [ms] from step 1
    m = miss_counts(work, 1.0, res)
    assert 5 in m["over_steps"] and 5 in m["waited_steps"] and 5 not in m["preempted_steps"]
    from flexjoint.experiments.results import read_run, write_run  # the record in the file

    back = read_run(write_run(tmp_path / "run.h5", res)).solver.extra["context_switches"]
    assert back.shape == (40, 2) and back.dtype == sw.dtype and np.array_equal(back, sw)


# split phases: with the Euler plant equal to the Euler predictor the predicted state is the
# measured one (to rounding), so the first-order correction is zero and the loop is the plain
# one (measured 3e-16 rad); with the RK4 10 ms predictor the correction is first order in the
# deviation (measured 6.6e-7 rad over case 1, settling unchanged)
SPLIT_SAME_TOL = 1e-12  # [rad]
SPLIT_NEAR_LIMIT_TOL = 1e-5  # [rad]


def test_split_phases_keep_the_closed_loop(configs_dir):
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    sets = ["mpc.hessian_refresh=1", "sim.duration=0.3"]
    a = run(load(base, sets))
    b = run(load(base, [*sets, "mpc.split_phases=true"]))
    assert np.abs(a.trajectory.q - b.trajectory.q).max() < SPLIT_SAME_TOL
    prep = b.solver.extra["preparation_time"]
    assert np.count_nonzero(prep > 0) >= prep.size - 2  # every refresh step was prepared
    near = configs_dir / "experiments" / "case1_nominal_near_limit.yaml"
    c = run(load(near, ["sim.duration=0.7"]))
    d = run(load(near, ["sim.duration=0.7", "mpc.split_phases=true"]))
    assert np.abs(c.trajectory.q - d.trajectory.q).max() < SPLIT_NEAR_LIMIT_TOL
    assert d.metrics["settling_time"] == c.metrics["settling_time"]
    assert d.metrics["n_solver_fail"] == 0


# every step prepared: the gradient steps at the predicted state too, corrected with the last
# refresh's sensitivities; with the Euler plant equal to the Euler predictor and a Hessian every
# step (no refresh is spread) the loop is the plain one (measured 0 rad); with refreshes every
# 10 steps each refresh's rollout runs one period early, from a state predicted two periods
# ahead with the planned torque (measured 9.7e-6 rad over 0.6 s of case 1; 4.7e-7 rad for the
# near-limit design, settling unchanged)
EVERY_SAME_TOL = 1e-12  # [rad]
EVERY_SPREAD_TOL = 1e-4  # [rad] 10x the measured deviation
EVERY_NEAR_LIMIT_TOL = 1e-5  # [rad]


def test_every_step_prepared_keeps_the_closed_loop(configs_dir):
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    every = ["mpc.split_phases=true", "mpc.prepare_every_step=true"]
    base = configs_dir / "experiments" / "case1_nominal.yaml"
    sets = ["mpc.hessian_refresh=1", "sim.duration=0.2"]
    a = run(load(base, sets))
    b = run(load(base, [*sets, *every]))
    assert np.abs(a.trajectory.q - b.trajectory.q).max() < EVERY_SAME_TOL
    sets = ["sim.duration=0.6"]
    c = run(load(base, sets))
    d = run(load(base, [*sets, *every]))
    assert 0 < np.abs(c.trajectory.q - d.trajectory.q).max() < EVERY_SPREAD_TOL
    prep = d.solver.extra["preparation_time"]
    assert np.count_nonzero(prep > 0) >= prep.size - 2  # every step was prepared
    near = configs_dir / "experiments" / "case1_nominal_near_limit.yaml"
    e = run(load(near, ["sim.duration=0.7"]))
    f = run(load(near, ["sim.duration=0.7", *every]))
    assert np.abs(e.trajectory.q - f.trajectory.q).max() < EVERY_NEAR_LIMIT_TOL
    assert f.metrics["settling_time"] == e.metrics["settling_time"]
    assert f.metrics["n_solver_fail"] == 0


def test_every_step_prepared_across_retrains(configs_dir, monkeypatch, model_and_data):
    """A retrained GP takes effect at the next step boundary without an unprepared step: the
    step prepared with the old model is applied, the one after it is a prepared refresh."""
    from flexjoint.config import load
    from flexjoint.control.rti import RTIController
    from flexjoint.experiments.simulate import run

    fed = []  # every step after the first (armed in standby) is a prepared one
    feedback = RTIController._feedback
    monkeypatch.setattr(
        RTIController, "_feedback", lambda self, x: fed.append(1) or feedback(self, x)
    )

    sets = [
        f"scenario={configs_dir / 'scenarios' / 'online_gp.yaml'}",
        f"scenario.predictor.model={model_and_data[0]}",  # the session's GP (no study files)
        "scenario.online.max_points=112",  # 12 points + 10 x 10
        "sim.duration=0.3",
        "mpc.split_phases=true",
        "mpc.prepare_every_step=true",
    ]
    res = run(load(configs_dir / "experiments" / "case1_nominal.yaml", sets))
    assert res.learning["t_retrain"].size >= 3  # retrains at 0.05, 0.13, 0.21 s
    assert len(fed) == res.trajectory.tau.shape[0] - 1
    assert res.metrics["n_solver_fail"] == 0


# the prepared gradient step moved to the measured state: its g and the rows' bounds against
# the same step computed at the measurement, the plant's integrator other than the predictor's
# (the prediction is off): measured errors uncorrected / corrected, report design g 2.9e-4 /
# 1.3e-5, bounds 3.5e-5 / 7.4e-8; near-limit g 0.11 / 3.0e-3, bounds 5.8e-5 / 2.1e-7. The
# correction must take off at least this factor (g: 22x and 36x measured)
FIRST_ORDER_GAIN = 10.0


@pytest.mark.parametrize(
    ("design", "plant"), [("case1_nominal", "rk4"), ("case1_nominal_near_limit", "euler")]
)
def test_prepared_gradient_step_is_corrected_to_first_order(
    configs_dir, monkeypatch, design, plant
):
    """Report design: soft terminal box and link rows; near-limit: link rows alone. The
    plant's integrator differs from the predictor's, so the prediction is off."""
    from flexjoint.config import load
    from flexjoint.control.rti import RTIController
    from flexjoint.experiments.simulate import run

    errs = []  # (uncorrected g, uncorrected bounds, corrected g, corrected bounds)
    feedback = RTIController._feedback

    def spy(self, x):
        x_hat, Ubar, _, refresh = self._prepared
        qp, nU = self.qp, self.qp.nU
        if not refresh and np.abs(x - x_hat).max() > 0:
            prep = (qp._gp.copy(), qp._lbap.copy(), qp._ubap.copy())
            qp.feedback_prepared(x - x_hat)
            corr = (qp.g[:nU].copy(), qp.lba.copy(), qp.uba.copy())
            kept = [a.copy() for a in (qp.g, qp.lbx, qp.ubx, qp.lba, qp.uba)]
            self.gradient(x, Ubar)  # the same step at the measurement
            exact = (qp.g[:nU].copy(), qp.lba.copy(), qp.uba.copy())
            for buf, a in zip((qp.g, qp.lbx, qp.ubx, qp.lba, qp.uba), kept):
                buf[:] = a

            def err(a, b):
                lo, hi = np.isfinite(b[1]), np.isfinite(b[2])
                bounds = max(np.abs(a[1][lo] - b[1][lo]).max(), np.abs(a[2][hi] - b[2][hi]).max())
                return np.abs(a[0] - b[0]).max(), bounds

            errs.append(err(prep, exact) + err(corr, exact))
        return feedback(self, x)

    monkeypatch.setattr(RTIController, "_feedback", spy)
    sets = [
        "sim.duration=0.35",
        f"sim.plant_integrator={plant}",
        "mpc.link_limits.upper=[0.80, 3.1416]",  # rows on q_1 (and the report's soft box)
        "mpc.split_phases=true",
        "mpc.prepare_every_step=true",
    ]
    res = run(load(configs_dir / "experiments" / f"{design}.yaml", sets))
    assert res.metrics["n_solver_fail"] == 0
    e = np.array(errs)
    assert len(e) > 100
    assert e[:, 2].max() * FIRST_ORDER_GAIN < e[:, 0].max()  # g
    assert e[:, 3].max() * FIRST_ORDER_GAIN < e[:, 1].max()  # the box and link rows' bounds


# where a preparation can meet bad numbers, and the step whose preparation it is: 249 prepares
# a gradient step and the rollout of refresh 250 (the spread), 250 the refresh itself
FAIL_POINTS = [("gradient", 245), ("early_rollout", 249), ("linearise", 250), ("factorise", 250)]
FAIL_POINTS += [("solve_at_prediction", 250)]


@pytest.mark.parametrize(("where", "k0"), FAIL_POINTS)
def test_a_failed_preparation_falls_back_to_the_measurement(
    configs_dir, monkeypatch, tmp_path, where, k0
):
    """Bad numbers in a preparation: nothing is prepared, the step is solved at the
    measurement as without split phases, bit for bit the loop in which that preparation was
    skipped (the RK4 plant beside the Euler predictor: a left-over prepared step would show);
    the failure is counted and its message stored."""
    from flexjoint.config import load
    from flexjoint.control.condense import CondensedQP
    from flexjoint.control.qp import DAQPBackend
    from flexjoint.control.rti import RTIController
    from flexjoint.experiments.results import read_run, write_run
    from flexjoint.experiments.simulate import run

    state = {"k": None, "mode": "skip", "fired": False}
    orig = {
        "prepare": RTIController.prepare,
        "gradient": RTIController.gradient,
        "rollout": RTIController.rollout,
        "linearised": CondensedQP.linearised,
        "factorise": DAQPBackend.factorise,
        "solve": DAQPBackend.solve,
    }

    def fire(point):
        if state["mode"] == point and state["k"] == k0 and not state["fired"]:
            state["fired"] = True
            raise np.linalg.LinAlgError("injected")

    def prepare(self, k):
        if state["mode"] == "skip" and k == k0:
            return 0.0  # the reference: this preparation not done at all
        state["k"] = k
        try:
            return orig["prepare"](self, k)
        finally:
            state["k"] = None

    def after(name, point, test=lambda *a, **kw: True):
        def wrapped(*a, **kw):
            out = orig[name](*a, **kw)
            if test(*a, **kw):
                fire(point)
            return out

        return wrapped

    monkeypatch.setattr(RTIController, "prepare", prepare)
    monkeypatch.setattr(RTIController, "gradient", after("gradient", "gradient"))
    monkeypatch.setattr(
        RTIController,
        "rollout",
        after("rollout", "early_rollout", lambda self, x0, U, copy=False: copy),
    )
    monkeypatch.setattr(CondensedQP, "linearised", after("linearised", "linearise"))
    monkeypatch.setattr(DAQPBackend, "factorise", after("factorise", "factorise"))
    monkeypatch.setattr(DAQPBackend, "solve", after("solve", "solve_at_prediction"))
    sets = ["sim.duration=0.3", "sim.plant_integrator=rk4", "mpc.split_phases=true"]
    cfg = load(
        configs_dir / "experiments" / "case1_nominal.yaml", [*sets, "mpc.prepare_every_step=true"]
    )
    skipped = run(cfg)
    state["mode"] = where
    res = run(cfg)
    assert state["fired"]
    assert res.metrics["n_preparation_fail"] == 1 and skipped.metrics["n_preparation_fail"] == 0
    assert res.metrics["n_solver_fail"] == 0  # its step was solved at the measurement
    np.testing.assert_array_equal(res.trajectory.tau, skipped.trajectory.tau)
    write_run(tmp_path / "r.h5", res)
    assert read_run(tmp_path / "r.h5").solver.preparation_error == "LinAlgError: injected"


def test_every_step_prepared_needs_split_phases(configs_dir):
    from flexjoint.config import ConfigError, load

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    with pytest.raises(ConfigError, match="needs split_phases"):
        load(base, ["mpc.prepare_every_step=true"])


EVERY = ["mpc.split_phases=true", "mpc.prepare_every_step=true"]
THREAD = "mpc.refresh_thread=true"


@pytest.mark.parametrize("variant", ["report_rk4", "zero_order", "online", "tracking"])
def test_refresh_thread_gives_the_same_numbers(configs_dir, model_and_data, variant):
    """The refresh's rollout (and zero-order propagation) on a second thread computes what
    the spread computes on the control thread, from the same copied inputs: the closed loop,
    the back-offs and every solver record are equal bit for bit, across retrains (jobs
    discarded by a new model) and a moving reference (its references copied at launch)."""
    from conftest import assert_same_loop, loop_variant_sets

    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    sets = loop_variant_sets(variant, configs_dir, model_and_data[0])
    a = run(load(base, [*sets, *EVERY]))
    b = run(load(base, [*sets, *EVERY, THREAD]))
    assert_same_loop(a, b)
    if "backoff" in a.solver.extra:
        assert np.count_nonzero(b.solver.extra["backoff_time"]) > 0
    bg = b.solver.extra["background_time"]  # one job per refresh after the first ones
    refreshes = a.trajectory.tau.shape[0] // 10  # (a retrain's refresh comes unannounced)
    low = refreshes // 2 if variant == "online" else refreshes - 3
    assert low <= np.count_nonzero(bg > 0) <= refreshes
    assert b.metrics["n_preparation_fail"] == 0 and b.metrics["n_solver_fail"] == 0
    if variant == "online":
        assert b.learning["t_retrain"].size >= 3


def test_a_failed_background_rollout_is_a_failed_preparation(configs_dir, monkeypatch):
    """Bad numbers in the worker's job surface in the preparation that launched it (it takes
    the rollout up after its own gradient step): nothing prepared, that step solved at the
    measurement, bit for bit the loop in which that preparation was skipped; counted and
    its message kept."""
    from flexjoint.config import load
    from flexjoint.control import refresh_thread
    from flexjoint.control.rti import RTIController
    from flexjoint.experiments.simulate import run

    k0 = 30  # a refresh step (every 10 from the first): its rollout launched preparing 29
    job, prepare = refresh_thread._rollout_job, RTIController.prepare
    state = {"skip": True}

    def failing_job(lin, x0, U, p, k):
        if k == k0:
            raise np.linalg.LinAlgError("injected")
        return job(lin, x0, U, p, k)

    def skipping(self, k):
        return 0.0 if state["skip"] and k == k0 - 1 else prepare(self, k)

    monkeypatch.setattr(refresh_thread, "_rollout_job", failing_job)
    monkeypatch.setattr(RTIController, "prepare", skipping)
    cfg = load(
        configs_dir / "experiments" / "case1_nominal.yaml",
        ["sim.duration=0.1", "sim.plant_integrator=rk4", *EVERY, THREAD],
    )
    skipped = run(cfg)
    assert skipped.metrics["n_preparation_fail"] == 0
    state["skip"] = False
    res = run(cfg)
    assert res.metrics["n_preparation_fail"] == 1 and res.metrics["n_solver_fail"] == 0
    assert res.solver.preparation_error == "LinAlgError: injected"
    np.testing.assert_array_equal(res.trajectory.tau, skipped.trajectory.tau)


@pytest.mark.parametrize(
    ("sets", "match"),
    [
        (["mpc.split_phases=true", THREAD], "needs prepare_every_step"),
        ([*EVERY, "mpc.hessian_refresh=2", THREAD], "hessian_refresh >= 3"),
    ],
)
def test_refresh_thread_needs_the_spread(configs_dir, sets, match):
    from flexjoint.config import ConfigError, load

    with pytest.raises(ConfigError, match=match):
        load(configs_dir / "experiments" / "case1_nominal.yaml", sets)


def test_a_paced_loop_keeps_the_clock_and_the_numbers(configs_dir):
    """``sim.realtime``: each step starts at its sample instant (the loop takes at least the
    simulated time) and nothing else changes."""
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    a = run(load(base, ["sim.duration=0.1"]))
    b = run(load(base, ["sim.duration=0.1", "sim.realtime=true"]))
    np.testing.assert_array_equal(a.trajectory.q, b.trajectory.q)
    assert b.metrics["wall_time"] >= 99e-3  # step 99 of 100 starts at 99 ms of the clock


def test_a_spinning_paced_loop_keeps_the_clock_and_the_numbers(configs_dir, monkeypatch):
    """``sim.realtime_wait: spin``: the paced loop busy-waits for each sample instant, with
    a background refresh on a worker thread beside it (each turn of the spin lets the worker
    take the GIL): the same closed loop bit for bit as unpaced, the clock kept; without
    ``sim.realtime`` the field is refused with one line."""
    from flexjoint.config import ConfigError, load
    from flexjoint.experiments import loop
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    bg = ["sim.duration=0.1", *EVERY, "mpc.background_refresh=3"]
    a = run(load(base, bg))
    waits = []
    wait = loop._wait_until
    monkeypatch.setattr(
        loop, "_wait_until", lambda t, how="sleep": waits.append(how) or wait(t, how)
    )
    b = run(load(base, [*bg, "sim.realtime=true", "sim.realtime_wait=spin"]))
    assert waits == ["spin"] * 100  # every step waited, by the spin
    np.testing.assert_array_equal(a.trajectory.q, b.trajectory.q)
    assert b.metrics["wall_time"] >= 99e-3
    assert "realtime_wait" not in load(base).text  # unset: not in the resolved config (digest)
    assert "realtime_wait: spin" in b.provenance["config"]  # (in the result file)
    with pytest.raises(ConfigError, match="sim.realtime_wait: needs a paced loop"):
        load(base, ["sim.realtime_wait=spin"])


SWITCH = 0.2  # [s] the switch interval while a wait's GIL is judged (_largest_gap_beside)


def _largest_gap_beside(wait) -> float:
    """The largest gap [s] between the turns of a Python thread that only reads the clock,
    while the main thread runs ``wait()``, with the switch interval SWITCH: a wait that holds
    the GIL keeps that thread out for a whole interval, one that releases it does not (its
    gaps are then the machine's time slices: 5-10 ms measured on a loaded 2-core machine)."""
    import sys
    import threading
    import time

    gaps, stop = [0.0], threading.Event()

    def turns() -> None:
        last = time.perf_counter()
        while not stop.is_set():
            now = time.perf_counter()
            gaps[0] = max(gaps[0], now - last)
            last = now

    old = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH)
    th = threading.Thread(target=turns)
    try:
        th.start()
        time.sleep(0.01)  # (the thread running)
        wait()
    finally:
        stop.set()
        th.join()
        sys.setswitchinterval(old)
    return gaps[0]


def test_the_c_spin_frees_the_gil_and_keeps_the_numbers(configs_dir, tmp_path):
    """``sim.realtime_wait: spin_c``: the busy wait in C (the package's kernel) releases the
    GIL all through, so that a worker thread runs while the loop waits (a Python spin that
    holds it, the contrast, keeps the thread out for a whole switch interval); a paced loop
    with it is the unpaced one bit for bit, the clock kept, the wait that ran in its
    provenance, through a result file and back."""
    import time

    from flexjoint.config import load
    from flexjoint.experiments import pacing
    from flexjoint.experiments.results import read_run, write_run
    from flexjoint.experiments.simulate import run

    fn, why = pacing.c_spin()
    if fn is None:
        pytest.skip(f"no C kernel here: {why}")

    def held() -> None:  # a spin holding the GIL (the contrast)
        t = time.perf_counter() + 0.5
        while time.perf_counter() < t:
            pass

    # 0.5 s of waiting beside a 0.2 s switch interval: held, the thread is kept out ~0.2 s at
    # a time; released, its gaps are the machine's (5-10 ms on a loaded 2-core machine)
    assert _largest_gap_beside(held) > 0.75 * SWITCH
    free = _largest_gap_beside(lambda: pacing.wait_until(time.perf_counter() + 0.5, "spin_c"))
    assert free < 0.4 * SWITCH
    t = time.perf_counter() + 0.01
    pacing.wait_until(t, "spin_c")
    assert time.perf_counter() >= t  # (returns at the instant, not before)

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    bg = ["sim.duration=0.1", *EVERY, "mpc.background_refresh=3"]
    a = run(load(base, bg))
    b = run(load(base, [*bg, "sim.realtime=true", "sim.realtime_wait=spin_c"]))
    np.testing.assert_array_equal(a.trajectory.q, b.trajectory.q)
    assert b.metrics["wall_time"] >= 99e-3
    assert "realtime_wait" not in a.provenance  # (only where spin_c was asked for)
    write_run(tmp_path / "b.h5", b)
    back = read_run(tmp_path / "b.h5")
    assert back.provenance["realtime_wait"] == "spin_c"
    assert "realtime_wait_note" not in back.provenance


def test_the_c_spin_without_a_kernel_spins_as_spin_and_says_so(configs_dir, tmp_path, monkeypatch):
    """Where the C kernel cannot be built (no compiler), ``spin_c`` waits as ``spin``: the run
    goes on, the same numbers, and its provenance (through a result file) says which wait ran
    and why; a bench row says it on its line."""
    from flexjoint.config import load
    from flexjoint.experiments import pacing
    from flexjoint.experiments.bench_rows import fast_row
    from flexjoint.experiments.results import read_run, write_run
    from flexjoint.experiments.simulate import run

    monkeypatch.setattr(pacing, "_c_spin", {"fn": None, "why": "no compiler"})
    assert pacing.resolved_wait("spin_c") == ("spin", "spin_c unavailable (no compiler)")
    assert pacing.resolved_wait("spin") == ("spin", "") and pacing.resolved_wait(None) == (None, "")
    base = configs_dir / "experiments" / "case1_nominal.yaml"
    sets = ["sim.duration=0.04", "sim.realtime=true"]
    c = run(load(base, [*sets, "sim.realtime_wait=spin_c"]))
    np.testing.assert_array_equal(
        c.trajectory.q, run(load(base, ["sim.duration=0.04"])).trajectory.q
    )
    write_run(tmp_path / "c.h5", c)
    prov = read_run(tmp_path / "c.h5").provenance
    assert prov["realtime_wait"] == "spin"
    assert prov["realtime_wait_note"] == "spin_c unavailable (no compiler)"
    lines: list[str] = []
    row = fast_row(load(base, [*sets, "sim.realtime_wait=spin_c"]), "paced (spin_c)", lines.append)
    assert row["realtime_wait_note"] == "spin_c unavailable (no compiler)"
    assert "(the wait ran as spin: spin_c unavailable (no compiler))" in lines[-1]


def test_split_phases_need_daqp(configs_dir):
    from flexjoint.config import ConfigError, load

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    with pytest.raises(ConfigError, match="split phases need solver rti"):
        load(base, ["mpc.split_phases=true", "mpc.solver=ipopt"])


@pytest.mark.parametrize("hard_box", [False, True])
def test_fused_gradient_step_equals_the_numpy_one(model_and_data, configs_dir, hard_box):
    """The gradient step's QP data from one compiled call (functions.rti_grad_qp) are the
    numbers CondensedQP.gradient_only computes in numpy from rti_grad, bit for bit: g with
    the smoothing and the cautious cost's gradient, the bounds on dU, the terminal box's and
    the link limits' row bounds with zero-order back-offs applied."""
    from flexjoint.config import load
    from flexjoint.control import build_controller
    from flexjoint.control.condense import CondensedQP
    from flexjoint.control.functions import rti_functions
    from flexjoint.learning.models import load_law
    from flexjoint.model import build_robot

    gp_law = load_law(model_and_data[0], "gp")
    sets = [
        f"scenario={configs_dir / 'scenarios/offline_gp_small.yaml'}",
        "mpc.uncertainty={mode: zero_order, variance_cost: 10.0}",
        "mpc.link_limits.upper=[0.8, 1.0]",
        "mpc.jit=false",  # the same arithmetic on CasADi's VM, both sides
    ]
    if hard_box:
        sets.append("mpc.terminal_box.mode=hard")
    cfg = load(configs_dir / "experiments/case1_nominal_near_limit.yaml", sets)
    robot = build_robot(cfg.robot)
    ctrl = build_controller(robot, gp_law, cfg.mpc, cfg.sim.dt, np.asarray(cfg.case.q_goal))
    assert ctrl._fused
    x0 = robot.rest_state(cfg.case.q_start)
    ctrl.reset(x0)
    ctrl.step(x0)  # arms: a refresh sets the back-offs and the cautious cost's gradient
    assert ctrl.qp.backoff_q is not None and ctrl.qp.backoff_q.max() > 0
    pr, qp = ctrl.prob, ctrl.qp
    Ub = ctrl.shifted(ctrl.U)
    x = x0 + 1e-3
    cost = ctrl.gradient(x, Ub)
    fused = [a.copy() for a in (qp.g, qp._lb_all, qp._ub_all)]

    ref = CondensedQP(pr)
    ref.backoff_q, ref.backoff_theta = qp.backoff_q, qp.backoff_theta
    ref.H[:] = qp.H  # (unchanged by a gradient step)
    grad = rti_functions(pr)[1]
    args = (x, Ub.T, pr.p, pr.T_ff, pr.X_ref, pr.cost.L)
    out = [np.asarray(o).ravel(order="F") for o in grad(*args)]
    cost_ref = ref.gradient_only(out[0], out[1], float(out[2][0]), Ub, ctrl.u_prev, out[3])
    ref.g[: ref.nU] += ctrl._var_g
    assert cost == cost_ref
    for a, b in zip(fused, (ref.g, ref._lb_all, ref._ub_all)):
        np.testing.assert_array_equal(a, b)


# DAQP's own factorisation and LAPACK's round differently; the condensed QP's condition
# number (~1e10: the 1e-9 regularisation beside O(10) curvature) leaves their solutions
# ~1e-10 apart relative, the closed loop's link angles measured 1e-14 rad apart
FACTORIZATION_SAME_TOL = 1e-9  # [rad]


@pytest.mark.parametrize("design", ["case1_nominal.yaml", "case1_nominal_near_limit.yaml"])
def test_lapack_factorization_solves_the_same_qps(configs_dir, design):
    """mpc.qp_factorization lapack (DAQP given the QP with an identity Hessian) and daqp:
    the same closed loop, exact RTI (a refresh every step) and the default refresh."""
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / design
    for sets in (["mpc.hessian_refresh=1"], []):
        sets = [*sets, "sim.duration=0.3"]
        a = run(load(base, [*sets, "mpc.qp_factorization=daqp"]))
        b = run(load(base, [*sets, "mpc.qp_factorization=lapack"]))
        assert np.abs(a.trajectory.q - b.trajectory.q).max() < FACTORIZATION_SAME_TOL
        assert a.metrics["n_solver_fail"] == b.metrics["n_solver_fail"] == 0


def test_lapack_factorization_refuses_a_non_convex_qp_cleanly(configs_dir):
    """A Hessian that is not positive definite: a failed QP with the reason, no exception,
    and the next good QP solves again."""
    cfg, robot, ctrl = _controller(configs_dir)
    from flexjoint.control.qp import DAQPBackend

    x0 = robot.rest_state(cfg.case.q_start)
    ctrl.reset(x0)
    ctrl.step(x0)
    qp = ctrl.qp
    backend = DAQPBackend(qp, factorization="lapack")
    good = backend.solve(qp)
    assert good.ok
    H = qp.H.copy()
    qp.H[0, 0] = -1.0
    bad = backend.solve(qp)
    assert not bad.ok and "cholesky" in bad.message and np.isnan(bad.x).all()
    qp.H[:] = H
    again = backend.solve(qp, refresh=False)  # the workspace was dropped: refactorised
    assert again.ok
    np.testing.assert_allclose(again.x, good.x, rtol=0, atol=1e-9)


def test_factorization_default_follows_the_refresh_work():
    from flexjoint.control.rti import RTIController

    auto = RTIController.auto_factorization
    assert auto(1, 60) == "lapack"  # exact RTI: every step refreshes
    assert auto(10, 60) == "daqp"  # the default design: DAQP's own (bit for bit as before)
    assert auto(10, 200) == "lapack"  # N = 100: DAQP's O(nv^3) loops cost ms


def test_buffered_bind_reads_and_writes_in_place_and_refuses_copies():
    """A bound input is read where it lives, a bound output written there; an array that is
    not contiguous (a reshape would copy it, and the copy would be bound) is refused."""
    import casadi as ca

    from flexjoint.control.functions import Buffered

    x = ca.MX.sym("x", 2, 3)
    f = Buffered(ca.Function("f", [x], [2 * x]))
    src = np.zeros((3, 2))  # row-major (3, 2): the column-major flat layout of a (2, 3)
    out = np.zeros(6)
    f.bind({0: src}, {0: out})
    src[:] = np.arange(6.0).reshape(3, 2)
    f()
    np.testing.assert_array_equal(out, 2 * np.arange(6.0))
    with pytest.raises(ValueError, match="contiguous"):
        f.bind({}, {0: np.zeros((3, 2), order="F")})
    with pytest.raises(ValueError, match="contiguous"):
        f.bind({0: np.zeros((6, 2))[:, 0]}, {})


def test_buffered_warm_runs_the_function_and_changes_nothing():
    """``Buffered.warm`` (before the clock: the first call of a compiled function faults
    its code and its work memory in) evaluates on the current inputs and puts the outputs
    back: the bound outputs keep what they held, and the next call gives what it gave
    before."""
    import casadi as ca

    from flexjoint.control.functions import Buffered

    x = ca.MX.sym("x", 3)
    f = Buffered(ca.Function("f", [x], [ca.sin(x) + 1]))
    src, out = np.array([0.1, 0.2, 0.3]), np.full(3, 7.0)
    f.bind({0: src}, {0: out})
    f.warm()
    np.testing.assert_array_equal(out, 7.0)  # (written by the call, then put back)
    np.testing.assert_array_equal(src, [0.1, 0.2, 0.3])
    f()
    np.testing.assert_array_equal(out, np.sin(src) + 1)


def test_touch_pages_writes_every_page_and_changes_no_number():
    """``touch_pages`` (before the clock: a buffer's pages mapped at their first write, not
    in the loop) covers the arrays an object holds and those of the flexjoint objects it
    holds, leaves read-only arrays and strided views alone, and changes no value."""
    from flexjoint.control.condense import CondensedQP
    from flexjoint.control.pages import PAGE, touch_pages

    class Holder:
        pass

    rng = np.random.default_rng(0)
    h = Holder()
    h.big = rng.standard_normal(3 * PAGE)  # 24 pages' worth of float64
    h.view = h.big[::2]  # strided: its base is the one touched
    h.frozen = np.arange(10.0)
    h.frozen.flags.writeable = False
    h.qp = CondensedQP.__new__(CondensedQP)  # a flexjoint object one level down
    h.qp.H = rng.standard_normal((40, 40))
    before = {k: np.array(getattr(h, k)) for k in ("big", "view", "frozen")}
    H0 = h.qp.H.copy()
    covered = touch_pages(h)
    assert covered == h.big.nbytes + h.qp.H.nbytes  # (not the view, not the read-only one)
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(h, k), v)
    np.testing.assert_array_equal(h.qp.H, H0)
    assert touch_pages(h, depth=0) == h.big.nbytes  # depth 0: the object's own arrays only


def test_the_compiled_predictor_is_the_vm_one_bit_for_bit(model_and_data, configs_dir):
    """With split phases the one-period predictor F_dt (the GP inside RK4 here) is compiled
    as the rollout is (``jit_used['F_dt']``), and its numbers are CasADi's VM's bit for bit
    at random states and torques; a background worker's predictor is the same function. With
    ``mpc.jit: false`` it stays on the VM and ``jit_error`` says so."""
    from flexjoint.config import load
    from flexjoint.control import build_controller
    from flexjoint.control.functions import Buffered
    from flexjoint.learning.models import load_law
    from flexjoint.model import build_robot
    from flexjoint.model.integrators import discretize

    gp_law = load_law(model_and_data[0], "gp")
    sets = [*EVERY, "mpc.background_refresh=3"]
    cfg = load(configs_dir / "experiments/case1_nominal_near_limit.yaml", sets)
    robot = build_robot(cfg.robot)
    ctrl = build_controller(robot, gp_law, cfg.mpc, cfg.sim.dt, np.asarray(cfg.case.q_goal))
    if not ctrl.jit_used.get("F_dt"):
        pytest.skip(f"no compiled code here: {ctrl.jit_error}")
    pr = ctrl.prob
    vm = Buffered(discretize(pr.robot.dynamics(pr.law), pr.dt, pr.integrator, 1, name="F_dt"))
    assert ctrl._bg is not None and ctrl._bg._predict.fn is ctrl._predict.fn
    rng = np.random.default_rng(3)
    x0 = robot.rest_state(cfg.case.q_start)
    for _ in range(50):
        x = x0 + 0.1 * rng.standard_normal(x0.size)
        tau = 5.0 * rng.standard_normal(pr.n)
        np.testing.assert_array_equal(ctrl._predict(x, tau, pr.p)[0], vm(x, tau, pr.p)[0])
    off = load(configs_dir / "experiments/case1_nominal_near_limit.yaml", [*sets, "mpc.jit=false"])
    ctrl = build_controller(robot, gp_law, off.mpc, off.sim.dt, np.asarray(off.case.q_goal))
    assert ctrl.jit_used["F_dt"] is False and "F_dt: jit off" in ctrl.jit_error
