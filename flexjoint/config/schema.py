"""The configuration framework: typed, frozen sections validated once at the boundary.

A section is a frozen dataclass whose fields carry validation metadata (:func:`spec`: bounds,
units, per-joint broadcast). :func:`parse_section` turns a plain mapping (from YAML) into
such a dataclass, checking types, bounds and unknown keys; :func:`broadcast` expands per-joint
vectors to n entries. Every problem raises :class:`ConfigError`, whose ``str`` is one line
naming the file (or ``--set`` item), the field path and what is allowed. :class:`Context`
remembers where each value came from (section files, ``--set`` overrides), so an error names
the right origin.

Angles may be written as numbers or as simple expressions of ``pi`` (``pi/4``, ``-pi/2``,
``0.5*pi``).
"""

from __future__ import annotations

import ast
import dataclasses
import math
import operator
import re
import reprlib
import stat
import types
import typing
from dataclasses import field
from pathlib import Path
from typing import Any, Literal, Union

import numpy as np
import yaml

Vec = tuple[float, ...]  # per-joint vector; a scalar in YAML is broadcast to n entries


class ConfigError(Exception):
    """A configuration problem: ``file: field: message`` on one line."""

    def __init__(self, file: str, field_path: str, message: str):
        self.file, self.field, self.message = str(file), field_path, message
        super().__init__(str(self))

    def __str__(self) -> str:  # one line, always
        where = f"{self.file}: {self.field}" if self.field else self.file
        return f"{where}: {self.message}".replace("\n", " ")


# bounds on what is parsed and printed (resource bombs fail fast, with one line)
MAX_YAML_BYTES = 1_000_000  # a config file or --set value larger than this is refused
MAX_YAML_NODES = 100_000  # values after YAML aliases are expanded
MAX_EXPRESSION_CHARS = 200  # an angle expression such as "-pi/2 + 0.1"
INT_LIMIT = 2**63 - 1  # integers must fit a 64-bit signed integer (HDF5 attributes, numpy)
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")
NAME_RULE = "1-100 characters: letters, digits, '_', '-', '.', starting with a letter or digit"


def check_name(value: Any, ctx: Context, path: str) -> str:
    """A name that becomes part of a file name: an identifier (NAME_RULE), never a path."""
    if not isinstance(value, str):
        raise ctx.error(path, f"expected a name, got {describe(value)}")
    if not NAME_PATTERN.fullmatch(value) or ".." in value:
        raise ctx.error(path, f"{describe(value)} is not a valid name: {NAME_RULE}")
    return value


def spec(
    default: Any = dataclasses.MISSING,
    *,
    ge=None,
    gt=None,
    le=None,
    lt=None,
    doc="",
    unit="",
    per_joint=False,
    matrix=False,
    name=False,
    omit_if_none=False,
    factory=None,
) -> Any:
    """A dataclass field with validation metadata: bounds (ge, gt, le, lt), unit and doc for
    messages, ``per_joint`` (a scalar or a list of n values, broadcast to n) and ``matrix``
    (a per-joint field that may also be written as a full n x n matrix), ``name`` (a string
    that becomes part of a file name: :func:`check_name`)."""
    md = dict(
        ge=ge,
        gt=gt,
        le=le,
        lt=lt,
        doc=doc,
        unit=unit,
        per_joint=per_joint,
        matrix=matrix,
        name=name,
        omit_if_none=omit_if_none,
    )
    if factory is not None:
        return field(default_factory=factory, metadata=md)
    return field(default=default, metadata=md)


_BINOPS = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
}


def _eval_expr(s: str) -> float:
    """Evaluate a numeric expression of numbers and ``pi`` with + - * /; nothing else."""

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if (
            isinstance(node, ast.Constant)
            and isinstance(node.value, (int, float))
            and not isinstance(node.value, bool)
        ):
            return float(node.value)
        if isinstance(node, ast.Name) and node.id == "pi":
            return math.pi
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            v = ev(node.operand)
            return -v if isinstance(node.op, ast.USub) else v
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            return _BINOPS[type(node.op)](ev(node.left), ev(node.right))
        raise ValueError(s)

    if len(s) > MAX_EXPRESSION_CHARS:
        raise ValueError(s)
    try:
        return ev(ast.parse(s.strip(), mode="eval"))
    except (RecursionError, MemoryError):
        raise ValueError(s) from None


class Context:
    def __init__(self, origins: dict[str, str], default_file: str):
        self.origins, self.default_file = origins, default_file

    def file_for(self, path: str) -> str:
        best, best_len = self.default_file, -1
        for prefix, f in self.origins.items():
            inside = path == prefix or path.startswith((prefix + ".", prefix + "["))
            if inside and len(prefix) > best_len:
                best, best_len = f, len(prefix)
        return best

    def error(self, path: str, msg: str, other: str | None = None) -> ConfigError:
        """An error at ``path``; ``other`` names a second field involved (cross-field check),
        whose origin is added when it comes from another file or a --set item."""
        if other is not None and self.file_for(other) != self.file_for(path):
            msg = f"{msg} [{other} from {self.file_for(other)}]"
        return ConfigError(self.file_for(path), path, msg)


