"""Imagination-Augmented Agents on PPO (Weber et al. 2017, https://arxiv.org/abs/1707.06203).

Read top to bottom: config -> networks -> losses -> agent.

The policy sees, beside its model-free features, the outcome of K short *imagined* futures:

- **Features.** The actor's `ObsEncoder` maps ``s`` to ``f = enc(s)`` (``E`` numbers). The
  model-free path is ``f`` itself; the environment model and the rollout policy work in the same
  feature space, on ``f.detach()``.
- **Environment model** (paper Sec. 3.1): ``(f, a) -> (f' ~ f + delta, r)``, an MLP trained on the
  real transitions of each rollout batch by MSE against ``enc(s').detach()`` and the real reward
  (`env_model_loss`, reported as ``loss/env_model``). The target is detached and the model never
  trains the encoder (only PPO does), so it cannot make its task trivial by collapsing the
  features; it tracks the encoder as PPO moves it, refitted on every batch.
- **Rollout policy** (paper Sec. 3.1, "distilled"): ``f -> loc`` regressed onto the PPO actor's
  pre-tanh mean on the batch's observations (`distill_loss`, ``loss/distill``). With the actor's
  std shared this is its KL to the actor's Gaussian up to the factor ``1 / (2 std^2)``.
- **Imagination core** (paper Sec. 3.1, Fig. 1): rollout ``k`` starts from ``f`` with the first
  action ``clip(tanh(loc) + perturbation_scale * d_k)`` — the ``d_k`` are a fixed set of K unit
  directions, ``+q_i`` and ``-q_i`` of a seeded random orthonormal basis, the continuous stand-in
  for the paper's "one rollout per discrete action" — then follows the rollout policy for
  ``horizon`` steps. No gradient flows into the model or the rollout policy through the
  imagination (the paper's pretrained-and-frozen model; here refitted between PPO updates).
- **Rollout encoder** (paper Sec. 3.2): a GRU over the imagined steps' ``[f_t, r_t, a_t]``,
  processed in *reverse* (last step first), so the code ends on the step nearest the present.
  Its last hidden state is the rollout's code; the K codes are concatenated in a fixed order
  (the aggregator), giving the imagination vector ``(K * rollout_code_dim)``.
- **Policy and value.** ``[f, imagination]`` feeds PPO's `GaussianActorNet` head (tanh-Gaussian
  actions). The critic is PPO's model-free `ValueNet`: it only baselines the advantage, and giving
  it the imagination would run the K rollouts a second time per minibatch.
- **Training.** `update` runs PPO's own update (GAE, clipped-surrogate minibatch epochs, encoder
  normaliser update) with the imagination in the actor; *then* it refits the environment model and
  the rollout policy on the same batch, so the log-probs stored at collection and every PPO epoch
  see one fixed imagination, and the refitted parts match the normaliser the next rollout uses.
  The model and the rollout policy have their own Adam optimiser.

Imagined rollouts do not model episode ends: an imagined step past a termination is still fed to
the encoder (the paper does the same; the rollouts are short).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import gymnasium as gym
import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.modules import ProbabilisticActor, ValueOperator

from agents import ppo
from agents.nets import ObsEncoder, mlp
from agents.ppo import PPO_SEARCH_SPACE, PPOAgent, PPOConfig
from agents.search import Float

# --------------------------------------------------------------------------------------------
# Config


@dataclass(frozen=True)
class I2AConfig(PPOConfig):
    """Hyper-parameters of `I2AAgent`: PPO's (see `agents.ppo.PPOConfig`) plus the imagination's.

    Still a flat dataclass of primitives and tuples, so checkpoints rebuild it from a dict.
    """

    num_rollouts: int = 4
    """K: imagined rollouts per state, one per first-action perturbation (K <= 2 * action_dim
    gives distinct +/- basis directions; more add seeded random unit directions)."""
    rollout_horizon: int = 2
    """H: imagined steps per rollout."""
    perturbation_scale: float = 0.5
    """Size of the first-action perturbations (actions live in [-1, 1])."""
    rollout_code_dim: int = 16
    """GRU hidden size of the rollout encoder; the imagination vector has K times this."""
    model_hidden: tuple[int, ...] = (64,)
    """Hidden sizes of the environment model's MLP."""
    rollout_policy_hidden: tuple[int, ...] = (32,)
    """Hidden sizes of the distilled rollout policy's MLP."""
    model_lr: float = 1e-3
    """Adam learning rate of the environment model and the rollout policy."""
    model_epochs: int = 4
    """Passes over each rollout batch for the environment model and the distillation."""
    model_minibatch_size: int = 256
    """Transitions per environment-model / distillation gradient step."""
    reward_coeff: float = 1.0
    """Weight of the reward MSE in ``loss/env_model`` (beside the next-feature MSE)."""
    distill_coeff: float = 1.0
    """Weight of ``loss/distill`` in the model optimiser's objective (separate parameters, so
    it only scales the rollout policy's step)."""


