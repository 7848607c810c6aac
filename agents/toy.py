"""Small batched toy tasks (torchrl `EnvBase`, pure torch, vectorised) for learns-a-toy-task tests.

`ReachEnv` — a 2D point must move to a target.

- **Batch**: ``batch_size=[num_envs]``; all step in one call, reset individually (``"_reset"``).
- **State**: point ``pos`` in ``[-1, 1]^2`` (uniform at reset); ``target`` at the centre of a random
  cell of a 10x10 grid over ``[-1, 1]^2`` (so a 10x10 image shows it exactly).
- **Action**: ``Box([-1, 1]^2)``, a velocity; ``pos <- clip(pos + SPEED * action, -1, 1)``.
- **Reward** (``reward=``): ``"distance"`` (default): ``-|pos - target|`` after the move, so a
  competent policy gets there fast; ``"progress"``: ``|pos - target|`` before minus after the
  move, whose sign tells each action apart at once (an easier credit assignment, used for the
  image test, where the CNN has to learn fast).
- **Termination**: ``terminated=True`` when ``|pos - target| < radius`` (default 0.1);
  **truncation**: ``truncated=True`` after ``horizon`` steps (default 50) otherwise.
- **Observation** under key ``"observation"``:
  - ``image=False``: float32 ``(4,)`` = ``(pos_x, pos_y, target_x, target_y)``.
  - ``image=True``: ``{"vision": uint8 (10, 10, 3), "proprio": float32 (2,)}``; the image draws the
    target (red channel) and the point (green channel); ``proprio`` is the point's position only,
    so the target is seen **only** in the image.

Reference returns (horizon 50, radius 0.1, 4096 episodes each), ``reward="distance"``: the uniform
random policy gets about -52.4 (`random_return`), the best policy that ignores the target (go to
the centre) about -38.4 (`blind_return`), the optimal policy about -5.0 (`oracle_return`); above
``COMPETENT_RETURN`` (-20) a policy has learned the task. ``reward="progress"``: random about 0.01,
blind about 0.30, optimal about 0.97; above ``COMPETENT_PROGRESS`` (0.6) a policy has learned it.

Version history: v0 — first version.
"""

from __future__ import annotations

from typing import Literal

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

SPEED = 0.1  # max displacement per step and axis, in arena units (the square is 2 units wide)
GRID = 10  # image side in pixels; targets sit at cell centres of this grid
CELL = 2.0 / GRID  # cell side, in arena units

#: Mean return of the uniform random policy (horizon 50, radius 0.1), see `random_return`.
RANDOM_RETURN = -52.0
#: Mean return of the best target-blind policy (move to the centre and stay), see `blind_return`.
BLIND_RETURN = -38.0
#: A policy that beats this has learned the task (random and blind policies are far below).
COMPETENT_RETURN = -20.0
#: ``reward="progress"``: random about 0.01, blind about 0.30, optimal about 0.97.
COMPETENT_PROGRESS = 0.6


