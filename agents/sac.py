"""SAC: squashed-Gaussian actor, twin Q critics, automatic entropy tuning, uniform replay.

Haarnoja et al., "Soft Actor-Critic Algorithms and Applications" (2018): the v2 algorithm without a
separate state-value network, clipped double-Q targets, and a temperature alpha tuned so that the
policy entropy tracks ``target_entropy = -|A|`` (Sec. 5, Eq. 18).

Read top to bottom: config -> networks -> agent. The replay buffer, warm-up, update schedule and
Q critic are the same as DDPG's and come from `agents.off_policy`.

Observations. The actor and each of the two critics own an `ObsEncoder`. torchrl's `SACLoss`
stacks the critics' parameters (``qvalue_network_params`` has a leading dim of 2) and runs them
with `vmap`; the critic encoders are trained by the critic loss only, the actor's by the actor
loss only. The running normaliser lives in the actor's encoder and is copied into the stacked
critic encoders and their targets after each collected batch
(`agents.off_policy.sync_obs_stats`).

Bootstrapping. The soft target is
``r + gamma * (1 - terminated) * (min_i Q'_i(s', a') - alpha * log pi(a'|s'))``, ``a' ~ pi(s')``.
A truncated transition bootstraps; only ``("next", "terminated")`` stops it (torchrl's TD(0)
estimator reads that key, falling back to ``("next", "done")`` only when it is absent).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import gymnasium as gym
import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from agents.nets import ObsEncoder, mlp
from agents.off_policy import (
    OffPolicyAgent,
    OffPolicyConfig,
    QNetwork,
    action_dim_of,
    behaviour,
    clip_and_step,
    trainable,
)
from agents.search import Choice, Float

# ----------------------------------------------------------------------------------------------
# Config
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SACConfig(OffPolicyConfig):
    """Hyper-parameters of `SACAgent` (defaults: cleanrl's sac_continuous_action); the shared
    off-policy fields are `agents.off_policy.OffPolicyConfig`'s."""

    critic_lr: float = 1e-3
    """Adam learning rate of the twin critics."""
    alpha_lr: float = 1e-3
    """Adam learning rate of log(alpha), the entropy temperature."""
    alpha_init: float = 1.0
    """Initial entropy temperature alpha."""
    target_entropy: float | None = None
    """Entropy alpha is tuned toward; None means ``-|A|`` (the paper's heuristic)."""


#: What `arena tune sac` searches (after rl-zoo's SAC sampler).
SAC_SEARCH_SPACE = MappingProxyType(
    {
        "actor_lr": Float(1e-4, 3e-3, log=True),
        "critic_lr": Float(1e-4, 3e-3, log=True),
        "gamma": Choice((0.9, 0.95, 0.98, 0.99, 0.995)),
        "tau": Choice((0.001, 0.005, 0.01, 0.02, 0.05)),
        "batch_size": Choice((64, 128, 256, 512)),
        "warmup_steps": Choice((1_000, 2_500, 5_000, 10_000)),
        "alpha_init": Float(0.01, 1.0, log=True),
        "hidden": Choice(((256,), (256, 256))),
    }
)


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


class SACAgent(OffPolicyAgent):
    """SAC on torchrl's `SACLoss` (v2, two Q nets) + `SoftUpdate`; replay and scheduling from
    `OffPolicyAgent`."""

    name = "sac"
    description = "SAC: max-entropy actor-critic, twin Q critics, auto-tuned alpha (off-policy)."
    config_class = SACConfig
    search_space = SAC_SEARCH_SPACE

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

    # -- acting --------------------------------------------------------------------------------

    def behaviour(self, explore: bool) -> TensorDictModuleBase:
        """The actor: samples ``tanh(u)`` when exploring, returns ``tanh(loc)`` otherwise."""
        return behaviour(self.actor, explore=explore)

    # -- learning ------------------------------------------------------------------------------

    @torch.no_grad()
    def critic_target(self, batch: TensorDictBase) -> torch.Tensor:
        """The soft TD(0) target of each transition, as `SACLoss` computes it for its critic
        loss: ``r + gamma * (1 - terminated) * min_i (Q'_i(s', a') - alpha * log pi(a'|s'))``,
        ``a' ~ pi(s')`` (one draw from torch's global RNG, shared by both critics)."""
        lm = self.loss_module
        td = batch.clone(False)
        s_next = td.get("next").copy()
        with set_exploration_type(ExplorationType.RANDOM):
            # One draw scored on its pre-tanh value (what the loss does; inverting tanh is not).
            a_next, log_pi = self.actor.get_dist(s_next).rsample_and_log_prob()  # (B, A), (B,)
        s_next.set("action", a_next)
        q_next = []
        for params in lm.target_qvalue_network_params.unbind(0):  # the two target critics
            with params.to_module(lm.qvalue_network):
                q_next.append(lm.qvalue_network(s_next.copy())["state_action_value"])
        alpha = lm.log_alpha.exp()
        v_next = (torch.stack(q_next) - alpha * log_pi.unsqueeze(-1)).min(0).values  # (B, 1)
        # The loss's own TD(0) estimator: it stops bootstrapping on ("next", "terminated") only.
        td.set(("next", lm.value_estimator.tensor_keys.value), v_next)
        return lm.value_estimator.value_estimate(td).squeeze(-1)  # (B,)

    def _encoder_copies(self) -> tuple[TensorDictBase, ...]:
        return self.loss_module.qvalue_network_params, self.loss_module.target_qvalue_network_params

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
        return {
            "loss/critic": out["loss_qvalue"].item(),
            "loss/actor": out["loss_actor"].item(),
            "loss/alpha": out["loss_alpha"].item(),
            "train/alpha": out["alpha"].item(),
            "train/entropy": out["entropy"].item(),
        }

    # -- checkpoints ---------------------------------------------------------------------------

    def _saved_parts(self) -> dict[str, Any]:
        # Online and target weights and log(alpha) live in the loss module.
        return {
            "loss_module": self.loss_module,
            "actor_optim": self.actor_optim,
            "critic_optim": self.critic_optim,
            "alpha_optim": self.alpha_optim,
        }
