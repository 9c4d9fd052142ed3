"""Data collection on the true plant and labels from the motor equation .

Labels. The motor equation (report eq. 13) B thdd - psi(z) + D_m thd = tau gives

    psi(z) = B thdd + D_m thd - tau.

(The report's eq. 30, psi = tau - B thdd, drops the damping and flips the sign; it is not
used.) thdd is the backward difference (thd_k - thd_{k-1}) / Ts, the mean acceleration over
step k-1, so it is paired with z_{k-1}, thd_{k-1} and tau_{k-1}: on an explicit-Euler plant
this label equals psi(z_{k-1}) up to rounding. :func:`motor_labels` implements that pairing;
``label_check`` in every dataset compares it (and the misaligned pairing with sample k) with
the true psi.

Excitation (:mod:`flexjoint.learning.excitation`, sources of :mod:`flexjoint.config.learning`)
runs open loop on the true plant; each source and each trajectory draws from its own child of
``numpy.random.SeedSequence(seed)``, so changing one source never changes another's data. No
global random state is used.

The dataset's file (written, read back checked, what it covers):
:mod:`flexjoint.learning.dataset_file`.

Shapes: n joints; a trajectory of N steps has t (N+1,) [s], x (N+1, 4n) with x = (q, theta,
qdot, thetadot) [rad, rad/s], tau (N, n) [Nm] held over [t_k, t_k+1). A dataset of m points has
X (m, n) = z = q - theta [rad], Y (m, n) labels [Nm], psi_true (m, n) = psi(z_true) [Nm].
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..config.learning import CollectConfig, HoldoutSource
from ..io.h5 import (
    FileFormatError,
)
from ..model.layout import StateLayout
from .excitation import (
    measure,
    open_loop_excitation,
    pulses_excitation,
    random_start,
    rollout,
    sines_excitation,
    smooth_velocity,
)

SOURCE_TAGS = ("open_loop", "exciting", "extreme", "test")
_STREAM = {tag: i for i, tag in enumerate(SOURCE_TAGS)}  # fixed child index per source


# ---------------------------------------------------------------------------------------------
# data objects
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RawTrajectory:
    """One open-loop run of the true plant.

    source: tag; t (N+1,) [s]; x (N+1, 4n) true state; x_measured (N+1, 4n) what the sensors
    gave (x plus noise, thetadot filtered) or None when identical to x; tau (N, n) [Nm]."""

    source: str
    t: np.ndarray
    x: np.ndarray
    tau: np.ndarray
    x_measured: np.ndarray | None = None

    @property
    def measured(self) -> np.ndarray:
        return self.x if self.x_measured is None else self.x_measured


@dataclass(frozen=True)
class Dataset:
    """Sampled learning points and where they came from.

    X (m, n) measured deflection z = q - theta [rad]; Y (m, n) labels [Nm]; psi_true (m, n)
    true psi at the true z [Nm]; source (m,) tags; traj (m,) index into ``trajectories``;
    step (m,) sample index k-1 in that trajectory; t (m,) its time [s]; dt [s];
    label_check: per source, the RMS label error vs the truth (see :func:`label_check`)."""

    X: np.ndarray
    Y: np.ndarray
    psi_true: np.ndarray
    source: np.ndarray
    traj: np.ndarray
    step: np.ndarray
    t: np.ndarray
    dt: float
    trajectories: tuple[RawTrajectory, ...] = field(default=(), repr=False)
    label_check: dict[str, dict[str, Any]] = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return int(self.X.shape[0])

    @property
    def n(self) -> int:
        return int(self.X.shape[1])

    def subset(self, idx) -> Dataset:
        """Points idx (an index array or boolean mask), trajectories and checks kept."""
        idx = np.asarray(idx)
        return dataclasses.replace(
            self,
            X=self.X[idx],
            Y=self.Y[idx],
            psi_true=self.psi_true[idx],
            source=self.source[idx],
            traj=self.traj[idx],
            step=self.step[idx],
            t=self.t[idx],
        )

    def select(self, *sources: str) -> Dataset:
        return self.subset(np.isin(self.source.astype(str), list(sources)))

    def train(self) -> Dataset:
        """The training points (every source but ``test``)."""
        return self.subset(self.source.astype(str) != "test")

    def test(self) -> Dataset:
        """The held-out exciting points (source ``test``)."""
        return self.subset(self.source.astype(str) == "test")

    def counts(self) -> dict[str, int]:
        tags, c = np.unique(self.source.astype(str), return_counts=True)
        return {str(k): int(v) for k, v in zip(tags, c)}


def motor_label(thd_prev, thd_now, tau_prev, dt: float, B, D):
    """The motor equation's psi label B (thd_now - thd_prev) / dt + D_m thd_prev - tau_prev,
    elementwise (rows of :func:`motor_labels`, or one pair in the online learner's loop)."""
    return B * (thd_now - thd_prev) / dt + D * thd_prev - tau_prev


def motor_labels(x: np.ndarray, tau: np.ndarray, dt: float, motor_inertia, damping_motor):
    """Labels from the motor equation with the backward difference paired with the PREVIOUS
    sample: for k = 1..N,

        z_{k-1} = q_{k-1} - theta_{k-1},
        y_{k-1} = B (thd_k - thd_{k-1}) / dt + D_m thd_{k-1} - tau_{k-1}.

    x (N+1, 4n) measured states, tau (N, n) [Nm], dt [s]; B, D_m (n,). Returns Z, Y (N, n)."""
    x = np.asarray(x, dtype=float)
    n = x.shape[1] // 4
    B = np.asarray(motor_inertia, dtype=float)
    D = np.asarray(damping_motor, dtype=float)
    lay = StateLayout(n)
    thd = x[:, lay.thetadot]
    Z = x[:-1, lay.q] - x[:-1, lay.theta]
    return Z, motor_label(thd[:-1], thd[1:], np.asarray(tau, dtype=float), dt, B, D)


def misaligned_labels(x, tau, dt, motor_inertia, damping_motor):
    """The wrong pairing, for comparison: backward difference with sample k (k = 1..N-1):
    z_k and y_k = B (thd_k - thd_{k-1}) / dt + D_m thd_k - tau_k. Returns Z, Y (N-1, n)."""
    x = np.asarray(x, dtype=float)
    n = x.shape[1] // 4
    B = np.asarray(motor_inertia, dtype=float)
    D = np.asarray(damping_motor, dtype=float)
    lay = StateLayout(n)
    thd = x[:, lay.thetadot]
    Z = x[1:-1, lay.q] - x[1:-1, lay.theta]
    Y = B * (thd[1:-1] - thd[:-2]) / dt + D * thd[1:-1] - np.asarray(tau, dtype=float)[1:]
    return Z, Y


def _rms(a: np.ndarray, axis=0) -> np.ndarray:
    return np.sqrt(np.mean(np.square(a), axis=axis))


def label_check(robot, trajectories, dt: float) -> dict[str, dict[str, Any]]:
    """Per source (and ``all``): RMS of label - psi(z_true) per joint [Nm], RMS of psi_true,
    the relative error ||rms err|| / ||rms psi||, and the same for the misaligned pairing,
    over every step of every trajectory of that source."""
    B, D = robot.params.motor_inertia, robot.params.damping_motor
    groups: dict[str, list] = {}
    for tr in trajectories:
        _, Y = motor_labels(tr.measured, tr.tau, dt, B, D)
        Zt = tr.x[:-1, robot.layout.q] - tr.x[:-1, robot.layout.theta]
        P = robot.law.numpy(Zt)
        _, Ym = misaligned_labels(tr.measured, tr.tau, dt, B, D)
        Pm = P[1:]
        for key in (tr.source, "all"):
            groups.setdefault(key, []).append((Y - P, P, Ym - Pm, Pm))
    out = {}
    for key, parts in groups.items():
        e = np.vstack([p[0] for p in parts])
        P = np.vstack([p[1] for p in parts])
        em = np.vstack([p[2] for p in parts])
        Pm = np.vstack([p[3] for p in parts])
        re, rp, rem = _rms(e), _rms(P), _rms(em)
        out[key] = {
            "n_samples": int(e.shape[0]),
            "rms_error": re,
            "rms_psi": rp,
            "relative": float(np.linalg.norm(re) / max(float(np.linalg.norm(rp)), 1e-300)),
            "max_abs_error": float(np.abs(e).max()),
            "rms_error_misaligned": rem,
            "relative_misaligned": float(
                np.linalg.norm(rem) / max(float(np.linalg.norm(_rms(Pm))), 1e-300)
            ),
        }
    return out


# ---------------------------------------------------------------------------------------------
# collection
# ---------------------------------------------------------------------------------------------


def _run_source(robot, cfg: CollectConfig, tag: str, src, ss: np.random.SeedSequence):
    """All trajectories of one source (each from its own child seed)."""
    n = robot.n
    n_steps = int(round(src.duration / cfg.dt))
    out = []
    for child in ss.spawn(src.n_trajectories):
        rng = np.random.default_rng(child)
        x0 = random_start(robot, cfg.q0_low, cfg.q0_high, rng)
        kp = kd = 0.0
        q_ref = qd_ref = None
        if tag == "open_loop":
            tau_ff, q_ref, qd_ref = open_loop_excitation(robot, src, x0, cfg.dt, n_steps, rng)
            kp, kd = src.kp, src.kd
        elif tag in ("exciting", "test"):
            tau_ff = sines_excitation(robot, src, x0, cfg.dt, n_steps, rng)
        elif tag == "extreme":
            tau_ff = pulses_excitation(robot, src, x0, cfg.dt, n_steps, rng)
        else:  # pragma: no cover - programming error
            raise ValueError(tag)
        x, tau = rollout(
            robot,
            x0,
            tau_ff,
            cfg.dt,
            cfg.plant_integrator,
            cfg.plant_substeps,
            kp,
            kd,
            q_ref,
            qd_ref,
        )
        if not np.all(np.isfinite(x)):
            raise PlantDiverged(tag)
        xm = measure(x, cfg.noise, rng, n)
        if cfg.filter.method != "none":
            base = x if xm is None else xm
            xm = np.array(base, copy=True)
            thd = robot.layout.thetadot
            xm[:, thd] = smooth_velocity(base[:, thd], cfg.filter)
        out.append(RawTrajectory(tag, np.arange(n_steps + 1) * cfg.dt, x, tau, xm))
    return out


def _sample(n_candidates: int, n_points: int, how: str, rng: np.random.Generator) -> np.ndarray:
    if n_points >= n_candidates:
        return np.arange(n_candidates)
    if how == "spread":
        return np.round(np.linspace(0, n_candidates - 1, n_points)).astype(int)
    return np.sort(rng.choice(n_candidates, size=n_points, replace=False))


MAX_DEFLECTION = 10.0  # rad: |q - theta| in a dataset; above, the file is not a joint's data
MAX_TORQUE = 1.0e6  # Nm: elastic torques in a dataset; above, they overflow the GP's algebra


class PlantDiverged(FloatingPointError):
    """The true plant's state became non-finite under one source's excitation."""

    def __init__(self, source: str):
        self.source = source
        super().__init__(
            f"source {source}: the plant diverged (non-finite state); lower the amplitude or dt"
        )


def collect_dataset(cfg: CollectConfig, robot) -> Dataset:
    """Run every configured source on the true plant and sample n_d points per source; the
    ``test`` source gives every ``stride``-th step of its trajectories. Deterministic in
    ``cfg.seed``."""
    streams = np.random.SeedSequence(cfg.seed).spawn(len(SOURCE_TAGS))
    trajectories: list[RawTrajectory] = []
    rows = []  # (tag, traj index, step indices)
    plan = [(tag, src) for tag, src in cfg.sources.items() if src.n_points > 0]
    if cfg.test.n_trajectories > 0:
        plan.append(("test", cfg.test))
    for tag, src in plan:
        ss_traj, ss_pick = streams[_STREAM[tag]].spawn(2)
        trs = _run_source(robot, cfg, tag, src, ss_traj)
        first = len(trajectories)
        trajectories.extend(trs)
        N = trs[0].tau.shape[0]
        if tag == "test":
            for i in range(len(trs)):
                rows.append((tag, first + i, np.arange(0, N, cfg.test.stride)))
            continue
        pick = _sample(N * len(trs), src.n_points, cfg.sampling, np.random.default_rng(ss_pick))
        for i in range(len(trs)):
            sel = pick[(pick >= i * N) & (pick < (i + 1) * N)] - i * N
            rows.append((tag, first + i, sel))
    return _assemble(robot, rows, trajectories, cfg.dt)


def _assemble(robot, rows, trajectories, dt: float) -> Dataset:
    B, D = robot.params.motor_inertia, robot.params.damping_motor
    Xs, Ys, Ps, tags, tix, steps = [], [], [], [], [], []
    for tag, ti, sel in rows:
        tr = trajectories[ti]
        Z, Y = motor_labels(tr.measured, tr.tau, dt, B, D)
        Zt = tr.x[:-1, robot.layout.q] - tr.x[:-1, robot.layout.theta]
        Xs.append(Z[sel])
        Ys.append(Y[sel])
        Ps.append(robot.law.numpy(Zt[sel]))
        tags += [tag] * len(sel)
        tix.append(np.full(len(sel), ti))
        steps.append(sel)
    step = np.concatenate(steps).astype(int)
    return Dataset(
        X=np.vstack(Xs),
        Y=np.vstack(Ys),
        psi_true=np.vstack(Ps),
        source=np.array(tags, dtype=object),
        traj=np.concatenate(tix).astype(int),
        step=step,
        t=step * dt,
        dt=dt,
        trajectories=tuple(trajectories),
        label_check=label_check(robot, trajectories, dt),
    )


def exciting_test_set(
    robot, test: HoldoutSource | None = None, dt: float = 1.0e-3, seed: int = 0
) -> Dataset:
    """The held-out exciting test set alone (noise-free, Euler plant at dt): the same points
    as the ``test`` source of a collect config with this seed and HoldoutSource."""
    test = HoldoutSource() if test is None else test
    cfg = dataclasses.replace(CollectConfig(), seed=seed, dt=dt, test=test)
    ss_traj, _ = np.random.SeedSequence(seed).spawn(len(SOURCE_TAGS))[_STREAM["test"]].spawn(2)
    trs = _run_source(robot, cfg, "test", test, ss_traj)
    N = trs[0].tau.shape[0]
    rows = [("test", i, np.arange(0, N, test.stride)) for i in range(len(trs))]
    return _assemble(robot, rows, trs, dt)


__all__ = [
    "Dataset",
    "RawTrajectory",
    "collect_dataset",
    "motor_labels",
    "misaligned_labels",
    "label_check",
    "exciting_test_set",
    "FileFormatError",
]