class ReachEnv(EnvBase):
    """Batched 2D reach task; see the module docstring for the spec."""

    def __init__(
        self,
        num_envs: int = 16,
        seed: int = 0,
        image: bool = False,
        horizon: int = 50,
        radius: float = 0.1,
        reward: Literal["distance", "progress"] = "distance",
        device: str | torch.device = "cpu",
    ):
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.num_envs, self.image, self.horizon, self.radius = num_envs, image, horizon, radius
        if reward not in ("distance", "progress"):
            raise ValueError(f"reward must be 'distance' or 'progress', got {reward!r}")
        self.reward = reward
        n = num_envs
        if image:
            obs_spec = Composite(
                vision=Bounded(0, 255, shape=(n, GRID, GRID, 3), dtype=torch.uint8, device=device),
                proprio=Bounded(-1.0, 1.0, shape=(n, 2), dtype=torch.float32, device=device),
                shape=(n,),
                device=device,
            )
            self.observation_space = gym.spaces.Dict(
                vision=gym.spaces.Box(0, 255, (GRID, GRID, 3), np.uint8),
                proprio=gym.spaces.Box(-1.0, 1.0, (2,), np.float32),
            )
        else:
            obs_spec = Bounded(-1.0, 1.0, shape=(n, 4), dtype=torch.float32, device=device)
            self.observation_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_spec = Composite(observation=obs_spec, shape=(n,), device=device)
        self.action_spec = Bounded(-1.0, 1.0, shape=(n, 2), dtype=torch.float32, device=device)
        self.reward_spec = Unbounded(shape=(n, 1), dtype=torch.float32, device=device)
        flag = Categorical(2, shape=(n, 1), dtype=torch.bool, device=device)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=(n,)
        )
        self.pos = torch.zeros(n, 2, device=device)  # (N, 2)
        self.target = torch.zeros(n, 2, device=device)  # (N, 2)
        self.t = torch.zeros(n, dtype=torch.long, device=device)  # (N,)
        self.set_seed(seed)

    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator(device=self.device)
        self.rng.manual_seed(0 if seed is None else int(seed))

    def _observe(self) -> TensorDictBase | torch.Tensor:
        if not self.image:
            return torch.cat([self.pos, self.target], dim=-1)  # (N, 4)
        n = self.num_envs
        img = torch.zeros(n, GRID, GRID, 3, dtype=torch.uint8, device=self.device)
        rows = torch.arange(n, device=self.device)
        tcell = _cell(self.target)  # (N, 2) as (col, row) = (x, y)
        pcell = _cell(self.pos)
        img[rows, tcell[:, 1], tcell[:, 0], 0] = 255
        img[rows, pcell[:, 1], pcell[:, 0], 1] = 255
        return TensorDict(vision=img, proprio=self.pos.clone(), batch_size=[n], device=self.device)

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        n = self.num_envs
        mask = None if tensordict is None else tensordict.get("_reset", None)
        mask = (
            torch.ones(n, dtype=torch.bool, device=self.device) if mask is None else mask.reshape(n)
        )
        k = int(mask.sum())
        if k:
            pos = torch.rand(k, 2, generator=self.rng, device=self.device) * 2 - 1
            cells = torch.randint(0, GRID, (k, 2), generator=self.rng, device=self.device)
            self.pos[mask] = pos
            self.target[mask] = -1 + CELL * (cells.float() + 0.5)
            self.t[mask] = 0
        zeros = torch.zeros(n, 1, dtype=torch.bool, device=self.device)
        return TensorDict(
            observation=self._observe(),
            done=zeros,
            terminated=zeros.clone(),
            truncated=zeros.clone(),
            batch_size=[n],
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict["action"].clamp(-1.0, 1.0)  # (N, 2)
        before = (self.pos - self.target).norm(dim=-1, keepdim=True)  # (N, 1)
        self.pos = (self.pos + SPEED * action).clamp(-1.0, 1.0)
        self.t = self.t + 1
        dist = (self.pos - self.target).norm(dim=-1, keepdim=True)  # (N, 1)
        terminated = dist < self.radius
        truncated = (self.t >= self.horizon).unsqueeze(-1) & ~terminated
        return TensorDict(
            observation=self._observe(),
            reward=before - dist if self.reward == "progress" else -dist,
            done=terminated | truncated,
            terminated=terminated,
            truncated=truncated,
            batch_size=[self.num_envs],
            device=self.device,
        )


def _cell(xy: torch.Tensor) -> torch.Tensor:
    """Grid cell (col, row) of points in ``[-1, 1]^2``."""
    return ((xy + 1) / CELL).floor().long().clamp(0, GRID - 1)


@torch.no_grad()
def rollout_return(env: ReachEnv, act, episodes: int) -> float:
    """Mean undiscounted return over `episodes` episodes of ``act(env) -> (N, 2) actions``."""
    returns: list[torch.Tensor] = []
    env.reset()
    acc = torch.zeros(env.num_envs, device=env.device)
    while len(returns) < episodes:
        td = env.step(TensorDict(action=act(env), batch_size=env.batch_size, device=env.device))
        acc += td["next", "reward"].squeeze(-1)
        done = td["next", "done"].squeeze(-1)
        returns.extend(acc[done].tolist())
        acc[done] = 0.0
        if done.any():
            env.reset(TensorDict(_reset=done.unsqueeze(-1), batch_size=env.batch_size))
    return float(np.mean(returns[:episodes]))


def random_return(episodes: int = 256, seed: int = 0, **env_kwargs) -> float:
    """Mean return of the uniform random policy on ``ReachEnv(**env_kwargs)``."""
    env = ReachEnv(seed=seed, **env_kwargs)
    gen = torch.Generator().manual_seed(seed)
    return rollout_return(env, lambda e: torch.rand(e.num_envs, 2, generator=gen) * 2 - 1, episodes)


def blind_return(episodes: int = 256, seed: int = 0, **env_kwargs) -> float:
    """Mean return of the best target-blind policy (head for the centre and stay there)."""
    env = ReachEnv(seed=seed, **env_kwargs)
    return rollout_return(env, lambda e: (-e.pos / SPEED).clamp(-1, 1), episodes)


def oracle_return(episodes: int = 256, seed: int = 0, **env_kwargs) -> float:
    """Mean return of the optimal policy (full speed toward the target)."""
    env = ReachEnv(seed=seed, **env_kwargs)
    return rollout_return(env, lambda e: ((e.target - e.pos) / SPEED).clamp(-1, 1), episodes)
