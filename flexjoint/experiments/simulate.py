"""Closed loop: the true plant driven by the NMPC (optionally with an online learner).

:func:`run` builds everything from a validated :class:`flexjoint.config.Config` and returns a
:class:`~flexjoint.experiments.results.RunResult`; it writes nothing. The plant integrates the
true model (``sim.plant_integrator`` with ``sim.plant_substeps`` per control period) and the
controller sees the exact state (no measurement noise in closed loop). BLAS runs on one thread
inside (the NMPC's matrices are small: more threads only add overhead and jitter), whoever
calls it.
"""

from __future__ import annotations

import contextlib
import gc
import hashlib
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..config import Config
from ..model.elastic import law_from_config
from .pacing import GIL_SWITCH, pinned, resolved_wait
from .pacing import switch_interval as _switch_interval
from .pacing import wait_until as _wait_until  # (a module global: tests spy on it)
from .results import RunResult, Trajectory, provenance
from .step_log import StepLog


class SimulationError(RuntimeError):
    pass


DIVERGED = 1e6  # |x_i| beyond this (rad, rad/s) or non-finite: the plant left any physical range


def predictor_law(cfg: Config, robot: Any) -> Any:
    """The elastic law the NMPC's prediction model uses (scenario.predictor)."""
    pred = cfg.scenario.predictor
    if pred is None:
        return robot.law
    if pred.law not in ("gp", "nn"):
        return law_from_config(pred)
    from ..learning.loading import load_law  # learned laws live with the learning code

    assert pred.model is not None  # validated: learned laws name a model file
    path = cfg.resolve_path(pred.model)
    law = load_law(
        path,
        pred.law if pred.structure is None else f"{pred.law}_{pred.structure}",
        n_points=pred.n_points,
        max_points=cfg.scenario.online.max_points
        if cfg.scenario.online.enabled
        else pred.max_points,
        subset_seed=pred.subset_seed,
        sparse=pred.sparse,
    )
    if pred.prior is not None:  # the config's prior must be the one the model learned on
        want = law_from_config(pred.prior)
        if getattr(law, "prior", None) != want:
            raise cfg.error(
                "scenario.predictor.prior",
                f"{want!r} is not the prior the model in {path} was trained with "
                f"({getattr(law, 'prior', None)!r}); set train.prior to it and train again, "
                f"or drop this prior",
            )
    if law.n != robot.n:
        from ..io.h5 import FileFormatError

        raise FileFormatError(
            path, f"the model is for {law.n} joints, the robot (robot.n_links) has {robot.n}"
        )
    return law


