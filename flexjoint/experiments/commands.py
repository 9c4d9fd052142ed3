"""What ``flexjoint simulate`` and ``flexjoint check-config`` do besides the closed loop: the
output check, the summary table, the config report (the CLI only wires options, progress and
errors)."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..config import Config, load
from ..io.h5 import OutputError
from .results import RunResult


class OutputExistsError(OutputError):
    """An output file holds a result of another config (and --force was not given)."""


def _fmt(v: Any, unit: str = "", scale: float = 1.0, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "not settled" if unit == "s" else "n/a"
    return f"{v * scale:.{digits}g} {unit}".strip()


def print_summary(res: RunResult, console: Any = None) -> None:
    """The run's headline numbers as a rich table."""
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    m = res.metrics
    tab = Table(
        title=f"{res.name}  ({res.provenance.get('scenario')}, "
        f"{res.provenance.get('case')}, solver {res.provenance.get('solver')})",
        show_header=False,
    )
    tab.add_column("metric")
    tab.add_column("value", justify="right")
    rows = [
        ("final ||q - q_d||", _fmt(m["final_error"], "rad")),
        (f"settling time ({m['settle_tol']:g} rad)", _fmt(m["settling_time"], "s")),
        ("settling time (2 % band)", _fmt(m["settling_time_2pct"], "s")),
        ("max |tau|", _fmt(m["max_abs_tau"], "Nm")),
        ("max |tau_MPC|", _fmt(m["max_abs_tau_mpc"], "Nm")),
        (
            "solve time p50 / p99",
            f"{m['solve_time_p50'] * 1e3:.3f} / {m['solve_time_p99'] * 1e3:.3f} ms",
        ),
        ("real-time factor", f"{m['real_time_factor']:.2f} x"),
        ("solver failures / fallbacks", f"{m['n_solver_fail']} / {m['n_fallback']}"),
    ]
    if "psi_rmse" in m:
        rows.append(("psi prediction RMSE", _fmt(m["psi_rmse"], "Nm")))
    if "tracking_rms" in m:  # a tracking run: the error to the reference first
        trk = [
            ("RMS / max ||q - q_ref||", f"{_fmt(m['tracking_rms'], 'rad')} / "
             f"{_fmt(m['tracking_max'], 'rad')}"),
            ("time at the torque bound", _fmt(m["time_at_bound"], "s")),
        ]  # fmt: skip
        if "tip_rms" in m:
            trk.insert(
                1, ("tip RMS / max", f"{m['tip_rms'] * 1e3:.3g} / {m['tip_max'] * 1e3:.3g} mm")
            )
        rows = trk + rows
    if "estimation_rms_thetadot" in m:
        rows.append(
            (
                "estimate RMS qdot / thetadot",
                f"{m['estimation_rms_qdot']:.3g} / {m['estimation_rms_thetadot']:.3g} rad/s",
            )
        )
    if "preparation_time_p50" in m:
        rows.append(("preparation p50 (split)", f"{m['preparation_time_p50'] * 1e3:.3f} ms"))
    if "background_time_p50" in m:
        rows.append(
            (
                "worker job p50 / max",  # (refresh thread or background refresh)
                f"{m['background_time_p50'] * 1e3:.3f} / {m['background_time_max'] * 1e3:.3f} ms",
            )
        )
    if m.get("status", "completed") != "completed":
        rows.append(("status", f"{m['status']} at t = {m.get('diverged_at', float('nan')):.3f} s"))
    for r in rows:
        tab.add_row(*r)
    console.print(tab)
    if m.get("status", "completed") == "diverged":
        console.print(
            f"[bold red]warning:[/bold red] the plant diverged at t = {m['diverged_at']:.3f} s "
            f"(its state left any physical range); the run ends there and the file records "
            f"it (metrics status 'diverged')"
        )


def run_replace_ok(digest: str, force: bool) -> Callable[[Path], bool]:
    """May a run of config ``digest`` replace the file at a path? (--force: always.)"""
    from .results import stored_digest

    return lambda p: force or stored_digest(p) == digest


def check_overwrite(out: str | Path, digest: str, force: bool, text: str = "") -> None:
    """Before any work: the output can take a result file, and it does not hold a result of
    another config (or a file that is not a run). ``text``: this run's resolved config, to
    name the first line where the stored one differs."""
    from ..io.h5 import check_output_file
    from .results import stored_digest

    out = check_output_file(out)
    if out.exists() and not force and stored_digest(out) != digest:
        raise OutputExistsError(
            out,
            f"exists and holds a run of a different config{_first_difference(out, text)}; "
            "use --force to overwrite",
        )


def _first_difference(out: Path, text: str) -> str:
    """' (first difference: line k, stored ... / now ...)', or ' (or is not a run file)'."""
    from ..io.h5 import FileFormatError, read_dict_attrs
    from ..io.h5 import open_checked as _open

    try:
        with _open(out, "run") as f:
            attrs = read_dict_attrs(f)
    except FileFormatError:
        return " (or is not a run file)"
    old, new = str(attrs.get("config", "")).splitlines(), text.splitlines()
    if not text:
        return ""
    for k in range(max(len(old), len(new))):
        a = old[k].strip() if k < len(old) else "(end)"
        b = new[k].strip() if k < len(new) else "(end)"
        if a != b:
            c = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
            lo = max(0, c - 25)
            by = attrs.get("version_flexjoint", "?")
            return (
                f" (first difference at line {k + 1}: stored {a[lo : c + 30]!r}, now "
                f"{b[lo : c + 30]!r}; stored by flexjoint {by})"
            )
    return ""


def check_config_command(
    config: Path, overrides: list[str], show: bool, echo: Callable[[str], None] = print
) -> Config:
    from .simulate import preflight

    cfg = load(config, overrides)
    preflight(cfg)  # all that simulate would refuse before its first step
    if show:
        echo(cfg.text)
    echo(
        f"ok: {config} ({cfg.name}: {cfg.robot.n_links} links, scenario {cfg.scenario.name}, "
        f"case {cfg.case.name}, solver {cfg.mpc.solver})"
    )
    return cfg


__all__ = ["check_config_command", "print_summary", "check_overwrite", "OutputExistsError"]
