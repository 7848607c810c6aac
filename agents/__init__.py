"""Learning agents and baselines for arena, generic over observation and action spaces.

The contract an agent meets is `agents.base`; `agents.registry` builds agents by name;
`agents.testing.check_agent` checks one (yours too).
"""

from __future__ import annotations

from agents.base import Agent, FineTunable, OfflineAgent, Policy
from agents.errors import ArenaError, CheckpointError, ConfigError
from agents.registry import UnknownAgentError, available, describe, make, register

__all__ = [
    "Agent",
    "ArenaError",
    "CheckpointError",
    "ConfigError",
    "FineTunable",
    "OfflineAgent",
    "Policy",
    "UnknownAgentError",
    "available",
    "describe",
    "load",
    "make",
    "register",
    "save",
]


def __getattr__(name: str):
    # `load`, `save` and most submodules import torch: only on first use, so that
    # `import agents.errors` (the CLI's start) stays light.
    import importlib

    if name in ("load", "save"):
        return getattr(importlib.import_module("agents.checkpoint"), name)
    try:
        return importlib.import_module(f"agents.{name}")
    except ModuleNotFoundError as exc:
        if exc.name != f"agents.{name}":
            raise
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
