"""Online learning: a small run that retrains while the robot moves, numbers not solvers."""

from __future__ import annotations

import dataclasses
import sys

import casadi as ca
import numpy as np
import pytest

from flexjoint.config import OnlineConfig
from flexjoint.config.learning import (
    ExcitingSource,
    GPConfig,
    HoldoutSource,
    OpenLoopSource,
    default_collect,
)
from flexjoint.learning.dataset import collect_dataset, exciting_test_set
from flexjoint.learning.gp import mean_rounding_bound
from flexjoint.learning.gp_law import fit_gp
from flexjoint.learning.online import OnlineLearner
from flexjoint.model import build_robot

# On the explicit-Euler plant the previous-sample motor labels are the true psi(z) up to
# round-off (measured 1.5e-15 of the largest |psi|): relative to max |psi| [-]
LABEL_RTOL = 1e-10


@pytest.fixture(scope="module")
def robot():
    return build_robot()


@pytest.fixture(scope="module")
def setting(robot):
    """An initial GP on 10 open-loop points, a moving robot (exciting trajectory) and a fixed
    held-out test set."""
    cfg = default_collect(
        open_loop=OpenLoopSource(n_points=10, n_trajectories=1, duration=0.5),
        exciting=ExcitingSource(n_points=1, n_trajectories=1, duration=0.6, amplitude=80.0),
        test=HoldoutSource(n_trajectories=0),
    )
    ds = collect_dataset(cfg, robot)
    init = ds.select("open_loop")
    gp = fit_gp(init.X, init.Y, GPConfig(n_restarts=0), "full", seed=0)
    motion = ds.trajectories[1]
    assert motion.source == "exciting"
    test = exciting_test_set(
        robot, HoldoutSource(n_trajectories=1, duration=0.6, stride=6, amplitude=80.0), seed=5
    )
    return gp, motion, test, cfg.dt


def run(learner, motion, dt, solver=None):
    """Feed the motion step by step as a closed loop would; returns the parameter vectors."""
    ps = []
    for k in range(motion.tau.shape[0]):
        learner.observe(motion.x[k], motion.tau[k], motion.x[k + 1])
        new = learner.maybe_retrain((k + 1) * dt)
        if new is not None:
            ps.append(new)
    return ps


def test_small_online_run(robot, setting):
    gp, motion, test, dt = setting
    cfg = OnlineConfig(
        enabled=True,
        retrains=5,
        points_per_retrain=10,
        start=0.1,
        period=0.1,
        selection="spread",
        max_points=80,
    )
    learner = OnlineLearner(gp, cfg, robot, dt, np.random.default_rng(0), test=test)
    law0 = learner.law
    assert law0.max_points == 80 and law0.n_points == 10
    # the "solver": built ONCE on the law's symbolic parameters
    z = ca.SX.sym("z", 2)
    p = ca.SX.sym("p", law0.n_params)
    solver_like = ca.Function("S", [z, p], [law0.casadi(z, p)])
    ps = run(learner, motion, dt)
    h = learner.history()
    assert len(ps) == 5 and learner.retrains_done == 5
    assert all(q.shape == (law0.n_params,) for q in ps)
    np.testing.assert_array_equal(h["dataset_size"], [10, 20, 30, 40, 50, 60])
    np.testing.assert_allclose(h["t_retrain"], [0.1, 0.2, 0.3, 0.4, 0.5], atol=1e-12)
    assert h["test_rmse"].shape == (6, 2) and h["test_rmse_norm"].shape == (6,)
    assert h["retrain_time_s"].shape == (5,)  # recorded; the time itself is in `make bench`
    # known answer: the exciting motion teaches what the open-loop data could not
    assert h["test_rmse_norm"][-1] < 0.5 * h["test_rmse_norm"][0]
    # the once-built expression evaluated with the last parameters is the new GP
    Z = test.X[:10]
    got = np.vstack([np.asarray(solver_like(zz, ps[-1])).ravel() for zz in Z])
    # (equal up to the rounding of the GP's sums, see mean_rounding_bound)
    assert np.all(np.abs(got - learner.law.numpy(Z)) <= mean_rounding_bound(learner.law.data, Z))
    assert learner.law.function() is law0.function()
    # the points added lie on the motion (deflections z = q - theta of observed samples) ...
    added_X, added_Y = learner.law.data.X[10:], learner.law.data.Y[10:]
    Zm = motion.x[:, :2] - motion.x[:, 2:4]
    assert all(np.any(np.all(Zm == x, axis=1)) for x in added_X)
    # ... and their labels are the true elastic torque there (exact on the Euler plant)
    psi = robot.law.numpy(added_X)
    tol = LABEL_RTOL * np.abs(psi).max()
    np.testing.assert_allclose(added_Y, psi, rtol=0, atol=tol)
    assert learner.next_time() is None and learner.maybe_retrain(10.0) is None


