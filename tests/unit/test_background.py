"""``mpc.background_refresh``: the whole refresh built on a worker thread (control/background.py).

What is checked here is what does not depend on timing: the numbers are those of the same
jobs run inline (so neither the thread's timing nor the loop moving the problem's references
on reaches them), the control thread refreshes only while arming, a failed job is a failed
preparation, and the closed loop stays next to the spread's. Speed: ``flexjoint bench``.
"""

from concurrent.futures import Future

import numpy as np
import pytest
from conftest import assert_same_loop

EVERY = ["mpc.split_phases=true", "mpc.prepare_every_step=true"]
BG = "mpc.background_refresh=4"
NEAR_SPREAD = 1e-5  # [rad] the loop with Hessians 4 periods older against the spread's (seen:
# 3e-7 on the zero-order GP-100 near-limit row, ~1e-9 on the report design)
NEAR_OLD_MODEL = 5e-5  # [rad] the loop whose take-up after a retrain kept the old model's
# matrices for a refresh period, against a refresh with the new one there (seen: 8e-6)


class InlineExecutor:
    """A ThreadPoolExecutor stand-in that runs each job at submission, on the caller's thread
    (``background.started_pool`` patched to make one: the worker's pool). ``jobs``: the
    submissions of all of them (that the stand-in was used)."""

    jobs = 0

    def __init__(self, *args, **kwargs):
        pass

    def submit(self, fn, *args):
        InlineExecutor.jobs += 1
        f: Future = Future()
        try:
            f.set_result(fn(*args))
        except Exception as e:  # noqa: BLE001 - handed on, as a thread pool does
            f.set_exception(e)
        return f

    def shutdown(self, wait=True):
        pass


def _sets(variant, configs_dir, model_and_data):
    from conftest import loop_variant_sets

    return loop_variant_sets(variant, configs_dir, model_and_data[0])


@pytest.mark.parametrize("variant", ["report_rk4", "zero_order", "online", "tracking"])
def test_the_worker_computes_what_the_jobs_compute_inline(
    configs_dir, model_and_data, variant, monkeypatch
):
    """The closed loop, the back-offs and every solver record are equal bit for bit to the
    same jobs run at submission on the control thread: each job's inputs (state, plan,
    torques, references, parameters) are copied when it starts. Every refresh after arming
    is a take-up (the control thread condenses only while arming), also across retrains
    (a new model drops the pending job, unless the next preparation takes it up, and
    submits one at the next preparation)."""
    from flexjoint.config import load
    from flexjoint.control import background, condense
    from flexjoint.experiments.simulate import run

    cfg = load(
        configs_dir / "experiments" / "case1_nominal.yaml",
        [*_sets(variant, configs_dir, model_and_data), *EVERY, BG],
    )
    threaded = run(cfg)
    lin = condense.CondensedQP.linearised
    front = []  # linearisations of a QP that is not a worker's (its problem is the real one)

    def counted(self, *a, **k):
        if not isinstance(self.prob, background.StepReferences):
            front.append(1)
        return lin(self, *a, **k)

    monkeypatch.setattr(background, "started_pool", lambda prefix: InlineExecutor())
    monkeypatch.setattr(condense.CondensedQP, "linearised", counted)
    before = InlineExecutor.jobs
    inline = run(cfg)
    assert InlineExecutor.jobs > before  # (the jobs ran inline: the stand-in was the pool)
    assert_same_loop(threaded, inline)
    if "backoff" in inline.solver.extra:
        assert np.count_nonzero(inline.solver.extra["backoff_time"]) > 0
    arming = len(front)
    assert arming <= 20  # mpc.init_iterations: the standby's Gauss-Newton iterations only
    bg = threaded.solver.extra["background_time"]  # one take-up per refresh after arming
    refreshes = threaded.trajectory.tau.shape[0] // 10
    low = refreshes // 2 if variant == "online" else refreshes - 2
    assert low <= np.count_nonzero(bg > 0) <= refreshes
    assert threaded.metrics["n_preparation_fail"] == 0
    assert threaded.metrics["n_solver_fail"] == 0
    if variant == "online":
        assert threaded.learning["t_retrain"].size >= 3


@pytest.mark.parametrize("variant", ["report_rk4", "zero_order"])
def test_the_loop_stays_next_to_the_spread(configs_dir, model_and_data, variant):
    """Hessians and rows L periods older, the gradient exact every step: the closed loop
    within NEAR_SPREAD of the spread's, the link limit kept as there."""
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    sets = _sets(variant, configs_dir, model_and_data)
    spread = run(load(base, [*sets, *EVERY]))
    bg = run(load(base, [*sets, *EVERY, BG]))
    dq = np.abs(bg.trajectory.q - spread.trajectory.q).max()
    assert 0 < dq < NEAR_SPREAD  # (0: the option did nothing)
    for key in ("link_limit_violation_steps", "n_solver_fail"):
        if key in spread.metrics:
            assert bg.metrics[key] == spread.metrics[key]