_short = reprlib.Repr()
_short.maxstring, _short.maxother, _short.maxlevel = 60, 60, 3
_short.maxlist = _short.maxtuple = _short.maxdict = 6


def describe(v: Any) -> str:
    """A short repr of a value for a message: bounded in time and length, whatever v is."""
    r = _short.repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _as_float(v: Any, ctx: Context, path: str) -> float:
    if isinstance(v, bool):
        raise ctx.error(path, f"expected a number, got {describe(v)}")
    if isinstance(v, (int, float)):
        try:
            x = float(v)
        except OverflowError:
            raise ctx.error(path, f"number out of range, got {describe(v)}") from None
    elif isinstance(v, str):
        try:
            x = _eval_expr(v)
        except (ValueError, SyntaxError, ZeroDivisionError, TypeError):
            raise ctx.error(
                path, f"expected a number (or an expression of pi such as pi/4), got {describe(v)}"
            ) from None
    else:
        raise ctx.error(path, f"expected a number, got {describe(v)}")
    if not math.isfinite(x):
        raise ctx.error(path, f"expected a finite number, got {describe(v)}")
    return x


def _check_bounds(x: float, md: dict, ctx: Context, path: str, unit: str = "") -> None:
    u = f" {unit}" if unit else ""
    for key, op, word in (
        ("ge", operator.ge, ">="),
        ("gt", operator.gt, ">"),
        ("le", operator.le, "<="),
        ("lt", operator.lt, "<"),
    ):
        b = md.get(key)
        if b is not None and not op(x, b):
            raise ctx.error(path, f"must be {word} {b:g}{u}, got {x:g}")


def _parse_value(tp: Any, v: Any, md: dict, ctx: Context, path: str) -> Any:
    origin = typing.get_origin(tp)
    if origin is Union or origin is types.UnionType:  # X | None, or a section-or-value
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if v is None and len(args) < len(typing.get_args(tp)):
            return None
        sections = [a for a in args if dataclasses.is_dataclass(a)]
        values = [a for a in args if not dataclasses.is_dataclass(a)]
        if sections and (isinstance(v, dict) or not values):
            return _parse_value(sections[0], v, md, ctx, path)
        return _parse_value(values[0], v, md, ctx, path)
    if origin is Literal:
        allowed = typing.get_args(tp)
        if v not in allowed:
            raise ctx.error(
                path, f"must be one of {', '.join(map(str, allowed))}; got {describe(v)}"
            )
        return v
    if dataclasses.is_dataclass(tp):
        if v is None:
            v = {}
        return parse_section(typing.cast(type, tp), v, ctx, path)
    if tp is bool:
        if not isinstance(v, bool):
            raise ctx.error(path, f"expected true or false, got {describe(v)}")
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, float) and v.is_integer() and abs(v) <= INT_LIMIT:
                v = int(v)
            else:
                raise ctx.error(path, f"expected an integer, got {describe(v)}")
        if abs(v) > INT_LIMIT:
            raise ctx.error(path, f"integer out of range (|value| <= 2^63 - 1), got {describe(v)}")
        _check_bounds(v, md, ctx, path, md.get("unit", ""))
        return v
    if tp is float:
        x = _as_float(v, ctx, path)
        _check_bounds(x, md, ctx, path, md.get("unit", ""))
        return x
    if tp is str:
        if md.get("name"):
            return check_name(v, ctx, path)
        if not isinstance(v, str):
            raise ctx.error(path, f"expected a string, got {describe(v)}")
        if "\x00" in v:
            raise ctx.error(path, "a string may not contain a NUL character")
        return v
    if tp is Vec or tp is tuple or origin is tuple:
        return _parse_array(v, md, ctx, path)
    raise TypeError(f"unsupported config type {tp!r} at {path}")  # programming error


def _parse_array(v: Any, md: dict, ctx: Context, path: str) -> tuple:
    """A scalar, a list of numbers or a list of lists of numbers -> nested tuple of floats."""
    if isinstance(v, (list, tuple)):
        if len(v) == 0:
            raise ctx.error(path, "expected a number or a non-empty list of numbers, got []")
        if all(isinstance(r, (list, tuple)) for r in v):
            rows = tuple(
                tuple(_as_float(x, ctx, f"{path}[{i}][{j}]") for j, x in enumerate(r))
                for i, r in enumerate(v)
            )
            if len({len(r) for r in rows}) != 1:
                raise ctx.error(path, "matrix rows must all have the same length")
            for r in rows:
                for x in r:
                    _check_bounds(x, md, ctx, path, md.get("unit", ""))
            return rows
        out = tuple(_as_float(x, ctx, f"{path}[{i}]") for i, x in enumerate(v))
    else:
        out = (_as_float(v, ctx, path),)
    for x in out:
        _check_bounds(x, md, ctx, path, md.get("unit", ""))
    return out


