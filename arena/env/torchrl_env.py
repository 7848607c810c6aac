"""The batched torchrl face: N swordfights stepped per call, one sub-TensorDict per fighter.

Layout of a step (batch size ``[N]``)::

    red/observation/vision   uint8  (N, H, W, 3)     blue/... the same for blue
    red/observation/proprio  float32 (N, D)
    red/action               float32 (N, 21) in [-1, 1]
    red/reward               float32 (N, 1)
    red/reward_terms (N, 8) float: hit, knockdown, upright, approach, control, block, guard, balance
    done / terminated / truncated   bool (N, 1), shared by both fighters

Matches that end are reset by torchrl (``"_reset"`` masks) or by the caller; the simulation core
is the same `arena.env.core.SwordfightCore` the PettingZoo face uses.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from arena.env.core import NU, TERMS, SwordfightConfig, SwordfightCore
from arena.env.physics import FIGHTERS


class SwordfightTorchEnv(EnvBase):
    """N swordfights in one process, for training. Keyword arguments: `SwordfightConfig` fields."""

    def __init__(
        self, num_envs: int = 8, *, device: str | torch.device = "cpu", seed: int = 0, **config: Any
    ):
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.config = SwordfightConfig.from_kwargs(**config)
        self.core = SwordfightCore(self.config, num_matches=num_envs)
        self.num_envs = num_envs
        n, cfg = num_envs, self.config
        h, w = cfg.camera_height, cfg.camera_width

        def fighter_obs() -> Composite:
            return Composite(
                observation=Composite(
                    vision=Bounded(0, 255, (n, h, w, 3), dtype=torch.uint8, device=self.device),
                    proprio=Unbounded(
                        (n, cfg.proprio_dim), dtype=torch.float32, device=self.device
                    ),
                    shape=(n,),
                ),
                reward_terms=Unbounded((n, len(TERMS)), dtype=torch.float32, device=self.device),
                shape=(n,),
            )

        self.observation_spec = Composite({f: fighter_obs() for f in FIGHTERS}, shape=(n,))
        self.action_spec = Composite(
            {
                f: Composite(
                    action=Bounded(-1.0, 1.0, (n, NU), dtype=torch.float32, device=self.device),
                    shape=(n,),
                )
                for f in FIGHTERS
            },
            shape=(n,),
        )
        self.reward_spec = Composite(
            {
                f: Composite(reward=Unbounded((n, 1), device=self.device), shape=(n,))
                for f in FIGHTERS
            },
            shape=(n,),
        )
        bool_spec = lambda: Categorical(2, (n, 1), dtype=torch.bool, device=self.device)  # noqa: E731
        self.done_spec = Composite(
            done=bool_spec(), terminated=bool_spec(), truncated=bool_spec(), shape=(n,)
        )
        self._seed_rng = np.random.default_rng(seed)

    def _set_seed(self, seed: int | None) -> None:
        self._seed_rng = np.random.default_rng(seed)

    def _obs_td(self, obs: dict[str, np.ndarray], terms: np.ndarray) -> dict[str, Any]:
        out = {}
        for f, colour in enumerate(FIGHTERS):
            out[colour] = {
                "observation": {
                    "vision": torch.from_numpy(obs["vision"][:, f]),
                    "proprio": torch.from_numpy(obs["proprio"][:, f]),
                },
                "reward_terms": torch.from_numpy(terms[:, f].astype(np.float32)),
            }
        return out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        n = self.num_envs
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(n).cpu().numpy()
        which = np.arange(n) if mask is None else np.flatnonzero(mask)
        for i in which:
            self.core.reset(int(i), int(self._seed_rng.integers(2**31)))
        obs = self.core.observe()
        data = self._obs_td(obs, np.zeros((n, 2, len(TERMS))))
        flags = torch.from_numpy(self.core.done.copy()).reshape(n, 1)
        data.update(done=flags, terminated=flags.clone(), truncated=flags.clone())
        return TensorDict(data, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        n = self.num_envs
        keys = tensordict.keys(include_nested=True)
        missing = [f for f in FIGHTERS if (f, "action") not in keys]
        if missing:  # named here: torch.stack would fail on the gap with a TypeError
            needed = [(f, "action") for f in FIGHTERS]
            raise ValueError(f"no action for fighter(s) {missing}: a step needs {needed}")
        actions = torch.stack(
            [tensordict.get((f, "action")) for f in FIGHTERS], dim=1
        )  # (N, 2, 21)
        out = self.core.step(actions.detach().cpu().numpy())
        data = self._obs_td(out["obs"], out["terms"])
        for f, colour in enumerate(FIGHTERS):
            data[colour]["reward"] = torch.from_numpy(
                out["reward"][:, f : f + 1].astype(np.float32)
            )
        terminated = torch.from_numpy(out["terminated"]).reshape(n, 1)
        truncated = torch.from_numpy(out["truncated"]).reshape(n, 1)
        data.update(done=terminated | truncated, terminated=terminated, truncated=truncated)
        return TensorDict(data, batch_size=self.batch_size, device=self.device)
