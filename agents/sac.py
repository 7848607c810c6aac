"""SAC: squashed-Gaussian actor, twin Q critics, automatic entropy tuning, uniform replay.

Haarnoja et al., "Soft Actor-Critic Algorithms and Applications" (2018): the v2 algorithm without a
separate state-value network, clipped double-Q targets, and a temperature alpha tuned so that the
policy entropy tracks ``target_entropy = -|A|`` (Sec. 5, Eq. 18).

Read top to bottom: config -> networks -> agent. The replay buffer, warm-up, exploration wrapper
and numpy-facing policy are the same as DDPG's and come from `agents.ddpg`.

Observations. The actor and each of the two critics own an `ObsEncoder`. torchrl's `SACLoss`
stacks the critics' parameters (``qvalue_network_params`` has a leading dim of 2) and runs them
with `vmap`; the critic encoders are trained by the critic loss only, the actor's by the actor
loss only. The running normaliser lives in the actor's encoder and is copied into the stacked
critic encoders and their targets after each collected batch (`agents.ddpg.sync_obs_stats`).

Bootstrapping. The soft target is
``r + gamma * (1 - terminated) * (min_i Q'_i(s', a') - alpha * log pi(a'|s'))``, ``a' ~ pi(s')``.
A truncated transition bootstraps; only ``("next", "terminated")`` stops it (torchrl's TD(0)
estimator reads that key, falling back to ``("next", "done")`` only when it is absent).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from agents.base import Agent, Policy
from agents.ddpg import (
    ModulePolicy,
    QNetwork,
    Warmup,
    action_dim_of,
    behaviour,
    clip_and_step,
    make_replay_buffer,
    sync_obs_stats,
    to_replay,
    trainable,
)
from agents.nets import ObsEncoder, mlp

# ----------------------------------------------------------------------------------------------
# Config
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SACConfig:
    """Hyper-parameters of `SACAgent` (defaults: cleanrl's sac_continuous_action)."""

    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak factor of the target critics: ``target <- (1 - tau) * target + tau * online``."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 1e-3
    """Adam learning rate of the twin critics."""
    alpha_lr: float = 1e-3
    """Adam learning rate of log(alpha), the entropy temperature."""
    alpha_init: float = 1.0
    """Initial entropy temperature alpha."""
    target_entropy: float | None = None
    """Entropy alpha is tuned toward; None means ``-|A|`` (the paper's heuristic)."""
    batch_size: int = 256
    """Transitions per gradient step."""
    buffer_size: int = 300_000
    """Replay capacity in transitions (allocated in full at the first `update`)."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of the actor and critic heads (after the encoders)."""
    encoder_dim: int = 256
    """Feature size of each `ObsEncoder`."""
    normalize_obs: bool = True
    """Normalise vector observations with running statistics."""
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


class GaussianActorNet(nn.Module):
    """``s -> (loc, scale)`` of the pre-tanh Gaussian: encoder -> MLP -> softplus scale."""

    def __init__(self, observation_space: gym.Space, action_dim: int, config: SACConfig):
        super().__init__()
        self.encoder = ObsEncoder(observation_space, config.encoder_dim, config.normalize_obs)
        self.head = mlp(self.encoder.out_dim, 2 * action_dim, config.hidden)
        # Splits the last dim in two; scale = softplus(x + bias) + 1e-4, 1.0 at x == 0.
        self.extract = NormalParamExtractor(scale_lb=1e-4)

    def forward(self, obs) -> tuple[torch.Tensor, torch.Tensor]:
        return self.extract(self.head(self.encoder(obs)))  # (*B, A), (*B, A)


def make_actor(net: GaussianActorNet) -> ProbabilisticActor:
    """``a = tanh(u)``, ``u ~ N(loc, scale)``; deterministic mode gives ``tanh(loc)``."""
    params = TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        params,
        in_keys=["loc", "scale"],
        out_keys=["action"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
    )


# ----------------------------------------------------------------------------------------------
# Agent
# ----------------------------------------------------------------------------------------------


class SACAgent(Agent):
    """SAC on torchrl's `SACLoss` (v2, two Q nets) + `SoftUpdate` + a uniform `ReplayBuffer`."""

    name = "sac"
    description = "SAC: max-entropy actor-critic, twin Q critics, auto-tuned alpha (off-policy)."
    kind = "off-policy"
    config_class = SACConfig

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.spaces.Box,
        config: SACConfig | None = None,
        *,
        device: str = "auto",
        seed: int = 0,
    ):
        super().__init__(observation_space, action_space, config, device=device, seed=seed)
        cfg = self.config
        act_dim = action_dim_of(action_space)
        target_entropy = -float(act_dim) if cfg.target_entropy is None else cfg.target_entropy

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            actor_net = GaussianActorNet(observation_space, act_dim, cfg).to(self.device)
            q_nets = [QNetwork(observation_space, act_dim, cfg).to(self.device) for _ in range(2)]
        self.actor_encoder = actor_net.encoder  # owns the normaliser statistics
        self.actor = make_actor(actor_net)
        # Two independently initialised critics; SACLoss stacks them into one parameter set.
        critics = [
            TensorDictModule(q, in_keys=["observation", "action"], out_keys=["state_action_value"])
            for q in q_nets
        ]
        self.loss_module = SACLoss(
            self.actor,
            critics,
            num_qvalue_nets=2,
            loss_function="l2",
            alpha_init=cfg.alpha_init,
            target_entropy=target_entropy,
        )
        self.loss_module.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
        self.loss_module.target_entropy  # noqa: B018 - materialises the buffer before any load
        self.target_updater = SoftUpdate(self.loss_module, tau=cfg.tau)
        self.actor_optim = torch.optim.Adam(
            trainable(self.loss_module.actor_network_params), lr=cfg.actor_lr
        )
        self.critic_optim = torch.optim.Adam(
            trainable(self.loss_module.qvalue_network_params), lr=cfg.critic_lr
        )
        self.alpha_optim = torch.optim.Adam([self.loss_module.log_alpha], lr=cfg.alpha_lr)
        self.replay, self._replay_rng = make_replay_buffer(
            cfg.buffer_size, cfg.batch_size, self.device, seed
        )
        self.frames_stored = 0  # transitions ever added to the replay buffer
        self.updates = 0  # gradient steps taken
        self._owed_updates = 0.0  # fractional gradient steps carried over (utd_ratio)

    # -- acting --------------------------------------------------------------------------------

    def behaviour(self, explore: bool) -> TensorDictModuleBase:
        """The actor: samples ``tanh(u)`` when exploring, returns ``tanh(loc)`` otherwise."""
        return behaviour(self.actor, explore=explore)

    def collector_policy(self, explore: bool = True) -> TensorDictModuleBase:
        """`behaviour`, its actions replaced by uniform ones until `warmup_steps` are stored."""
        if not explore:
            return self.behaviour(False)
        warmup = Warmup(max(0, self.config.warmup_steps - self.frames_stored))
        return behaviour(self.actor, warmup, explore=True)

    def policy(self) -> Policy:
        return ModulePolicy(self)

    # -- learning ------------------------------------------------------------------------------

    def critic_target(self, batch: TensorDictBase) -> torch.Tensor:
        """The soft TD(0) target of each transition (samples ``a' ~ pi(s')``)."""
        # SACLoss has no public accessor for its target; this is the one private call.
        return self.loss_module._compute_target_v2(batch.clone(False))

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """Store the collected transitions, then take ``utd_ratio`` gradient steps per env step."""
        data = to_replay(batch, self.device)
        self.actor_encoder.update_normalizer(data["observation"])
        sync_obs_stats(
            self.actor_encoder,
            self.loss_module.qvalue_network_params,
            self.loss_module.target_qvalue_network_params,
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
        out = self.loss_module(sample)
        # The three terms touch disjoint parameters (the actor loss sees detached critics, the
        # critic target is computed without grad, alpha enters the others as a constant), so one
        # backward pass on their sum gives each optimiser exactly its own gradient.
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        for optim in (self.actor_optim, self.critic_optim, self.alpha_optim):
            optim.zero_grad(set_to_none=True)
        total.backward()
        clip_and_step(self.critic_optim, cfg.max_grad_norm)
        clip_and_step(self.actor_optim, cfg.max_grad_norm)
        self.alpha_optim.step()
        self.target_updater.step()
        self.updates += 1
        return {
            "loss/critic": out["loss_qvalue"].item(),
            "loss/actor": out["loss_actor"].item(),
            "loss/alpha": out["loss_alpha"].item(),
            "train/alpha": out["alpha"].item(),
            "train/entropy": out["entropy"].item(),
        }

    # -- checkpoints ---------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Weights (online and target), log(alpha), optimiser states, counters; not the replay."""
        return {
            "loss_module": self.loss_module.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
            "alpha_optim": self.alpha_optim.state_dict(),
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
        self.alpha_optim.load_state_dict(state["alpha_optim"])
        self._replay_rng.set_state(state["replay_rng"])
        self.steps, self.updates = int(state["steps"]), int(state["updates"])
        self.frames_stored = int(state["frames_stored"])
        self._owed_updates = float(state["owed_updates"])