def inputs_digest(cfg: Config) -> str:
    """SHA-256 of everything a run depends on: the resolved config and, for a learned
    predictor, the digests its model file stores (training config and dataset config), so that
    a retrained model makes ``reproduce`` run the experiment again."""
    parts = [cfg.text]
    pred = cfg.scenario.predictor
    if pred is not None and pred.model:
        from ..io.h5 import FileFormatError, read_provenance

        try:
            prov = read_provenance(cfg.resolve_path(pred.model), "model")
            parts += [
                str(prov.get("config_digest", "")),
                str(prov.get("dataset_config_digest", "")),
            ]
        except FileFormatError:
            parts.append("missing model")
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def plant_step(robot: Any, cfg: Config) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Step function of the true plant over one control period, as a fast callable."""
    from ..control.functions import Buffered
    from ..model.integrators import discretize

    F = discretize(
        robot.dynamics(), cfg.sim.dt, cfg.sim.plant_integrator, cfg.sim.plant_substeps, name="plant"
    )
    buf = Buffered(F)

    def step(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return buf(x, u)[0].copy()

    return step


def run(
    cfg: Config,
    progress: Callable[[int, int], None] | None = None,
    law: Any = None,
    learner: Any = None,
) -> RunResult:
    """Simulate the closed loop described by cfg (BLAS on one thread).

    progress(k, total) is called every few steps. ``law`` overrides the predictor law (tests,
    fault injection); ``learner`` is an online learner with ``observe`` / ``maybe_retrain``.
    """
    # scipy brings its own OpenBLAS: load it now, since the limit covers only the libraries
    # loaded when it is entered (loaded later, by the GP variance or a retrain, it ran on 2
    # threads and stalled the loop for up to 30 ms on 2 cores)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _run(cfg, progress, law, learner)


def _build(cfg: Config, law: Any, learner: Any, solver: bool = True):
    """Robot, predictor law, controller (or, without ``solver``, only its problem: no
    compilation) and learner of cfg; every config fault as a one-line ConfigError naming the
    file of the field to blame, every model-file fault as a FileFormatError."""
    from ..control import ProblemError, build_controller, build_problem
    from ..model import build_robot

    robot = build_robot(cfg.robot)
    law = predictor_law(cfg, robot) if law is None else law
    q_d = np.asarray(cfg.case.q_goal, dtype=float)
    steps = int(round(cfg.sim.duration / cfg.sim.dt))
    ref = cfg.case if cfg.case.reference is not None else None  # tracking: the case's reference
    ctrl: Any
    try:
        if solver:
            ctrl = build_controller(robot, law, cfg.mpc, cfg.sim.dt, q_d, None, ref, steps)
        else:
            ctrl = build_problem(robot, law, cfg.mpc, cfg.sim.dt, q_d, None, ref, steps)
    except ProblemError as e:  # the set point, the LQR weight: the config's fault
        raise cfg.error(e.field, e.message) from None
    if learner is None and cfg.scenario.online.enabled:
        from ..io.h5 import FileFormatError
        from ..learning.loading import make_online_learner

        try:
            learner = make_online_learner(cfg, robot, law)
        except FileFormatError:
            raise
        except ValueError as e:  # slot budget and initial GP disagree
            raise cfg.error("scenario.online.max_points", str(e)) from None
    return robot, law, ctrl, learner


def preflight(cfg: Config) -> None:
    """Everything ``run`` checks before its first step, without compiling or running: the
    robot, the predictor's model file, the set point, the LQR terminal weight, the online
    learner's slot budget. ``check-config`` calls it; raises ConfigError / FileFormatError."""
    _build(cfg, None, None, solver=False)


def _closed_loop(
    ctrl,
    step,
    learner,
    x0: np.ndarray,
    steps: int,
    dt: float,
    progress,
    sensing=None,
    pace: str | None = None,
):
    """The loop: measure, control, step the plant, learn. Returns the states X (steps+1, 4n),
    the per-step log, the predictor's parameter history [(first sample, p)], the wall time
    [s], the time the plant diverged (None; else the arrays end before it) [s] and the
    standby time [s] (the first plan, converged before the clock starts). The garbage
    collector is off during the loop (restored after). With ``sensing`` the controller and
    the learner see its estimates, the plant the true state."""
    x = x0
    X = np.empty((steps + 1, x0.size))
    split = bool(getattr(ctrl, "split", False))
    thread = bool(getattr(ctrl, "logs_jobs", False))
    log = StepLog(steps, ctrl.prob.n, backoff=ctrl.backoff is not None, split=split, thread=thread)
    X[0] = x
    xm = x if sensing is None else sensing.estimate(x)  # what the controller sees
    from ..learning.retrain_process import retrain_pool

    with contextlib.ExitStack() as stack:
        # the retrain worker first: a process forked now copies only this thread
        pool, set_point = retrain_pool(ctrl, learner, stack)
        stack.callback(ctrl.close)  # its worker threads and process, if any (also when
        ctrl.reset(xm)  # arming fails)
        gc_was_on = gc.isenabled()
        gc.collect()  # (before the standby: a collection walks every object, and the first
        gc.freeze()  # preparation after it ran at twice its time, its caches cold)
        gc.disable()  # no collector pauses inside the loop (reference counting frees the
        # steps' arrays; cycles wait until the loop ends)
        try:
            standby = ctrl.standby(xm)  # the first plan converges before the clock starts
            p_history = [(0, np.array(ctrl.prob.p))]
            return _loop(
                ctrl, step, learner, x, xm, X, log, p_history, steps, dt, progress, standby,
                sensing, pace, pool, set_point,
            )  # fmt: skip
        finally:
            gc.unfreeze()
            if gc_was_on:
                gc.enable()


