"""Frozen dataclasses <-> TOML tables, generically, from the fields' types and defaults.

A table is read over a default instance: every key must name a field (an unknown key is refused
with its dotted path and the closest field name), every value must have the field's type
(int, float (an int is accepted), bool, str, an enum by value, a fixed or variable tuple as an
array, `X | None` with the string "none" for None, a nested dataclass as a sub-table), and the
dataclass is then built, so its own checks run too. `render` writes an instance back as TOML,
one commented line per field; fields typed `Any` are object slots wired by code, not settings,
and are neither read nor written.
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import enum
import inspect
import io
import json
import math
import re
import textwrap
import tokenize
import types
import typing
from collections.abc import Mapping
from functools import cache
from typing import Any

from visnav.errors import VisnavError

NONE_VALUE = "none"
"""The TOML value of None for an optional (`X | None`, X not str) field: TOML has no null."""


class ConfigError(VisnavError, ValueError):
    """The configuration file or an override is malformed; the message names the key."""


def _optional_inner(tp: Any) -> Any | None:
    """X for `X | None` / `Optional[X]`, else None."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0]
    return None


def type_name(tp: Any) -> str:
    """How a field's type is described in messages and comments."""
    inner = _optional_inner(tp)
    if inner is not None:
        return f"{type_name(inner)} or \"{NONE_VALUE}\"" if inner is not str else "str (optional)"
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return "one of " + ", ".join(json.dumps(e.value) for e in tp)
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"array of {type_name(args[0])}"
        if args and all(a == args[0] for a in args):
            return f"array of {len(args)} {type_name(args[0])}"
        return "array [" + ", ".join(type_name(a) for a in args) + "]"
    if dataclasses.is_dataclass(tp):
        return "table"
    return getattr(tp, "__name__", str(tp))


def _toml_kind(v: Any) -> str:
    return {bool: "bool", int: "int", float: "float", str: "str", list: "array", dict: "table"}.get(
        type(v), type(v).__name__)


def _wrong(path: str, tp: Any, v: Any) -> ConfigError:
    return ConfigError(f"{path}: expected {type_name(tp)}, got {_toml_kind(v)} {v!r}")


def settable(tp: Any) -> bool:
    """Whether a field of type `tp` can be read from / written to TOML."""
    inner = _optional_inner(tp)
    if inner is not None:
        return settable(inner)
    if tp in (bool, int, float, str) or dataclasses.is_dataclass(tp):
        return True
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return True
    if typing.get_origin(tp) is tuple:
        return all(a is Ellipsis or settable(a) for a in typing.get_args(tp))
    return False


def convert(path: str, tp: Any, v: Any) -> Any:
    """A TOML value -> the Python value of a (non-dataclass) field of type `tp`; ConfigError if it is not one."""
    inner = _optional_inner(tp)
    if inner is not None:
        if v == NONE_VALUE and inner is not str:
            return None
        try:
            return convert(path, inner, v)
        except ConfigError:
            raise _wrong(path, tp, v) from None
    if tp is bool:
        if not isinstance(v, bool):
            raise _wrong(path, tp, v)
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise _wrong(path, tp, v)
        return v
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _wrong(path, tp, v)
        return float(v)
    if tp is str:
        if not isinstance(v, str):
            raise _wrong(path, tp, v)
        return v
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        for e in tp:
            if type(e.value) is type(v) and e.value == v:
                return e
        raise _wrong(path, tp, v)
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if not isinstance(v, list):
            raise _wrong(path, tp, v)
        if len(args) == 2 and args[1] is Ellipsis:
            item_types = [args[0]] * len(v)
        else:
            if len(v) != len(args):
                raise ConfigError(f"{path}: expected {type_name(tp)}, got {len(v)} items")
            item_types = list(args)
        return tuple(convert(f"{path}[{i}]", t, x) for i, (t, x) in enumerate(zip(item_types, v, strict=True)))
    raise ConfigError(f"{path}: not settable from a config file (type {type_name(tp)})")


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _unknown(path: str, key: str, known: list[str]) -> ConfigError:
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.6) or [n for n in known if key in n][:1]
    hint = f"did you mean {close[0]}?" if close else "known here: " + ", ".join(known)
    return ConfigError(f"unknown key {_join(path, key)} ({hint})")


