"""The CLI on many distinct bad inputs: exit 2, one line naming file and field, no output.

In process (the ``cli`` fixture); test_cli_simulate.py runs one bad config through the real
console script.
"""

import pytest

CFG, SET = "the experiment file", "the --set item"
# the CLI shows a --set item longer than this many characters cut to fit, ending in "..."
SET_ITEM_SHOWN = 80
# (name, extra YAML appended to a valid experiment or None, --set items, words expected,
#  origin: where the message says the bad value comes from: CFG (the experiment file), SET
#  (the --set item) or the included config file, relative to configs/)
CASES = [
    ("unknown top-level key", "colour: red\n", [], ["colour", "unknown key"], CFG),
    ("misspelt key", None, ["mpc.horizn=20"], ["mpc.horizn", "did you mean horizon"], SET),
    ("wrong type", None, ["mpc.horizon=thirty"], ["mpc.horizon", "integer"], SET),
    ("negative bound", None, ["mpc.u_max=-5"], ["mpc.u_max", "> 0"], SET),
    ("non-finite value", None, ["sim.dt=.inf"], ["sim.dt", "finite"], SET),
    ("NaN weight", None, ["mpc.weights.theta=.nan"], ["mpc.weights.theta", "finite"], SET),
    ("wrong dimension", None, ["robot.mass=[1, 1, 1]"], ["robot.mass", "1 or 2 values"], SET),
    (
        "non-symmetric Q",
        None,
        [
            "mpc.lqr.Q=[[1,2,0,0,0,0,0,0],[0,1,0,0,0,0,0,0],"
            "[0,0,1,0,0,0,0,0],[0,0,0,1,0,0,0,0],[0,0,0,0,1,0,0,0],"
            "[0,0,0,0,0,1,0,0],[0,0,0,0,0,0,1,0],[0,0,0,0,0,0,0,1]]"
        ],
        ["mpc.lqr.Q", "symmetric"],
        SET,
    ),
    ("indefinite R", None, ["mpc.lqr.R=[[1, 2], [2, 1]]"], ["mpc.lqr.R", "positive"], SET),
    ("Q of wrong size", None, ["mpc.lqr.Q=[1, 1, 1]"], ["mpc.lqr.Q", "8"], SET),
    ("CoM beyond link", None, ["robot.com=1.5"], ["robot.com", "exceeds"], SET),
    (
        "horizon longer than run",
        None,
        ["sim.duration=0.02"],
        ["mpc.horizon", "longer"],
        "mpc/report.yaml",
    ),
    (
        "box longer than horizon",
        None,
        ["mpc.terminal_box.steps=40"],
        ["mpc.terminal_box.steps", "<= mpc.horizon"],
        SET,
    ),
    ("prediction step below Ts", None, ["mpc.dt_pred=0.0001"], ["mpc.dt_pred", ">="], SET),
    ("duration not whole periods", None, ["sim.duration=0.0505"], ["sim.duration", "whole"], SET),
    ("bad choice", None, ["mpc.solver=acados"], ["mpc.solver", "one of"], SET),
    (
        "bool as string",
        None,
        ["mpc.gravity_compensation=maybe"],
        ["mpc.gravity_compensation", "true or false"],
        SET,
    ),
    ("override without =", None, ["mpc.horizon"], ["--set mpc.horizon", "key.path=value"], SET),
    ("override of unknown section", None, ["solver.x=1"], ["solver.x", "unknown section"], SET),
    (
        "learned law without model",
        None,
        ["scenario.predictor.law=gp"],
        ["scenario.predictor.model", "needs a model"],
        "scenarios/nominal.yaml",
    ),
    ("analytic plant only", None, ["robot.elastic.law=nn"], ["robot.elastic.law", "cubic"], SET),
    ("no links", None, ["robot.n_links=0"], ["robot.n_links", ">= 1"], SET),
    ("bad pi expression", None, ["case.q_goal=[pi/4, 2*pie]"], ["case.q_goal", "pi"], SET),
    ("section not a mapping", "", ["sim=[1, 2]"], ["sim", "mapping"], SET),
    (
        "online without GP",
        None,
        ["scenario.online.enabled=true"],
        ["scenario.online.enabled", "gp"],
        SET,
    ),
]


def _expected_origin(origin, cfg, sets, configs_dir):
    if origin == CFG:
        return str(cfg)
    if origin == SET:
        (item,) = sets
        shown = item if len(item) <= SET_ITEM_SHOWN else item[: SET_ITEM_SHOWN - 3] + "..."
        return f"--set {shown}"
    return str(configs_dir / origin)


@pytest.mark.parametrize("name, extra, sets, words, origin", CASES, ids=[c[0] for c in CASES])
def test_bad_input(
    tmp_path, tiny_experiment, configs_dir, cli, error_line, name, extra, sets, words, origin
):
    cfg = tiny_experiment(extra=extra or "")
    out = tmp_path / "out.h5"
    args = ["simulate", cfg, "--out", out, "--quiet"]
    for s in sets:
        args += ["--set", s]
    line = error_line(cli(*args, cwd=tmp_path))
    for w in words:
        assert w in line, line
    # the message starts with the one origin to blame: the config file, the included file
    # that holds the field, or the --set item that caused it
    expected = _expected_origin(origin, cfg, sets, configs_dir)
    assert line.startswith(f"error: {expected}: "), (expected, line)
    assert not out.exists() and list(tmp_path.glob("**/*.h5")) == []


def test_missing_config_file(tmp_path, cli, error_line):
    line = error_line(cli("simulate", tmp_path / "nope.yaml", cwd=tmp_path))
    assert "nope.yaml: file not found" in line


def test_unreadable_yaml(tmp_path, cli, error_line):
    p = tmp_path / "bad.yaml"
    p.write_text("mpc: {horizon: [1, 2\n")
    assert "unreadable YAML at line" in error_line(cli("check-config", p, cwd=tmp_path))


def test_top_level_not_mapping(tmp_path, cli, error_line):
    p = tmp_path / "list.yaml"
    p.write_text("- 1\n- 2\n")
    assert "mapping" in error_line(cli("check-config", p, cwd=tmp_path))


def test_missing_section_file(tmp_path, cli, error_line):
    p = tmp_path / "exp.yaml"
    p.write_text("robot: robots/none.yaml\n")
    line = error_line(cli("check-config", p, cwd=tmp_path))
    assert "exp.yaml: robot: section file" in line
    assert "none.yaml: file not found" in line


@pytest.mark.parametrize("value", ['"\\0"', '"robots/a\\0b.yaml"'])
def test_a_section_path_with_a_nul_byte_is_a_config_error(tmp_path, cli, error_line, value):
    """A NUL in a section's path (found by the mutation property test): the one-line error
    naming the field, exit 2, not the OS's ValueError as a traceback."""
    p = tmp_path / "exp.yaml"
    p.write_text(f"case: {value}\n")
    res = cli("check-config", p, cwd=tmp_path)
    assert res.exit_code == 2
    assert "exp.yaml: case:" in error_line(res)
