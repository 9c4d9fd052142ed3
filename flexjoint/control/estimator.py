"""State estimation from the link and motor encoders: the full state x for the controller.

The encoders measure y = (q, theta) (2n,) [rad] (see :mod:`flexjoint.model.sensors`); the
controller needs x = (q, theta, qdot, thetadot) (4n,) [rad, rad, rad/s, rad/s]. Per control
step the loop does::

    x_est = est.correct(y_k)     # measurement update with the encoders at t_k
    tau = controller(x_est)
    est.predict(tau)             # time update to t_{k+1} with the torque applied (n,) [Nm]

Two estimators with that interface (:class:`Estimator`):

* :class:`KalmanEstimator`: an extended Kalman filter on the discrete prediction model
  F(x, u, p) -> x+ (the controller's own predictor, e.g. Euler at dt = 1 ms), with a
  random-acceleration process noise on each joint velocity and the encoders' variances;
* :class:`~flexjoint.control.difference_estimator.DifferenceEstimator` (its own module): the
  simple comparison, positions as measured, velocities as the backward difference of the
  measured positions through a first-order low-pass.

Both are allocation-light: preallocated buffers, no Python loop over the state, and the
model and its Jacobian come from ONE CasADi Function evaluated on numpy buffers
(:class:`~flexjoint.control.functions.Buffered`), built in :mod:`.ekf_functions`.
"""

from __future__ import annotations

import math
from typing import Protocol

import casadi as ca
import numpy as np
from scipy.linalg import lapack

from .ekf_functions import ekf_function, ekf_step_functions
from .functions import Buffered, compiled

# --- defaults (see the class docstrings for the reasoning) -----------------------------------
Q_STD = 10.0  # [rad/s^2] random-acceleration process noise of every joint velocity
VELOCITY_STD = 1.0  # [rad/s] prior std of the velocities at reset


class Estimator(Protocol):
    """What the control loop needs of a state estimator."""

    def reset(self, x0: np.ndarray) -> None: ...

    def correct(self, y: np.ndarray) -> np.ndarray: ...

    def predict(self, tau: np.ndarray) -> None: ...

    def set_params(self, p: np.ndarray) -> None: ...

    @property
    def x(self) -> np.ndarray: ...


def _state(x0, n: int) -> np.ndarray:
    x = np.asarray(x0, dtype=float).reshape(-1)
    if x.size != 4 * n or not np.all(np.isfinite(x)):
        raise ValueError(f"x0 must be a finite state of size {4 * n}, got {x.size} entries")
    return x


def _per_channel(v, n: int, name: str) -> np.ndarray:
    """A per-channel vector (2n,) [link joints, then motors] from 1, n or 2n values."""
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size in (1, n):
        a = np.tile(np.broadcast_to(a, (n,)), 2)
    if a.size != 2 * n or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"{name} must have 1, {n} or {2 * n} finite values >= 0, got {v!r}")
    return a


