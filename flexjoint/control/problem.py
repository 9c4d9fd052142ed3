"""The NMPC's optimal control problem: prediction model, set point, bounds and ONE cost.

Over N prediction intervals of length dt_pred (default Ts):

    min   V = sum_{k=1}^{N-1} |C (x_k - x_d)|^2 + |L (x_N - x_d)|^2
              + sum_{k=0}^{N-1} [a |u_k - u_{k-1}|^2 + u_k' R u_k] + rho1 sum(s) + rho2 sum(s^2)
    s.t.  x_{k+1} = F(x_k, u_k + tau_g)         (prediction model, Euler or RK4; report eq. 29)
          u_min <= u_k <= u_max                  (eq. 20; on tau_MPC or on the total torque)
          |theta_k - theta_d| <= eps (+ s_k)     on the last K steps (eq. 23; soft or hard)

C stacks the square roots of the stage weights (report eq. 19: a1 |theta - theta_d|^2 +
a2 |thetadot|^2, optional link terms and the LQR stage cost), L'L = S from the discrete Riccati
equation at (q_d, theta_d) (eq. 25; the report's eq. 26 x_d' S x_d is a constant, we use the
error), u_{-1} the previously applied tau_MPC, tau = tau_MPC + tau_g with tau_g = g(q_d)
(eqs. 27-28). :class:`Cost` is that definition; every solver evaluates it through its methods.
The problem of an MPC config: :func:`~flexjoint.control.problem_builder.build_problem`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..model.equilibrium import EquilibriumError
from ..model.layout import StateLayout


class ProblemError(ValueError):
    """The OCP cannot be built for this config; ``field`` is the config field to blame."""

    def __init__(self, field: str, message: str):
        self.field, self.message = field, message
        super().__init__(message)


class SetPointError(ProblemError):
    """The set point cannot be held within the torque bound (g(q_d) beyond it)."""

    def __init__(self, message: str):
        super().__init__("mpc.u_max", message)


def _symbolic(v: Any) -> bool:
    return isinstance(v, (ca.SX, ca.MX, ca.DM))


@dataclass(frozen=True)
class Cost:
    """The NMPC cost in least-squares form (module docstring). Shapes: C (r, 4n) stage
    residual rows, L (4n, 4n) terminal rows with L'L = S, R (n, n) [1/Nm^2], smooth a
    [1/Nm^2], rho1 [1/rad], rho2 [1/rad^2] the soft box's slack penalties.

    The state terms are quadratic in x, so their Gauss-Newton Hessian is exact; the methods
    take numpy arrays or CasADi expressions alike."""

    C: np.ndarray
    L: np.ndarray
    smooth: float
    R: np.ndarray
    rho1: float
    rho2: float

    @property
    def has_stage(self) -> bool:
        return self.C.shape[0] > 0

    @property
    def has_input_weight(self) -> bool:
        return bool(np.any(self.R))

    def stage_residual(self, dx: Any) -> Any:
        """C dx for dx = x - x_d: (4n,) or columns (4n, K)."""
        return ca.mtimes(ca.DM(self.C), dx) if _symbolic(dx) else self.C @ dx

    def terminal_residual(self, dx: Any, L: Any = None) -> Any:
        """L dx for dx = x_N - x_d (L may be a symbolic stand-in of the same matrix)."""
        L = self.L if L is None else L
        if _symbolic(dx) or _symbolic(L):
            return ca.mtimes(ca.DM(L) if isinstance(L, np.ndarray) else L, dx)
        return L @ dx

    def input_cost(self, u: Any, u_prev: Any) -> Any:
        """a |u - u_prev|^2 + u' R u for one input u (n,)."""
        du = u - u_prev
        if _symbolic(u):
            return self.smooth * ca.dot(du, du) + ca.bilin(ca.DM(self.R), u, u)
        return self.smooth * float(du @ du) + float(u @ self.R @ u)

    def slack_cost(self, s: Any) -> Any:
        """rho1 sum(s) + rho2 sum(s^2) of the soft box's slacks s (>= 0)."""
        if _symbolic(s):
            return self.rho1 * ca.sum1(ca.vec(s)) + self.rho2 * ca.sumsqr(s)
        s = np.asarray(s, dtype=float)
        return self.rho1 * float(s.sum()) + self.rho2 * float(np.sum(s**2))

    def value(
        self,
        X: np.ndarray,
        U: np.ndarray,
        u_prev: np.ndarray,
        x_d: np.ndarray,
        s: np.ndarray | None = None,
    ) -> float:
        """V of a plan in numpy: X (N, 4n) = x_1 .. x_N, U (N, n), u_prev (n,) [Nm], x_d
        (4n,), slacks s (optional)."""
        dX = np.asarray(X, dtype=float) - x_d[None, :]
        v = 0.0
        if self.has_stage:
            r = self.stage_residual(dX[:-1].T)
            v += float(np.sum(r**2))
        rt = self.terminal_residual(dX[-1])
        v += float(rt @ rt)
        prev = np.asarray(u_prev, dtype=float)
        for u in np.asarray(U, dtype=float):
            v += self.input_cost(u, prev)
            prev = u
        if s is not None:
            v += self.slack_cost(s)
        return v


