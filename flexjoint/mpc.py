"""NMPC set-point regulator for the elastic-joint robot (report sec. 3 and 5).

The optimal control problem over N prediction intervals of length dt_pred (default Ts):

    min   sum_{k=1}^{N-1} l(x_k) + sum_{k=0}^{N-1} a3 |u_k - u_{k-1}|^2 + (x_N - x_d)' S (x_N - x_d)
          + rho1 sum(s) + rho2 sum(s^2)
    s.t.  x_{k+1} = F(x_k, u_k + tau_g)         (prediction model, Euler or RK4; eq. 29)
          u_min <= u_k <= u_max                  (eq. 20; on tau_MPC or on the total torque)
          |theta_k - theta_d| <= eps (+ s_k)     on the last K steps (eq. 23; soft or hard)

with l(x) = a1 |theta - theta_d|^2 + a2 |thetadot|^2 (eq. 19) [+ a_link |q - q_d|^2 + a_linkdot
|qdot|^2, optional], u_{-1} the previously applied tau_MPC, S from the discrete Riccati equation
at (q_d, theta_d) (eq. 25), and tau = tau_MPC + tau_g, tau_g = g(q_d) (eqs. 27-28).

Two solvers for the same problem:

* ``rti`` (fast default): one Gauss-Newton QP per control step, linearised along the rollout of
  the shifted previous solution (real-time iteration). Stage Jacobians come from one compiled
  CasADi call (a ``mapaccum`` over the horizon); the QP is condensed onto the inputs (and the
  soft-box slacks) with BLAS and solved by DAQP (the ``daqp`` package) with a workspace kept
  across steps. All costs are quadratic in (x, u), so the Gauss-Newton Hessian is the exact
  Hessian of the linearised problem. Between Hessian refreshes only the gradient (exact, by an
  adjoint sweep) and the bounds change.
* ``ipopt`` (converged reference): multiple shooting, exact Hessian, warm-started from the
  previous duals and a rollout of the shifted previous inputs.

Every step returns a :class:`StepInfo`; a failed step (solver failure, non-finite numbers) falls
back to the shifted previous plan, then to pure gravity compensation, and the applied torque is
always finite and within the bounds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .config import MPCConfig, weight_matrix
from .equilibrium import dlqr_terminal, linearize
from .integrators import discretize

# status codes recorded per step
OK, FALLBACK_PLAN, FALLBACK_GRAVITY = 0, 1, 2
STATUS_NAMES = {OK: "ok", FALLBACK_PLAN: "fallback: shifted previous plan",
                FALLBACK_GRAVITY: "fallback: gravity compensation"}


class SetPointError(ValueError):
    """The set point cannot be held within the torque bound (g(q_d) beyond it)."""


@dataclass
class StepInfo:
    """One control step. u_mpc, tau: (n,) [Nm]; solve_time [s]; status: see STATUS_NAMES;
    solver_ok: the solver itself reported success; iterations: QP or NLP iterations."""

    u_mpc: np.ndarray
    tau: np.ndarray
    status: int
    solver_ok: bool
    iterations: int
    solve_time: float
    cost: float
    message: str = ""


@dataclass
class Problem:
    """Everything the solvers share: model, references, weights, bounds."""

    n: int
    N: int
    dt_pred: float
    dt: float
    F: ca.Function                  # step (x, u, p) -> x+ over dt_pred
    p: np.ndarray                   # model parameters (learned laws)
    x_d: np.ndarray                 # (4n,)
    q_d: np.ndarray
    theta_d: np.ndarray
    tau_g: np.ndarray               # (n,)
    u_lb: np.ndarray                # bounds on tau_MPC (n,)
    u_ub: np.ndarray
    C_stage: np.ndarray             # (r, 4n) sqrt-weights of the state stage cost
    L_term: np.ndarray              # (4n, 4n) with L'L = S (scaled)
    S: np.ndarray
    K_lqr: np.ndarray
    a_smooth: float
    R_stage: np.ndarray             # (n, n) input weight u' R u in the stage cost, usually 0
    box_steps: int
    box_eps: float
    box_hard: bool
    rho1: float
    rho2: float
    robot: object = None            # the prediction model's rigid part and law, to re-solve
    law: object = None              # the set point when the law's parameters change

    def update_params(self, p: np.ndarray) -> None:
        """New law parameters (a retrained GP): the set point theta_d follows the new model.
        x_d is updated in place, so every solver sees it; S and K stay those of the initial
        model (a terminal weight, not a model)."""
        from .equilibrium import EquilibriumError

        self.p = np.asarray(p, dtype=float)
        if self.robot is not None and self.law is not None:
            try:
                self.theta_d[:] = self.robot.theta_d(self.q_d, self.law, self.p)
            except EquilibriumError:
                return  # keep the previous set point rather than stop the robot
            self.x_d[self.n:2 * self.n] = self.theta_d


def build_problem(robot, law, cfg: MPCConfig, dt: float, q_d, p=None) -> Problem:
    """Assemble the OCP data for the prediction model (robot rigid part + ``law``)."""
    n = robot.n
    q_d = np.asarray(q_d, dtype=float).reshape(-1)
    p = law.params() if p is None else np.asarray(p, dtype=float)
    dt_pred = cfg.dt_pred if cfg.dt_pred is not None else dt
    F = discretize(robot.dynamics(law), dt_pred, cfg.integrator, 1, name="F_pred")
    theta_d = robot.theta_d(q_d, law)
    x_d = np.concatenate([q_d, theta_d, np.zeros(2 * n)])
    tau_g = robot.gravity(q_d) if cfg.gravity_compensation else np.zeros(n)
    u_max = np.asarray(cfg.u_max, dtype=float)
    if cfg.bound_on == "total":
        u_lb, u_ub = -u_max - tau_g, u_max - tau_g
    else:
        u_lb, u_ub = -u_max.copy(), u_max.copy()
    if np.any(u_lb > 0) or np.any(u_ub < 0):
        raise SetPointError("gravity compensation g(q_d) exceeds the torque bound: the set point "
                         "cannot be held")
    w = cfg.weights
    rows = []
    eye = np.eye(4 * n)
    for a, sl in ((w.theta, slice(n, 2 * n)), (w.thetadot, slice(3 * n, 4 * n)),
                  (w.link, slice(0, n)), (w.linkdot, slice(2 * n, 3 * n))):
        if a > 0:
            rows.append(np.sqrt(a) * eye[sl])
    Q = weight_matrix(cfg.lqr.Q, 4 * n)
    R = weight_matrix(cfg.lqr.R, n)
    R_stage = np.zeros((n, n))
    if w.lqr_stage:
        rows.append(_psd_sqrt(Q))
        R_stage = R
    C_stage = np.vstack(rows) if rows else np.zeros((0, 4 * n))
    A, B = linearize(F, x_d, tau_g, p)
    if cfg.lqr.enabled:
        S, K = dlqr_terminal(A, B, Q, R)
        S = cfg.lqr.scale * S
    else:
        S, K = np.zeros((4 * n, 4 * n)), np.zeros((n, 4 * n))
    tb = cfg.terminal_box
    return Problem(n=n, N=cfg.horizon, dt_pred=dt_pred, dt=dt, F=F, p=p, x_d=x_d, q_d=q_d,
                   theta_d=theta_d, tau_g=tau_g, u_lb=u_lb, u_ub=u_ub, C_stage=C_stage,
                   L_term=_psd_sqrt(S, square=True), S=S, K_lqr=K, a_smooth=w.smooth,
                   R_stage=R_stage,
                   box_steps=tb.steps, box_eps=tb.eps, box_hard=(tb.mode == "hard"),
                   rho1=tb.penalty_l1, rho2=tb.penalty_l2, robot=robot, law=law)


def _psd_sqrt(S: np.ndarray, square: bool = False) -> np.ndarray:
    """L with L'L = S for a symmetric PSD S (eigen-decomposition; tolerates singular S).
    rank(S) rows, or with ``square`` as many rows as S (zero rows for the null space)."""
    w, V = np.linalg.eigh(0.5 * (S + S.T))
    w = np.clip(w, 0.0, None)
    keep = w > 1e-14 * max(1.0, w.max(initial=0.0))
    if square:
        return np.where(keep[:, None], np.sqrt(w)[:, None] * V.T, 0.0)
    return (np.sqrt(w[keep])[:, None] * V[:, keep].T)


def _smooth_matrices(n: int, N: int):
    """D (nN, nN): (D U)_k = u_k - u_{k-1} with u_{-1} taken out; E (nN, n) adds -u_{-1}."""
    D = np.eye(n * N)
    D[n:, :-n] -= np.eye(n * (N - 1))
    E = np.zeros((n * N, n))
    E[:n] = np.eye(n)
    return D, E


class Controller:
    """Common closed-loop logic: warm start, fallback, torque assembly."""

    def __init__(self, prob: Problem):
        self.prob = prob
        n, N = prob.n, prob.N
        self.U = np.zeros((N, n))             # current plan of tau_MPC, (N, n)
        self.u_prev = np.zeros(n)
        self.fallback_steps = 0
        self._shift = prob.dt / prob.dt_pred  # plan shift per control step, in intervals

    # -- helpers ---------------------------------------------------------------------------
    def shifted(self, U: np.ndarray) -> np.ndarray:
        """The plan advanced by one control period (interpolated when dt_pred != Ts)."""
        N = U.shape[0]
        if abs(self._shift - 1.0) < 1e-12:
            return np.vstack([U[1:], U[-1:]])
        s = np.arange(N) + self._shift
        idx = np.arange(N)
        return np.column_stack([np.interp(s, idx, U[:, j]) for j in range(U.shape[1])])

    def clip(self, u: np.ndarray) -> np.ndarray:
        return np.clip(u, self.prob.u_lb, self.prob.u_ub)

    def set_params(self, p: np.ndarray) -> None:
        """New model parameters (e.g. a retrained GP): numbers change, the solver does not;
        the set point theta_d is re-solved with the new model."""
        self.prob.update_params(p)

    def reset(self, x0: np.ndarray) -> None:
        self.U[:] = 0.0
        self.u_prev[:] = 0.0
        self.fallback_steps = 0

    def step(self, x: np.ndarray) -> StepInfo:
        t0 = time.perf_counter()
        try:
            U, ok, iters, cost, msg = self._solve(np.asarray(x, dtype=float))
        except Exception as e:  # a solver crash must never stop the robot
            U, ok, iters, cost, msg = None, False, 0, float("nan"), f"{type(e).__name__}: {e}"
        elapsed = time.perf_counter() - t0
        if ok and U is not None and np.all(np.isfinite(U)):
            self.U = self.clip_plan(U)
            self.fallback_steps = 0
            status = OK
        else:
            ok = False
            self.fallback_steps += 1
            plan = self.shifted(self.U)
            if np.all(np.isfinite(plan)) and self.fallback_steps < self.prob.N:
                self.U = self.clip_plan(plan)
                status = FALLBACK_PLAN
            else:
                self.U = np.zeros_like(self.U)
                status = FALLBACK_GRAVITY
            self._on_failure()
        u = self.clip(self.U[0])
        if not np.all(np.isfinite(u)):
            u = np.zeros(self.prob.n)
            status = FALLBACK_GRAVITY
        self.u_prev = u
        return StepInfo(u_mpc=u, tau=u + self.prob.tau_g, status=status, solver_ok=bool(ok),
                        iterations=int(iters), solve_time=elapsed, cost=float(cost), message=msg)

    def clip_plan(self, U: np.ndarray) -> np.ndarray:
        return np.clip(U, self.prob.u_lb, self.prob.u_ub)

    def _on_failure(self) -> None:
        pass

    def _solve(self, x):  # -> (U (N, n), ok, iterations, cost, message)
        raise NotImplementedError


class _Buffered:
    """Zero-copy evaluation of a CasADi Function on preallocated numpy arrays.

    Converting numpy arrays to CasADi matrices costs tens of microseconds per argument on a
    2-core machine, more than the work itself; a FunctionBuffer reads and writes numpy memory.
    """

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self._buf, self._trigger = fn.buffer()
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        for i, a in enumerate(self.args):
            if a.size:
                self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self.res):
            if a.size:
                self._buf.set_res(i, memoryview(a))

    def __call__(self, *args):
        for dst, src in zip(self.args, args):
            if dst.size:
                dst[:] = np.ravel(src, order="F")
        self._trigger()
        return self.res


class RTIController(Controller):
    """Real-time iteration: one condensed Gauss-Newton QP per step, solved by daqp.

    Per step: one CasADi call rolls the shifted plan out from the measured state and returns
    the stage Jacobians A_k, B_k; the QP is condensed onto the input increments with BLAS
    (numpy) and solved by the QP plugin, both through zero-copy buffers.
    """

    FEAS_TOL = 1e-6  # accepted QP constraint violation, relative to max |u_max| (1e-4 at 100 Nm;
    # the same absolute number is applied to the box rows, in rad)

    def __init__(self, prob: Problem, qp_solver: str = "daqp", init_iterations: int = 20,
                 qp_max_iter: int = 1000, jit: bool = False, hessian_refresh: int = 1):
        super().__init__(prob)
        self.qp_max_iter = qp_max_iter
        self.hessian_refresh = max(1, int(hessian_refresh))
        self._since_refresh = 0
        n, N, nx = prob.n, prob.N, 4 * prob.n
        self.init_iterations = init_iterations
        xs, us, ps = ca.SX.sym("x", nx), ca.SX.sym("u", n), ca.SX.sym("p", prob.F.size1_in(2))
        xn = prob.F(xs, us, ps)
        stage = ca.Function("stage", [xs, us, ps],
                            [xn, ca.jacobian(xn, xs), ca.jacobian(xn, us)])
        acc = stage.mapaccum("rollout", N)
        x0m, Um, pm = ca.MX.sym("x0", nx), ca.MX.sym("U", n, N), ca.MX.sym("p", ps.numel())
        tgm = ca.MX.sym("tau_g", n)
        X, A, B = acc(x0m, Um + ca.repmat(tgm, 1, N), ca.repmat(pm, 1, N))
        lin = ca.Function("rti_lin", [x0m, Um, pm, tgm],
                          [ca.densify(X), ca.densify(A), ca.densify(B)])
        self.jit_error = ""
        if jit:
            from . import jit as _jit

            native = _jit.compiled(lin)
            self.jit_error = "" if native is not lin else _jit.LAST_ERROR
            lin = native
        self._rollout = _Buffered(lin)
        # gradient path (steps between Hessian refreshes): the rollout and the exact gradient
        # of the state cost by an adjoint sweep (lam_k = A_k' lam_{k+1} + w_k, g_k = B_k'
        # lam_{k+1}) with vector-Jacobian products of the stage: no Jacobian matrices
        tgs = ca.SX.sym("tg", n)
        Fst = ca.Function("Fst", [xs, us, ps, tgs], [prob.F(xs, us + tgs, ps)])
        lam, ws = ca.SX.sym("lam", nx), ca.SX.sym("w", nx)
        xn2 = prob.F(xs, us + tgs, ps)
        adj = ca.Function("adj", [lam, xs, us, ps, tgs, ws],
                          [ca.jtimes(xn2, xs, lam, True) + ws, ca.jtimes(xn2, us, lam, True)])
        xdm, Ltm = ca.MX.sym("x_d", nx), ca.MX.sym("L", nx, nx)
        Xr = Fst.mapaccum("roll", N)(x0m, Um, ca.repmat(pm, 1, N), ca.repmat(tgm, 1, N))
        dXr = Xr - ca.repmat(xdm, 1, N)
        Cs = ca.DM(prob.C_stage)
        LtL = ca.mtimes(Ltm.T, Ltm)
        Vs = ca.sumsqr(ca.mtimes(Ltm, dXr[:, N - 1]))
        W = ca.MX.zeros(nx, N)  # w_k = 2 C'C (x_k - x_d) for k = 1 .. N-1 (x_k = Xr[:, k-1])
        if prob.C_stage.shape[0] and N > 1:
            Vs += ca.sumsqr(ca.mtimes(Cs, dXr[:, : N - 1]))
            W = ca.horzcat(ca.MX.zeros(nx, 1), 2 * ca.mtimes(ca.mtimes(Cs.T, Cs),
                                                              dXr[:, : N - 1]))
        Xprev = ca.horzcat(x0m, Xr[:, : N - 1])  # x_0 .. x_{N-1}
        rev = list(range(N - 1, -1, -1))
        _, Grev = adj.mapaccum("adjoint", N)(2 * ca.mtimes(LtL, dXr[:, N - 1]), Xprev[:, rev],
                                             Um[:, rev], ca.repmat(pm, 1, N),
                                             ca.repmat(tgm, 1, N), W[:, rev])
        Gq = Grev[:, rev]
        Kb = prob.box_steps if prob.box_eps > 0 else 0
        ebox = ca.vec(dXr[n:2 * n, N - Kb:]) if Kb else ca.MX(0, 1)
        grad = ca.Function("rti_grad", [x0m, Um, pm, tgm, xdm, Ltm],
                           [ca.vec(Gq), ebox, Vs])
        if jit:
            grad = _jit.compiled(grad)
        self._grad = _Buffered(grad)
        self._D, self._E = _smooth_matrices(n, N)
        self._Hs = 2.0 * prob.a_smooth * (self._D.T @ self._D)
        self._Ru = np.kron(np.eye(N), prob.R_stage) if np.any(prob.R_stage) else None
        self._Hconst = self._Hs + 1e-9 * np.eye(n * N)
        if self._Ru is not None:
            self._Hconst += 2.0 * self._Ru
        self._ulb_tiled = np.tile(prob.u_lb, N)
        self._uub_tiled = np.tile(prob.u_ub, N)
        K = prob.box_steps if prob.box_eps > 0 else 0
        self._K = K
        self._nslack = 0 if (prob.box_hard or K == 0) else n * K
        nv = n * N + self._nslack
        ncon = (n * K if prob.box_hard else 2 * n * K)
        self._nv, self._ncon = nv, ncon
        self.qp_solver = qp_solver
        if qp_solver == "daqp":
            import daqp  # the DAQP C library: a workspace kept across steps (its working set
            # warm-starts the next solve)

            self._daqp = daqp
            self._model = None
            self._bu = np.empty(nv + ncon)
            self._bl = np.empty(nv + ncon)
            self._A1 = np.zeros((1, nv))
            self._bu1 = np.full(nv + 1, 1e30)
            self._bl1 = np.full(nv + 1, -1e30)
        elif self.hessian_refresh > 1:
            raise ValueError("hessian_refresh > 1 needs qp_solver daqp")
        else:
            opts = {"error_on_fail": False}
            if qp_solver == "qpoases":
                opts["printLevel"] = "none"
            elif qp_solver == "osqp":
                opts["osqp"] = {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9,
                                "max_iter": 50000, "polish": True}
            qp = ca.conic("rti_qp", qp_solver, {"h": ca.Sparsity.dense(nv, nv),
                                                "a": ca.Sparsity.dense(ncon, nv)}, opts)
            self._qp = _Buffered(qp)
        self._reg = 1e-9 * np.eye(nv)
        self._lbx = np.empty(nv)
        self._ubx = np.empty(nv)
        if self._nslack:
            self._lbx[n * N:] = 0.0
            self._ubx[n * N:] = np.inf
        self._H = np.zeros((nv, nv))
        self._G = np.zeros((N, nx, n * N))
        kk, jj = np.meshgrid(np.arange(N), np.arange(n), indexing="ij")
        self._bk, self._bj = kk.ravel(), (kk * n + jj).ravel()
        # stage cost rows: a diagonal selection (the report's design) or a general C_stage
        C = prob.C_stage
        diag_like = C.shape[0] > 0 and np.all(np.count_nonzero(C, axis=1) == 1)
        self._diag_stage = bool(diag_like)
        if diag_like:
            self._stage_rows = np.argmax(C != 0, axis=1)
            self._stage_w = C[np.arange(C.shape[0]), self._stage_rows]
        self._g = np.zeros(nv)
        self._A = np.zeros((ncon, nv))
        self._lba = np.zeros(ncon)
        self._uba = np.zeros(ncon)
        if self._nslack:
            m = n * K
            self._H[n * N:, n * N:] = 2.0 * prob.rho2 * np.eye(m)
            self._g[n * N:] = prob.rho1
            self._A[:m, n * N:] = -np.eye(m)
            self._A[m:, n * N:] = np.eye(m)
            self._lba[:m] = -np.inf
            self._uba[m:] = np.inf
        self._need_init = True

    def reset(self, x0):
        super().reset(x0)
        self._need_init = True

    def _qp_data(self, x0: np.ndarray, Ubar: np.ndarray):
        """Condensed QP in dU around the rollout of Ubar (N, n) from x0 (fills buffers)."""
        pr = self.prob
        n, N, nx = pr.n, pr.N, 4 * pr.n
        Xf, Af, Bf = self._rollout(x0, Ubar.T, pr.p, pr.tau_g)
        X = Xf.reshape(N, nx).T                      # (nx, N): x_1 .. x_N
        A = Af.reshape(N, nx, nx).transpose(0, 2, 1)  # A[k] = d x_{k+1} / d x_k
        B = Bf.reshape(N, n, nx).transpose(0, 2, 1)   # B[k] = d x_{k+1} / d u_k
        nU = n * N
        G = self._G                # G[k] = d x_{k+1} / dU, causal: columns > k zero
        G[self._bk, :, self._bj] = B.transpose(0, 2, 1).reshape(-1, nx)  # G[k][:, block k] = B_k
        for k in range(1, N):
            c = k * n
            np.matmul(A[k], G[k - 1, :, :c], out=G[k, :, :c])
        dX = X - pr.x_d[:, None]
        Lt = pr.L_term
        Cs = pr.C_stage
        if Cs.shape[0] and N > 1:
            if self._diag_stage:  # selection of state rows: fancy indexing, no products
                Ys = (G[:-1, self._stage_rows, :] * self._stage_w[None, :, None])
                rs = (dX[self._stage_rows, :-1] * self._stage_w[:, None]).T.reshape(-1)
            else:
                Ys = Cs @ G[:-1]
                rs = (Cs @ dX[:, :-1]).T.reshape(-1)
            Y = np.concatenate([Ys.reshape(-1, nU), Lt @ G[-1]])
            r = np.concatenate([rs, Lt @ dX[:, -1]])
        else:
            Y, r = Lt @ G[-1], Lt @ dX[:, -1]
        u_flat = Ubar.reshape(-1)
        H, g = self._H, self._g
        Hu = H[:nU, :nU]
        np.matmul(Y.T, Y, out=Hu)
        Hu *= 2.0
        Hu += self._Hconst       # smoothness, input weight and a 1e-9 regularisation
        np.matmul(Y.T, r, out=g[:nU])
        g[:nU] *= 2.0
        cost0 = float(r @ r) + self._input_terms(u_flat)
        K = self._K
        if K:
            th = slice(n, 2 * n)
            Gth = G[N - K:, th, :].reshape(n * K, nU)   # rows (k, joint), k = N-K+1 .. N
            e = (dX[th, N - K:]).T.reshape(-1)          # theta_k - theta_d
            eps = pr.box_eps
            if pr.box_hard:
                self._A[:, :nU] = Gth
                self._lba[:] = -eps - e
                self._uba[:] = eps - e
            else:
                m = n * K
                self._A[:m, :nU] = Gth
                self._A[m:, :nU] = Gth
                self._uba[:m] = eps - e
                self._lba[m:] = -eps - e
        return cost0

    def _input_terms(self, u_flat: np.ndarray) -> float:
        """Add the input costs (smoothness, u'Ru) to g and set the bounds on dU; returns
        their cost at the linearisation point. g[:nU] holds the state-cost gradient."""
        pr = self.prob
        nU = u_flat.size
        srow = self._D @ u_flat - self._E @ self.u_prev
        g = self._g
        g[:nU] += 2.0 * pr.a_smooth * (self._D.T @ srow)
        cost = pr.a_smooth * float(srow @ srow)
        if self._Ru is not None:
            Ru = self._Ru @ u_flat
            g[:nU] += 2.0 * Ru
            cost += float(u_flat @ Ru)
        np.subtract(self._ulb_tiled, u_flat, out=self._lbx[:nU])
        np.subtract(self._uub_tiled, u_flat, out=self._ubx[:nU])
        return cost

    def _qp_gradient(self, x0: np.ndarray, Ubar: np.ndarray) -> float:
        """Between Hessian refreshes: new gradient and constraint values, same H and A.

        The gradient of the state cost comes exactly from an adjoint sweep through the rollout
        and the constraint values are exact; the Hessian and the terminal-box rows' Jacobian
        are those of the last refresh. A fixed point (dU = 0) is a KKT point of the exact
        problem whenever no terminal-box row is active (with active rows, stationarity holds
        with the box Jacobian of the last refresh, at most hessian_refresh - 1 steps old).
        """
        pr = self.prob
        n, N = pr.n, pr.N
        nU = n * N
        gs, e, Vs = self._grad(x0, Ubar.T, pr.p, pr.tau_g, pr.x_d, pr.L_term)
        u_flat = Ubar.reshape(-1)
        self._g[:nU] = gs
        cost0 = float(Vs[0]) + self._input_terms(u_flat)
        if self._K:
            eps = pr.box_eps
            if pr.box_hard:
                self._lba[:] = -eps - e
                self._uba[:] = eps - e
            else:
                m = n * self._K
                self._uba[:m] = eps - e
                self._lba[m:] = -eps - e
        return cost0

    def _solve_qp(self, refresh: bool = True):
        """Solve the QP in the buffers -> (solution (nv,), cost, ok, iterations, message).
        With ``refresh`` False only g and the bounds changed since the last solve."""
        if self.qp_solver == "daqp":
            return self._solve_daqp(refresh)
        sol, cost, _, _ = self._qp(self._H, self._g, self._A, self._lba, self._uba,
                                   self._lbx, self._ubx)
        return sol, float(cost[0]), True, 1, ""

    def _solve_daqp(self, refresh: bool):
        """DAQP with a workspace kept across steps: its working set warm-starts the next
        solve, and without a refresh the factorisation of H is reused."""
        nv = self._nv
        big = 1e30
        np.minimum(self._ubx, big, out=self._bu[:nv])
        np.maximum(self._lbx, -big, out=self._bl[:nv])
        if self._ncon:
            np.minimum(self._uba, big, out=self._bu[nv:])
            np.maximum(self._lba, -big, out=self._bl[nv:])
        A, bu, bl = self._A, self._bu, self._bl
        if not self._ncon:  # DAQP wants at least one general row: a free dummy row
            A, bu, bl = self._A1, self._bu1, self._bl1
            bu[:nv], bl[:nv] = self._bu[:nv], self._bl[:nv]
        if self._model is None:
            self._model = self._daqp.Model()
            self._model.settings = {"iter_limit": int(self.qp_max_iter)}
            flag = self._model.setup(self._H, self._g, A, bu, bl)
        elif refresh:
            flag = self._model.update(H=self._H, f=self._g, A=A, bupper=bu, blower=bl)
        else:
            flag = self._model.update(f=self._g, bupper=bu, blower=bl)
        flag = flag[0] if isinstance(flag, tuple) else flag
        if flag is not None and flag < 0:
            self._model = None
            return np.full(nv, np.nan), float("nan"), False, 0, f"daqp setup failed ({flag})"
        x, f, flag, info = self._model.solve()
        ok = flag >= 1
        if not ok:
            self._model = None  # start the next solve from a clean workspace
        return np.asarray(x), float(f), ok, int(info["iterations"]), \
            ("" if ok else f"daqp exit flag {flag}")

    def _qp_step(self, x0, Ubar, refresh: bool = True):
        cost0 = self._qp_data(x0, Ubar) if refresh else self._qp_gradient(x0, Ubar)
        sol, qcost, ok, iters, msg = self._solve_qp(refresh)
        pr = self.prob
        nU = pr.n * pr.N
        if ok and not np.all(np.isfinite(sol)):
            ok, msg = False, "QP returned non-finite numbers"
        if ok:  # verify primal feasibility ourselves (solvers differ in what they report)
            viol = max(float(np.max(self._lbx - sol, initial=0.0)),
                       float(np.max(sol - self._ubx, initial=0.0)))
            if self._ncon:
                a = self._A @ sol
                viol = max(viol, float(np.max(self._lba - a, initial=0.0)),
                           float(np.max(a - self._uba, initial=0.0)))
            if viol > self.FEAS_TOL * max(1.0, float(np.abs(pr.u_ub).max())):
                ok, msg = False, f"QP solution violates constraints by {viol:.2e}"
        U = Ubar + sol[:nU].reshape(pr.N, pr.n)
        return U, ok, iters, cost0 + qcost, msg

    def _solve(self, x):
        if self._need_init:
            # preparation at start: iterate the Gauss-Newton QP to convergence
            U = self.U.copy()
            ok, it_total, cost, msg = False, 0, np.nan, ""
            for _ in range(self.init_iterations):
                Un, ok, it, cost, msg = self._qp_step(x, U)
                it_total += it
                if not ok:
                    break
                converged = np.max(np.abs(Un - U)) < 1e-6
                U = self.clip_plan(Un)
                if converged:
                    break
            self._need_init = not ok
            self._since_refresh = 0
            return U, ok, it_total, cost, msg
        self._since_refresh += 1
        refresh = self._since_refresh >= self.hessian_refresh
        if refresh:
            self._since_refresh = 0
        return self._qp_step(x, self.shifted(self.U), refresh)

    def set_params(self, p):
        super().set_params(p)
        self._since_refresh = self.hessian_refresh  # a new model: new Jacobians next step

    def _on_failure(self):
        self._need_init = False
        self._since_refresh = self.hessian_refresh  # refresh at the next step


class IpoptController(Controller):
    """Converged reference: multiple shooting NLP solved by IPOPT, warm-started."""

    def __init__(self, prob: Problem, tol=1e-8, max_iter=200, hessian="exact"):
        super().__init__(prob)
        n, N, nx = prob.n, prob.N, 4 * prob.n
        K = prob.box_steps
        soft = (not prob.box_hard) and K > 0
        X = ca.SX.sym("X", nx, N + 1)
        U = ca.SX.sym("U", n, N)
        Sl = ca.SX.sym("S", n, K if soft else 0)
        x0 = ca.SX.sym("x0", nx)
        up = ca.SX.sym("uprev", n)
        pp = ca.SX.sym("p", prob.F.size1_in(2))
        xd = ca.SX.sym("x_d", nx)  # a parameter: the set point follows a retrained model
        thd = xd[n:2 * n]
        Cs, Lt = ca.DM(prob.C_stage), ca.DM(prob.L_term)
        J = 0
        g = [X[:, 0] - x0]
        lbg, ubg = [np.zeros(nx)], [np.zeros(nx)]
        for k in range(N):
            if k >= 1 and prob.C_stage.shape[0]:
                r = Cs @ (X[:, k] - xd)
                J += ca.dot(r, r)
            du = U[:, k] - (up if k == 0 else U[:, k - 1])
            J += prob.a_smooth * ca.dot(du, du) + ca.bilin(ca.DM(prob.R_stage), U[:, k], U[:, k])
            g.append(prob.F(X[:, k], U[:, k] + ca.DM(prob.tau_g), pp) - X[:, k + 1])
            lbg.append(np.zeros(nx))
            ubg.append(np.zeros(nx))
        rN = Lt @ (X[:, N] - xd)
        J += ca.dot(rN, rN)
        for j, k in enumerate(range(N - K + 1, N + 1)):
            e = X[n:2 * n, k] - thd
            if soft:
                g += [e - Sl[:, j], e + Sl[:, j]]
                lbg += [np.full(n, -np.inf), np.full(n, -prob.box_eps)]
                ubg += [np.full(n, prob.box_eps), np.full(n, np.inf)]
            else:
                g.append(e)
                lbg.append(np.full(n, -prob.box_eps))
                ubg.append(np.full(n, prob.box_eps))
        if soft:
            J += prob.rho1 * ca.sum1(ca.vec(Sl)) + prob.rho2 * ca.sumsqr(Sl)
        w = ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(Sl))
        self._nX, self._nU, self._nS = nx * (N + 1), n * N, Sl.numel()
        opts = {"ipopt.tol": tol, "ipopt.max_iter": max_iter, "ipopt.print_level": 0,
                "print_time": False, "ipopt.sb": "yes", "error_on_fail": False,
                "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-3,
                "ipopt.warm_start_bound_push": 1e-8, "ipopt.warm_start_mult_bound_push": 1e-8}
        if hessian == "limited-memory":
            opts["ipopt.hessian_approximation"] = "limited-memory"
        self._nlp = ca.nlpsol("ref", "ipopt", {"x": w, "f": J, "g": ca.vertcat(*g),
                                               "p": ca.vertcat(x0, up, pp, xd)}, opts)
        self._lbg, self._ubg = np.concatenate(lbg), np.concatenate(ubg)
        lbw = np.concatenate([np.full(self._nX, -np.inf), np.tile(prob.u_lb, N),
                              np.zeros(self._nS)])
        ubw = np.concatenate([np.full(self._nX, np.inf), np.tile(prob.u_ub, N),
                              np.full(self._nS, np.inf)])
        self._lbw, self._ubw = lbw, ubw
        self._sim = prob.F
        self._w = None
        self._lam_g = None
        self._lam_x = None

    def reset(self, x0):
        super().reset(x0)
        self._w = None

    def _guess(self, x, Ug):
        pr = self.prob
        xs = [x]
        for k in range(pr.N):
            xs.append(np.asarray(pr.F(xs[-1], Ug[k] + pr.tau_g, pr.p)).reshape(-1))
        Xg = np.column_stack(xs)
        Sg = np.zeros(self._nS)
        return np.concatenate([Xg.T.reshape(-1), Ug.reshape(-1), Sg])

    def _solve(self, x):
        pr = self.prob
        Ug = self.shifted(self.U) if self._w is not None else self.U
        w0 = self._guess(x, Ug)
        args = dict(x0=w0, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg,
                    p=np.concatenate([x, self.u_prev, pr.p, pr.x_d]))
        if self._lam_g is not None:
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
        U = w[self._nX:self._nX + self._nU].reshape(pr.N, pr.n)
        return U, ok, int(st.get("iter_count", 0)), float(sol["f"]), st.get("return_status", "")

    def _on_failure(self):
        self._lam_g = None
        self._lam_x = None


def build_controller(robot, law, cfg: MPCConfig, dt: float, q_d, p=None) -> Controller:
    """A ready NMPC for the prediction model (robot's rigid part + ``law``)."""
    prob = build_problem(robot, law, cfg, dt, q_d, p)
    if cfg.solver == "rti":
        return RTIController(prob, qp_solver=cfg.qp_solver, qp_max_iter=cfg.qp_max_iter,
                             jit=cfg.jit, hessian_refresh=cfg.hessian_refresh)
    return IpoptController(prob, tol=cfg.ipopt.tol, max_iter=cfg.ipopt.max_iter,
                           hessian=cfg.ipopt.hessian)
