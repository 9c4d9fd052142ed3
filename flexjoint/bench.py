"""Benchmark: the fast RTI solver against the converged IPOPT reference, same closed loop.

Both runs happen in one process, one after the other, so that their timings compare on the
same machine state. Prints per-step solve-time statistics, their ratio, the real-time factor
and the largest link-position difference between the two closed loops.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np


def _with(cfg, **mpc_changes):
    return dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, **mpc_changes))


def run_bench(cfg, duration: float | None = None, echo: Callable[[str], None] = print,
              extra_rows: bool = True) -> dict:
    from .simulate import run

    if duration is not None:
        cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, duration=duration))
    fast = run(_with(cfg, solver="rti"))
    ref = run(_with(cfg, solver="ipopt"))
    f_st = fast.solver.solve_time[1:] * 1e3  # the first step iterates to convergence
    r_st = ref.solver.solve_time[1:] * 1e3
    max_dq = float(np.abs(fast.trajectory.q - ref.trajectory.q).max())
    out = {
        "config": cfg.name,
        "steps": int(fast.solver.solve_time.size),
        "fast_p50_ms": float(np.percentile(f_st, 50)),
        "fast_p99_ms": float(np.percentile(f_st, 99)),
        "fast_max_ms": float(f_st.max()),
        "ref_p50_ms": float(np.percentile(r_st, 50)),
        "ref_p99_ms": float(np.percentile(r_st, 99)),
        "ratio": float(np.percentile(r_st, 50) / np.percentile(f_st, 50)),
        "max_dq": max_dq,
        "fast_rtf": float(fast.metrics["real_time_factor"]),
        "ref_rtf": float(ref.metrics["real_time_factor"]),
        "fast_failures": int(fast.metrics["n_solver_fail"]),
        "ref_failures": int(ref.metrics["n_solver_fail"]),
    }
    echo(f"benchmark: {cfg.name}, {out['steps']} steps of {cfg.sim.dt * 1e3:g} ms, "
         f"horizon {cfg.mpc.horizon}")
    echo(f"  fast (rti, {cfg.mpc.qp_solver}):  p50 {out['fast_p50_ms']:.3f} ms  p99 "
         f"{out['fast_p99_ms']:.3f} ms  max {out['fast_max_ms']:.3f} ms  real-time factor "
         f"{out['fast_rtf']:.2f}")
    echo(f"  reference (ipopt): p50 {out['ref_p50_ms']:.3f} ms  p99 {out['ref_p99_ms']:.3f} ms"
         f"  real-time factor {out['ref_rtf']:.2f}")
    echo(f"  ratio (ref p50 / fast p50): {out['ratio']:.1f}")
    echo(f"  max |q_fast - q_ref|: {max_dq:.2e} rad; solver failures fast/ref: "
         f"{out['fast_failures']}/{out['ref_failures']}")
    return out


def _finite_or_none(v: float):
    """JSON has no NaN: 'not settled' becomes null."""
    return None if v is None or v != v else float(v)


def fast_row(cfg, label: str, echo: Callable[[str], None] = print,
             duration: float | None = None) -> dict:
    """Solve-time statistics of one more configuration (fast solver only)."""
    from .simulate import run

    if duration is not None:
        cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, duration=duration))
    res = run(cfg)
    st = res.solver.solve_time[1:] * 1e3
    row = {"label": label, "config": cfg.name, "p50_ms": float(np.percentile(st, 50)),
           "p99_ms": float(np.percentile(st, 99)), "max_ms": float(st.max()),
           "rtf": float(res.metrics["real_time_factor"]),
           "failures": int(res.metrics["n_solver_fail"]),
           "settling_time": _finite_or_none(res.metrics["settling_time"])}
    st_s = "not settled" if row["settling_time"] is None else f"{row['settling_time']:.3f} s"
    echo(f"  {label:34s} p50 {row['p50_ms']:.3f} ms  p99 {row['p99_ms']:.3f} ms  max "
         f"{row['max_ms']:.3f} ms  real-time factor {row['rtf']:.2f}  settling {st_s}")
    return row


def gp_model_for_bench(results_dir, echo: Callable[[str], None] = print):
    """The rich GP model (100 points): results/models/rich.h5, or trained now in a temp dir."""
    from pathlib import Path

    p = Path(results_dir) / "models" / "rich.h5"
    if p.exists():
        return p
    import tempfile

    from .learning.commands import collect, train

    root = Path(__file__).resolve().parents[1] / "configs" / "learning"
    tmp = Path(tempfile.mkdtemp(prefix="flexjoint-bench-"))
    echo(f"  (no {p}: collecting and training the rich GP in {tmp})")
    collect(root / "collect_rich.yaml", tmp / "rich_data.h5", quiet=True)
    train(root / "train.yaml", tmp / "rich_data.h5", tmp / "rich.h5", quiet=True)
    return tmp / "rich.h5"
