"""Tracking and encoder runs in the report (issue 15): figures, the table and claims T1 / T2.

* tracking runs carry a ``/reference`` group (a ``case.reference``), encoder runs an
  ``/estimator`` group (``sim.sensors``); the set-point claims of the report read neither;
* ``tracking_<plant>_<case>.{png,pdf}``: ||q - q_ref|| over time of every controller (exact
  state), with the tip path against the reference for the 2R circle / figure 8;
* ``tracking.md`` / ``.csv``: one row per tracking run;
* T1: each NMPC design's RMS tracking error against the PD baseline's, per reference (plant
  and predictor alike); T2: with 17-bit encoders and the EKF, the regulation error at rest
  within 2 quantisation steps and the settling time within 1.1x of the exact-state run;
  T2b the EKF against the difference estimator; T3 the residual GP against the rated prior
  on the harmonic-drive arm; T4 online learning from estimated states.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import yaml

from ..experiments.results import RunResult
from .catalog import REPORT_DESIGN
from .claims import (
    MEANINGFUL,
    Claim,
    _settle,  # settling time, inf when not settled
    verdict,
)

BASELINE = "pd"
T2_STEPS = 2.0  # the error at rest within this many quantisation steps (issue 15)
T2_SETTLING = 1.1  # and the settling time within this factor of the exact-state run
EXACT_SCENARIO, ENCODER_SCENARIO = "exact_state", "encoders"  # scenario names of the study
DIFF_SCENARIO = "encoders_diff"  # the same encoders, the finite-difference estimator


def is_tracking(r: RunResult) -> bool:
    return "reference" in r.extra


def has_sensors(r: RunResult) -> bool:
    return "estimator" in r.extra


def regulation_runs(runs: list[RunResult]) -> list[RunResult]:
    """The runs the report's own claims read: set points from the exact state."""
    return [r for r in runs if not is_tracking(r) and not has_sensors(r)]


def _design(r: RunResult) -> str:
    return str(r.provenance.get("design", REPORT_DESIGN))


def _sensors(r: RunResult) -> dict[str, Any]:
    try:
        cfg = yaml.safe_load(str(r.provenance.get("config", ""))) or {}
        return dict((cfg.get("sim") or {}).get("sensors") or {})
    except (yaml.YAMLError, AttributeError, TypeError, ValueError):
        return {}


def sensors_label(r: RunResult) -> str:
    if not has_sensors(r):
        return "exact state"
    s = _sensors(r)
    counts = s.get("counts_per_rev")
    bits = f"{math.log2(counts):.0f}-bit" if counts else "exact"
    est = (s.get("estimator") or {}).get("kind", "kalman")
    noise = s.get("noise_q") or s.get("noise_theta")
    return f"{bits} encoders{' + noise' if noise else ''}, {est}"


def tracking_rows(runs: list[RunResult]) -> list[dict[str, Any]]:
    rows = []
    for r in runs:
        if not is_tracking(r):
            continue
        m = r.metrics
        rows.append(
            {
                "plant": r.provenance.get("plant", "cubic"),
                "scenario": r.provenance.get("scenario"),
                "reference": r.provenance.get("case"),
                "controller": _design(r),
                "sensors": sensors_label(r),
                "rms_mrad": 1e3 * float(m.get("tracking_rms", float("nan"))),
                "max_mrad": 1e3 * float(m.get("tracking_max", float("nan"))),
                "tip_rms_mm": 1e3 * float(m["tip_rms"]) if "tip_rms" in m else None,
                "max_tau": m.get("max_abs_tau"),
                "at_bound": m.get("time_at_bound"),
                "p50_ms": 1e3 * float(m.get("solve_time_p50", float("nan"))),
                "p99_ms": 1e3 * float(m.get("solve_time_p99", float("nan"))),
                "file": r.name,
            }
        )
    return sorted(
        rows,
        key=lambda x: (x["plant"], x["scenario"], x["reference"], x["controller"], x["sensors"]),
    )


