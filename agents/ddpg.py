"""DDPG: deterministic actor, Q critic, target networks and a uniform replay buffer.

Lillicrap et al., "Continuous control with deep reinforcement learning" (2016), with the
cleanrl-style defaults that make it work (Gaussian instead of OU exploration noise, a warm-up of
uniform random actions, Polyak target updates every gradient step).

Read top to bottom: config -> networks -> agent. The replay buffer, warm-up, update schedule and
Q critic are shared with `agents.sac` and live in `agents.off_policy`.

Observations. The actor and the critic each own an `ObsEncoder` (vector, image or dict
observations), so the critic loss shapes only the critic's features and the actor loss only the
actor's (SB3's ``share_features_extractor=False``). The running observation normaliser lives in
the actor's encoder; after every collected batch its statistics are copied into the critic's
encoder and into every target copy, so all networks see the same normalised input.

Bootstrapping. The critic target is ``r + gamma * (1 - terminated) * Q'(s', mu'(s'))``: a
transition cut by a time limit (``("next", "truncated")``, hence ``("next", "done")``) still
bootstraps; only a true termination does not: `DDPGAgent.critic_target` reads
``("next", "terminated")``, which the replay buffer always stores (see
`agents.off_policy.REPLAY_KEYS`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import gymnasium as gym
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from agents.base import rng_devices
from agents.nets import DeterministicPolicy, ObsEncoder, mlp
from agents.off_policy import (
    OFF_POLICY_SEARCH_SPACE,
    OffPolicyAgent,
    OffPolicyConfig,
    QNetwork,
    action_dim_of,
    behaviour_loss,
    clip_and_step,
    init_output_layer,
    trainable,
)
from agents.search import Choice, Float

# ----------------------------------------------------------------------------------------------
# Config
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DDPGConfig(OffPolicyConfig):
    """Hyper-parameters of `DDPGAgent` (defaults: cleanrl's ddpg_continuous_action); the shared
    off-policy fields are `agents.off_policy.OffPolicyConfig`'s."""

    exploration_noise: float = 0.1
    """Std of the Gaussian noise added to actions in [-1, 1] when exploring."""


#: What `arena tune ddpg` searches (after rl-zoo's TD3/DDPG sampler).
DDPG_SEARCH_SPACE = MappingProxyType(
    {
        **OFF_POLICY_SEARCH_SPACE,
        "exploration_noise": Float(0.05, 0.5),
        "hidden": Choice(((256,), (256, 256))),
    }
)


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


# ----------------------------------------------------------------------------------------------
# Agent
# ----------------------------------------------------------------------------------------------


class DDPGAgent(OffPolicyAgent):
    """DDPG: torchrl's `DDPGLoss` holds the networks and their targets, the gradient step runs
    on plain tensors; replay and scheduling from `OffPolicyAgent`."""

    name = "ddpg"
    description = "DDPG: deterministic actor-critic with target networks and replay (off-policy)."
    config_class = DDPGConfig
    search_space = DDPG_SEARCH_SPACE
    #: A play-only file keeps the actor alone of the loss module's networks: the critic and
    #: both targets share no parameter with it (`agents.checkpoint`, ``ENTRY/PREFIX``).
    training_only = OffPolicyAgent.training_only | {
        f"loss_module/{part}."
        for part in (
            "value_network_params",
            "target_value_network_params",
            "target_actor_network_params",
        )
    }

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

        with torch.random.fork_rng(devices=rng_devices(self.device)):
            torch.manual_seed(seed)
            actor_net = DeterministicActor(observation_space, act_dim, cfg).to(self.device)
            init_output_layer(actor_net.head, cfg.actor_init)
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
        lm = self.loss_module
        # The targets mu' and Q' as networks of their own, bound once to the loss module's
        # target parameters: the same tensors, which the Polyak step, the normaliser sync and a
        # checkpoint's load all write in place. Swapping them in with `to_module` for every
        # target and looking up the step's tensors by key were 6% of a gradient step.
        self._target_actor = _bound_copy(actor_net, lm.target_actor_network_params)
        self._target_critic = _bound_copy(critic_net, lm.target_value_network_params)
        self._polyak_pairs = [
            (list(target.values(True, True)), [online[k] for k in target.keys(True, True)])
            for online, target in (
                (lm.actor_network_params, lm.target_actor_network_params),
                (lm.value_network_params, lm.target_value_network_params),
            )
        ]
        # fused: one kernel per step for all parameters; per-parameter Adam was 13% of a
        # Pendulum-v1 run (`benchmarks/learn.py --speed-rounds`).
        self.actor_optim = torch.optim.Adam(
            trainable(self.loss_module.actor_network_params), lr=cfg.actor_lr, fused=True
        )
        self.critic_optim = torch.optim.Adam(
            trainable(self.loss_module.value_network_params), lr=cfg.critic_lr, fused=True
        )

    # -- acting --------------------------------------------------------------------------------

    def behaviour(self, explore: bool) -> TensorDictModuleBase:
        """Actor (+ Gaussian noise when exploring), reading "observation", writing "action": the
        actions of `actor` and torchrl's `AdditiveGaussianModule` on plain tensors (their
        tensordict plumbing was most of the collection time on Pendulum-v1)."""
        noise = float(self.config.exploration_noise) if explore else None
        return DeterministicPolicy(self.actor.module, noise)

    # -- learning ------------------------------------------------------------------------------

    def critic_target(self, batch: TensorDictBase) -> torch.Tensor:
        """``r + gamma * (1 - terminated) * Q'(s', mu'(s'))`` for a batch of transitions."""
        with torch.no_grad():
            next_obs = batch["next", "observation"]
            next_action = self._target_actor(next_obs)
            q_next = self._target_critic(next_obs, next_action).reshape(-1)  # (B,)
            reward = batch["next", "reward"].reshape(-1)
            live = ~batch["next", "terminated"].reshape(-1)
            return reward + self.config.gamma * live * q_next

    def _encoder_copies(self) -> tuple[TensorDictBase, ...]:
        lm = self.loss_module
        return (
            lm.value_network_params,
            lm.target_actor_network_params,
            lm.target_value_network_params,
        )

    def _gradient_step(self, sample: TensorDictBase) -> dict[str, float]:
        """torchrl's `DDPGLoss` terms on plain tensors, then `SoftUpdate`'s step: the online
        networks are the loss module's own (same parameters), the targets its target parameters
        swapped in for the target's forward; the TensorDict plumbing around the terms took a
        third of a Pendulum-v1 run's time (tests/test_offpolicy.py checks a step against
        torchrl's)."""
        cfg = self.config
        actor_net, critic_net = self.actor.module, self.critic.module
        obs = sample["observation"]
        target = self.critic_target(sample)  # (B,)
        # Critic first, then the actor against the updated critic (as in the paper).
        q = critic_net(obs, sample["action"]).reshape(-1)  # (B,)
        loss_critic = (q - target).square().mean()
        self.critic_optim.zero_grad(set_to_none=True)
        loss_critic.backward()
        clip_and_step(self.critic_optim, cfg.max_grad_norm)
        action = actor_net(obs)  # (B, A)
        critic_net.requires_grad_(False)  # the actor loss moves mu only
        try:
            loss_actor = -critic_net(obs, action).mean()
        finally:
            critic_net.requires_grad_(True)
        if cfg.q_normalize:
            loss_actor = loss_actor / q.detach().abs().mean().clamp(min=1.0)
        if cfg.action_l2:
            pull = behaviour_loss(action, sample, cfg.behaviour_on_own_rows)
            loss_actor = loss_actor + cfg.action_l2 * pull
        self.actor_optim.zero_grad(set_to_none=True)
        loss_actor.backward()
        clip_and_step(self.actor_optim, cfg.max_grad_norm)
        self._soft_update(cfg.tau)
        stats = torch.stack([loss_critic.detach(), loss_actor.detach(), q.detach().mean()])
        return dict(zip(("loss/critic", "loss/actor", "train/q_mean"), stats.tolist(), strict=True))

    @torch.no_grad()
    def _soft_update(self, tau: float) -> None:
        """`SoftUpdate.step` (``target <- target + tau * (online - target)`` on every entry,
        buffers included), as one foreach call per network: its TensorDict plumbing was 6% of a
        Pendulum-v1 run. The `SoftUpdate` built in ``__init__`` still initialises the targets
        and tells the loss module that they are updated."""
        for target, online in self._polyak_pairs:
            torch._foreach_lerp_(target, online, tau)

    # -- checkpoints ---------------------------------------------------------------------------

    def _saved_parts(self) -> dict[str, Any]:
        # Online and target weights live in the loss module.
        return {
            "loss_module": self.loss_module,
            "actor_optim": self.actor_optim,
            "critic_optim": self.critic_optim,
        }


def _bound_copy(net: nn.Module, params: TensorDictBase) -> nn.Module:
    """A copy of `net` whose parameters and buffers are the tensors of `params` (a loss
    module's target entry, keyed from the tensordict module as ``module.…``), not copies."""
    target = copy.deepcopy(net)
    params.get("module").to_module(target)
    return target
