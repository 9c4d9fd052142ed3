"""Property: a mutated valid config either loads or fails with the one-line ConfigError."""

import copy

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flexjoint.config import ConfigError, load

VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.lists(st.floats(-1e3, 1e3), max_size=10),
    st.lists(st.lists(st.integers(-3, 3), max_size=4), max_size=4),
    st.dictionaries(st.text(max_size=6), st.integers(), max_size=3),
)


def _paths(d, prefix=()):
    for k, v in d.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _paths(v, prefix + (k,))


@settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_mutated_config_loads_or_fails_cleanly(tmp_path, configs_dir, data):
    base = load(configs_dir / "experiments/case1_nominal.yaml")
    tree = yaml.safe_load(base.text)
    paths = sorted(_paths(tree))
    mutated = copy.deepcopy(tree)
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(paths))
        node = mutated
        for k in path[:-1]:
            node = node.get(k) if isinstance(node, dict) else None
            if not isinstance(node, dict):
                break
        if not isinstance(node, dict):
            continue
        action = data.draw(st.sampled_from(["replace", "delete", "add"]))
        if action == "replace":
            node[path[-1]] = data.draw(VALUES)
        elif action == "delete":
            node.pop(path[-1], None)
        else:
            node[data.draw(st.text(min_size=1, max_size=8))] = data.draw(VALUES)
    p = tmp_path / "mutated.yaml"
    p.write_text(yaml.safe_dump(mutated))
    try:
        load(p)
    except ConfigError as e:
        msg = str(e)
        assert msg and "\n" not in msg
        assert msg.startswith(str(p))
