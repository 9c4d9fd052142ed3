"""A GP law in a model file (:func:`gp_to_h5`, :func:`gp_from_h5`): its data as arrays and
attributes in an HDF5 group (no pickles), a prior's parameters beside them, checked on the
way back. Moved out of :mod:`.gp_law` at stop 39: the same code.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..config.robot import MAX_GP_POINTS
from .gp import ARRAYS, GPData
from .gp_law import GPLaw


def gp_to_h5(group: Any, law: GPLaw) -> None:
    """Store a GPLaw in an h5py group (arrays + attrs; no pickles)."""
    d = law.data
    group.attrs["model"] = "gp"
    group.attrs["structure"] = d.structure
    group.attrs["kernel"] = d.kernel
    group.attrs["max_points"] = law.max_points
    group.attrs["jitter"] = d.jitter
    group.attrs["normalize_y"] = bool(d.normalize_y)
    group.attrs["ard"] = bool(d.ard)
    for name in ("lengthscale_bounds", "signal_variance_bounds", "noise_bounds"):
        group.attrs[name] = np.asarray(getattr(d, name), dtype=float)
    for name in ARRAYS:
        group.create_dataset(name, data=np.asarray(getattr(d, name), dtype=float))
    if law.prior is not None:  # Y above are the residual labels then
        from ..io.h5 import write_group
        from ..model.laws import law_parameters

        write_group(group, "prior", law_parameters(law.prior))


def gp_from_h5(group: Any) -> GPLaw:
    a = group.attrs
    s = lambda v: v.decode() if isinstance(v, bytes) else str(v)  # noqa: E731
    data = GPData(
        structure=s(a["structure"]),
        kernel=s(a["kernel"]),
        **{k: group[k][()] for k in ARRAYS},
        jitter=float(a["jitter"]),
        normalize_y=bool(a["normalize_y"]),
        lengthscale_bounds=tuple(float(v) for v in a["lengthscale_bounds"]),
        signal_variance_bounds=tuple(float(v) for v in a["signal_variance_bounds"]),
        noise_bounds=tuple(float(v) for v in a["noise_bounds"]),
        ard=bool(a["ard"]),
    )
    prior = None
    if "prior" in group:
        from ..io.h5 import read_group
        from ..model.laws import law_from_parameters

        prior = law_from_parameters(read_group(group["prior"]))
    data.check()
    max_points = int(a["max_points"])
    if not data.m <= max_points <= MAX_GP_POINTS:
        raise ValueError(
            f"max_points {max_points} must be in {data.m}..{MAX_GP_POINTS} (training points..limit)"
        )
    return GPLaw(data, max_points, prior=prior)


__all__ = ["gp_to_h5", "gp_from_h5"]
