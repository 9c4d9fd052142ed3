"""The report's claims, each checked by one small function against named thresholds.

A claim function takes the runs (and the model evaluations) and returns a :class:`Claim`:
the claim, its section of the report, the measured numbers and a verdict computed from them
("holds", "partly", "does not hold", "not measured"). :data:`REPORT_CLAIMS` lists them in the
report's order; :func:`claims_by_settling` repeats the closed-loop claims for another NMPC
design, judged on settling time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..experiments.results import RunResult
from .catalog import REPORT_DESIGN

# thresholds of the verdicts (named, with their reason)
CONVERGED_TOL = 1e-2  # rad: "converges" within the run = final ||q - q_d|| below 0.01 rad
GROWTH_MIN = 1.0  # late / early error-peak ratio above 1: oscillations grow
CLOSE_TO_NOMINAL = 0.25  # rms error within 25 % of nominal counts as "close"
MEANINGFUL = 0.10  # a difference of less than 10 % between two runs is "no difference"
WORSE_THAN_NOMINAL = 2.0  # "oscillations grow": also a final error above 2x nominal
REPORT_T = 1.0  # s, the report's "time to perform task" (Table 2)


@dataclass
class Claim:
    claim: str
    section: str
    measured: str
    verdict: str


def verdict(flags: list[bool]) -> str:
    if not flags:
        return "not measured"
    if all(flags):
        return "holds"
    if any(flags):
        return "partly"
    return "does not hold"


def by_case(
    runs: list[RunResult], scenario: str, design: str = REPORT_DESIGN, duration: float = REPORT_T
) -> dict[str, RunResult]:
    """case -> run of this scenario and design, preferring the report's duration."""
    out: dict[str, RunResult] = {}
    for r in runs:
        if (
            r.provenance.get("scenario") != scenario
            or r.provenance.get("design", REPORT_DESIGN) != design
        ):
            continue
        case = str(r.provenance.get("case"))
        T = float(r.trajectory.t[-1])
        best = out.get(case)
        if best is None or abs(T - duration) < abs(float(best.trajectory.t[-1]) - duration):
            out[case] = r
    return out


