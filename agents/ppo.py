"""PPO with a clipped surrogate (Schulman et al. 2017, https://arxiv.org/abs/1707.06347).

Read top to bottom: config -> networks -> loss -> agent.

- Actions: a tanh-squashed Gaussian (torchrl `TanhNormal`) in ``[-1, 1]``; the mean comes from
  the network, the log std is a state-independent parameter (as in the paper's MuJoCo setup).
  Acting greedily gives ``tanh(mean)``.
- Actor and critic each own an `ObsEncoder` (CNN for images, running-normalised vectors); they do
  not share weights, so the value loss cannot disturb the policy's features (cleanrl's default for
  continuous control).
- Advantages: torchrl's `GAE` over the whole ``[N_envs, T]`` rollout, once per update.
  Truncation vs termination: GAE bootstraps ``r + gamma * V(s')`` unless ``("next",
  "terminated")``; its lambda-trace stops at ``("next", "done")``. The collector stores the real
  final observation of a truncated episode in ``("next", "observation")`` (the reset observation
  goes to the next step's root), so ``V(s')`` is the value of the state where time ran out —
  "bootstrap on truncated, not on terminated".
- Loss: torchrl's `ClipPPOLoss` terms (surrogate + value + entropy), computed by `ppo_loss` on
  plain tensors, minibatch epochs, per-minibatch advantage normalisation, global gradient-norm
  clipping. The actor acts through `agents.nets.TanhGaussianPolicy`, the same tanh-Gaussian as
  torchrl's `TanhNormal`, also on plain tensors. torchrl's modules and loss on TensorDicts made
  our PPO take 3.6x Stable-Baselines3's time per step on Pendulum-v1; the math is torchrl's (a
  test checks `ppo_loss` against `ClipPPOLoss`), and the actor is still a torchrl
  `ProbabilisticActor`, so checkpoints keep their layout.
- Kickstarting (`set_teacher`, Schmitt et al. 2018): the teacher's greedy actions on the
  rollout's observations, once per update; every minibatch adds ``teacher_coef`` times the
  distillation term (`distill_loss`) on the actor's mean, read from the loss's own actor call.
- Observation normalisation: the encoders' running statistics are updated once per rollout, at
  the *end* of `update`, so the log-probs stored at collection, the GAE values and every epoch's
  loss see the same normalisation.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives.value import GAE

from agents.base import Agent, Policy, Teacher, rng_devices
from agents.errors import ConfigError
from agents.nets import (
    LOG_PROB_KEY,
    ObsEncoder,
    TanhGaussianPolicy,
    mlp,
    tanh_normal_log_prob,
    tanh_normal_log_prob_at,
)
from agents.policy import ModulePolicy
from agents.search import Choice, Float, Int

# --------------------------------------------------------------------------------------------
# Config


@dataclass(frozen=True)
class PPOConfig:
    """Hyper-parameters of `PPOAgent` (defaults: cleanrl's continuous PPO, smaller nets)."""

    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda (bias/variance trade-off of the advantage)."""
    clip_epsilon: float = 0.2
    """Surrogate clipping range: the ratio pi/pi_old is clipped to [1 - eps, 1 + eps]."""
    epochs: int = 10
    """Passes over each rollout."""
    minibatch_size: int = 256
    """Transitions per gradient step (the rollout is shuffled and split)."""
    lr: float = 3e-4
    """Adam learning rate (actor and critic)."""
    entropy_coeff: float = 0.0
    """Weight of the entropy bonus (Monte-Carlo estimate for the tanh-Gaussian)."""
    critic_coeff: float = 0.5
    """Weight of the value loss."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    normalize_advantage: bool = True
    """Standardise advantages per minibatch."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden sizes of the actor and critic heads (after the encoder)."""
    encoder_dim: int = 64
    """Feature size of each `ObsEncoder`."""
    normalize_obs: bool = True
    """Running mean/std normalisation of vector observations."""
    share_encoder: bool = False
    """One `ObsEncoder` for actor and critic (the value loss then also trains the features;
    helps on images, where it halves the CNN cost too)."""
    init_log_std: float = -0.5
    """Initial log std of the pre-tanh Gaussian."""
    target_kl: float | None = None
    """Stop a rollout's epochs early once an epoch's mean approximate KL to the behaviour
    policy exceeds ``1.5 * target_kl`` (SB3's rule; None: always run every epoch). Keeps updates
    inside the trust region when a small std makes every step of the mean a large ratio."""
    teacher_coef: float = 1.0
    """With a teacher (kickstarting, ``arena train --set teacher=ENTRANT``): weight of the
    distillation term, the KL from the teacher's greedy action to the policy's Gaussian with the
    policy's own std, ``sum_i (loc_i - atanh(a_i))^2 / (2 std_i^2)`` (gradient to the mean only,
    so the teacher does not shrink the exploration), added to every minibatch's loss."""


#: What `arena tune ppo` searches (after rl-zoo's PPO sampler, without its rollout length,
#: which is the train config's ``frames_per_batch``: add it with ``--space``).
PPO_SEARCH_SPACE = MappingProxyType(
    {
        "lr": Float(1e-5, 3e-3, log=True),
        "gamma": Choice((0.9, 0.95, 0.98, 0.99, 0.995, 0.999)),
        "gae_lambda": Choice((0.8, 0.9, 0.95, 0.98, 1.0)),
        "clip_epsilon": Choice((0.1, 0.2, 0.3)),
        "epochs": Int(3, 20),
        "minibatch_size": Choice((64, 128, 256, 512)),
        "entropy_coeff": Float(1e-8, 1e-2, log=True),
        "max_grad_norm": Choice((0.3, 0.5, 1.0, 2.0)),
        "init_log_std": Float(-3.0, 0.0),
        "hidden": Choice(((64,), (64, 64), (128, 128))),
    }
)


# --------------------------------------------------------------------------------------------
# Networks


class GaussianActorNet(nn.Module):
    """obs -> (loc, scale) of the pre-tanh Gaussian; scale is a state-independent parameter."""

    def __init__(self, encoder: ObsEncoder, action_dim: int, config: PPOConfig):
        super().__init__()
        self.encoder = encoder
        self.head = mlp(encoder.out_dim, action_dim, config.hidden, nn.Tanh)
        # Small last layer: the initial policy is near-uniform around 0 (cleanrl's std=0.01 init).
        nn.init.orthogonal_(self.head[-1].weight, gain=0.01)
        nn.init.zeros_(self.head[-1].bias)
        self.log_std = nn.Parameter(torch.full((action_dim,), config.init_log_std))

    def forward(self, obs) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.head(self.encoder(obs))  # (*B, A)
        scale = self.log_std.clamp(-5.0, 2.0).exp().expand_as(loc)  # (*B, A)
        return loc, scale


class ValueNet(nn.Module):
    """obs -> V(obs) of shape (*B, 1)."""

    def __init__(self, encoder: ObsEncoder, config: PPOConfig):
        super().__init__()
        self.encoder = encoder
        self.head = mlp(encoder.out_dim, 1, config.hidden, nn.Tanh)

    def forward(self, obs) -> torch.Tensor:
        return self.head(self.encoder(obs))


def make_networks(
    observation_space: gym.Space,
    action_dim: int,
    config: PPOConfig,
    actor_features: Callable[[ObsEncoder], nn.Module] | None = None,
) -> tuple[ProbabilisticActor, ValueOperator]:
    """The actor (a torchrl `ProbabilisticActor`: reads ``"observation"``, writes ``"action"``
    and its log-prob) and the critic (a `ValueOperator`: writes ``"state_value"``).

    ``actor_features(encoder)`` may wrap the actor's encoder in a module with the same interface
    (``out_dim``, ``forward(obs)``), as I2A does with its imagination core."""

    def encoder() -> ObsEncoder:
        return ObsEncoder(observation_space, config.encoder_dim, config.normalize_obs)

    actor_encoder = encoder()
    critic_encoder = actor_encoder if config.share_encoder else encoder()
    features = actor_features(actor_encoder) if actor_features else actor_encoder
    net = TensorDictModule(
        GaussianActorNet(features, action_dim, config),
        in_keys=["observation"],
        out_keys=["loc", "scale"],
    )
    actor = ProbabilisticActor(
        net,
        in_keys=["loc", "scale"],
        out_keys=["action"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=True,
    )
    critic = ValueOperator(ValueNet(critic_encoder, config), in_keys=["observation"])
    return actor, critic


# --------------------------------------------------------------------------------------------
# Loss


def make_gae(critic: ValueOperator, config: PPOConfig) -> GAE:
    """torchrl's GAE estimator: fills ``"advantage"``/``"value_target"`` of a rollout."""
    return GAE(gamma=config.gamma, lmbda=config.gae_lambda, value_network=critic, average_gae=False)


@dataclass
class Minibatch:
    """A minibatch of a rollout, as plain tensors (``obs`` a TensorDict for Dict spaces)."""

    obs: torch.Tensor | TensorDictBase  # (B, ...)
    action: torch.Tensor  # (B, A)
    log_prob: torch.Tensor  # (B,), at collection
    advantage: torch.Tensor  # (B,)
    value_target: torch.Tensor  # (B,)

    @classmethod
    def of(cls, flat: TensorDictBase) -> Minibatch:
        """The rows of a flat rollout after GAE (``"advantage"``, ``"value_target"``)."""
        return cls(
            obs=flat["observation"],
            action=flat["action"],
            log_prob=flat[LOG_PROB_KEY].reshape(-1).detach(),
            advantage=flat["advantage"].reshape(-1),
            value_target=flat["value_target"].reshape(-1),
        )

    def __getitem__(self, idx: torch.Tensor) -> Minibatch:
        return Minibatch(*(getattr(self, f.name)[idx] for f in dataclasses.fields(self)))


def ppo_loss(
    actor_net: nn.Module, value_net: nn.Module, mb: Minibatch, config: PPOConfig
) -> dict[str, torch.Tensor]:
    """torchrl's `ClipPPOLoss` terms on plain tensors (tests/test_ppo.py checks them against it):
    ``loss_objective`` (clipped surrogate on the per-minibatch standardised advantage),
    ``loss_critic`` (``critic_coeff`` times the squared error), ``loss_entropy`` (with an
    entropy bonus: minus its coefficient times a one-sample estimate), and the diagnostics
    ``clip_fraction`` and ``kl_approx``; ``loc`` is the actor's mean (for a teacher's term)."""
    loc, scale = actor_net(mb.obs)  # (B, A) each
    log_prob = tanh_normal_log_prob(loc, scale, mb.action)  # (B,)
    advantage = mb.advantage
    if config.normalize_advantage and advantage.numel() > 1:
        advantage = (advantage - advantage.mean()) / advantage.std().clamp_min(_STD_EPS)
    log_weight = log_prob - mb.log_prob
    log_weight_clip = log_weight.clamp(
        math.log1p(-config.clip_epsilon), math.log1p(config.clip_epsilon)
    )
    gain = torch.minimum(log_weight.exp() * advantage, log_weight_clip.exp() * advantage)
    value = value_net(mb.obs).squeeze(-1)  # (B,)
    terms = {
        "loss_objective": -gain.mean(),
        "loss_critic": config.critic_coeff * (value - mb.value_target).square().mean(),
        "clip_fraction": (log_weight_clip != log_weight).float().mean().detach(),
        "kl_approx": (-log_weight).mean().detach(),
        "loc": loc,
    }
    if config.entropy_coeff > 0:
        # One reparameterised sample, scored at its own pre-tanh value (torchrl's estimate).
        entropy = -tanh_normal_log_prob_at(loc + scale * torch.randn_like(loc), loc, scale)
        terms["loss_entropy"] = -config.entropy_coeff * entropy.mean()
    return terms


#: torchrl's floor on the advantage's std when standardising it (float32 resolution).
_STD_EPS = float(torch.finfo(torch.float32).resolution)


#: The teacher's actions are clamped to this before atanh (a saturated action's pre-tanh value
#: is unbounded).
TEACHER_BOUND = 1.0 - 1e-3


def distill_loss(loc: torch.Tensor, teacher_loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """The KL from the teacher's Gaussian to the policy's, both with the policy's std `scale`
    (detached) and the teacher's mean `teacher_loc`: ``sum_i (loc_i - t_i)^2 / (2 s_i^2)``,
    averaged over the rows."""
    return ((loc - teacher_loc).square() / (2 * scale.detach().square())).sum(-1).mean()


# --------------------------------------------------------------------------------------------
# Agent


class PPOAgent(Agent):
    """On-policy PPO; `update` runs `epochs` passes of minibatch steps on each rollout."""

    name = "ppo"
    description = "Proximal Policy Optimisation (clipped surrogate, GAE, tanh-Gaussian actions)."
    kind = "on-policy"
    config_class = PPOConfig
    # Exploration noise on position servos knocks a fighter over: with per-step Gaussian noise
    # of std 0.2 on its targets it falls within about 30 steps, with 0.05 within about 95; with
    # PPO's default initial std (0.6), about 25. exp(-3) ~ 0.05 lets it stand while it learns.
    selfplay_defaults = MappingProxyType({"init_log_std": -3.0})
    search_space = PPO_SEARCH_SPACE

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.spaces.Box,
        config: PPOConfig | None = None,
        *,
        device: str = "auto",
        seed: int = 0,
    ):
        super().__init__(observation_space, action_space, config, device=device, seed=seed)
        config = self.config
        action_dim = int(np.prod(action_space.shape))
        with torch.random.fork_rng(devices=rng_devices(self.device)):
            torch.manual_seed(seed)
            actor, critic = self._make_networks(observation_space, action_dim, config)
        self.actor, self.critic = actor.to(self.device), critic.to(self.device)
        self.gae = make_gae(self.critic, config)
        self.params = self._ppo_parameters()
        self.optimizer = torch.optim.Adam(self.params, lr=config.lr, eps=1e-5, fused=True)
        self.updates = 0
        self.teacher: Teacher | None = None

    def _make_networks(self, observation_space, action_dim: int, config: PPOConfig):
        return make_networks(observation_space, action_dim, config)

    def _ppo_parameters(self) -> list[nn.Parameter]:
        """What PPO's optimiser trains; de-duplicated (a shared encoder belongs to both)."""
        params = {id(p): p for m in (self.actor, self.critic) for p in m.parameters()}
        return list(params.values())

    # -- acting ---------------------------------------------------------------------------------

    def policy(self) -> Policy:
        greedy, sample = (TanhGaussianPolicy(self.actor_net, explore=e) for e in (False, True))
        return ModulePolicy(self.observation_space, self.action_space, greedy, sample, self.device)

    def collector_policy(self, explore: bool = True) -> TanhGaussianPolicy:
        return TanhGaussianPolicy(self.actor_net, explore=explore)

    # -- learning -------------------------------------------------------------------------------

    def _encoders(self) -> list[ObsEncoder]:
        encoders = {id(e): e for e in (self.actor_net.encoder, self.critic.module.encoder)}
        return list(encoders.values())

    def set_teacher(self, teacher: Teacher) -> None:
        if self.config.teacher_coef <= 0:
            raise ConfigError(f"teacher: teacher_coef must be > 0, got {self.config.teacher_coef}")
        self.teacher = teacher

    @property
    def actor_net(self) -> GaussianActorNet:
        return self.actor.module[0].module

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """GAE on the rollout ``[N_envs, T]``, then `epochs` passes of shuffled minibatches."""
        cfg = self.config
        batch = batch.to(self.device)
        with torch.no_grad():
            self.gae(batch)  # writes "advantage", "value_target", "state_value"
        rollout = Minibatch.of(batch.reshape(-1))  # (n,)
        teacher_loc = None
        if self.teacher is not None:
            action = self.teacher(rollout.obs).clamp(-TEACHER_BOUND, TEACHER_BOUND)
            teacher_loc = torch.atanh(action).reshape(rollout.action.shape)
        n = rollout.action.shape[0]
        keys = ["loss/actor", "loss/critic", "ppo/clip_fraction", "ppo/kl_approx", "ppo/grad_norm"]
        keys += ["loss/teacher"] if teacher_loc is not None else []
        rows: list[torch.Tensor] = []  # one row of `keys` per minibatch, read once at the end
        epochs = 0
        for _ in range(cfg.epochs):
            epochs, first = epochs + 1, len(rows)
            perm = torch.randperm(n, device=self.device)
            for start in range(0, n, cfg.minibatch_size):
                idx = perm[start : start + cfg.minibatch_size]
                terms = ppo_loss(self.actor_net, self.critic.module, rollout[idx], cfg)
                total = terms["loss_objective"] + terms["loss_critic"]
                if "loss_entropy" in terms:
                    total = total + terms["loss_entropy"]
                logged = [terms["loss_objective"], terms["loss_critic"]]
                logged += [terms["clip_fraction"], terms["kl_approx"]]
                if teacher_loc is not None:
                    scale = self.actor_net.log_std.clamp(-5.0, 2.0).exp()
                    distill = distill_loss(terms["loc"], teacher_loc[idx], scale)
                    total = total + cfg.teacher_coef * distill
                self.optimizer.zero_grad(set_to_none=True)
                total.backward()
                grad_norm = nn.utils.clip_grad_norm_(self.params, cfg.max_grad_norm, foreach=True)
                self.optimizer.step()
                logged += [grad_norm] + ([distill] if teacher_loc is not None else [])
                rows.append(torch.stack(logged).detach())
            if cfg.target_kl is not None:
                epoch_kl = float(torch.stack(rows[first:])[:, keys.index("ppo/kl_approx")].mean())
                if epoch_kl > 1.5 * cfg.target_kl:
                    break
        means = torch.stack(rows).mean(0).tolist()
        metrics = dict(zip(keys, means, strict=True))
        self.updates += 1
        for encoder in self._encoders():
            encoder.update_normalizer(batch["observation"])
        metrics["ppo/std"] = float(self.actor_net.log_std.detach().exp().mean())
        metrics["ppo/epochs"] = float(epochs)
        return metrics

    # -- checkpoints ----------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = int(state["updates"])

    def __repr__(self) -> str:
        return f"PPOAgent({dataclasses.asdict(self.config)}, steps={self.steps})"