@pytest.mark.parametrize("selection", ["recent", "random"])
def test_selection_rules(robot, setting, selection):
    gp, motion, _, dt = setting
    cfg = OnlineConfig(
        enabled=True,
        retrains=1,
        points_per_retrain=5,
        start=0.2,
        period=0.1,
        selection=selection,
        max_points=40,
    )
    learner = OnlineLearner(gp, cfg, robot, dt, np.random.default_rng(1))
    n_obs = 200
    for k in range(n_obs):
        learner.observe(motion.x[k], motion.tau[k], motion.x[k + 1])
        learner.maybe_retrain((k + 1) * dt)
    added = learner.law.data.X[10:]
    Zm = motion.x[:n_obs, :2] - motion.x[:n_obs, 2:4]
    rows = sorted(int(np.flatnonzero(np.all(Zm == x, axis=1))[0]) for x in added)
    assert learner.retrains_done == 1
    most_recent = list(range(n_obs - 5, n_obs))
    if selection == "recent":
        # due at t = 0.2 s, i.e. after 200 observations: the last five of them
        assert rows == most_recent
    else:
        assert rows != most_recent  # drawn from all candidates, not the latest ones

        def replay(seed):
            other = OnlineLearner(gp, cfg, robot, dt, np.random.default_rng(seed))
            for k in range(n_obs):
                other.observe(motion.x[k], motion.tau[k], motion.x[k + 1])
                other.maybe_retrain((k + 1) * dt)
            return other.law.data.X

        np.testing.assert_array_equal(replay(1), learner.law.data.X)  # seeded
        # another seed draws other rows (the draw depends on the rng, not fixed)
        rows2 = sorted(int(np.flatnonzero(np.all(Zm == x, axis=1))[0]) for x in replay(2)[10:])
        assert rows2 != rows
        assert "test_rmse" not in learner.history()  # no test set given


def test_waits_for_candidates_and_checks_its_budget(robot, setting):
    gp, motion, _, dt = setting
    cfg = OnlineConfig(
        enabled=True, retrains=2, points_per_retrain=10, start=0.0, period=0.01, max_points=40
    )
    learner = OnlineLearner(gp, cfg, robot, dt, np.random.default_rng(0))
    assert learner.maybe_retrain(0.0) is None  # due, but nothing observed yet
    for k in range(9):
        learner.observe(motion.x[k], motion.tau[k], motion.x[k + 1])
    assert learner.maybe_retrain(0.009) is None  # 9 < 10 candidates
    learner.observe(motion.x[9], motion.tau[9], motion.x[10])
    assert learner.maybe_retrain(0.010) is not None
    bad = np.full(8, np.nan)
    learner.observe(bad, np.zeros(2), bad)  # non-finite samples are dropped
    assert learner.n_candidates == 0
    with pytest.raises(ValueError, match="needs 210 GP slots"):
        OnlineLearner(
            gp,
            dataclasses.replace(cfg, retrains=20, max_points=200),
            robot,
            dt,
            np.random.default_rng(0),
        )


def test_hyperparameter_reoptimisation_online(robot, setting):
    gp, motion, test, dt = setting
    cfg = OnlineConfig(
        enabled=True,
        retrains=2,
        points_per_retrain=10,
        start=0.2,
        period=0.2,
        optimize_hyperparameters=True,
        max_points=40,
    )
    learner = OnlineLearner(gp, cfg, robot, dt, np.random.default_rng(0), test=test)
    ps = run(learner, motion, dt)
    assert len(ps) == 2 and all(q.size == learner.law.n_params for q in ps)
    assert not np.allclose(learner.law.data.lengthscales, gp.data.lengthscales)