def parse_section(cls: type, data: Any, ctx: Context, path: str) -> Any:
    if not isinstance(data, dict):
        raise ctx.error(
            path or "(top level)", f"expected a mapping of keys to values, got {describe(data)}"
        )
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            sub = f"{path}.{key}" if path else str(key)
            close = _close_matches(str(key), list(fields))
            hint = f" (did you mean {close}?)" if close else ""
            raise ctx.error(sub, f"unknown key{hint}; allowed: {', '.join(fields)}")
    kwargs = {}
    for name, f in fields.items():
        sub = f"{path}.{name}" if path else name
        if name in data:
            kwargs[name] = _parse_value(hints[name], data[name], dict(f.metadata), ctx, sub)
        elif (
            dataclasses.is_dataclass(hints[name])
            and f.default is dataclasses.MISSING
            and f.default_factory is dataclasses.MISSING
        ):
            raise ctx.error(sub, "missing required section")
    return cls(**kwargs)


def _close_matches(key: str, options: list[str]) -> str:
    import difflib

    m = difflib.get_close_matches(key, options, n=1, cutoff=0.6)
    return m[0] if m else ""


def broadcast(cfg_obj: Any, n: int, ctx: Context, path: str) -> Any:
    """Broadcast per-joint vectors to length n, recursively; wrong lengths are errors."""
    changes = {}
    for f in dataclasses.fields(cfg_obj):
        v = getattr(cfg_obj, f.name)
        sub = f"{path}.{f.name}" if path else f.name
        if dataclasses.is_dataclass(v):
            changes[f.name] = broadcast(v, n, ctx, sub)
        elif f.metadata.get("per_joint") and isinstance(v, (int, float)):
            changes[f.name] = (float(v),) * n
        elif f.metadata.get("per_joint") and isinstance(v, tuple):
            if any(isinstance(x, tuple) for x in v):
                if f.metadata.get("matrix"):
                    continue  # a full matrix, checked where it is used

                raise ctx.error(sub, f"expected a number or a list of {n} numbers")
            if len(v) == 1:
                changes[f.name] = v * n
            elif len(v) != n:
                raise ctx.error(
                    sub,
                    f"expected {'1 value' if n == 1 else f'1 or {n} values'} (n_links = {n}), "
                    f"got {len(v)}",
                )
    return dataclasses.replace(cfg_obj, **changes) if changes else cfg_obj


def weight_matrix(
    value: tuple, dim: int, ctx: Context | None = None, path: str = "", definite: bool = False
) -> np.ndarray:
    """Diagonal (dim,) or full (dim, dim) weight -> symmetric PSD (PD if definite) matrix."""

    def err(msg):
        if ctx is None:
            raise ValueError(f"{path}: {msg}")
        raise ctx.error(path, msg)

    if len(value) and isinstance(value[0], tuple):
        W = np.array(value, dtype=float)
        if W.shape != (dim, dim):
            err(
                f"expected a {dim} x {dim} matrix or a diagonal of {dim}, got shape "
                f"{W.shape[0]} x {W.shape[1]}"
            )
        if not np.allclose(W, W.T, rtol=0, atol=1e-12 * max(1.0, np.abs(W).max())):
            err("matrix must be symmetric")
    else:
        if len(value) != dim:
            err(
                f"expected a diagonal of {dim} values or a {dim} x {dim} matrix, "
                f"got {len(value)} values"
            )
        W = np.diag(np.array(value, dtype=float))
    eig = np.linalg.eigvalsh(W)
    scale = max(1.0, float(np.abs(eig).max()))
    if definite and eig.min() <= 1e-12 * scale:
        err(f"matrix must be positive definite (smallest eigenvalue {eig.min():.3g})")
    if eig.min() < -1e-12 * scale:
        err(f"matrix must be positive semidefinite (smallest eigenvalue {eig.min():.3g})")
    return W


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


def plain(obj: Any) -> Any:
    """Dataclass -> plain dict/list structure for YAML (fields marked ``omit_if_none`` are
    left out while None: parameters another law would take)."""
    if dataclasses.is_dataclass(obj):
        return {
            f.name: plain(getattr(obj, f.name))
            for f in dataclasses.fields(obj)
            if not (f.metadata.get("omit_if_none") and getattr(obj, f.name) is None)
        }
    if isinstance(obj, tuple):
        return [plain(x) for x in obj]
    return obj
