"""The zero-order propagation of the GP's variance (uncertainty-aware MPC, zoRO style).

* :class:`DisturbedLaw`: a law plus an additive disturbance on psi, carried as parameters;
* :func:`disturbed_step`: the prediction step and its sensitivity G to that disturbance, for
  the refresh's Jacobian pass (``rti_lin`` in zero-order mode);
* :func:`zo_function`: ``zo_prop``, the propagation of the state covariance along a plan
  from the refresh's A, B, G and the GP's variance (the standard deviations behind the
  back-offs).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca

if TYPE_CHECKING:
    from .problem import Problem


class DisturbedLaw:
    """``law`` plus an additive disturbance w (n,) on psi, carried as extra parameters:
    p' = (p, w). The sensitivity of the prediction step to w is how the GP's uncertainty
    about psi enters the state (the G_k of the zero-order propagation)."""

    name = "disturbed"

    def __init__(self, law):
        self.law = law

    @property
    def n(self) -> int:
        return self.law.n

    @property
    def n_params(self) -> int:
        return self.law.n_params + self.law.n

    def casadi(self, z, p=None):
        k = self.law.n_params
        return self.law.casadi(z, p[:k] if k else None) + p[k:]


def disturbed_step(prob: Problem, x, u, p) -> tuple:
    """(x+, G) of the prediction step for SX x (4n,), u (n,) (tau_MPC + T_ff) and p: x+ as
    ``prob.F`` gives it, G (4n, n) = d x+ / d w at w = 0, w an additive disturbance on psi
    over the interval (:class:`DisturbedLaw`): how the GP's uncertainty enters the state.
    Both from one expression of the disturbed step with w = 0 substituted, so x+ has the
    same operations as F's own (adding a zero is dropped) and the refresh's Jacobian pass
    gives G with A and B (before, a second RK4 with the GP in ``zo_prop``)."""
    from ..model.integrators import discretize

    n = prob.n
    Fw = discretize(
        prob.robot.dynamics(DisturbedLaw(prob.law)), prob.dt_pred, prob.integrator, 1, name="F_w"
    )
    w = ca.SX.sym("w", n)
    xw = Fw(x, u, ca.vertcat(p, w))
    xn, G = ca.substitute([xw, ca.jacobian(xw, w)], [w], [ca.SX.zeros(n)])
    return xn, G


def zo_function(prob: Problem) -> ca.Function:
    """``zo_prop`` (A, B, G, V) -> S (2n, N): the standard deviations of q_k (rows 0..n-1)
    and theta_k (rows n..2n-1), k = 1 .. N, along a rollout from the measured x_0 (P_0 = 0),
    A (4n, 4n N), B (4n, n N) and G (4n, n N) its stage Jacobians as the refresh's
    ``rti_lin`` gives them in zero-order mode (G_k = d x_{k+1} / d w, the step's sensitivity
    to an additive disturbance w on psi over the interval: :func:`disturbed_step`), V (n, N)
    the GP's posterior variance of psi at z_k = q_k - theta_k, k = 0 .. N-1 [Nm^2]:

    * ``independent`` (the zero-order propagation of zoRO / cautious MPC): a new disturbance
      w_k on psi at every interval, P_{k+1} = A_k P_k A_k' + G_k diag(V_k) G_k';
    * ``persistent`` (prob.zo_persistent): ONE disturbance, w_k = diag(sqrt(V_k)) xi with xi
      ~ N(0, I) for the whole horizon (a model error does not change sign from one interval
      to the next): S_{k+1} = A_k S_k + G_k diag(sqrt(V_k)), P_k = S_k S_k'.

    A_k is replaced by A_k - B_k K_lqr with feedback. The variance itself comes from outside
    (numpy with the GP's Cholesky factors: the fixed-size CasADi expression,
    :meth:`~flexjoint.learning.gp_law.GPLaw.variance_function`, carries every slot and is
    40x slower at 120 slots). SX stages mapped over the horizon: one compiled call."""
    n, N, nx = prob.n, prob.N, 4 * prob.n
    persistent = prob.zo_persistent
    ns = n if persistent else nx  # columns of the propagated factor (S) or of P
    P = ca.SX.sym("P", nx * ns)
    Av, Bv, Gv = ca.SX.sym("A", nx * nx), ca.SX.sym("B", nx * n), ca.SX.sym("G", nx * n)
    var = ca.SX.sym("var", n)
    G = ca.reshape(Gv, nx, n)
    A = ca.reshape(Av, nx, nx)
    if prob.zo_feedback:
        A = A - ca.mtimes(ca.reshape(Bv, nx, n), ca.DM(prob.K_lqr))
    Pm = ca.reshape(P, nx, ns)
    if persistent:
        Sn = ca.mtimes(A, Pm) + G * ca.repmat(ca.sqrt(var).T, nx, 1)  # G diag(sd)
        d = ca.sum2(Sn * Sn)  # diag(S S')
    else:
        Sn = ca.mtimes([A, Pm, A.T]) + ca.mtimes(G * ca.repmat(var.T, nx, 1), G.T)
        Sn = 0.5 * (Sn + Sn.T)
        d = ca.diag(Sn)
    stage = ca.Function("zo_stage", [P, Av, Bv, Gv, var], [ca.vec(Sn), d])
    acc = stage.mapaccum("zo_roll", N, 1)
    Am, Bm = ca.MX.sym("A", nx * nx, N), ca.MX.sym("B", nx * n, N)
    Gm, Vm = ca.MX.sym("G", nx * n, N), ca.MX.sym("V", n, N)
    _, D = acc(ca.MX.zeros(nx * ns), Am, Bm, Gm, Vm)
    lay = prob.layout
    rows = list(range(lay.q.start, lay.q.stop)) + list(range(lay.theta.start, lay.theta.stop))
    S = ca.sqrt(ca.fmax(D[rows, :], 0))
    return ca.Function("zo_prop", [Am, Bm, Gm, Vm], [S])


__all__ = ["DisturbedLaw", "disturbed_step", "zo_function"]