def test_make_online_learner_from_an_experiment_config(tmp_path, robot, setting):
    from flexjoint.config import ConfigError, load
    from flexjoint.learning.loading import load_law, make_online_learner
    from flexjoint.learning.models import write_model

    gp, motion, test, dt = setting
    write_model(
        tmp_path / "m.h5",
        {"gp_full": gp},
        evaluation={"test_X": test.X, "test_psi_true": test.psi_true},
    )
    exp = tmp_path / "online.yaml"
    exp.write_text("""
name: online_tiny
case: {q_start: [0, 0], q_goal: [0.1, 0.1]}
scenario:
  name: online_gp
  predictor: {law: gp, model: m.h5}
  online: {enabled: true, retrains: 2, points_per_retrain: 5, start: 0.01, period: 0.01,
           max_points: 30}
sim: {duration: 0.05}
""")
    cfg = load(exp)
    law = load_law(cfg.resolve_path("m.h5"), "gp", max_points=30)
    learner = make_online_learner(cfg, robot, law)
    assert learner.law is law  # the solver built on ``law`` takes the learner's parameters
    run(learner, motion, dt)
    log = learner.log()
    assert log["retrains_done"] == 2 and log["selection"] == "spread"
    assert log["test_rmse"].shape == (3, 2) and log["n_test"] == len(test)
    np.testing.assert_array_equal(log["dataset_size"], [10, 15, 20])
    assert log["final_X"].shape == (20, 2)
    # the initial law evaluated with the learner's parameters is the learner's GP
    p = learner.law.params()
    np.testing.assert_allclose(
        law.numpy_with(test.X, p),
        learner.law.numpy(test.X),
        rtol=0,
        atol=1e-9 * np.abs(test.psi_true).max(),
    )
    with pytest.raises(ValueError, match="max_points"):
        make_online_learner(cfg, robot, load_law(cfg.resolve_path("m.h5"), "gp"))
    small = load(exp, ["scenario.online.retrains=5"])
    with pytest.raises(ConfigError, match="scenario.online.max_points"):
        make_online_learner(small, robot, law)


def test_window_labels_from_positions_are_exact_on_the_euler_plant():
    """The known answer of label_window: on an Euler plant the triangle-weighted second
    difference of the motor angle equals the c-weighted mean of the true psi (to rounding),
    paired with the c-weighted mean deflection; a linear law makes it psi(mean z)."""
    from flexjoint.learning.online import OnlineLearner
    from flexjoint.model import build_robot
    from flexjoint.model.integrators import discretize

    robot = build_robot()
    F = discretize(robot.dynamics(), 1e-3, "euler")
    w = 5
    lrn = OnlineLearner.__new__(OnlineLearner)  # only the labelling state is needed
    lrn.n, lrn.dt, lrn.window, lrn._recent = 2, 1e-3, w, []
    lrn._B = np.asarray(robot.params.motor_inertia, dtype=float)
    lrn._D = np.asarray(robot.params.damping_motor, dtype=float)
    j = np.arange(2 * w)
    lrn._tri = np.minimum(j + 1, 2 * w - 1 - j) / float(w * w)
    lrn._Z, lrn._Y, lrn._t = [], [], []
    x = robot.rest_state([0.3, -0.2])
    X, T = [x], []
    for k in range(2 * w):
        tau = robot.gravity([0.3, -0.2]) + 5.0 * np.sin(0.01 * k + np.array([0.0, 1.0]))
        x_next = np.asarray(F(x, tau, [])).ravel()
        lrn.observe(x, tau, x_next)
        X.append(x_next)
        T.append(tau)
        x = x_next
    assert len(lrn._Z) == 1  # one label once 2w steps are in
    Xa = np.array(X)
    z = Xa[:-1, :2] - Xa[:-1, 2:4]
    want_psi = lrn._tri @ robot.law.numpy(z)
    np.testing.assert_allclose(lrn._Y[0], want_psi, atol=1e-7)  # rounding of / (w dt)^2
    np.testing.assert_allclose(lrn._Z[0], lrn._tri @ z, atol=1e-15)


