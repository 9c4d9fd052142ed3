"""Explicit integrators as CasADi step Functions.

``discretize(f, h, method, substeps)`` turns a continuous Function f(x, u, p) -> xdot into a
step Function F(x, u, p) -> x(t + h) with the input held constant (zero-order hold):

* ``euler``: x + h f(x, u) (report eq. 39);
* ``rk4``: the classic fourth-order Runge-Kutta step.

With ``substeps`` > 1 the interval h is split into equal sub-steps (a plant that integrates
more finely than the predictor).
"""

from __future__ import annotations

import casadi as ca

METHODS = ("euler", "rk4")


def euler_step(f, x, u, p, h):
    return x + h * f(x, u, p)


def rk4_step(f, x, u, p, h):
    k1 = f(x, u, p)
    k2 = f(x + h / 2 * k1, u, p)
    k3 = f(x + h / 2 * k2, u, p)
    k4 = f(x + h * k3, u, p)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def substep_states(f, x, u, p, h, method: str = "euler", substeps: int = 1) -> list:
    """States after each of ``substeps`` equal sub-steps of an interval h (numeric or
    symbolic) with the input held: [x(h/m), x(2h/m), ..., x(h)]."""
    if method not in METHODS:
        raise ValueError(f"integrator must be one of {', '.join(METHODS)}, got {method!r}")
    if substeps < 1:
        raise ValueError("substeps must be >= 1")
    step = euler_step if method == "euler" else rk4_step
    out = []
    xn = x
    hs = h / substeps
    for _ in range(substeps):
        xn = step(f, xn, u, p, hs)
        out.append(xn)
    return out


def discretize(
    f: ca.Function, h: float, method: str = "euler", substeps: int = 1, name: str = "F"
) -> ca.Function:
    """Step Function F(x, u, p) -> x+ over an interval h [s]."""
    x = ca.SX.sym("x", f.size1_in(0))
    u = ca.SX.sym("u", f.size1_in(1))
    p = ca.SX.sym("p", f.size1_in(2))
    xn = substep_states(f, x, u, p, h, method, substeps)[-1]
    return ca.Function(name, [x, u, p], [xn], ["x", "u", "p"], ["xnext"])
