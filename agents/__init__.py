"""Learning agents and baselines for arena, generic over observation and action spaces."""

from __future__ import annotations

from agents.base import Agent, Policy, available, describe, make, register
from agents.checkpoint import CheckpointError, load, save

__all__ = [
    "Agent",
    "CheckpointError",
    "Policy",
    "available",
    "describe",
    "load",
    "make",
    "register",
    "save",
]
