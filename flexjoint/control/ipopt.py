"""The converged reference: the same OCP by direct multiple shooting, solved by IPOPT.

Decision variables w = (x_0 .. x_N, u_0 .. u_{N-1}, slacks); the dynamics are equality
constraints, the cost is :class:`~flexjoint.control.problem.Cost` evaluated symbolically, the
state reference X_ref (x_d repeated, or a tracking reference) and the torque offsets T_ff
(g(q_d) repeated, or the feedforward) are parameters (they follow a retrained model or the
reference's time). Each step is warm-started from a
rollout of the shifted previous inputs and the previous multipliers.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from .base import Controller, SolveResult
from .problem import Problem


class IpoptController(Controller):
    """Multiple-shooting NMPC solved to convergence by IPOPT (exact Hessian by default).

    ``__init__`` writes the whole NLP (variables, dynamics, cost, box, bounds) in one place,
    as it reads in the module docstring of :mod:`flexjoint.control.problem`."""

    def __init__(
        self, prob: Problem, tol: float = 1e-8, max_iter: int = 200, hessian: str = "exact"
    ):
        super().__init__(prob)
        n, N, nx = prob.n, prob.N, 4 * prob.n
        lay = prob.layout
        cost = prob.cost
        K = prob.box_steps
        soft = (not prob.box_hard) and K > 0
        X = ca.SX.sym("X", nx, N + 1)
        U = ca.SX.sym("U", n, N)
        Sl = ca.SX.sym("S", n, K if soft else 0)
        x0 = ca.SX.sym("x0", nx)
        up = ca.SX.sym("uprev", n)
        pp = ca.SX.sym("p", prob.F.size1_in(2))
        xd = ca.SX.sym("X_ref", nx, N)  # parameters: x_ref of x_1 .. x_N and the offsets
        tff = ca.SX.sym("T_ff", n, N)
        J = 0
        g = [X[:, 0] - x0]
        lbg, ubg = [np.zeros(nx)], [np.zeros(nx)]
        for k in range(N):
            if k >= 1 and cost.has_stage:
                r = cost.stage_residual(X[:, k] - xd[:, k - 1])
                J += ca.dot(r, r)
            J += cost.input_cost(U[:, k], up if k == 0 else U[:, k - 1])
            g.append(prob.F(X[:, k], U[:, k] + tff[:, k], pp) - X[:, k + 1])
            lbg.append(np.zeros(nx))
            ubg.append(np.zeros(nx))
        rN = cost.terminal_residual(X[:, N] - xd[:, N - 1])
        J += ca.dot(rN, rN)
        for j, k in enumerate(range(N - K + 1, N + 1)):
            e = X[lay.theta, k] - xd[lay.theta, k - 1]
            if soft:
                g += [e - Sl[:, j], e + Sl[:, j]]
                lbg += [np.full(n, -np.inf), np.full(n, -prob.box_eps)]
                ubg += [np.full(n, prob.box_eps), np.full(n, np.inf)]
            else:
                g.append(e)
                lbg.append(np.full(n, -prob.box_eps))
                ubg.append(np.full(n, prob.box_eps))
        if soft:
            J += cost.slack_cost(Sl)
        w = ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(Sl))
        par = ca.vertcat(x0, up, pp, ca.vec(xd), ca.vec(tff))
        self._nX, self._nU, self._nS = nx * (N + 1), n * N, Sl.numel()
        opts: dict[str, Any] = {
            "ipopt.tol": tol,
            "ipopt.max_iter": max_iter,
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "error_on_fail": False,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.mu_init": 1e-3,
            "ipopt.warm_start_bound_push": 1e-8,
            "ipopt.warm_start_mult_bound_push": 1e-8,
        }
        if hessian == "limited-memory":
            opts["ipopt.hessian_approximation"] = "limited-memory"
        self._nlp = ca.nlpsol("ref", "ipopt", {"x": w, "f": J, "g": ca.vertcat(*g), "p": par}, opts)
        self.objective = ca.Function("V", [w, par], [J])
        """The NLP's cost V(w, (x0, u_prev, p, X_ref, T_ff)), for checks."""
        self._lbg, self._ubg = np.concatenate(lbg), np.concatenate(ubg)
        self._lbw = np.concatenate(
            [np.full(self._nX, -np.inf), prob.stage_lb.reshape(-1), np.zeros(self._nS)]
        )
        self._ubw = np.concatenate(
            [np.full(self._nX, np.inf), prob.stage_ub.reshape(-1), np.full(self._nS, np.inf)]
        )
        self._w: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None

    def reset(self, x0: np.ndarray) -> None:
        super().reset(x0)
        self._w = None

    def guess(self, x: np.ndarray, Ug: np.ndarray) -> np.ndarray:
        """w of the rollout of the plan Ug (N, n) from x, slacks 0."""
        pr = self.prob
        xs = [x]
        for k in range(pr.N):
            xs.append(np.asarray(pr.F(xs[-1], Ug[k] + pr.T_ff[:, k], pr.p)).reshape(-1))
        Xg = np.column_stack(xs)
        return np.concatenate([Xg.T.reshape(-1), Ug.reshape(-1), np.zeros(self._nS)])

    def parameters(self, x: np.ndarray) -> np.ndarray:
        pr = self.prob
        return np.concatenate(
            [x, self.u_prev, pr.p, pr.X_ref.reshape(-1, order="F"), pr.T_ff.reshape(-1, order="F")]
        )

    def solve(self, x: np.ndarray) -> SolveResult:
        pr = self.prob
        Ug = self.shifted(self.U) if self._w is not None else self.U
        nU = self._nU
        self._lbw[self._nX : self._nX + nU] = pr.stage_lb.reshape(-1)  # they move when tracking
        self._ubw[self._nX : self._nX + nU] = pr.stage_ub.reshape(-1)
        args = dict(
            x0=self.guess(x, Ug),
            lbx=self._lbw,
            ubx=self._ubw,
            lbg=self._lbg,
            ubg=self._ubg,
            p=self.parameters(x),
        )
        if self._lam_g is not None and self._lam_x is not None:
            args["lam_g0"] = self._lam_g
            args["lam_x0"] = self._lam_x
        sol = self._nlp(**args)
        st = self._nlp.stats()
        ok = bool(st.get("success", False))
        w = np.asarray(sol["x"]).reshape(-1)
        self._w = w
        if ok:
            self._lam_g = np.asarray(sol["lam_g"]).reshape(-1)
            self._lam_x = np.asarray(sol["lam_x"]).reshape(-1)
        U = w[self._nX : self._nX + self._nU].reshape(pr.N, pr.n)
        return SolveResult(
            U,
            ok,
            int(st.get("iter_count", 0)),
            float(sol["f"]),
            "" if ok else f"ipopt: {st.get('return_status', 'failed')}",
        )

    def on_failure(self) -> None:
        self._lam_g = None
        self._lam_x = None


__all__ = ["IpoptController"]
