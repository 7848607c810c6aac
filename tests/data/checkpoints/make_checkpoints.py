"""Writes the reference checkpoints that `tests/test_checkpoint_compat.py` loads.

Run once, from the repository root, with the code whose checkpoint layout is to be kept:
``python tests/data/checkpoints/make_checkpoints.py``. Each agent takes one `update` on a seeded
synthetic batch first (so weights, optimiser moments and normaliser statistics are not the
initial ones), is saved to ``<name>.pt``, and its greedy actions on `observation()` go to
``expected_actions.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

import agents

HERE = Path(__file__).parent
OBS_SPACE = gym.spaces.Dict(
    {
        "vision": gym.spaces.Box(0, 255, (10, 10, 3), np.uint8),
        "proprio": gym.spaces.Box(-np.inf, np.inf, (8,), np.float32),
    }
)
ACT_SPACE = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
SMALL = {"hidden": (8,), "encoder_dim": 8}
CONFIGS = {
    "ddpg": {**SMALL, "batch_size": 4, "buffer_size": 64, "warmup_steps": 0},
    "sac": {**SMALL, "batch_size": 4, "buffer_size": 64, "warmup_steps": 0},
    "ppo": {**SMALL, "epochs": 1, "minibatch_size": 4},
    "i2a-ppo": {
        **SMALL,
        "epochs": 1,
        "minibatch_size": 4,
        "num_rollouts": 2,
        "rollout_code_dim": 4,
        "model_hidden": (8,),
        "rollout_policy_hidden": (8,),
        "model_epochs": 1,
        "model_minibatch_size": 4,
    },
}


def observation(n: int, seed: int) -> dict[str, np.ndarray]:
    """A fixed batch of `n` observations of `OBS_SPACE`."""
    rng = np.random.default_rng(seed)
    return {
        "vision": rng.integers(0, 256, (n, 10, 10, 3), dtype=np.uint8),
        "proprio": rng.normal(1.0, 2.0, (n, 8)).astype(np.float32),
    }


def rollout(agent: agents.Agent, shape: tuple[int, int] = (2, 4)) -> TensorDict:
    """A synthetic ``[N_envs, T]`` batch in the collector's layout, acted by `collector_policy`."""
    n = shape[0] * shape[1]

    def obs(seed: int) -> TensorDict:
        return TensorDict(
            {k: torch.as_tensor(v) for k, v in observation(n, seed).items()}, batch_size=[n]
        ).reshape(shape)

    gen = torch.Generator().manual_seed(0)
    td = TensorDict({"observation": obs(1)}, batch_size=shape)
    with torch.no_grad():
        td = agent.collector_policy(explore=True)(td)
    flags = torch.zeros(*shape, 1, dtype=torch.bool)
    terminated, truncated = flags.clone(), flags.clone()
    terminated[0, -1], truncated[1, -1] = True, True
    td["next"] = TensorDict(
        {
            "observation": obs(2),
            "reward": torch.randn(*shape, 1, generator=gen),
            "terminated": terminated,
            "truncated": truncated,
            "done": terminated | truncated,
        },
        batch_size=shape,
    )
    return td


def main() -> None:
    expected = {}
    obs = observation(5, seed=123)
    for name, overrides in CONFIGS.items():
        config_class = agents.registry.factory(name).config_class
        agent = agents.make(
            name, OBS_SPACE, ACT_SPACE, config=config_class(**overrides), device="cpu", seed=7
        )
        torch.manual_seed(0)
        agent.update(rollout(agent))
        agent.steps = 8
        agents.save(agent, HERE / f"{name}.pt")
        expected[name] = agent.policy().act(obs)[0].tolist()
    (HERE / "expected_actions.json").write_text(json.dumps(expected, indent=1) + "\n")


if __name__ == "__main__":
    main()
