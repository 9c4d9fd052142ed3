"""The ``mpc`` section of an experiment config: the NMPC's design, validated and frozen.

Its classes (:class:`MPCConfig` and the parts it holds: weights, the LQR terminal cost, the
terminal box, link limits, the GP's variance in the loop, IPOPT's and the PD baseline's
settings) are read by :func:`flexjoint.config.experiment.load` like every section, and checked
against each other and the rest of the experiment by :func:`validate_mpc` (which the
experiment's validation calls).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from .mpc_parts import (  # the section's parts (moved out at stop 40)
    IpoptConfig,
    LinkLimitsConfig,
    LQRConfig,
    PDConfig,
    TerminalBoxConfig,
    UncertaintyConfig,
    WeightsConfig,
)
from .schema import Context, Vec, spec


@dataclass(frozen=True)
class MPCConfig:
    """NMPC set-point regulator (report sec. 3 and Table 2)."""

    design: str = spec(
        "report", name=True, doc="label of this NMPC design in reports (report, near_limit, ...)"
    )
    solver: Literal["rti", "ipopt", "pd"] = spec(
        "rti",
        doc="rti: one Gauss-Newton QP per step (daqp); ipopt: converged multiple shooting; "
        "pd: the classical baseline (PD on the motor angle + gravity compensation, no "
        "optimisation: the cost, horizon and box are not used)",
    )
    horizon: int = spec(30, ge=1, le=500, doc="prediction steps p")
    dt_pred: float | None = spec(
        None, gt=0, unit="s", doc="prediction interval; default the control period"
    )
    integrator: Literal["euler", "rk4"] = "euler"
    u_max: Vec = spec(100.0, gt=0, per_joint=True, unit="Nm")
    bound_on: Literal["mpc", "total"] = spec("mpc", doc="bound tau_MPC or tau = tau_MPC + g(q_d)")
    gravity_compensation: bool = True
    weights: WeightsConfig = spec(factory=WeightsConfig)
    lqr: LQRConfig = spec(factory=LQRConfig)
    terminal_box: TerminalBoxConfig = spec(factory=TerminalBoxConfig)
    ipopt: IpoptConfig = spec(factory=IpoptConfig)
    qp_solver: Literal["daqp", "qpoases", "osqp"] = spec(
        "daqp",
        doc="daqp: DAQP, its working set kept from the previous step; qpoases/osqp: "
        "CasADi plugins (cold-started, slower; need hessian_refresh 1)",
    )
    qp_max_iter: int = spec(1000, ge=1, doc="iteration cap of the QP solver (rti)")
    hessian_refresh: int = spec(
        10,
        ge=1,
        le=1000,
        doc="rti: rebuild the QP Hessian and constraint Jacobian every "
        "k steps; in between, only the gradient and bounds change",
    )
    split_phases: bool | None = spec(
        None,
        omit_if_none=True,
        doc="rti: prepare each refresh step (linearise at the predicted state, condense, "
        "factorise) after the torque is applied; at the measurement only a first-order "
        "correction and the QP solve remain (acados' rti_phase 1 / 2)",
    )
    prepare_every_step: bool | None = spec(
        None,
        omit_if_none=True,
        doc="rti + split_phases: prepare the gradient steps too (rollout and adjoint at the "
        "predicted state after the torque is applied; at the measurement a first-order "
        "correction from the last refresh's sensitivities and the QP): the latency no "
        "longer grows with the model's cost (a GP inside RK4)",
    )
    refresh_thread: bool | None = spec(
        None,
        omit_if_none=True,
        doc="rti + prepare_every_step, hessian_refresh >= 3: a refresh's rollout with "
        "Jacobians runs on a second thread, beside the gradient step of the period before "
        "it, instead of after it on the control thread (the zero-order propagation stays in "
        "the refresh's preparation); the same numbers, bit for bit (two cores: CasADi "
        "releases the GIL while its functions run)",
    )
    background_refresh: int | None = spec(
        None,
        omit_if_none=True,
        doc="rti + prepare_every_step: L (1 <= L <= hessian_refresh) builds each refresh on a "
        "worker thread (prediction L periods ahead, rollout with Jacobians, zero-order "
        "propagation, condensing, DAQP's factorisation and one solve there), taken up L "
        "steps after it starts; the step that takes it up is a gradient step with the new "
        "Hessian (multi-level RTI: the Hessian and rows L periods older, the gradient exact "
        "in every step); L = hessian_refresh: each job submitted by the preparation that "
        "takes the last one up (a period more for the job, around the plan a step older; "
        "N = 100 on a slow VM: its second solve in time at 85-91 of 100 take-ups against "
        "2-4 with L = 9); not with refresh_thread or variance_cost",
    )
    background_worker: Literal["thread", "process", "interleaved", "idle"] | None = spec(
        None,
        omit_if_none=True,
        doc="rti + background_refresh: where the refresh's prediction, rollout, propagation "
        "and condensing run: a thread (default), a forked worker process, which does not "
        "share Python's GIL with the control thread (DAQP's factorisation stays on a helper "
        "thread here; a retrained GP's parameters go with every job, its variance with the "
        "first job after the retrain; on a thread where no child process can be made, as in "
        "a daemonic Dask worker), or interleaved: on the control thread, in pieces "
        "(prediction, rollout, propagation, condensing, sensitivities, factorisation, solve) "
        "run in the periods' preparations after their own gradient steps, where the period "
        "has room (one core, no lock shared; the same numbers as the thread), or idle: on "
        "the thread in the same pieces, each started only while the paced loop waits for "
        "its next sample instant and where it fits there (needs sim.realtime; the control "
        "thread never waits for Python's GIL behind the worker; the same numbers)",
    )
    background_resolve: bool | None = spec(
        None,
        omit_if_none=True,
        doc="rti + background_refresh on a thread (L >= 4): 3 periods before a take-up, the "
        "worker solves its new QP once more, at the state and plan the loop has then (the "
        "gradient step's data, predicted 3 periods ahead), so that the take-up's feedback "
        "starts from that working set, not from the job's own solve, L periods old (N = 100: "
        "6 DAQP iterations there -> 2); the same QPs from another working set: closed loops "
        "equal to rounding; not with an input-weighted cost (no fused gradient step)",
    )
    stage_jacobians: Literal["ad", "chained"] | None = spec(
        None,
        omit_if_none=True,
        doc="rti: how the derivatives of a prediction step are formed: ad (CasADi's AD of "
        "the whole step, the default) or chained (the elastic law's Jacobian formed once per "
        "evaluation, with its value: a refresh's A, B (and the zero-order G) chained through "
        "the integrator's stages, the gradient step's adjoint through the law's tangent, so "
        "a GP's kernel sums are neither differentiated once per direction nor evaluated "
        "twice; the same rollout bit for bit, derivatives a few ulp apart)",
    )
    condensing: Literal["numpy", "compiled"] | None = spec(
        None,
        omit_if_none=True,
        doc="rti: where a refresh condenses the QP (the sensitivities G, the Hessian, the "
        "gradient, the sensitivities to x_0): numpy (the default) or compiled, a C kernel "
        "built once per machine with -O3 -march=native (the Hessian by a backward recursion, "
        "no Y'Y product; the same QP to rounding, 1e-15 relative: closed loops within 1e-11 "
        "rad of numpy's, except with a cautious cost, whose gradient amplifies rounding to "
        "1e-6-1e-5 rad; numpy again, said in jit_error, without a compiler)",
    )
    qp_factorization: Literal["daqp", "lapack"] | None = spec(
        None,
        omit_if_none=True,
        doc="rti + daqp: who factorises the QP's Hessian at a refresh: daqp (its own "
        "loops, O(nv^3)) or lapack (H = LL' by LAPACK, DAQP given the QP with an identity "
        "Hessian; a few us more per solve in between); unset: lapack where refreshes "
        "dominate (hessian_refresh 1, or n x horizon >= 100 inputs), else daqp",
    )
    jit: bool = spec(
        True,
        doc="compile the rti rollout and Jacobians to C (cached; falls "
        "back to CasADi's virtual machine without a compiler)",
    )
    pd: PDConfig | None = spec(None, omit_if_none=True, doc="solver pd: its gains")
    link_limits: LinkLimitsConfig | None = spec(
        None, omit_if_none=True, doc="soft limits on the link positions over the horizon (rti)"
    )
    uncertainty: UncertaintyConfig | None = spec(
        None, omit_if_none=True, doc="the GP's variance in the loop (rti, predictor law gp)"
    )


def validate_mpc(mpc: MPCConfig, case: Any, pred: Any, ctx: Context) -> None:
    """The ``mpc`` section checked against itself and the rest of the experiment (ConfigError,
    one line): link limits (ordered, holding the case's start and goal: ``case`` with q_start
    and q_goal), the real-time options and what each needs (split phases, every step
    prepared, the refresh's thread, the background refresh, its worker and second solve),
    the PD gains, and the GP's variance in the loop (a GP predictor ``pred``, solver rti)."""
    lim = mpc.link_limits
    if lim is not None:
        if mpc.solver != "rti":
            raise ctx.error("mpc.link_limits", "link limits need solver rti", other="mpc.solver")
        for i, (lo, hi) in enumerate(zip(lim.lower, lim.upper)):
            if not lo < hi:
                raise ctx.error(
                    "mpc.link_limits.lower",
                    f"joint {i + 1}: lower {lo:g} rad must be below upper {hi:g} rad",
                )
        for key, q in (("q_start", case.q_start), ("q_goal", case.q_goal)):
            for i, (lo, hi, v) in enumerate(zip(lim.lower, lim.upper, q)):
                if not lo <= v <= hi:
                    raise ctx.error(
                        f"case.{key}",
                        f"joint {i + 1}: {v:g} rad is outside the link limits [{lo:g}, {hi:g}]",
                        other="mpc.link_limits.lower",
                    )
    if mpc.split_phases and (mpc.solver != "rti" or mpc.qp_solver != "daqp"):
        raise ctx.error(
            "mpc.split_phases",
            "split phases need solver rti with qp_solver daqp (its factorisation is kept)",
            other="mpc.solver",
        )
    if mpc.prepare_every_step and not mpc.split_phases:
        raise ctx.error(
            "mpc.prepare_every_step",
            "preparing every step needs split_phases: true",
            other="mpc.split_phases",
        )
    if mpc.refresh_thread and not (mpc.prepare_every_step and mpc.hessian_refresh >= 3):
        raise ctx.error(
            "mpc.refresh_thread",
            "a refresh's rollout on a second thread needs prepare_every_step: true and "
            f"hessian_refresh >= 3 (got {mpc.hessian_refresh})",
            other="mpc.prepare_every_step",
        )
    if mpc.background_refresh is not None:
        L = mpc.background_refresh
        if (
            L < 1
            or not mpc.prepare_every_step
            or L > mpc.hessian_refresh
            or mpc.hessian_refresh < 2
        ):
            raise ctx.error(
                "mpc.background_refresh",
                f"a refresh built on a worker L = {L} steps ahead needs prepare_every_step: "
                f"true and 1 <= L <= hessian_refresh >= 2 (got hessian_refresh = "
                f"{mpc.hessian_refresh})",
                other="mpc.prepare_every_step",
            )
        if mpc.refresh_thread:
            raise ctx.error(
                "mpc.background_refresh",
                "background_refresh builds the whole refresh on the worker: drop "
                "refresh_thread (its rollout only)",
                other="mpc.refresh_thread",
            )
        if mpc.uncertainty is not None and (mpc.uncertainty.variance_cost or 0) > 0:
            raise ctx.error(
                "mpc.background_refresh",
                "background_refresh does not take the cautious cost (variance_cost > 0)",
                other="mpc.uncertainty.variance_cost",
            )
    if mpc.background_worker is not None and mpc.background_refresh is None:
        raise ctx.error(
            "mpc.background_worker",
            "where the background refresh runs: needs background_refresh",
            other="mpc.background_refresh",
        )
    if mpc.background_resolve and (
        mpc.background_refresh is None
        or mpc.background_refresh < 4
        or (mpc.background_worker or "thread") != "thread"
    ):
        raise ctx.error(
            "mpc.background_resolve",
            "needs background_refresh >= 4 on a thread (background_worker: thread)",
            other="mpc.background_refresh",
        )
    if mpc.pd is not None and mpc.solver != "pd":
        raise ctx.error(
            "mpc.pd", "gains of the baseline: only solver pd takes them", other="mpc.solver"
        )
    unc = mpc.uncertainty
    if unc is not None and unc.variance_cost:
        if mpc.solver != "rti":
            raise ctx.error("mpc.uncertainty.variance_cost", "needs solver rti", other="mpc.solver")
        if pred is None or pred.law != "gp":
            raise ctx.error(
                "mpc.uncertainty.variance_cost",
                "needs a GP predictor (scenario.predictor.law: gp): its variance is the cost",
            )
    if unc is not None and unc.mode == "zero_order":
        if mpc.solver != "rti":
            raise ctx.error(
                "mpc.uncertainty.mode", "zero_order needs solver rti", other="mpc.solver"
            )
        if pred is None or pred.law != "gp":
            raise ctx.error(
                "mpc.uncertainty.mode",
                "zero_order needs a GP predictor (scenario.predictor.law: gp): its variance "
                "is what is propagated",
            )
