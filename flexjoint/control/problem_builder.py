"""The NMPC's problem built from an MPC config (:func:`build_problem`): the prediction model
discretised, the set point's equilibrium and theta_d, the LQR terminal weight S at
(q_d, theta_d), the cost (:func:`build_cost`), the torque and link limits and the GP's
variance in the loop. Moved out of :mod:`.problem` (the problem's data and cost) at stop 39:
the same code.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..config import MPCConfig, input_weight, state_weight
from ..model.equilibrium import EquilibriumError, dlqr_terminal, linearize
from ..model.integrators import discretize
from ..model.layout import StateLayout
from .problem import Cost, Problem, ProblemError, SetPointError


def psd_sqrt(S: np.ndarray, square: bool = False) -> np.ndarray:
    """L with L'L = S for a symmetric PSD S (eigen-decomposition; tolerates singular S).
    rank(S) rows, or with ``square`` as many rows as S (zero rows for the null space)."""
    w, V = np.linalg.eigh(0.5 * (S + S.T))
    w = np.clip(w, 0.0, None)
    keep = w > 1e-14 * max(1.0, w.max(initial=0.0))
    if square:
        return np.where(keep[:, None], np.sqrt(w)[:, None] * V.T, 0.0)
    return np.sqrt(w[keep])[:, None] * V[:, keep].T


def build_cost(cfg: MPCConfig, n: int, S: np.ndarray) -> Cost:
    """The cost of an MPC section for n joints and terminal weight S."""
    w = cfg.weights
    lay = StateLayout(n)
    rows = []
    eye = np.eye(4 * n)
    for a, sl in (
        (w.theta, lay.theta),
        (w.thetadot, lay.thetadot),
        (w.link, lay.q),
        (w.linkdot, lay.qdot),
    ):
        if a > 0:
            rows.append(np.sqrt(a) * eye[sl])
    R_stage = np.zeros((n, n))
    if w.lqr_stage:
        rows.append(psd_sqrt(state_weight(cfg.lqr.Q, n)))
        R_stage = input_weight(cfg.lqr.R, n)
    C = np.vstack(rows) if rows else np.zeros((0, 4 * n))
    tb = cfg.terminal_box
    return Cost(
        C=C,
        L=psd_sqrt(S, square=True),
        smooth=w.smooth,
        R=R_stage,
        rho1=tb.penalty_l1,
        rho2=tb.penalty_l2,
    )


def build_problem(
    robot, law, cfg: MPCConfig, dt: float, q_d, p=None, reference=None, steps: int = 0
) -> Problem:
    """Assemble the OCP for the prediction model (robot rigid part + ``law`` with parameters
    ``p``, default the law's own): the set point, LQR terminal weight and linearisation all
    use the same parameters. ``reference`` (a CaseConfig with a reference) makes it tracking for
    a run of ``steps`` control periods (the reference and its flatness feedforward sampled
    once, from the same model; the terminal weight stays that of the set point q_d)."""
    n = robot.n
    q_d = np.asarray(q_d, dtype=float).reshape(-1)
    p_arg = None if p is None else np.asarray(p, dtype=float)
    p = law.params() if p_arg is None else p_arg
    dt_pred = cfg.dt_pred if cfg.dt_pred is not None else dt
    F = discretize(robot.dynamics(law), dt_pred, cfg.integrator, 1, name="F_pred")
    try:
        theta_d = robot.theta_d(q_d, law, p_arg)
    except EquilibriumError as e:
        raise ProblemError("case.q_goal", f"no motor position holds the link there: {e}") from None
    x_d = np.concatenate([q_d, theta_d, np.zeros(2 * n)])
    tau_g = robot.gravity(q_d) if cfg.gravity_compensation else np.zeros(n)
    u_max = np.asarray(cfg.u_max, dtype=float)
    if cfg.bound_on == "total":
        u_lb, u_ub = -u_max - tau_g, u_max - tau_g
    else:
        u_lb, u_ub = -u_max.copy(), u_max.copy()
    u_hold = robot.gravity(q_d) - tau_g  # the input that holds the link at rest at q_d
    if np.any(u_hold < u_lb - 1e-12) or np.any(u_hold > u_ub + 1e-12):
        g = ", ".join(f"{v:.3g}" for v in robot.gravity(q_d))
        raise SetPointError(
            f"the gravity torque g(q_d) = [{g}] Nm exceeds the torque bound: the set point "
            "cannot be held"
        )
    A, B = linearize(F, x_d, tau_g, p)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ProblemError(
            "robot",
            "the prediction model's linearisation at the set point is "
            "not finite (check the robot parameters)",
        )
    if cfg.lqr.enabled:
        try:
            S, K = dlqr_terminal(A, B, state_weight(cfg.lqr.Q, n), input_weight(cfg.lqr.R, n))
        except (np.linalg.LinAlgError, ValueError) as e:
            raise ProblemError(
                "mpc.lqr",
                f"the LQR terminal weight cannot be computed (discrete Riccati equation: {e}); "
                f"check the robot's inertia and mass, or set mpc.lqr.enabled: false",
            ) from None
        S = cfg.lqr.scale * S
    else:
        S, K = np.zeros((4 * n, 4 * n)), np.zeros((n, 4 * n))
    tb = cfg.terminal_box
    prob = Problem(
        n=n,
        N=cfg.horizon,
        dt_pred=dt_pred,
        dt=dt,
        F=F,
        p=p,
        x_d=x_d,
        q_d=q_d,
        theta_d=theta_d,
        tau_g=tau_g,
        u_lb=u_lb,
        u_ub=u_ub,
        cost=build_cost(cfg, n, S),
        S=S,
        K_lqr=K,
        box_steps=tb.steps,
        box_eps=tb.eps,
        box_hard=(tb.mode == "hard"),
        robot=robot,
        law=law,
        integrator=cfg.integrator,
        bound_total=cfg.bound_on == "total",
        u_max=u_max,
        **_limits_and_uncertainty(cfg, law),
    )
    if reference is not None:
        from ..model.flatness import FlatnessError
        from .tracking import build_tracking

        try:
            prob.tracking = build_tracking(
                reference, robot, law, p_arg, dt, dt_pred, cfg.horizon, steps
            )
        except FlatnessError as e:
            raise ProblemError("case.reference", f"no feedforward: {e}") from None
        prob.at_step(0)
    return prob


def _limits_and_uncertainty(cfg: MPCConfig, law: Any) -> dict[str, Any]:
    """The Problem fields of mpc.link_limits and mpc.uncertainty (none: the defaults)."""
    out: dict[str, Any] = {}
    lim = cfg.link_limits
    if lim is not None:
        out.update(
            link_lower=np.asarray(lim.lower, dtype=float),
            link_upper=np.asarray(lim.upper, dtype=float),
            link_rho1=float(lim.penalty_l1),
            link_rho2=float(lim.penalty_l2),
        )
    unc = cfg.uncertainty
    if unc is not None and unc.variance_cost:
        if not hasattr(law, "variance_evaluator"):
            raise ProblemError(
                "mpc.uncertainty.variance_cost", "a variance cost needs a GP predictor"
            )
        out["var_weight"] = float(unc.variance_cost)
    if unc is not None and unc.mode == "zero_order":
        if not hasattr(law, "variance_function"):
            raise ProblemError(
                "mpc.uncertainty.mode", "zero_order needs a GP predictor (its variance)"
            )
        from scipy.stats import norm

        out.update(
            zo_gamma=float(norm.ppf(unc.probability)),
            zo_feedback=unc.feedback == "lqr",
            zo_persistent=unc.correlation == "persistent",
        )
    return out


__all__ = ["build_problem", "build_cost", "psd_sqrt"]
