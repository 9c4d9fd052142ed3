"""How the RTI step grows with the work: horizon N, links n, GP points (issue 13).

Usage: python scripts/bench_scaling.py [--duration 0.5] [--split] [--every] [--background L
[--interleaved]] [--compiled] [--repeat K] [--paced [--wait spin|spin_c]]

One process, one row after the other (same machine state), report design, case 1, the
default Hessian refresh every 10 steps; each row prints the per-step solve time (p50 / p99 /
max, ms) and the steps over the 1 ms period. ``--split`` adds the same rows with split phases
(the feedback latency, and the preparation after the step), ``--every`` the same with every
step prepared (``mpc.prepare_every_step``: the gradient steps too), ``--background L`` the
same with each refresh built on a worker thread L periods ahead (``--interleaved``: in pieces
in the control thread's slack, ``mpc.background_worker: interleaved``). The baseline row
(N = 30, 2R, no GP) comes first; from 100 inputs on (N >= 50), where LAPACK factorises the
QP's Hessian by default (``mpc.qp_factorization``), a row with DAQP's own factorisation
follows as the baseline. ``--compiled`` adds, after each 2R and 3R row, the same with the
refresh's condensing in C (``mpc.condensing: compiled``; the row before is its baseline).
``--repeat K`` runs all the rows K times, one pass after the other, and ends with the median
of each number over the K passes and each pass's steps over Ts (on a VM whose speed changes
from minute to minute one pass is one draw). ``--paced`` runs every row on the wall clock
(``sim.realtime`` with ``realtime_wait: spin``; ``--wait spin_c``: the wait in C with the GIL
released, stop 28): each step starts at its sample instant, so that a background worker has
its L periods of 1 ms (unpaced they pass in tenths of that).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EXP = ROOT / "configs" / "experiments"


def row(label: str, cfg) -> dict:
    """One row, measured as the bench measures its rows (``fast_row``: the latency, the
    preparation after it, the steps whose feedback + preparation exceed the period), printed
    on one short line; returns {label, p50, p99, max, over, cpu_over[, prep_p50, prep_max]}."""
    from flexjoint.experiments.bench_rows import fast_row

    r = fast_row(cfg, label, echo=lambda line: None)
    out = {
        "label": label,
        "p50": r["p50_ms"],
        "p99": r["p99_ms"],
        "max": r["max_ms"],
        "over": r["deadline_misses"],
        "cpu_over": r.get("cpu_over", 0),
    }
    extra = ""
    if r.get("prep_max_ms", 0.0) > 0:
        out["prep_p50"], out["prep_max"] = r["prep_p50_ms"], r["prep_max_ms"]
        extra = f"  preparation p50 {out['prep_p50']:.3f} max {out['prep_max']:.3f} ms"
    print(
        f"  {label:34s} p50 {out['p50']:.3f}  p99 {out['p99']:.3f}  max {out['max']:.3f} ms"
        f"  over Ts {out['over']} (CPU time over Ts {out['cpu_over']}){extra}",
        flush=True,
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=0.5)
    ap.add_argument("--split", action="store_true")
    ap.add_argument("--every", action="store_true")
    ap.add_argument("--background", type=int, default=0, metavar="L")
    ap.add_argument("--interleaved", action="store_true")
    ap.add_argument("--compiled", action="store_true")
    ap.add_argument("--repeat", type=int, default=1, metavar="K")
    ap.add_argument("--paced", action="store_true")
    ap.add_argument("--wait", choices=("spin", "spin_c"), default=None)  # (with --paced)
    a = ap.parse_args()
    if a.repeat < 1:
        ap.error(f"--repeat must be >= 1, got {a.repeat}")
    if a.wait is not None and not a.paced:
        ap.error("--wait is how a paced run waits: it needs --paced")
    a.wait = a.wait or "spin"
    passes: list[list[dict]] = []
    for k in range(max(1, a.repeat)):
        if a.repeat > 1:
            print(f"== pass {k + 1} of {a.repeat}", flush=True)
        passes.append(one_pass(a))
    if a.repeat > 1:
        print_medians(passes)


def print_medians(passes: list[list[dict]]) -> None:
    """Per row (by label, in the first pass's order): the median of p50 / p99 / max (and the
    preparation's p50 / max) over the passes, and each pass's steps over Ts."""
    print(f"medians over {len(passes)} passes (ms; steps over Ts in each pass it ran in):")
    by: dict[str, list[dict]] = {}
    for rows in passes:
        for r in rows:
            by.setdefault(r["label"], []).append(r)
    for label, rs in by.items():
        med = {k: float(np.median([r[k] for r in rs])) for k in ("p50", "p99", "max")}
        prep = ""
        if all("prep_p50" in r for r in rs):
            pp = np.median([r["prep_p50"] for r in rs]), np.median([r["prep_max"] for r in rs])
            prep = f"  preparation p50 {pp[0]:.3f} max {pp[1]:.3f} ms"
        over = " / ".join(str(r["over"]) for r in rs)
        print(
            f"  {label:34s} p50 {med['p50']:.3f}  p99 {med['p99']:.3f}  max {med['max']:.3f}"
            f"  over Ts {over}{prep}"
        )


def one_pass(a: argparse.Namespace) -> list[dict]:
    """All the rows once (the options ``a``); their numbers, in order."""
    from flexjoint.config import load
    from flexjoint.control.rti import RTIController

    out: list[dict] = []
    d = [f"sim.duration={a.duration}"]
    if a.paced:  # on the wall clock, a busy wait to each sample instant (as on a robot)
        d += ["sim.realtime=true", f"sim.realtime_wait={a.wait}"]
    model = ROOT / "results" / "models" / "rich.h5"
    variants = [[]] + ([["mpc.split_phases=true"]] if a.split else [])
    if a.every:
        variants.append(["mpc.split_phases=true", "mpc.prepare_every_step=true"])
    if a.background:  # the whole refresh on a worker thread (control/background.py)
        variants.append(
            ["mpc.split_phases=true", "mpc.prepare_every_step=true",
             f"mpc.background_refresh={a.background}"]
            + (["mpc.background_worker=interleaved"] if a.interleaved else [])
        )  # fmt: skip
    paced = f", paced on the wall clock ({a.wait})" if a.paced else ""
    print(f"RTI step time against the work (report design, case 1; ms{paced})")
    for v in variants:
        tag = (" every step" if len(v) > 1 else " split") if v else ""
        tag = f" background {a.background}" if len(v) > 2 else tag
        tag += " interleaved" if len(v) > 3 else ""
        for N in (10, 30, 60, 100):
            sets = [*d, f"mpc.horizon={N}", *v]
            out.append(row(f"2R, N = {N}{tag}", load(EXP / "case1_nominal.yaml", sets)))
            if a.compiled:  # the refresh's condensing in C (control/condense_kernel.c)
                cc = [*sets, "mpc.condensing=compiled"]
                out.append(row(f"2R, N = {N}{tag}, compiled", load(EXP / "case1_nominal.yaml", cc)))
            if 2 * N >= RTIController.LAPACK_INPUTS:  # the baseline: DAQP factorises H itself
                daqp = [*sets, "mpc.qp_factorization=daqp"]
                cfg = load(EXP / "case1_nominal.yaml", daqp)
                out.append(row(f"2R, N = {N}{tag}, DAQP factorises", cfg))
        out.append(row(f"3R, N = 30{tag}", load(EXP / "3r_nominal.yaml", [*d, *v])))
        if a.compiled:
            cc = [*d, *v, "mpc.condensing=compiled"]
            out.append(row(f"3R, N = 30{tag}, compiled", load(EXP / "3r_nominal.yaml", cc)))
        if model.exists():
            for m in (20, 100):
                cfg = load(
                    EXP / "case1_offline_gp_rich.yaml",
                    [
                        *d,
                        f"scenario.predictor.model={model}",
                        f"scenario.predictor.n_points={m}",
                        *v,
                    ],
                )
                out.append(row(f"2R, N = 30, GP {m} points{tag}", cfg))
    return out


if __name__ == "__main__":
    main()
