"""Excitation of the true plant for data collection (report sec. 4; sources of
:mod:`flexjoint.config.learning`), as pure functions of explicit arguments and a
``numpy.random.Generator``: open-loop torques from random smooth references (a), sums of sines
(b), bang-bang pulses (c), the open-loop rollout of the plant, and the measurement model
(Gaussian noise, zero-phase smoothing of thetadot).

Shapes: n joints; a trajectory of N steps has x (N+1, 4n) with x = (q, theta, qdot, thetadot)
[rad, rad/s], tau (N, n) [Nm] held over [t_k, t_k+1).
"""

from __future__ import annotations

import numpy as np

from ..config.learning import ExcitingSource, ExtremeSource, HoldoutSource, OpenLoopSource
from ..model.layout import StateLayout, joint_vector

# ---------------------------------------------------------------------------------------------
# plant roll-out
# ---------------------------------------------------------------------------------------------


def plant_rollout_function(
    robot,
    dt: float,
    n_steps: int,
    integrator: str = "euler",
    substeps: int = 1,
    kp: float = 0.0,
    kd: float = 0.0,
):
    """CasADi Function (x0 (4n,), W (3n, N)) -> (X (4n, N), TAU (n, N)) rolling the TRUE plant
    over N steps of dt with torque tau_k = tau_ff_k + kp (q_ref_k - theta_k) + kd (qd_ref_k -
    thd_k), W's columns (tau_ff, q_ref, qd_ref), held constant over each step (ZOH)."""
    import casadi as ca

    from ..model.integrators import discretize

    n = robot.n
    F = discretize(robot.dynamics(), dt, integrator, substeps)
    lay = StateLayout(n)
    x = ca.SX.sym("x", 4 * n)
    w = ca.SX.sym("w", 3 * n)  # (tau_ff, q_ref, qd_ref)
    th, thd = x[lay.theta], x[lay.thetadot]
    tau = w[:n] + kp * (w[n : 2 * n] - th) + kd * (w[2 * n :] - thd)
    step = ca.Function("cl_step", [x, w], [F(x, tau, ca.DM.zeros(0)), tau])
    return step.mapaccum("rollout", n_steps)


def rollout(
    robot,
    x0,
    tau_ff,
    dt: float,
    integrator: str = "euler",
    substeps: int = 1,
    kp: float = 0.0,
    kd: float = 0.0,
    q_ref=None,
    qd_ref=None,
):
    """Run the true plant open loop (optionally with the motor PD) from x0 (4n,).

    tau_ff (N, n) [Nm]; q_ref, qd_ref (N, n) only needed with kp, kd. Returns x (N+1, 4n) and
    the applied tau (N, n)."""
    tau_ff = np.atleast_2d(np.asarray(tau_ff, dtype=float))
    N, n = tau_ff.shape
    q_ref = np.zeros((N, n)) if q_ref is None else np.asarray(q_ref, dtype=float)
    qd_ref = np.zeros((N, n)) if qd_ref is None else np.asarray(qd_ref, dtype=float)
    G = plant_rollout_function(robot, dt, N, integrator, substeps, kp, kd)
    W = np.hstack([tau_ff, q_ref, qd_ref]).T
    Xs, TAU = G(np.asarray(x0, dtype=float), W)
    x = np.vstack([np.asarray(x0, dtype=float)[None, :], np.asarray(Xs).T])
    return x, np.asarray(TAU).T


# ---------------------------------------------------------------------------------------------
# excitations (pure functions of explicit arguments and a Generator)
# ---------------------------------------------------------------------------------------------


def _weights(rng: np.random.Generator, k: int, n: int) -> np.ndarray:
    """(k, n) positive weights summing to 1 along k."""
    w = rng.uniform(0.2, 1.0, size=(k, n))
    return w / w.sum(axis=0, keepdims=True)


def random_start(robot, q0_low, q0_high, rng: np.random.Generator) -> np.ndarray:
    """A rest state x0 (4n,) at the static equilibrium of q0 ~ U[q0_low, q0_high]."""
    n = robot.n
    q0 = rng.uniform(joint_vector(q0_low, n), joint_vector(q0_high, n))
    return robot.rest_state(q0)


def open_loop_excitation(
    robot, src: OpenLoopSource, x0, dt: float, n_steps: int, rng: np.random.Generator
):
    """(a) Random smooth reference q_ref(t) = q0 + sum_h a_h s_h sin^4(pi f_h t) (random signs
    s_h, frequencies f_h in [f_max/4, f_max]; it starts at rest with zero velocity,
    acceleration and jerk) and the rigid-arm inverse-dynamics feed-forward
    tau_ff = (M + B) qdd + c + g + (D_l + D_m) qd.

    Returns tau_ff, q_ref, qd_ref, each (N, n)."""
    n = robot.n
    t = np.arange(n_steps) * dt
    q0 = np.asarray(x0, dtype=float)[StateLayout(n).q]
    amp = joint_vector(src.amplitude, n) * _weights(rng, src.n_sines, n)  # (h, n)
    amp = amp * rng.choice((-1.0, 1.0), size=amp.shape)
    f = rng.uniform(src.f_max / 4, src.f_max, size=(src.n_sines, n))
    w = np.pi * f[None]  # (1, h, n)
    u = w * t[:, None, None]  # (N, h, n)
    s, c = np.sin(u), np.cos(u)
    q = q0 + np.sum(amp * s**4, axis=1)
    qd = np.sum(amp * 4 * s**3 * c * w, axis=1)
    qdd = np.sum(amp * (12 * s**2 * c**2 - 4 * s**4) * w**2, axis=1)
    tau = rigid_inverse_dynamics(robot, q, qd, qdd)
    return tau, q, qd


