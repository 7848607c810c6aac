"""Self-play as a Gymnasium env: one swordfight seen from the learner's side, for SB3 and CleanRL.

A thin `gymnasium.Env` over `arena.training.selfplay.SelfPlayEnv` with one match, so it plays by
the same rules: the learner's fighter alternates colours from episode to episode, the opponent
acts inside the env, and the episode ends as the swordfight does (no TimeLimit wrapper needed).

=================  ==========================================================================
Make               ``gymnasium.make("arena.training.selfplay_gym:SwordfightSelfPlay-v0",
                   opponent="random", max_steps=500)``, or ``SelfPlayGymEnv(...)``
Observation space  the swordfight's per-fighter ``Dict({"vision", "proprio"})`` (egocentric)
Action space       ``Box(-1, 1, (21,), float32)``: the learner's fighter
Reward             the learner's swordfight reward (the sum of ``info["reward_terms"]``)
Info               ``colour`` (the learner's fighter this episode), ``opponent``; after a step
                   also ``reward_terms``, ``outcome`` (+1 won, -1 lost, 0 a draw or not over),
                   ``standing`` and ``down``
Arguments          ``opponent``: an agent name (``"still"``, default; ``"random"``), a
                   checkpoint path, a champion's ``"zoo:NAME"`` or an `agents.Policy`; or
                   ``pool`` (an `OpponentPool`) with ``latest`` (a callable giving the policy
                   that plays when the pool draws the latest learner); ``render_mode`` (None or
                   ``"rgb_array"``); any `arena.env.core.SwordfightConfig` field
=================  ==========================================================================

Seeding: ``reset(seed=s)`` fixes the starts and the colours of every episode that follows. An
opponent that samples its actions (``"random"``, a network acting with exploration) draws from
its own generator, so only a deterministic opponent (``"still"``, the default) makes whole
episodes repeat.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

from agents.base import Policy
from arena.env.cameras import SceneCamera
from arena.env.core import NU, TERMS, SwordfightConfig
from arena.env.physics import FIGHTERS
from arena.env.swordfight_v0 import observation_space
from arena.training.selfplay import LATEST, OpponentPool, SelfPlayEnv

ENV_ID = "SwordfightSelfPlay-v0"


class SelfPlayGymEnv(gym.Env):
    """One swordfight from the learner's side; see the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 40}

    def __init__(
        self,
        opponent: str | Policy = "still",
        *,
        pool: OpponentPool | None = None,
        latest: Callable[[], Policy] | None = None,
        render_mode: str | None = None,
        **config: Any,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        cfg = SwordfightConfig.from_kwargs(**config)
        obs_space = observation_space(cfg)
        if pool is None:
            # One opponent: resolved now (a bad name fails here), then played as the "latest".
            if opponent == LATEST:
                raise ValueError("opponent='latest' needs `pool` and `latest`")
            if isinstance(opponent, str):
                self.opponent_name = opponent
                opponent = OpponentPool(None).policy(
                    opponent, None, obs_space, SelfPlayEnv.ACTION_SPACE
                )
            else:
                self.opponent_name = type(opponent).__name__
            pool, fixed_policy = OpponentPool(None), opponent
            latest = lambda: fixed_policy  # noqa: E731
        elif latest is None:
            if pool.fixed is None:
                raise ValueError("a pool without a fixed opponent needs `latest`")
            latest = lambda: None  # noqa: E731 (never asked for: the pool always draws `fixed`)
            self.opponent_name = None
        else:
            self.opponent_name = None
        self._env = SelfPlayEnv(1, pool, latest, config=cfg)
        self.observation_space = obs_space
        self.action_space = SelfPlayEnv.ACTION_SPACE
        self._scene = SceneCamera(self._env.core.model, cfg.arena_size)
        self._seeded = False

    def _obs(self, td: TensorDict) -> dict[str, np.ndarray]:
        return {k: v[0].numpy() for k, v in td["observation"].items()}

    def _info(self) -> dict[str, Any]:
        ref = self._env.opponents[0]
        name = self.opponent_name or (LATEST if ref == LATEST else OpponentPool.name_of(ref))
        return {"colour": FIGHTERS[int(self._env.side[0])], "opponent": name}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None or not self._seeded:  # unseeded first reset: from fresh entropy
            self._env.set_seed(int(self.np_random.integers(2**31)))
            self._seeded = True
        td = self._env.reset()
        return self._obs(td), self._info()

    def step(self, action: np.ndarray):
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (NU,):
            raise ValueError(f"action must have shape ({NU},), got {action.shape}")
        td = TensorDict({"action": torch.from_numpy(action).reshape(1, NU)}, batch_size=[1])
        out = self._env.step(td)["next"]
        info = {
            **self._info(),
            "reward_terms": dict(zip(TERMS, out["reward_terms"][0].tolist(), strict=True)),
            "outcome": int(out["outcome"][0, 0]),
            "standing": bool(out["standing"][0, 0]),
            "down": bool(out["down"][0, 0]),
        }
        return (
            self._obs(out),
            float(out["reward"][0, 0]),
            bool(out["terminated"][0, 0]),
            bool(out["truncated"][0, 0]),
            info,
        )

    def render(self) -> np.ndarray | None:
        """``"rgb_array"``: a third-person (480, 640, 3) frame (OpenGL), as the PettingZoo env's."""
        if self.render_mode == "rgb_array":
            return self._scene.render(self._env.core.datas[0])
        return None

    def close(self) -> None:
        self._scene.close()
        self._env.core.close()


# Gymnasium's convention: ``gymnasium.make("<module>:<id>")`` imports the module, whose import
# registers the id (as ale_py and the other third-party suites do). A registry entry is the only
# thing this import does; nothing is built until `make`.
if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=f"{__name__}:SelfPlayGymEnv")
