"""Closed loop: the true plant driven by the NMPC (optionally with an online learner).

:func:`run` builds everything from a validated :class:`flexjoint.config.Config` (the loop
itself: :mod:`flexjoint.experiments.loop`) and returns a
:class:`~flexjoint.experiments.results.RunResult`; it writes nothing. The plant integrates the
true model (``sim.plant_integrator`` with ``sim.plant_substeps`` per control period) and the
controller sees the exact state (no measurement noise in closed loop). BLAS runs on one thread
inside (the NMPC's matrices are small: more threads only add overhead and jitter), whoever
calls it.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from typing import Any

import numpy as np

from ..config import Config
from ..io.priority import resolved_priority
from ..model.laws import law_from_config
from .loop import SimulationError, closed_loop
from .pacing import pinned, resolved_wait
from .results import RunResult, Trajectory, provenance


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


def _run(cfg: Config, progress, law, learner) -> RunResult:
    # the paced loop's wait as it will run (spin_c: its C kernel found or built now, before
    # the clock starts; without one, spin, with the reason in the run's provenance)
    pace, wait_note = resolved_wait(
        (cfg.sim.realtime_wait or "sleep") if cfg.sim.realtime else None
    )
    # sim.pin_threads: from the controller's build on, so that its helpers start on their CPUs
    # (io/affinity.py: pinned only at the loop's start, the rows stalled 6-12x as often)
    # sim.realtime_priority: SCHED_FIFO for the control thread's steps, where it can be set
    priority, priority_note = resolved_priority(cfg.sim.realtime_priority)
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
        X, log, p_history, wall, diverged, standby = closed_loop(
            ctrl,
            plant_step(robot, cfg),
            learner,
            robot.rest_state(q_s),
            steps,
            dt,
            progress,
            sensing,
            pace=pace,
            priority=priority,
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
    if cfg.sim.realtime_priority is not None:  # the SCHED_FIFO priority its steps ran at (0:
        metrics["realtime_priority"] = ran_at = int(log.realtime_priority)  # the normal policy;
        metrics["realtime_helpers"] = int(log.realtime_helpers)  # (raised one below it)
        if priority and not ran_at:  # the note: why)
            priority_note = "SCHED_FIFO refused at the loop's start: ran at the normal policy"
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
    gate = getattr(ctrl, "idle_gate", None)
    if gate is not None:  # an idle worker's pieces started whatever the room, their job
        metrics["n_idle_late_pieces"] = int(gate.late)  # behind its windows (idle_gate.py)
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
        hw = getattr(learner, "handover_waits", None)
        if hw is not None and len(hw):  # (steps,) [s] of it, the hand-overs' waits for a
            learning["handover_wait_s"] = np.asarray(hw)  # retrain not done (worker, process)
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
    if priority_note:  # SCHED_FIFO refused here, or the kernel's real-time throttling on
        prov["realtime_priority_note"] = priority_note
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