def test_background_retrain_is_deterministic_and_delayed(configs_dir, model_and_data):
    """retrain_delay: the worker's model takes effect exactly `delay` steps after the step
    whose data it learned from (the loop waits for it there if need be), so two runs give
    the same numbers, and the hand-over steps are those of the in-loop retrain + delay."""
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    model, _, _ = model_and_data  # a 12-point GP of the test session (no study files)
    base = configs_dir / "experiments/case2_online_gp.yaml"
    sets = [
        "sim.duration=0.35",
        f"scenario.predictor.model={model}",
        "scenario.online.max_points=112",
    ]
    sync = run(load(base, sets))
    switch = sys.getswitchinterval()
    a = run(load(base, [*sets, "scenario.online.retrain_delay=3"]))
    assert sys.getswitchinterval() == switch  # (shortened while the worker runs, restored)
    b = run(load(base, [*sets, "scenario.online.retrain_delay=3"]))
    np.testing.assert_array_equal(a.trajectory.q, b.trajectory.q)
    np.testing.assert_array_equal(a.learning["t_retrain"], sync.learning["t_retrain"])
    assert a.learning["loop_time_s"].shape == (a.trajectory.tau.shape[0],)
    assert np.all(np.isfinite(a.trajectory.tau)) and a.metrics["n_solver_fail"] == 0


def _delayed_sets(model_and_data, *more: str) -> list[str]:
    """--set items of a 0.3 s case-2 online run from the session's 12-point GP with the
    retrains taken up 3 steps after they start (off the control path)."""
    model, _, _ = model_and_data
    return [
        "sim.duration=0.3",
        f"scenario.predictor.model={model}",
        "scenario.online.max_points=112",
        *more,
        "scenario.online.retrain_delay=3",
    ]


def test_a_retrain_process_counts_only_its_wait_for_the_reply(setting, robot):
    """``_Retrain.waited`` (stop 42): the seconds ``result()`` waited for the child's reply
    only (the hand-over's wait for a late helper); a reply already in the pipe is read and
    unpickled, the loop's own work, with next to no wait."""
    import time

    retrain = OnlineLearner._retrain  # (the child's class is patched: call the original)

    def slow(self, *args, **kwargs):  # (the child's: 80 ms a retrain)
        time.sleep(0.08)
        return retrain(self, *args, **kwargs)

    slow.__name__ = "_retrain"  # (the process runs its learner's _retrain only)
    lrn, worker = _worker_with(slow, setting, robot)
    with worker:
        fut = lrn.start_retrain(1.0, worker.submit)
        fut.result()
        assert 0.05 < fut.waited < 5.0  # (most of the child's 80 ms; not a timing bound)
        lrn.finish_retrain(fut)
        assert lrn.handover_wait == fut.waited
        motion = setting[1]
        for k in range(20, 30):  # candidates for a second retrain
            lrn.observe(motion.x[k], motion.tau[k], motion.x[k + 1])
        fut = lrn.start_retrain(2.0, worker.submit)
        fut.advance()  # (its message packed, then sent: as the loop's steps do)
        fut.advance()
        time.sleep(0.5)  # the reply comes meanwhile
        fut.result()
        assert fut.waited < 0.02  # (read at once: a few microseconds of poll)