def test_a_lead_of_hessian_refresh_submits_each_job_where_the_last_is_taken_up(
    configs_dir, monkeypatch
):
    """L = hessian_refresh (here 4): each job after the first is submitted at the
    preparation that takes the last one up, for the step hessian_refresh later (one period
    more for the job than L = hessian_refresh - 1, whose jobs start a period after the
    take-up); the worker's numbers those of the same jobs run inline, bit for bit; the loop
    next to L = 3's (the job linearised around the plan one step older)."""
    from flexjoint.config import load
    from flexjoint.control import background
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    sets = ["sim.duration=0.3", *EVERY, "mpc.hessian_refresh=4"]
    cfg = load(base, [*sets, "mpc.background_refresh=4"])
    jobs: list[tuple[int, int, int | None]] = []  # (k, the job's step, the one taken up)
    submit, take_up = background.BackgroundRefresh.submit, background.BackgroundRefresh.take_up
    taken: list[int] = []

    def spy_submit(self, k, x_hat, Ubar):
        submit(self, k, x_hat, Ubar)
        jobs.append((k, self.step, taken[-1] if taken else None))

    def spy_take_up(self, k):
        got = take_up(self, k)
        if got is not None:
            taken.append(k)
        return got

    monkeypatch.setattr(background.BackgroundRefresh, "submit", spy_submit)
    monkeypatch.setattr(background.BackgroundRefresh, "take_up", spy_take_up)
    threaded = run(cfg)
    assert len(taken) >= 70  # (300 steps, a take-up every 4th after arming: 74)
    later = [(k, step, last) for k, step, last in jobs if last is not None]
    assert later and all(step == k + 4 and k == last for k, step, last in later)
    monkeypatch.setattr(background, "started_pool", lambda prefix: InlineExecutor())
    before = InlineExecutor.jobs
    inline = run(cfg)
    assert InlineExecutor.jobs > before  # (the jobs ran inline)
    assert_same_loop(threaded, inline)
    lead3 = run(load(base, [*sets, "mpc.background_refresh=3"]))
    dq = np.abs(threaded.trajectory.q - lead3.trajectory.q).max()
    assert 0 < dq < NEAR_SPREAD  # (0: the lead did nothing)


def test_a_failed_job_is_a_failed_preparation(configs_dir, monkeypatch):
    """Bad numbers in the worker's job surface in the preparation that takes it up: nothing
    prepared, that step refreshes at the measurement on the control thread, counted with
    its message; the loop goes on and settles as without the failure."""
    from flexjoint.control import background

    job = background.BackgroundRefresh._run
    calls = []

    def failing(self, *args):
        calls.append(1)
        if len(calls) == 3:
            raise np.linalg.LinAlgError("injected")
        return job(self, *args)

    _one_failed_preparation(configs_dir, monkeypatch, "_run", failing, [])


def _one_failed_preparation(configs_dir, monkeypatch, method, failing, sets) -> None:
    """A run whose BackgroundRefresh ``method`` is ``failing`` (its third job raises
    LinAlgError "injected"): one failed preparation with the message, no solver failure,
    finite torques, the closed loop next to the clean run's."""
    from flexjoint.config import load
    from flexjoint.control import background
    from flexjoint.experiments.simulate import run

    cfg = load(
        configs_dir / "experiments" / "case1_nominal.yaml",
        ["sim.duration=0.1", "sim.plant_integrator=rk4", *EVERY, BG, *sets],
    )
    clean = run(cfg)
    monkeypatch.setattr(background.BackgroundRefresh, method, failing)
    res = run(cfg)
    assert res.metrics["n_preparation_fail"] == 1 and res.metrics["n_solver_fail"] == 0
    assert res.solver.preparation_error == "LinAlgError: injected"
    assert np.all(np.isfinite(res.trajectory.tau))
    assert np.abs(res.trajectory.q - clean.trajectory.q).max() < NEAR_SPREAD


@pytest.mark.parametrize(
    ("sets", "match"),
    [
        (["mpc.split_phases=true", BG], "needs prepare_every_step"),
        ([*EVERY, "mpc.hessian_refresh=3", BG], "1 <= L <= hessian_refresh"),
        ([*EVERY, "mpc.hessian_refresh=1", "mpc.background_refresh=1"], "hessian_refresh >= 2"),
        ([*EVERY, "mpc.background_refresh=0"], "1 <= L <= hessian_refresh"),
        ([*EVERY, BG, "mpc.refresh_thread=true"], "drop refresh_thread"),
        ([*EVERY, "mpc.background_worker=process"], "needs background_refresh"),
        ([*EVERY, BG, "mpc.background_worker=idle"], "needs a paced loop"),
    ],
)
def test_background_refresh_refuses_what_it_cannot_do(configs_dir, sets, match):
    from flexjoint.config import ConfigError, load

    with pytest.raises(ConfigError, match=match):
        load(configs_dir / "experiments" / "case1_nominal.yaml", sets)


def test_a_tracking_run_ends_without_a_job_past_its_grid(configs_dir):
    """Near the end of a tracking run a job would be for a step after the last: none is
    submitted (the reference grid ends there), and the run ends normally."""
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    cfg = load(
        configs_dir / "experiments" / "case1_nominal.yaml",
        [
            f"case={configs_dir / 'cases' / 'track_circle_fast.yaml'}",
            "sim.duration=0.199",  # 199 steps: the job of prepare(196) would be for step 200
            *EVERY,
            BG,
        ],
    )
    res = run(cfg)
    assert res.trajectory.tau.shape[0] == 199
    assert res.metrics["n_preparation_fail"] == 0 and res.metrics["n_solver_fail"] == 0


def _linearisations_on_the_control_thread(monkeypatch):
    from flexjoint.control import background, condense

    lin = condense.CondensedQP.linearised
    front = []

    def counted(self, *a, **k):
        if not isinstance(self.prob, background.StepReferences):
            front.append(1)
        return lin(self, *a, **k)

    monkeypatch.setattr(condense.CondensedQP, "linearised", counted)
    return front


def test_a_late_submission_is_waited_for_not_refreshed_here(configs_dir, monkeypatch):
    """A preparation skipped where a job was due: the next one submits it (one step late)
    and the refresh step waits for it as a gradient step; the control thread condenses only
    while arming, as in the loop without the skip."""
    from flexjoint.config import load
    from flexjoint.control.rti import RTIController
    from flexjoint.experiments.simulate import run

    cfg = load(
        configs_dir / "experiments" / "case1_nominal.yaml",
        ["sim.duration=0.1", "sim.plant_integrator=rk4", *EVERY, BG],
    )
    front = _linearisations_on_the_control_thread(monkeypatch)
    clean = run(cfg)
    arming = len(front)
    prepare = RTIController.prepare
    k0 = 16  # the preparation that submits the job for step 20 (since + 1 + L = 10)
    monkeypatch.setattr(
        RTIController, "prepare", lambda self, k: 0.0 if k == k0 else prepare(self, k)
    )
    front.clear()
    res = run(cfg)
    assert len(front) == arming  # no refresh on the control thread after arming
    taken = np.flatnonzero(res.solver.extra["background_time"] > 0)
    ref = np.flatnonzero(clean.solver.extra["background_time"] > 0)
    assert k0 + 3 in ref and k0 + 4 in taken  # the take-up one step later (logged with
    # the preparation of the step before it), and the schedule on from there
    assert res.metrics["n_preparation_fail"] == 0 and res.metrics["n_solver_fail"] == 0


