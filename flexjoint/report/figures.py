"""Figures: the only module that imports matplotlib. Functions draw results on an Axes.

Results are data, plots are views: every function takes a RunResult (or plain arrays) and an
optional Axes, and returns the Axes. One colour per scenario across all figures
(:mod:`.catalog`). The matplotlib backend is never switched here: the CLI selects Agg (files
only) through ``MPLBACKEND``; a notebook keeps its own.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .catalog import JOINT_STYLES, REPORT_DESIGN, color, label, order


def style() -> None:
    plt.rcParams.update(
        {
            "figure.dpi": 110,
            "savefig.dpi": 150,
            "font.size": 9,
            "axes.grid": True,
            "grid.alpha": 0.3,
            "axes.spines.top": False,
            "axes.spines.right": False,
            "legend.frameon": False,
            "figure.constrained_layout.use": True,
        }
    )


def _scenario(res) -> str:
    return str(res.provenance.get("scenario", res.name))


def data_label(res) -> str:
    """'20 points' for a run whose predictor is learned ('20 -> 120 points' online)."""
    n0 = res.provenance.get("predictor_points")
    if n0 is None:
        return ""
    sizes = res.learning.get("dataset_size") if res.learning else None
    if sizes is not None and len(sizes) > 1:
        return f"{int(sizes[0])} -> {int(sizes[-1])} points"
    return f"{int(n0)} points"


def plot_link_errors(res, ax=None, title: str | None = None, extra_label: str = ""):
    """q_i - q_d,i [rad] against t [s], one line style per joint."""
    ax = ax or plt.subplots(figsize=(5, 3))[1]
    extra_label = ", ".join(x for x in (extra_label, data_label(res)) if x)
    tr = res.trajectory
    c = color(_scenario(res))
    for i in range(tr.q.shape[1]):
        ax.plot(
            tr.t,
            tr.q[:, i] - tr.q_d[i],
            JOINT_STYLES[i % 4],
            color=c,
            lw=1.2,
            label=f"joint {i + 1}",
        )
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(r"link error $q_i - q_{d,i}$ [rad]")
    ax.set_title(title or f"{label(_scenario(res), extra_label)}, {res.provenance.get('case')}")
    ax.legend()
    return ax


def plot_torques(res, ax=None, title: str | None = None):
    """tau_MPC (solid) and applied tau = tau_MPC + g(q_d) (thin) [Nm] against t [s]."""
    ax = ax or plt.subplots(figsize=(5, 3))[1]
    tr = res.trajectory
    t = tr.t[:-1]
    c = color(_scenario(res))
    for i in range(tr.tau.shape[1]):
        ax.plot(
            t,
            tr.tau_mpc[:, i],
            JOINT_STYLES[i % 4],
            color=c,
            lw=1.2,
            label=rf"$\tau_{{MPC,{i + 1}}}$",
        )
        ax.plot(
            t,
            tr.tau[:, i],
            JOINT_STYLES[i % 4],
            color="0.5",
            lw=0.7,
            label=rf"$\tau_{i + 1}$ (with $g(q_d)$)",
        )
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("motor torque [Nm]")
    ax.set_title(title or f"torques: {label(_scenario(res))}, {res.provenance.get('case')}")
    ax.legend(ncol=2)
    return ax


def plot_error_overlay(results, ax=None, tol: float | None = None, title: str = ""):
    """||q - q_d|| [rad] on a log scale for several runs (one colour per scenario)."""
    ax = ax or plt.subplots(figsize=(6, 3.5))[1]
    results = sorted(results, key=lambda re: (order(_scenario(re[0])), _scenario(re[0])))
    for res, extra in results:
        tr = res.trajectory
        T = float(tr.t[-1])
        if abs(T - 1.0) > 1e-9 and res.provenance.get("design", REPORT_DESIGN) == "report":
            extra = ", ".join(x for x in (extra, f"{T:g} s run") if x)
        err = np.maximum(np.linalg.norm(tr.q - tr.q_d, axis=1), 1e-12)
        ls = "--" if res.provenance.get("design", REPORT_DESIGN) != "report" else "-"
        extra = ", ".join(x for x in (extra, data_label(res)) if x)
        ax.semilogy(
            tr.t, err, ls, color=color(_scenario(res)), lw=1.2, label=label(_scenario(res), extra)
        )
    if tol:
        ax.axhline(tol, color="k", lw=0.6, ls=":", label=f"{tol:g} rad")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(r"$\|q - q_d\|$ [rad]")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the data
    return ax


def plot_backoffs(results, ax=None):
    """The largest zero-order back-off [rad] of each joint along a run's first plan, with
    the GP after each retrain (0: the initial model), one line per run, log scale."""
    ax = ax or plt.subplots(figsize=(6, 3.5))[1]
    for i, res in enumerate(results):
        b = np.asarray(res.learning["backoff_first_plan"], dtype=float)
        for j in range(b.shape[1]):
            ax.semilogy(
                np.arange(b.shape[0]),
                np.maximum(b[:, j], 1e-12),
                JOINT_STYLES[j % 4] + "o",
                color=f"C{i % 10}",
                ms=3,
                lw=1.2,
                label=f"{res.name}, joint {j + 1}",
            )
    ax.set_xlabel("retrain (0: the initial GP)")
    ax.set_ylabel("largest back-off [rad]")
    ax.set_title("zero-order back-offs as online data arrive")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return ax


def plot_prediction_error(t, err, rmse, name: str, ax=None, colour=None):
    """Prediction error psi_hat - psi [Nm] per component along a test trajectory (figs. 5-6)."""
    ax = ax or plt.subplots(figsize=(5, 3))[1]
    t = np.asarray(t, dtype=float)
    err = np.asarray(err, dtype=float)
    # several test trajectories one after the other: break the line where time restarts
    cut = np.nonzero(np.diff(t) < 0)[0] + 1
    if cut.size:
        t = np.insert(t, cut, np.nan)
        err = np.insert(err, cut, np.nan, axis=0)
    for i in range(err.shape[1]):
        ax.plot(
            t,
            err[:, i],
            JOINT_STYLES[i % 4],
            color=colour,
            lw=1.0,
            label=f"component {i + 1} (RMSE {rmse[i]:.3g} Nm)",
        )
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("time along the test trajectory [s]")
    ax.set_ylabel(r"$\hat\psi - \psi$ [Nm]")
    ax.set_title(name)
    ax.legend()
    return ax


def plot_online_error(results, ax=None):
    """Prediction error on the fixed test set after each online retrain (fig. 12b)."""
    ax = ax or plt.subplots(figsize=(5, 3))[1]
    for res in results:
        lg = res.learning
        err = np.asarray(lg.get("test_rmse", []), dtype=float)
        if err.size == 0:
            continue
        sizes = np.asarray(lg.get("dataset_size", np.arange(err.size)))
        e = err if err.ndim == 1 else np.linalg.norm(err, axis=1)
        case = str(res.provenance.get("case"))
        design = str(res.provenance.get("design", REPORT_DESIGN))
        ax.plot(
            np.arange(e.size),
            e,
            "-" if design == "report" else "--",
            marker="o" if case.endswith("1") else "s",
            color=color(_scenario(res)),
            ms=3,
            label=f"{_scenario(res)}, {case}, {design} ({int(sizes[0])} -> {int(sizes[-1])} "
            "points)",
        )
    ax.set_yscale("log")  # the runs span four decades (0.0003 .. 10 Nm)
    ax.set_xlabel("retrain (0 = initial GP)")
    ax.set_ylabel("test prediction RMSE [Nm]")
    ax.set_title("online GP: prediction error after each retrain")
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the data
    return ax


def plot_metric_against_axis(
    groups: dict,
    line_keys: list[str],
    x: str,
    ylabel: str,
    ax=None,
    log: bool = False,
    spread: bool = True,
    title: str = "",
):
    """A sweep metric against one axis: one line per group of the other axes, the mean over
    seeds with its min-max band. ``groups``: {labels: (xs, mean, lo, hi, unsettled share)}
    (:func:`flexjoint.report.sweeps.aggregate`). Points where no run gave a number (never
    settled) are marked on the bottom axis."""
    ax = ax or plt.subplots(figsize=(6, 3.5))[1]
    unsettled = False
    for i, (g, (xs, mean, lo, hi, missing)) in enumerate(sorted(groups.items())):
        lab = ", ".join(f"{k.split('.')[-1]} {v}" for k, v in zip(line_keys, g) if v)
        lab = lab or ("mean over seeds" if spread else "runs")
        c = f"C{i % 10}"
        ax.plot(xs, mean, "-o", color=c, ms=3, lw=1.2, label=lab)
        if spread:
            ax.fill_between(xs, lo, hi, color=c, alpha=0.2, lw=0)
        gone = missing > 0
        if np.any(gone):
            unsettled = True
            ax.plot(
                xs[gone],
                np.zeros(int(gone.sum())),
                "x",
                color=c,
                ms=6,
                transform=ax.get_xaxis_transform(),
                clip_on=False,
            )
    if log:
        ax.set_yscale("log")
    if spread:
        ax.fill_between([], [], [], color="0.6", alpha=0.3, lw=0, label="min-max over seeds")
    if unsettled:
        ax.plot([], [], "x", color="0.3", label="x on the axis: a run without a value")
    ax.set_xlabel(x)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return ax


def plot_heatmap(
    rows: list[dict], x: str, y: str, metric: str, ax=None, log: bool = False, title: str = ""
):
    """A metric over two axes of a sweep (the mean where several runs share a cell)."""
    ax = ax or plt.subplots(figsize=(5, 4))[1]
    xs = sorted({r[x] for r in rows})
    ys = sorted({r[y] for r in rows})
    grid = np.full((len(ys), len(xs)), np.nan)
    for j, yv in enumerate(ys):
        for i, xv in enumerate(xs):
            v = [
                r[metric]
                for r in rows
                if r[x] == xv
                and r[y] == yv
                and isinstance(r[metric], float)
                and np.isfinite(r[metric])
            ]
            if v:
                grid[j, i] = np.mean(v)
    data = np.log10(grid) if log else grid
    im = ax.imshow(
        data,
        origin="lower",
        aspect="auto",
        cmap="viridis",
        extent=(-0.5, len(xs) - 0.5, -0.5, len(ys) - 0.5),
    )
    ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs], rotation=45)
    ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.figure.colorbar(im, ax=ax, label=f"log10 {metric}" if log else metric)
    ax.set_title(title, fontsize=8)
    return ax


def save(fig, path_stem, formats=("png", "pdf")) -> list[str]:
    """Save a figure (PNG and PDF by default); returns the paths."""
    out = []
    for ext in formats:
        p = f"{path_stem}.{ext}"
        fig.savefig(p)
        out.append(p)
    plt.close(fig)
    return out


def new_figure(nrows=1, ncols=1, figsize=(5, 3), quick: bool = False):
    """A styled figure with an (nrows, ncols) array of Axes. ``quick``: fixed margins instead
    of the constrained layout (for the many per-run figures: 5x faster to save)."""
    style()
    if quick:
        fig, ax = plt.subplots(nrows, ncols, figsize=figsize, squeeze=False, layout="none")
        fig.subplots_adjust(left=0.08, right=0.98, bottom=0.16, top=0.88, wspace=0.28)
        return fig, ax
    return plt.subplots(nrows, ncols, figsize=figsize, squeeze=False)
