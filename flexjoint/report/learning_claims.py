"""Claims of the harmonic-drive study (issue "learning where it matters"): where the rated
linear prior fails and how much of that a learned residual recovers, measured against the
oracle (the prediction model with the true law), each with its named threshold.

* L1: the prior alone leaves a static link error where gravity loads the joints at the set
  point, the oracle does not; none where g(q_d) = 0.
* L2: the rich offline residual GP closes >= 90 % of the prior's gap to the oracle, in final
  error and in settling time.
* L3: online learning from the prior alone closes >= 90 % of the same gap within the run.
* L4: GP vs NN on the harmonic-drive and hardening laws at n = 10, 20, 50, 100.
* L5: final error and settling time against the training-set size (a sweep over 5 seeds).

The gap of a run r: (m_prior - m_r) / (m_prior - m_oracle) for a metric m (final error,
settling time); a run that does not settle counts with its duration (a lower bound of its
settling time, stated in the text). A case where the prior is within MEANINGFUL of the oracle
has no gap to close and is left out of L2 and L3.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..experiments.results import RunResult
from .claims import MEANINGFUL, Claim, verdict

PLANT = "harmonic_drive"
STATIC_ERROR = 1e-3  # [rad] a final error above the settling band is a static error ...
STATIC_RATIO = 2.0  # ... when it is also more than twice the oracle's
LOADED_TORQUE = 1.0  # [Nm] a joint holds gravity at the set point: |g_i(q_d)| above this
GAP_CLOSED = 0.90  # a learned predictor closes the gap: >= 90 % of what the prior loses
SMALL_DATA = 20  # L4: "little data" means n <= 20 training points
DESIGNS = ("report", "near_limit")


def _runs(runs: list[RunResult], scenario: str, design: str) -> dict[str, RunResult]:
    return {
        str(r.provenance.get("case")): r
        for r in runs
        if r.provenance.get("plant") == PLANT
        and r.provenance.get("scenario") == scenario
        and r.provenance.get("design", "report") == design
    }


def _loaded(r: RunResult) -> bool:
    tau_g = np.asarray(r.extra.get("controller", {}).get("tau_g", [0.0]), dtype=float)
    return bool(np.any(np.abs(tau_g) > LOADED_TORQUE))


def _settle(r: RunResult) -> tuple[float, bool]:
    st = r.metrics.get("settling_time")
    if st is None or math.isnan(st):
        return float(r.trajectory.t[-1]), False
    return float(st), True


def _fmt_settle(r: RunResult) -> str:
    v, ok = _settle(r)
    return f"{v:.3f} s" if ok else f"> {v:g} s"


def prior_static_error(runs: list[RunResult], design: str) -> Claim | None:
    prior, oracle = _runs(runs, "hd_prior", design), _runs(runs, "hd_oracle", design)
    flags, parts = [], []
    for case in sorted(set(prior) & set(oracle)):
        p, o = prior[case].metrics["final_error"], oracle[case].metrics["final_error"]
        static = p > STATIC_ERROR and p > STATIC_RATIO * o
        loaded = _loaded(prior[case])
        flags.append(static == loaded)  # expected where loaded, not expected where not
        parts.append(
            f"{case} ({'loaded' if loaded else 'g(q_d) = 0'}): final error prior "
            f"{p:.2e} vs oracle {o:.2e} rad ({'static error' if static else 'none'})"
        )
    if not parts:
        return None
    return Claim(
        f"L1: the rated linear prior leaves a static link error where gravity loads "
        f"the joints, the oracle does not; none where g(q_d) = 0 [harmonic drive, "
        f"{design} design; static: > {STATIC_ERROR:g} rad and > {STATIC_RATIO:g}x "
        f"the oracle]",
        "issue",
        "; ".join(parts),
        verdict(flags),
    )


def closes_gap(runs: list[RunResult], scenario: str, design: str, label: str) -> Claim | None:
    prior, oracle = _runs(runs, "hd_prior", design), _runs(runs, "hd_oracle", design)
    learned = _runs(runs, scenario, design)
    flags, parts = [], []
    for case in sorted(set(prior) & set(oracle) & set(learned)):
        p, o, r = prior[case], oracle[case], learned[case]
        cells = []
        ok = True
        metrics = (
            ("final error", STATIC_ERROR, lambda x: x.metrics["final_error"]),
            ("settling", 0.0, lambda x: _settle(x)[0]),
        )
        for name, floor, get in metrics:
            mp, mo, mr = get(p), get(o), get(r)
            gap = mp - mo
            if gap <= MEANINGFUL * max(abs(mp), 1e-300) or mp <= floor:
                # nothing to close; the learned run must then not be worse than both
                worse = mr > (1 + MEANINGFUL) * max(mp, mo) and mr > floor
                ok &= not worse
                cells.append(
                    f"{name}: no gap (prior {mp:.3g} vs oracle {mo:.3g})"
                    + (f", but the learned run is worse: {mr:.3g}" if worse else "")
                )
                continue
            closed = (mp - mr) / gap
            ok &= closed >= GAP_CLOSED
            cells.append(f"{name} {closed:.0%} closed")
        flags.append(ok)
        parts.append(
            f"{case}: {', '.join(cells)} (final {r.metrics['final_error']:.2e} vs "
            f"prior {p.metrics['final_error']:.2e}, oracle "
            f"{o.metrics['final_error']:.2e} rad; settling {_fmt_settle(r)} vs "
            f"{_fmt_settle(p)}, {_fmt_settle(o)})"
        )
    if not parts:
        return None
    return Claim(
        f"{label} [harmonic drive, {design} design; closed: >= {GAP_CLOSED:.0%} of "
        f"the prior's gap to the oracle]",
        "issue",
        "; ".join(parts),
        verdict(flags),
    )


def gp_vs_nn_kinks(evals: list[dict]) -> Claim | None:
    flags, parts = [], []
    for ev in evals:
        if ev.get("plant", "cubic") == "cubic" or ev.get("prior"):
            continue  # the full psi of a law with kinks or hardening, no prior
        cells = []
        for c in ev.get("curve", []):
            if c["structure"] != ev["structure"]:
                continue
            if c["n"] <= SMALL_DATA:
                flags.append(c["gp_rmse"] < c["nn_rmse"])
            cells.append(f"n = {c['n']}: GP {c['gp_rmse']:.3g} vs NN {c['nn_rmse']:.3g} Nm")
        if cells:
            parts.append(f"{ev['plant']} ({ev['name']}): " + ", ".join(cells))
    if not parts:
        return None
    return Claim(
        f"L4: the GP beats the NN on little data (n <= {SMALL_DATA}) also for laws "
        f"with kinks (harmonic drive) and strong hardening",
        "issue",
        "; ".join(parts),
        verdict(flags),
    )


def data_size(sweeps: dict[str, list[dict[str, Any]]]) -> Claim | None:
    rows = sweeps.get("hd_data_size")
    if not rows:
        return None
    key = "scenario.predictor.n_points"
    sizes = sorted({r[key] for r in rows})
    stats = {}
    for n in sizes:
        sel = [r for r in rows if r[key] == n]
        fe = np.array([r["final_error"] for r in sel], float)
        st = np.array([r["settling_time"] for r in sel], float)
        settled = st[~np.isnan(st)]
        mean_st = float(settled.mean()) if settled.size else math.nan
        stats[n] = (float(np.mean(fe)), fe.min(), fe.max(), mean_st, np.mean(np.isnan(st)))
    lo, hi = sizes[0], sizes[-1]
    worse = stats[lo][0] > (1 + MEANINGFUL) * stats[hi][0] or stats[lo][4] > stats[hi][4]
    parts = [
        f"n = {n:g}: final error {s[0]:.2e} rad ({s[1]:.1e} .. {s[2]:.1e}), "
        + (
            f"settling {s[3]:.3f} s mean of the settled, {s[4]:.0%} unsettled"
            if s[4] < 1
            else "none settles"
        )
        for n, s in stats.items()
    ]
    seeds = len(rows) // max(len(sizes), 1)
    return Claim(
        "L5: a small dataset degrades the residual GP's closed loop (final error, "
        f"settling) [harmonic drive, near-limit design, case 3, {len(rows)} runs, "
        f"{seeds} seeds per size; worse: > {MEANINGFUL:.0%} or more unsettled at the smallest n]",
        "issue",
        "; ".join(parts),
        "holds" if worse else "does not hold",
    )


def learning_claims(
    runs: list[RunResult], evals: list[dict], sweeps: dict[str, list[dict[str, Any]]]
) -> list[Claim]:
    out: list[Claim | None] = []
    designs = sorted(
        {
            str(r.provenance.get("design", "report"))
            for r in runs
            if r.provenance.get("plant") == PLANT
        }
    )
    for d in designs:
        out.append(prior_static_error(runs, d))
        out.append(
            closes_gap(
                runs,
                "hd_offline_gp_rich",
                d,
                "L2: the rich offline residual GP closes the prior's gap",
            )
        )
        out.append(
            closes_gap(
                runs,
                "hd_online_gp_prior",
                d,
                "L3: online learning from the prior alone closes the gap within the run",
            )
        )
    out.append(gp_vs_nn_kinks(evals))
    out.append(data_size(sweeps))
    out.append(sparse_close_to_full(runs))
    return [c for c in out if c is not None]


SPARSE_SCENARIO = "hd_gp_rich_sor30"  # the study's subset-of-regressors runs (30 of 100)
SPARSE_SETTLING = 0.05  # "close": settling within 5 % of the full GP's, and settled too


def sparse_close_to_full(runs: list[RunResult]) -> Claim | None:
    """S1: the 30-point subset-of-regressors GP closes the loop like the full 100-point GP
    (the near-limit design, harmonic-drive arm), at a third of the GP's size."""
    sp = _runs(runs, SPARSE_SCENARIO, "near_limit")
    full = _runs(runs, "hd_offline_gp_rich", "near_limit")
    flags, parts = [], []
    for case in sorted(set(sp) & set(full)):
        (a, ok_a), (b, ok_b) = _settle(sp[case]), _settle(full[case])
        flags.append(ok_a and ok_b and abs(a - b) <= SPARSE_SETTLING * b)
        pa = float(sp[case].metrics.get("solve_time_p50", float("nan"))) * 1e3
        pb = float(full[case].metrics.get("solve_time_p50", float("nan"))) * 1e3
        parts.append(
            f"{case}: settling {_fmt_settle(sp[case])} vs {_fmt_settle(full[case])}, final "
            f"{float(sp[case].metrics['final_error']):.2e} vs "
            f"{float(full[case].metrics['final_error']):.2e} rad, solve p50 {pa:.3f} vs "
            f"{pb:.3f} ms (study runs, two in parallel)"
        )
    if not parts:
        return None
    return Claim(
        "S1: a subset-of-regressors GP on 30 inducing points closes the loop like the full "
        f"100-point GP [harmonic drive, near-limit design; like: settling within "
        f"{SPARSE_SETTLING:.0%}]",
        "issue",
        "; ".join(parts),
        verdict(flags),
    )


__all__ = [
    "learning_claims",
    "prior_static_error",
    "closes_gap",
    "gp_vs_nn_kinks",
    "data_size",
    "sparse_close_to_full",
]