def test_a_preparation_that_fails_after_the_take_up_keeps_the_schedule(configs_dir, monkeypatch):
    """Bad numbers in the take-up step's gradient (after the swap): a failed preparation,
    that step refreshes at the measurement, and the refreshes go on every hessian_refresh
    steps from there (the take-up's flag does not outlive its preparation)."""
    from flexjoint.config import load
    from flexjoint.control.rti import RTIController
    from flexjoint.experiments.simulate import run

    gradient = RTIController.gradient
    state = {"done": False}

    def failing(self, x0, U):
        if self._took_up and not state["done"]:
            state["done"] = True
            raise np.linalg.LinAlgError("injected")
        return gradient(self, x0, U)

    monkeypatch.setattr(RTIController, "gradient", failing)
    cfg = load(
        configs_dir / "experiments" / "case1_nominal.yaml",
        ["sim.duration=0.12", "sim.plant_integrator=rk4", *EVERY, BG],
    )
    res = run(cfg)
    assert res.metrics["n_preparation_fail"] == 1 and res.metrics["n_solver_fail"] == 0
    taken = np.flatnonzero(res.solver.extra["background_time"] > 0)
    # the first take-up's preparation (prepare(10), logged at 9) fails after the swap; step
    # 10 refreshes at the measurement, and from there one take-up every 10 steps (a flag
    # left over would restart the count one step late: 11 steps between the first two)
    assert taken[0] == 9 and np.all(np.diff(taken) == 10)


PROCESS = "mpc.background_worker=process"


@pytest.mark.parametrize("variant", ["report_rk4", "zero_order", "online", "tracking"])
def test_a_worker_process_computes_what_the_thread_computes(configs_dir, model_and_data, variant):
    """``background_worker: process``: the condensing in a forked process (its inputs sent
    with the job, the QP's matrices sent back and copied in): the closed loop, the back-offs
    and every solver record equal the thread's bit for bit; with online retrains and
    zero-order back-offs too (the new parameters go with every job, the new variance with
    the first job after a retrain)."""
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    sets = [*_sets(variant, configs_dir, model_and_data), *EVERY, BG]
    thread = run(load(base, sets))
    proc = run(load(base, [*sets, PROCESS]))
    assert_same_loop(thread, proc)
    refreshes = proc.trajectory.tau.shape[0] // 10
    assert refreshes - 2 <= np.count_nonzero(proc.solver.extra["background_time"] > 0)
    assert proc.metrics["n_preparation_fail"] == 0 and proc.metrics["n_solver_fail"] == 0


def test_bad_numbers_in_the_worker_process_fail_a_preparation(configs_dir, monkeypatch):
    """An exception of bad numbers in the process (the fork inherits the patched method)
    comes back as that failure: a counted, failed preparation with its message."""
    from flexjoint.config import load
    from flexjoint.control import background
    from flexjoint.experiments.simulate import run

    condense = background.BackgroundRefresh._condense
    calls = []

    def failing(self, *args):
        calls.append(1)  # (the process's own copy of the list counts its jobs)
        if len(calls) == 3:
            raise np.linalg.LinAlgError("injected")
        return condense(self, *args)

    monkeypatch.setattr(background.BackgroundRefresh, "_condense", failing)
    cfg = load(
        configs_dir / "experiments" / "case1_nominal.yaml",
        ["sim.duration=0.1", "sim.plant_integrator=rk4", *EVERY, BG, PROCESS],
    )
    res = run(cfg)
    assert res.metrics["n_preparation_fail"] == 1 and res.metrics["n_solver_fail"] == 0
    assert res.solver.preparation_error == "LinAlgError: injected (in the worker process)"


@pytest.mark.parametrize("how", ["dies", "hangs"])
def test_a_worker_process_that_dies_leaves_the_jobs_to_the_thread(configs_dir, monkeypatch, how):
    """The worker process ends mid-run (here: it exits at its third job) or hangs (sleeps:
    no answer within REPLY_TIMEOUT, then it is terminated): the run goes on, one failed
    preparation is recorded with why, the later jobs run on the thread, and the closed loop
    stays within the spread's (no failure, finite torques)."""
    import os
    import time

    from flexjoint.config import load
    from flexjoint.control import background
    from flexjoint.experiments.simulate import run
    from flexjoint.io import child

    condense = background.BackgroundRefresh._condense_pieces  # (the process's and the thread's)
    calls = []
    parent = os.getpid()
    monkeypatch.setattr(child, "REPLY_TIMEOUT", 0.5)

    def dying(self, *args):
        calls.append(1)  # (the process's own copy counts its jobs)
        if len(calls) == 3 and os.getpid() != parent:
            if how == "hangs":
                time.sleep(60)
            os._exit(3)
        return (yield from condense(self, *args))

    sets = ["sim.duration=0.15", "sim.plant_integrator=rk4", *EVERY, BG]
    base = configs_dir / "experiments" / "case1_nominal.yaml"
    thread = run(load(base, sets))
    monkeypatch.setattr(background.BackgroundRefresh, "_condense_pieces", dying)
    res = run(load(base, [*sets, PROCESS]))
    assert res.metrics["n_preparation_fail"] == 1 and res.metrics["n_solver_fail"] == 0
    why = "ended (exit code 3)" if how == "dies" else "did not answer within 0.5 s (terminated)"
    assert res.solver.preparation_error == (
        f"the background worker process {why}; its jobs go on on a thread"
    )
    assert calls  # the thread's jobs, in this process, after the child's end
    assert np.all(np.isfinite(res.trajectory.tau))
    assert np.abs(res.trajectory.q - thread.trajectory.q).max() < NEAR_SPREAD


