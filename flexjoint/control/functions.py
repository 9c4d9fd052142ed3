"""CasADi building blocks of the RTI solver: compiled functions and zero-copy calls.

* :func:`rti_functions`: the two functions one RTI step needs, built from a :class:`Problem`:
  ``rti_lin`` (x0, U, p, T_ff) -> (X, A, B), the rollout of the plan and the stage Jacobians
  (a ``mapaccum`` over the horizon; in zero-order mode also G, the stages' sensitivity to a
  disturbance on psi), and ``rti_grad`` (x0, U, p, T_ff, X_ref, L) -> (g, e, V),
  the exact gradient of the state cost by an adjoint sweep (lam_k = A_k' lam_{k+1} + w_k,
  g_k = B_k' lam_{k+1}, vector-Jacobian products, no Jacobian matrices), the terminal-box
  values and the state cost. T_ff (n, N) is the torque added to each interval's tau_MPC
  (g(q_d) repeated for a set point, the flatness feedforward when tracking), X_ref (4n, N) the
  state reference of x_1 .. x_N (x_d repeated for a set point): parameters, never rebuilt.
* :func:`compiled` (:mod:`.compile_cache`, re-exported here): C code of a Function, compiled
  once with the system compiler into a cache folder, keyed by the generated source.
* :class:`Buffered`: evaluation on preallocated numpy arrays (a CasADi FunctionBuffer):
  converting numpy arrays to CasADi matrices costs tens of microseconds per argument, more
  than the work itself.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from .compile_cache import cache_dir, compiled
from .problem import Problem
from .zero_order import disturbed_step


class Buffered:
    """Zero-copy evaluation of a CasADi Function: ``args`` and ``res`` are numpy arrays
    (flat, column-major) that the Function reads and writes in place."""

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self._buf, self._trigger = fn.buffer()
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._copy_to: list[np.ndarray | None] = [a if a.size else None for a in self.args]
        for i, a in enumerate(self.args):
            if a.size:
                self._buf.set_arg(i, memoryview(a))  # type: ignore[arg-type, call-arg]
        for i, a in enumerate(self.res):
            if a.size:
                self._buf.set_res(i, memoryview(a))  # type: ignore[arg-type, call-arg]

    def bind(self, inputs: dict[int, np.ndarray], outputs: dict[int, np.ndarray]) -> None:
        """Let the Function read inputs and write outputs in place in the given arrays
        (contiguous float64 of the right size, alive as long as this object): a caller's own
        buffers, no copies. ``__call__`` ignores what is passed for a bound input (the
        Function reads the bound array: a caller writes it in place, never rebinds it)."""
        for i, a in inputs.items():
            a = self._flat(a, self.fn.nnz_in(i))
            self.args[i] = a
            self._copy_to[i] = None
            if a.size:
                self._buf.set_arg(i, memoryview(a))  # type: ignore[arg-type, call-arg]
        for i, a in outputs.items():
            a = self._flat(a, self.fn.nnz_out(i))
            self.res[i] = a
            if a.size:
                self._buf.set_res(i, memoryview(a))  # type: ignore[arg-type, call-arg]

    @staticmethod
    def _flat(a: np.ndarray, nnz: int) -> np.ndarray:
        """The flat view of a bound array (checked before reshaping: a reshape of a strided
        array is a copy, and a bound copy would be read or written by nobody)."""
        if a.dtype != np.float64 or a.size != nnz or not a.flags.c_contiguous:
            raise ValueError(f"a bound buffer must be {nnz} contiguous float64, got {a.shape}")
        flat = a.reshape(-1)
        assert flat.size == 0 or np.shares_memory(flat, a)
        return flat

    def warm(self) -> None:
        """Run the Function once on its current inputs, its outputs put back as they were:
        nothing this object's caller reads changes. Before the clock: the first call of a
        compiled library's function faults its code pages in (the GP-laden gradient step's
        first call in a loop took twice its time), and the first call of this object its
        own work memory and outputs (until stop 35 the call ran in a second object's
        buffers: a background job's first rollout pieces then took 30-40 page faults each,
        0.30-0.37 ms against 0.17-0.18 with the call here). Not while another thread
        evaluates this object (they would share its work memory)."""
        saved = [r.copy() for r in self.res]
        try:
            self._trigger()
        except RuntimeError:  # (CasADi's: a warm-up on inputs not set yet may fail; the
            pass  # loop's own calls report their failures)
        finally:
            for r, s in zip(self.res, saved):
                r[:] = s

    def __call__(self, *args) -> list[np.ndarray]:
        for dst, src in zip(self._copy_to, args):
            if dst is not None:  # (the method: np.ravel's wrapper costs 1 us a call)
                dst[:] = src.ravel(order="F") if isinstance(src, np.ndarray) else np.ravel(src, "F")
        self._trigger()
        return self.res


def _rti_stage(prob: Problem, chained: bool) -> ca.Function:
    """One stage of ``rti_lin``: (x, u, p) -> (x+, A, B[, G])."""
    n, nx = prob.n, 4 * prob.n
    xs, us, ps = ca.SX.sym("x", nx), ca.SX.sym("u", n), ca.SX.sym("p", prob.F.size1_in(2))
    if chained:
        from .sensitivity import chained_stage

        outs = chained_stage(prob, xs, us, ps, with_g=prob.zo_gamma > 0)
    elif prob.zo_gamma > 0:  # the zero-order propagation's G_k from the same pass
        xn, Gw = disturbed_step(prob, xs, us, ps)
        outs = [xn, ca.jacobian(xn, xs), ca.jacobian(xn, us), Gw]
    else:
        xn = prob.F(xs, us, ps)
        outs = [xn, ca.jacobian(xn, xs), ca.jacobian(xn, us)]
    return ca.Function("stage", [xs, us, ps], outs)


def _rti_lin_over(prob: Problem, stage: ca.Function, M: int, name: str) -> ca.Function:
    """``rti_lin`` over M stages: (x0, U (n, M), p, T_ff (n, M)) -> the rollout and its
    stage Jacobians, M stages side by side (a mapaccum of ``stage``)."""
    n, nx = prob.n, 4 * prob.n
    acc = stage.mapaccum("rollout", M)
    x0m, Um, pm = ca.MX.sym("x0", nx), ca.MX.sym("U", n, M), ca.MX.sym("p", stage.numel_in(2))
    tgm = ca.MX.sym("T_ff", n, M)
    res = acc(x0m, Um + tgm, ca.repmat(pm, 1, M))
    return ca.Function(name, [x0m, Um, pm, tgm], [ca.densify(r) for r in res])


def rti_lin_part(prob: Problem, M: int, chained: bool = False) -> ca.Function:
    """``rti_lin`` over the first M stages (``rti_lin_<M>``): the same stage code, so the
    two parts of a horizon, the second from the first's last state, give the whole
    horizon's rollout bit for bit (the interleaved refresh's rollout in two pieces)."""
    return _rti_lin_over(prob, _rti_stage(prob, chained), M, f"rti_lin_{M}")


def rti_functions(prob: Problem, chained: bool = False) -> tuple[ca.Function, ca.Function]:
    """(rti_lin, rti_grad) of the module docstring for ``prob`` (on CasADi's VM); with
    ``chained`` the stage Jacobians of rti_lin are chained through the integrator with the
    law's Jacobian formed once per evaluation (:mod:`flexjoint.control.sensitivity`)."""
    n, N, nx = prob.n, prob.N, 4 * prob.n
    xs, us, ps = ca.SX.sym("x", nx), ca.SX.sym("u", n), ca.SX.sym("p", prob.F.size1_in(2))
    lin = _rti_lin_over(prob, _rti_stage(prob, chained), N, "rti_lin")
    x0m, Um, pm = ca.MX.sym("x0", nx), ca.MX.sym("U", n, N), ca.MX.sym("p", ps.numel())
    tgm = ca.MX.sym("T_ff", n, N)
    tgs = ca.SX.sym("tg", n)
    Fst = ca.Function("Fst", [xs, us, ps, tgs], [prob.F(xs, us + tgs, ps)])
    lam, ws = ca.SX.sym("lam", nx), ca.SX.sym("w", nx)
    xn2 = prob.F(xs, us + tgs, ps)
    adj = ca.Function(
        "adj",
        [lam, xs, us, ps, tgs, ws],
        [ca.jtimes(xn2, xs, lam, True) + ws, ca.jtimes(xn2, us, lam, True)],
    )
    xdm, Ltm = ca.MX.sym("X_ref", nx, N), ca.MX.sym("L", nx, nx)
    if chained:  # the rollout keeps each stage's psi and its Jacobian for the adjoint
        from .sensitivity import chained_adjoint

        step_d, adj = chained_adjoint(prob)  # (adj: the plain one's inputs, D for p)
        Xr, Padj = step_d.mapaccum("roll", N)(x0m, Um, ca.repmat(pm, 1, N), tgm)
    else:
        Xr = Fst.mapaccum("roll", N)(x0m, Um, ca.repmat(pm, 1, N), tgm)
        Padj = ca.repmat(pm, 1, N)
    dXr = Xr - xdm
    cost = prob.cost
    LtL = ca.mtimes(Ltm.T, Ltm)
    Vs = ca.sumsqr(cost.terminal_residual(dXr[:, N - 1], L=Ltm))
    W = ca.MX.zeros(nx, N)  # w_k = 2 C'C (x_k - x_d) for k = 1 .. N-1 (x_k = Xr[:, k-1])
    if cost.has_stage and N > 1:
        Cs = ca.DM(cost.C)
        Vs += ca.sumsqr(cost.stage_residual(dXr[:, : N - 1]))
        W = ca.horzcat(ca.MX.zeros(nx, 1), 2 * ca.mtimes(ca.mtimes(Cs.T, Cs), dXr[:, : N - 1]))
    Xprev = ca.horzcat(x0m, Xr[:, : N - 1])  # x_0 .. x_{N-1}
    rev = list(range(N - 1, -1, -1))
    _, Grev = adj.mapaccum("adjoint", N)(
        2 * ca.mtimes(LtL, dXr[:, N - 1]),
        Xprev[:, rev],
        Um[:, rev],
        Padj[:, rev] if chained else Padj,
        tgm[:, rev],
        W[:, rev],
    )
    Gq = Grev[:, rev]
    K = prob.box_rows
    th = prob.layout.theta
    ebox = ca.vec(dXr[th, N - K :]) if K else ca.MX(0, 1)
    outs = [ca.vec(Gq), ebox, Vs]
    if prob.has_link_limits:  # the link angles along the rollout, for the limits' bounds
        outs.append(ca.vec(Xr[prob.layout.q, :]))
    grad = ca.Function("rti_grad", [x0m, Um, pm, tgm, xdm, Ltm], outs)
    return lin, grad


def rti_grad_qp(prob: Problem, grad: ca.Function) -> ca.Function | None:
    """The gradient step's QP data in one call: ``grad`` (of :func:`rti_functions`) and the
    input terms and bounds that :meth:`CondensedQP.gradient_only` computes in numpy, with the
    same operations in the same order (bit for bit the same numbers), so a gradient step
    costs one compiled call instead of a dozen small numpy ones. None where the cost has an
    input weight R (numpy's product with it may sum in another order).

    Inputs: x0, U (n, N), p, u_prev (n,), T_ff, X_ref, lbu, ubu (n, N) the stage bounds on
    tau_MPC, L, then the row limits blo, bhi (nK,) of the terminal box and llo, lhi (nN,) of
    the link limits (back-offs applied) and the cautious cost's gradient varg (nN,); zero-
    size where absent. Outputs: Vs (the state cost), srow (nN,) the smoothing residual, g (nN,),
    lbx, ubx (nN,) the bounds on dU, the box rows' lower and upper bounds (nK,), the link
    rows' (nN,)."""
    cost = prob.cost
    if cost.has_input_weight:
        return None
    n, N, nx = prob.n, prob.N, 4 * prob.n
    K = prob.box_rows
    nL = n * N if prob.has_link_limits else 0
    nV = n * N if prob.var_weight > 0 else 0
    sym = ca.MX.sym
    x0, U, p = sym("x0", nx), sym("U", n, N), sym("p", grad.size1_in(2))
    tg, xr, up = sym("T_ff", n, N), sym("X_ref", nx, N), sym("u_prev", n)
    lbu, ubu, Lt = sym("lbu", n, N), sym("ubu", n, N), sym("L", nx, nx)
    blo, bhi, llo, lhi, varg = (
        sym("blo", n * K),
        sym("bhi", n * K),
        sym("llo", nL),
        sym("lhi", nL),
        sym("varg", nV),
    )
    out = grad(x0, U, p, tg, xr, Lt)
    gs, e, Vs = out[0], out[1], out[2]
    # srow = (u_0 - u_prev, u_1 - u_0, ...), gD = D' srow (condense._input_terms)
    srow = U - ca.horzcat(up, U[:, : N - 1])
    gD = ca.horzcat(srow[:, : N - 1] - srow[:, 1:], srow[:, N - 1]) if N > 1 else srow
    g = gs + (2.0 * cost.smooth) * ca.vec(gD)
    if nV:
        g = g + varg
    outs = [Vs, ca.vec(srow), g, ca.vec(lbu - U), ca.vec(ubu - U)]
    outs += [blo - e, bhi - e] if K else [ca.MX(0, 1), ca.MX(0, 1)]
    if nL:
        qs = out[3]
        outs += [llo - qs, lhi - qs]
    else:
        outs += [ca.MX(0, 1), ca.MX(0, 1)]
    ins = [x0, U, p, up, tg, xr, lbu, ubu, Lt, blo, bhi, llo, lhi, varg]
    return ca.Function("rti_grad", ins, [ca.densify(o) for o in outs])


def bind_fused_gradient(
    fn: Buffered, L: np.ndarray, tff: np.ndarray, refs: Any, qp: Any, varg: np.ndarray
) -> None:
    """Bind the fused gradient step (functions.rti_grad_qp) ``fn`` to read the feedforward
    ``tff`` (the flat layout of T_ff), the references and stage bounds of ``refs`` (a
    Problem, or a worker's StepReferences), the rows' limits of ``qp`` and the cautious
    cost's gradient ``varg`` in place, and to write g and the bounds into ``qp``'s buffers;
    L: the cost's factor, flat (constant)."""
    fn.args[8][:] = L
    fn.bind(
        {
            4: tff,  # (column-major arrays: their .T is the flat layout)
            5: refs.X_ref.T,
            6: refs.stage_lb,  # (N, n) row-major: (k, joint), the same layout
            7: refs.stage_ub,
            9: qp.box_lo,
            10: qp.box_hi,
            11: qp.link_lo,
            12: qp.link_hi,
            13: varg,
        },
        qp.fused_outputs(),
    )


__all__ = [
    "Buffered",
    "compiled",
    "cache_dir",
    "rti_functions",
    "rti_grad_qp",
    "bind_fused_gradient",
]
