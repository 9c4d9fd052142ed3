"""The closed loop itself (:func:`closed_loop`, run by
:func:`flexjoint.experiments.simulate.run`): measure, control, step the plant, learn, each
step at its sample instant where the loop is paced (:mod:`flexjoint.experiments.pacing`),
the garbage collector off and the retrains off the control path where configured. It
builds nothing and writes nothing: the controller, the plant's step, the learner and the
estimator come built, and the states and the per-step log go back."""

from __future__ import annotations

import contextlib
import gc
import time
from typing import Any

import numpy as np

from ..io.priority import fifo as _fifo
from ..io.priority import helpers_fifo as _helpers_fifo
from .pacing import GIL_SWITCH
from .pacing import switch_interval as _switch_interval
from .pacing import wait_until as _wait_until  # (a module global: tests spy on it)
from .step_log import StepLog, thread_switches


class SimulationError(RuntimeError):
    pass


DIVERGED = 1e6  # |x_i| beyond this (rad, rad/s) or non-finite: the plant left any physical range


def closed_loop(
    ctrl,
    step,
    learner,
    x0: np.ndarray,
    steps: int,
    dt: float,
    progress,
    sensing=None,
    pace: str | None = None,
    priority: int | None = None,
):
    """The loop: measure, control, step the plant, learn. Returns the states X (steps+1, 4n),
    the per-step log, the predictor's parameter history [(first sample, p)], the wall time
    [s], the time the plant diverged (None; else the arrays end before it) [s] and the
    standby time [s] (the first plan, converged before the clock starts). The garbage
    collector is off during the loop (restored after). With ``sensing`` the controller and
    the learner see its estimates, the plant the true state. With ``priority`` (1-99;
    ``sim.realtime_priority``, as :func:`~flexjoint.io.priority.resolved_priority` found it)
    the steps run with this thread at SCHED_FIFO and its helpers, started before, one below
    it (:func:`~flexjoint.io.priority.helpers_fifo`); restored after."""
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
                sensing, pace, pool, set_point, priority,
            )  # fmt: skip
        finally:
            gc.unfreeze()
            if gc_was_on:
                gc.enable()


def _loop(
    ctrl, step, learner, x, xm, X, log, p_history, steps, dt, progress, standby, sensing,
    pace: str | None = None, pool: Any = None, set_point: Any = None,
    priority: int | None = None,
):  # fmt: skip
    """The body of :func:`closed_loop` (with the collector off); xm: the measured state.
    With ``scenario.online.retrain_delay`` the retrains run in ``pool`` (a worker thread or
    process, :func:`~flexjoint.learning.retrain_process.retrain_pool`) with the set-point
    solver ``set_point``."""
    delay = int(getattr(getattr(learner, "cfg", None), "retrain_delay", None) or 0)
    threads = bool(delay) or bool(getattr(ctrl, "uses_worker", False))
    gate = getattr(ctrl, "idle_gate", None)
    with contextlib.ExitStack() as stack:
        if threads:
            stack.enter_context(_switch_interval(GIL_SWITCH))
        if gate is not None:  # an idle worker's: open for good when the loop ends
            stack.callback(gate.release)
        # the steps only: the standby and the helpers' start before at the normal policy
        applied = stack.enter_context(_fifo(priority))
        log.realtime_priority = int(priority) if applied and priority else 0  # (as it ran)
        if applied:  # its helpers one below it (priority inversion through the GIL)
            log.realtime_helpers = stack.enter_context(_helpers_fifo(priority))
        return _steps(
            ctrl, step, learner, x, xm, X, log, p_history, steps, dt, progress, standby, sensing,
            pool=pool, delay=delay, pace=pace, set_point=set_point, gate=gate if pace else None,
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
    pool=None, delay: int = 0, pace: str | None = None, set_point: Any = None, gate: Any = None,
):  # fmt: skip
    """The steps of :func:`_loop`. ``learn_time`` (steps,) [s]: the loop's own time spent on
    learning after each step (observe, and a retrain in the loop or the hand-over of one
    from the worker). With ``pace`` ("sleep", "spin", "spin_c": how it waits; None: unpaced) each
    step starts at its sample instant k dt of the wall clock (``sim.realtime``), as on a
    robot; ``gate``: an idle worker's (mpc.background_worker: idle), opened while it waits."""
    learn_time = np.zeros(steps if learner is not None else 0)
    # the hand-overs' waits for a retrain not yet done (worker or process: within learn_time)
    handover = np.zeros(steps if learner is not None and pool is not None else 0)
    job: Any = None
    job_step = 0
    from ..control.base import finite

    every = max(1, steps // 100)
    split_log = getattr(log, "preparation_time", None)
    bg_log = getattr(log, "background_time", None)
    switches = getattr(log, "context_switches", None)  # (Linux)
    v0 = i0 = 0
    plan0: Any = None  # the first plan: the fixed yardstick of the back-offs per retrain
    t_wall = time.perf_counter()
    for k in range(steps):
        if pace:
            if gate is not None:
                gate.open(t_wall + k * dt)
            _wait_until(t_wall + k * dt, pace)
            if gate is not None:
                gate.close()
        if switches is not None:
            v0, i0 = thread_switches()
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
                learner.handover_waits = handover[:k]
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
                    handover[k] = learner.handover_wait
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
        if switches is not None:  # the iteration's: the step, its preparation, the plant,
            v1, i1 = thread_switches()  # the estimator and the learning (what a bench
            switches[k, 0], switches[k, 1] = v1 - v0, i1 - i0  # row's period holds)
        if learner is not None:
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
        learner.handover_waits = handover
    return X, log, p_history, time.perf_counter() - t_wall, None, standby


__all__ = ["closed_loop", "SimulationError", "DIVERGED"]