def test_no_child_process_where_none_may_be_made(configs_dir, monkeypatch):
    """In a daemonic process (a Dask worker) the jobs stay on the thread: same numbers."""
    import multiprocessing
    from types import SimpleNamespace

    from flexjoint.config import load
    from flexjoint.control import build_controller
    from flexjoint.experiments.simulate import run
    from flexjoint.model import build_robot

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    sets = ["sim.duration=0.1", *EVERY, BG]
    thread = run(load(base, sets))
    monkeypatch.setattr(multiprocessing, "current_process", lambda: SimpleNamespace(daemon=True))
    cfg = load(base, [*sets, PROCESS])
    robot = build_robot(cfg.robot)
    ctrl = build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, np.asarray(cfg.case.q_goal))
    ctrl.reset(robot.rest_state(cfg.case.q_start))
    assert ctrl._bg.kind.startswith("thread") and ctrl._bg._proc is None
    np.testing.assert_array_equal(run(cfg).trajectory.q, thread.trajectory.q)


def test_the_worker_threads_run_before_the_clock(configs_dir):
    """A fresh pool's first submit starts its thread (~0.8 ms in the control step that did
    it): the background refresh's and the refresh thread's pools run once the controller is
    armed, before any job; started_pool's thread is alive at once."""
    from flexjoint.config import load
    from flexjoint.experiments.simulate import _build
    from flexjoint.io.pool import started_pool

    with started_pool("t") as pool:
        assert len(pool._threads) == 1 and all(t.is_alive() for t in pool._threads)
    base = configs_dir / "experiments" / "case1_nominal.yaml"
    for sets, worker in (
        ([*EVERY, BG], "_bg"),
        ([*EVERY, "mpc.refresh_thread=true"], "_rollout_thread"),
    ):
        cfg = load(base, ["sim.duration=0.1", *sets])
        robot, _, ctrl, _ = _build(cfg, None, None)
        x0 = robot.rest_state(np.asarray(cfg.case.q_start, dtype=float))
        ctrl.reset(x0)
        assert getattr(ctrl, worker)._pool is None
        ctrl.standby(x0)
        assert getattr(ctrl, worker)._pool is not None  # (its thread started at arming)
        ctrl.close()


def test_a_discarded_job_is_not_waited_for_until_the_next_take_up(configs_dir):
    """A new model discards the pending job (``set_params``): the control thread goes on at
    once (until stop 32 it waited for the job, ~1 ms at a retrain's hand-over), the job (and
    its second solve) still runs out on the worker, and ``drain`` (a take-up, a reset, the
    end) waits for it. A job held on an event stands in for a long one."""
    import threading

    from flexjoint.config import load
    from flexjoint.experiments.simulate import _build

    cfg = load(configs_dir / "experiments" / "case1_nominal.yaml", ["sim.duration=0.1", *EVERY, BG])
    robot, _, ctrl, _ = _build(cfg, None, None)
    x0 = robot.rest_state(np.asarray(cfg.case.q_start, dtype=float))
    ctrl.reset(x0)
    ctrl.standby(x0)
    bg = ctrl._bg
    go = threading.Event()
    job = bg._pool.submit(go.wait, 30.0)  # (the worker busy until go)
    after = bg._pool.submit(lambda: 1)  # a second solve queued behind it
    bg._job, bg.step, bg._resolved = job, 7, after
    ctrl.set_params(ctrl.prob.p.copy())  # a new model: the pending job discarded
    assert bg._job is None and bg.step is None and bg._resolved is None
    assert not job.done() and not go.is_set()  # the control thread did not wait for it
    assert bg._discarded == [job, after]
    assert ctrl._bg_resubmit  # the next preparation submits the new model's job
    go.set()
    bg.drain()  # waits for both
    assert job.done() and after.done() and bg._discarded == []
    ctrl.close()


@pytest.mark.parametrize("lead, start", [(10, 0.25), (7, 0.249)])
def test_a_new_model_keeps_the_job_the_next_preparation_takes_up(
    configs_dir, model_and_data, monkeypatch, lead, start
):
    """A retrain taken up right before a pending job's take-up keeps that job (since stop
    42): dropped, the next preparation found no job at its refresh step and refreshed on the
    control thread, a whole refresh in one period (0.55-0.66 ms on the online GP bench row,
    its worst period). The first retrain's hand-over is placed one step before a take-up
    (``start``; the later ones are re-phased by the resubmission after each new model), with
    a lead of hessian_refresh (the next job submitted at the take-up) and a shorter one (at
    the preparation after it): the job is kept there, no refresh runs on the control thread
    after arming, and the loop is next to the one under the old rule, which refreshed there."""
    from flexjoint.control import rti
    from flexjoint.control.split_phases import SplitPhases
    from flexjoint.experiments.simulate import run

    online = ["scenario.online.period=0.013", "scenario.online.retrains=8",
              f"scenario.online.start={start}", "sim.duration=0.4"]  # fmt: skip
    sets = [*_sets("online", configs_dir, model_and_data), *EVERY,
            f"mpc.background_refresh={lead}", *online]  # fmt: skip
    cfg = load_cfg(configs_dir, sets)
    refreshes: list[int] = []
    kept: list[int] = []  # the hand-overs one step before their job's take-up
    orig, set_params = SplitPhases._prepare_refresh, rti.RTIController.set_params

    def counted(self, *args):
        refreshes.append(1)
        return orig(self, *args)

    def watched(self, p, theta_d=None):
        if self._bg.step is not None and self._bg.step == self._next_prep:
            kept.append(self._bg.step)
        return set_params(self, p, theta_d)

    monkeypatch.setattr(SplitPhases, "_prepare_refresh", counted)
    monkeypatch.setattr(rti.RTIController, "set_params", watched)
    new = run(cfg)
    assert new.learning["retrains_done"] == 8 and kept and refreshes == []

    def drop_always(self, p, theta_d=None):  # the rule before stop 42 (the age alone)
        super(rti.RTIController, self).set_params(p, theta_d)
        if self._age < self.hessian_refresh:
            self._bg.discard()
        self._bg_resubmit = True

    monkeypatch.setattr(rti.RTIController, "set_params", drop_always)
    old = run(cfg)
    assert refreshes  # (the old rule refreshed on the control thread: the test can fail)
    assert np.max(np.abs(new.trajectory.q - old.trajectory.q)) < NEAR_OLD_MODEL


