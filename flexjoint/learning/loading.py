"""What the closed loop needs from the learning code (:mod:`flexjoint.experiments.simulate`).

* :func:`load_law`: a learned law from a model file (see :func:`flexjoint.learning.models.
  load_law`).
* :func:`make_online_learner`: the :class:`~flexjoint.learning.online.OnlineLearner` of an
  experiment config whose scenario has ``online.enabled``. Its fixed test set is the held-out
  test set stored with the predictor's model (``/evaluation/test_X``, ``test_psi_true``), or,
  for a model file without one, a noise-free exciting test set generated from the seed.
"""

from __future__ import annotations

import numpy as np

from .models import load_law, read_model
from .online import OnlineLearner


def online_test_set(cfg, robot) -> tuple[np.ndarray, np.ndarray]:
    """(X (k, n), psi_true (k, n)) for the online learner of experiment config ``cfg``."""
    pred = cfg.scenario.predictor
    if pred is not None and pred.model:
        _, info = read_model(cfg.resolve_path(pred.model))
        ev = info.get("evaluation", {})
        if "test_X" in ev and "test_psi_true" in ev:
            return np.asarray(ev["test_X"], float), np.asarray(ev["test_psi_true"], float)
    from .dataset import exciting_test_set

    te = exciting_test_set(robot, dt=cfg.sim.dt, seed=cfg.sim.seed)
    return te.X, te.psi_true


def make_online_learner(cfg, robot, law) -> OnlineLearner:
    """The online learner for ``cfg`` (a :class:`flexjoint.config.Config`) starting from
    ``law``, the predictor's GP loaded with ``max_points = cfg.scenario.online.max_points``
    (so the solver built on ``law`` accepts the learner's parameter vectors). Raises
    ConfigError when the schedule needs more slots than max_points or the law is not a GP,
    ValueError when ``law`` was loaded with another number of slots (a caller's mistake)."""
    from ..config import ConfigError
    from .gp_law import GPLaw

    on = cfg.scenario.online
    if not isinstance(law, GPLaw):
        raise ConfigError(
            cfg.source,
            "scenario.online.enabled",
            f"online learning needs predictor law gp, got {law.name}",
        )
    if law.max_points != on.max_points:
        raise ValueError(
            f"the predictor GP has {law.max_points} slots but "
            f"scenario.online.max_points = {on.max_points}: load it with "
            f"max_points={on.max_points}"
        )
    rng = np.random.default_rng(np.random.SeedSequence([int(cfg.sim.seed), 6]))
    try:
        return OnlineLearner(law, on, robot, cfg.sim.dt, rng, test=online_test_set(cfg, robot))
    except ValueError as e:
        raise ConfigError(cfg.source, "scenario.online.max_points", str(e)) from None


__all__ = ["load_law", "make_online_learner", "online_test_set"]
