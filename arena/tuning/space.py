"""The search space of a study: dotted train-config keys -> ranges (`agents.search`).

An agent declares ranges over its own config fields (``search_space`` on its class); here they
sit under ``agent.`` (``agent.lr``), beside any train-config key a ``--space FILE.toml`` adds
(``frames_per_batch``, ``num_envs``, ``curriculum.stand_steps``, ...). The file's tables mirror a
config file's::

    inherit = true          # start from the agent's ranges (false: from none)

    [agent.lr]              # narrows the agent's range: low and log stay the agent's
    high = 1e-3

    [agent.hidden]
    choices = [[64, 64], [256, 256]]

    [frames_per_batch]      # a train-config key
    choices = [512, 1024, 2048]

A field held at one value is a range of one choice. The names of the study's parameters are the
dotted keys; a choice of lists is stored in the study as its JSON text (Optuna keeps numbers,
strings and booleans only) and decoded back by `SearchSpace.decode`.
"""

from __future__ import annotations

import json
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from agents import codec
from agents.errors import ConfigError
from agents.registry import factory
from agents.search import (
    Choice,
    Float,
    Int,
    Range,
    check_space,
    is_range_table,
    range_from_table,
    range_to_table,
)
from arena.training.config import TrainConfig


def nest(params: Mapping[str, Any]) -> dict[str, Any]:
    """``{"agent.lr": 1e-3, "num_envs": 4}`` -> ``{"agent": {"lr": 1e-3}, "num_envs": 4}``."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        *parents, leaf = key.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def _field_type(key: str, agent_config: type | None) -> Any:
    """The annotation of a dotted train-config key (None where it cannot be told)."""
    parts = key.split(".")
    if parts[0] == "agent":
        if agent_config is None or len(parts) != 2:
            return None
        return typing.get_type_hints(agent_config).get(parts[1])
    cls: Any = TrainConfig
    for part in parts:
        hints = typing.get_type_hints(cls) if isinstance(cls, type) else {}
        if part not in hints:
            return None
        cls = hints[part]
    return cls


def _encode(option: Any) -> Any:
    return json.dumps(list(option)) if isinstance(option, tuple) else option


@dataclass(frozen=True)
class SearchSpace:
    """Ranges by dotted train-config key, in a fixed order (the agent's, then the file's)."""

    ranges: dict[str, Range]

    @classmethod
    def for_agent(cls, algo: str, space_file: str | None = None) -> SearchSpace:
        """The agent's ``search_space`` under ``agent.``, with `space_file`'s ranges on top."""
        agent_cls = factory(algo)
        check_space(agent_cls.search_space, agent_cls.config_class, where=f"agent {algo!r}: ")
        ranges: dict[str, Range] = {f"agent.{k}": r for k, r in agent_cls.search_space.items()}
        if space_file:
            table = codec.read_toml(space_file)
            if not table.pop("inherit", True):
                ranges = {}
            for key, value in _walk(table):
                where = f"{space_file}: {key}"
                ranges[key] = range_from_table(
                    value,
                    base=ranges.get(key),
                    field_type=_field_type(key, agent_cls.config_class),
                    where=where,
                )
        agent_ranges = {k[6:]: r for k, r in ranges.items() if k.startswith("agent.")}
        check_space(agent_ranges, agent_cls.config_class, where=f"agent {algo!r}: ")
        if not ranges:
            raise ConfigError(
                f"agent {algo!r} declares no search space; give ranges with --space FILE.toml"
            )
        return cls(ranges)

    def suggest(self, trial: Any) -> dict[str, Any]:
        """One value per key from an Optuna trial, as config values (tuples for list choices)."""
        out = {}
        for key, r in self.ranges.items():
            if isinstance(r, Float):
                out[key] = trial.suggest_float(key, r.low, r.high, log=r.log)
            elif isinstance(r, Int):
                out[key] = trial.suggest_int(key, r.low, r.high, step=r.step, log=r.log)
            else:
                raw = trial.suggest_categorical(key, [_encode(o) for o in r.options])
                out[key] = self._decode_one(key, raw)
        return out

    def decode(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """A study trial's stored ``params`` as config values."""
        return {key: self._decode_one(key, raw) for key, raw in params.items()}

    def _decode_one(self, key: str, raw: Any) -> Any:
        r = self.ranges.get(key)
        if isinstance(r, Choice):
            for option in r.options:
                if _encode(option) == raw:
                    return option
        if isinstance(raw, str) and raw.startswith("["):  # a list choice of an older space
            return tuple(json.loads(raw))
        return raw

    def check(self, base: TrainConfig) -> None:
        """`ConfigError` unless each range's ends (or each choice) make a valid config."""
        for key, r in self.ranges.items():
            values = r.options if isinstance(r, Choice) else (r.low, r.high)
            for value in values:
                apply(base, {key: value})

    def to_tables(self) -> dict[str, Any]:
        """The ranges as nested plain tables (``{"agent": {"lr": {"low": ...}}}``)."""
        return nest({k: range_to_table(r) for k, r in self.ranges.items()})


def _walk(table: Mapping[str, Any], prefix: str = ""):
    """``(dotted key, range table)`` of a nested table of ranges."""
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if is_range_table(value):
            yield dotted, value
        elif isinstance(value, Mapping):
            yield from _walk(value, f"{dotted}.")
        else:
            raise ConfigError(
                f"search space: {dotted} = {value!r} is not a range; a range is a table of "
                f"low/high (log, step) or choices (one choice holds a field fixed)"
            )


def apply(base: TrainConfig, params: Mapping[str, Any]) -> TrainConfig:
    """`base` with `params` (dotted keys) set; the agent's table is checked against its config
    class, so a bad value fails here and not in a trial."""
    data = codec.merge(base.to_dict(), nest(params))
    cfg = TrainConfig.from_dict(data)
    agent_cls = factory(cfg.algo)
    if agent_cls.config_class is not None:
        codec.from_dict(agent_cls.config_class, cfg.agent, where="agent.")
    return cfg
