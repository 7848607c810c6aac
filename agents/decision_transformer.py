"""Decision Transformer: a return-conditioned sequence model trained offline.

Chen et al., "Decision Transformer: Reinforcement Learning via Sequence Modeling" (2021). A
trajectory is the token sequence ``(R_1, s_1, a_1, R_2, s_2, a_2, ...)`` where ``R_t`` is the
undiscounted return-to-go ``sum(r[t:])``. Each token is a linear embedding of its modality plus a
learned embedding of the episode timestep (the paper's replacement for positional embeddings,
Sec. 3); a causal transformer reads the last ``K`` steps (``3K`` tokens) and the output at the
``s_t`` token predicts ``a_t``, trained by mean squared error on a dataset's actions (torchrl's
`DTLoss`, masked on padding). At test time the policy is conditioned on a *target* return and
the return-to-go is decremented by each reward received (Algorithm 1).

Read top to bottom: config -> network -> agent -> numpy policy.

- Observations go through `agents.nets.ObsEncoder` (vectors normalised with dataset statistics,
  images through its CNN), then a linear state embedding.
- Attention is `torch.nn.TransformerEncoder` with a causal mask (no hand-written attention).
  torchrl's `DecisionTransformer`/`DTActor` (GPT-2 via `transformers`) were not used: they embed
  raw vector states only and have no timestep input.
- Windows shorter than ``K`` (episode starts at test time, short episodes in the dataset) are
  left-aligned and padded after the real steps: causality keeps real tokens from seeing the
  padding, so no attention padding mask is needed, and the prediction is read at the last real
  step.
- Return-to-go is divided by ``return_scale`` (from the config, else the largest absolute episode
  return of the first dataset trained on).
- Acting is deterministic; ``explore=True`` adds Gaussian noise (``explore_std``) to the
  predicted action, and the noisy action is what the context remembers.
- Online fine-tuning (`DecisionTransformerAgent.finetune_round`, after Zheng et al., "Online
  Decision Transformer", 2022): episodes played with exploration are appended to an online
  dataset, where their returns-to-go are the returns they actually got (hindsight relabelling:
  the writer computes them), and the agent keeps training on batches that mix offline and
  online windows. The target return follows the best episode return seen so far, so the policy
  asks for what it has achieved.
  With a teacher (`set_teacher`, ``arena train dt --set teacher=ENTRANT``), each online
  episode's actions are relabelled with the teacher's greedy actions on its states before they
  are stored (DAgger, Ross et al. 2011): the DT learns what the teacher would have done where
  the DT itself went, the states an offline archive of the teacher's own games does not cover.
  With ``teacher_offline`` the offline windows of each batch carry the teacher's actions too
  (with ``teacher_offline_hold_only``, only the dimensions the teacher holds).
  The Online DT's entropy-regularised stochastic actor (torchrl's `OnlineDTLoss`) is not used:
  its exploration here is fixed Gaussian noise on a deterministic actor.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives import DTLoss

from agents.base import FineTunable, Observation, Policy, Teacher, rng_devices
from agents.datasets import TrajectoryDataset, TrajectoryWriter
from agents.nets import ObsEncoder, obs_to_torch

# ----------------------------------------------------------------------------------------------
# Config
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DTConfig:
    """Hyper-parameters of `DecisionTransformerAgent` (defaults: the paper's Gym settings)."""

    context_len: int = 20
    """K: steps of context (3K tokens)."""
    embed_dim: int = 128
    """Width of every token embedding and of the transformer."""
    n_layer: int = 3
    """Transformer layers."""
    n_head: int = 1
    """Attention heads per layer."""
    dropout: float = 0.1
    """Dropout on embeddings, attention and feed-forward layers."""
    max_timestep: int = 1024
    """Size of the timestep embedding table; later steps share the last entry."""
    encoder_dim: int = 128
    """Features out of the observation encoder, before the state embedding."""
    lr: float = 1e-4
    """AdamW learning rate after warm-up."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    warmup_steps: int = 10_000
    """Linear learning-rate warm-up, in gradient steps."""
    grad_clip: float = 0.25
    """Gradient norm clip."""
    batch_size: int = 64
    """Windows per gradient step in `fit`."""
    target_return: float | None = None
    """Return the policy asks for at an episode's start; None -> best episode return seen in
    training data. Overridable per policy (``agent.policy(target_return=...)``)."""
    return_scale: float | None = None
    """Returns-to-go are divided by this; None -> largest |episode return| of the dataset."""
    explore_std: float = 0.1
    """Std of the Gaussian noise added to actions when acting with ``explore=True`` (online
    fine-tuning)."""
    online_fraction: float = 0.5
    """Online fine-tuning: the fraction of each batch drawn from the online episodes."""
    past_actions: bool = True
    """The action tokens carry the past actions (the paper's DT). False: they carry zeros (and
    the timestep), so the DT acts on returns-to-go and states alone. A DT that sees its past
    actions can learn to go on doing what it did (the copycat problem of behaviour cloning
    from histories, Wen et al. 2020): taught a guard that goes up when a blade comes, the
    swordfight DT kept the guard up once it was up and never raised it. Without its past
    actions, and with ``teacher_offline`` so that every label near the blade was the guard, it
    raised it."""
    hidden_actions: tuple[int, ...] = ()
    """Action dimensions whose past values the action tokens do not carry (zeros in their place),
    the others still do: the copycat cure of ``past_actions=False`` for these dimensions alone,
    for example the shield arm a teacher's held guard relabels (``teacher_hold``'s keys), while
    the rest of the body keeps reading what it did."""
    teacher_offline: bool = False
    """Online fine-tuning with a teacher (`set_teacher`): the offline windows of each batch
    carry the teacher's actions on their states too, not the actions the dataset recorded, so
    the two halves of a batch do not ask for different actions on like states."""
    teacher_offline_hold_only: bool = False
    """With ``teacher_offline``: the offline windows keep the actions the dataset recorded, with
    only the teacher's held dimensions laid over them where it holds them (``teacher(obs,
    base=actions)``; ``arena train --set teacher_hold=...``), so the guard's labels agree and
    the rest stays what was done."""

    def __post_init__(self) -> None:
        if any(i < 0 for i in self.hidden_actions) or len(set(self.hidden_actions)) != len(
            self.hidden_actions
        ):
            raise ValueError(
                f"hidden_actions lists distinct action indices >= 0, got {self.hidden_actions!r}"
            )
        if self.teacher_offline_hold_only and not self.teacher_offline:
            raise ValueError("teacher_offline_hold_only needs teacher_offline = true")


# ----------------------------------------------------------------------------------------------
# Network
# ----------------------------------------------------------------------------------------------


class DecisionTransformerNet(nn.Module):
    """``(observation, action, return_to_go, timestep)`` over K steps -> predicted actions.

    Inputs have leading dims ``(*B, K)``: observations ``(*B, K, *obs)`` (Tensor or TensorDict),
    actions ``(*B, K, A)``, returns-to-go ``(*B, K, 1)`` (unscaled), timesteps ``(*B, K)`` int.
    The output ``(*B, K, A)`` at step ``t`` depends only on ``R_<=t, s_<=t, a_<t``.
    """

    def __init__(self, observation_space: gym.Space, action_dim: int, config: DTConfig):
        super().__init__()
        h = config.embed_dim
        self.max_timestep = config.max_timestep
        self.past_actions = config.past_actions
        if config.hidden_actions and max(config.hidden_actions) >= action_dim:
            raise ValueError(
                f"hidden_actions: index {max(config.hidden_actions)} is out of range for "
                f"{action_dim} action dimensions"
            )
        self.hidden_actions = list(config.hidden_actions)
        self.encoder = ObsEncoder(observation_space, config.encoder_dim)
        self.embed_state = nn.Linear(self.encoder.out_dim, h)
        self.embed_action = nn.Linear(action_dim, h)
        self.embed_return = nn.Linear(1, h)
        self.embed_timestep = nn.Embedding(config.max_timestep, h)
        self.embed_ln = nn.LayerNorm(h)
        self.drop = nn.Dropout(config.dropout)
        layer = nn.TransformerEncoderLayer(
            d_model=h,
            nhead=config.n_head,
            dim_feedforward=4 * h,
            dropout=config.dropout,
            activation="gelu",
            batch_first=True,
            norm_first=True,  # GPT-2 style pre-norm, hence the final LayerNorm below
        )
        self.transformer = nn.TransformerEncoder(
            layer, config.n_layer, norm=nn.LayerNorm(h), enable_nested_tensor=False
        )
        self.predict_action = nn.Sequential(nn.Linear(h, action_dim), nn.Tanh())
        # Data-derived, so a buffer: it travels with the weights.
        self.register_buffer("return_scale", torch.tensor(1.0))

    def forward(
        self,
        observation: torch.Tensor | TensorDictBase,
        action: torch.Tensor,
        return_to_go: torch.Tensor,
        timestep: torch.Tensor,
    ) -> torch.Tensor:
        *batch, k, a_dim = action.shape
        state = self.encoder(observation).reshape(-1, k, self.encoder.out_dim)  # (N, K, E)
        action = action.reshape(-1, k, a_dim)  # (N, K, A)
        if not self.past_actions:
            action = torch.zeros_like(action)
        elif self.hidden_actions:
            action = action.clone()
            action[..., self.hidden_actions] = 0.0
        rtg = return_to_go.reshape(-1, k, 1).float() / self.return_scale  # (N, K, 1)
        time = self.embed_timestep(timestep.reshape(-1, k).clamp(0, self.max_timestep - 1))
        tokens = torch.stack(  # (N, K, 3, H): the order R_t, s_t, a_t within each step
            (
                self.embed_return(rtg) + time,
                self.embed_state(state) + time,
                self.embed_action(action) + time,
            ),
            dim=2,
        )
        n, _, _, h = tokens.shape
        x = self.drop(self.embed_ln(tokens.reshape(n, 3 * k, h)))  # (N, 3K, H)
        causal = nn.Transformer.generate_square_subsequent_mask(3 * k, device=x.device)
        x = self.transformer(x, mask=causal, is_causal=True)  # (N, 3K, H)
        x = x.reshape(n, k, 3, h)[:, :, 1]  # (N, K, H): the s_t tokens predict a_t
        return self.predict_action(x).reshape(*batch, k, a_dim)  # (*B, K, A)


# ----------------------------------------------------------------------------------------------
# Agent
# ----------------------------------------------------------------------------------------------

_IN_KEYS = ["observation", "action", "return_to_go", "timestep"]


class DecisionTransformerAgent(FineTunable):
    """Decision Transformer trained from a `TrajectoryDataset`; see the module docstring."""

    name = "dt"
    description = "Decision Transformer (Chen et al. 2021): return-conditioned, trained offline."
    kind = "offline"
    config_class = DTConfig
    #: The learning-rate schedule and the window sampler's generator (AdamW's state is found by
    #: its form); not in a play-only checkpoint. ``updates`` stays: exploration noise is seeded
    #: by it.
    training_only = frozenset({"scheduler", "sample_gen"})

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.spaces.Box,
        config: DTConfig | None = None,
        *,
        device: str | torch.device = "auto",
        seed: int = 0,
    ):
        super().__init__(observation_space, action_space, config, device=device, seed=seed)
        cfg = self.config
        self.action_dim = int(np.prod(action_space.shape))
        with torch.random.fork_rng(devices=rng_devices(self.device)):
            torch.manual_seed(seed)
            self.net = DecisionTransformerNet(observation_space, self.action_dim, cfg)
        self.net.to(self.device)
        if cfg.return_scale is not None:
            self.net.return_scale.fill_(cfg.return_scale)
        actor = TensorDictModule(self.net, in_keys=_IN_KEYS, out_keys=["action_pred"])
        self.loss_module = DTLoss(actor, loss_function="l2")
        self.loss_module.set_keys(action_pred="action_pred", action_target="action")
        self.loss_module.loss_mask_key = "mask"  # padding after short episodes does not count
        self.optimizer = torch.optim.AdamW(
            self.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay
        )
        warmup = max(1, cfg.warmup_steps)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda step: min(1.0, (step + 1) / warmup)
        )
        self._sample_gen = torch.Generator().manual_seed(seed)
        self.updates = 0
        self.prepared = False
        #: Best episode return of the training data; the default target return.
        self.best_return: float | None = None
        self.teacher: Teacher | None = None  # `set_teacher`

    # -- data ----------------------------------------------------------------------------------

    @property
    def context_len(self) -> int:
        """K: the window length of the batches `update` takes."""
        return self.config.context_len

    @torch.no_grad()
    def prepare(self, dataset: TrajectoryDataset, chunk: int = 65_536) -> None:
        """Fit the observation normaliser and the return scale to `dataset`, record its best
        return. `fit` calls this once; call it yourself before feeding `update` directly."""
        for start in range(0, len(dataset), chunk):
            rows = dataset.storage[start : min(start + chunk, len(dataset))]
            self.net.encoder.update_normalizer(rows["observation"].to(self.device))
        returns = dataset.episode_returns()
        if len(returns):
            best = float(returns.max())
            self.best_return = best if self.best_return is None else max(self.best_return, best)
            if self.config.return_scale is None and not self.prepared:
                self.net.return_scale.fill_(max(float(np.abs(returns).max()), 1e-6))
        self.prepared = True

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """One gradient step on a ``[B, K]`` batch from `TrajectoryDataset.sample`."""
        batch = batch.to(self.device)
        self.net.train()
        loss = self.loss_module(batch)["loss"]
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = nn.utils.clip_grad_norm_(self.net.parameters(), self.config.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        self.updates += 1
        self.steps += int(batch["mask"].sum())
        return {
            "loss/action": float(loss.detach()),
            "train/grad_norm": float(grad_norm),
            "train/lr": self.scheduler.get_last_lr()[0],
        }

    def fit(
        self,
        dataset: TrajectoryDataset | None,
        steps: int,
        batch_size: int | None = None,
        *,
        online: TrajectoryDataset | None = None,
    ) -> dict[str, float]:
        """Take `steps` gradient steps on windows sampled from `dataset`; return the metrics
        averaged over the last tenth of the steps. Sampling is seeded by the agent's seed (and
        resumes from checkpoints); dropout draws from torch's global RNG.

        With ``online`` (episodes the agent played), ``online_fraction`` of each batch is drawn
        from it; without an offline `dataset` every window is."""
        first = dataset if dataset is not None else online
        if first is None:
            raise ValueError("fit needs a dataset or online episodes")
        if not self.prepared:
            self.prepare(first)
        if not 0.0 <= self.config.online_fraction <= 1.0:
            fraction = self.config.online_fraction
            raise ValueError(f"DTConfig.online_fraction must be in [0, 1], got {fraction}")
        batch_size = batch_size or self.config.batch_size
        k = self.config.context_len
        n_online = 0
        if online is not None and len(online):
            fraction = 1.0 if dataset is None else self.config.online_fraction
            n_online = round(batch_size * fraction)
        sources = [(dataset, batch_size - n_online), (online, n_online)]
        history = []
        relabel = self.config.teacher_offline and self.teacher is not None
        relabel = relabel and dataset is not None and batch_size > n_online
        for _ in range(steps):
            parts = [ds.sample(n, k, self._sample_gen) for ds, n in sources if n]
            if relabel:  # parts[0]: the offline windows
                parts[0] = _relabelled_windows(
                    parts[0], self.teacher, self.config.teacher_offline_hold_only
                )
            batch = parts[0] if len(parts) == 1 else torch.cat(parts, dim=0)
            history.append(self.update(batch))
        tail = history[-max(1, math.ceil(steps / 10)) :]
        return {k: float(np.mean([m[k] for m in tail])) for k in tail[0]} if tail else {}

    # -- online fine-tuning --------------------------------------------------------------------

    def finetune_round(
        self,
        episodes: Iterable[EpisodeLike],
        writer: TrajectoryWriter,
        offline_dataset: TrajectoryDataset | None,
        updates: int,
        batch_size: int | None = None,
    ) -> dict[str, float]:
        """One round of online fine-tuning: append `episodes` (played by ``self.policy()`` with
        ``explore=True``) to `writer`'s dataset, raise the target return to the best one reached,
        and take `updates` gradient steps on batches mixing `offline_dataset` and all online
        windows."""
        episodes = list(episodes)
        if self.teacher is not None:
            episodes = [_relabelled(ep, self.teacher) for ep in episodes]
        writer.add_episodes(episodes)
        returns = [float(np.sum(ep.rewards, dtype=np.float64)) for ep in episodes]
        steps = sum(len(ep.rewards) for ep in episodes)
        online = TrajectoryDataset(writer.path)  # a snapshot that includes this round's episodes
        self.observe_returns(online.episode_returns())
        metrics = {}
        if updates > 0:
            metrics = self.fit(offline_dataset, updates, batch_size, online=online)
        return {
            **metrics,
            "online/episodes": float(len(returns)),
            "online/stored_steps": float(steps),  # both sides' where the learner met itself
            "online/episode_return": float(np.mean(returns)) if returns else math.nan,
            "online/target_return": float(self.best_return or math.nan),
        }

    # -- acting --------------------------------------------------------------------------------

    def set_teacher(self, teacher: Teacher) -> None:
        """DAgger in online fine-tuning: `finetune_round` stores the teacher's actions on the
        episodes' states in place of the actions played."""
        self.teacher = teacher

    def observe_returns(self, returns: np.ndarray) -> None:
        """Raise the default target return to the best of `returns` (episodes played online)."""
        if len(returns):
            best = float(np.max(returns))
            self.best_return = best if self.best_return is None else max(self.best_return, best)

    def policy(self, target_return: float | None = None) -> DTPolicy:
        """A numpy policy conditioned on `target_return` (default: the config's, else the best
        return of the training data)."""
        target = target_return if target_return is not None else self.config.target_return
        if target is None:
            target = self.best_return
        if target is None:
            raise ValueError(
                "no target return: set DTConfig.target_return, pass target_return, "
                "or train on a dataset first"
            )
        return DTPolicy(self, float(target))

    # -- checkpoints ---------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        return {
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "steps": self.steps,
            "updates": self.updates,
            "prepared": self.prepared,
            "best_return": self.best_return,
            "sample_gen": self._sample_gen.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.steps, self.updates = int(state["steps"]), int(state["updates"])
        self.prepared, self.best_return = bool(state["prepared"]), state["best_return"]
        self._sample_gen.set_state(state["sample_gen"])


