"""SAC: squashed-Gaussian actor, twin Q critics, automatic entropy tuning, uniform replay.

Haarnoja et al., "Soft Actor-Critic Algorithms and Applications" (2018): the v2 algorithm without a
separate state-value network, clipped double-Q targets, and a temperature alpha tuned so that the
policy entropy tracks ``target_entropy = -|A|`` (Sec. 5, Eq. 18).

Read top to bottom: config -> networks -> losses -> agent. The replay buffer, warm-up, update
schedule and the normaliser sync are the same as DDPG's and come from `agents.off_policy`.

Observations (``shared_encoder=True``, the default). One `ObsEncoder` serves the actor and both
critics, as in DrQ-v2 (Yarats et al., 2021, Sec. 3): the critic loss trains it, the actor reads
its features with the gradient stopped, and the target critics read the online encoder's
features of s' (the encoder has no target copy). Per gradient step the encoder then runs twice
(s with grad, s' without) instead of eight times with one encoder per network, and the update is
written on plain tensors (`SharedEncoderSACLoss`): on the swordfight env's spaces it takes less
than half the time of the layout below (``benchmarks/train_speed.py --update``).

``shared_encoder=False`` is the layout before that field existed, kept so that its checkpoints
load and resume (a stored config without the field means False, `SACConfig.legacy_values`): the
actor and each critic own an encoder, and torchrl's `SACLoss` stacks the critics' parameters and
runs them with `vmap`. The running normaliser lives in the actor's encoder and is copied into the
stacked critic encoders and their targets after each collected batch
(`agents.off_policy.sync_obs_stats`).

Bootstrapping. The soft target is
``r + gamma * (1 - terminated) * (min_i Q'_i(s', a') - alpha * log pi(a'|s'))``, ``a' ~ pi(s')``.
A truncated transition bootstraps; only ``("next", "terminated")`` stops it (torchrl's TD(0)
estimator reads that key, falling back to ``("next", "done")`` only when it is absent; the shared
layout reads it directly).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import partial
from types import MappingProxyType
from typing import Any, ClassVar

import gymnasium as gym
import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from agents.base import rng_devices
from agents.errors import ConfigError
from agents.nets import (
    ObsEncoder,
    TanhGaussianPolicy,
    mlp,
    safe_tanh,
    tanh_normal_log_prob_at,
)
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
class SACConfig(OffPolicyConfig):
    """Hyper-parameters of `SACAgent` (defaults: cleanrl's sac_continuous_action); the shared
    off-policy fields are `agents.off_policy.OffPolicyConfig`'s."""

    critic_lr: float = 1e-3
    """Adam learning rate of the twin critics (and of the shared encoder)."""
    alpha_lr: float = 1e-3
    """Adam learning rate of log(alpha), the entropy temperature."""
    alpha_init: float = 1.0
    """Initial entropy temperature alpha."""
    init_std: float = 1.0
    """The actor's pre-tanh std where its scale output is 0 (torchrl's biased softplus); with
    ``actor_init`` small, the std it starts with."""
    target_entropy: float | None = None
    """Entropy alpha is tuned toward; None means ``-|A|`` (the paper's heuristic)."""
    backup_entropy: bool = True
    """Keep the entropy bonus in the critic's target (the paper's soft Q). False: the critics
    learn the env's return alone and only the actor's loss holds the bonus (jaxrl's
    ``backup_entropy=False``). With a negative target entropy the bonus ``-alpha * log pi`` is a
    cost per step, so in an env that ends on a fall the soft return is highest for falling at
    once; without the backup, staying up is worth what the env's rewards say. Shared-encoder
    layout only."""
    critic_layer_norm: bool = False
    """A `nn.LayerNorm` after each hidden layer of the twin critics, before its ReLU (RLPD, Ball
    et al. 2023, Sec. 3.2): it bounds the Q values a critic can reach from the features, which
    keeps it from diverging where its targets extrapolate to actions the buffer never saw.
    Shared-encoder layout only."""
    shared_encoder: bool = True
    """One encoder for the actor and both critics, trained by the critic loss (DrQ-v2); False:
    one encoder per network on torchrl's `SACLoss` (the layout of older checkpoints)."""

    #: What a stored config that predates a field means by its absence (`agents.checkpoint`).
    legacy_values: ClassVar[Mapping[str, Any]] = MappingProxyType({"shared_encoder": False})


#: What `arena tune sac` searches (after rl-zoo's SAC sampler).
SAC_SEARCH_SPACE = MappingProxyType(
    {
        **OFF_POLICY_SEARCH_SPACE,
        "alpha_init": Float(0.01, 1.0, log=True),
        "hidden": Choice(((256,), (256, 256))),
    }
)


# ----------------------------------------------------------------------------------------------
# Networks
# ----------------------------------------------------------------------------------------------


class GaussianActorNet(nn.Module):
    """``s -> (loc, scale)`` of the pre-tanh Gaussian: encoder -> MLP -> softplus scale."""

    def __init__(
        self,
        encoder: ObsEncoder,
        action_dim: int,
        hidden: tuple[int, ...],
        init_std: float = 1.0,
    ):
        super().__init__()
        self.encoder = encoder
        self.head = mlp(encoder.out_dim, 2 * action_dim, hidden)
        # Splits the last dim in two; scale = softplus(x + bias) + 1e-4, `init_std` at x == 0.
        self.extract = NormalParamExtractor(
            scale_mapping=f"biased_softplus_{init_std}", scale_lb=1e-4
        )

    def forward(self, obs) -> tuple[torch.Tensor, torch.Tensor]:
        return self.from_features(self.encoder(obs))  # (*B, A), (*B, A)

    def from_features(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The head alone, on encoder features ``(*B, F)``."""
        return self.extract(self.head(features))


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


class TwinQ(nn.Module):
    """``(features, a) -> (Q_1, Q_2)``: two independently initialised MLP heads on one set of
    encoder features."""

    def __init__(
        self,
        feature_dim: int,
        action_dim: int,
        hidden: tuple[int, ...],
        *,
        layer_norm: bool = False,
    ):
        super().__init__()
        self.heads = nn.ModuleList(
            mlp(feature_dim + action_dim, 1, hidden, layer_norm=layer_norm) for _ in range(2)
        )

    def forward(
        self, features: torch.Tensor, action: torch.Tensor, *, frozen: bool = False
    ) -> torch.Tensor:
        """``(2, B)`` values; ``frozen``: through detached weights, so that gradients reach
        the inputs (the actor's action) and not the critics."""
        x = torch.cat([features, action], dim=-1)  # (B, F + A)
        qs = []
        for head in self.heads:
            h = x
            for layer in head:
                if frozen and isinstance(layer, nn.Linear):
                    h = nn.functional.linear(h, layer.weight.detach(), layer.bias.detach())
                elif frozen and isinstance(layer, nn.LayerNorm):
                    w, b = layer.weight.detach(), layer.bias.detach()
                    h = nn.functional.layer_norm(h, layer.normalized_shape, w, b, layer.eps)
                else:
                    h = layer(h)
            qs.append(h)
        return torch.cat(qs, dim=-1).T  # (2, B)


# ----------------------------------------------------------------------------------------------
# Losses
# ----------------------------------------------------------------------------------------------


class SharedEncoderSACLoss(nn.Module):
    """The shared-encoder layout's networks and SAC's three losses, on plain tensors.

    Holds the actor (whose `encoder` is the one every network reads), the twin critics, their
    Polyak target heads and ``log_alpha``. ``forward(sample)`` returns the same named terms as
    torchrl's `SACLoss`: ``loss_qvalue`` (``sum_i mean_b (Q_i(s, a) - y)^2``), ``loss_actor``
    (``mean_b alpha * log pi(a|s) - min_i Q_i(s, a)``, ``a ~ pi(s)``, the Q term divided by
    its batch's mean ``|Q|`` with `q_normalize`, plus ``action_l2`` times `behaviour_loss`),
    ``loss_alpha``
    (``-mean_b log_alpha * (log pi + target_entropy)``), ``alpha`` and ``entropy``. The three
    losses touch disjoint parameters, so one backward pass on their sum trains each part.
    """

    def __init__(
        self,
        actor: GaussianActorNet,
        critic: TwinQ,
        *,
        alpha_init: float,
        gamma: float,
        target_entropy: float,
        backup_entropy: bool = True,
        action_l2: float = 0.0,
        behaviour_on_own_rows: bool = True,
        q_normalize: bool = False,
    ):
        super().__init__()
        self.actor, self.critic = actor, critic
        self.action_l2, self.behaviour_on_own_rows = action_l2, behaviour_on_own_rows
        self.q_normalize = q_normalize
        self.critic_target = copy.deepcopy(critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(alpha_init)))
        self.gamma, self.target_entropy = gamma, target_entropy
        self.backup_entropy = backup_entropy

    @property
    def encoder(self) -> ObsEncoder:
        """The encoder every network reads (the critic loss trains it)."""
        return self.actor.encoder

    def sample_action(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``a ~ pi(.|s)`` and ``log pi(a|s)`` from features ``(B, F)``: ``(B, A)``, ``(B,)``.
        One draw scored on its pre-tanh value (what torchrl's loss does; inverting tanh is not):
        torchrl's ``TanhNormal(loc, scale).rsample_and_log_prob()`` on plain tensors (the same
        draw; building the distribution took a seventh of a Pendulum-v1 run). The one
        difference: where tanh saturates (``|a| > 1 - 1e-6``) the clamp passes no gradient,
        where torchrl's safe tanh passes ``1 - a^2``, about 2e-6.
        """
        loc, scale = self.actor.from_features(features)
        u = loc + scale * torch.randn_like(loc)
        return safe_tanh(u), tanh_normal_log_prob_at(u, loc, scale)

    @torch.no_grad()
    def target(self, next_features: torch.Tensor, reward: torch.Tensor, terminated: torch.Tensor):
        """``y = r + gamma * (1 - terminated) * min_i (Q'_i(s', a') - alpha * log pi(a'|s'))``
        from s' features ``(B, F)``, rewards and flags ``(B,)``: ``(B,)`` (without the
        ``alpha * log pi`` term when not `backup_entropy`). A truncated transition bootstraps;
        only termination stops it."""
        a_next, log_pi = self.sample_action(next_features)  # (B, A), (B,)
        v_next = self.critic_target(next_features, a_next).min(0).values  # (B,)
        if self.backup_entropy:
            v_next = v_next - self.log_alpha.exp() * log_pi
        return reward + self.gamma * (~terminated).to(reward.dtype) * v_next

    def forward(self, sample: TensorDictBase) -> dict[str, torch.Tensor]:
        nxt = sample.get("next")
        features = self.encoder(sample.get("observation"))  # (B, F): grad from the critic only
        with torch.no_grad():
            next_features = self.encoder(nxt.get("observation"))  # (B, F)
        y = self.target(next_features, nxt.get("reward")[..., 0], nxt.get("terminated")[..., 0])
        loss_q = (self.critic(features, sample.get("action")) - y).square().sum(0).mean()

        detached = features.detach()  # the actor loss stops at the encoder
        action, log_pi = self.sample_action(detached)  # (B, A), (B,)
        q_pi = self.critic(detached, action, frozen=True).min(0).values  # (B,)
        alpha = self.log_alpha.exp().detach()
        q_term = q_pi.mean()
        if self.q_normalize:
            q_term = q_term / q_pi.detach().abs().mean().clamp(min=1.0)
        loss_actor = (alpha * log_pi).mean() - q_term
        if self.action_l2:
            pull = behaviour_loss(action, sample, self.behaviour_on_own_rows)
            loss_actor = loss_actor + self.action_l2 * pull
        log_pi = log_pi.detach()
        loss_alpha = -(self.log_alpha * (log_pi + self.target_entropy)).mean()
        return {
            "loss_qvalue": loss_q,
            "loss_actor": loss_actor,
            "loss_alpha": loss_alpha,
            "alpha": alpha,
            "entropy": -log_pi.mean(),
        }

    @torch.no_grad()
    def update_targets(self, tau: float) -> None:
        """Polyak step of the target critics: ``target <- (1 - tau) * target + tau * online``."""
        online, target = list(self.critic.parameters()), list(self.critic_target.parameters())
        torch._foreach_lerp_(target, online, tau)


# ----------------------------------------------------------------------------------------------
# Agent
# ----------------------------------------------------------------------------------------------


class SACAgent(OffPolicyAgent):
    """SAC with a shared encoder on `SharedEncoderSACLoss`, or one encoder per network on
    torchrl's `SACLoss` + `SoftUpdate`; replay and scheduling from `OffPolicyAgent`."""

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

        def encoder() -> ObsEncoder:
            return ObsEncoder(observation_space, cfg.encoder_dim, cfg.normalize_obs)

        with torch.random.fork_rng(devices=rng_devices(self.device)):
            torch.manual_seed(seed)
            actor_net = GaussianActorNet(encoder(), act_dim, cfg.hidden, cfg.init_std)
            actor_net = actor_net.to(self.device)
            init_output_layer(actor_net.head, cfg.actor_init)
            if cfg.shared_encoder:
                twin = TwinQ(
                    cfg.encoder_dim, act_dim, cfg.hidden, layer_norm=cfg.critic_layer_norm
                ).to(self.device)
            else:
                q_nets = [QNetwork(observation_space, act_dim, cfg) for _ in range(2)]
                q_nets = [q.to(self.device) for q in q_nets]
        self.actor_encoder = actor_net.encoder  # owns the normaliser statistics
        self.actor_net = actor_net
        self.actor = make_actor(actor_net)
        if cfg.shared_encoder:
            # A play-only file keeps the actor (the encoder is its) and alpha: the twin critic's
            # heads and their targets are for training alone (3.7 MB -> 1.5 MB on the swordfight
            # env's spaces). The older layout keeps everything.
            self.training_only = type(self).training_only | {
                "loss_module/critic.",
                "loss_module/critic_target.",
            }
            self.loss_module = SharedEncoderSACLoss(
                actor_net,
                twin,
                alpha_init=cfg.alpha_init,
                gamma=cfg.gamma,
                target_entropy=target_entropy,
                backup_entropy=cfg.backup_entropy,
                action_l2=cfg.action_l2,
                behaviour_on_own_rows=cfg.behaviour_on_own_rows,
                q_normalize=cfg.q_normalize,
            ).to(self.device)  # the networks are there already; log_alpha joins them
            actor_params = list(actor_net.head.parameters())
            critic_params = [*actor_net.encoder.parameters(), *twin.parameters()]
            self._update_targets = partial(self.loss_module.update_targets, cfg.tau)
        else:
            if not cfg.backup_entropy:
                raise ConfigError("SAC: backup_entropy=False needs shared_encoder=True")
            if cfg.action_l2:
                raise ConfigError("SAC: action_l2 needs shared_encoder=True")
            if cfg.q_normalize:
                raise ConfigError("SAC: q_normalize needs shared_encoder=True")
            if cfg.critic_layer_norm:
                raise ConfigError("SAC: critic_layer_norm needs shared_encoder=True")
            self.loss_module = self._legacy_loss(actor_net, q_nets, target_entropy)
            actor_params = trainable(self.loss_module.actor_network_params)
            critic_params = trainable(self.loss_module.qvalue_network_params)
            self._update_targets = SoftUpdate(self.loss_module, tau=cfg.tau).step
        # fused: one kernel per optimiser step instead of a dozen per parameter, a third of the
        # time (the older layout keeps the optimisers it was trained with).
        fused = {"fused": True} if cfg.shared_encoder else {}
        self.actor_optim = torch.optim.Adam(actor_params, lr=cfg.actor_lr, **fused)
        self.critic_optim = torch.optim.Adam(critic_params, lr=cfg.critic_lr, **fused)
        self.alpha_optim = torch.optim.Adam([self.loss_module.log_alpha], lr=cfg.alpha_lr)

    def _legacy_loss(
        self, actor_net: GaussianActorNet, q_nets: list[QNetwork], target_entropy: float
    ) -> SACLoss:
        """torchrl's `SACLoss` over the actor and two critics with their own encoders."""
        critics = [
            TensorDictModule(q, in_keys=["observation", "action"], out_keys=["state_action_value"])
            for q in q_nets
        ]
        loss = SACLoss(
            self.actor,
            critics,  # two independently initialised critics, stacked into one parameter set
            num_qvalue_nets=2,
            loss_function="l2",
            alpha_init=self.config.alpha_init,
            target_entropy=target_entropy,
        )
        loss.make_value_estimator(ValueEstimators.TD0, gamma=self.config.gamma)
        loss.target_entropy  # noqa: B018 - materialises the buffer before any load
        return loss

    # -- acting --------------------------------------------------------------------------------

    def behaviour(self, explore: bool) -> TensorDictModuleBase:
        """The actor: samples ``tanh(u)`` when exploring, returns ``tanh(loc)`` otherwise (the
        actions of `actor`, torchrl's `ProbabilisticActor`, on plain tensors: its tensordict
        plumbing was 60% of the collection time on Pendulum-v1)."""
        return TanhGaussianPolicy(self.actor_net, explore, log_prob=False)

    # -- learning ------------------------------------------------------------------------------

    @torch.no_grad()
    def critic_target(self, batch: TensorDictBase) -> torch.Tensor:
        """The soft TD(0) target of each transition, as the loss computes it for its critic
        loss: ``r + gamma * (1 - terminated) * min_i (Q'_i(s', a') - alpha * log pi(a'|s'))``,
        ``a' ~ pi(s')`` (one draw from torch's global RNG, shared by both critics)."""
        lm = self.loss_module
        if isinstance(lm, SharedEncoderSACLoss):
            nxt = batch.get("next")
            features = lm.encoder(nxt.get("observation"))
            return lm.target(features, nxt.get("reward")[..., 0], nxt.get("terminated")[..., 0])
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
        lm = self.loss_module
        if isinstance(lm, SharedEncoderSACLoss):
            return ()  # one encoder, no copies
        return lm.qvalue_network_params, lm.target_qvalue_network_params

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
        self._update_targets()
        keys = ("loss_qvalue", "loss_actor", "loss_alpha", "alpha", "entropy")
        values = torch.stack([out[k].detach().reshape(()) for k in keys]).tolist()  # one sync
        names = ("loss/critic", "loss/actor", "loss/alpha", "train/alpha", "train/entropy")
        return dict(zip(names, values, strict=True))

    # -- checkpoints ---------------------------------------------------------------------------

    def _saved_parts(self) -> dict[str, Any]:
        # Online and target weights and log(alpha) live in the loss module.
        return {
            "loss_module": self.loss_module,
            "actor_optim": self.actor_optim,
            "critic_optim": self.critic_optim,
            "alpha_optim": self.alpha_optim,
        }
