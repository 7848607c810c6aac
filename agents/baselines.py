"""Baselines that anchor the ratings: `random` (uniform actions) and `still` (zero action)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import Agent, Observation, Policy


def _batch_size(obs: Observation) -> int:
    if isinstance(obs, dict):
        return len(next(iter(obs.values())))
    return len(obs)


class RandomPolicy(Policy):
    """Uniform random actions in [-1, 1], from a seeded generator."""

    def __init__(self, observation_space: gym.Space, action_space: gym.spaces.Box, seed: int = 0):
        self.observation_space = observation_space
        self.action_space = action_space
        self.rng = np.random.default_rng(seed)

    def act(self, obs, state=None, *, reward=None, explore=False) -> tuple[np.ndarray, Any]:
        shape = (_batch_size(obs), *self.action_space.shape)
        return self.rng.uniform(-1.0, 1.0, size=shape).astype(np.float32), state


class StillPolicy(Policy):
    """Always the zero action (servos hold their neutral pose)."""

    def __init__(self, observation_space: gym.Space, action_space: gym.spaces.Box):
        self.observation_space = observation_space
        self.action_space = action_space

    def act(self, obs, state=None, *, reward=None, explore=False) -> tuple[np.ndarray, Any]:
        shape = (_batch_size(obs), *self.action_space.shape)
        return np.zeros(shape, dtype=np.float32), state


class RandomAgent(Agent):
    """Does not learn; acts uniformly at random."""

    name = "random"
    description = "Uniform random actions in [-1, 1]; a rating anchor."
    kind = "none"

    def policy(self) -> Policy:
        return RandomPolicy(self.observation_space, self.action_space, self.seed)


class StillAgent(Agent):
    """Does not learn; holds the zero action."""

    name = "still"
    description = "Zero action every step; a rating anchor."
    kind = "none"

    def policy(self) -> Policy:
        return StillPolicy(self.observation_space, self.action_space)
