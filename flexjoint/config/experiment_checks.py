"""The experiment config's checks between its sections (:func:`validate_experiment`, run once
by :func:`flexjoint.config.experiment.load` and :meth:`~flexjoint.config.experiment.Config.
with_overrides`) and the weights' matrices (:func:`state_weight`, :func:`input_weight`).
Moved out of :mod:`.experiment` at stop 39: the same checks, in the same order (the first
problem found is the one reported)."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from .mpc import validate_mpc
from .mpc_parts import StateWeights
from .reference import reference_case, resolve_reference
from .robot import resolve_law, validate_robot
from .schema import Context, broadcast, weight_matrix

if TYPE_CHECKING:
    from .experiment import Config

MAX_STEPS = 2_000_000  # control steps of one run (600 s at 0.3 ms): the trajectory fits memory
BYTES_PER_STEP_AND_LINK = 80  # states, torques and the per-step solver log, per link


def state_weight(Q: Any, n: int, ctx: Context | None = None, path: str = "") -> np.ndarray:
    """The 4n x 4n state weight of a ``StateWeights`` block form, a diagonal or a matrix."""
    if isinstance(Q, StateWeights):
        return np.diag(Q.diagonal())
    return weight_matrix(Q, 4 * n, ctx, path)


def input_weight(R: Any, n: int, ctx: Context | None = None, path: str = "") -> np.ndarray:
    """The n x n (positive definite) input weight of a diagonal or a matrix."""
    return weight_matrix(R, n, ctx, path, definite=True)


def validate_experiment(cfg: Config, ctx: Context, case_keys: set | None = None) -> Config:
    """The checks of a whole experiment once its sections are parsed: each section's own
    (robot, mpc, case, scenario broadcast to n links) and the rules between sections (the
    predictor and the online learning, the solver and the QP, the horizon, the prediction
    interval and the control period, the run's length). Returns the config with its sections
    resolved; the first problem raises ConfigError (``ctx`` names its file or --set item).
    ``case_keys``: the keys the case section gave (a reference's own defaults)."""
    n = cfg.robot.n_links
    robot = validate_robot(cfg.robot, ctx)
    mpc = broadcast(cfg.mpc, n, ctx, "mpc")
    case = broadcast(cfg.case, n, ctx, "case")
    if case.reference is not None:
        case = dataclasses.replace(case, reference=resolve_reference(case.reference, n, ctx))
        case = reference_case(case, robot, case_keys or set(), ctx)
    scenario = broadcast(cfg.scenario, n, ctx, "scenario")
    if scenario.online.retrain_worker is not None and scenario.online.retrain_delay is None:
        raise ctx.error(
            "scenario.online.retrain_worker",
            "where the retrains run off the control path: needs retrain_delay",
            other="scenario.online.retrain_delay",
        )
    state_weight(mpc.lqr.Q, n, ctx, "mpc.lqr.Q")
    input_weight(mpc.lqr.R, n, ctx, "mpc.lqr.R")
    pred = scenario.predictor
    if pred is not None:
        pred = resolve_law(pred, n, ctx, "scenario.predictor")
        if pred.prior is not None:
            if pred.law != "gp":
                raise ctx.error(
                    "scenario.predictor.prior",
                    "only law gp takes a prior (its residual is learned)",
                )
            pred = dataclasses.replace(
                pred, prior=resolve_law(pred.prior, n, ctx, "scenario.predictor.prior")
            )
        scenario = dataclasses.replace(scenario, predictor=pred)
    if pred is not None and pred.law in ("gp", "nn"):
        if not pred.model:
            raise ctx.error("scenario.predictor.model", f"law {pred.law} needs a model file")
        if pred.subset_seed is not None and pred.n_points is None:
            raise ctx.error("scenario.predictor.subset_seed", "needs n_points (how many to draw)")
        if pred.n_points == 0 and pred.prior is None:
            raise ctx.error(
                "scenario.predictor.n_points",
                "0 points needs a prior (the GP alone would predict zero)",
            )
    elif pred is not None and pred.model is not None:
        raise ctx.error("scenario.predictor.model", "only laws gp and nn take a model file")
    if pred is not None and pred.sparse is not None and scenario.online.enabled:
        raise ctx.error(
            "scenario.predictor.sparse",
            "not with online learning (a retrain would refit a plain GP on the pseudo-labels)",
            other="scenario.online.enabled",
        )
    if pred is not None and pred.law != "gp":
        for key in ("n_points", "subset_seed", "max_points", "sparse", "structure"):
            if getattr(pred, key) is not None:
                raise ctx.error(f"scenario.predictor.{key}", "only law gp takes it")
    if scenario.online.enabled and (pred is None or pred.law != "gp"):
        raise ctx.error("scenario.online.enabled", "online learning needs predictor law gp")
    if mpc.solver == "rti" and mpc.qp_solver != "daqp" and mpc.hessian_refresh > 1:
        raise ctx.error(
            "mpc.hessian_refresh",
            f"must be 1 with qp_solver {mpc.qp_solver} (the fixed-Hessian steps need daqp)",
            other="mpc.qp_solver",
        )
    validate_mpc(mpc, case, pred, ctx)
    sim = cfg.sim
    dt_pred = mpc.dt_pred if mpc.dt_pred is not None else sim.dt
    if dt_pred < sim.dt * (1 - 1e-9):
        raise ctx.error(
            "mpc.dt_pred", f"must be >= the control period sim.dt = {sim.dt:g} s", other="sim.dt"
        )
    if sim.realtime_wait is not None and not sim.realtime:
        raise ctx.error(
            "sim.realtime_wait", "needs a paced loop (sim.realtime: true)", other="sim.realtime"
        )
    if mpc.background_worker == "idle" and not sim.realtime:
        raise ctx.error(
            "mpc.background_worker",
            "idle runs the jobs while the loop waits for its sample instants: needs a paced "
            "loop (sim.realtime: true)",
            other="sim.realtime",
        )
    if mpc.horizon * dt_pred > sim.duration + 1e-12:
        raise ctx.error(
            "mpc.horizon",
            f"horizon {mpc.horizon} x {dt_pred:g} s is longer than "
            f"the run (sim.duration = {sim.duration:g} s)",
            other="sim.duration",
        )
    if case.reference is not None:
        m = dt_pred / sim.dt
        if abs(m - round(m)) > 1e-9 * m:
            raise ctx.error(
                "mpc.dt_pred",
                f"tracking needs a whole number of control periods per prediction interval "
                f"(dt_pred / sim.dt = {m:.6g})",
                other="case.reference",
            )
    if mpc.terminal_box.steps > mpc.horizon:
        raise ctx.error(
            "mpc.terminal_box.steps", f"must be <= mpc.horizon = {mpc.horizon}", other="mpc.horizon"
        )
    steps = sim.duration / sim.dt
    if steps > MAX_STEPS:
        raise ctx.error(
            "sim.dt",
            f"{steps:.3g} control steps (sim.duration / sim.dt) exceed {MAX_STEPS:.0e}: about "
            f"{steps * BYTES_PER_STEP_AND_LINK * n / 2**30:.3g} GiB of trajectory; use a "
            f"larger sim.dt or a shorter run",
            other="sim.duration",
        )
    if abs(steps - round(steps)) > 1e-6 * steps:
        raise ctx.error(
            "sim.duration", f"must be a whole number of control periods sim.dt = {sim.dt:g} s"
        )
    return dataclasses.replace(cfg, robot=robot, mpc=mpc, case=case, scenario=scenario)


__all__ = ["MAX_STEPS", "validate_experiment", "state_weight", "input_weight"]
