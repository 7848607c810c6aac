"""DDPG: deterministic actor, Q critic, target networks and a uniform replay buffer.

Lillicrap et al., "Continuous control with deep reinforcement learning" (2016), with the
cleanrl-style defaults that make it work (Gaussian instead of OU exploration noise, a warm-up of
uniform random actions, Polyak target updates every gradient step).

Read top to bottom: config -> networks -> off-policy plumbing (shared with `agents.sac`) -> agent.

Observations. The actor and the critic each own an `ObsEncoder` (vector, image or dict
observations), so the critic loss shapes only the critic's features and the actor loss only the
actor's (SB3's ``share_features_extractor=False``). The running observation normaliser lives in
the actor's encoder; after every collected batch its statistics are copied into the critic's
encoder and into every target copy, so all networks see the same normalised input.

Bootstrapping. The critic target is ``r + gamma * (1 - terminated) * Q'(s', mu'(s'))``: a
transition cut by a time limit (``("next", "truncated")``, hence ``("next", "done")``) still
bootstraps; only a true termination does not. torchrl's TD(0) estimator reads
``("next", "terminated")`` for this and falls back to ``("next", "done")`` when the key is
missing, so the replay buffer always stores ``terminated`` (see `REPLAY_KEYS`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import Bounded, LazyTensorStorage, ReplayBuffer
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from agents.base import Agent, Observation, Policy
from agents.nets import FixedExploration, ObsEncoder, mlp, obs_to_torch

# ----------------------------------------------------------------------------------------------
# Config
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DDPGConfig:
    """Hyper-parameters of `DDPGAgent` (defaults: cleanrl's ddpg_continuous_action)."""

    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak factor of the target networks: ``target <- (1 - tau) * target + tau * online``."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critic."""
    batch_size: int = 256
    """Transitions per gradient step."""
    buffer_size: int = 300_000
    """Replay capacity in transitions (allocated in full at the first `update`)."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of the actor and critic heads (after the encoder)."""
    encoder_dim: int = 256
    """Feature size of each `ObsEncoder`."""
    normalize_obs: bool = True
    """Normalise vector observations with running statistics."""
    exploration_noise: float = 0.1
    """Std of the Gaussian noise added to actions in [-1, 1] when exploring."""
    warmup_steps: int = 5_000
    """Env steps of uniform random actions, with no gradient step, before learning starts."""
    utd_ratio: float = 1.0
    """Gradient steps per collected env step (updates-to-data ratio)."""
    max_grad_norm: float | None = None
    """Clip gradient norms to this value (None: no clipping)."""

    def __post_init__(self):
        # TOML/JSON round trips turn tuples into lists.
        object.__setattr__(self, "hidden", tuple(self.hidden))


# ----------------------------------------------------------------------------------------------
# Networks
# ----------------------------------------------------------------------------------------------


class DeterministicActor(nn.Module):
    """``mu(s)``: encoder -> MLP -> tanh, actions in [-1, 1]."""

    def __init__(self, observation_space: gym.Space, action_dim: int, config: DDPGConfig):
        super().__init__()
        self.encoder = ObsEncoder(observation_space, config.encoder_dim, config.normalize_obs)
        self.head = mlp(self.encoder.out_dim, action_dim, config.hidden)

    def forward(self, obs) -> torch.Tensor:
        return torch.tanh(self.head(self.encoder(obs)))  # (*B, A)


class QNetwork(nn.Module):
    """``Q(s, a)``: encoder(s) concatenated with a -> MLP -> scalar."""

    def __init__(self, observation_space: gym.Space, action_dim: int, config: Any):
        # `config` is a DDPGConfig or SACConfig: ``hidden``, ``encoder_dim``, ``normalize_obs``.
        super().__init__()
        self.encoder = ObsEncoder(observation_space, config.encoder_dim, config.normalize_obs)
        self.head = mlp(self.encoder.out_dim + action_dim, 1, config.hidden)

    def forward(self, obs, action: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.encoder(obs), action], dim=-1))  # (*B, 1)


