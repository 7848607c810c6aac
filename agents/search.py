"""Hyper-parameter ranges: what an agent declares as its ``search_space`` (`agents.base.Agent`).

A search space maps config field names to ranges, as plain, picklable data (no tuner imported
here: `arena tune` turns the ranges into Optuna suggestions):

    search_space = MappingProxyType({
        "lr": Float(1e-5, 3e-3, log=True),     # a float, uniform or log-uniform
        "epochs": Int(1, 20),                  # an integer (``step``, ``log`` optional)
        "hidden": Choice(((64, 64), (256, 256))),  # one of a few values (any config value)
    })

The same ranges in a TOML file (``arena tune --space FILE.toml``) are tables with the keys below
(``low``/``high``/``log``/``step`` or ``choices``); `range_from_table` and `range_to_table`
translate. `check_space` holds a space against a config class: every key a field, every range
the field's type.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Union

from agents.errors import ConfigError


@dataclass(frozen=True)
class Float:
    """A float in ``[low, high]``, log-uniform when ``log`` (then ``low > 0``)."""

    low: float
    high: float
    log: bool = False

    def __post_init__(self):
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise ConfigError(f"Float range needs finite low < high, got [{self.low}, {self.high}]")
        if self.log and self.low <= 0:
            raise ConfigError(f"a log range needs low > 0, got {self.low}")

    def contains(self, value: Any) -> bool:
        return isinstance(value, int | float) and self.low <= value <= self.high


@dataclass(frozen=True)
class Int:
    """An integer in ``[low, high]`` on a grid of ``step``; log-uniform when ``log``."""

    low: int
    high: int
    log: bool = False
    step: int = 1

    def __post_init__(self):
        if not self.low < self.high:
            raise ConfigError(f"Int range needs low < high, got [{self.low}, {self.high}]")
        if self.step < 1 or (self.log and self.step != 1):
            raise ConfigError(f"Int range: step must be >= 1 (1 with log), got {self.step}")
        if self.log and self.low < 1:
            raise ConfigError(f"a log range needs low >= 1, got {self.low}")

    def contains(self, value: Any) -> bool:
        return isinstance(value, int) and self.low <= value <= self.high


@dataclass(frozen=True)
class Choice:
    """One of ``options`` (numbers, strings, booleans, None or tuples of them)."""

    options: tuple[Any, ...]

    def __post_init__(self):
        if not self.options:
            raise ConfigError("Choice needs at least one option")
        object.__setattr__(self, "options", tuple(_freeze(o) for o in self.options))

    def contains(self, value: Any) -> bool:
        return _freeze(value) in self.options


Range = Float | Int | Choice
RANGE_KEYS = frozenset({"low", "high", "log", "step", "choices"})


def _freeze(value: Any) -> Any:
    """Lists (TOML's, JSON's) as tuples, as config fields hold them."""
    return tuple(_freeze(v) for v in value) if isinstance(value, list | tuple) else value


def is_range_table(value: Any) -> bool:
    """Whether a TOML value is a range table (has ``low``, ``high`` or ``choices``)."""
    return isinstance(value, Mapping) and bool({"low", "high", "choices"} & set(value))


def range_from_table(
    table: Mapping[str, Any], *, base: Range | None = None, field_type: Any = None, where: str = ""
) -> Range:
    """A range from its TOML table. Keys left out keep `base`'s values (a file that only says
    ``high = 1e-3`` narrows the agent's own range). ``low``/``high`` make an `Int` for an int
    field (or, with no field type, when both are integers), else a `Float`."""
    unknown = sorted(set(table) - RANGE_KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown range key(s) {unknown}; valid: {sorted(RANGE_KEYS)}")
    if "choices" in table:
        if set(table) != {"choices"} or not isinstance(table["choices"], list):
            raise ConfigError(f"{where}: a choice is `choices = [...]` alone")
        return Choice(tuple(table["choices"]))
    old = dataclasses.asdict(base) if isinstance(base, Float | Int) else {}
    merged = {**old, **table}
    if "low" not in merged or "high" not in merged:
        raise ConfigError(f"{where}: a range needs low and high (or choices)")
    ints = all(type(merged[k]) is int for k in ("low", "high"))
    if isinstance(base, Float | Int):  # the agent's own range says which
        as_int = isinstance(base, Int)
    elif field_type is not None:
        as_int = _is_int(field_type)
    else:
        as_int = ints
    try:
        if as_int:
            if not ints:
                raise ConfigError(f"{where}: an integer field takes integer low and high")
            return Int(**{k: merged[k] for k in ("low", "high", "log", "step") if k in merged})
        if "step" in table:
            raise ConfigError(f"{where}: step is for integer ranges")
        return Float(float(merged["low"]), float(merged["high"]), bool(merged.get("log", False)))
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def range_to_table(r: Range) -> dict[str, Any]:
    """The TOML/JSON table of a range (inverse of `range_from_table`)."""
    if isinstance(r, Choice):
        return {"choices": [list(o) if isinstance(o, tuple) else o for o in r.options]}
    return dataclasses.asdict(r)


def _is_int(tp: Any) -> bool:
    """An ``int`` (or ``int | None``) field, not one that takes floats."""
    args = typing.get_args(tp) if typing.get_origin(tp) in (Union, types.UnionType) else (tp,)
    return int in args and float not in args


def _accepts(tp: Any, r: Range) -> bool:
    options = [tp]
    if typing.get_origin(tp) in (Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
    if isinstance(r, Float):
        return float in options
    if isinstance(r, Int):
        return int in options
    return True  # choices are checked value by value (`check_space` builds each)


def check_space(space: Mapping[str, Any], config_class: type | None, where: str = "") -> None:
    """`ConfigError` unless every key of `space` is a field of `config_class` and every range
    fits the field's type (each option of a `Choice` builds a valid config)."""
    if not space:
        return
    if config_class is None:
        raise ConfigError(f"{where}search space given for an agent without a config")
    from agents import codec

    hints = typing.get_type_hints(config_class)
    fields = {f.name for f in dataclasses.fields(config_class)}
    for key, r in space.items():
        if key not in fields:
            raise ConfigError(f"{where}search space: {key!r} is not a config field")
        if not isinstance(r, Float | Int | Choice):
            raise ConfigError(f"{where}search space: {key!r} is a {type(r).__name__}, not a range")
        if not _accepts(hints[key], r):
            raise ConfigError(
                f"{where}search space: {key!r} is a {type(r).__name__} range "
                f"for a field of type {hints[key]}"
            )
        if isinstance(r, Choice):
            for option in r.options:
                codec.from_dict(config_class, {key: option}, where=where)