def from_table(cls: type, table: Mapping[str, Any], path: str = "", base: Any = None) -> Any:
    """An instance of dataclass `cls`: `base` (default: `cls()`) with the values of `table` applied."""
    if base is None:
        base = cls()
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    known = [n for n in fields if settable(hints[n])]
    changes: dict[str, Any] = {}
    for key, v in table.items():
        if key not in fields:
            raise _unknown(path, key, known)
        tp, key_path = hints[key], _join(path, key)
        if dataclasses.is_dataclass(tp):
            if not isinstance(v, dict):
                raise ConfigError(f"{key_path}: expected a table [{key_path}], got {_toml_kind(v)} {v!r}")
            changes[key] = from_table(tp, v, key_path, getattr(base, key))
        elif isinstance(v, dict):
            raise ConfigError(f"{key_path}: expected {type_name(tp)}, got a table")
        else:
            changes[key] = convert(key_path, tp, v)
    if not changes:
        return base
    try:
        return dataclasses.replace(base, **changes)
    except (VisnavError, ValueError, TypeError, RuntimeError) as e:  # the dataclass's own checks
        raise ConfigError(f"{path or cls.__name__}: {e}") from None


# ------------------------------------------------------------------------------ rendering
def _toml_value(v: Any) -> str:
    if isinstance(v, enum.Enum):
        v = v.value
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ConfigError(f"cannot write {type(v).__name__} {v!r} as TOML")


_DOC_LINE = re.compile(r"^(\s*)([A-Za-z_][\w*]*(?:\s*(?:,|/|and)\s*[A-Za-z_][\w*]*)*)\s*:\s+(\S.*)$")
_HISTORY = re.compile(r"\s*\((?=[^()]*\bsession\b)[^()]*\)")
MAX_DOC_CHARS = 110


def _first_sentence(text: str) -> str:
    line = _HISTORY.sub("", " ".join(text.strip().split("\n\n")[0].split()))
    m = re.search(r"(?<=[a-z0-9)`])\.(\s|$)", line)
    line = line[: m.start() + 1] if m else line
    if len(line) > MAX_DOC_CHARS:
        line = line[:MAX_DOC_CHARS].rsplit(" ", 1)[0] + " ..."
    return line


def _docstring_entries(doc: str) -> list[tuple[str, str]]:
    """(names, text) of the `name: text` entries of a class docstring, with their continuation lines."""
    entries: list[tuple[str, str, int]] = []
    for line in doc.splitlines():
        m = _DOC_LINE.match(line)
        indent = len(line) - len(line.lstrip())
        if m:
            entries.append((m.group(2), m.group(3), len(m.group(1))))
        elif entries and line.strip() and indent > entries[-1][2]:
            names, text, ind = entries[-1]
            entries[-1] = (names, f"{text} {line.strip()}", ind)
        elif entries and not line.strip():
            entries.append(("", "", 10**6))  # a blank line ends the entry
    return [(n, t) for n, t, _ in entries if n]


@cache
def field_docs(cls: type) -> dict[str, str]:
    """One line of documentation per field of `cls`, from (in this order) the attribute docstring under
    the field, the comment at the end of its line, or a `name: text` entry of the class docstring."""
    docs: dict[str, str] = {}
    names = [f.name for f in dataclasses.fields(cls)]
    for group, text in _docstring_entries(cls.__doc__ or ""):
        for pat in re.split(r"\s*(?:,|/|\band\b)\s*", group):
            for n in names:
                if n not in docs and (n == pat or (pat.endswith("*") and n.startswith(pat[:-1]))):
                    docs[n] = _first_sentence(text)
    try:
        src = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return docs
    body = ast.parse(src).body[0].body  # type: ignore[attr-defined]
    comments = {tok.start[0]: tok.string.lstrip("#").strip()
                for tok in tokenize.generate_tokens(io.StringIO(src).readline) if tok.type == tokenize.COMMENT}
    for stmt, nxt in zip(body, body[1:] + [None], strict=True):
        if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)):
            continue
        name = stmt.target.id
        if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
            docs[name] = _first_sentence(nxt.value.value)
        elif stmt.lineno in comments and comments[stmt.lineno] and not comments[stmt.lineno].startswith("type:"):
            docs[name] = comments[stmt.lineno]
    return docs


def render(obj: Any, path: str) -> list[str]:
    """`obj` (a dataclass instance) as TOML lines under table `path`: its settable values, each after a
    comment with its type and documentation, then its nested dataclasses as sub-tables. A None value
    is written as a comment (TOML has no null; absent means the default)."""
    cls = type(obj)
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    scalars: list[str] = []
    tables: list[str] = []
    for f in dataclasses.fields(cls):
        tp, v = hints[f.name], getattr(obj, f.name)
        if not f.init or not settable(tp):
            continue
        if dataclasses.is_dataclass(tp):
            tables += render(v, _join(path, f.name))
            continue
        doc = docs.get(f.name, "")
        scalars.append(f"# {type_name(tp)}{'. ' + doc if doc else ''}")
        if v is not None:
            scalars.append(f"{f.name} = {_toml_value(v)}")
        elif f.default is not None and _optional_inner(tp) is not str:
            scalars.append(f"{f.name} = {_toml_value(NONE_VALUE)}")
        else:
            scalars.append(f"# {f.name} is unset by default")
    head = ["", f"[{path}]"] if scalars and path else [""] if scalars else []
    return head + scalars + tables
