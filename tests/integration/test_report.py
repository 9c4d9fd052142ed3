"""The report reads result files only, and its tables match the numbers in them."""

import csv

import h5py
import numpy as np
import pytest

from flexjoint.experiments.results import write_run
from flexjoint.experiments.simulate import run
from flexjoint.report import make_report


@pytest.fixture(scope="module")
def results_dir(tmp_path_factory):

    from conftest import experiment

    d = tmp_path_factory.mktemp("results")
    for scenario in ("nominal", "wrong_stiffness"):
        cfg = experiment("case1", scenario, sets=["sim.duration=0.12"])
        write_run(d / f"{cfg.name}.h5", run(cfg))
    (d / "notes.h5").write_bytes(b"not a result file")  # a foreign file is skipped
    return d


def test_tables_match_the_files(results_dir, tmp_path):
    out = tmp_path / "report"
    rep = make_report(results_dir, out, echo=lambda s: None)
    rows = list(csv.DictReader(open(out / "summary.csv")))
    assert len(rows) == 2
    for row in rows:
        with h5py.File(results_dir / row["file"]) as f:
            m = f["metrics"].attrs
            assert float(row["final_error"]) == pytest.approx(m["final_error"], rel=1e-12)
            assert float(row["max_abs_tau"]) == pytest.approx(m["max_abs_tau"], rel=1e-12)
            assert float(row["solve_p50_ms"]) == pytest.approx(1e3 * m["solve_time_p50"], rel=1e-12)
            assert row["scenario"] == f.attrs["scenario"]
            # and the metric itself is the trajectory's
            q, qd = f["trajectory/q"][()], f["trajectory/q_d"][()]
            assert m["final_error"] == pytest.approx(np.linalg.norm(q[-1] - qd), rel=1e-12)
    md = (out / "summary.md").read_text()
    assert md.count("\n") == 2 + len(rows)
    claims = list(csv.DictReader(open(out / "claims.csv")))
    assert claims[0]["claim"].startswith("Nominal MPC converges")
    # known answer: a 0.12 s run ends far from the set point, so the claim does not hold
    from flexjoint.report.claims import CONVERGED_TOL

    with h5py.File(results_dir / "case1_nominal.h5") as f:
        assert f["metrics"].attrs["final_error"] > CONVERGED_TOL
    assert claims[0]["verdict"] == "does not hold"
    for stem in ("run_case1_nominal", "run_case1_wrong_stiffness"):
        assert (out / f"{stem}.png").stat().st_size > 10_000
    assert (out / "overlay_case1.png").stat().st_size > 10_000
    assert (out / "overlay_case1.pdf").exists()
    assert rep["rows"][0]["scenario"] == "nominal"


def test_report_cli_errors(tmp_path, cli, error_line):
    rep = tmp_path / "rep"
    assert "no such results folder" in error_line(cli("report", tmp_path / "none", "--out", rep))
    (tmp_path / "empty").mkdir()
    assert "no run files" in error_line(cli("report", tmp_path / "empty", "--out", rep))
    assert not rep.exists()


def test_report_error_from_the_console_script(tmp_path, flexjoint_process):
    r = flexjoint_process("report", tmp_path / "none", "--out", tmp_path / "rep", cwd=tmp_path)
    assert r.returncode == 2 and "no such results folder" in r.stderr
    assert r.stderr.startswith("error: ") and "Traceback" not in r.stderr
    assert not (tmp_path / "rep").exists()