def rigid_inverse_dynamics(robot, q, qd, qdd) -> np.ndarray:
    """tau (N, n) = (M(q) + B) qdd + c(q, qd) + g(q) + (D_l + D_m) qd: the torque that moves
    the stiff-limit arm (theta = q) along q (N, n)."""
    N, n = q.shape
    # map() stacks the N matrices side by side: A[i, k n + j] = M_k[i, j]
    M = np.asarray(robot.M_fn.map(N)(q.T)).reshape(n, N, n).transpose(1, 0, 2)  # (N, n, n)
    c = np.asarray(robot.c_fn.map(N)(q.T, qd.T)).T
    g = np.asarray(robot.g_fn.map(N)(q.T)).T
    B = np.asarray(robot.params.motor_inertia, dtype=float)
    D = np.asarray(robot.params.damping_link) + np.asarray(robot.params.damping_motor)
    return np.einsum("kij,kj->ki", M, qdd) + B * qdd + c + g + D * qd


def sines_excitation(
    robot,
    src: ExcitingSource | HoldoutSource,
    x0,
    dt: float,
    n_steps: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """(b) tau (N, n) = g(q0) [if gravity_compensation] + sum_h a_h sin(2 pi f_h t + phi_h)."""
    n = robot.n
    t = np.arange(n_steps) * dt
    amp = joint_vector(src.amplitude, n) * _weights(rng, src.n_sines, n)
    f = rng.uniform(src.f_min, src.f_max, size=(src.n_sines, n))
    ph = rng.uniform(0, 2 * np.pi, size=(src.n_sines, n))
    tau = np.sum(amp * np.sin(2 * np.pi * f[None] * t[:, None, None] + ph[None]), axis=1)
    if src.gravity_compensation:
        tau = tau + robot.gravity(np.asarray(x0)[robot.layout.q])
    return tau


def pulses_excitation(
    robot, src: ExtremeSource, x0, dt: float, n_steps: int, rng: np.random.Generator
) -> np.ndarray:
    """(c) tau (N, n) = g(q0) + A s_j(t): per joint, pulses of random sign s in {-1, +1} and
    random length in [pulse_min, pulse_max] (bang-bang)."""
    n = robot.n
    amp = joint_vector(src.amplitude, n)
    tau = np.zeros((n_steps, n))
    for i in range(n):
        k = 0
        while k < n_steps:
            length = max(1, int(round(rng.uniform(src.pulse_min, src.pulse_max) / dt)))
            tau[k : k + length, i] = amp[i] * rng.choice((-1.0, 1.0))
            k += length
    if src.gravity_compensation:
        tau = tau + robot.gravity(np.asarray(x0)[robot.layout.q])
    return tau


# ---------------------------------------------------------------------------------------------
# measurement
# ---------------------------------------------------------------------------------------------


def measure(x: np.ndarray, noise, rng: np.random.Generator, n: int) -> np.ndarray | None:
    """x (N+1, 4n) plus Gaussian noise on q, theta, thetadot (stds in ``noise``); None when all
    stds are 0 (no random numbers are drawn then)."""
    stds = (noise.q, noise.theta, noise.thetadot)
    if not any(stds):
        return None
    xm = np.array(x, dtype=float, copy=True)
    lay = StateLayout(n)
    for s, sl in zip(stds, (lay.q, lay.theta, lay.thetadot)):
        if s:
            xm[:, sl] += rng.normal(0.0, s, size=xm[:, sl].shape)
    return xm


def smooth_velocity(thd: np.ndarray, filt) -> np.ndarray:
    """Zero-phase smoothing of thetadot (N+1, n) along time: ``none``, centred
    ``moving_average`` or ``savgol`` (Savitzky-Golay) with ``filt.window`` samples."""
    if filt.method == "none" or filt.window <= 1:
        return thd
    if filt.method == "moving_average":
        from scipy.ndimage import uniform_filter1d

        return uniform_filter1d(thd, size=filt.window, axis=0, mode="nearest")
    from scipy.signal import savgol_filter

    window = min(filt.window, thd.shape[0] - (1 - thd.shape[0] % 2))
    if window <= filt.order:
        return thd
    return savgol_filter(thd, window, filt.order, axis=0, mode="interp")


__all__ = [
    "plant_rollout_function",
    "rollout",
    "random_start",
    "open_loop_excitation",
    "rigid_inverse_dynamics",
    "sines_excitation",
    "pulses_excitation",
    "measure",
    "smooth_velocity",
]