# ----------------------------------------------------------------------------------------------
# Off-policy plumbing (shared with agents.sac)
# ----------------------------------------------------------------------------------------------

#: What the replay buffer keeps of a collected batch. ``("next", "observation")`` is s' of the
#: same row (torchrl's collector writes it there before stepping to the next state), and
#: ``("next", "terminated")`` is what the value estimator uses to stop bootstrapping.
REPLAY_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
)
#: Kept when present (diagnostics; the losses do not read it).
OPTIONAL_REPLAY_KEYS = (("next", "truncated"),)


def action_dim_of(action_space: gym.Space) -> int:
    """Flat size of a [-1, 1] `Box` action space (raises for anything else)."""
    if not isinstance(action_space, gym.spaces.Box):
        raise TypeError(f"continuous Box actions required, got {action_space}")
    if not (np.allclose(action_space.low, -1.0) and np.allclose(action_space.high, 1.0)):
        raise ValueError("actions must be bounded in [-1, 1]; rescale in the env")
    return int(np.prod(action_space.shape))


def make_replay_buffer(
    capacity: int, batch_size: int, device: torch.device, seed: int
) -> tuple[ReplayBuffer, torch.Generator]:
    """Uniform replay (torchrl's prioritized buffer needs the C++ extension, absent here) and the
    generator its sampler draws from (on the storage's device, as `torch.randint` requires)."""
    rng = torch.Generator(device=device).manual_seed(seed)
    storage = LazyTensorStorage(capacity, device=device)
    return ReplayBuffer(storage=storage, batch_size=batch_size, generator=rng), rng


def to_replay(batch: TensorDictBase, device: torch.device) -> TensorDictBase:
    """A collected batch (any batch shape) -> flat transitions with `REPLAY_KEYS` only."""
    flat = batch.reshape(-1).select(*REPLAY_KEYS, *OPTIONAL_REPLAY_KEYS, strict=False)
    missing = [key for key in REPLAY_KEYS if key not in flat.keys(True)]
    if missing:
        # Without "terminated", torchrl would fall back to "done" and stop bootstrapping at
        # truncations too; without ("next", "observation") there is no s'.
        raise KeyError(f"collected batch lacks {missing}")
    return flat.to(device)


@torch.no_grad()
def sync_obs_stats(source: ObsEncoder, *params: TensorDictBase) -> None:
    """Copy `source`'s normaliser statistics into every encoder copy held in `params`.

    The losses keep functional copies of the networks (stacked twin critics, target networks),
    so updating one encoder module is not enough. Entries are matched by their key suffix
    ``("norms", <obs key>, "mean"|"var"|"count")``; stacked copies get the stats broadcast.
    (`ObsEncoder.norms` is a ModuleDict keyed by observation entry, so keys have no dots.)
    """
    stats = {tuple(k.split(".")): v for k, v in source.norms.state_dict().items()}
    for td in params:
        for key, value in td.items(include_nested=True, leaves_only=True):
            key = (key,) if isinstance(key, str) else key
            if len(key) >= 3 and key[-3] == "norms" and key[-2:] in stats:
                value.copy_(stats[key[-2:]].expand_as(value))


class Warmup(TensorDictModuleBase):
    """Replaces ``"action"`` by uniform random actions for the first `frames` env steps it sees.

    The countdown lives in the module, so a copy sent to a rollout worker counts its own steps.
    """

    def __init__(self, frames: int):
        super().__init__()
        self.in_keys, self.out_keys = ["action"], ["action"]
        self.frames_left = int(frames)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if self.frames_left > 0:
            action = td.get("action")
            td.set("action", torch.rand_like(action) * 2 - 1)
            self.frames_left -= td.batch_size.numel()
        return td


