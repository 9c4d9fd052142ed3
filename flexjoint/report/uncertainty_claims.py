"""Claims of the uncertainty-aware GP-MPC study (issue "the GP's variance in the loop"): the
harmonic-drive arm, the near-limit design and a link limit on joint 1 placed between the
oracle's overshoot and the mean-only GP's, each claim with its named threshold.

* U1: zero-order tightening gives 0 limit violations on the true plant where the mean-only
  GP violates (per case; for the propagation of the issue, a new GP error per interval at
  95 %, and for the persistent one at 99.99 %).
* U2: its settling-time cost against the mean-only GP (expected <= 10 %).
* U3: as online learning adds data, the back-offs shrink (along the run's first plan, with
  the GP of each retrain).
* U4: online point selection by largest posterior variance against ``spread``: the
  prediction error on the run's own trajectory after the last retrain.

Runs are recognised by what their stored config says (link limits, uncertainty mode and
correlation, online selection), not by their names.
"""

from __future__ import annotations

import math
from typing import Any

import yaml

from ..experiments.results import RunResult
from .claims import Claim, verdict

SETTLING_COST = 0.10  # U2: a settling time at most 10 % above the mean-only GP's
SHRINK = 0.5  # U3: the back-offs shrink when the last is below half the first


def _kind(r: RunResult) -> tuple[str, str] | None:
    """(case, variant) of a run of the study, or None. Variants: prior, oracle, mean,
    zo_<correlation>, online_<selection>."""
    try:
        cfg = yaml.safe_load(str(r.provenance.get("config", ""))) or {}
    except yaml.YAMLError:
        return None
    mpc = cfg.get("mpc") or {}
    if not mpc.get("link_limits"):
        return None
    scen = cfg.get("scenario") or {}
    pred = scen.get("predictor") or {}
    unc = mpc.get("uncertainty") or {}
    zo = unc.get("mode") == "zero_order"
    if (scen.get("online") or {}).get("enabled"):
        variant = f"online_{scen['online'].get('selection', 'spread')}"
    elif pred.get("law") == "gp":
        variant = f"zo_{unc.get('correlation', 'independent')}" if zo else "mean"
    elif pred:
        variant = "prior"
    else:
        variant = "oracle"
    return str(r.provenance.get("case")), variant


def _table(runs: list[RunResult]) -> dict[str, dict[str, RunResult]]:
    out: dict[str, dict[str, RunResult]] = {}
    for r in runs:
        k = _kind(r)
        if k is not None:
            out.setdefault(k[0], {})[k[1]] = r
    return out


def _viol(r: RunResult) -> str:
    m = r.metrics
    return (
        f"{int(m.get('link_limit_violation_steps', 0))} steps, up to "
        f"{1e3 * float(m.get('max_link_limit_violation', 0.0)):.2f} mrad"
    )


def zero_violations(tab: dict[str, dict[str, RunResult]]) -> list[Claim]:
    out = []
    for corr, prob in (("independent", "95 %"), ("persistent", "99.99 %")):
        flags, parts = [], []
        for case, v in sorted(tab.items()):
            zo, mean = v.get(f"zo_{corr}"), v.get("mean")
            if zo is None or mean is None:
                continue
            if int(mean.metrics.get("link_limit_violation_steps", 0)) == 0:
                parts.append(f"{case}: the mean-only GP keeps the limit too (nothing to show)")
                continue
            ok = int(zo.metrics.get("link_limit_violation_steps", 0)) == 0
            flags.append(ok)
            oracle = v.get("oracle")
            parts.append(
                f"{case}: zero-order {_viol(zo)}, mean-only {_viol(mean)}"
                + ("" if oracle is None else f", oracle {_viol(oracle)}")
            )
        if parts:
            out.append(
                Claim(
                    f"U1: zero-order tightening ({corr} GP errors, {prob}) gives 0 violations "
                    "of the link limit on the true plant where the mean-only GP violates it "
                    "[harmonic drive, near-limit design, 20-point residual GP]",
                    "issue",
                    "; ".join(parts),
                    verdict(flags),
                )
            )
    return out


