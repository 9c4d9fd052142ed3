"""A dataset's HDF5 file (:mod:`flexjoint.learning.dataset`'s :class:`~flexjoint.learning.
dataset.Dataset`): written atomically, read back checked (shapes, the joint count, finite
values within a deflection's and a torque's range: one-line :class:`FileFormatError`), with
what the data covers per source (:func:`coverage`). (Moved out of dataset.py at stop 38: the
same code.)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..io.h5 import (
    FileFormatError,
    atomic_h5,
    from_str_array,
    open_checked,
    read_dict_attrs,
    read_group,
    str_array,
    write_group,
)
from .dataset import MAX_DEFLECTION, MAX_TORQUE, Dataset, RawTrajectory

KIND = "dataset"


def coverage(ds: Dataset) -> dict[str, np.ndarray]:
    """What the data covers, per source (and ``all`` training points), per joint (n,):
    ``<source>_z_min`` / ``_z_max`` [rad] of the measured deflection and ``<source>_psi_min``
    / ``_psi_max`` [Nm] of the true elastic torque (which segments of a law were reached)."""
    out: dict[str, np.ndarray] = {}
    for tag, sub in [("all", ds.train()), *[(t, ds.select(t)) for t in ds.counts()]]:
        if len(sub) == 0:
            continue
        out[f"{tag}_z_min"], out[f"{tag}_z_max"] = sub.X.min(axis=0), sub.X.max(axis=0)
        out[f"{tag}_psi_min"] = sub.psi_true.min(axis=0)
        out[f"{tag}_psi_max"] = sub.psi_true.max(axis=0)
    return out


def write_dataset(
    path: str | Path, ds: Dataset, provenance: dict[str, Any] | None = None, replace_ok=None
) -> None:
    """Write ``ds`` to an HDF5 file atomically (temp file in the same folder + rename).

    Layout: root attrs kind='dataset', schema_version=1, n, dt; /points: X, Y, psi_true,
    source, traj, step, t (attrs: units); /trajectories/NNNN: t, x, tau, [x_measured] (attr
    source); /label_check/<source>: rms_error, rms_psi, rms_error_misaligned (+ attrs
    relative, relative_misaligned, max_abs_error, n_samples); /coverage: :func:`coverage`;
    /provenance attrs."""
    with atomic_h5(path, KIND, replace_ok) as f:
        f.attrs["n"] = ds.n
        f.attrs["dt"] = ds.dt
        f.attrs["n_points"] = len(ds)
        g = f.create_group("points")
        for name, arr, unit in (
            ("X", ds.X, "rad"),
            ("Y", ds.Y, "Nm"),
            ("psi_true", ds.psi_true, "Nm"),
            ("t", ds.t, "s"),
        ):
            d = g.create_dataset(name, data=np.asarray(arr, dtype=float))
            d.attrs["unit"] = unit
        g.create_dataset("source", data=str_array(ds.source))
        g.create_dataset("traj", data=np.asarray(ds.traj, dtype=np.int64))
        g.create_dataset("step", data=np.asarray(ds.step, dtype=np.int64))
        g.attrs["X"] = "z = q - theta (measured)"
        g.attrs["Y"] = "psi label = B thdd + D_m thd - tau, backward difference paired with k-1"
        tg = f.create_group("trajectories")
        for i, tr in enumerate(ds.trajectories):
            h = tg.create_group(f"{i:04d}")
            h.attrs["source"] = tr.source
            h.create_dataset("t", data=tr.t)
            h.create_dataset("x", data=tr.x)
            h.create_dataset("tau", data=tr.tau)
            if tr.x_measured is not None:
                h.create_dataset("x_measured", data=tr.x_measured)
        write_group(f, "label_check", ds.label_check)
        cov = write_group(f, "coverage", coverage(ds))
        cov.attrs["about"] = "per source (all: the training points), per joint: z [rad], psi [Nm]"
        write_group(f, "provenance", provenance or {})


def read_dataset(path: str | Path) -> tuple[Dataset, dict[str, Any]]:
    """Read a dataset file -> (Dataset, provenance). Raises FileFormatError (a ValueError, one
    line) when the file is missing, corrupt, of another kind or schema version."""
    with open_checked(path, KIND) as f:
        g = f["points"]
        trs = []
        for key in sorted(f["trajectories"].keys()):
            h = f["trajectories"][key]
            trs.append(
                RawTrajectory(
                    str(read_dict_attrs(h)["source"]),
                    h["t"][()],
                    h["x"][()],
                    h["tau"][()],
                    h["x_measured"][()] if "x_measured" in h else None,
                )
            )
        checks = read_group(f["label_check"])
        ds = Dataset(
            X=g["X"][()],
            Y=g["Y"][()],
            psi_true=g["psi_true"][()],
            source=from_str_array(g["source"][()]),
            traj=g["traj"][()],
            step=g["step"][()],
            t=g["t"][()],
            dt=float(f.attrs["dt"]),
            trajectories=tuple(trs),
            label_check=checks,
        )
        prov = read_dict_attrs(f["provenance"])
        n_attr = f.attrs.get("n")
    if ds.X.ndim != 2 or ds.X.shape != ds.Y.shape or ds.X.shape != ds.psi_true.shape:
        raise FileFormatError(path, f"inconsistent shapes X {ds.X.shape}, Y {ds.Y.shape}")
    if n_attr is not None and int(n_attr) != ds.X.shape[1]:
        raise FileFormatError(
            path, f"attribute n = {int(n_attr)} joints but /points/X has {ds.X.shape[1]} columns"
        )
    for name, limit in (("X", MAX_DEFLECTION), ("Y", MAX_TORQUE), ("psi_true", MAX_TORQUE)):
        v = getattr(ds, name)
        if v.size and np.all(np.isfinite(v)) and float(np.max(np.abs(v))) > limit:
            raise FileFormatError(
                path,
                f"/points/{name} holds |values| up to {float(np.max(np.abs(v))):.3g}, beyond "
                f"{limit:g} ({'rad' if name == 'X' else 'Nm'}): not a deflection / torque dataset",
            )
    for name in ("X", "Y", "psi_true"):
        bad = np.nonzero(~np.all(np.isfinite(getattr(ds, name)), axis=1))[0]
        if bad.size:
            k = int(bad[0])
            raise FileFormatError(
                path,
                f"/points/{name} row {k} (source {ds.source[k]}, t = {ds.t[k]:.4g} s) holds a "
                f"non-finite value; {bad.size} rows in all. A dataset must be finite",
            )
    return ds, prov


__all__ = ["coverage", "read_dataset", "write_dataset", "FileFormatError", "KIND"]
