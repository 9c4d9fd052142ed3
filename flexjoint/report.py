"""``flexjoint report``: figures and tables from result files only (never re-runs anything).

Reads every run file under RESULTS_DIR (``*.h5`` of kind ``run``), model files under
``models/`` (GP vs NN evaluation) and limit files under ``limits/``, and writes into REPORT_DIR:

* ``errors_<run>.{png,pdf}``: link position errors (report figs. 7, 9-12a), one per run file
* ``torques_<run>.{png,pdf}``: MPC and applied torques (fig. 8)
* ``overlay_<case>.{png,pdf}``: ||q - q_d|| of every scenario and design on one log axis
* ``gp_vs_nn.{png,pdf}``: prediction error along the exciting test trajectory (figs. 5-6)
* ``online_error.{png,pdf}``: test prediction error after each online retrain (fig. 12b)
* ``summary.md`` / ``summary.csv``: one row per run (scenario x case x design)
* ``claims.md`` / ``claims.csv``: each claim of the report, the measured numbers and a verdict
  computed from them.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .results import ResultFileError, RunResult, read_run

SUMMARY_COLUMNS = [
    ("scenario", "scenario"), ("case", "case"), ("design", "design"),
    ("final_error", "final ‖q − q_d‖ [rad]"),
    ("settling_time", "settling 1e-3 [s]"), ("settling_time_2pct", "settling 2 % [s]"),
    ("max_abs_tau", "max abs τ [Nm]"), ("psi_rmse", "psi RMSE [Nm]"),
    ("solve_p50_ms", "solve p50 [ms]"), ("solve_p99_ms", "solve p99 [ms]"),
    ("real_time_factor", "real-time factor"), ("n_solver_fail", "solver failures"),
    ("settle_over_limit", "settling / min settling"), ("duration", "T [s]"),
    ("file", "file"),
]


def _run_files(results_dir: Path) -> list[Path]:
    files = sorted(p for p in results_dir.glob("*.h5") if not p.name.startswith("."))
    return files


def load_runs(results_dir: Path, echo: Callable[[str], None] = print) -> list[RunResult]:
    runs = []
    for p in _run_files(results_dir):
        try:
            r = read_run(p)
        except ResultFileError as e:
            echo(f"skip    {e}")
            continue
        r.extra["_file"] = str(p)
        runs.append(r)
    return runs


def load_limits(results_dir: Path) -> dict[str, dict]:
    """case name -> limits summary (from limits/*.h5), if any."""
    out: dict[str, dict] = {}
    d = results_dir / "limits"
    if not d.is_dir():
        return out
    try:
        from .limits import read_limits
    except ImportError:
        return out
    for p in sorted(d.glob("*.h5")):
        try:
            lim = read_limits(p)
        except Exception:  # a foreign file must not stop the report
            continue
        out[p.stem] = lim.get("summary", {})
    return out


def _min_settling(limits: dict, case: str, tol: float) -> float | None:
    """Minimum settling time [s] of ``case`` at ``tol`` from the limits summaries, if any."""
    from .limits_cli import _min_settling_at

    s = limits.get(case)
    if not s:
        return None
    v = _min_settling_at(s, tol)
    return None if math.isnan(v) else v


def summary_rows(runs: list[RunResult], limits: dict | None = None) -> list[dict[str, Any]]:
    rows = []
    for r in runs:
        m = r.metrics
        row = {
            "scenario": r.provenance.get("scenario", ""),
            "case": r.provenance.get("case", ""),
            "design": r.provenance.get("design", "report"),
            "final_error": m.get("final_error"),
            "settling_time": m.get("settling_time"),
            "settling_time_2pct": m.get("settling_time_2pct"),
            "max_abs_tau": m.get("max_abs_tau"),
            "psi_rmse": m.get("psi_rmse"),
            "solve_p50_ms": m.get("solve_time_p50", float("nan")) * 1e3,
            "solve_p99_ms": m.get("solve_time_p99", float("nan")) * 1e3,
            "real_time_factor": m.get("real_time_factor"),
            "n_solver_fail": m.get("n_solver_fail"),
            "settle_over_limit": None,
            "duration": float(r.trajectory.t[-1]),
            "file": Path(r.extra.get("_file", r.name)).name,
        }
        if limits:
            ms = _min_settling(limits, row["case"], float(m.get("settle_tol", 1e-3)))
            st = m.get("settling_time")
            if ms and st is not None and not math.isnan(st):
                row["settle_over_limit"] = st / ms
        rows.append(row)
    order = {"nominal": 0, "wrong_stiffness": 1, "offline_gp_small": 2, "offline_gp_rich": 3,
             "online_gp": 4}
    rows.sort(key=lambda r: (r["design"] != "report", r["design"], r["case"],
                             order.get(r["scenario"], 9), r["scenario"]))
    return rows


def design_rows(runs: list[RunResult], limits: dict | None = None) -> list[dict[str, Any]]:
    """One row per scenario x case: the report's design beside every other design (the
    longest run of each), with the minimum settling time where limits were computed."""
    table: dict[tuple, dict[str, Any]] = {}
    designs = sorted({r.provenance.get("design", "report") for r in runs} - {"report"})
    for r in runs:
        key = (r.provenance.get("scenario"), r.provenance.get("case"))
        d = r.provenance.get("design", "report")
        row = table.setdefault(key, {"scenario": key[0], "case": key[1]})
        T = float(r.trajectory.t[-1])
        if T >= row.get(f"{d}_T", -1.0):
            row["settle_tol"] = float(r.metrics.get("settle_tol", 1e-3))
            row[f"{d}_T"] = T
            row[f"{d}_settling"] = r.metrics.get("settling_time")
            row[f"{d}_p50_ms"] = r.metrics.get("solve_time_p50", float("nan")) * 1e3
    for (sc, case), row in table.items():
        ms = _min_settling(limits or {}, case, row.get("settle_tol", 1e-3))
        row["min_settling"] = ms
        if limits and case in limits:
            row["T_star"] = limits[case].get("T_star")
        for d in ["report", *designs]:
            st = row.get(f"{d}_settling")
            row[f"{d}_ratio"] = st / ms if (ms and st is not None and not math.isnan(st)) \
                else None
    order = {"nominal": 0, "wrong_stiffness": 1, "offline_gp_small": 2, "offline_gp_rich": 3,
             "online_gp": 4}
    rows = sorted(table.values(), key=lambda r: (r["case"], order.get(r["scenario"], 9)))
    return rows, designs


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if math.isnan(v):
            return "not settled"
        return f"{v:.4g}"
    return str(v)


def write_table(rows: list[dict], columns: list[tuple[str, str]], stem: Path) -> None:
    keys = [k for k, _ in columns]
    with open(f"{stem}.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        for r in rows:
            w.writerow(["" if r.get(k) is None else r.get(k) for k in keys])
    lines = ["| " + " | ".join(h for _, h in columns) + " |",
             "|" + "---|" * len(columns)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(k)).replace("|", "\\|") for k in keys)
                     + " |")
    Path(f"{stem}.md").write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------------
# claims
# ---------------------------------------------------------------------------------------------

# thresholds of the verdicts (named, with their reason)
CONVERGED_TOL = 1e-2     # rad: "converges" within the run = final ||q - q_d|| below 0.01 rad
GROWTH_MIN = 1.0         # late / early error-peak ratio above 1: oscillations grow
CLOSE_TO_NOMINAL = 0.25  # rms error within 25 % of nominal counts as "close"
MEANINGFUL = 0.10        # a difference of less than 10 % between two runs is "no difference"
WORSE_THAN_NOMINAL = 2.0  # "oscillations grow": also a final error above 2x nominal


@dataclass
class Claim:
    claim: str
    section: str
    measured: str
    verdict: str


def _verdict(flags: list[bool]) -> str:
    if not flags:
        return "not measured"
    if all(flags):
        return "holds"
    if any(flags):
        return "partly"
    return "does not hold"


REPORT_T = 1.0  # s, the report's "time to perform task" (Table 2)


def _by(runs, scenario, design="report", duration=REPORT_T):
    """case -> run of this scenario and design, preferring the report's duration."""
    out: dict[str, RunResult] = {}
    for r in runs:
        if r.provenance.get("scenario") != scenario or \
                r.provenance.get("design", "report") != design:
            continue
        case = r.provenance.get("case")
        T = float(r.trajectory.t[-1])
        best = out.get(case)
        if best is None or abs(T - duration) < abs(float(best.trajectory.t[-1]) - duration):
            out[case] = r
    return out


def _peak_growth(res: RunResult) -> float:
    """Peak ||q - q_d|| in the last quarter over the peak in the second quarter."""
    e = res.trajectory.error_norm
    n = e.size
    early = e[n // 4: n // 2].max()
    late = e[3 * n // 4:].max()
    return float(late / early) if early > 0 else float("inf")


def claims(runs: list[RunResult], model_evals: list[dict]) -> list[Claim]:
    out = []
    nom = _by(runs, "nominal")
    flags, parts = [], []
    for case, r in sorted(nom.items()):
        fe = r.metrics["final_error"]
        flags.append(fe <= CONVERGED_TOL)
        st = r.metrics["settling_time"]
        st_s = "not settled" if st is None or math.isnan(st) else f"{st:.3f} s"
        parts.append(f"{case}: final {fe:.2e} rad, settling (1e-3 rad) {st_s}, "
                     f"T = {r.trajectory.t[-1]:g} s")
    out.append(Claim("Nominal MPC converges to the set point", "6.1", "; ".join(parts),
                     _verdict(flags)))

    wrong = _by(runs, "wrong_stiffness")
    flags, parts = [], []
    for case, r in sorted(wrong.items()):
        g = _peak_growth(r)
        ratio = (r.metrics["final_error"] / nom[case].metrics["final_error"]
                 if case in nom and nom[case].metrics["final_error"] > 0 else float("nan"))
        flags.append(g > GROWTH_MIN and ratio > WORSE_THAN_NOMINAL)
        parts.append(f"{case}: late/early error peak {g:.2f} (grows if > {GROWTH_MIN:g}), "
                     f"final error {ratio:.2f}x nominal (needs > {WORSE_THAN_NOMINAL:g}x)")
    out.append(Claim("+20 % stiffness in the predictor gives growing oscillations", "6.2",
                     "; ".join(parts), _verdict(flags)))

    flags, parts = [], []
    for ev in model_evals:
        sizes = np.asarray(ev.get("sizes", []))
        gp, nn = np.asarray(ev.get("gp_rmse", [])), np.asarray(ev.get("nn_rmse", []))
        if sizes.size and gp.size == sizes.size and nn.size == sizes.size:
            i = int(np.argmin(sizes))
            flags.append(bool(gp[i] < nn[i]))
            parts.append(f"{ev.get('name', 'model')}: n = {int(sizes[i])}: GP {gp[i]:.3g} Nm "
                         f"vs NN {nn[i]:.3g} Nm; largest n = {int(sizes.max())}: GP "
                         f"{gp[int(np.argmax(sizes))]:.3g} vs NN {nn[int(np.argmax(sizes))]:.3g}")
    out.append(Claim("The GP beats the NN when trained on little data", "4.3",
                     "; ".join(parts), _verdict(flags)))

    small, rich = _by(runs, "offline_gp_small"), _by(runs, "offline_gp_rich")
    ratios = {}
    for case in sorted(set(small) & set(rich)):
        a, b = small[case].metrics["rms_error"], rich[case].metrics["rms_error"]
        ratios[case] = a / b if b > 0 else float("inf")
    if ratios:
        worse = {c: v > 1.0 + MEANINGFUL for c, v in ratios.items()}
        most2 = ratios.get("case2", 0) >= max(ratios.values())
        verdict = "holds" if all(worse.values()) and most2 else (
            "partly" if any(worse.values()) else "does not hold")
        meas = "; ".join(f"{c}: rms error small/rich = {v:.2f}" for c, v in ratios.items())
    else:
        verdict, meas = "not measured", ""
    out.append(Claim("A small dataset degrades the offline GP, most in case 2", "6.3", meas,
                     verdict))

    flags, parts = [], []
    for case, r in sorted(rich.items()):
        if case in nom:
            a, b = r.metrics["rms_error"], nom[case].metrics["rms_error"]
            rel = (a - b) / b
            flags.append(abs(rel) <= CLOSE_TO_NOMINAL)
            parts.append(f"{case}: rms error {a:.3g} vs nominal {b:.3g} rad ({rel:+.0%}); "
                         f"final {r.metrics['final_error']:.2e} vs "
                         f"{nom[case].metrics['final_error']:.2e} rad")
    out.append(Claim("The GP on the rich dataset (100 points) comes close to nominal", "6.3",
                     "; ".join(parts), _verdict(flags)))

    online = _by(runs, "online_gp")
    flags, parts = [], []
    for case, r in sorted(online.items()):
        err = np.asarray(r.learning.get("test_rmse", []), dtype=float)
        if err.size >= 2:
            e = err if err.ndim == 1 else np.linalg.norm(err, axis=1)
            flags.append(bool(e[-1] < e[0]))
            mono = int(np.sum(np.diff(e) > 0))
            parts.append(f"{case}: test RMSE {e[0]:.3g} -> {e[-1]:.3g} Nm over {e.size - 1} "
                         f"retrains ({mono} increases)")
    out.append(Claim("Online retraining reduces the GP prediction error", "6.4",
                     "; ".join(parts), _verdict(flags)))

    flags, parts = [], []
    for case, r in sorted(online.items()):
        if case in small:
            a, b = r.metrics["final_error"], small[case].metrics["final_error"]
            flags.append(a < (1.0 - MEANINGFUL) * b)
            parts.append(f"{case}: final error online {a:.2e} vs offline small {b:.2e} rad")
    out.append(Claim("Online learning makes the links converge more precisely than the "
                     "offline GP on the initial data", "6.4", "; ".join(parts),
                     _verdict(flags)))
    for design in sorted({r.provenance.get("design", "report") for r in runs} - {"report"}):
        out += claims_by_settling(runs, design)
    return out


def _settle(r: RunResult) -> float:
    st = r.metrics.get("settling_time")
    return float("inf") if st is None or math.isnan(st) else float(st)


def claims_by_settling(runs: list[RunResult], design: str) -> list[Claim]:
    """The closed-loop claims again for another design, judged on settling time to 1e-3 rad
    (its runs settle, so settling is the telling number there)."""
    tag = f" [{design} design, settling to 1e-3 rad]"
    nom, wrong = _by(runs, "nominal", design), _by(runs, "wrong_stiffness", design)
    small, rich = _by(runs, "offline_gp_small", design), _by(runs, "offline_gp_rich", design)
    online = _by(runs, "online_gp", design)
    out = []

    def compare(a_runs, b_runs, worse: bool, text: str, section: str, claim: str):
        flags, parts = [], []
        for case in sorted(set(a_runs) & set(b_runs)):
            a, b = _settle(a_runs[case]), _settle(b_runs[case])
            ratio = a / b if b > 0 else float("inf")
            flags.append(ratio > 1 + MEANINGFUL if worse else ratio < 1 - MEANINGFUL)
            parts.append(f"{case}: {text} {a:.3f} vs {b:.3f} s ({ratio:.3f}x)")
        if parts:
            out.append(Claim(claim + tag, section, "; ".join(parts), _verdict(flags)))

    compare(wrong, nom, True, "wrong stiffness vs nominal", "6.2",
            "+20 % stiffness in the predictor degrades the closed loop")
    compare(small, rich, True, "small vs rich GP", "6.3",
            "A small dataset degrades the offline GP")
    flags, parts = [], []
    for case in sorted(set(rich) & set(nom)):
        a, b = _settle(rich[case]), _settle(nom[case])
        flags.append(a == b or abs(a - b) <= CLOSE_TO_NOMINAL * b)  # inf == inf: both unsettled
        parts.append(f"{case}: rich GP {a:.3f} vs nominal {b:.3f} s")
    if parts:
        out.append(Claim("The GP on the rich dataset comes close to nominal" + tag, "6.3",
                     "; ".join(parts), _verdict(flags)))
    compare(online, small, False, "online vs offline small GP", "6.4",
            "Online learning improves on the offline GP on the initial data")
    return out


# ---------------------------------------------------------------------------------------------
# model evaluations (GP vs NN)
# ---------------------------------------------------------------------------------------------


def read_evaluation(path: Path) -> dict:
    """GP-vs-NN evaluation stored in a model file (flexjoint train): the learning curve of the
    primary structure and the per-sample test errors along the exciting test trajectory."""
    from .learning.models import read_model

    models, info = read_model(path)
    ev = info.get("evaluation", {})
    prim = info.get("primary_structure", "full")
    struct = np.array([s.decode() if isinstance(s, bytes) else str(s)
                       for s in np.atleast_1d(ev.get("curve_structure", []))])
    out: dict[str, Any] = {"structure": prim, "curve": []}
    sizes = np.atleast_1d(ev.get("curve_size", []))
    for i, n in enumerate(sizes):
        out["curve"].append({"n": int(n), "structure": str(struct[i]) if struct.size else prim,
                             "gp_rmse": float(np.atleast_1d(ev["curve_gp_rmse_norm"])[i]),
                             "nn_rmse": float(np.atleast_1d(ev["curve_nn_rmse_norm"])[i])})
    sel = [c for c in out["curve"] if c["structure"] == prim]
    out["sizes"] = np.array([c["n"] for c in sel])
    out["gp_rmse"] = np.array([c["gp_rmse"] for c in sel])
    out["nn_rmse"] = np.array([c["nn_rmse"] for c in sel])
    for k in ("gp", "nn"):
        key = f"err_{k}_{prim}"
        if key in ev:
            out[f"{k}_err"] = np.asarray(ev[key])
            out[f"{k}_err_rmse"] = np.asarray(ev[f"rmse_{k}_{prim}"])
    t = np.asarray(ev.get("test_t", []), dtype=float)
    if "gp_err" in out:
        m = out["gp_err"].shape[0]
        out["t"] = t if t.size == m else np.arange(m, dtype=float)
    gp = models.get(f"gp_{prim}")
    out["n_train"] = int(getattr(gp, "n_points", 0) or 0) if gp is not None else 0
    return out


def load_model_evals(results_dir: Path) -> list[dict]:
    d = results_dir / "models"
    if not d.is_dir():
        return []
    out = []
    for p in sorted(d.glob("*.h5")):
        try:
            ev = read_evaluation(p)
        except Exception:  # not a model file, or unreadable: the report goes on
            continue
        ev["name"] = p.stem
        out.append(ev)
    return out


# ---------------------------------------------------------------------------------------------
# the report
# ---------------------------------------------------------------------------------------------


def make_report(results_dir: str | Path, out_dir: str | Path,
                echo: Callable[[str], None] = print) -> dict[str, Any]:
    """Write all figures and tables; returns the rows and claims."""
    from . import plotting as P

    results_dir, out_dir = Path(results_dir), Path(out_dir)
    if not results_dir.is_dir():
        raise ResultFileError(results_dir, "no such results folder")
    runs = load_runs(results_dir, echo=echo)
    if not runs:
        raise ResultFileError(results_dir, "no run files (*.h5 of kind run) found")
    out_dir.mkdir(parents=True, exist_ok=True)
    limits = load_limits(results_dir)
    evals = load_model_evals(results_dir)
    written: list[str] = []

    for r in runs:
        design = r.provenance.get("design", "report")
        fig, ax = P.new_figure()
        P.plot_link_errors(r, ax=ax[0, 0], extra_label="" if design == "report" else design)
        written += P.save(fig, out_dir / f"errors_{r.name}")
        fig, ax = P.new_figure()
        P.plot_torques(r, ax=ax[0, 0])
        written += P.save(fig, out_dir / f"torques_{r.name}")

    for case in sorted({r.provenance.get("case") for r in runs}):
        sel = [(r, "" if r.provenance.get("design", "report") == "report"
                else r.provenance.get("design")) for r in runs
               if r.provenance.get("case") == case]
        fig, ax = P.new_figure(figsize=(6.5, 3.8))
        P.plot_error_overlay(sel, ax=ax[0, 0], tol=1e-3, title=f"{case}: all scenarios")
        written += P.save(fig, out_dir / f"overlay_{case}")

    if evals:
        ev = evals[-1]
        curves = [k for k in ("gp", "nn") if f"{k}_err" in ev]
        if curves:
            fig, ax = P.new_figure(len(curves), 1, figsize=(6, 2.8 * len(curves)))
            for i, k in enumerate(curves):
                P.plot_prediction_error(np.asarray(ev["t"]), np.asarray(ev[f"{k}_err"]),
                                        np.asarray(ev[f"{k}_err_rmse"]),
                                        f"{k.upper()} trained on {int(ev.get('n_train', 0))}"
                                        f" points ({ev['name']})", ax=ax[i, 0],
                                        colour="#7570b3" if k == "gp" else "#d95f02")
            written += P.save(fig, out_dir / "gp_vs_nn")

    online = [r for r in runs if r.learning.get("test_rmse") is not None]
    if online:
        fig, ax = P.new_figure()
        P.plot_online_error(online, ax=ax[0, 0])
        written += P.save(fig, out_dir / "online_error")

    rows = summary_rows(runs, limits)
    write_table(rows, SUMMARY_COLUMNS, out_dir / "summary")
    drows, designs = design_rows(runs, limits)
    cols = [("scenario", "scenario"), ("case", "case"), ("T_star", "T* [s]"),
            ("min_settling", "min settling 1e-3 [s]"), ("report_settling", "report design [s]"),
            ("report_T", "(run T [s])"), ("report_ratio", "ratio"),
            ("report_p50_ms", "p50 [ms]")]
    for d in designs:
        cols += [(f"{d}_settling", f"{d} [s]"), (f"{d}_T", "(run T [s])"),
                 (f"{d}_ratio", "ratio"), (f"{d}_p50_ms", "p50 [ms]")]
    write_table(drows, cols, out_dir / "designs")
    cl = claims(runs, evals)
    cl_rows = [vars(c) for c in cl]
    write_table(cl_rows, [("claim", "claim of the report"), ("section", "sec."),
                          ("measured", "measured"), ("verdict", "verdict")], out_dir / "claims")
    if evals:
        lc_rows = [{"model": ev["name"], **c} for ev in evals for c in ev["curve"]]
        write_table(lc_rows, [("model", "model file"), ("structure", "structure"),
                              ("n", "training points"), ("gp_rmse", "GP RMSE [Nm]"),
                              ("nn_rmse", "NN RMSE [Nm]")], out_dir / "learning_curve")
    echo(f"report: {len(runs)} runs, {len(written)} figure files, tables in {out_dir}")
    for c in cl:
        echo(f"  [{c.verdict}] {c.claim}: {c.measured or '-'}")
    return {"rows": rows, "claims": cl, "figures": written}