def load_cfg(configs_dir, sets):
    from flexjoint.config import load

    return load(configs_dir / "experiments" / "case1_nominal.yaml", sets)


INTERLEAVED = "mpc.background_worker=interleaved"


def _piece_sets(variant, configs_dir, model_and_data):
    """The --set items of a loop whose jobs run in pieces (interleaved, idle) against the
    thread's: a loop variant with the background refresh, or ``online_discards``: retrains
    while a job is pending, which discard it part-way (the thread's is waited for; a job in
    pieces drains before the next)."""
    if variant == "online_discards":
        sets = [*_sets("online", configs_dir, model_and_data), *EVERY]
        return [*sets, "scenario.online.retrain_delay=3", "mpc.hessian_refresh=9",
                "mpc.background_refresh=8"]  # fmt: skip
    return [*_sets(variant, configs_dir, model_and_data), *EVERY, BG]


@pytest.mark.parametrize(
    "variant", ["report_rk4", "zero_order", "online", "tracking", "online_discards"]
)
def test_interleaved_jobs_compute_what_the_thread_computes(
    configs_dir, model_and_data, variant, monkeypatch
):
    """``background_worker: interleaved``: each job run on the control thread in pieces,
    in the periods' preparations: the closed loop, the back-offs and every solver record
    equal the thread's bit for bit (the same code on the inputs copied at submission), also
    across retrains, whatever the schedule: with no period's slack used (only the pieces
    due: one per period left, the take-up's included) and with all of it (the pieces spread
    evenly over the periods up to the take-up, none left for it once each piece was timed;
    never more than ceil(pieces left / periods left) in one period); no helper thread is
    started."""
    from flexjoint.config import load
    from flexjoint.control import background
    from flexjoint.control.rti import RTIController
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    sets = _piece_sets(variant, configs_dir, model_and_data)
    threaded = run(load(base, sets))
    left = []  # per take-up: the pieces not run before it
    take_up = background.BackgroundRefresh.take_up

    def counted(self, k):
        if isinstance(self._job, background.Pieces) and self.step == k:
            left.append(self._job.total - self._job.pieces)
        return take_up(self, k)

    monkeypatch.setattr(background.BackgroundRefresh, "take_up", counted)
    closed = []
    close = RTIController.close

    def checked_close(self):
        closed.append((self._bg.kind, self._bg._pool, self.uses_worker))
        close(self)

    monkeypatch.setattr(RTIController, "close", checked_close)
    drained = []
    discard = background.BackgroundRefresh.discard

    def counted_discard(self):
        if isinstance(self._job, background.Pieces) and not self._job.done():
            drained.append(self._job.pieces)
        return discard(self)

    monkeypatch.setattr(background.BackgroundRefresh, "discard", counted_discard)
    per_period = []  # (pieces run in a preparation, at most ceil(left / periods left))
    advance = background.BackgroundRefresh.advance

    def counted_advance(self, k):
        job = self._job
        if isinstance(job, background.Pieces) and self.schedule.draining is None and self.step:
            before = job.pieces
            advance(self, k)
            quota = -(-(job.total - before) // (self.step - k))
            per_period.append((job.pieces - before, quota))
        else:
            advance(self, k)

    monkeypatch.setattr(background.BackgroundRefresh, "advance", counted_advance)
    for margin in (1.0, -1e9):  # no slack used; all of it
        monkeypatch.setattr(background.BackgroundRefresh, "SLACK_MARGIN", margin)
        left.clear()
        inter = run(load(base, [*sets, INTERLEAVED]))
        assert_same_loop(threaded, inter)
        np.testing.assert_array_equal(
            threaded.solver.extra["background_time"] > 0,
            inter.solver.extra["background_time"] > 0,
        )
        # the take-up runs the last piece at most; with all the slack none (from the second
        # job on: the first job's pieces, not timed yet, run one per period)
        assert len(left) >= 2 and all(n == (1 if margin > 0 else 0) for n in left[1:]), left
        assert left[0] <= 1
        assert per_period and all(n <= quota for n, quota in per_period), per_period
        if margin < 0 and max(q for _, q in per_period) >= 2:  # all the slack: the quota
            assert max(n for n, _ in per_period) >= 2  # is what limits (L = 4: 2-3 a period)
        per_period.clear()
        assert inter.metrics["n_preparation_fail"] == 0 and inter.metrics["n_solver_fail"] == 0
    assert closed == [("interleaved", None, False)] * 2
    if variant == "online_discards":  # (the case this variant is for: jobs cut part-way)
        assert any(0 < n for n in drained)


def test_bad_numbers_in_an_interleaved_piece_fail_a_preparation(configs_dir, monkeypatch):
    """A piece that meets bad numbers ends its job; the take-up's preparation fails with
    the message (that step refreshes at the measurement), and the loop goes on as with the
    thread's failed job."""
    from flexjoint.control import background

    pieces = background.BackgroundRefresh._pieces
    calls = []

    def failing(self, *args):
        calls.append(self.kind)  # (interleaved: not a silent fall back to the thread)
        gen = pieces(self, *args)
        yield next(gen)  # the prediction
        if len(calls) == 3:
            raise np.linalg.LinAlgError("injected")
        return (yield from gen)

    _one_failed_preparation(configs_dir, monkeypatch, "_pieces", failing, [INTERLEAVED])
    assert set(calls) == {"interleaved"}


def test_no_buffered_function_is_called_from_two_threads(configs_dir, model_and_data, monkeypatch):
    """A Buffered function's buffers belong to one thread: the worker's job has its own
    rollout, prediction and propagation (the loop propagates too while a job runs: the U3
    record of an online zero-order run at each new model)."""
    import threading

    from flexjoint.config import load
    from flexjoint.control import functions
    from flexjoint.experiments.simulate import run

    callers: dict[int, set] = {}
    call = functions.Buffered.__call__

    def recorded(self, *args):
        callers.setdefault(id(self), set()).add(threading.get_ident())
        return call(self, *args)

    monkeypatch.setattr(functions.Buffered, "__call__", recorded)
    sets = [*_sets("online", configs_dir, model_and_data), *EVERY, BG]
    res = run(load(configs_dir / "experiments" / "case1_nominal.yaml", sets))
    assert res.learning["retrains_done"] >= 3  # (each new model: a U3 record, below)
    assert len(res.learning["backoff_first_plan"]) == res.learning["retrains_done"] + 1
    assert len({t for ts in callers.values() for t in ts}) == 2  # the loop's and the worker's
    assert all(len(ts) == 1 for ts in callers.values())


def test_condensing_after_a_swap_writes_the_buffers_it_now_holds(configs_dir):
    """CondensedQP keeps views of its recursion buffers (G, Gx), made once; a background
    refresh swaps those buffers between two QPs (swap_matrices). After a swap each QP must
    fill the buffers it holds now: its H, G and sensitivities are a fresh QP's bit for bit."""
    from flexjoint.config import load
    from flexjoint.control import build_controller
    from flexjoint.control.background import swap_matrices
    from flexjoint.control.condense import CondensedQP, stage_matrices
    from flexjoint.model import build_robot

    cfg = load(configs_dir / "experiments/case1_nominal.yaml", ["mpc.link_limits.upper=[0.8, 1.0]"])
    robot = build_robot(cfg.robot)
    ctrl = build_controller(robot, robot.law, cfg.mpc, cfg.sim.dt, np.asarray(cfg.case.q_goal))
    pr = ctrl.prob
    x0 = robot.rest_state(cfg.case.q_start)
    qps = [CondensedQP(pr) for _ in range(3)]  # two swapped, one fresh as the reference
    for qp in qps:
        qp.sensitivity = qp.prepared_steps = True
    rng = np.random.default_rng(0)
    plans = [rng.uniform(-5.0, 5.0, (pr.N, pr.n)) for _ in range(2)]
    a, b, fresh = qps
    for U in plans:  # both QPs made their views, then swapped
        stages = stage_matrices(ctrl.rollout(x0, U, copy=True), pr.n, pr.N)
        a.linearised(*stages, U, ctrl.u_prev)
        b.linearised(*stages, U, ctrl.u_prev)
    swap_matrices(a, b)
    U = plans[0]
    stages = stage_matrices(ctrl.rollout(x0, U, copy=True), pr.n, pr.N)
    for qp in (a, fresh):
        qp.linearised(*stages, U, ctrl.u_prev)
    for name in ("H", "g", "A", "_G", "_Gx", "_Wx", "_lb_all", "_ub_all"):
        np.testing.assert_array_equal(getattr(a, name), getattr(fresh, name), err_msg=name)
    assert a._G is not b._G and not np.shares_memory(a._G, b._G)


def test_the_worker_solves_again_before_the_take_up(configs_dir, monkeypatch):
    """``mpc.background_resolve``: 3 periods before each take-up the worker solves its new
    QP again at the loop's state and plan then (BackgroundRefresh._resolve, on the worker
    thread), so that the take-up's feedback starts from that working set: at N = 100 (2R,
    where from the job's own working set, 9 periods old, the later take-ups need 2-7 DAQP
    iterations) those take-ups need no more in sum, and fewer where the job's needed more
    than 2; the closed loop is the same QPs solved from
    another working set: equal to rounding (1e-9 rad). Refused without a thread worker of
    L >= 4."""
    from flexjoint.config import ConfigError, load
    from flexjoint.control.background import BackgroundRefresh
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    sets = ["sim.duration=0.3", *EVERY, "mpc.background_refresh=9", "mpc.horizon=100",
            "mpc.condensing=compiled", "sim.realtime=true", "sim.realtime_wait=spin"]  # fmt: skip
    solved: list[int] = []  # the steps whose take-up a second solve prepared
    submit = BackgroundRefresh._submit_resolve

    def spy(self, k):  # (recorded at the submission: the worker may run it late, under load)
        job = self._job
        if self.step is not None and k == self.step - self.RESOLVE_LEAD and hasattr(job, "result"):
            job.result()  # the job done first, whatever the machine's load (a test of what the
            # second solve does, not of timing: a job not done in time gets none, by design)
        before = self._resolved
        submit(self, k)
        if self._resolved is not None and self._resolved is not before:
            solved.append(self.step)

    monkeypatch.setattr(BackgroundRefresh, "_submit_resolve", spy)
    a = run(load(base, sets))
    assert not solved  # (off by default)
    b = run(load(base, [*sets, "mpc.background_resolve=true"]))
    np.testing.assert_allclose(b.trajectory.q, a.trajectory.q, rtol=0, atol=1e-9)
    assert len(solved) >= 25  # (30 take-ups, each job done 3 periods before it: above)
    took = np.array(solved)  # (the take-up's feedback is that step's solve)
    took = took[took < a.solver.iterations.size]
    ia, ib = a.solver.iterations[took], b.solver.iterations[took]
    assert ib.sum() <= ia.sum()
    if (ia > 2).any():  # (the later take-ups: 2-7 iterations from the job's working set)
        assert (ib < ia).any()
    for bad in (
        ["mpc.background_resolve=true"],
        [*EVERY, "mpc.background_refresh=3", "mpc.background_resolve=true"],
        [*EVERY, "mpc.background_refresh=7", "mpc.background_worker=process",
         "mpc.background_resolve=true"],
    ):  # fmt: skip
        with pytest.raises(ConfigError, match="mpc.background_resolve: needs background_refresh"):
            load(base, bad)


def test_a_job_done_late_is_solved_again_up_to_two_periods_before_its_take_up(
    configs_dir, monkeypatch
):
    """``mpc.background_resolve`` where a job is not done 3 periods before its take-up (a
    slow machine: N = 100's jobs took 7-9.6 ms of the 9 periods): its second solve is
    submitted at the first preparation that finds it done, up to 2 periods before the
    take-up, once; the closed loop the same QPs from another working set (1e-9 rad)."""
    from flexjoint.config import load
    from flexjoint.control.background import BackgroundRefresh
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    sets = ["sim.duration=0.3", *EVERY, "mpc.background_refresh=9", "mpc.horizon=100",
            "mpc.condensing=compiled", "sim.realtime=true", "sim.realtime_wait=spin"]  # fmt: skip
    a = run(load(base, sets))
    leads: list[int] = []  # per second solve: the periods before its take-up
    submit = BackgroundRefresh._submit_resolve

    def spy(self, k):
        job, before = self._job, self._resolved
        late = self.step is not None and k == self.step - self.RESOLVE_LEAD
        if late and hasattr(job, "result"):
            job.result()  # done, but seen as not done yet 3 periods before the take-up
            job.done = lambda: False
        if self.step is not None and k == self.step - self.RESOLVE_LAST and hasattr(job, "result"):
            job.result()  # (done by now whatever the machine's load: what it does, not timing)
        try:
            submit(self, k)
        finally:
            if late and hasattr(job, "result"):
                del job.done
        if self._resolved is not None and self._resolved is not before:
            leads.append(self.step - k)

    monkeypatch.setattr(BackgroundRefresh, "_submit_resolve", spy)
    b = run(load(base, [*sets, "mpc.background_resolve=true"]))
    assert len(leads) >= 25 and set(leads) == {BackgroundRefresh.RESOLVE_LAST}  # (30 jobs)
    np.testing.assert_allclose(b.trajectory.q, a.trajectory.q, rtol=0, atol=1e-9)


IDLE = ["mpc.background_worker=idle", "sim.realtime=true", "sim.realtime_wait=spin_c"]


@pytest.mark.parametrize("variant", ["report_rk4", "zero_order", "online", "online_discards"])
def test_idle_jobs_compute_what_the_thread_computes(
    configs_dir, model_and_data, variant, monkeypatch
):
    """``background_worker: idle``: each job's pieces on the worker thread, each started in
    a window of the paced loop's wait for its sample instant (or at a take-up or drain that
    needs it, forced): the closed loop, the back-offs and every solver record equal the
    (unpaced) thread's bit for bit, also across retrains and with jobs discarded part-way;
    pieces start in windows, not only forced; after the loop the gate is open for good."""
    from flexjoint.config import load
    from flexjoint.control import idle_gate
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    sets = _piece_sets(variant, configs_dir, model_and_data)
    threaded = run(load(base, sets))
    starts = []  # per piece: started in a window (True) or forced / released (False)
    gates = []
    wait_room = idle_gate.IdleGate.wait_room

    def recorded(self, estimate, *behind):
        wait_room(self, estimate, *behind)
        gates.append(self)
        starts.append(not self._forced and self._end != float("inf"))

    monkeypatch.setattr(idle_gate.IdleGate, "wait_room", recorded)
    idle = run(load(base, [*sets, *IDLE]))
    assert_same_loop(threaded, idle)
    np.testing.assert_array_equal(
        threaded.solver.extra["background_time"] > 0, idle.solver.extra["background_time"] > 0
    )
    assert idle.metrics["n_preparation_fail"] == 0 and idle.metrics["n_solver_fail"] == 0
    # (each job's first piece waits for the window after its submission's step; how many
    # of the others find room there is the machine's: not asserted)
    assert len(starts) > 20 and any(starts)
    gate = gates[-1]
    assert gate._open and gate._end == float("inf")  # (released when the loop ended)
    assert idle.metrics["n_idle_late_pieces"] == gate.late  # (recorded with the run)
    assert "n_idle_late_pieces" not in threaded.metrics


def _in_thread(fn, *args):
    """fn(*args) on a new thread, started; the thread and a list that gets True once fn
    has returned."""
    import threading

    done: list[bool] = []

    def run():
        fn(*args)
        done.append(True)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t, done


WAKE = 0.5  # [s] the longest a test waits for a worker thread to see a change (it polls
# every IdleGate.POLL = 5 ms and is notified at once: far less where the machine is not stalled)


def test_the_idle_gate_holds_a_piece_until_a_window_has_room():
    """Released (before and after the loop), a piece starts at once; closed, it waits; a
    window with room for its estimate lets it start; one opened while it waited lets it start
    at its start whatever the room; one without room, looked at after a piece ended, does
    not; forced, it starts while the gate is closed; a job behind its windows starts its
    piece in the open window."""
    import time

    from flexjoint.control.idle_gate import IdleGate

    gate = IdleGate()
    t, done = _in_thread(gate.wait_room, 1.0)
    t.join(WAKE)
    assert done  # released: at once, whatever the estimate
    gate.close()
    t, done = _in_thread(gate.wait_room, 1e-4)
    time.sleep(0.05)
    assert not done  # closed: held
    gate.open(time.perf_counter() + 10.0)  # a window with room
    t.join(WAKE)
    assert done
    # a window without room for 1 s, open before the piece looks: held until the next one,
    # which it starts whatever the room (a piece waits for one window at most)
    gate.open(time.perf_counter() + 0.01)
    t, done = _in_thread(gate.wait_room, 1.0)
    time.sleep(0.05)
    assert not done
    gate.close()
    gate.open(time.perf_counter() + 0.01)
    t.join(WAKE)
    assert done
    gate.close()
    t, done = _in_thread(gate.wait_room, 1e-4)
    time.sleep(0.05)
    assert not done
    with gate.forced():  # a take-up waiting for the job
        t.join(WAKE)
        assert done
    assert gate.waited > 0.0
    # behind: more pieces left (3) than windows up to the take-up's last (this one and the
    # next): it starts in the open window whatever the room, and is counted
    gate.open(time.perf_counter() + 0.01)
    t, done = _in_thread(gate.wait_room, 1.0, 3, gate.window + 1)
    t.join(WAKE)
    assert done and gate.late == 1
    t, done = _in_thread(gate.wait_room, 1.0, 2, gate.window + 1)  # not behind: held
    time.sleep(0.05)
    assert not done and gate.late == 1
    gate.close()
    gate.release()
    t.join(WAKE)
    assert done
    assert gate.fits(1e-3, 0.0, 1e-3 * IdleGate.SAFETY + IdleGate.MARGIN)
    assert not gate.fits(1e-3, 0.0, 1e-3 * IdleGate.SAFETY)


def test_an_idle_worker_never_closed_does_not_hold_up_the_exit(configs_dir):
    """A Python script that arms a controller with an idle worker (its thread started) and
    ends without ``close()`` exits (stop 38: its loop ran on a pool's thread at first, which
    the pool joins at the interpreter's exit: the script hung)."""
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent(
        f"""
        import numpy as np
        from flexjoint.config import load
        from flexjoint.experiments.simulate import _build
        cfg = load({str(configs_dir / "experiments" / "case1_nominal.yaml")!r},
                   {[*EVERY, BG, *IDLE]!r})
        ctrl = _build(cfg, None, None)[2]
        ctrl.standby(np.zeros(8))
        import threading
        assert any(t.name.startswith("rti-background") for t in threading.enumerate())
        print("armed")
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60
    )  # (a hang: TimeoutExpired)
    assert done.returncode == 0 and "armed" in done.stdout, done.stderr[-2000:]


def test_the_idle_gate_hands_a_posted_job_over_at_the_next_window():
    """A job posted while the gate is closed (the control thread at work) is not taken until
    a window opens; posted in a window (or released) it is taken at once; forced, while
    closed; jobs come out in the order posted."""
    import threading
    import time

    from flexjoint.control.idle_gate import IdleGate

    gate = IdleGate()
    got: list = []

    def worker():
        while (job := gate.next_job()) is not None:
            got.append((job, gate.window))

    t = threading.Thread(target=worker, daemon=True)
    t.start()
    gate.post("standby")  # released (before the loop): at once
    time.sleep(0.05)
    assert got == [("standby", 0)]
    gate.close()
    gate.post("a")
    gate.post("b")
    time.sleep(0.05)
    assert len(got) == 1  # closed: nobody takes them
    gate.open(time.perf_counter() + 0.01)  # the next window: both, in order
    time.sleep(0.05)
    assert got[1:] == [("a", 1), ("b", 1)]
    gate.post("in the window")  # open: at once
    time.sleep(0.05)
    assert got[-1] == ("in the window", 1)
    gate.close()
    gate.post("forced")
    time.sleep(0.05)
    assert len(got) == 4
    with gate.forced():  # a take-up waiting for the job
        t0 = time.perf_counter()
        while len(got) < 5 and time.perf_counter() - t0 < WAKE:
            time.sleep(0.001)
        assert got[-1] == ("forced", 1)
        gate.post(None)  # (close(): the worker's loop ends)
        t.join(WAKE)
    assert not t.is_alive()


@pytest.mark.parametrize("L", [1, 4, 30, 33])  # (30, 33: up to and past the horizon N = 30)
@pytest.mark.parametrize("design", ["report", "near_limit"])
def test_the_torques_ahead_of_a_job_are_the_loops(configs_dir, L, design):
    """A job's torques over its L periods (``_ahead``; for a set point since stop 37 the
    plan's firsts clipped at once, and where the plan shifts by whole rows, the report
    design's, taken at once too; the near-limit design's shift interpolates) equal those of
    the loop that applies the plan's first, clipped, plus the feedforward and shifts the plan
    each period, bit for bit; with the clipping at work (a plan beyond the bounds)."""
    from flexjoint.config import load
    from flexjoint.experiments.simulate import _build

    mpc = [f"mpc={configs_dir / 'mpc' / 'near_limit.yaml'}"] if design == "near_limit" else []
    cfg = load(configs_dir / "experiments" / "case1_nominal.yaml", [*mpc, *EVERY, BG])
    _, _, ctrl, _ = _build(cfg, None, None)
    pr = ctrl.prob
    assert (abs(ctrl._shift - 1.0) < 1e-12) == (design == "report")  # (which path)
    U = 150.0 * np.random.default_rng(1).standard_normal((pr.N, pr.n))  # |u| <= 100 Nm
    taus, u_prev, U_L = ctrl._bg._ahead(0, U, L)
    want, V = [], U
    for j in range(L):
        want.append(ctrl.clip(V[0]) + pr.tau_ff)
        if j < L - 1:
            V = ctrl.shifted(V)
    assert np.array_equal(taus, np.array(want)) and np.abs(taus - pr.tau_ff).max() <= 100.0
    assert np.array_equal(u_prev, ctrl.clip(V[0]))
    assert np.array_equal(U_L, ctrl.shifted(V))
    ctrl.close()


def test_an_idle_rows_late_pieces_reach_its_bench_row(configs_dir):
    """A bench row of an idle worker (``background_worker: idle``) carries the run's pieces
    started behind their waits (``n_idle_late_pieces``) and says it in its line; a row of
    another worker has no such field."""
    from flexjoint.config import load
    from flexjoint.experiments.bench_rows import fast_row

    base = configs_dir / "experiments" / "case1_nominal.yaml"
    paced = ["sim.realtime=true", "sim.realtime_wait=spin"]
    lines: list[str] = []
    idle = load(base, [*EVERY, BG, "mpc.background_worker=idle", *paced])
    row = fast_row(idle, "idle", lines.append, 0.05)
    assert isinstance(row["idle_late_pieces"], int) and row["idle_late_pieces"] >= 0
    assert "pieces behind their waits" in lines[-1]
    thread = fast_row(load(base, [*EVERY, BG, *paced]), "thread", lines.append, 0.05)
    assert "idle_late_pieces" not in thread and "behind their waits" not in lines[-1]
