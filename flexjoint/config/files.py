"""Where a configuration's values come from: YAML files read strictly (no duplicate keys,
bounded size and alias expansion, one-line :class:`~.schema.ConfigError` on any problem),
section files named by path (:func:`include_section`), and ``--set key.path=value``
overrides (:func:`apply_overrides`), each value's origin remembered in a
:class:`~.schema.Context` (:func:`read_sections`) so that an error names the right file or
``--set`` item. The sections' types and checks are :mod:`.schema`'s."""

from __future__ import annotations

import stat
from pathlib import Path
from typing import Any

import yaml

from .schema import ConfigError, Context, _close_matches, describe

MAX_YAML_BYTES = 1_000_000  # a config file or --set value larger than this is refused
MAX_YAML_NODES = 100_000  # values after YAML aliases are expanded


class _StrictLoader(yaml.SafeLoader):
    """PyYAML's safe loader that refuses duplicate keys (the later one would silently win)
    and reads YAML 1.1's base-60 numbers (``1:30`` = 90) as the strings they look like."""

    def resolve(self, kind: Any, value: Any, implicit: Any) -> Any:
        tag = super().resolve(kind, value, implicit)
        if (
            kind is yaml.ScalarNode
            and implicit[0]
            and ":" in value
            and tag in ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float")
        ):
            return "tag:yaml.org,2002:str"
        return tag

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):
            first: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=deep)
                try:
                    hash(key)
                except TypeError:
                    continue  # the base class reports unhashable keys
                if key in first:
                    raise yaml.constructor.ConstructorError(
                        None,
                        None,
                        f"duplicate key {describe(key)} (first at line {first[key] + 1})",
                        key_node.start_mark,
                    )
                first[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


def _count_nodes(data: Any, limit: int) -> int:
    """Values in data with every alias expanded, stopping at limit + 1 (fast on bombs)."""
    count, stack = 0, [data]
    while stack:
        v = stack.pop()
        count += 1
        if count > limit:
            return count
        if isinstance(v, dict):
            stack.extend(v.keys())
            stack.extend(v.values())
        elif isinstance(v, (list, tuple)):
            stack.extend(v)
    return count


def parse_yaml(text: str, label: str, field: str = "") -> Any:
    """YAML text -> data, strictly: no duplicate keys, bounded size and alias expansion.
    Every problem is a one-line ConfigError naming ``label`` (a file or a --set item)."""
    if len(text) > MAX_YAML_BYTES:
        raise ConfigError(label, field, f"larger than {MAX_YAML_BYTES} bytes; refused")
    try:
        data = yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(e, "problem", None) or "syntax error"
        raise ConfigError(label, field, f"unreadable YAML{where}: {problem}") from None
    except RecursionError:
        raise ConfigError(label, field, "unreadable YAML: nested too deeply") from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits
        raise ConfigError(label, field, f"unreadable YAML: {str(e).split(';')[0]}") from None
    if _count_nodes(data, MAX_YAML_NODES) > MAX_YAML_NODES:
        raise ConfigError(
            label, field, f"expands to more than {MAX_YAML_NODES} values (YAML aliases?); refused"
        )
    return data


def read_yaml(path: Path, label: str | None = None) -> Any:
    label = label or str(path)
    try:
        mode = Path(path).stat().st_mode
        if stat.S_ISDIR(mode):
            raise IsADirectoryError
        if not stat.S_ISREG(mode):  # a device, FIFO or socket: it may never end
            raise ConfigError(label, "", "is not a regular file, expected a YAML file")
        with open(path, "rb") as f:
            raw = f.read(MAX_YAML_BYTES + 1)  # bounded even if the file grows meanwhile
        if len(raw) > MAX_YAML_BYTES:
            raise ConfigError(label, "", f"larger than {MAX_YAML_BYTES} bytes; refused")
        text = raw.decode("utf-8-sig")
    except FileNotFoundError:
        raise ConfigError(label, "", "file not found") from None
    except IsADirectoryError:
        raise ConfigError(label, "", "is a directory, expected a YAML file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(label, "", f"cannot read: {e.__class__.__name__}") from None
    except ValueError:  # the OS refused the name itself (an embedded NUL byte)
        raise ConfigError(label, "", "is not a valid file path") from None
    return parse_yaml(text, label)


def set_label(item: str) -> str:
    """How errors name a --set item (shortened: it may be huge)."""
    return f"--set {item if len(item) <= 80 else item[:77] + '...'}"


def parse_override(item: str) -> tuple[str, Any]:
    """``a.b.c=value`` -> ("a.b.c", parsed YAML value)."""
    if "=" not in item:
        raise ConfigError(set_label(item), "", "expected key.path=value")
    key, _, raw = item.partition("=")
    key = key.strip()
    if not key or len(key) > 200 or any(not part for part in key.split(".")):
        raise ConfigError(set_label(item), "", "expected key.path=value")
    if key.split(".")[-1] == "name" and raw.strip() and raw.strip()[0] not in "'\"[{":
        # names are text: --set name=007 is the name '007', not YAML's octal 7
        return key, raw.strip()
    value = parse_yaml(raw, set_label(item), key) if raw.strip() else None
    return key, value


def _set_path(data: dict, key: str, value: Any, label: str) -> None:
    parts = key.split(".")
    node = data
    for i, part in enumerate(parts[:-1]):
        nxt = node.get(part)
        if nxt is None:
            nxt = node[part] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(label, ".".join(parts[: i + 1]), "is not a section")
        node = nxt
    node[parts[-1]] = value


def read_sections(
    path: Path,
    allowed: list[str],
    sections: list[str],
    overrides=(),
    unwrap: dict[str, str] | None = None,
) -> tuple[dict, Context]:
    """Read a top-level YAML mapping whose ``sections`` may be paths to section files
    (relative to ``path``), apply ``--set`` overrides and remember where each value came
    from. ``unwrap``: section -> key, for section files that hold ``{key: {...}}``."""
    label = str(path)
    raw = read_yaml(path, label)
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError(label, "", f"expected a mapping at the top level, got {describe(raw)}")
    origins: dict[str, str] = {}
    data: dict[str, Any] = {}
    for key, value in raw.items():
        if key not in allowed:
            close = _close_matches(str(key), allowed)
            hint = f" (did you mean {close}?)" if close else ""
            raise ConfigError(label, str(key), f"unknown key{hint}; allowed: {', '.join(allowed)}")
        if key in sections and isinstance(value, str):
            value, origins[key] = include_section(path.parent, key, value, label, unwrap)
        data[key] = value
    apply_overrides(data, origins, overrides, allowed, sections, unwrap)
    return data, Context(origins, label)


def include_section(
    base: Path, key: str, value: str, label: str, unwrap: dict[str, str] | None = None
) -> tuple[dict, str]:
    """The mapping of section file ``value`` (relative to ``base``) for section ``key``, and
    its origin; ``label`` names who asked (a file or a --set item) in errors."""
    inc = base / value
    if not value.strip() or "\x00" in value or inc.is_dir():  # (a NUL: no path holds one)
        raise ConfigError(
            label, key, f"expected a mapping or the path of a section file, got {describe(value)}"
        )
    try:
        sub = read_yaml(inc, str(inc))
    except ConfigError as e:
        raise ConfigError(label, key, f"section file {e}") from None
    if sub is not None and not isinstance(sub, dict):
        raise ConfigError(str(inc), key, "expected a mapping of keys to values")
    inner = (unwrap or {}).get(key)
    if inner and isinstance(sub, dict) and set(sub) == {inner} and isinstance(sub[inner], dict):
        sub = sub[inner]
    return sub or {}, str(inc)


def apply_overrides(
    data: dict,
    origins: dict[str, str],
    overrides,
    allowed: list[str],
    sections=(),
    unwrap: dict[str, str] | None = None,
) -> None:
    """Apply ``--set key.path=value`` items to ``data`` in place and record each item as the
    origin of its key path (so errors in its value name the ``--set`` item). A whole section
    may be set to the path of a section file (``--set case=configs/cases/case2.yaml``,
    relative to the working directory)."""
    for item in overrides:
        key, value = parse_override(item)
        top = key.split(".")[0]
        if top not in allowed or (top == "name" and "." in key):
            raise ConfigError(
                set_label(item), key, f"unknown section; allowed: {', '.join(allowed)}"
            )
        if key in sections and isinstance(value, str):
            value, origin = include_section(Path("."), key, value, set_label(item), unwrap)
            for k in [k for k in origins if k == key or k.startswith(key + ".")]:
                del origins[k]
            origins[key] = origin
            data[key] = value
            continue
        _set_path(data, key, value, set_label(item))
        origins[key] = set_label(item)
