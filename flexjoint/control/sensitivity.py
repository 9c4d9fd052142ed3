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

if TYPE_CHECKING:
    from .problem import Problem


def chained_stage(prob: Problem, x, u, p, with_g: bool) -> list:
    """[x+, A, B] (and G with ``with_g``) of one prediction step of ``prob`` for SX x (4n,),
    u (n,) (tau_MPC + T_ff), p (the law's parameters)."""
    robot, law = prob.robot, prob.law
    n, nx = prob.n, 4 * prob.n
    lay = prob.layout
    xs, us, ps = ca.SX.sym("x", nx), ca.SX.sym("u", n), ca.SX.sym("psi", n)
    fd = robot.given_psi()(xs, us, ps)
    parts = ca.Function(
        "f_parts", [xs, us, ps], [fd, ca.jacobian(fd, xs), ca.jacobian(fd, us), ca.jacobian(fd, ps)]
    )
    z, pp = ca.SX.sym("z", n), ca.SX.sym("p", p.numel())
    pe = law.casadi(z, pp if p.numel() else None)
    law_j = ca.Function("psi_j", [z, pp], [pe, ca.jacobian(pe, z)])
    Z = ca.DM.zeros(n, nx)
    for i in range(n):
        Z[i, lay.q.start + i] = 1.0
        Z[i, lay.theta.start + i] = -1.0
    ncol = nx + n + (n if with_g else 0)
    seed = ca.SX.zeros(nx, ncol)  # [dx_s/dx_0, dx_s/du, dx_s/dw] of the stage state
    seed[:, :nx] = ca.SX.eye(nx)
    h = prob.dt_pred

    def stage(xs_, S):
        q, th = xs_[lay.q], xs_[lay.theta]
        psi, J = law_j(q - th, p)
        k, Fx, Fu, Fp = parts(xs_, u, psi)
        Fz = Fx + ca.mtimes(ca.mtimes(Fp, J), Z)  # total d k / d x_s
        dk = ca.mtimes(Fz, S)
        extra = [ca.SX.zeros(nx, nx), Fu] + ([Fp] if with_g else [])
        return k, dk + ca.horzcat(*extra)

    if prob.integrator == "euler":
        k1, d1 = stage(x, seed)
        xn, S = x + h * k1, seed + h * d1
    else:  # rk4: the operations of integrators.rk4_step for x+
        k1, d1 = stage(x, seed)
        k2, d2 = stage(x + h / 2 * k1, seed + h / 2 * d1)
        k3, d3 = stage(x + h / 2 * k2, seed + h / 2 * d2)
        k4, d4 = stage(x + h * k3, seed + h * d3)
        xn = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        S = seed + h / 6 * (d1 + 2 * d2 + 2 * d3 + d4)
    out = [xn, S[:, :nx], S[:, nx : nx + n]]
    if with_g:
        out.append(S[:, nx + n :])
    return out


__all__ = ["chained_stage"]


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
    robot, law = prob.robot, prob.law
    n, nx = prob.n, 4 * prob.n
    lay = prob.layout
    stages = 1 if prob.integrator == "euler" else 4
    nd = stages * (2 * n + n * n)  # per stage: z, psi, J (column-major)
    h = prob.dt_pred
    f_psi = robot.given_psi()
    z, pp = ca.SX.sym("z", n), ca.SX.sym("p", prob.F.size1_in(2))
    pe = law.casadi(z, pp if pp.numel() else None)
    law_j = ca.Function("psi_j", [z, pp], [pe, ca.jacobian(pe, z)])

    def integrate(x, u, psi_of):
        """x+ and the stages' (z, psi, J) with psi_of(z) -> (psi, J)."""
        data = []

        def f(xs_):
            zs = xs_[lay.q] - xs_[lay.theta]
            psi, J = psi_of(zs)
            data.extend([zs, psi, ca.vec(J)])
            return f_psi(xs_, u, psi)

        if stages == 1:
            return x + h * f(x), data
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), data

    x, u, p, tg = (
        ca.SX.sym("x", nx),
        ca.SX.sym("u", n),
        ca.SX.sym("p", pp.numel()),
        ca.SX.sym("tg", n),
    )
    xn, data = integrate(x, u + tg, lambda zs: law_j(zs, p))
    step = ca.Function("step_d", [x, u, p, tg], [xn, ca.vertcat(*data)])

    D = ca.SX.sym("D", nd)
    parts = []
    off = 0
    for _ in range(stages):
        zs, psi = D[off : off + n], D[off + n : off + 2 * n]
        J = ca.reshape(D[off + 2 * n : off + 2 * n + n * n], n, n)
        parts.append((zs, psi, J))
        off += 2 * n + n * n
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
