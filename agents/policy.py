"""`ModulePolicy`: the numpy face of an agent's tensordict modules, for matches and evaluation.

A torchrl agent acts through tensordict modules that read ``"observation"`` and write
``"action"``; `ModulePolicy` wraps two of them (one greedy, one exploring) behind the numpy
`Policy` contract of `agents.base`. It holds the modules themselves, so it shares the agent's
weights: a policy taken before training acts with the trained weights afterwards.
`policy_teacher` goes the other way: any numpy `Policy` as a learner's `agents.base.Teacher`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from agents.base import Observation, Policy, Teacher
from agents.errors import ConfigError
from agents.nets import obs_to_torch


class ModulePolicy(Policy):
    """Acts with `greedy_module` (or `explore_module` when ``explore=True``) on numpy batches.

    Both modules read ``"observation"`` and write ``"action"``, each acting the same whatever
    torchrl's exploration context (the agents' own act on plain tensors and read none).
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


def policy_teacher(
    policy: Policy,
    name: str,
    hold: Mapping[int, float] | None = None,
    where: Callable[[Observation], np.ndarray] | None = None,
) -> Teacher:
    """`policy`'s greedy actions on a learner's observation batches (kickstarting): torch
    observations in, numpy to the policy, a float32 ``(B, A)`` tensor back on their device;
    ``hold`` (action index -> value) overrides those dimensions with fixed values, on every row
    or, given ``where`` (numpy observations -> a ``(B,)`` bool mask), on the rows it marks.
    ``teacher(obs, base=ACTIONS)`` lays only the hold over ``ACTIONS`` (``(B, A)``), without
    asking the policy. The policy must act on each observation alone (no per-episode state): the
    learner's batches are shuffled states, not episodes."""
    if policy.initial_state(1) is not None:
        raise ConfigError(
            f"teacher {name!r} keeps a state from step to step; a teacher must act on each "
            "observation alone"
        )
    index = list(hold or ())
    held = np.array([hold[i] for i in index], np.float32) if hold else None

    @torch.no_grad()
    def teacher(
        obs: torch.Tensor | TensorDictBase, base: torch.Tensor | None = None
    ) -> torch.Tensor:
        if isinstance(obs, TensorDictBase):
            x: Observation = {k: v.cpu().numpy() for k, v in obs.items()}
        else:
            x = obs.cpu().numpy()
        if base is None:
            action, _ = policy.act(x, None, explore=False)
        else:
            action = base.detach().cpu().numpy()
        if held is not None:
            action = np.array(action, np.float32)
            rows = np.ones(len(action), bool) if where is None else np.asarray(where(x), bool)
            action[np.ix_(rows, index)] = held
        return torch.as_tensor(action, dtype=torch.float32, device=obs.device)

    return teacher
