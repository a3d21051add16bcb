"""Settings dataclasses as the one source of their settings: each field's docstring (the string literal under it)
is its help in the CLI and its description in the add-on; dicts read from JSON become the dataclasses again."""
from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import textwrap
import typing

from .errors import ConfigError


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """{field name: its docstring, whitespace collapsed} of a dataclass (fields without one are left out)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for stmt, after in zip(body, body[1:]):
        if (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name) and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str)):
            docs[stmt.target.id] = " ".join(after.value.value.split())
    return docs


@functools.cache
def field_types(cls: type) -> dict[str, type]:
    """{field name: its type} of a dataclass, ``X | None`` reduced to X."""
    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        out[f.name] = args[0] if type(None) in typing.get_args(kind) and len(args) == 1 else kind
    return out


def from_dict(cls: type, data, where: str = ""):
    """The dataclass ``cls`` from a JSON object: missing fields take their defaults, nested dataclasses and tuples
    are rebuilt; an unknown field or a value of the wrong type is a ``ConfigError`` naming it (``where.field``,
    ``where`` the dotted path of ``data`` itself)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where or 'the settings'} must be an object of settings, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where or 'the settings'}: unknown setting{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} "
                          f"(known: {', '.join(fields)})")
    types = field_types(cls)
    values = {}
    for name, value in data.items():
        kind, here = types[name], f"{where}.{name}" if where else name
        if dataclasses.is_dataclass(kind):
            values[name] = from_dict(kind, value, here)
        elif value is None or kind is typing.Any:
            values[name] = value
        elif typing.get_origin(kind) is tuple:
            if not isinstance(value, (list, tuple)) or not all(_is_number(v) for v in value):
                raise ConfigError(f"{here} must be a list of numbers, got {value!r}")
            values[name] = tuple(float(v) for v in value)
        elif kind is float and _is_number(value):
            values[name] = float(value)
        elif isinstance(value, kind) and not (kind is int and isinstance(value, bool)):
            values[name] = value
        else:
            raise ConfigError(f"{here} must be {kind.__name__}, got {value!r}")
    return cls(**values)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)
