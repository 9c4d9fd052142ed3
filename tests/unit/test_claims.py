"""Verdicts of the report's claims from known numbers (synthetic runs, no simulation)."""

from types import SimpleNamespace

import numpy as np

from flexjoint.report import claims as C


def fake_run(
    scenario,
    case,
    final_error=1e-3,
    rms_error=0.5,
    settling=0.5,
    design="report",
    T=1.0,
    test_rmse=None,
):
    t = np.linspace(0.0, T, 101)
    err = np.full(101, final_error)
    q = np.column_stack([err, np.zeros(101)])
    return SimpleNamespace(
        provenance={"scenario": scenario, "case": case, "design": design},
        trajectory=SimpleNamespace(t=t, error_norm=err, q=q, q_d=np.zeros(2)),
        metrics={"final_error": final_error, "rms_error": rms_error, "settling_time": settling},
        learning={} if test_rmse is None else {"test_rmse": np.asarray(test_rmse)},
    )


def test_nominal_converges_verdicts():
    tol = C.CONVERGED_TOL
    both = [fake_run("nominal", "case1", 0.1 * tol), fake_run("nominal", "case2", 0.5 * tol)]
    one = [fake_run("nominal", "case1", 0.1 * tol), fake_run("nominal", "case2", 10 * tol)]
    none = [fake_run("nominal", "case1", 2 * tol)]
    assert C.nominal_converges(both, []).verdict == "holds"
    assert C.nominal_converges(one, []).verdict == "partly"
    assert C.nominal_converges(none, []).verdict == "does not hold"
    assert C.nominal_converges([], []).verdict == "not measured"


def test_small_data_degrades_needs_case2_worst():
    m = 1 + C.MEANINGFUL
    runs = [fake_run("offline_gp_rich", c, rms_error=1.0) for c in ("case1", "case2")]
    worse2 = runs + [
        fake_run("offline_gp_small", "case1", rms_error=1.2 * m),
        fake_run("offline_gp_small", "case2", rms_error=1.5 * m),
    ]
    worse1 = runs + [
        fake_run("offline_gp_small", "case1", rms_error=1.5 * m),
        fake_run("offline_gp_small", "case2", rms_error=1.2 * m),
    ]
    same = runs + [fake_run("offline_gp_small", c, rms_error=1.0) for c in ("case1", "case2")]
    assert C.small_data_degrades(worse2, []).verdict == "holds"
    assert (
        C.small_data_degrades(worse1, []).verdict == "does not hold"
        or C.small_data_degrades(worse1, []).verdict == "partly"
    )
    assert C.small_data_degrades(worse1, []).verdict != "holds"  # most in case 2: no
    assert C.small_data_degrades(same, []).verdict == "does not hold"


def test_online_reduces_error_from_the_recorded_curve():
    down = [fake_run("online_gp", "case1", test_rmse=[[0.2, 0.2], [0.1, 0.05]])]
    up = [fake_run("online_gp", "case1", test_rmse=[[0.1, 0.1], [0.2, 0.1]])]
    assert C.online_reduces_error(down, []).verdict == "holds"
    assert C.online_reduces_error(up, []).verdict == "does not hold"
    assert "2 retrains" not in C.online_reduces_error(down, []).measured
    assert "over 1 retrains (0 increases)" in C.online_reduces_error(down, []).measured


def test_settling_claims_of_another_design():
    d = "near_limit"
    runs = [
        fake_run("nominal", "case1", settling=0.50, design=d),
        fake_run("wrong_stiffness", "case1", settling=0.50 * (1 + 2 * C.MEANINGFUL), design=d),
    ]
    (c,) = C.claims_by_settling(runs, d)
    assert c.verdict == "holds" and "[near_limit design" in c.claim
    runs[1].metrics["settling_time"] = float("nan")  # never settles: infinitely worse
    assert C.claims_by_settling(runs, d)[0].verdict == "holds"
    runs[1].metrics["settling_time"] = 0.51
    assert C.claims_by_settling(runs, d)[0].verdict == "does not hold"


def _tracking_run(case, design, rms, scenario="nominal", plant="cubic"):
    return SimpleNamespace(
        provenance={"scenario": scenario, "case": case, "design": design, "plant": plant},
        metrics={"tracking_rms": rms},
        extra={"reference": {}},
    )


def _encoder_run(case, design, scenario, final_error, settling, counts=None, thd=1e-2):
    cfg = "sim: {}\n" if counts is None else f"sim: {{sensors: {{counts_per_rev: {counts}}}}}\n"
    return SimpleNamespace(
        provenance={"scenario": scenario, "case": case, "design": design, "config": cfg},
        metrics={
            "final_error": final_error,
            "settling_time": settling,
            "estimation_rms_thetadot": thd,
        },
        extra={} if counts is None else {"estimator": {}},
    )


def test_tracking_claims_from_known_numbers():
    from flexjoint.report import tracking as T

    m = 1 - C.MEANINGFUL
    runs = [
        _tracking_run("circle", "pd", 1.0),
        _tracking_run("chirp", "pd", 1.0),
        _tracking_run("circle", "near_limit", 0.5 * m),
        _tracking_run("chirp", "near_limit", 0.9 * m),
        _tracking_run("circle", "report", 0.5),
        _tracking_run("chirp", "report", 1.2),  # worse than PD
    ]
    got = {c.claim.split(":")[0] + c.claim.split("the ")[1].split(" ")[0]: c for c in
           T.tracking_claims(runs)}  # fmt: skip
    assert got["T1near_limit"].verdict == "holds"
    assert got["T1report"].verdict == "partly"
    step = 2 * np.pi / 2**17
    enc = [
        _encoder_run("case1", "pd", "exact_state", 1e-8, 1.0),
        _encoder_run("case1", "pd", "encoders", 1.5 * step, 1.05, counts=2**17),
        _encoder_run("case2", "pd", "exact_state", 1e-8, 1.0),
        _encoder_run("case2", "pd", "encoders", 2.5 * step, 1.0, counts=2**17),  # too far
        _encoder_run("case1", "slow", "exact_state", 10 * step, 2.9),  # not at rest
        _encoder_run("case1", "slow", "encoders", 9 * step, 2.9, counts=2**17),
    ]
    import re

    t2 = {
        re.search(r"the (\S+) controller", c.claim).group(1): c  # type: ignore[union-attr]
        for c in T.tracking_claims(enc)
        if c.claim.startswith("T2:")
    }
    assert t2["pd"].verdict == "partly"
    assert t2["slow"].verdict == "not measured"  # the exact-state run never came to rest


def test_a_pipe_in_a_table_header_is_escaped(tmp_path):
    """A column header with '|' (a norm: RMS ||q - q_ref||) is escaped in the Markdown table,
    so that its header row has as many cells as its rows (the tracking table had 19 against
    13); the CSV keeps the keys."""
    import re

    from flexjoint.report.tables import write_table

    cols = [("a", "RMS ||q - q_ref|| [mrad]"), ("b", "max |tau| [Nm]")]
    write_table([{"a": 1.0, "b": "x|y"}], cols, tmp_path / "t")
    head, _, row = (tmp_path / "t.md").read_text().splitlines()

    def cells(line):
        return len(re.split(r"(?<!\\)\|", line)) - 2

    assert cells(head) == cells(row) == 2
    assert (tmp_path / "t.csv").read_text().splitlines()[0] == "a,b"