@dataclass
class Problem:
    """Everything the solvers share: model, set point, bounds and the cost."""

    n: int
    N: int
    dt_pred: float
    dt: float
    F: ca.Function  # step (x, u, p) -> x+ over dt_pred
    p: np.ndarray  # model parameters (learned laws)
    x_d: np.ndarray  # (4n,)
    q_d: np.ndarray
    theta_d: np.ndarray
    tau_g: np.ndarray  # (n,)
    u_lb: np.ndarray  # bounds on tau_MPC (n,)
    u_ub: np.ndarray
    cost: Cost
    S: np.ndarray
    K_lqr: np.ndarray
    box_steps: int
    box_eps: float
    box_hard: bool
    robot: Any = None  # the prediction model's rigid part and law, to re-solve
    law: Any = None  # the set point when the law's parameters change
    link_lower: np.ndarray | None = None  # (n,) [rad] soft link limits on q_1 .. q_N
    link_upper: np.ndarray | None = None
    link_rho1: float = 0.0  # [1/rad] and [1/rad^2]: the limits' slack penalties
    link_rho2: float = 0.0
    zo_gamma: float = 0.0  # > 0: zero-order tightening, back-off = zo_gamma x std
    zo_feedback: bool = False  # propagate with A - B K_lqr instead of A
    zo_persistent: bool = False  # one disturbance for the whole horizon (not one per step)
    var_weight: float = 0.0  # > 0: the cautious cost w sum_k trace Sigma_GP(z_k) [1/Nm^2]
    integrator: str = "euler"  # of the prediction model F (to rebuild it with a disturbance)
    # per-interval references (a set point: x_d and tau_g repeated; tracking: set each step
    # by ``tracking.apply``); parameters of the compiled functions, never a rebuild
    X_ref: np.ndarray = None  # type: ignore[assignment]  # (4n, N) state reference of x_1..x_N
    T_ff: np.ndarray = None  # type: ignore[assignment]  # (n, N) [Nm] torque added to u_k
    stage_lb: np.ndarray = None  # type: ignore[assignment]  # (N, n) [Nm] bounds on u_k
    stage_ub: np.ndarray = None  # type: ignore[assignment]
    tau_ff: np.ndarray = None  # type: ignore[assignment]  # (n,) [Nm] added to the applied u_0
    x_ref_now: np.ndarray = None  # type: ignore[assignment]  # (4n,) the reference at this step
    tracking: Any = None  # a Tracking (flexjoint.control.tracking) or None: a set point
    bound_total: bool = False  # the bound is on the total torque (moves with T_ff)
    u_max: np.ndarray | None = None  # (n,) [Nm]

    def __post_init__(self) -> None:
        N = self.N
        if self.X_ref is None:
            self.X_ref = np.repeat(self.x_d[:, None], N, axis=1)
        if self.T_ff is None:
            self.T_ff = np.repeat(self.tau_g[:, None], N, axis=1)
        if self.stage_lb is None:
            self.stage_lb = np.tile(self.u_lb, (N, 1))
            self.stage_ub = np.tile(self.u_ub, (N, 1))
        # column-major: their memory is the flat layout of the compiled functions' inputs,
        # which read them in place (Buffered.bind); write them in place, never rebind them
        self.X_ref = np.asfortranarray(self.X_ref, dtype=float)
        self.T_ff = np.asfortranarray(self.T_ff, dtype=float)
        self.stage_lb = np.ascontiguousarray(self.stage_lb, dtype=float)  # (k, joint) flat
        self.stage_ub = np.ascontiguousarray(self.stage_ub, dtype=float)
        if self.tau_ff is None:
            self.tau_ff = self.tau_g.copy()
        if self.x_ref_now is None:
            self.x_ref_now = self.x_d.copy()
        self._layout = StateLayout(self.n)  # (immutable: one for every caller)
        self._at_step: int | None = None  # the step whose references are written

    def at_step(self, k: int) -> None:
        """The references of control step k (tracking; a set point changes nothing). Written
        once per k: a split-phase controller asks for step k in its preparation and again at
        the measurement, and nothing else writes them."""
        if self.tracking is not None and k != self._at_step:
            self.tracking.apply(self, k)
            self._at_step = k

    def covers_step(self, k: int) -> bool:
        """at_step(k) has references to write (always for a set point; a tracking grid
        ends a few steps after its run)."""
        return self.tracking is None or self.tracking.covers(k)

    @property
    def has_link_limits(self) -> bool:
        return self.link_lower is not None

    @property
    def layout(self) -> StateLayout:
        return self._layout

    @property
    def box_rows(self) -> int:
        """K: prediction steps under the terminal box (0 without a box)."""
        return self.box_steps if self.box_eps > 0 else 0

    def set_point_solver(self) -> Any:
        """A callable p -> theta_d (n,) (or None where it finds none) in numpy and scipy only,
        no CasADi: safe in a worker thread (a background retrain computes the new set point
        off the control path). None if the law has no numpy evaluation with parameters. The
        root of psi(z) = -g(q_d) from the initial deflection:
        :func:`~flexjoint.model.equilibrium.numpy_deflection` (Newton, then hybr)."""
        from ..model.equilibrium import numpy_deflection

        law = self.law
        if self.robot is None or law is None or not hasattr(law, "numpy_with"):
            return None
        target = -self.robot.gravity(self.q_d)  # psi(q_d - theta_d) must equal -g(q_d)
        q_d, z0 = self.q_d.copy(), (self.q_d - self.theta_d).copy()

        def solve(p: np.ndarray) -> np.ndarray | None:
            z = numpy_deflection(lambda Z: law.numpy_with(Z, p), target, z0)
            return None if z is None else q_d - z

        return solve

    def update_params(self, p: np.ndarray, theta_d: np.ndarray | None = None) -> None:
        """New law parameters (a retrained GP): the set point theta_d follows the new model
        (``theta_d``: computed already, e.g. by :meth:`set_point_solver` in a worker). x_d is
        updated in place, so every solver sees it; S and K stay those of the initial model (a
        terminal weight, not a model)."""
        self.p = np.asarray(p, dtype=float)
        if self.robot is not None and self.law is not None:
            if theta_d is None:
                try:
                    theta_d = self.robot.theta_d(self.q_d, self.law, self.p)
                except EquilibriumError:
                    return  # keep the previous set point rather than stop the robot
            self.theta_d[:] = theta_d
            self.x_d[self.layout.theta] = self.theta_d
            if self.tracking is None:  # a set point: every interval's reference follows
                self.X_ref[:] = self.x_d[:, None]
                self.x_ref_now[:] = self.x_d


__all__ = [
    "Cost",
    "Problem",
    "ProblemError",
    "SetPointError",
]
