"""Learning agents and baselines for arena, generic over observation and action spaces.

The contract an agent meets is `agents.base`; `agents.registry` builds agents by name;
`agents.testing.check_agent` checks one (yours too).
"""

from __future__ import annotations

from agents.base import Agent, FineTunable, OfflineAgent, Policy
from agents.checkpoint import CheckpointError, load, save
from agents.registry import UnknownAgentError, available, describe, make, register

__all__ = [
    "Agent",
    "CheckpointError",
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
