"""The elastic laws by name (:data:`ANALYTIC_LAWS`, :data:`LAW_PARAMETERS`): an analytic law
from its config section (:func:`law_from_config`), and as the entries stored beside a learned
model (:func:`law_parameters`, :func:`law_from_parameters`). Moved out of :mod:`.elastic`
(the laws themselves) at stop 39: the same code.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .elastic import AnalyticLaw, BacklashLaw, CubicLaw, HarmonicDriveLaw

ANALYTIC_LAWS = ("cubic", "hardening", "harmonic_drive", "backlash")
LEARNED_LAWS = ("gp", "nn")
LAW_PARAMETERS: dict[str, dict[str, float]] = {
    # name -> its config fields and their defaults (per-joint values unless 'smooth')
    "cubic": {"k1": 1.0e3, "k2": 1.0e2},
    "hardening": {"k1": 1.0e3, "k2": 1.5e5},
    "harmonic_drive": {
        "k1": 550.0,
        "k2": 880.0,
        "k3": 1.0e3,
        "t1": 20.0,
        "t2": 70.0,
        "smooth": 0.1,
    },
    "backlash": {"k1": 1.0e3, "b": 1.0e-3, "k_in": 1.0, "smooth": 0.1},
    "gp": {},
    "nn": {},
}


def law_from_config(e: Any) -> AnalyticLaw:
    """The analytic law of an ``ElasticConfig`` (the plant, an analytic predictor or a prior);
    learned laws (gp, nn) are loaded by :func:`flexjoint.learning.models.load_law`."""
    if e.law in ("cubic", "hardening"):
        return CubicLaw(tuple(e.k1), tuple(e.k2), name=e.law)
    if e.law == "harmonic_drive":
        return HarmonicDriveLaw(
            tuple(e.k1), tuple(e.k2), tuple(e.k3), tuple(e.t1), tuple(e.t2), float(e.smooth)
        )
    if e.law == "backlash":
        return BacklashLaw(tuple(e.k1), tuple(e.b), tuple(e.k_in), float(e.smooth))
    raise ValueError(f"law {e.law} is not analytic; load it with flexjoint.learning")


def law_parameters(law: AnalyticLaw) -> dict[str, Any]:
    """An analytic law as its config entries (``law`` and the parameters of
    ``LAW_PARAMETERS``): stored with learned models, compared with a config's prior."""
    if isinstance(law, CubicLaw):
        return {"law": law.name, "k1": list(law.k1), "k2": list(law.k2)}
    if isinstance(law, HarmonicDriveLaw):
        return {
            "law": law.name,
            "k1": list(law.k1),
            "k2": list(law.k2),
            "k3": list(law.k3),
            "t1": list(law.t1),
            "t2": list(law.t2),
            "smooth": float(law.smooth),
        }
    if isinstance(law, BacklashLaw):
        return {
            "law": law.name,
            "k1": list(law.k),
            "b": list(law.b),
            "k_in": list(law.k_in),
            "smooth": float(law.smooth),
        }
    raise TypeError(f"not an analytic law: {law!r}")


def law_from_parameters(d: dict[str, Any]) -> AnalyticLaw:
    """The inverse of :func:`law_parameters`."""
    from types import SimpleNamespace

    fields = {
        k: (v if k in ("law", "smooth") else [float(x) for x in np.atleast_1d(v)])
        for k, v in d.items()
    }
    return law_from_config(SimpleNamespace(**fields))


__all__ = [
    "ANALYTIC_LAWS",
    "LEARNED_LAWS",
    "LAW_PARAMETERS",
    "law_from_config",
    "law_parameters",
    "law_from_parameters",
]