def behaviour(*modules: TensorDictModuleBase, explore: bool) -> TensorDictModuleBase:
    """`modules` in sequence under a fixed exploration type (sample/noise vs greedy), so
    ``collector_policy(explore=...)`` means the same whatever context a collector sets."""
    return FixedExploration(TensorDictSequential(*modules), explore=explore)


class ModulePolicy(Policy):
    """Numpy-facing `Policy` over an agent's collector modules (shares the agent's weights)."""

    def __init__(self, agent: Agent):
        self.agent = agent
        self.observation_space = agent.observation_space
        self.action_space = agent.action_space
        self.modules = {explore: agent.behaviour(explore) for explore in (False, True)}

    @torch.no_grad()
    def act(self, obs: Observation, state=None, *, reward=None, explore=False):
        obs_t = obs_to_torch(obs, self.agent.device)
        batch = obs_t.batch_size if isinstance(obs_t, TensorDictBase) else obs_t.shape[:1]
        td = TensorDict({"observation": obs_t}, batch_size=batch, device=self.agent.device)
        td = self.modules[bool(explore)](td)
        action = td.get("action").reshape(len(td), *self.action_space.shape)
        return action.cpu().numpy().astype(np.float32), state


def clip_and_step(optim: torch.optim.Optimizer, max_grad_norm: float | None) -> None:
    """Optional gradient-norm clipping, then an optimiser step."""
    if max_grad_norm is not None:
        params = [p for group in optim.param_groups for p in group["params"]]
        nn.utils.clip_grad_norm_(params, max_grad_norm)
    optim.step()


def trainable(params: TensorDictBase) -> list[torch.Tensor]:
    """The leaves of a loss module's parameter TensorDict that require grad (not buffers)."""
    return [p for p in params.values(True, True) if p.requires_grad]


# ----------------------------------------------------------------------------------------------
# Agent
# ----------------------------------------------------------------------------------------------


