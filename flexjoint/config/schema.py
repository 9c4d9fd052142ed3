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
import types
import typing
from dataclasses import field
from typing import Any, Literal, Union

import numpy as np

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
