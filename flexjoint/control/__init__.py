"""The NMPC (report sec. 3 and 5): one problem, one cost, two solvers, a safe fallback.

* :mod:`.problem`: :class:`Problem` and its :class:`Cost` (the one cost definition).
* :mod:`.base`: :class:`Controller` (fallback logic), :class:`StepInfo`, :class:`SolveResult`.
* :mod:`.rti`: the fast real-time iteration (condensed Gauss-Newton QP, DAQP).
* :mod:`.ipopt`: the converged multiple-shooting reference.
* :mod:`.pd`: the classical baseline (PD on the motor angle + gravity compensation).
* :mod:`.condense`, :mod:`.qp`, :mod:`.functions`: the RTI's numpy condensing, QP backends and
  compiled CasADi functions.

:func:`build_controller` returns a ready controller for an MPC config section.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..config import MPCConfig
from ..config.experiment import PDConfig
from .base import (
    FALLBACK_GRAVITY,
    FALLBACK_PLAN,
    OK,
    STATUS_LEGEND,
    STATUS_NAMES,
    Controller,
    SolveResult,
    StepInfo,
)
from .problem import Cost, Problem, ProblemError, SetPointError
from .problem_builder import build_problem


def build_controller(
    robot: Any,
    law: Any,
    cfg: MPCConfig,
    dt: float,
    q_d: Any,
    p: Any = None,
    reference: Any = None,
    steps: int = 0,
) -> Controller:
    """A ready NMPC for the prediction model (robot's rigid part + ``law``, parameters p);
    with a ``reference`` (ReferenceConfig), tracking it over a run of ``steps`` periods."""
    prob = build_problem(robot, law, cfg, dt, q_d, p, reference, steps)
    if cfg.solver == "pd":
        from .pd import PDController

        gains = cfg.pd if cfg.pd is not None else PDConfig()
        n = prob.n
        kp = np.broadcast_to(np.asarray(gains.kp, dtype=float), (n,))
        kd = np.broadcast_to(np.asarray(gains.kd, dtype=float), (n,))
        return PDController(prob, kp, kd)
    if cfg.solver == "rti":
        from .rti import RTIController

        return RTIController(
            prob,
            qp_solver=cfg.qp_solver,
            qp_max_iter=cfg.qp_max_iter,
            jit=cfg.jit,
            hessian_refresh=cfg.hessian_refresh,
            split_phases=bool(cfg.split_phases),
            prepare_every_step=bool(cfg.prepare_every_step),
            refresh_thread=bool(cfg.refresh_thread),
            stage_jacobians=cfg.stage_jacobians or "ad",
            background_refresh=int(cfg.background_refresh or 0),
            background_worker=cfg.background_worker or "thread",
            background_resolve=bool(cfg.background_resolve),
            qp_factorization=cfg.qp_factorization,
            condensing=cfg.condensing or "numpy",
        )
    from .ipopt import IpoptController

    return IpoptController(
        prob, tol=cfg.ipopt.tol, max_iter=cfg.ipopt.max_iter, hessian=cfg.ipopt.hessian
    )


__all__ = [
    "build_controller",
    "build_problem",
    "Controller",
    "Problem",
    "Cost",
    "StepInfo",
    "SolveResult",
    "SetPointError",
    "ProblemError",
    "OK",
    "FALLBACK_PLAN",
    "FALLBACK_GRAVITY",
    "STATUS_NAMES",
    "STATUS_LEGEND",
]
