"""The law's Jacobian formed once per evaluation (``mpc.stage_jacobians: chained``).

Two uses: the refresh's stage Jacobians (:func:`chained_stage`) and the gradient step's
adjoint sweep (:func:`chained_adjoint`).

CasADi's ``jacobian`` of one prediction step pushes each of its 4n + n (+ n) directions
through every operation of the step, the elastic law's included: with a GP of M points
inside RK4 that is M kernel terms per output, per direction and per stage. Here the law's
own Jacobian d psi / d z (n x n) is formed once per evaluation and the step's sensitivities
are chained by hand through the stages:

    k_s = f(x_s, u, psi(z_s)),  z_s = q_s - theta_s,
    dk_s = (F_x + F_psi J_s Z) S_s + [0, F_u, F_psi]     (columns: x_0, u, w),
    S_1 = [I, 0, 0],  S_{s+1} = S_1 + c_s h dk_s,  x+ = x + h sum_s b_s k_s,

with F_x, F_u, F_psi the partial derivatives of the dynamics given psi, J_s = d psi / d z at
z_s, Z = dz/dx = [I, -I, 0, 0], and w an additive disturbance on psi (the zero-order G).
x+ has the operations of the plain step (the same value, bit for bit); A, B and G are the
same derivatives summed in another order (a few ulp apart: tests).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca

from ..model.integrators import substep_states

if TYPE_CHECKING:
    from .problem import Problem


def _law_jacobian(prob: Problem) -> ca.Function:
    """psi_j(z (n,), p) -> (psi (n,), d psi / d z (n, n)) of the predictor's law: the Jacobian
    formed with the value (one expression, its kernel terms shared)."""
    z, p = ca.SX.sym("z", prob.n), ca.SX.sym("p", prob.F.size1_in(2))
    psi = prob.law.casadi(z, p if p.numel() else None)
    return ca.Function("psi_j", [z, p], [psi, ca.jacobian(psi, z)])


def _step(prob: Problem, f, y, u):
    """One prediction step of ``prob``'s integrator (integrators.euler_step / rk4_step, the
    plain step's operations) on y with the stage function f(y, u, p)."""
    return substep_states(f, y, u, None, prob.dt_pred, prob.integrator, 1)[-1]


def chained_stage(prob: Problem, x, u, p, with_g: bool) -> list:
    """[x+, A, B] (and G with ``with_g``) of one prediction step of ``prob`` for SX x (4n,),
    u (n,) (tau_MPC + T_ff), p (the law's parameters). The integrator steps the state and
    its sensitivities side by side, Y = [x, S] (4n, 1 + 4n + n (+ n)): the state column has
    the plain step's operations."""
    n, nx = prob.n, 4 * prob.n
    lay = prob.layout
    xs, us, ps = ca.SX.sym("x", nx), ca.SX.sym("u", n), ca.SX.sym("psi", n)
    fd = prob.robot.given_psi()(xs, us, ps)
    parts = ca.Function(
        "f_parts", [xs, us, ps], [fd, ca.jacobian(fd, xs), ca.jacobian(fd, us), ca.jacobian(fd, ps)]
    )
    law_j = _law_jacobian(prob)
    Z = ca.DM.zeros(n, nx)
    for i in range(n):
        Z[i, lay.q.start + i] = 1.0
        Z[i, lay.theta.start + i] = -1.0
    ncol = nx + n + (n if with_g else 0)
    seed = ca.SX.zeros(nx, ncol)  # [dx_s/dx_0, dx_s/du, dx_s/dw] of the stage state
    seed[:, :nx] = ca.SX.eye(nx)

    def stage(Y, u_, _):
        xs_, S = Y[:, 0], Y[:, 1:]
        psi, J = law_j(xs_[lay.q] - xs_[lay.theta], p)
        k, Fx, Fu, Fp = parts(xs_, u_, psi)
        dk = ca.mtimes(Fx + ca.mtimes(ca.mtimes(Fp, J), Z), S)  # total d k / d x_s, chained
        extra = [ca.SX.zeros(nx, nx), Fu] + ([Fp] if with_g else [])
        return ca.horzcat(k, dk + ca.horzcat(*extra))

    Y = _step(prob, stage, ca.horzcat(x, seed), u)
    out = [Y[:, 0], Y[:, 1 : 1 + nx], Y[:, 1 + nx : 1 + nx + n]]
    if with_g:
        out.append(Y[:, 1 + nx + n :])
    return out


def chained_adjoint(prob: Problem) -> tuple[ca.Function, ca.Function]:
    """(step, adj) for the gradient step's rollout and adjoint sweep:

    * ``step`` (x, u, p, tg) -> (x+, D): the prediction step from x with tau_MPC u + tg (the
      operations of ``prob.F``: x+ bit for bit) and D, per stage of the integrator, z_s, psi_s
      and J_s = d psi / d z at z_s (the law's Jacobian formed once, with psi);
    * ``adj`` (lam, x, u, D, tg, w) -> (A' lam + w, B' lam): the vector-Jacobian products of
      the step through the same stages with psi replaced by its tangent psi_s + J_s (z - z_s),
      whose value and derivatives at x are the law's: the law is not evaluated again and its
      kernel sums are not differentiated (CasADi's reverse mode of the plain step recomputes
      the law's forward pass and sweeps back through every kernel term)."""
    n, nx = prob.n, 4 * prob.n
    lay = prob.layout
    stages = 1 if prob.integrator == "euler" else 4
    f_psi = prob.robot.given_psi()
    law_j = _law_jacobian(prob)

    def integrate(x, u, psi_of):
        """x+ and the stages' (z, psi, J), in stage order, with psi_of(z) -> (psi, J)."""
        data: list = []

        def f(xs_, u_, _):
            zs = xs_[lay.q] - xs_[lay.theta]
            psi, J = psi_of(zs)
            data.extend([zs, psi, ca.vec(J)])
            return f_psi(xs_, u_, psi)

        return _step(prob, f, x, u), data

    x, u, tg = ca.SX.sym("x", nx), ca.SX.sym("u", n), ca.SX.sym("tg", n)
    p = ca.SX.sym("p", prob.F.size1_in(2))
    xn, data = integrate(x, u + tg, lambda zs: law_j(zs, p))
    step = ca.Function("step_d", [x, u, p, tg], [xn, ca.vertcat(*data)])

    D = ca.SX.sym("D", stages * (2 * n + n * n))  # per stage: z, psi, J (column-major)
    parts = []
    for s in range(stages):
        o = s * (2 * n + n * n)
        J = ca.reshape(D[o + 2 * n : o + 2 * n + n * n], n, n)
        parts.append((D[o : o + n], D[o + n : o + 2 * n], J))
    it = iter(parts)

    def tangent(zs):
        z0, psi0, J0 = next(it)
        return psi0 + ca.mtimes(J0, zs - z0), ca.SX.zeros(n, n)

    xt, _ = integrate(x, u + tg, tangent)
    lam, w = ca.SX.sym("lam", nx), ca.SX.sym("w", nx)
    adj = ca.Function(
        "adj_d",
        [lam, x, u, D, tg, w],
        [ca.jtimes(xt, x, lam, True) + w, ca.jtimes(xt, u, lam, True)],
    )
    return step, adj


__all__ = ["chained_stage", "chained_adjoint"]