# ----------------------------------------------------------------------------------------------
# Numpy-facing policy
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DTState:
    """Per-episode context of a batch of B episodes: the last ``length`` (<= K) steps, left
    aligned; ``t`` is the timestep of the next step. Every `DTPolicy.act` returns a new one."""

    observation: np.ndarray | dict[str, np.ndarray]  # (B, K, *obs)
    action: np.ndarray  # (B, K, A)
    return_to_go: np.ndarray  # (B, K)
    timestep: np.ndarray  # (B, K) int64
    length: int = 0
    t: int = 0


class DTPolicy(Policy):
    """Acts from the context held in its ``state``; the return-to-go starts at ``target_return``
    and drops by each ``reward`` handed to `act` (Chen et al. 2021, Algorithm 1)."""

    def __init__(self, agent: DecisionTransformerAgent, target_return: float):
        self.agent = agent
        self.observation_space, self.action_space = agent.observation_space, agent.action_space
        self.target_return = target_return
        self.k = agent.config.context_len
        # Exploration noise; seeded so that a run's online episodes repeat.
        self._rng = np.random.default_rng([agent.seed, agent.updates])

    def initial_state(self, batch_size: int) -> DTState:
        def zeros(space: gym.spaces.Box) -> np.ndarray:
            return np.zeros((batch_size, self.k, *space.shape), dtype=space.dtype)

        space = self.observation_space
        obs = (
            {key: zeros(s) for key, s in space.spaces.items()}
            if isinstance(space, gym.spaces.Dict)
            else zeros(space)
        )
        return DTState(
            observation=obs,
            action=np.zeros((batch_size, self.k, self.agent.action_dim), dtype=np.float32),
            return_to_go=np.zeros((batch_size, self.k), dtype=np.float32),
            timestep=np.zeros((batch_size, self.k), dtype=np.int64),
        )

    @torch.no_grad()
    def act(
        self,
        obs: Observation,
        state: DTState | None = None,
        *,
        reward: np.ndarray | None = None,
        explore: bool = False,
    ) -> tuple[np.ndarray, DTState]:
        if isinstance(obs, dict):
            batch = len(next(iter(obs.values())))
        else:
            batch = len(obs)
        if state is None:
            state = self.initial_state(batch)
        if state.length == 0:
            rtg = np.full(batch, self.target_return, dtype=np.float32)
        elif reward is None:
            raise ValueError("DTPolicy.act needs the previous step's reward after the first step")
        else:
            rtg = state.return_to_go[:, state.length - 1] - np.asarray(reward, np.float32)
        # Append step t: shift the window left once it is full, then write at `pos`.
        full = state.length == self.k
        pos = self.k - 1 if full else state.length

        def push(ctx: np.ndarray, value: np.ndarray) -> np.ndarray:
            out = np.concatenate([ctx[:, 1:], ctx[:, :1]], axis=1) if full else ctx.copy()
            out[:, pos] = value
            return out

        if isinstance(obs, dict):
            ctx_obs = {key: push(state.observation[key], obs[key]) for key in state.observation}
        else:
            ctx_obs = push(state.observation, obs)
        ctx_action = push(state.action, 0.0)  # a_t is not known yet; causality hides it anyway
        ctx_rtg = push(state.return_to_go, rtg)
        ctx_time = push(state.timestep, state.t)

        net, device = self.agent.net, self.agent.device
        was_training = net.training
        net.eval()
        pred = net(
            obs_to_torch(ctx_obs, device),
            torch.as_tensor(ctx_action, device=device),
            torch.as_tensor(ctx_rtg, device=device).unsqueeze(-1),
            torch.as_tensor(ctx_time, device=device),
        )  # (B, K, A)
        net.train(was_training)
        action = pred[:, pos].cpu().numpy().astype(np.float32)  # (B, A)
        if explore and self.agent.config.explore_std > 0:
            noise = self._rng.normal(0.0, self.agent.config.explore_std, action.shape)
            action = np.clip(action + noise, -1.0, 1.0).astype(np.float32)
        ctx_action[:, pos] = action  # what was done, noise included
        new_state = DTState(
            observation=ctx_obs,
            action=ctx_action,
            return_to_go=ctx_rtg,
            timestep=ctx_time,
            length=min(state.length + 1, self.k),
            t=state.t + 1,
        )
        return action.reshape(batch, *self.action_space.shape), new_state


