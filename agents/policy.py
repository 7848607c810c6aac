"""`ModulePolicy`: the numpy face of an agent's tensordict modules, for matches and evaluation.

A torchrl agent acts through tensordict modules that read ``"observation"`` and write
``"action"``; `ModulePolicy` wraps two of them (one greedy, one exploring) behind the numpy
`Policy` contract of `agents.base`. It holds the modules themselves, so it shares the agent's
weights: a policy taken before training acts with the trained weights afterwards.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from agents.base import Observation, Policy
from agents.nets import obs_to_torch


class ModulePolicy(Policy):
    """Acts with `greedy_module` (or `explore_module` when ``explore=True``) on numpy batches.

    Both modules read ``"observation"`` and write ``"action"``; each should fix its own
    exploration type (`agents.nets.FixedExploration`), so the caller's context does not matter.
    Actions are clamped to [-1, 1], the bounds the `Policy` contract promises (a no-op on
    actions a module already squashed or clipped).
    """

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.spaces.Box,
        greedy_module: TensorDictModuleBase,
        explore_module: TensorDictModuleBase,
        device: torch.device,
    ):
        self.observation_space, self.action_space = observation_space, action_space
        self.modules = {False: greedy_module, True: explore_module}
        self.device = device

    @torch.no_grad()
    def act(
        self, obs: Observation, state: Any = None, *, reward=None, explore: bool = False
    ) -> tuple[np.ndarray, Any]:
        x = obs_to_torch(obs, self.device)  # (B, ...) Tensor or TensorDict
        td = TensorDict(observation=x, batch_size=x.shape[:1], device=self.device)
        td = self.modules[bool(explore)](td)
        action = td.get("action").reshape(len(td), *self.action_space.shape)  # (B, A)
        return action.clamp(-1.0, 1.0).cpu().numpy().astype(np.float32), state
