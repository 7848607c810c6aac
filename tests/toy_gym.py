"""A toy Gymnasium task for the tuning tests: `Match-v0`, ``gymnasium.make("toy_gym:Match-v0")``.

- **Observation**: float32 ``(1,)``, a target ``x`` uniform in ``[-0.8, 0.8]``, new every step.
- **Action**: ``Box([-1, 1]^1)``; **reward** ``-|a - x|`` (the target the action answers).
- **Episode**: ``HORIZON`` steps, ended by truncation only.

A contextual bandit that a policy learns within a couple of thousand env steps when its learning
rate is sane: the greedy return of an untrained PPO policy (``a = tanh(0) = 0``) is about
``-0.4 * HORIZON`` = -4, the optimum 0; with a learning rate of 1e-6 it stays near -4.
Imported by tests only (the tests folder is on `sys.path`; spawned workers inherit it); the
import registers the id, Gymnasium's convention.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

ENV_ID = "Match-v0"
HORIZON = 10  #: steps per episode


class MatchEnv(gym.Env):
    """See the module docstring."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, **kwargs):  # (torchrl's GymEnv passes frameskip=1)
        super().__init__()

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.x = self.np_random.uniform(-0.8, 0.8, (1,)).astype(np.float32)
        return self.x.copy(), {}

    def step(self, action):
        reward = -float(abs(float(np.clip(action, -1, 1)[0]) - float(self.x[0])))
        self.t += 1
        self.x = self.np_random.uniform(-0.8, 0.8, (1,)).astype(np.float32)
        return self.x.copy(), reward, False, self.t >= HORIZON, {}


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=f"{__name__}:MatchEnv")
