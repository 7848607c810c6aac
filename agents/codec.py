"""One config codec: frozen dataclasses <-> plain data (dicts, TOML files, ``--set`` overrides).

Every config in arena goes through here: the train config and its sections, agent configs (also
when a checkpoint is loaded), the env config, tournament and eval options. Types are coerced once,
from the dataclass's annotations: an ``int`` where a ``float`` field is declared becomes a float
(TOML and ``--set`` write ``-3``), a list becomes a tuple for a ``tuple[...]`` field, a table
becomes the nested dataclass. Anything else that does not fit, and every unknown key, raises
`ConfigError` naming the dotted key, what was expected and what was given.

    >>> cfg = from_dict(PPOConfig, merge(read_toml("a.toml"), parse_overrides(["lr=1e-4"])))
    >>> to_toml(to_dict(cfg))
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from functools import cache
from pathlib import Path
from typing import Any, Literal, TypeVar, Union

from agents.errors import ConfigError

T = TypeVar("T")


@cache
def _field_types(cls: type) -> dict[str, Any]:
    """``{field name: resolved annotation}`` of a dataclass (string annotations resolved)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init}


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def coerce(value: Any, tp: Any, where: str) -> Any:
    """`value` as the annotation `tp` describes, or `ConfigError` naming `where`."""
    if tp is Any:
        return value
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for option in (a for a in args if a is not type(None)):
            try:
                return coerce(value, option, where)
            except ConfigError:
                continue
        expected = " or ".join(_type_name(a) for a in args)
        raise ConfigError(f"{where}: expected {expected}, got {value!r}")
    if origin is Literal:
        if value in args:
            return value
        raise ConfigError(f"{where}: expected one of {list(args)}, got {value!r}")
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if isinstance(value, tp):
            return value
        if isinstance(value, Mapping):
            return from_dict(tp, value, where=f"{where}.")
        raise ConfigError(f"{where}: expected a table of {tp.__name__} fields, got {value!r}")
    if origin is tuple:
        if not isinstance(value, Sequence) or isinstance(value, str):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} values, got {value!r}")
        if not args:
            return tuple(value)
        pairs = enumerate(zip(value, args, strict=True))
        return tuple(coerce(v, a, f"{where}[{i}]") for i, (v, a) in pairs)
    if origin is list:
        if not isinstance(value, Sequence) or isinstance(value, str):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        return [coerce(v, args[0], f"{where}[{i}]") if args else v for i, v in enumerate(value)]
    if origin in (dict, Mapping) or tp in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return dict(value)
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    elif tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
    elif isinstance(tp, type) and isinstance(value, tp):
        return value
    raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")


def from_dict(cls: type[T], data: Mapping[str, Any], *, where: str = "") -> T:
    """Build the dataclass `cls` from nested plain data; unknown keys and values of the wrong
    type raise `ConfigError` (``where`` prefixes the key names in messages, e.g. ``"agent."``).
    A `ValueError` from the dataclass's own checks becomes a `ConfigError` too."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where.rstrip('.') or cls.__name__}: expected a table, got {data!r}")
    fields = _field_types(cls)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown config key(s) {[where + str(k) for k in unknown]}; "
            f"valid{' under ' + where.rstrip('.') if where else ''}: {sorted(fields)}"
        )
    values = {k: coerce(v, fields[k], f"{where}{k}") for k, v in data.items()}
    try:
        return cls(**values)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where.rstrip('.') or cls.__name__}: {exc}") from None


def to_dict(config: Any) -> dict[str, Any]:
    """A dataclass instance as nested plain data (tuples stay tuples; `to_toml` writes lists)."""
    return dataclasses.asdict(config)


def parse_overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """``["pool.window=5", "agent.lr=1e-4", "algo=sac"]`` -> nested dict. Values are parsed as
    TOML (``5``, ``1e-4``, ``[64, 64]``, ``true``), else kept as strings (``algo=sac``). An
    empty value (``opponent=``) is None: it clears an optional field (TOML has no null), and
    a field that cannot be None says so."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set expects key=value, got {pair!r}")
        value: Any
        if not raw.strip():
            value = None
        else:
            try:
                value = tomllib.loads(f"v = {raw}")["v"]
            except tomllib.TOMLDecodeError:
                value = raw
        node = out
        *parents, leaf = key.strip().split(".")
        for p in parents:
            child = node.setdefault(p, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {pair!r}: {p!r} is set to a value and a table at once")
            node = child
        node[leaf] = value
    return out


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Recursive dict merge (`over` wins). An empty table in `over` replaces the one in `base`
    (``--set 'teacher_hold={}'`` clears a table-valued field; dotted keys never make one)."""
    out = dict(base)
    for k, v in over.items():
        nested = isinstance(v, Mapping) and v and isinstance(out.get(k), dict)
        out[k] = merge(out[k], v) if nested else v
    return out


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file as a dict; `ConfigError` naming the file if it cannot be read or parsed."""
    try:
        return tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"cannot read config file {path}: {exc}") from None


def to_toml(d: Mapping[str, Any]) -> str:
    """A TOML document for nested dicts of primitives and lists (None values are left out)."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(float(v)) if isinstance(v, float) and not math.isfinite(v) else repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list | tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, Mapping):
            return "{" + ", ".join(f"{k} = {value(x)}" for k, x in v.items() if x is not None) + "}"
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    lines: list[str] = []
    tables: list[tuple[str, Mapping]] = []
    for k, v in d.items():
        if isinstance(v, Mapping):
            tables.append((k, v))
        elif v is not None:
            lines.append(f"{k} = {value(v)}")
    for name, table in tables:
        lines.append(f"\n[{name}]")
        for k, v in table.items():
            if v is not None:
                lines.append(f"{k} = {value(v)}")
    return "\n".join(lines) + "\n"
