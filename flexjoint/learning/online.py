"""Online GP refinement while the robot moves (report sec. 6.4).

:class:`OnlineLearner` collects candidate points from the measured motion of the closed loop
(labels as in :mod:`flexjoint.learning.dataset`: psi = B thdd + D_m thd - tau, the backward
difference paired with the PREVIOUS sample) and, on a schedule, adds ``points_per_retrain`` of
them to the GP's data and refits. A retrain only changes numbers: the returned parameter vector
has the size of the law's fixed slots, so the NMPC solver built on ``learner.law`` is reused.

Use (one control period dt)::

    learner = OnlineLearner(gp_law, cfg.scenario.online, robot, dt, rng, test=test_set)
    law = learner.law                    # build the predictor / solver on THIS law
    p = law.params()
    for k in range(N):
        ...  tau_k applied, x_{k+1} measured ...
        learner.observe(x_k, tau_k, x_{k+1})
        new = learner.maybe_retrain(t_{k+1})
        if new is not None:
            p = new                      # pass p to the solver; nothing is rebuilt
    learner.history()                    # arrays for the /learning group
"""

from __future__ import annotations

import time
from concurrent.futures import Future, wait
from typing import Any

import numpy as np

from ..model.layout import StateLayout
from .dataset import motor_label
from .evaluate import prediction_error
from .gp_law import GPLaw
from .gp_variance import gp_variance_numpy


def _with_inputs(data, X: np.ndarray):
    """GPData with training inputs X (the variance does not depend on the labels)."""
    import dataclasses

    return dataclasses.replace(data, X=X, Y=np.zeros_like(X), alpha=np.zeros_like(X))