def _settling(r: RunResult) -> float:
    st = r.metrics.get("settling_time")
    return float("nan") if st is None else float(st)


def settling_cost(tab: dict[str, dict[str, RunResult]]) -> list[Claim]:
    out = []
    for corr in ("independent", "persistent"):
        flags, parts = [], []
        for case, v in sorted(tab.items()):
            zo, mean = v.get(f"zo_{corr}"), v.get("mean")
            if zo is None or mean is None:
                continue
            a, b = _settling(zo), _settling(mean)
            if math.isnan(a) or math.isnan(b):
                parts.append(f"{case}: settling {a:.3f} vs {b:.3f} s (one does not settle)")
                flags.append(False)
                continue
            cost = a / b - 1.0
            flags.append(cost <= SETTLING_COST)
            parts.append(f"{case}: {a:.3f} vs {b:.3f} s ({100 * cost:+.1f} %)")
        if parts:
            out.append(
                Claim(
                    f"U2: the settling-time cost of zero-order tightening ({corr}) against the "
                    f"mean-only GP is at most {SETTLING_COST:.0%}",
                    "issue",
                    "; ".join(parts),
                    verdict(flags),
                )
            )
    return out


def backoffs_shrink(tab: dict[str, dict[str, RunResult]]) -> Claim | None:
    flags, parts = [], []
    for case, v in sorted(tab.items()):
        r = v.get("online_spread")
        b = None if r is None else r.learning.get("backoff_first_plan")
        if b is None or len(b) < 2:
            continue
        first, last = float(b[0].max()), float(b[-1].max())
        flags.append(last < SHRINK * first)
        parts.append(
            f"{case}: {1e3 * first:.2f} -> {1e3 * last:.2f} mrad over {len(b) - 1} retrains"
        )
    if not parts:
        return None
    return Claim(
        "U3: as online learning adds data, the back-offs shrink [the largest back-off along "
        f"the run's first plan with each retrain's GP; shrink: the last < {SHRINK:g}x the first]",
        "issue",
        "; ".join(parts),
        verdict(flags),
    )


def selection(tab: dict[str, dict[str, RunResult]]) -> Claim | None:
    flags, parts = [], []
    for case, v in sorted(tab.items()):
        a, b = v.get("online_variance"), v.get("online_spread")
        if a is None or b is None:
            continue
        ea = a.learning.get("trajectory_rmse_norm")
        eb = b.learning.get("trajectory_rmse_norm")
        if ea is None or eb is None:
            continue
        flags.append(float(ea[-1]) < float(eb[-1]))
        parts.append(
            f"{case}: {float(ea[-1]):.3g} vs {float(eb[-1]):.3g} Nm after {len(ea) - 1} retrains"
            f" (initial {float(ea[0]):.3g})"
        )
    if not parts:
        return None
    return Claim(
        "U4: online selection by largest posterior variance predicts the run's own trajectory "
        "better than spread selection [on-trajectory RMSE of psi after the last retrain]",
        "issue",
        "; ".join(parts),
        verdict(flags),
    )


def uncertainty_claims(runs: list[RunResult]) -> list[Claim]:
    tab = _table(runs)
    if not tab:
        return []
    out: list[Claim | None] = [
        *zero_violations(tab),
        *settling_cost(tab),
        backoffs_shrink(tab),
        selection(tab),
    ]
    return [c for c in out if c is not None]


def backoff_rows(runs: list[RunResult]) -> list[dict[str, Any]]:
    """One row per online run of the study and retrain: the largest back-off per joint."""
    rows = []
    for r in runs:
        k = _kind(r)
        b = r.learning.get("backoff_first_plan") if k else None
        if k is None or b is None:
            continue
        for i, bi in enumerate(b):
            rows.append(
                {
                    "run": r.name,
                    "case": k[0],
                    "variant": k[1],
                    "retrain": i,
                    **{f"backoff_{j + 1}": float(x) for j, x in enumerate(bi)},
                }
            )
    return rows


__all__ = ["uncertainty_claims", "backoff_rows", "SETTLING_COST", "SHRINK"]