# --------------------------------------------------------------------------------------------
# Networks


class EnvModel(nn.Module):
    """``(f, a) -> (f_next, r)``: a residual MLP in feature space (``(*B, E)``, ``(*B, 1)``)."""

    def __init__(self, feature_dim: int, action_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.feature_dim = feature_dim
        self.net = mlp(feature_dim + action_dim, feature_dim + 1, hidden)
        # Zero last layer: the untrained model predicts "nothing changes, no reward", a sane
        # first imagination (a random residual would be many times worse than that).
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, f: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(torch.cat([f, a], dim=-1))  # (*B, E + 1)
        return f + out[..., : self.feature_dim], out[..., self.feature_dim :]


def perturbation_directions(num_rollouts: int, action_dim: int) -> torch.Tensor:
    """K fixed unit directions ``(K, A)``: ``+q_0, -q_0, +q_1, -q_1, ...`` of a random orthonormal
    basis (torch's global RNG, seeded by the caller), then random unit vectors past ``2 A``."""
    q, _ = torch.linalg.qr(torch.randn(action_dim, action_dim))  # columns orthonormal
    dirs = [s * q[:, i] for i in range(action_dim) for s in (1.0, -1.0)][:num_rollouts]
    extra = torch.randn(max(0, num_rollouts - len(dirs)), action_dim)
    dirs += list(extra / extra.norm(dim=-1, keepdim=True))
    return torch.stack(dirs)  # (K, A)


class ImaginationCore(nn.Module):
    """obs -> ``[f, imagination]`` of size ``out_dim = E + K * C``; used as `GaussianActorNet`'s
    encoder (it has ``out_dim`` and ``update_normalizer`` like an `ObsEncoder`)."""

    def __init__(self, encoder: ObsEncoder, action_dim: int, config: I2AConfig):
        super().__init__()
        e, k, c = encoder.out_dim, config.num_rollouts, config.rollout_code_dim
        self.encoder = encoder
        self.env_model = EnvModel(e, action_dim, config.model_hidden)
        self.rollout_policy = mlp(e, action_dim, config.rollout_policy_hidden)  # f -> pre-tanh loc
        # Input per imagined step: predicted features, predicted reward, the action that led there.
        self.rollout_encoder = nn.GRU(e + 1 + action_dim, c)
        self.register_buffer("directions", perturbation_directions(k, action_dim))  # (K, A)
        self.horizon, self.scale = config.rollout_horizon, config.perturbation_scale
        self.imagination_dim = k * c
        self.out_dim = e + k * c

    def update_normalizer(self, obs) -> None:
        self.encoder.update_normalizer(obs)

    @torch.no_grad()
    def imagine(self, f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """K rollouts of H steps from features ``f (N, E)``: imagined features ``(H, N, K, E)``,
        rewards ``(H, N, K, 1)`` and the actions taken ``(H, N, K, A)``."""
        k = self.directions.shape[0]
        z = f.unsqueeze(1).expand(-1, k, -1)  # (N, K, E)
        mean = torch.tanh(self.rollout_policy(f)).unsqueeze(1)  # (N, 1, A)
        a = (mean + self.scale * self.directions).clamp(-1.0, 1.0)  # (N, K, A)
        feats, rewards, actions = [], [], []
        for _ in range(self.horizon):
            z, r = self.env_model(z, a)  # (N, K, E), (N, K, 1)
            feats.append(z)
            rewards.append(r)
            actions.append(a)
            a = torch.tanh(self.rollout_policy(z))  # (N, K, A)
        return torch.stack(feats), torch.stack(rewards), torch.stack(actions)

    def encode_rollouts(self, feats, rewards, actions) -> torch.Tensor:
        """The rollout encoder and aggregator: ``(H, N, K, .)`` -> imagination ``(N, K * C)``."""
        h, n, k, _ = feats.shape
        steps = torch.cat([feats, rewards, actions], dim=-1)  # (H, N, K, E + 1 + A)
        steps = steps.flip(0).reshape(h, n * k, -1)  # reversed: last imagined step first
        _, code = self.rollout_encoder(steps)  # (1, N*K, C)
        return code.reshape(n, k * code.shape[-1])  # (N, K*C), rollout k at [k*C, (k+1)*C)

    def forward(self, obs) -> torch.Tensor:
        f = self.encoder(obs)  # (*B, E)
        batch_shape = f.shape[:-1]
        flat = f.reshape(-1, f.shape[-1])  # (N, E)
        imagination = self.encode_rollouts(*self.imagine(flat.detach()))  # (N, K*C)
        out = torch.cat([flat, imagination], dim=-1)  # (N, E + K*C)
        return out.reshape(*batch_shape, self.out_dim)


def make_networks(
    observation_space: gym.Space, action_dim: int, config: I2AConfig
) -> tuple[ProbabilisticActor, ValueOperator]:
    """PPO's actor with an `ImaginationCore` around its encoder, and PPO's model-free critic."""
    return ppo.make_networks(
        observation_space,
        action_dim,
        config,
        actor_features=lambda encoder: ImaginationCore(encoder, action_dim, config),
    )


# --------------------------------------------------------------------------------------------
# Losses (PPO's own — `agents.ppo.ppo_loss` — plus these two)


def env_model_loss(
    model: EnvModel,
    f: torch.Tensor,
    action: torch.Tensor,
    f_next_target: torch.Tensor,
    reward: torch.Tensor,
    reward_coeff: float,
) -> dict[str, torch.Tensor]:
    """Next-feature MSE (against a detached target) + ``reward_coeff`` x reward MSE."""
    f_pred, r_pred = model(f, action)  # (N, E), (N, 1)
    feature_mse = (f_pred - f_next_target.detach()).square().mean()
    reward_mse = (r_pred - reward).square().mean()
    return {
        "loss_env_model": feature_mse + reward_coeff * reward_mse,
        "feature_mse": feature_mse.detach(),
        "reward_mse": reward_mse.detach(),
    }


def distill_loss(rollout_policy: nn.Module, f: torch.Tensor, actor_loc: torch.Tensor):
    """MSE of the rollout policy's pre-tanh mean to the actor's (``= 2 std^2 KL`` per dim, both
    Gaussians having the actor's std)."""
    return (rollout_policy(f) - actor_loc.detach()).square().mean()


# --------------------------------------------------------------------------------------------
# Agent


class I2AAgent(PPOAgent):
    """PPO whose actor also reads K imagined rollouts; `update` is PPO's, then the model's."""

    name = "i2a-ppo"
    description = "Imagination-Augmented Agent on PPO (learned model, K imagined rollouts)."
    kind = "on-policy"
    config_class = I2AConfig
    #: PPO's ranges and the model's learning rate.
    search_space = MappingProxyType({**PPO_SEARCH_SPACE, "model_lr": Float(1e-4, 3e-3, log=True)})

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.spaces.Box,
        config: I2AConfig | None = None,
        *,
        device: str = "auto",
        seed: int = 0,
    ):
        super().__init__(observation_space, action_space, config, device=device, seed=seed)
        core = self.core
        self.model_params = [*core.env_model.parameters(), *core.rollout_policy.parameters()]
        self.model_optimizer = torch.optim.Adam(self.model_params, lr=self.config.model_lr)

    def _make_networks(self, observation_space, action_dim: int, config):
        return make_networks(observation_space, action_dim, config)

    def _ppo_parameters(self) -> list[nn.Parameter]:
        # Everything but the model and the rollout policy: they get no PPO gradient anyway, and
        # keeping them out also keeps them out of PPO's gradient-norm clip.
        core = self.actor.module[0].module.encoder
        model_ids = {id(p) for m in (core.env_model, core.rollout_policy) for p in m.parameters()}
        return [p for p in super()._ppo_parameters() if id(p) not in model_ids]

    @property
    def core(self) -> ImaginationCore:
        return self.actor_net.encoder

    def _encoders(self) -> list[ObsEncoder]:
        encoders = {id(e): e for e in (self.core.encoder, self.critic.module.encoder)}
        return list(encoders.values())

    # -- learning -------------------------------------------------------------------------------

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """PPO's update on the rollout ``[N_envs, T]``, then the model and distillation epochs."""
        metrics = super().update(batch)
        metrics.update(self.update_model(batch))
        return metrics

    def update_model(self, batch: TensorDictBase) -> dict[str, float]:
        """Fit the environment model and the rollout policy to the batch's real transitions."""
        cfg, core = self.config, self.core
        flat = batch.to(self.device).reshape(-1)  # (n,)
        with torch.no_grad():
            # Inputs and targets once per batch: the encoder does not change in this loop.
            f = core.encoder(flat["observation"])  # (n, E)
            f_next = core.encoder(flat["next", "observation"])  # (n, E)
            actor_loc = self.actor_net(flat["observation"])[0]  # (n, A)
        action = flat["action"].to(torch.float32)  # (n, A)
        reward = flat["next", "reward"].reshape(-1, 1).to(torch.float32)  # (n, 1)
        with torch.no_grad():
            # Before fitting, on data the model has not seen: its next-feature error against
            # the "nothing changes" prediction f' = f (< 1: it predicts the dynamics).
            f_pred, _ = core.env_model(f, action)
            copy_mse = (f - f_next).square().mean().clamp_min(1e-12)
            vs_copy = float((f_pred - f_next).square().mean() / copy_mse)
        n = f.shape[0]
        sums = {"loss/env_model": 0.0, "loss/distill": 0.0, "i2a/feature_mse": 0.0}
        sums["i2a/reward_mse"] = 0.0
        count = 0
        for _ in range(cfg.model_epochs):
            perm = torch.randperm(n, device=self.device)
            for start in range(0, n, cfg.model_minibatch_size):
                idx = perm[start : start + cfg.model_minibatch_size]
                terms = env_model_loss(
                    core.env_model, f[idx], action[idx], f_next[idx], reward[idx], cfg.reward_coeff
                )
                distill = distill_loss(core.rollout_policy, f[idx], actor_loc[idx])
                total = terms["loss_env_model"] + cfg.distill_coeff * distill
                self.model_optimizer.zero_grad(set_to_none=True)
                total.backward()
                self.model_optimizer.step()
                for key, value in (
                    ("loss/env_model", terms["loss_env_model"]),
                    ("loss/distill", distill),
                    ("i2a/feature_mse", terms["feature_mse"]),
                    ("i2a/reward_mse", terms["reward_mse"]),
                ):
                    sums[key] += float(value.detach())
                count += 1
        return {
            **{k: v / max(count, 1) for k, v in sums.items()},
            "i2a/feature_mse_vs_copy": vs_copy,
        }

    # -- checkpoints ----------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        # The model, rollout policy and rollout encoder are submodules of the actor.
        return {**super().state_dict(), "model_optimizer": self.model_optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.model_optimizer.load_state_dict(state["model_optimizer"])

    def __repr__(self) -> str:
        return f"I2AAgent({dataclasses.asdict(self.config)}, steps={self.steps})"