def _loop(
    ctrl, step, learner, x, xm, X, log, p_history, steps, dt, progress, standby, sensing,
    pace: str | None = None, pool: Any = None, set_point: Any = None,
):  # fmt: skip
    """The body of :func:`_closed_loop` (with the collector off); xm: the measured state.
    With ``scenario.online.retrain_delay`` the retrains run in ``pool`` (a worker thread or
    process, :func:`~flexjoint.learning.retrain_process.retrain_pool`) with the set-point
    solver ``set_point``."""
    delay = int(getattr(getattr(learner, "cfg", None), "retrain_delay", None) or 0)
    threads = bool(delay) or bool(getattr(ctrl, "uses_worker", False))
    with _switch_interval(GIL_SWITCH) if threads else contextlib.nullcontext():
        return _steps(
            ctrl, step, learner, x, xm, X, log, p_history, steps, dt, progress, standby, sensing,
            pool=pool, delay=delay, pace=pace, set_point=set_point,
        )  # fmt: skip


def _apply_model(ctrl, learner, sensing, p, theta_d=None) -> None:
    """A retrained GP takes effect: the controller, the estimator and the variance."""
    ctrl.set_params(p, theta_d)
    if sensing is not None:
        sensing.set_params(p)
    if ctrl.backoff is not None or ctrl.prob.var_weight > 0:
        ctrl.set_variance_model(learner.law)  # the variance follows its data