TRACKING_COLUMNS = [
    ("plant", "plant law"),
    ("scenario", "predictor"),
    ("reference", "reference"),
    ("controller", "controller"),
    ("sensors", "sensors"),
    ("rms_mrad", "RMS ||q - q_ref|| [mrad]"),
    ("max_mrad", "max [mrad]"),
    ("tip_rms_mm", "tip RMS [mm]"),
    ("max_tau", "max |tau| [Nm]"),
    ("at_bound", "time at bound [s]"),
    ("p50_ms", "p50 [ms]"),
    ("p99_ms", "p99 [ms]"),
    ("file", "run"),
]


def _key(r: RunResult) -> tuple[str, str, str]:
    return (
        str(r.provenance.get("plant", "cubic")),
        str(r.provenance.get("scenario")),
        str(r.provenance.get("case")),
    )


def tracking_claims(runs: list[RunResult]) -> list[Claim]:
    """T1 per (plant, predictor, design) and T2 per design (see the module docstring)."""
    exact = [r for r in runs if is_tracking(r) and not has_sensors(r)]
    pd = {_key(r): r for r in exact if _design(r) == BASELINE}
    groups: dict[tuple[str, str, str], list[RunResult]] = {}
    for r in exact:
        if _design(r) != BASELINE and _key(r) in pd:
            plant, scen, _ = _key(r)
            groups.setdefault((plant, scen, _design(r)), []).append(r)
    out = []
    for (plant, scen, design), rs in sorted(groups.items()):
        flags, parts = [], []
        for r in sorted(rs, key=lambda r: str(r.provenance.get("case"))):
            a = float(r.metrics["tracking_rms"])
            b = float(pd[_key(r)].metrics["tracking_rms"])
            ratio = a / b if b > 0 else float("inf")
            flags.append(ratio < 1 - MEANINGFUL)
            parts.append(
                f"{r.provenance.get('case')}: {1e3 * a:.3g} vs {1e3 * b:.3g} mrad ({ratio:.2f}x)"
            )
        where = "" if plant == "cubic" else f", {plant} joints"
        out.append(
            Claim(
                f"T1: the {design} NMPC tracks with a smaller RMS link error than the PD "
                f"baseline with the same flatness feedforward [predictor {scen}{where}; "
                f"smaller: by > {MEANINGFUL:.0%}]",
                "issue",
                "; ".join(parts),
                verdict(flags),
            )
        )
    return out + _t3(exact) + _t2(runs) + _t4(runs)


ONLINE_EXACT, ONLINE_ENCODERS = "online_exact_state", "online_encoders"  # the study's names
T4_SETTLING = 1.1  # online learning under encoders settles within this factor of the exact


def _t4(runs: list[RunResult]) -> list[Claim]:
    """T4: online learning from the EKF's estimates (labels from estimated states) against
    the same run from the exact state."""
    by = {
        (str(r.provenance.get("case")), str(r.provenance.get("scenario"))): r
        for r in runs
        if not is_tracking(r)
    }
    flags, parts = [], []
    for (case, scen), e in sorted(by.items()):
        b = by.get((case, ONLINE_EXACT))
        if scen != ONLINE_ENCODERS or b is None:
            continue
        se, sb = _settle(e), _settle(b)
        fe, fb = float(e.metrics["final_error"]), float(b.metrics["final_error"])
        te = e.learning.get("test_rmse") if hasattr(e, "learning") else None
        tb = b.learning.get("test_rmse") if hasattr(b, "learning") else None
        flags.append(math.isfinite(se) and math.isfinite(sb) and se <= T4_SETTLING * sb)
        st = "not settled" if not math.isfinite(se) else f"{se:.3f} s"
        sbt = "not settled" if not math.isfinite(sb) else f"{sb:.3f} s"
        extra = ""
        if te is not None and tb is not None and np.size(te) and np.size(tb):
            ne = float(np.linalg.norm(np.atleast_2d(te)[-1]))  # over the joints
            nb = float(np.linalg.norm(np.atleast_2d(tb)[-1]))
            extra = f", test RMSE after the last retrain {ne:.3g} vs {nb:.3g} Nm"
        parts.append(f"{case}: settling {st} vs {sbt}, final error {fe:.2e} vs {fb:.2e} rad{extra}")
    if not parts:
        return []
    return [
        Claim(
            "T4: online learning from 17-bit encoders and the EKF (labels from estimated "
            "states) settles within "
            f"{T4_SETTLING:g}x of the same online run from the exact state [harmonic drive, "
            "near-limit design, from the rated prior]",
            "issue",
            "; ".join(parts),
            verdict(flags),
        )
    ]