class KalmanEstimator:
    """Extended Kalman filter of the elastic-joint state from the link and motor encoders.

    Model: x_{k+1} = F(x_k, tau_k, p) + w_k, y_k = H x_k + v_k with H = [I_2n 0] (q and
    theta measured), v_k ~ N(0, diag(r)) and w_k = G a_k the effect of a random
    acceleration a_k ~ N(0, diag(q_std^2)) (2n,) held over the interval dt on the link and
    motor velocities: G = [dt^2/2 I_2n; dt I_2n] (4n, 2n), Q = G diag(q_std^2) G'. The
    prediction uses the Jacobian A = dF/dx at the corrected estimate; the update is the
    Joseph form (symmetric and positive semi-definite whatever the round-off) with a
    Cholesky solve of the innovation covariance (LAPACK ``dposv``), never an inverse.

    Parameters
    ----------
    F: the prediction step F(x (4n,), u (n,), p) -> x+ (4n,) over dt (e.g. the controller's
        ``discretize(robot.dynamics(law), dt, "euler")``).
    n: number of joints.
    p: the law's parameter vector (F's third input; empty for analytic laws).
    r: measurement variances (2n,) [rad^2] of (q, theta), e.g. those of
        :meth:`flexjoint.model.sensors.Encoders.measurement_variance`.
    dt: the step of F and of the control loop [s] (it sets the process noise Q).
    q_std: std of the random acceleration [rad/s^2]: 1 value, n (per joint, link and motor
        alike) or 2n (link joints, then motors). Default :data:`Q_STD` = 10 rad/s^2; see
        below.
    x0: initial estimate (4n,); ``None``: the first :meth:`correct` starts from (y, 0).
    velocity_std: prior std of the velocities at reset [rad/s] (1, n or 2n values); the
        positions start with the measurement variances r. Default 1 rad/s.
    jit: compile the model Function to C (:func:`~flexjoint.control.compile_cache.compiled`)
        for faster calls; falls back to CasADi's VM (reason in ``jit_error``).

    The default q_std = 10 rad/s^2. The process noise stands for what the prediction model
    gets wrong, not for a physical white noise: the elastic law's error (a 10 % wrong
    stiffness at a 20 Nm gravity load is 2 Nm: 2 rad/s^2 on a 1 kg m^2 rotor, ~1 rad/s^2 on
    the links), unmodelled friction and the Euler step's truncation. Too small a value lets
    such an error bias the velocities; too large a value passes encoder noise. A sweep on the
    2R arm (RK4 plant with 10 sub-steps, Euler prediction at dt = 1 ms, 2 s of gravity
    compensation plus sine torques, velocity RMS error after 0.2 s) over q_std = 1 ... 50,
    with the exact law and with k1 10 % and 30 % low in the predictor:

    * mild motion (|a| < 10 rad/s^2), 17-bit encoders + 1e-5 rad noise: 0.007 / 0.008 / 0.011
      rad/s at q_std = 10 (best 0.003 / 0.006 / 0.010; raw difference 0.024, 100 Hz
      filtered difference 0.012);
    * fast motion (|a| up to 94 rad/s^2, 5 rad/s), same encoders: 0.023 / 0.019 / 0.037
      (best 0.022 / 0.019 / 0.029);
    * fast motion, 14-bit encoders: 0.025 / 0.031 / 0.096 (best 0.024 / 0.028 / 0.054).

    10 is within ~2x of the best of every case (the exact-law mild case excepted, where all
    values are below 0.01 rad/s). With 17-bit encoders plus 1e-5 rad noise (sigma_r = 1.7e-5
    rad) the steady-state filter of one channel has its correction poles at
    sqrt(q_std / sigma_r) / (2 pi) = 120 Hz, damping 0.7: model errors are corrected within
    ~2 ms, far faster than the elastic modes (5.5 and 8.6 Hz).

    With an Euler predictor the estimated velocity is that of the middle of the step rather
    than of its start (the Euler position update q + dt qdot must match the true
    q + dt qdot + dt^2/2 qdd): a bias of dt/2 * qdd (0.05 rad/s at 94 rad/s^2, the floor of
    the fast cases above, which the raw difference shares), consistent with the controller's
    own Euler predictor.

    Shapes: ``x`` (4n,), ``P`` (4n, 4n), y (2n,), tau (n,). Cost per correct + predict on
    the 2R arm: 30-40 us (about 10 us the buffered model call on CasADi's VM, 4 us
    compiled; the rest a dozen numpy operations on 8x8 matrices).
    """

    def __init__(
        self,
        F: ca.Function,
        n: int,
        p: np.ndarray,
        r: np.ndarray,
        *,
        dt: float,
        q_std: float | np.ndarray = Q_STD,
        x0: np.ndarray | None = None,
        velocity_std: float | np.ndarray = VELOCITY_STD,
        jit: bool = False,
    ):
        nx, m = 4 * n, 2 * n
        if F.n_in() != 3 or F.size1_in(0) != nx or F.size1_in(1) != n:
            raise ValueError(f"F must be F(x ({nx},), u ({n},), p) -> x+")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        self.n, self.dt = n, float(dt)
        fn = ekf_function(F)
        self.jit_error = "jit off"
        if jit:
            fn, self.jit_error = compiled(fn)
        self._fn = Buffered(fn)
        self._steps: list | None = None  # compiled correct / predict (see _chain)
        self._xn = self._fn.res[0]
        self._A = self._fn.res[1].reshape((nx, nx), order="F")  # a view of the buffer
        self._p = np.zeros(F.size1_in(2))
        self.set_params(p)
        r = np.asarray(r, dtype=float).reshape(-1)
        if r.size != m or not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise ValueError(f"r must be {m} finite variances > 0, got {r!r}")
        self.r = r.copy()
        qs = _per_channel(q_std, n, "q_std")
        G = np.vstack([0.5 * dt**2 * np.eye(m), dt * np.eye(m)])
        self.Q = (G * qs**2) @ G.T  # G diag(q_std^2) G' (4n, 4n)
        self._v0 = _per_channel(velocity_std, n, "velocity_std")
        # buffers
        self._x = np.zeros(nx)
        self._P = np.zeros((nx, nx))
        self._T = np.zeros((nx, nx))
        self._IKH = np.eye(nx)
        self._Hc = np.eye(nx, m)  # H' = the first 2n columns of I
        self._e = np.zeros(m)
        self._R = np.diag(self.r)
        self._S = np.zeros((m, m))
        self._KR = np.zeros((nx, m))
        self._Pmm, self._Pm = self._P[:m, :m], self._P[:m, :]  # views: H P H', H P
        self._ready = False
        self._corrected = False
        if jit and not self.jit_error:  # the whole update compiled: two calls per step
            c, pr = ekf_step_functions(F, n, self.Q, self.r)
            (cc, e1), (pc, e2) = compiled(c), compiled(pr)
            if not (e1 or e2):
                self._chain(cc, pc)
            else:
                self.jit_error = e1 or e2
        if x0 is not None:
            self.reset(x0)

    def _chain(self, correct: ca.Function, predict: ca.Function) -> None:
        """Bind the compiled halves to shared buffers: correct reads (x, P, y) and writes
        (xc, Pc); predict reads (xc, Pc, u, p) and writes (x, P). No copies between them
        (P column-major: a Fortran-order view of a flat buffer)."""
        nx = 4 * self.n
        self._Pflat = np.zeros(nx * nx)
        self._Pcflat = np.zeros(nx * nx)
        self._xc = np.zeros(nx)
        self._y = np.zeros(2 * self.n)
        self._u = np.zeros(self.n)
        x0, P0 = self._x.copy(), self._P.copy()
        self._P = self._Pflat.reshape((nx, nx), order="F")
        self._Pc = self._Pcflat.reshape((nx, nx), order="F")
        self._x[:], self._P[:] = x0, P0
        bindings = (
            (correct, (self._x, self._Pflat, self._y), (self._xc, self._Pcflat)),
            (predict, (self._xc, self._Pcflat, self._u, self._p), (self._x, self._Pflat)),
        )
        self._steps = []
        self._keep = []  # the functions must outlive their buffers
        for fn, args, res in bindings:
            buf, trigger = fn.buffer()
            for i, a in enumerate(args):
                if a.size:
                    buf.set_arg(i, memoryview(a))  # type: ignore[arg-type, call-arg]
            for i, a in enumerate(res):
                buf.set_res(i, memoryview(a))  # type: ignore[arg-type, call-arg]
            self._steps.append(trigger)
            self._keep.append((fn, buf))

    # --- state -------------------------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        """The current estimate (4n,) (a copy): corrected after :meth:`correct`, predicted
        after :meth:`predict`."""
        return (self._xc if self._corrected else self._x).copy()

    @property
    def P(self) -> np.ndarray:
        """Its covariance (4n, 4n) (a copy)."""
        return np.array(self._Pc if self._corrected else self._P)

    @property
    def std(self) -> np.ndarray:
        """Standard deviations of the estimate (4n,) [rad, rad, rad/s, rad/s]."""
        return np.sqrt(np.diag(self.P))

    def reset(self, x0: np.ndarray, velocity_std: float | np.ndarray | None = None) -> None:
        """Start from x0 (4n,) with P0 = diag(r, velocity_std^2)."""
        self._x[:] = _state(x0, self.n)
        v0 = self._v0 if velocity_std is None else _per_channel(velocity_std, self.n, "v0")
        self._P[:] = np.diag(np.concatenate([self.r, v0**2]))
        self._ready = True
        self._corrected = False

    def set_params(self, p: np.ndarray) -> None:
        """New parameters of the prediction model's law (e.g. a retrained GP)."""
        p = np.asarray(p, dtype=float).reshape(-1)
        if p.size != self._p.size:
            raise ValueError(f"p must have {self._p.size} entries, got {p.size}")
        self._p[:] = p

    # --- the filter --------------------------------------------------------------------------
    def correct(self, y: np.ndarray) -> np.ndarray:
        """Measurement update with y = (q, theta) (2n,) [rad]; returns the estimate (4n,)."""
        m = 2 * self.n
        y = np.asarray(y, dtype=float)
        if y.shape != (m,):
            raise ValueError(f"y must have shape ({m},), got {y.shape}")
        if not self._ready:
            self.reset(np.concatenate([y, np.zeros(m)]))
        P, x = self._P, self._x
        if self._steps is not None:
            if self._corrected:  # a second correction without a prediction: from the last
                self._x[:], self._P[:] = self._xc, self._Pc
            self._y[:] = y
            self._steps[0]()
            if not math.isfinite(float(self._xc.sum() + self._Pcflat.sum())):  # one check
                raise np.linalg.LinAlgError("innovation covariance not positive definite")
            self._corrected = True
            return self._xc.copy()
        np.subtract(y, x[:m], out=self._e)
        # innovation covariance S = H P H' + R; K' = S^-1 H P (S symmetric positive definite)
        np.add(self._Pmm, self._R, out=self._S)
        _, Kt, info = lapack.dposv(self._S, self._Pm)
        if info != 0:
            raise np.linalg.LinAlgError(f"innovation covariance not positive definite ({info})")
        x += self._e @ Kt  # x + K e
        # Joseph form: P = (I - K H) P (I - K H)' + K R K'
        IKH = self._IKH
        np.subtract(self._Hc, Kt.T, out=IKH[:, :m])
        np.matmul(IKH, P, out=self._T)
        np.matmul(self._T, IKH.T, out=P)
        np.multiply(Kt.T, self.r, out=self._KR)
        np.matmul(self._KR, Kt, out=self._T)
        P += self._T
        return x.copy()

    def predict(self, tau: np.ndarray) -> None:
        """Time update over dt with the applied torque tau (n,) [Nm]: x = F(x, tau, p),
        P = A P A' + Q with A = dF/dx at the corrected x."""
        if not self._ready:
            raise RuntimeError("predict before the first correct or reset: no estimate yet")
        if self._steps is not None:
            if not self._corrected:  # predict twice: from the last prediction
                self._xc[:], self._Pc[:] = self._x, self._P
            self._u[:] = tau
            self._steps[1]()
            self._corrected = False
            return
        self._fn(self._x, tau, self._p)
        self._x[:] = self._xn
        A, P, T = self._A, self._P, self._T
        np.matmul(A, P, out=T)
        np.matmul(T, A.T, out=P)
        P += self.Q
        np.add(P, P.T, out=T)  # symmetrise against round-off
        np.multiply(T, 0.5, out=P)


__all__ = [
    "Estimator",
    "KalmanEstimator",
    "Q_STD",
    "VELOCITY_STD",
    "ekf_function",
]