@pytest.mark.parametrize("worker", ["thread", "process"])
def test_a_late_retrain_is_waited_for_and_the_wait_recorded(
    configs_dir, model_and_data, monkeypatch, worker
):
    """A hand-over whose retrain is not done waits for it, and the wait is recorded at its
    step (/learning/handover_wait_s, since stop 42: the bench names such a step over the
    period the late helper's); a retrain done in time is taken without a wait (0). Each
    retrain slowed by 30 ms (patched before the child's fork: it runs there too), taken up 3
    steps (unpaced: well under a millisecond) after it starts."""
    import functools
    import time

    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    retrain = OnlineLearner._retrain

    @functools.wraps(retrain)  # (its name: the process runs its learner's _retrain only)
    def slow(self, *args, **kwargs):
        time.sleep(0.03)
        return retrain(self, *args, **kwargs)

    base = configs_dir / "experiments/case2_online_gp.yaml"
    sets = _delayed_sets(model_and_data, f"scenario.online.retrain_worker={worker}")
    quick = run(load(base, sets))
    monkeypatch.setattr(OnlineLearner, "_retrain", slow)
    late = run(load(base, sets))
    for res in (quick, late):
        wait = res.learning["handover_wait_s"]
        assert wait.shape == (res.trajectory.tau.shape[0],) and np.all(wait >= 0)
    waited = np.flatnonzero(late.learning["handover_wait_s"] > 0)
    assert waited.size == late.learning["retrains_done"] >= 3  # every hand-over waited
    assert np.all(late.learning["handover_wait_s"][waited] > 0.02)  # (most of the 30 ms)
    # (not timing-bound: at most that the quick run's waits are far shorter)
    assert quick.learning["handover_wait_s"].max() < 0.02
    np.testing.assert_array_equal(late.trajectory.q, quick.trajectory.q)  # the same numbers


@pytest.mark.parametrize("selection", ["spread", "random", "variance"])
def test_a_retrain_process_gives_the_threads_numbers(configs_dir, model_and_data, selection):
    """retrain_worker: process: the retrains in a forked child (its mirror of the learner,
    the random generator's state sent with each retrain and taken back) give the closed loop,
    the retrain record and the final data of the worker thread bit for bit; "random" draws
    from the generator, "variance" reads the mirror's GP."""
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments/case2_online_gp.yaml"
    sets = _delayed_sets(model_and_data, f"scenario.online.selection={selection}")
    thread = run(load(base, sets))
    proc = run(load(base, [*sets, "scenario.online.retrain_worker=process"]))
    assert thread.learning["retrains_done"] >= 3  # (enough retrains to compare)
    assert (thread.learning["retrain_worker"], proc.learning["retrain_worker"]) == (
        "thread",
        "process",
    )
    np.testing.assert_array_equal(proc.trajectory.q, thread.trajectory.q)
    np.testing.assert_array_equal(proc.trajectory.tau, thread.trajectory.tau)
    for key in ("t_retrain", "candidates", "dataset_size", "test_rmse", "final_X", "final_Y"):
        np.testing.assert_array_equal(proc.learning[key], thread.learning[key], err_msg=key)


def _worker_with(retrain, setting, robot):
    """(a learner with 20 candidates, a RetrainProcess whose child runs ``retrain`` as its
    ``_retrain``: patched before the fork, restored in this process after it)."""
    from flexjoint.learning.retrain_process import RetrainProcess

    gp, motion, _, dt = setting
    cfg = OnlineConfig(enabled=True, retrains=3, points_per_retrain=5, max_points=30)
    lrn = OnlineLearner(gp, cfg, robot, dt, np.random.default_rng(0))
    for k in range(20):
        lrn.observe(motion.x[k], motion.tau[k], motion.x[k + 1])
    mp = pytest.MonkeyPatch()
    mp.setattr(OnlineLearner, "_retrain", retrain)
    try:
        return lrn, RetrainProcess(lrn)
    finally:
        mp.undo()


def test_a_retrain_process_raises_the_childs_error_and_stops(setting, robot):
    """An exception in the child's retrain is raised by the future's result() in the parent
    (same type and message); closing stops the child."""

    def _retrain(self, end, set_point=None):  # the child's copy of the method (forked)
        raise np.linalg.LinAlgError(f"not positive definite at {end}")

    lrn, worker = _worker_with(_retrain, setting, robot)
    with worker:
        with pytest.raises(ValueError, match="its learner's _retrain"):
            worker.submit(lambda end, sp=None: None, 20)
        fut = lrn.start_retrain(1.0, worker.submit)
        with pytest.raises(np.linalg.LinAlgError, match="not positive definite at 20"):
            fut.result()
        proc = worker._proc
    assert worker._proc is None and not proc.is_alive()