PRIOR_SCENARIO, GP_SCENARIO = "hd_prior", "hd_offline_gp_rich"  # the harmonic-drive study's


def _t3(exact: list[RunResult]) -> list[Claim]:
    """T3: the residual GP (model and feedforward) against the rated prior it corrects."""
    runs = {(_design(r), _key(r)): r for r in exact}
    flags, parts = [], []
    for (design, (plant, scen, case)), r in sorted(runs.items()):
        if scen != PRIOR_SCENARIO:
            continue
        g = runs.get((design, (plant, GP_SCENARIO, case)))
        if g is None:
            continue
        a, b = float(g.metrics["tracking_rms"]), float(r.metrics["tracking_rms"])
        flags.append(a < (1 - MEANINGFUL) * b)
        parts.append(f"{design} {case}: {1e3 * a:.3g} vs {1e3 * b:.3g} mrad ({a / b:.3f}x)")
    if not parts:
        return []
    return [
        Claim(
            "T3: on the harmonic-drive arm the rich residual GP (in the model and the flatness "
            "feedforward) tracks better than the rated linear prior alone [RMS link error; "
            f"better: by > {MEANINGFUL:.0%}]",
            "issue",
            "; ".join(parts),
            verdict(flags),
        )
    ]


def _t2(runs: list[RunResult]) -> list[Claim]:
    base: dict[tuple[str, str], RunResult] = {}
    enc: dict[tuple[str, str], RunResult] = {}
    for r in runs:
        if is_tracking(r):
            continue
        key = (_design(r), str(r.provenance.get("case")))
        scen = r.provenance.get("scenario")
        if scen == EXACT_SCENARIO and not has_sensors(r):
            base[key] = r
        elif scen == ENCODER_SCENARIO and has_sensors(r):
            enc[key] = r
    out = []
    diff = {
        (_design(r), str(r.provenance.get("case"))): r
        for r in runs
        if not is_tracking(r) and r.provenance.get("scenario") == DIFF_SCENARIO and has_sensors(r)
    }
    flags_d, parts_d = [], []
    for key in sorted(set(enc) & set(diff)):
        a, b = enc[key], diff[key]
        va = float(a.metrics["estimation_rms_thetadot"])
        vb = float(b.metrics["estimation_rms_thetadot"])
        flags_d.append(va < (1 - MEANINGFUL) * vb)
        parts_d.append(
            f"{key[0]} {key[1]}: thetadot RMS {va:.2e} vs {vb:.2e} rad/s, final error "
            f"{float(a.metrics['final_error']):.1e} vs {float(b.metrics['final_error']):.1e} rad"
        )
    if parts_d:
        out.append(
            Claim(
                "T2b: the EKF estimates the motor velocity better than finite differences + "
                f"a 100 Hz low-pass, same 17-bit encoders [better: by > {MEANINGFUL:.0%}]",
                "issue",
                "; ".join(parts_d),
                verdict(flags_d),
            )
        )
    for design in sorted({d for d, _ in enc}):
        flags, parts = [], []
        for key in sorted(k for k in enc if k[0] == design and k in base):
            e, b = enc[key], base[key]
            counts = _sensors(e).get("counts_per_rev")
            step = 2 * math.pi / counts if counts else 0.0
            fe, fb = float(e.metrics["final_error"]), float(b.metrics["final_error"])
            se, sb = _settle(e), _settle(b)
            st = "not settled" if not math.isfinite(se) else f"{se:.3f} s"
            sbt = "not settled" if not math.isfinite(sb) else f"{sb:.3f} s"
            if not step:
                parts.append(f"{key[1]}: no quantisation")
                continue
            if fb > T2_STEPS * step:  # the exact-state run still moves at the end: no rest
                parts.append(
                    f"{key[1]}: not at rest by the end of the run (exact state: final error "
                    f"{fb:.2e} rad = {fb / step:.1f} steps; encoders {fe:.2e} rad), settling "
                    f"{st} vs exact {sbt}: not judged"
                )
                continue
            ok_err = fe <= T2_STEPS * step
            ok_settle = math.isfinite(se) and math.isfinite(sb) and se <= T2_SETTLING * sb
            flags.append(ok_err and ok_settle)
            parts.append(
                f"{key[1]}: error at rest {fe:.2e} rad = {fe / step:.2f} steps (exact state "
                f"{fb:.1e}), settling {st} vs exact {sbt}"
            )
        if parts:
            out.append(
                Claim(
                    f"T2: with 17-bit encoders and the EKF, the {design} controller's error "
                    f"at rest stays within {T2_STEPS:g} quantisation steps and its settling "
                    f"time within {T2_SETTLING:g}x of the exact-state run",
                    "issue",
                    "; ".join(parts),
                    verdict(flags),
                )
            )
    return out