class OnlineLearner:
    """Online data gathering and retraining of a :class:`GPLaw`.

    gp_law: the initial GP (offline, small dataset); resized to ``cfg.max_points`` slots if
    needed (then ``learner.law`` differs from ``gp_law``: build the solver on ``learner.law``).
    cfg: :class:`flexjoint.config.OnlineConfig` (retrains, points_per_retrain, start [s],
    period [s], selection spread | recent | random | space | variance,
    optimize_hyperparameters, max_points).
    robot: the robot (B and D_m for the labels); dt: sampling period [s]; rng: a
    ``numpy.random.Generator`` (selection ``random`` and hyperparameter restarts).
    test: a Dataset (X, psi_true) or a pair (X (k, n), psi (k, n)) for the fixed test error
    of the initial GP and of each retrained one (computed when the records are read,
    :meth:`history`, off the control path); None records no test error.
    """

    def __init__(
        self, gp_law: GPLaw, cfg, robot, dt: float, rng: np.random.Generator, test: Any = None
    ):
        if not isinstance(gp_law, GPLaw):
            raise TypeError(f"online learning needs a GPLaw, got {type(gp_law).__name__}")
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        need = gp_law.n_points + cfg.retrains * cfg.points_per_retrain
        if need > cfg.max_points:
            raise ValueError(
                f"online learning needs {need} GP slots ({gp_law.n_points} initial"
                f" + {cfg.retrains} x {cfg.points_per_retrain}) but max_points = "
                f"{cfg.max_points}"
            )
        self.cfg = cfg
        self.dt = float(dt)
        self.rng = rng
        self.law = gp_law if gp_law.max_points == cfg.max_points else gp_law.resized(cfg.max_points)
        self._B = np.asarray(robot.params.motor_inertia, dtype=float)
        self._D = np.asarray(robot.params.damping_motor, dtype=float)
        self.n = robot.n
        self._lay = StateLayout(robot.n)
        self.window = int(getattr(cfg, "label_window", None) or 1)
        self._recent: list = []  # (x_j, tau_j) of the last 2w + 1 samples (label_window)
        w = self.window  # the triangle weights of the second difference (window_label)
        j = np.arange(2 * w)
        self._tri = np.minimum(j + 1, 2 * w - 1 - j) / float(w * w)
        self._Z: list[np.ndarray] = []
        self._Y: list[np.ndarray] = []
        self._t: list[float] = []
        self._used_upto = 0  # candidates before this index belong to earlier retrains
        self._X = self.law.X.copy()
        self._Yd = self.law.Y.copy()
        if test is None:
            self._test = None
        elif hasattr(test, "psi_true"):
            self._test = (np.asarray(test.X, float), np.asarray(test.psi_true, float))
        else:
            self._test = (np.asarray(test[0], float), np.asarray(test[1], float))
        self._rec: dict[str, list] = {
            "t_retrain": [],
            "retrain_time_s": [],
            "candidates": [],
            "dataset_size": [self.law.n_points],
        }
        self._errs: list[tuple[np.ndarray, float, float]] = []
        self._unscored: list[GPLaw] = []  # adopted GPs whose test error is not taken yet
        # filled by an uncertainty-aware closed loop: back-offs (n, N) per model (0: initial)
        self.backoffs: list[np.ndarray] = []
        self.retrain_worker = "loop"  # where the retrains ran: loop, thread or process
        self.retrain_worker_error = ""  # why a retrain process was lost mid-run (if it was)
        self.handover_wait = 0.0  # [s] the last hand-over's wait for its retrain
        self._record_error()

    # --- data ---------------------------------------------------------------------------------
    def label(self, x_prev, tau_prev, x_now) -> tuple[np.ndarray, np.ndarray]:
        """z_prev = q_prev - theta_prev (n,) and psi label (n,) = B (thd_now - thd_prev) / dt
        + D_m thd_prev - tau_prev."""
        x_prev = np.asarray(x_prev, dtype=float).reshape(-1)
        x_now = np.asarray(x_now, dtype=float).reshape(-1)
        tau_prev = np.asarray(tau_prev, dtype=float).reshape(-1)
        lay = self._lay  # on the pair itself: 5.4 us a call against 10.8 stacked
        y = motor_label(
            x_prev[lay.thetadot], x_now[lay.thetadot], tau_prev, self.dt, self._B, self._D
        )
        return x_prev[lay.q] - x_prev[lay.theta], y

    def window_label(self) -> tuple[np.ndarray, np.ndarray] | None:
        """A label from positions only (for estimated states, whose velocities carry the
        estimator's own model). With x_j, tau_j the last 2w + 1 samples (j = k-2w .. k) and
        the plant's Euler step, the central second difference of the motor angle is exactly
        a triangle-weighted sum of its accelerations,

            B (theta_k - 2 theta_{k-w} + theta_{k-2w}) / (w dt)^2
                = sum_j c_j (tau_j + psi_j - D_m thd_j),   c_j = min(j+1, 2w-1-j) / w^2,

        with thd_j = (theta_{j+1} - theta_j) / dt, so the label is the c-weighted mean of
        psi, paired with the c-weighted mean deflection (exact for a linear psi). Position
        noise s gives a label noise ~ B sqrt(6) s / (w dt)^2, the curvature of psi a bias
        growing with w: on the near-limit move of the harmonic-drive arm with 17-bit
        encoders, 0.44 / 0.35 Nm RMS at w = 10 (1.3 at w = 5, 0.93 at w = 20; one-step
        differences of estimated velocities: 30 Nm). None until 2w steps are in."""
        w = self.window
        buf = self._recent
        if len(buf) < 2 * w + 1:
            return None
        n, h = self.n, w * self.dt
        X = np.vstack([x for x, _ in buf[-1 - 2 * w :]])  # x_{k-2w} .. x_k
        T = np.vstack([tau for _, tau in buf[-1 - 2 * w : -1]])  # tau_{k-2w} .. tau_{k-1}
        th = X[:, n : 2 * n]
        acc = (th[-1] - 2 * th[w] + th[0]) / h**2
        vel = self._tri @ ((th[1:] - th[:-1]) / self.dt)
        y = self._B * acc + self._D * vel - self._tri @ T
        z = self._tri @ (X[:-1, :n] - th[:-1])
        return z, y

    def observe(self, x_prev, tau_prev, x_now, t: float | None = None) -> None:
        """Keep the candidate point of the step x_prev --tau_prev--> x_now (states (4n,),
        tau (n,)); t: time of x_prev [s] (default: count * dt). Non-finite points are
        dropped. With ``label_window`` w > 1 the label averages the last w steps
        (:meth:`window_label`)."""
        if self.window > 1:
            if not self._recent:
                self._recent.append((np.array(x_prev, dtype=float).reshape(-1), None))
            self._recent[-1] = (self._recent[-1][0], np.array(tau_prev, dtype=float))
            self._recent.append((np.array(x_now, dtype=float).reshape(-1), None))
            if len(self._recent) > 2 * self.window + 1:
                self._recent.pop(0)
            lab = self.window_label()
            if lab is None:
                return
            z, y = lab
        else:
            z, y = self.label(x_prev, tau_prev, x_now)
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(y))):
            return
        self._Z.append(z)
        self._Y.append(y)
        self._t.append(len(self._t) * self.dt if t is None else float(t))

    @property
    def retrains_done(self) -> int:
        return len(self._rec["t_retrain"])

    @property
    def n_candidates(self) -> int:
        """Candidates gathered since the last retrain."""
        return len(self._Z) - self._used_upto

    def next_time(self) -> float | None:
        """Earliest time of the next retrain [s]; None when all are done."""
        if self.retrains_done >= self.cfg.retrains:
            return None
        return self.cfg.start + self.retrains_done * self.cfg.period

    def _select(self, k: int, end: int | None = None) -> np.ndarray:
        idx = np.arange(self._used_upto, len(self._Z) if end is None else end)
        if len(idx) <= k:
            return idx
        how = self.cfg.selection
        if how == "recent":
            return idx[-k:]
        if how == "random":
            return np.sort(self.rng.choice(idx, size=k, replace=False))
        if how == "space":
            return self._farthest(idx, k)
        if how == "variance":
            return self._most_uncertain(idx, k)
        return idx[np.round(np.linspace(0, len(idx) - 1, k)).astype(int)]  # spread

    def _most_uncertain(self, idx: np.ndarray, k: int) -> np.ndarray:
        """Greedy largest posterior variance: each pick is added to the GP's inputs (with
        the current hyperparameters) before the next, so the picks do not crowd where the
        variance was large at first (a variance reduction that needs no labels)."""
        C = np.vstack([self._Z[i] for i in idx])
        law = self.law
        X = self._X.copy()
        picks: list[int] = []
        for _ in range(k):
            data = law.data if X.shape[0] == law.data.m else _with_inputs(law.data, X)
            var = gp_variance_numpy(data, C).sum(axis=1)
            var[picks] = -np.inf
            j = int(np.argmax(var))
            picks.append(j)
            X = np.vstack([X, C[j]])
        return np.sort(idx[picks])

    def _farthest(self, idx: np.ndarray, k: int) -> np.ndarray:
        """Greedy farthest points in the GP's own metric (inputs scaled by its
        lengthscales): each pick maximises its distance to the training inputs and the
        picks before it, so a robot at rest (or slow) adds no near-duplicates."""
        ls = np.asarray(self.law.data.lengthscales, dtype=float)  # (n, d)
        # one metric for all outputs: full -> the outputs' geometric-mean lengthscale per
        # input; per_joint -> input i scaled by output i's lengthscale
        w = 1.0 / (np.exp(np.log(ls).mean(axis=0)) if ls.shape[1] > 1 else ls[:, 0])
        C = np.vstack([self._Z[i] for i in idx])
        Cw = C * w
        ref = self._X * w
        d = np.full(len(idx), np.inf)
        if ref.shape[0]:
            d = np.min(((Cw[:, None, :] - ref[None, :, :]) ** 2).sum(-1), axis=1)
        picks: list[int] = []
        for _ in range(k):
            j = int(np.argmax(d))
            picks.append(j)
            d = np.minimum(d, ((Cw - Cw[j]) ** 2).sum(-1))
            d[j] = -np.inf
        return np.sort(idx[picks])

    def due(self, t: float) -> bool:
        """A retrain is due at time t [s]: its time has come and at least points_per_retrain
        new candidates exist (otherwise it waits for them)."""
        nt = self.next_time()
        if nt is None or t < nt - 1e-9 * max(1.0, abs(nt)):
            return False
        return self.n_candidates >= self.cfg.points_per_retrain

    def maybe_retrain(self, t: float) -> np.ndarray | None:
        """Retrain when due at time t [s] and enough new candidates exist (at least
        points_per_retrain since the last retrain; otherwise it waits). Returns the new
        parameter vector (n_params,) or None."""
        if not self.due(t):
            return None
        p, _ = self._take(self._retrain(len(self._Z)), float(t))
        return p

    def _retrain(self, end: int, set_point: Any = None) -> tuple:
        """Selection among the candidates before ``end``, refit and (with ``set_point``: p ->
        theta_d) the new set point; changes nothing of the learner but its random generator
        (the selection's draws, then the refit's seed: the same order in the loop and in a
        worker), so it may run in a worker thread. The test error is not part of it: a
        record, not the control's, computed for each adopted GP when the records are read
        (:meth:`history`), off the control path (in a retrain process it had taken 0.5-1.9
        of the 3.4-6.1 ms before the reply on a slow VM, the hand-over's model arriving
        late). Returns (law, X_new, Y_new, p, wall [s], theta_d or None, end)."""
        sel = self._select(self.cfg.points_per_retrain, end)
        Z = np.vstack([self._Z[i] for i in sel])
        Y = np.vstack([self._Y[i] for i in sel])
        X_new, Y_new = np.vstack([self._X, Z]), np.vstack([self._Yd, Y])
        t0 = time.perf_counter()
        law = self.law.refit(
            X_new,
            Y_new,
            optimize=self.cfg.optimize_hyperparameters,
            seed=int(self.rng.integers(2**31 - 1)),
        )
        p = law.params()
        wall = time.perf_counter() - t0  # the refit and its packing
        theta_d = None if set_point is None else set_point(p)
        return law, X_new, Y_new, p, wall, theta_d, end

    def _take(self, result: tuple, t: float) -> tuple[np.ndarray, Any]:
        """Adopt a :meth:`_retrain` result started at time t: (p, theta_d or None)."""
        law, X_new, Y_new, p, wall, theta_d, end = result
        self._rec["t_retrain"].append(t)
        self._rec["retrain_time_s"].append(wall)
        self._rec["candidates"].append(end - self._used_upto)
        self._rec["dataset_size"].append(law.n_points)
        self._adopt(law, X_new, Y_new, end)
        if self._test is not None:  # its test error when the records are read
            self._unscored.append(law)
        return p, theta_d

    def _adopt(self, law: GPLaw, X: np.ndarray, Y: np.ndarray, end: int) -> None:
        """The learner's state after a retrain on the candidates before ``end``: its GP and
        the GP's data (X, Y labels); the records are :meth:`_take`'s (a retrain process's
        mirror adopts with this alone)."""
        self.law, self._X, self._Yd = law, X, Y
        self._used_upto = end

    # --- background retrain (scenario.online.retrain_delay) ------------------------------------
    def start_retrain(self, t: float, submit: Any, set_point: Any = None) -> Any:
        """The retrain due at t [s], run by ``submit`` (an executor's submit: a worker
        thread) on the candidates gathered until now (:meth:`_retrain`), off the control
        path. Returns the future, or None when no retrain is due. Apply its result with
        :meth:`finish_retrain`; until then the learner keeps gathering."""
        if not self.due(t):
            return None
        end = len(self._Z)  # the snapshot: the data of this instant, whatever comes later
        fut = submit(self._retrain, end, set_point)
        fut.t_retrain = float(t)
        return fut

    def finish_retrain(self, fut: Any) -> tuple[np.ndarray, Any]:
        """Wait for a background retrain and take its model: (p, theta_d or None).
        ``handover_wait`` [s]: how long the control thread waited for it, the wait alone (0
        where its result had come; a retrain process's sending, its reply's reading and a
        lost process's retrain run here are the loop's own work: ``_Retrain.waited``); since
        stop 42, so that a step over the period behind a late retrain is told from the
        loop's own work."""
        t_retrain = float(fut.t_retrain)
        if isinstance(fut, Future):  # a worker thread's
            self.handover_wait = 0.0
            if not fut.done():
                t0 = time.perf_counter()
                wait([fut])
                self.handover_wait = time.perf_counter() - t0
            return self._take(fut.result(), t_retrain)
        result = fut.result()  # a retrain process's (retrain_process._Retrain)
        self.handover_wait = fut.waited
        return self._take(result, t_retrain)

    def _record_error(self, law: GPLaw | None = None) -> None:
        """The test error of ``law`` (default: the learner's) appended to the records."""
        if self._test is None:
            return
        ev = prediction_error(self.law if law is None else law, *self._test)
        self._errs.append((ev.rmse, ev.rmse_norm, ev.relative))

    def _score(self) -> None:
        """The test errors of the GPs adopted since the last call, in their order."""
        while self._unscored:  # (one at a time: an error midway leaves the rest to score)
            self._record_error(self._unscored.pop(0))

    def history(self) -> dict[str, np.ndarray]:
        """Arrays for the /learning group. R = retrains done, n joints:
        t_retrain (R,) [s]; retrain_time_s (R,) [s] wall time of each refit (packing p
        included, test evaluation excluded); candidates (R,) points available at each
        retrain; dataset_size (R+1,) GP training points, [0] = initial; test_rmse (R+1, n)
        [Nm], test_rmse_norm (R+1,) [Nm], test_relative (R+1,) (only with a test set)."""
        self._score()
        out = {
            k: np.asarray(v, dtype=float if k != "dataset_size" else np.int64)
            for k, v in self._rec.items()
        }
        out["candidates"] = out["candidates"].astype(np.int64)
        if self._errs:
            out["test_rmse"] = np.vstack([e[0] for e in self._errs])
            out["test_rmse_norm"] = np.array([e[1] for e in self._errs])
            out["test_relative"] = np.array([e[2] for e in self._errs])
        return out

    def log(self) -> dict[str, Any]:
        """:meth:`history` plus the schedule as scalars (for the /learning group: arrays as
        datasets, scalars as attributes) and the final GP's training set (X, Y)."""
        out: dict[str, Any] = dict(self.history())
        c = self.cfg
        out.update(
            {
                "retrains_planned": int(c.retrains),
                "retrains_done": self.retrains_done,
                "points_per_retrain": int(c.points_per_retrain),
                "start": float(c.start),
                "period": float(c.period),
                "selection": str(c.selection),
                "optimize_hyperparameters": bool(c.optimize_hyperparameters),
                "max_points": int(c.max_points),
                "retrain_worker": self.retrain_worker,
                "n_test": 0 if self._test is None else int(self._test[0].shape[0]),
                "final_X": self.law.X,
                "final_Y": self.law.Y,
            }
        )
        if self.retrain_worker_error:
            out["retrain_worker_error"] = self.retrain_worker_error
        return out


__all__ = ["OnlineLearner"]
