"""The CLI on many distinct bad inputs: exit 2, one line naming file and field, no output."""

import subprocess
import sys

import pytest

GOOD = None  # filled per test from the tiny_experiment fixture


def _run(args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "flexjoint.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
    )


# (name, extra YAML appended to a valid experiment or None, --set items, words expected)
CASES = [
    ("unknown top-level key", "colour: red\n", [], ["colour", "unknown key"]),
    ("misspelt key", None, ["mpc.horizn=20"], ["mpc.horizn", "did you mean horizon"]),
    ("wrong type", None, ["mpc.horizon=thirty"], ["mpc.horizon", "integer"]),
    ("negative bound", None, ["mpc.u_max=-5"], ["mpc.u_max", "> 0"]),
    ("non-finite value", None, ["sim.dt=.inf"], ["sim.dt", "finite"]),
    ("NaN weight", None, ["mpc.weights.theta=.nan"], ["mpc.weights.theta", "finite"]),
    ("wrong dimension", None, ["robot.mass=[1, 1, 1]"], ["robot.mass", "1 or 2 values"]),
    (
        "non-symmetric Q",
        None,
        [
            "mpc.lqr.Q=[[1,2,0,0,0,0,0,0],[0,1,0,0,0,0,0,0],"
            "[0,0,1,0,0,0,0,0],[0,0,0,1,0,0,0,0],[0,0,0,0,1,0,0,0],"
            "[0,0,0,0,0,1,0,0],[0,0,0,0,0,0,1,0],[0,0,0,0,0,0,0,1]]"
        ],
        ["mpc.lqr.Q", "symmetric"],
    ),
    ("indefinite R", None, ["mpc.lqr.R=[[1, 2], [2, 1]]"], ["mpc.lqr.R", "positive"]),
    ("Q of wrong size", None, ["mpc.lqr.Q=[1, 1, 1]"], ["mpc.lqr.Q", "8"]),
    ("CoM beyond link", None, ["robot.com=1.5"], ["robot.com", "exceeds"]),
    ("horizon longer than run", None, ["sim.duration=0.02"], ["mpc.horizon", "longer"]),
    (
        "box longer than horizon",
        None,
        ["mpc.terminal_box.steps=40"],
        ["mpc.terminal_box.steps", "<= mpc.horizon"],
    ),
    ("prediction step below Ts", None, ["mpc.dt_pred=0.0001"], ["mpc.dt_pred", ">="]),
    ("duration not whole periods", None, ["sim.duration=0.0505"], ["sim.duration", "whole"]),
    ("bad choice", None, ["mpc.solver=acados"], ["mpc.solver", "one of"]),
    (
        "bool as string",
        None,
        ["mpc.gravity_compensation=maybe"],
        ["mpc.gravity_compensation", "true or false"],
    ),
    ("override without =", None, ["mpc.horizon"], ["--set mpc.horizon", "key.path=value"]),
    ("override of unknown section", None, ["solver.x=1"], ["solver.x", "unknown section"]),
    (
        "learned law without model",
        None,
        ["scenario.predictor.law=gp"],
        ["scenario.predictor.model", "needs a model"],
    ),
    ("analytic plant only", None, ["robot.elastic.law=nn"], ["robot.elastic.law", "cubic"]),
    ("no links", None, ["robot.n_links=0"], ["robot.n_links", ">= 1"]),
    ("bad pi expression", None, ["case.q_goal=[pi/4, 2*pie]"], ["case.q_goal", "pi"]),
    ("section not a mapping", "", ["sim=[1, 2]"], ["sim", "mapping"]),
    (
        "online without GP",
        None,
        ["scenario.online.enabled=true"],
        ["scenario.online.enabled", "gp"],
    ),
]


@pytest.mark.parametrize("name, extra, sets, words", CASES, ids=[c[0] for c in CASES])
def test_bad_input(tmp_path, tiny_experiment, name, extra, sets, words):
    cfg = tiny_experiment(extra=extra or "")
    out = tmp_path / "out.h5"
    args = ["simulate", str(cfg), "--out", str(out), "--quiet"]
    for s in sets:
        args += ["--set", s]
    r = _run(args, tmp_path)
    assert r.returncode == 2, (r.stdout, r.stderr)
    line = r.stderr.strip()
    assert line.startswith("error: ") and "\n" not in line and "Traceback" not in line
    for w in words:
        assert w in line, line
    # a file is named: the config file or one it includes, or the --set item that caused it
    assert (str(cfg) in line) or ("--set" in line) or ("configs/" in line)
    assert not out.exists() and list(tmp_path.glob("**/*.h5")) == []


def test_missing_config_file(tmp_path):
    r = _run(["simulate", str(tmp_path / "nope.yaml")], tmp_path)
    assert r.returncode == 2 and "nope.yaml: file not found" in r.stderr


def test_unreadable_yaml(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("mpc: {horizon: [1, 2\n")
    r = _run(["check-config", str(p)], tmp_path)
    assert r.returncode == 2 and "unreadable YAML at line" in r.stderr


def test_top_level_not_mapping(tmp_path):
    p = tmp_path / "list.yaml"
    p.write_text("- 1\n- 2\n")
    r = _run(["check-config", str(p)], tmp_path)
    assert r.returncode == 2 and "mapping" in r.stderr


def test_missing_section_file(tmp_path):
    p = tmp_path / "exp.yaml"
    p.write_text("robot: robots/none.yaml\n")
    r = _run(["check-config", str(p)], tmp_path)
    assert r.returncode == 2 and "exp.yaml: robot: section file" in r.stderr
    assert "none.yaml: file not found" in r.stderr