def test_no_retrain_process_where_none_may_be_made(configs_dir, model_and_data, monkeypatch):
    """Where no child process may be made (a daemonic Dask worker), retrain_worker: process
    retrains on the thread: the same numbers."""
    from flexjoint.config import load
    from flexjoint.experiments.simulate import run
    from flexjoint.learning import retrain_process

    model, _, _ = model_and_data
    base = configs_dir / "experiments/case2_online_gp.yaml"
    sets = [
        "sim.duration=0.2",
        f"scenario.predictor.model={model}",
        "scenario.online.max_points=112",
        "scenario.online.retrain_delay=3",
    ]
    thread = run(load(base, sets))
    made = []
    monkeypatch.setattr(retrain_process, "can_fork", lambda: False)
    monkeypatch.setattr(retrain_process.RetrainProcess, "__init__", lambda *a: made.append(a))
    proc = run(load(base, [*sets, "scenario.online.retrain_worker=process"]))
    assert not made and proc.learning["retrain_worker"] == "thread"
    np.testing.assert_array_equal(proc.trajectory.q, thread.trajectory.q)


def _same_retrain(a: tuple, b: tuple) -> None:
    """Two results of OnlineLearner._retrain equal bit for bit (parameters, data, set point)."""
    for i in (1, 2, 3):  # X_new, Y_new, p
        np.testing.assert_array_equal(a[i], b[i])
    assert a[6] == b[6]  # end


@pytest.mark.parametrize("how", ["killed", "hung"])
def test_a_retrain_process_that_ends_or_hangs_leaves_the_retrains_to_a_thread(
    setting, robot, monkeypatch, how
):
    """The child killed with a retrain pending, or hung (no answer within REPLY_TIMEOUT: it
    is terminated): that retrain runs in this process, with the numbers the child would have
    given (the learner's generator is at its submission state), the next one on a thread,
    and the learner says so (retrain_worker, retrain_worker_error)."""
    import signal
    import time

    from flexjoint.io import child

    def _retrain(self, end, set_point=None):  # the child's copy (forked): a retrain that
        time.sleep(60)  # never ends by itself

    monkeypatch.setattr(child, "REPLY_TIMEOUT", 0.5)
    lrn, worker = _worker_with(_retrain, setting, robot)
    twin, _ = _worker_with(OnlineLearner._retrain, setting, robot)  # (its child unused)
    _.close()
    with worker:
        fut = lrn.start_retrain(1.0, worker.submit)
        if how == "killed":
            worker._proc.kill()
            worker._proc.join(2.0)
            for _ in range(3):  # the loop's steps before the model's: the pipe's EOF seen
                fut.advance()
        t0 = time.perf_counter()
        got = fut.result()
        _same_retrain(got, twin._retrain(20))
        if how == "hung":
            assert 0.5 <= time.perf_counter() - t0 < 5.0
            assert fut.waited >= 0.5  # (the hung child's wait: a late helper's, stop 42)
        why = (
            f"the retrain process ended (exit code {-signal.SIGKILL})"
            if how == "killed"
            else "the retrain process did not answer within 0.5 s (terminated)"
        )
        assert lrn.retrain_worker == "process, then thread"
        assert lrn.retrain_worker_error == f"{why}; the retrains went on on a thread"
        assert worker._proc is None
        lrn.finish_retrain(fut)
        twin._take(twin._retrain(20), 1.0)
        for k in range(20, 30):
            for L in (lrn, twin):
                L.observe(setting[1].x[k], setting[1].tau[k], setting[1].x[k + 1])
        nxt = lrn.start_retrain(2.0, worker.submit)
        assert nxt is not None and not isinstance(nxt, type(fut))  # a thread's future
        _same_retrain(nxt.result(), twin._retrain(len(twin._Z)))
    assert lrn.log()["retrain_worker_error"].startswith(why)