# ----------------------------------------------------------------------------------------------
# Online fine-tuning
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Relabelled:
    """An `EpisodeLike` with the teacher's actions (`DecisionTransformerAgent.set_teacher`)."""

    observations: Any
    actions: np.ndarray
    rewards: np.ndarray
    terminated: bool
    truncated: bool
    meta: dict[str, Any]


def _relabelled(episode: EpisodeLike, teacher: Teacher) -> _Relabelled:
    actions = teacher(obs_to_torch(episode.observations)).cpu().numpy().astype(np.float32)
    return _Relabelled(
        episode.observations,
        actions.reshape(np.shape(episode.actions)),
        episode.rewards,
        episode.terminated,
        episode.truncated,
        {**episode.meta, "actions": "teacher"},
    )


def _relabelled_windows(
    batch: TensorDictBase, teacher: Teacher, hold_only: bool = False
) -> TensorDictBase:
    """``[B, K]`` windows with the teacher's actions on their states (padding too: it repeats
    an episode's last step); ``hold_only``: the recorded actions with the teacher's hold."""
    flat = batch["observation"].flatten(0, 1)  # (B * K, *obs)
    if hold_only:
        actions = teacher(flat, base=batch["action"].flatten(0, 1))
    else:
        actions = teacher(flat)
    actions = actions.to(batch["action"].dtype)
    batch.set("action", actions.reshape(batch["action"].shape))
    return batch


class EpisodeLike(Protocol):
    """One episode as `matches.archive.Episode` holds it."""

    observations: Any  # (T, ...) array or dict of them
    actions: np.ndarray  # (T, A)
    rewards: np.ndarray  # (T,)
    terminated: bool
    truncated: bool
    meta: dict[str, Any]


__all__ = [
    "DTConfig",
    "DTPolicy",
    "DTState",
    "DecisionTransformerAgent",
    "DecisionTransformerNet",
]