def _steps(
    ctrl, step, learner, x, xm, X, log, p_history, steps, dt, progress, standby, sensing,
    pool=None, delay: int = 0, pace: str | None = None, set_point: Any = None,
):  # fmt: skip
    """The steps of :func:`_loop`. ``learn_time`` (steps,) [s]: the loop's own time spent on
    learning after each step (observe, and a retrain in the loop or the hand-over of one
    from the worker). With ``pace`` ("sleep", "spin", "spin_c": how it waits; None: unpaced) each
    step starts at its sample instant k dt of the wall clock (``sim.realtime``), as on a
    robot."""
    learn_time = np.zeros(steps if learner is not None else 0)
    job: Any = None
    job_step = 0
    from ..control.base import finite

    every = max(1, steps // 100)
    split_log = getattr(log, "preparation_time", None)
    bg_log = getattr(log, "background_time", None)
    plan0: Any = None  # the first plan: the fixed yardstick of the back-offs per retrain
    t_wall = time.perf_counter()
    for k in range(steps):
        if pace:
            _wait_until(t_wall + k * dt, pace)
        w0, c0 = time.perf_counter(), time.thread_time()
        info = ctrl.step(xm, k)  # k: the step of a tracking reference (a set point ignores it)
        if k == 0 and learner is not None and ctrl.backoff is not None:
            plan0 = (xm.copy(), ctrl.U.copy())
            learner.backoffs = [ctrl.prob.zo_gamma * ctrl.propagate(*plan0)[: ctrl.prob.n]]
        tau = info.tau
        if not finite(tau):  # the controller guarantees this; belt and braces
            raise SimulationError(f"non-finite torque at step {k}")
        if split_log is not None and k + 1 < steps:  # the torque is out: prepare the next
            split_log[k] = ctrl.prepare(k + 1)  # step meanwhile
            if bg_log is not None:
                bg_log[k] = ctrl.background_time
                log.worker_wait[k] = ctrl.worker_wait
        log.cpu_time[k] = time.thread_time() - c0
        log.work_time[k] = time.perf_counter() - w0
        x_next = step(x, tau)
        if not np.abs(x_next).max() <= DIVERGED:  # (NaN fails the comparison too)
            # the plant left any physical range: the run ends here, recorded, not lost
            wall = time.perf_counter() - t_wall
            if learner is not None:
                learner.loop_time = learn_time[:k]
            return X[: k + 1], log.head(k), p_history, wall, (k + 1) * dt, standby
        if sensing is None:
            xm_next = x_next
        else:
            sensing.predict(tau)
            xm_next = sensing.estimate(x_next)
        if learner is not None:
            t_learn = time.perf_counter()
            learner.observe(xm, tau, xm_next)
            p = theta_d = None
            if pool is None:
                p = learner.maybe_retrain((k + 1) * dt)
            else:  # the worker's model takes effect `delay` steps after its data were taken
                if job is not None and k + 1 >= job_step:
                    p, theta_d = learner.finish_retrain(job)
                    job = None
                elif job is not None and hasattr(job, "advance"):  # a retrain process's
                    job.advance()  # reply taken in ahead, a stage a step
                if job is None:
                    job = learner.start_retrain((k + 1) * dt, pool.submit, set_point)
                    job_step = k + 1 + delay
            if p is not None:
                _apply_model(ctrl, learner, sensing, p, theta_d)
                p_history.append((k + 1, np.array(p)))
            learn_time[k] = time.perf_counter() - t_learn
            if p is not None and ctrl.backoff is not None and plan0 is not None:
                # (a record for U3, not the loop's work: outside its learning time)
                S = ctrl.propagate(*plan0)
                learner.backoffs.append(ctrl.prob.zo_gamma * S[: ctrl.prob.n])
        X[k + 1] = x_next
        log.record(k, info)
        x, xm = x_next, xm_next
        if progress is not None and (k % every == 0 or k == steps - 1):
            progress(k + 1, steps)
    if learner is not None:
        learner.loop_time = learn_time
    return X, log, p_history, time.perf_counter() - t_wall, None, standby


def _run(cfg: Config, progress, law, learner) -> RunResult:
    # the paced loop's wait as it will run (spin_c: its C kernel found or built now, before
    # the clock starts; without one, spin, with the reason in the run's provenance)
    pace, wait_note = resolved_wait(
        (cfg.sim.realtime_wait or "sleep") if cfg.sim.realtime else None
    )
    # sim.pin_threads: from the controller's build on, so that its helpers start on their CPUs
    # (io/affinity.py: pinned only at the loop's start, the rows stalled 6-12x as often)
    with pinned(bool(cfg.sim.pin_threads)) as control_cpu:
        robot, law, ctrl, learner = _build(cfg, law, learner)
        q_d = np.asarray(cfg.case.q_goal, dtype=float)
        q_s = np.asarray(cfg.case.q_start, dtype=float)
        dt = cfg.sim.dt
        steps = int(round(cfg.sim.duration / dt))
        sensing = None
        if cfg.sim.sensors is not None:
            from .sensing import Sensing

            sensing = Sensing(cfg.sim, robot, law, np.asarray(ctrl.prob.p), steps, jit=cfg.mpc.jit)
        X, log, p_history, wall, diverged, standby = _closed_loop(
            ctrl,
            plant_step(robot, cfg),
            learner,
            robot.rest_state(q_s),
            steps,
            dt,
            progress,
            sensing,
            pace=pace,
        )
    t = np.arange(X.shape[0]) * dt
    q, theta, qdot, thetadot = robot.layout.split_rows(X)
    traj = Trajectory(
        t=t,
        q=q,
        theta=theta,
        qdot=qdot,
        thetadot=thetadot,
        tau=log.tau,
        tau_mpc=log.tau_mpc,
        q_d=q_d,
        theta_d=robot.theta_d(q_d),
    )
    from .metrics import run_metrics

    z = traj.q - traj.theta
    # the predictor's psi along the run, each sample with the parameters in use at that time
    psi_pred = np.empty_like(z)
    bounds = [k0 for k0, _ in p_history[1:]] + [z.shape[0]]
    for (k0, pk), k1 in zip(p_history, bounds):
        psi_pred[k0:k1] = _law_numpy(law, z[k0:k1], pk)
    metrics = run_metrics(
        t,
        traj.q,
        q_d,
        q_s,
        log.tau,
        log.tau_mpc,
        log.solve_time,
        log.status,
        log.ok,
        wall,
        cfg.sim.settle_tol,
        psi_pred=psi_pred,
        psi_true=robot.law.numpy(z),
    )
    metrics["theta_d_predictor_error"] = float(np.abs(ctrl.prob.theta_d - traj.theta_d).max())
    metrics["standby_time"] = float(standby)  # [s] the first plan's convergence, off the clock
    if cfg.sim.pin_threads:  # the control thread's CPU (-1: one usable CPU, nothing pinned)
        metrics["control_cpu"] = int(control_cpu)
    metrics["status"] = "completed" if diverged is None else "diverged"
    metrics["diverged_at"] = float("nan") if diverged is None else diverged
    # the solvers' own plans against the torque bound, before clipping (NaN: failed steps)
    metrics["max_bound_violation"] = float(np.nanmax(log.bound_violation, initial=-np.inf))
    lim = cfg.mpc.link_limits
    if lim is not None:  # the true plant against the link limits
        over = np.maximum(
            np.asarray(lim.lower)[None, :] - traj.q, traj.q - np.asarray(lim.upper)[None, :]
        ).max(axis=1)
        metrics["link_limit_violation_steps"] = int(np.count_nonzero(over > 0))
        metrics["max_link_limit_violation"] = float(max(over.max(initial=0.0), 0.0))
    if hasattr(log, "preparation_time"):
        pt = log.preparation_time
        ran = pt[pt > 0]
        metrics["preparation_time_p50"] = float(np.median(ran)) if ran.size else float("nan")
        metrics["preparation_time_max"] = float(ran.max()) if ran.size else float("nan")
        # the work of one control period: this step's feedback + the next one's preparation
        work = log.solve_time + pt
        metrics["period_work_max"] = float(work.max()) if work.size else float("nan")
        # preparations that met bad numbers (their steps were solved at the measurement)
        metrics["n_preparation_fail"] = int(getattr(ctrl, "preparation_failures", 0))
    if hasattr(log, "background_time"):  # the refresh thread's jobs (on the second core)
        bg = log.background_time[log.background_time > 0]
        metrics["background_time_p50"] = float(np.median(bg)) if bg.size else float("nan")
        metrics["background_time_max"] = float(bg.max()) if bg.size else float("nan")
    if hasattr(log, "backoff_time"):
        bt = log.backoff_time
        ran = bt[bt > 0]
        metrics["backoff_time_p50"] = float(np.median(ran)) if ran.size else float("nan")
        metrics["backoff_time_max"] = float(ran.max()) if ran.size else float("nan")
    extra_groups: dict[str, Any] = {}
    if sensing is not None:
        extra_groups["estimator"], est_metrics = sensing.results(X, robot.layout)
        metrics.update(est_metrics)
    if ctrl.prob.tracking is not None:
        from .metrics import tracking_results

        ref_group = tracking_results(robot, cfg, ctrl.prob.tracking, traj, log.tau, log.tau_mpc)
        metrics.update(ref_group.pop("metrics"))
        extra_groups["reference"] = ref_group
    learning = learner.log() if learner is not None else {}
    if learner is not None and getattr(learner, "loop_time", None) is not None:
        lt = np.asarray(learner.loop_time)
        learning["loop_time_s"] = lt  # (steps,) [s] the loop's own learning work per step
        metrics["learning_loop_time_max"] = float(lt.max()) if lt.size else 0.0
    if learner is not None:
        learning.update(trajectory_errors(law, z, robot.law.numpy(z), p_history))
        if getattr(learner, "backoffs", None):
            # (R+1, n): the largest back-off of each joint along the FIRST plan, with the GP
            # of each retrain (0: the initial one): what the data take off the tightening
            learning["backoff_first_plan"] = np.array([b.max(axis=1) for b in learner.backoffs])
    prov = _provenance(cfg, law, learner)
    if cfg.sim.realtime and cfg.sim.realtime_wait == "spin_c":  # the wait that ran (and why)
        prov["realtime_wait"] = pace
        if wait_note:
            prov["realtime_wait_note"] = wait_note
    return RunResult(
        name=cfg.name,
        trajectory=traj,
        solver=log.solver_log(ctrl),
        metrics=metrics,
        provenance=prov,
        learning=learning,
        extra={
            "controller": {
                "theta_d_predictor": ctrl.prob.theta_d,
                "tau_g": ctrl.prob.tau_g,
                "S": ctrl.prob.S,
                "K_lqr": ctrl.prob.K_lqr,
            },
            **extra_groups,
        },
    )


def trajectory_errors(law: Any, z: np.ndarray, psi: np.ndarray, p_history: list) -> dict:
    """The prediction error of each model the controller had (the initial one, then after
    each retrain) on the run's whole trajectory: what the controller actually needed.
    z, psi (T, n) deflections and true elastic torques along the run. Returns
    trajectory_rmse (R+1, n) [Nm] and trajectory_rmse_norm (R+1,) [Nm]."""
    rmse = np.vstack(
        [np.sqrt(np.mean((_law_numpy(law, z, p) - psi) ** 2, axis=0)) for _, p in p_history]
    )
    return {"trajectory_rmse": rmse, "trajectory_rmse_norm": np.linalg.norm(rmse, axis=1)}


def _provenance(cfg: Config, law: Any, learner: Any) -> dict[str, Any]:
    prov = provenance(
        cfg.text,
        seed=cfg.sim.seed,
        scenario=cfg.scenario.name,
        case=cfg.case.name,
        solver=cfg.mpc.solver,
        design=cfg.mpc.design,
        plant=cfg.robot.elastic.law,
        source=cfg.source,
        predictor_law=getattr(law, "name", type(law).__name__),
        inputs_digest=inputs_digest(cfg),
    )
    if getattr(law, "n_points", None) is not None:  # learned law: its initial training set
        prov["predictor_points"] = (
            int(law.n_points)
            if learner is None
            else int(learner.log().get("dataset_size", [law.n_points])[0])
        )
    return prov


def _law_numpy(law: Any, z: np.ndarray, p: np.ndarray) -> np.ndarray:
    """psi of the predictor along the run, with the parameters p in use."""
    from ..control.base import NUMERICAL_FAILURES

    try:
        if hasattr(law, "numpy_with"):
            return law.numpy_with(z, p)
        return law.numpy(z)
    except NUMERICAL_FAILURES + (ValueError,):  # a broken learned model must not lose the run
        return np.full_like(z, np.nan)


def simulate(
    cfg: Config,
    out: Any = None,
    progress: Callable[[int, int], None] | None = None,
    force: bool = False,
) -> RunResult:
    """The Python API's closed loop: run ``cfg`` and, only if ``out`` is given, write the
    result file there (atomically). A file of another config there is refused unless
    ``force`` (:class:`flexjoint.experiments.commands.OutputExistsError`, before any work)."""
    from .commands import check_overwrite, run_replace_ok
    from .results import write_run

    if out is not None:
        check_overwrite(out, cfg.digest, force, cfg.text)
    res = run(cfg, progress=progress)
    if out is not None:
        write_run(out, res, replace_ok=run_replace_ok(cfg.digest, force))
    return res


__all__ = ["run", "simulate", "predictor_law", "inputs_digest", "plant_step", "SimulationError"]
