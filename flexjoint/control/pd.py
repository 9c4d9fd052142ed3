"""The classical baseline: PD on the motor angle with gravity compensation at the set point.

Tomei's regulator for elastic joints (P. Tomei, "A simple PD controller for robots with elastic
joints", IEEE TAC 36(10), 1991):

    tau = Kp (theta_d - theta) - Kd thetadot + g(q_d),
    theta_d from g(q_d) + psi(q_d - theta_d) = 0

(report eq. 42, with the controller's own elastic law). The closed loop is globally
asymptotically stable when Kp is large enough against the gravity gradient (the smallest
eigenvalue of the joint-plus-controller stiffness above max ||dg/dq||) and Kd > 0. The torque is
bounded like the NMPC's (``mpc.u_max`` on tau - g(q_d), or on tau with ``bound_on: total``).
No optimisation: the "plan" is the current torque held over the horizon (for the fallback
logic of :class:`~flexjoint.control.base.Controller`, which never triggers here).
"""

from __future__ import annotations

import numpy as np

from .base import Controller, SolveResult
from .problem import Problem


class PDController(Controller):
    """u = Kp (theta_d - theta) - Kd thetadot, applied as tau = u + g(q_d) (module docstring).
    kp [Nm/rad], kd [Nm s/rad]: (n,) per joint."""

    def __init__(self, prob: Problem, kp, kd):
        super().__init__(prob)
        self.kp = np.asarray(kp, dtype=float)
        self.kd = np.asarray(kd, dtype=float)

    def solve(self, x: np.ndarray) -> SolveResult:
        lay = self.prob.layout
        ref = self.prob.x_ref_now  # (theta_d, 0) at a set point; the flatness reference when
        # tracking (tau = u + its feedforward torque)
        u = self.kp * (ref[lay.theta] - x[lay.theta]) + self.kd * (
            ref[lay.thetadot] - x[lay.thetadot]
        )
        return SolveResult(np.tile(u, (self.prob.N, 1)), True, 0, 0.0)


__all__ = ["PDController"]