def test_a_run_whose_retrain_process_dies_ends_with_the_threads_numbers(
    configs_dir, model_and_data, monkeypatch
):
    """The retrain process exits at its third retrain mid-run: the run goes on, its closed
    loop and retrains equal the thread's bit for bit, and the result says what happened."""
    import os

    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments/case2_online_gp.yaml"
    sets = _delayed_sets(model_and_data)
    thread = run(load(base, sets))
    real = OnlineLearner._retrain
    parent = os.getpid()
    calls = []

    def _retrain(self, end, set_point=None):  # (the name the process checks)
        if os.getpid() != parent:  # (the child's own copy of the list counts its retrains)
            calls.append(1)
            if len(calls) == 3:
                os._exit(3)
        return real(self, end, set_point)

    monkeypatch.setattr(OnlineLearner, "_retrain", _retrain)
    proc = run(load(base, [*sets, "scenario.online.retrain_worker=process"]))
    assert thread.learning["retrains_done"] >= 4
    assert proc.learning["retrain_worker"] == "process, then thread"
    assert proc.learning["retrain_worker_error"] == (
        "the retrain process ended (exit code 3); the retrains went on on a thread"
    )
    np.testing.assert_array_equal(proc.trajectory.q, thread.trajectory.q)
    for key in ("t_retrain", "dataset_size", "final_X"):
        np.testing.assert_array_equal(proc.learning[key], thread.learning[key], err_msg=key)


def test_a_retrain_and_a_refresh_process_together(configs_dir, model_and_data):
    """Both worker processes in one run (the retrain process forked first, the background
    refresh's at the controller's reset): online retrains with zero-order back-offs give the
    numbers of the two threads bit for bit."""
    from conftest import assert_same_loop, loop_variant_sets

    from flexjoint.config import load
    from flexjoint.experiments.simulate import run

    base = configs_dir / "experiments/case1_nominal.yaml"
    sets = [
        *loop_variant_sets("online", configs_dir, model_and_data[0]),
        "scenario.online.retrain_delay=3",
        "mpc.split_phases=true",
        "mpc.prepare_every_step=true",
        "mpc.background_refresh=7",
    ]
    threads = run(load(base, sets))
    procs = run(
        load(
            base, [*sets, "scenario.online.retrain_worker=process", "mpc.background_worker=process"]
        )
    )
    assert procs.learning["retrain_worker"] == "process" and procs.learning["retrains_done"] >= 3
    assert_same_loop(threads, procs)


def test_retrain_worker_needs_a_retrain_delay(configs_dir):
    """retrain_worker without retrain_delay (the retrains in the loop): refused, naming both
    fields; with an unknown worker: refused, naming what is allowed."""
    from flexjoint.config import ConfigError, load

    base = configs_dir / "experiments/case2_online_gp.yaml"
    with pytest.raises(ConfigError, match="retrain_worker.*needs retrain_delay"):
        load(base, ["scenario.online.retrain_worker=process"])
    with pytest.raises(ConfigError, match="retrain_worker.*thread.*process"):
        load(base, ["scenario.online.retrain_delay=3", "scenario.online.retrain_worker=fork"])


def test_a_steps_label_is_motor_labels_bit_for_bit(setting, robot):
    """OnlineLearner.label (one pair, in the loop every step) gives what motor_labels gives
    for the same samples, bit for bit, on a moving robot."""
    from flexjoint.learning.dataset import motor_labels

    gp, motion, _, dt = setting
    lrn = OnlineLearner(gp, OnlineConfig(enabled=True), robot, dt, np.random.default_rng(0))
    B, D = robot.params.motor_inertia, robot.params.damping_motor
    Z, Y = motor_labels(motion.x, motion.tau, dt, B, D)
    for k in range(0, motion.tau.shape[0], 7):
        z, y = lrn.label(motion.x[k], motion.tau[k], motion.x[k + 1])
        np.testing.assert_array_equal(z, Z[k])
        np.testing.assert_array_equal(y, Y[k])