def peak_growth(res: RunResult) -> float:
    """Peak ||q - q_d|| in the last quarter over the peak in the second quarter."""
    e = res.trajectory.error_norm
    n = e.size
    early = e[n // 4 : n // 2].max()
    late = e[3 * n // 4 :].max()
    return float(late / early) if early > 0 else float("inf")


def _settling_text(st: float | None) -> str:
    return "not settled" if st is None or math.isnan(st) else f"{st:.3f} s"


def nominal_converges(runs: list[RunResult], evals: list[dict]) -> Claim:
    flags, parts = [], []
    for case, r in sorted(by_case(runs, "nominal").items()):
        fe = r.metrics["final_error"]
        flags.append(fe <= CONVERGED_TOL)
        parts.append(
            f"{case}: final {fe:.2e} rad, settling (1e-3 rad) "
            f"{_settling_text(r.metrics['settling_time'])}, "
            f"T = {r.trajectory.t[-1]:g} s"
        )
    return Claim("Nominal MPC converges to the set point", "6.1", "; ".join(parts), verdict(flags))


def wrong_stiffness_oscillates(runs: list[RunResult], evals: list[dict]) -> Claim:
    nom = by_case(runs, "nominal")
    flags, parts = [], []
    for case, r in sorted(by_case(runs, "wrong_stiffness").items()):
        g = peak_growth(r)
        ratio = (
            r.metrics["final_error"] / nom[case].metrics["final_error"]
            if case in nom and nom[case].metrics["final_error"] > 0
            else float("nan")
        )
        flags.append(g > GROWTH_MIN and ratio > WORSE_THAN_NOMINAL)
        parts.append(
            f"{case}: late/early error peak {g:.2f} (grows if > {GROWTH_MIN:g}), "
            f"final error {ratio:.2f}x nominal (needs > {WORSE_THAN_NOMINAL:g}x)"
        )
    return Claim(
        "+20 % stiffness in the predictor gives growing oscillations",
        "6.2",
        "; ".join(parts),
        verdict(flags),
    )


def gp_beats_nn(runs: list[RunResult], evals: list[dict]) -> Claim:
    flags, parts = [], []
    for ev in evals:
        if ev.get("plant", "cubic") != "cubic":
            continue  # the report's claim is about its own arm (other laws: claim L4)
        sizes = np.asarray(ev.get("sizes", []))
        gp, nn = np.asarray(ev.get("gp_rmse", [])), np.asarray(ev.get("nn_rmse", []))
        if sizes.size and gp.size == sizes.size and nn.size == sizes.size:
            i, j = int(np.argmin(sizes)), int(np.argmax(sizes))
            flags.append(bool(gp[i] < nn[i]))
            parts.append(
                f"{ev.get('name', 'model')}: n = {int(sizes[i])}: GP {gp[i]:.3g} Nm "
                f"vs NN {nn[i]:.3g} Nm; largest n = {int(sizes.max())}: GP "
                f"{gp[j]:.3g} vs NN {nn[j]:.3g}"
            )
    return Claim(
        "The GP beats the NN when trained on little data", "4.3", "; ".join(parts), verdict(flags)
    )


def small_data_degrades(runs: list[RunResult], evals: list[dict]) -> Claim:
    small, rich = by_case(runs, "offline_gp_small"), by_case(runs, "offline_gp_rich")
    ratios = {}
    for case in sorted(set(small) & set(rich)):
        a, b = small[case].metrics["rms_error"], rich[case].metrics["rms_error"]
        ratios[case] = a / b if b > 0 else float("inf")
    if ratios:
        worse = {c: v > 1.0 + MEANINGFUL for c, v in ratios.items()}
        most2 = ratios.get("case2", 0) >= max(ratios.values())
        result = (
            "holds"
            if all(worse.values()) and most2
            else ("partly" if any(worse.values()) else "does not hold")
        )
        meas = "; ".join(f"{c}: rms error small/rich = {v:.2f}" for c, v in ratios.items())
    else:
        result, meas = "not measured", ""
    return Claim("A small dataset degrades the offline GP, most in case 2", "6.3", meas, result)


def rich_gp_close_to_nominal(runs: list[RunResult], evals: list[dict]) -> Claim:
    nom = by_case(runs, "nominal")
    flags, parts = [], []
    for case, r in sorted(by_case(runs, "offline_gp_rich").items()):
        if case in nom:
            a, b = r.metrics["rms_error"], nom[case].metrics["rms_error"]
            rel = (a - b) / b
            flags.append(abs(rel) <= CLOSE_TO_NOMINAL)
            parts.append(
                f"{case}: rms error {a:.3g} vs nominal {b:.3g} rad ({rel:+.0%}); "
                f"final {r.metrics['final_error']:.2e} vs "
                f"{nom[case].metrics['final_error']:.2e} rad"
            )
    return Claim(
        "The GP on the rich dataset (100 points) comes close to nominal",
        "6.3",
        "; ".join(parts),
        verdict(flags),
    )


def online_reduces_error(runs: list[RunResult], evals: list[dict]) -> Claim:
    flags, parts = [], []
    for case, r in sorted(by_case(runs, "online_gp").items()):
        err = np.asarray(r.learning.get("test_rmse", []), dtype=float)
        if err.size >= 2:
            e = err if err.ndim == 1 else np.linalg.norm(err, axis=1)
            flags.append(bool(e[-1] < e[0]))
            ups = int(np.sum(np.diff(e) > 0))
            parts.append(
                f"{case}: test RMSE {e[0]:.3g} -> {e[-1]:.3g} Nm over {e.size - 1} "
                f"retrains ({ups} increases)"
            )
    return Claim(
        "Online retraining reduces the GP prediction error", "6.4", "; ".join(parts), verdict(flags)
    )


def online_converges_more_precisely(runs: list[RunResult], evals: list[dict]) -> Claim:
    small = by_case(runs, "offline_gp_small")
    flags, parts = [], []
    for case, r in sorted(by_case(runs, "online_gp").items()):
        if case in small:
            a, b = r.metrics["final_error"], small[case].metrics["final_error"]
            flags.append(a < (1.0 - MEANINGFUL) * b)
            parts.append(f"{case}: final error online {a:.2e} vs offline small {b:.2e} rad")
    return Claim(
        "Online learning makes the links converge more precisely than the "
        "offline GP on the initial data",
        "6.4",
        "; ".join(parts),
        verdict(flags),
    )


REPORT_CLAIMS: list[Callable[[list[RunResult], list[dict]], Claim]] = [
    nominal_converges,
    wrong_stiffness_oscillates,
    gp_beats_nn,
    small_data_degrades,
    rich_gp_close_to_nominal,
    online_reduces_error,
    online_converges_more_precisely,
]


def claims(runs: list[RunResult], model_evals: list[dict]) -> list[Claim]:
    """Every claim of the report, then the closed-loop ones again for each other design, then
    the NMPC designs against the classical baseline."""
    out = [check(runs, model_evals) for check in REPORT_CLAIMS]
    for design in sorted(
        {r.provenance.get("design", REPORT_DESIGN) for r in runs} - {REPORT_DESIGN}
    ):
        out += claims_by_settling(runs, design)
    return out + baseline_claims(runs)


BASELINE = "pd"  # the design label of the classical baseline (mpc.solver: pd)


def baseline_claims(runs: list[RunResult]) -> list[Claim]:
    """B1 / B2: an NMPC design settles faster than the PD baseline (nominal model, the
    report's arm), each design on its longest run; faster: by more than MEANINGFUL."""
    pd = by_case(runs, "nominal", BASELINE, 3.0)
    out = []
    for tag, design, T in (("B1", "near_limit", 1.5), ("B2", REPORT_DESIGN, 3.0)):
        mpc = by_case(runs, "nominal", design, T)
        flags, parts = [], []
        for case in sorted(set(pd) & set(mpc)):
            if mpc[case].provenance.get("plant", "cubic") != "cubic":
                continue
            a, b = _settle(mpc[case]), _settle(pd[case])
            flags.append(a < (1 - MEANINGFUL) * b)
            fa = "not settled" if math.isinf(a) else f"{a:.3f} s"
            fb = "not settled" if math.isinf(b) else f"{b:.3f} s"
            parts.append(f"{case}: {design} {fa} vs PD {fb}")
        if parts:
            out.append(
                Claim(
                    f"{tag}: the {design} NMPC design settles faster than the classical PD "
                    "baseline (Tomei's PD on the motor angle + gravity compensation, the same "
                    "torque bound) [settling to 1e-3 rad; faster: by > "
                    f"{MEANINGFUL:.0%}]",
                    "issue",
                    "; ".join(parts),
                    verdict(flags),
                )
            )
    return out


def _settle(r: RunResult) -> float:
    st = r.metrics.get("settling_time")
    return float("inf") if st is None or math.isnan(st) else float(st)


def _compare_settling(
    a_runs: dict, b_runs: dict, worse: bool, text: str, section: str, claim: str
) -> Claim | None:
    flags, parts = [], []
    for case in sorted(set(a_runs) & set(b_runs)):
        a, b = _settle(a_runs[case]), _settle(b_runs[case])
        ratio = a / b if b > 0 else float("inf")
        flags.append(ratio > 1 + MEANINGFUL if worse else ratio < 1 - MEANINGFUL)
        parts.append(f"{case}: {text} {a:.3f} vs {b:.3f} s ({ratio:.3f}x)")
    return Claim(claim, section, "; ".join(parts), verdict(flags)) if parts else None


def claims_by_settling(runs: list[RunResult], design: str) -> list[Claim]:
    """The closed-loop claims again for another design, judged on settling time to 1e-3 rad
    (its runs settle, so settling is the telling number there)."""
    tag = f" [{design} design, settling to 1e-3 rad]"
    nom, wrong = by_case(runs, "nominal", design), by_case(runs, "wrong_stiffness", design)
    small = by_case(runs, "offline_gp_small", design)
    rich = by_case(runs, "offline_gp_rich", design)
    online = by_case(runs, "online_gp", design)
    out = [
        _compare_settling(
            wrong,
            nom,
            True,
            "wrong stiffness vs nominal",
            "6.2",
            "+20 % stiffness in the predictor degrades the closed loop" + tag,
        ),
        _compare_settling(
            small,
            rich,
            True,
            "small vs rich GP",
            "6.3",
            "A small dataset degrades the offline GP" + tag,
        ),
    ]
    flags, parts = [], []
    for case in sorted(set(rich) & set(nom)):
        a, b = _settle(rich[case]), _settle(nom[case])
        flags.append(a == b or abs(a - b) <= CLOSE_TO_NOMINAL * b)  # inf == inf: both unsettled
        parts.append(f"{case}: rich GP {a:.3f} vs nominal {b:.3f} s")
    if parts:
        out.append(
            Claim(
                "The GP on the rich dataset comes close to nominal" + tag,
                "6.3",
                "; ".join(parts),
                verdict(flags),
            )
        )
    out.append(
        _compare_settling(
            online,
            small,
            False,
            "online vs offline small GP",
            "6.4",
            "Online learning improves on the offline GP on the initial data" + tag,
        )
    )
    return [c for c in out if c is not None]


__all__ = ["Claim", "claims", "claims_by_settling", "REPORT_CLAIMS", "verdict", "by_case"]