COLOURS = {"report": "#1b9e77", "near_limit": "#7570b3", "pd": "#d95f02"}


def plot_tracking_errors(runs: list[RunResult], ax: Any) -> Any:
    """||q - q_ref|| [rad] on a log axis, one line per controller."""
    for r in sorted(runs, key=_design):
        ref = r.extra["reference"]
        tr = r.trajectory
        e = np.maximum(np.linalg.norm(tr.q - np.asarray(ref["q_ref"]), axis=1), 1e-12)
        d = _design(r)
        lbl = f"{d} (RMS {1e3 * float(r.metrics['tracking_rms']):.3g} mrad)"
        ax.semilogy(tr.t, e, color=COLOURS.get(d), lw=1.0, label=lbl)
    ax.set_ylim(bottom=1e-7)  # the runs start on the reference: keep the axis readable
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(r"$\|q - q_{ref}\|$ [rad]")
    ax.legend(fontsize=7)
    return ax


def plot_tip_paths(runs: list[RunResult], ax: Any) -> Any:
    """The 2R tip in the plane [m] against the reference (errors magnified for visibility is
    not done: the paths are drawn as they are, the reference dashed)."""
    first = True
    for r in sorted(runs, key=_design):
        ref = r.extra["reference"]
        if "tip" not in ref:
            continue
        tip, tref = np.asarray(ref["tip"]), np.asarray(ref["tip_ref"])
        if first:
            ax.plot(tref[:, 0], tref[:, 1], "k--", lw=0.8, label="reference")
            first = False
        ax.plot(tip[:, 0], tip[:, 1], color=COLOURS.get(_design(r)), lw=0.9, label=_design(r))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=7)
    return ax


def tracking_figures(runs: list[RunResult], out_dir: Any, safe: Any) -> list[str]:
    """One figure per (plant, predictor, reference) of the exact-state tracking runs."""
    from . import figures as P

    groups: dict[tuple[str, str, str], list[RunResult]] = {}
    for r in runs:
        if is_tracking(r) and not has_sensors(r):
            groups.setdefault(_key(r), []).append(r)
    written: list[str] = []
    for (plant, scen, case), rs in sorted(groups.items()):
        path = any(  # the tip path tells something for the Cartesian references only
            "tip" in r.extra["reference"]
            and str(r.extra["reference"].get("kind", "")) in ("circle", "figure8")
            for r in rs
        )
        fig, ax = P.new_figure(1, 2 if path else 1, figsize=(10.0 if path else 6.5, 3.4))
        plot_tracking_errors(rs, ax[0, 0])
        ax[0, 0].set_title(f"{case} ({plant} joints, predictor {scen})", fontsize=9)
        if path:
            plot_tip_paths(rs, ax[0, 1])
        stem = (
            f"tracking_{case}"
            if (plant, scen) == ("cubic", "nominal")
            else (f"tracking_{plant}_{scen}_{case}")
        )
        written += P.save(fig, out_dir / safe(stem))
    return written


__all__ = [
    "is_tracking",
    "has_sensors",
    "regulation_runs",
    "tracking_rows",
    "tracking_claims",
    "tracking_figures",
    "TRACKING_COLUMNS",
]