class DDPGAgent(Agent):
    """DDPG on torchrl's `DDPGLoss` + `SoftUpdate` + a uniform `ReplayBuffer`."""

    name = "ddpg"
    description = "DDPG: deterministic actor-critic with target networks and replay (off-policy)."
    kind = "off-policy"
    config_class = DDPGConfig

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.spaces.Box,
        config: DDPGConfig | None = None,
        *,
        device: str = "auto",
        seed: int = 0,
    ):
        super().__init__(observation_space, action_space, config, device=device, seed=seed)
        cfg = self.config
        act_dim = action_dim_of(action_space)

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            actor_net = DeterministicActor(observation_space, act_dim, cfg).to(self.device)
            critic_net = QNetwork(observation_space, act_dim, cfg).to(self.device)
        self.actor_encoder = actor_net.encoder  # owns the normaliser statistics
        self.actor = TensorDictModule(actor_net, in_keys=["observation"], out_keys=["action"])
        self.critic = TensorDictModule(
            critic_net, in_keys=["observation", "action"], out_keys=["state_action_value"]
        )
        # delay_actor: the paper's target actor mu' (torchrl defaults to none).
        self.loss_module = DDPGLoss(self.actor, self.critic, delay_actor=True, delay_value=True)
        self.loss_module.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
        self.target_updater = SoftUpdate(self.loss_module, tau=cfg.tau)
        self.actor_optim = torch.optim.Adam(
            trainable(self.loss_module.actor_network_params), lr=cfg.actor_lr
        )
        self.critic_optim = torch.optim.Adam(
            trainable(self.loss_module.value_network_params), lr=cfg.critic_lr
        )
        self.noise = AdditiveGaussianModule(
            Bounded(-1.0, 1.0, shape=(act_dim,), device=self.device),
            sigma_init=float(cfg.exploration_noise),
            sigma_end=float(cfg.exploration_noise),
            device=self.device,
        )
        self.replay, self._replay_rng = make_replay_buffer(
            cfg.buffer_size, cfg.batch_size, self.device, seed
        )
        self.frames_stored = 0  # transitions ever added to the replay buffer
        self.updates = 0  # gradient steps taken
        self._owed_updates = 0.0  # fractional gradient steps carried over (utd_ratio)

    # -- acting --------------------------------------------------------------------------------

    def behaviour(self, explore: bool) -> TensorDictModuleBase:
        """Actor (+ Gaussian noise when exploring), reading "observation", writing "action"."""
        modules = (self.actor, self.noise) if explore else (self.actor,)
        return behaviour(*modules, explore=explore)

    def collector_policy(self, explore: bool = True) -> TensorDictModuleBase:
        """`behaviour`, its actions replaced by uniform ones until `warmup_steps` are stored."""
        if not explore:
            return self.behaviour(False)
        warmup = Warmup(max(0, self.config.warmup_steps - self.frames_stored))
        return behaviour(self.actor, self.noise, warmup, explore=True)

    def policy(self) -> Policy:
        return ModulePolicy(self)

    # -- learning ------------------------------------------------------------------------------

    def critic_target(self, batch: TensorDictBase) -> torch.Tensor:
        """``r + gamma * (1 - terminated) * Q'(s', mu'(s'))`` for a batch of transitions."""
        with torch.no_grad():
            _, meta = self.loss_module.loss_value(batch.clone(False))
        return meta["target_value"]

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """Store the collected transitions, then take ``utd_ratio`` gradient steps per env step."""
        data = to_replay(batch, self.device)
        self.actor_encoder.update_normalizer(data["observation"])
        sync_obs_stats(
            self.actor_encoder,
            self.loss_module.value_network_params,
            self.loss_module.target_actor_network_params,
            self.loss_module.target_value_network_params,
        )
        self.replay.extend(data)
        self.frames_stored += data.numel()
        if self.frames_stored < self.config.warmup_steps:
            return {}
        self._owed_updates += data.numel() * self.config.utd_ratio
        n_updates = int(self._owed_updates)
        self._owed_updates -= n_updates
        sums: dict[str, float] = {}
        for _ in range(n_updates):
            for k, v in self._gradient_step(self.replay.sample()).items():
                sums[k] = sums.get(k, 0.0) + v
        return {k: v / n_updates for k, v in sums.items()} if n_updates else {}

    def _gradient_step(self, sample: TensorDictBase) -> dict[str, float]:
        cfg = self.config
        # Critic first, then the actor against the updated critic (as in the paper).
        loss_critic, meta = self.loss_module.loss_value(sample)
        self.critic_optim.zero_grad(set_to_none=True)
        loss_critic.backward()
        clip_and_step(self.critic_optim, cfg.max_grad_norm)
        # The actor loss uses detached critic parameters: it moves mu only.
        loss_actor, _ = self.loss_module.loss_actor(sample)
        self.actor_optim.zero_grad(set_to_none=True)
        loss_actor.backward()
        clip_and_step(self.actor_optim, cfg.max_grad_norm)
        self.target_updater.step()
        self.updates += 1
        return {
            "loss/critic": loss_critic.item(),
            "loss/actor": loss_actor.item(),
            "train/q_mean": meta["pred_value"].mean().item(),
        }

    # -- checkpoints ---------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Weights (online and target), optimiser states, counters; not the replay contents."""
        return {
            "loss_module": self.loss_module.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
            "replay_rng": self._replay_rng.get_state(),
            "steps": self.steps,
            "frames_stored": self.frames_stored,
            "updates": self.updates,
            "owed_updates": self._owed_updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.loss_module.load_state_dict(state["loss_module"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
        self._replay_rng.set_state(state["replay_rng"])
        self.steps, self.updates = int(state["steps"]), int(state["updates"])
        self.frames_stored = int(state["frames_stored"])
        self._owed_updates = float(state["owed_updates"])
