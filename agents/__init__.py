"""Learning agents and baselines for arena, generic over observation and action spaces."""

from __future__ import annotations

from agents.base import Agent, Policy, available, describe, make, register

__all__ = ["Agent", "Policy", "available", "describe", "make", "register"]
