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
- Loss: torchrl's `ClipPPOLoss` (surrogate + value + entropy terms), minibatch epochs,
  per-minibatch advantage normalisation, global gradient-norm clipping.
- Kickstarting (`set_teacher`, Schmitt et al. 2018): the teacher's greedy actions on the
  rollout's observations, once per update; every minibatch adds ``teacher_coef`` times the
  distillation term (`distill_loss`) on the actor's mean, read from the loss's own actor call.
- Observation normalisation: the encoders' running statistics are updated once per rollout, at
  the *end* of `update`, so the log-probs stored at collection, the GAE values and every epoch's
  loss see the same normalisation.
"""

from __future__ import annotations

import dataclasses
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
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from agents.base import Agent, Policy, Teacher
from agents.errors import ConfigError
from agents.nets import FixedExploration, ObsEncoder, mlp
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


def make_loss(actor, critic, config: PPOConfig) -> tuple[ClipPPOLoss, GAE]:
    """The clipped PPO loss and the GAE estimator that fills ``"advantage"``/``"value_target"``."""
    loss = ClipPPOLoss(
        actor,
        critic,
        clip_epsilon=config.clip_epsilon,
        entropy_bonus=config.entropy_coeff > 0,
        entropy_coeff=config.entropy_coeff if config.entropy_coeff > 0 else None,
        critic_coeff=config.critic_coeff,
        loss_critic_type="l2",
        normalize_advantage=config.normalize_advantage,
    )
    gae = GAE(gamma=config.gamma, lmbda=config.gae_lambda, value_network=critic, average_gae=False)
    return loss, gae


#: Where `PPOAgent.update` keeps the teacher's pre-tanh actions on the rollout's rows.
TEACHER_KEY = "teacher_loc"
#: The teacher's actions are clamped to this before atanh (a saturated action's pre-tanh value
#: is unbounded).
TEACHER_BOUND = 1.0 - 1e-3


def distill_loss(loc: torch.Tensor, teacher_loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """The KL from the teacher's Gaussian to the policy's, both with the policy's std `scale`
    (detached) and the teacher's mean `teacher_loc`: ``sum_i (loc_i - t_i)^2 / (2 s_i^2)``,
    averaged over the rows."""
    return ((loc - teacher_loc).square() / (2 * scale.detach().square())).sum(-1).mean()


class _LocCapture:
    """The ``loc`` output of `net`'s forward calls inside a ``with`` block (the one the PPO
    loss makes for the minibatch's log-probs), so a term on the mean needs no second actor
    forward, which for I2A would imagine every rollout again."""

    def __init__(self, net: nn.Module):
        self.net, self.locs = net, []

    def __enter__(self) -> _LocCapture:
        self.handle = self.net.register_forward_hook(lambda m, i, out: self.locs.append(out[0]))
        return self

    def __exit__(self, *exc) -> None:
        self.handle.remove()

    @property
    def loc(self) -> torch.Tensor:
        if len(self.locs) != 1:
            raise RuntimeError(f"the PPO loss ran the actor {len(self.locs)} times, not once")
        return self.locs[0]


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
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            actor, critic = self._make_networks(observation_space, action_dim, config)
        self.actor, self.critic = actor.to(self.device), critic.to(self.device)
        self.loss, self.gae = make_loss(self.actor, self.critic, config)
        self.params = self._ppo_parameters()
        self.optimizer = torch.optim.Adam(self.params, lr=config.lr, eps=1e-5)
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
        greedy, sample = (FixedExploration(self.actor, explore=e) for e in (False, True))
        return ModulePolicy(self.observation_space, self.action_space, greedy, sample, self.device)

    def collector_policy(self, explore: bool = True):
        # The actor itself when exploring: the collector sets ExplorationType.RANDOM around it.
        return self.actor if explore else FixedExploration(self.actor, explore=False)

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
        flat = batch.reshape(-1)  # (N*T,)
        if self.teacher is not None:
            action = self.teacher(flat["observation"]).clamp(-TEACHER_BOUND, TEACHER_BOUND)
            flat.set(TEACHER_KEY, torch.atanh(action).reshape(flat["action"].shape))
        n = flat.shape[0]
        sums: dict[str, float] = {}
        count = epochs = 0
        for _ in range(cfg.epochs):
            epochs += 1
            epoch_kl, epoch_steps = 0.0, 0
            perm = torch.randperm(n, device=self.device)
            for start in range(0, n, cfg.minibatch_size):
                mb = flat[perm[start : start + cfg.minibatch_size]]
                with _LocCapture(self.actor_net) as actor_out:
                    terms = self.loss(mb)
                total = terms["loss_objective"] + terms["loss_critic"]
                if "loss_entropy" in terms.keys():
                    total = total + terms["loss_entropy"]
                if self.teacher is not None:
                    scale = self.actor_net.log_std.clamp(-5.0, 2.0).exp()
                    distill = distill_loss(actor_out.loc, mb[TEACHER_KEY], scale)
                    total = total + cfg.teacher_coef * distill
                    sums["loss/teacher"] = sums.get("loss/teacher", 0.0) + float(distill.detach())
                self.optimizer.zero_grad(set_to_none=True)
                total.backward()
                grad_norm = nn.utils.clip_grad_norm_(self.params, cfg.max_grad_norm)
                self.optimizer.step()
                for key, value in (
                    ("loss/actor", terms["loss_objective"]),
                    ("loss/critic", terms["loss_critic"]),
                    ("ppo/clip_fraction", terms["clip_fraction"]),
                    ("ppo/kl_approx", terms["kl_approx"]),
                    ("ppo/grad_norm", grad_norm),
                ):
                    sums[key] = sums.get(key, 0.0) + float(value.detach())
                count += 1
                epoch_kl += float(terms["kl_approx"].detach())
                epoch_steps += 1
            if cfg.target_kl is not None and epoch_kl / epoch_steps > 1.5 * cfg.target_kl:
                break
        self.updates += 1
        for encoder in self._encoders():
            encoder.update_normalizer(batch["observation"])
        metrics = {k: v / count for k, v in sums.items()}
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