def test_a_retrain_process_reply_is_taken_in_ahead_a_stage_a_step(setting, robot, monkeypatch):
    """advance() (once a step before the model's step) first sends the retrain (packed in
    one call, written to the pipe in the next: nothing is sent at the submission), then
    reads the reply's bytes, unpickles them and builds the law, one stage per call, once
    the reply has come; result() then only adopts it (no wait on the pipe), with the
    numbers a wait would give."""
    import time

    from flexjoint.learning import retrain_process

    lrn, worker = _worker_with(OnlineLearner._retrain, setting, robot)
    twin, other = _worker_with(OnlineLearner._retrain, setting, robot)
    other.close()
    with worker:
        fut = lrn.start_retrain(1.0, worker.submit)
        assert isinstance(fut._out, tuple)  # (the submission: the message's parts only)
        fut.advance()
        assert isinstance(fut._out, bytes)  # packed
        fut.advance()
        assert fut._out is None and fut._stage == 0  # written to the pipe
        t_end = time.monotonic() + 10.0
        while not worker._readable() and time.monotonic() < t_end:
            fut.advance()  # (nothing until the reply has come)
            time.sleep(0.001)
        assert fut._stage == 0
        for stage in (1, 2):
            fut.advance()
            assert fut._stage == stage
        fut.advance()
        assert fut._result is not None

        def no_wait(*a, **k):
            raise AssertionError("result() waited on the pipe")

        monkeypatch.setattr(retrain_process, "receive", no_wait)
        _same_retrain(fut.result(), twin._retrain(20))


def _online_problem(configs_dir, model):
    """(robot, the predictor's GP law, the problem) of the online scenario with ``model``,
    nothing compiled."""
    from flexjoint.config import load
    from flexjoint.experiments.simulate import _build

    cfg = load(
        configs_dir / "experiments" / "case1_nominal.yaml",
        [f"scenario={configs_dir / 'scenarios' / 'online_gp.yaml'}",
         f"scenario.predictor.model={model}"],
    )  # fmt: skip
    robot, law, prob, _ = _build(cfg, None, None, solver=False)
    return robot, law, prob


def test_the_worker_set_point_is_the_equilibrium_of_the_retrained_gp(
    configs_dir, model_and_data, monkeypatch
):
    """Problem.set_point_solver (the set point a retrain worker computes, numpy only): Newton
    with a batched forward-difference Jacobian, the equilibrium of the GP packed in p to
    SET_POINT_TOL of the CasADi-based solve the loop uses (robot.theta_d), for the model's
    own parameters and for perturbed ones (a retrain's), without scipy's root finder; where
    Newton does not get there (no iterations allowed) hybr gives it, within the same."""
    import scipy.optimize

    from flexjoint.model import equilibrium

    SET_POINT_TOL = 1e-9  # [rad] both within 1e-6 of the torque's scale in residual, a GP's
    # rounding floor 1e-10-1e-8 Nm at a stiffness of ~1e3 Nm/rad: 1e-11-1e-13 rad apart
    robot, law, prob = _online_problem(configs_dir, model_and_data[0])
    solve = prob.set_point_solver()
    p0 = law.params()
    rng = np.random.default_rng(3)
    ps = (p0, p0 * (1.0 + 1e-5 * rng.standard_normal(p0.size)))  # (1e-3: no equilibrium near)
    want = [robot.theta_d(prob.q_d, law, p) for p in ps]  # (the loop's solve: CasADi + hybr)
    roots = []
    root = scipy.optimize.root
    monkeypatch.setattr(scipy.optimize, "root", lambda *a, **k: roots.append(1) or root(*a, **k))
    for p, w in zip(ps, want):
        np.testing.assert_allclose(solve(p), w, rtol=0, atol=SET_POINT_TOL)
    assert not roots  # (Newton got there: no hybr)
    monkeypatch.setattr(equilibrium, "NEWTON_STEPS", 0)
    np.testing.assert_allclose(solve(ps[1]), want[1], rtol=0, atol=SET_POINT_TOL)
    assert roots


def test_a_stalled_set_point_newton_leaves_it_to_hybr(configs_dir, model_and_data):
    """Where Newton stalls far from the root (here a law 50 atan(s (z - root)), started 2 / s
    from it, where Newton overshoots), the worker's set point is hybr's: the root, not None."""

    robot, law, prob = _online_problem(configs_dir, model_and_data[0])
    target = -robot.gravity(prob.q_d)
    z0 = prob.q_d - prob.theta_d
    s = 50.0  # [1/rad]
    root = z0 + 2.0 / s  # (atan's Newton overshoots from over 1.39 / s away)
    law.numpy_with = lambda z, p: target + 50.0 * np.arctan(s * (np.atleast_2d(z) - root))
    theta_d = prob.set_point_solver()(law.params())
    assert theta_d is not None
    np.testing.assert_allclose(theta_d, prob.q_d - root, rtol=0, atol=1e-9)
