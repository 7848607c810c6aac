"""What DDPG and SAC share: replay, warm-up, the updates-to-data schedule, the Q critic.

`OffPolicyAgent` owns the parts that do not depend on the algorithm (as Stable-Baselines3's
``OffPolicyAlgorithm``): the replay buffer and the generator its sampler draws from, the warm-up
of uniform random actions, the schedule of ``utd_ratio`` gradient steps per collected env step,
the normaliser sync, and the counters a checkpoint resumes from. An algorithm (`agents.ddpg`,
`agents.sac`) subclasses it and adds its config, networks, torchrl loss and one gradient step:

- `behaviour(explore)`: its acting module (reads ``"observation"``, writes ``"action"``);
- `_gradient_step(sample)`: one optimisation step on a replay sample, returning its metrics;
- `_encoder_copies()`: the loss module's parameter TensorDicts that hold copies of encoders (the
  critics, the target networks), which receive the actor encoder's normaliser statistics;
- `_saved_parts()`: its stateful parts (loss module, optimisers) by checkpoint key.

Replay. A collected batch in torchrl's layout is flattened to transitions and cut down to
`REPLAY_KEYS` (`to_replay`). ``("next", "terminated")`` must be there: the TD(0) estimators of
torchrl's losses stop bootstrapping on it and fall back to ``("next", "done")`` when it is
missing, which would also stop them at time limits. `FrameReplay` stores each observation once
and rebuilds s' from the next row's s when sampling (about 0.6 of the memory of storing both:
213 MiB for 300k swordfight transitions against 351 MiB).

Observations. The actor's `ObsEncoder` owns the running normaliser. Each `update` folds the new
observations into it *before* they are stored, then copies the statistics into every encoder
copy of the loss module, so all networks see one normalisation during the gradient steps.
"""

from __future__ import annotations

import abc
from collections import deque
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from agents.base import Agent, Policy, Teacher
from agents.errors import ConfigError
from agents.nets import ObsEncoder, mlp
from agents.policy import ModulePolicy
from agents.search import Choice, Float

if TYPE_CHECKING:
    from agents.datasets import TrajectoryDataset

#: The ranges `arena tune` searches for every off-policy agent (after rl-zoo's SAC and TD3
#: samplers); SAC and DDPG add their own exploration setting.
OFF_POLICY_SEARCH_SPACE = MappingProxyType(
    {
        "actor_lr": Float(1e-4, 3e-3, log=True),
        "critic_lr": Float(1e-4, 3e-3, log=True),
        "gamma": Choice((0.9, 0.95, 0.98, 0.99, 0.995)),
        "tau": Choice((0.001, 0.005, 0.01, 0.02, 0.05)),
        "batch_size": Choice((64, 128, 256, 512)),
        "warmup_steps": Choice((1_000, 2_500, 5_000, 10_000)),
    }
)

# ----------------------------------------------------------------------------------------------
# Replay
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
#: In a replay sample of an agent with demonstrations: ``(B,)`` bool, the row is one of them.
DEMO_KEY = "demo"
#: A sample's behaviour actions where a teacher gave them (`OffPolicyAgent.set_teacher`).
BEHAVIOUR_KEY = "behaviour_action"


class FrameReplay:
    """Uniform replay of transitions whose observations are stored once, as frames.

    A collected batch, flattened env by env, holds s and s' on every row, and a row's s' is the
    next row's s wherever its episode goes on inside the batch. So each row's s becomes a frame,
    and its s' is the next row's frame where the two are equal (compared, not assumed), else a
    frame of its own: at an episode's end and at each env's last step in the batch. With T steps
    per env in a batch that is about ``1 + 1/T`` frames per transition (1.06 at T = 16) instead
    of 2; images stay in their own dtype (uint8). A sample gathers both frames back, so it has
    the keys of the batch (`REPLAY_KEYS`).

    Transitions live in a ring of `capacity`, frames in a ring of `frame_capacity` (default an
    eighth more). A transition whose frames were overwritten is no longer sampled: `len` counts
    the newest transitions that have all their frames, `capacity` at most.
    """

    def __init__(
        self,
        capacity: int,
        batch_size: int,
        device: torch.device,
        generator: torch.Generator,
        frame_capacity: int | None = None,
    ):
        self.capacity, self.batch_size, self.device = int(capacity), int(batch_size), device
        self.frame_capacity = int(frame_capacity or capacity + -(-capacity // 8))
        self.generator = generator
        self._rows: TensorDictBase | None = None  # (capacity,) action, ("next", ...), "frames"
        self._frames: TensorDictBase | None = None  # (frame_capacity,) "observation"
        self._written = 0  # transitions ever added
        self._frames_written = 0  # frames ever added
        # (first transition, first frame, rows) of each batch that may still be sampled: row r of
        # a batch has its s in frame first + r, and its s' in a later frame.
        self._batches: deque[tuple[int, int, int]] = deque()

    def extend(self, data: TensorDictBase) -> None:
        """Add flat transitions (`to_replay`'s output, consecutive rows in time order). Of a
        batch larger than the rings, the newest rows that fit are kept."""
        n = data.shape[0]
        obs = TensorDict({"observation": data.get("observation")}, [n])
        nxt = TensorDict({"observation": data.get(("next", "observation"))}, [n])
        same = torch.zeros(n, dtype=torch.bool, device=data.device)
        if n > 1:  # s' of row r is s of row r + 1 (a step inside an episode)
            same[:-1] = _rows_equal(nxt[:-1], obs[1:])
        # Frames that rows r.. need, non-increasing in r: drop the oldest rows that do not fit.
        need = (2 - same.long()).flip(0).cumsum(0).flip(0)
        drop = max(n - self.capacity, int((need > self.frame_capacity).sum()))
        if drop:
            data, obs, nxt, same, n = data[drop:], obs[drop:], nxt[drop:], same[drop:], n - drop
        extra = (~same).nonzero().squeeze(-1)  # rows whose s' needs a frame of its own
        f0 = self._frames_written
        next_frame = torch.arange(f0 + 1, f0 + n + 1, device=data.device)
        next_frame[extra] = f0 + n + torch.arange(len(extra), device=data.device)
        frames = torch.stack([torch.arange(f0, f0 + n, device=data.device), next_frame], -1)
        rows = data.exclude("observation", ("next", "observation"))
        rows.set("frames", frames)
        new_frames = torch.cat([obs, nxt[extra]])  # (n + extra,)
        if self._rows is None:  # allocate on the first batch, with its keys and dtypes
            self._rows = rows[:1].expand(self.capacity).clone().to(self.device)
            self._frames = new_frames[:1].expand(self.frame_capacity).clone().to(self.device)
        t_idx = torch.arange(self._written, self._written + n) % self.capacity
        f_idx = torch.arange(f0, f0 + len(new_frames)) % self.frame_capacity
        self._rows[t_idx.to(self.device)] = rows.to(self.device)
        self._frames[f_idx.to(self.device)] = new_frames.to(self.device)
        self._batches.append((self._written, f0, n))
        self._written += n
        self._frames_written += len(new_frames)

    def _window(self) -> tuple[int, int]:
        """The transitions ``[lo, hi)`` (numbered from the first ever added) with all frames."""
        lo = max(0, self._written - self.capacity)
        oldest_frame = max(0, self._frames_written - self.frame_capacity)
        while self._batches:
            t0, f0, n = self._batches[0]
            if t0 + n <= lo or f0 + n <= oldest_frame:  # every row overwritten
                self._batches.popleft()
                continue
            lo = max(lo, t0 + max(0, oldest_frame - f0))
            break
        return lo, self._written

    def __len__(self) -> int:
        lo, hi = self._window()
        return hi - lo

    @property
    def frames_stored(self) -> int:
        """Frames ever written (each observation once, plus the s' that no next row holds)."""
        return self._frames_written

    def nbytes(self) -> int:
        """Bytes the two rings hold (0 before the first batch allocates them)."""
        rings = [r for r in (self._rows, self._frames) if r is not None]
        return sum(x.numel() * x.element_size() for r in rings for x in r.values(True, True))

    def _gather(self, numbers: torch.Tensor) -> TensorDictBase:
        assert self._rows is not None and self._frames is not None
        rows = self._rows[(numbers % self.capacity).to(self.device)]
        frames = rows.pop("frames") % self.frame_capacity  # (B, 2)
        rows.set("observation", self._frames.get("observation")[frames[:, 0]])
        rows.set(("next", "observation"), self._frames.get("observation")[frames[:, 1]])
        return rows

    def sample(self, batch_size: int | None = None) -> TensorDictBase:
        """`batch_size` transitions drawn uniformly (with replacement) by `generator`."""
        lo, hi = self._window()
        if hi == lo:
            raise RuntimeError("the replay buffer is empty")
        size = (batch_size or self.batch_size,)
        return self._gather(lo + torch.randint(hi - lo, size, generator=self.generator))

    def __getitem__(self, index) -> TensorDictBase:
        """Transitions by position among the sampleable ones, oldest first (``replay[:]``)."""
        lo, hi = self._window()
        return self._gather(torch.arange(lo, hi)[index].reshape(-1))


def _rows_equal(a: TensorDictBase, b: TensorDictBase) -> torch.Tensor:
    """``(N,)``: row i of every entry of `a` equals row i of `b` (``==``, element by element)."""
    out = torch.ones(a.shape[0], dtype=torch.bool, device=a.device)
    for key in a.keys(True, True):
        x, y = a.get(key), b.get(key)
        out &= (x == y).reshape(len(x), -1).all(-1)
    return out


def make_replay_buffer(
    capacity: int, batch_size: int, device: torch.device, seed: int
) -> tuple[FrameReplay, torch.Generator]:
    """Uniform replay (torchrl's prioritized buffer needs the C++ extension, absent here) and the
    generator its sampler draws from: on the CPU whatever the storage's device, so that a
    checkpoint's sampler state is the same on every device (the indices move to the storage)."""
    rng = torch.Generator().manual_seed(seed)
    return FrameReplay(capacity, batch_size, device, rng), rng


def to_replay(batch: TensorDictBase, device: torch.device) -> TensorDictBase:
    """A collected batch (any batch shape) -> flat transitions with `REPLAY_KEYS` only."""
    flat = batch.reshape(-1).select(*REPLAY_KEYS, *OPTIONAL_REPLAY_KEYS, strict=False)
    missing = [key for key in REPLAY_KEYS if key not in flat.keys(True)]
    if missing:
        # Without "terminated", torchrl would fall back to "done" and stop bootstrapping at
        # truncations too; without ("next", "observation") there is no s'.
        raise KeyError(f"collected batch lacks {missing}")
    return flat.to(device)


def demonstrations(dataset: TrajectoryDataset) -> TensorDictBase:
    """A trajectory dataset's steps (a match archive's, say) as replay transitions with
    `REPLAY_KEYS`: s' is the next row of the same episode. The dataset does not hold the s' of
    an episode's last step: where the episode terminated there, s stands in for it (a terminal
    s' is never bootstrapped from); a truncated last step is left out."""
    parts = []
    for i in range(dataset.num_episodes):
        ep = dataset.episode(i)
        obs = ep.get("observation")
        nxt = ep.get("next")
        terminated = bool(nxt.get("terminated")[-1])
        rows = len(ep) if terminated else len(ep) - 1
        if rows == 0:
            continue
        next_obs = torch.cat([obs[1:], obs[-1:]])[:rows] if terminated else obs[1:]
        parts.append(
            TensorDict(
                {
                    "observation": obs[:rows],
                    "action": ep.get("action")[:rows],
                    "next": {
                        "observation": next_obs,
                        "reward": nxt.get("reward")[:rows],
                        "done": nxt.get("done")[:rows],
                        "terminated": nxt.get("terminated")[:rows],
                    },
                },
                [rows],
            )
        )
    if not parts:
        raise ValueError(f"dataset {dataset.path} holds no transition to replay")
    return torch.cat(parts)


def behaviour_action(sample: TensorDictBase) -> torch.Tensor:
    """``(B, A)``: what `OffPolicyConfig.action_l2` pulls the actor's action towards on each
    row of `sample`: the demonstrated action on a demonstration's row, the teacher's on the
    agent's own rows where it has one (`BEHAVIOUR_KEY`), else the zero action."""
    if BEHAVIOUR_KEY in sample.keys():
        return sample.get(BEHAVIOUR_KEY)
    action = sample.get("action")
    if DEMO_KEY not in sample.keys():
        return torch.zeros_like(action)
    return action * sample.get(DEMO_KEY).unsqueeze(-1).to(action.dtype)


def behaviour_loss(action: torch.Tensor, sample: TensorDictBase, own_rows: bool) -> torch.Tensor:
    """The mean of ``(a - b)^2`` over the rows of `sample` and the actuators, ``a`` the actor's
    `action` and ``b`` the row's `behaviour_action`; over the demonstrations' rows only where
    `sample` has some and not `own_rows` (`OffPolicyConfig.behaviour_on_own_rows`)."""
    squared = (action - behaviour_action(sample)).square().mean(-1)  # (B,)
    if own_rows or DEMO_KEY not in sample.keys():
        return squared.mean()
    demo = sample.get(DEMO_KEY).to(squared.dtype)
    return (squared * demo).sum() / demo.sum().clamp(min=1.0)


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


# ----------------------------------------------------------------------------------------------
# Acting
# ----------------------------------------------------------------------------------------------


def action_dim_of(action_space: gym.Space) -> int:
    """Flat size of a [-1, 1] `Box` action space (raises for anything else)."""
    if not isinstance(action_space, gym.spaces.Box):
        raise TypeError(f"continuous Box actions required, got {action_space}")
    if not (np.allclose(action_space.low, -1.0) and np.allclose(action_space.high, 1.0)):
        raise ValueError("actions must be bounded in [-1, 1]; rescale in the env")
    return int(np.prod(action_space.shape))


class Warmup(TensorDictModuleBase):
    """`module`'s actions replaced by uniform random ones for the first `frames` env steps it
    sees (`module` still acts, so torch's generator draws the same numbers either way).

    The countdown lives in the module, so a copy sent to a rollout worker counts its own steps.
    """

    def __init__(self, module: TensorDictModuleBase, frames: int):
        super().__init__()
        self.module = module
        self.in_keys, self.out_keys = list(module.in_keys), list(module.out_keys)
        self.frames_left = int(frames)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        td = self.module(td)
        if self.frames_left > 0:
            action = td.get("action")
            td.set("action", torch.rand_like(action) * 2 - 1)
            self.frames_left -= td.batch_size.numel()
        return td


def init_output_layer(head: nn.Sequential, scale: float | None) -> None:
    """Multiply the last `nn.Linear` of `head` by `scale` and zero its bias (None: leave it)."""
    if scale is None:
        return
    last = head[-1]
    with torch.no_grad():
        last.weight.mul_(scale)
        last.bias.zero_()


# ----------------------------------------------------------------------------------------------
# Networks and optimisation
# ----------------------------------------------------------------------------------------------


class QNetwork(nn.Module):
    """``Q(s, a)``: encoder(s) concatenated with a -> MLP -> scalar."""

    def __init__(self, observation_space: gym.Space, action_dim: int, config: Any):
        # `config` is a DDPGConfig or SACConfig: ``hidden``, ``encoder_dim``, ``normalize_obs``.
        super().__init__()
        self.encoder = ObsEncoder(observation_space, config.encoder_dim, config.normalize_obs)
        self.head = mlp(self.encoder.out_dim + action_dim, 1, config.hidden)

    def forward(self, obs, action: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.encoder(obs), action], dim=-1))  # (*B, 1)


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


@dataclass(frozen=True)
class OffPolicyConfig:
    """What every off-policy agent's config holds: discounting, targets, replay and schedule,
    network sizes. DDPG and SAC add their own fields (defaults: cleanrl's)."""

    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak factor of the target networks: ``target <- (1 - tau) * target + tau * online``."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critic(s)."""
    batch_size: int = 256
    """Transitions per gradient step."""
    buffer_size: int = 300_000
    """Replay capacity in transitions (allocated in full at the first `update`, with frames for
    an eighth more observations, see `FrameReplay`)."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of the actor and critic heads (after the encoders)."""
    encoder_dim: int = 256
    """Feature size of each `ObsEncoder`."""
    normalize_obs: bool = True
    """Normalise vector observations with running statistics."""
    warmup_steps: int = 5_000
    """Env steps of warm-up actions, with no gradient step, before learning starts."""
    warmup_uniform: bool = True
    """Warm-up actions are uniform random (True) or the actor's own exploration (False: in an env
    where random actions fell the agent at once, the buffer starts with what its policy does)."""
    actor_init: float | None = None
    """Scale of the actor's output layer at initialisation, its bias zeroed (None: PyTorch's
    default). A small value (the DDPG paper's 3e-3) starts the policy at the zero action, which
    in the swordfight env is the upright reference pose: the learner starts standing."""
    action_l2: float = 0.0
    """Weight of the mean squared action (the actor's, on the batch's states) in the actor's
    loss: TD3+BC's behaviour-cloning term with the zero action as the behaviour. In the
    swordfight env that is the upright pose, which the actor then leaves only where the critic
    says a move pays; without it an untrained critic's action gradient, followed by Adam at
    full step size, swings the actor to the action bounds within a few hundred updates (SAC:
    shared-encoder layout only). On a demonstration's rows the behaviour is the demonstrated
    action (TD3+BC proper)."""
    q_normalize: bool = False
    """Divide the actor's Q term by the batch's mean ``|Q|`` (detached) where that is above 1:
    TD3+BC's ``lambda = alpha / mean |Q|`` with alpha 1 (Fujimoto and Gu 2021), never
    amplifying the small Q of the first updates. A growing Q then does not swamp `action_l2`'s
    pull on the actor. DDPG reads ``Q(s, a)`` on the batch's actions; SAC ``min_i Q_i(s, a)``
    on its actor's draws (shared-encoder layout only)."""
    behaviour_on_own_rows: bool = True
    """With demonstrations: `action_l2` also pulls the actor towards the zero action (or the
    teacher's action, with a teacher) on the agent's own rows (False: on the demonstrations'
    rows only, towards their actions, so the two do not pull the actor apart on states both
    visit)."""
    demo_ratio: float = 0.5
    """Share of every replay sample drawn from the demonstrations, for a run that has some
    (``arena train --set demos=DATASET``): RLPD's symmetric sampling (Ball et al. 2023) at
    0.5."""
    utd_ratio: float = 1.0
    """Gradient steps per collected env step (updates-to-data ratio)."""
    max_grad_norm: float | None = None
    """Clip gradient norms to this value (None: no clipping)."""


class OffPolicyAgent(Agent):
    """Replay, warm-up and the updates-to-data schedule; a subclass adds the learning.

    `config` needs ``buffer_size``, ``batch_size``, ``warmup_steps`` and ``utd_ratio``. The
    subclass builds its networks after calling ``super().__init__`` and sets `actor_encoder`.
    """

    kind = "off-policy"
    #: The replay sampler's generator, the warm-up's and the updates-to-data schedule's progress
    #: (the optimisers are found by their form); not in a play-only checkpoint.
    training_only = frozenset({"replay_rng", "frames_stored", "owed_updates"})

    #: The actor's encoder; it owns the running normaliser statistics.
    actor_encoder: ObsEncoder

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.spaces.Box,
        config: Any = None,
        *,
        device: str = "auto",
        seed: int = 0,
    ):
        super().__init__(observation_space, action_space, config, device=device, seed=seed)
        self.replay, self._replay_rng = make_replay_buffer(
            self.config.buffer_size, self.config.batch_size, self.device, seed
        )
        self.frames_stored = 0  # transitions ever added to the replay buffer
        self.demos: FrameReplay | None = None  # `add_demonstrations`
        self.teacher: Teacher | None = None  # `set_teacher`
        self.updates = 0  # gradient steps taken
        self._owed_updates = 0.0  # fractional gradient steps carried over (utd_ratio)

    # -- what the algorithm adds -----------------------------------------------------------------

    @abc.abstractmethod
    def behaviour(self, explore: bool) -> TensorDictModuleBase:
        """The acting module (reads "observation", writes "action"), exploring or greedy."""

    @abc.abstractmethod
    def _gradient_step(self, sample: TensorDictBase) -> dict[str, float]:
        """One optimisation step on a replay sample; returns its metrics."""

    @abc.abstractmethod
    def _encoder_copies(self) -> tuple[TensorDictBase, ...]:
        """The loss module's parameter TensorDicts holding copies of an encoder."""

    @abc.abstractmethod
    def _saved_parts(self) -> dict[str, Any]:
        """Checkpoint key -> a part with ``state_dict``/``load_state_dict`` (loss, optimisers)."""

    # -- acting ----------------------------------------------------------------------------------

    def collector_policy(self, explore: bool = True) -> TensorDictModuleBase:
        """`behaviour`, its actions replaced by uniform ones until `warmup_steps` are stored (with
        `warmup_uniform`; else the policy's own exploration from the start)."""
        if not explore or not self.config.warmup_uniform:
            return self.behaviour(explore)
        return Warmup(self.behaviour(True), max(0, self.config.warmup_steps - self.frames_stored))

    def policy(self) -> Policy:
        return ModulePolicy(
            self.observation_space,
            self.action_space,
            self.behaviour(False),
            self.behaviour(True),
            self.device,
        )

    # -- learning --------------------------------------------------------------------------------

    def add_demonstrations(self, data: TensorDictBase) -> None:
        """Replay `data` (transitions with `REPLAY_KEYS`, e.g. `demonstrations` of a dataset)
        beside the agent's own: `demo_ratio` of every sample's rows come from it, marked by
        `DEMO_KEY`. Kept in memory, not in checkpoints (a resumed run adds them again); the
        observation normaliser keeps following the agent's own data."""
        if not 0.0 < self.config.demo_ratio < 1.0:
            raise ConfigError(f"demo_ratio must be in (0, 1), got {self.config.demo_ratio}")
        data = to_replay(data, self.device).select(*REPLAY_KEYS)
        self.demos = FrameReplay(len(data), 1, self.device, self._replay_rng, len(data) * 2)
        self.demos.extend(data)

    def set_teacher(self, teacher: Teacher) -> None:
        """Kickstarting: the behaviour `action_l2` pulls the actor towards on the agent's own
        rows becomes `teacher`'s greedy action on their states, rather than the zero action."""
        if self.config.action_l2 <= 0 or not self.config.behaviour_on_own_rows:
            raise ConfigError(
                "teacher: the teacher's actions are the behaviour that agent.action_l2 pulls "
                "towards on the agent's own rows; set action_l2 > 0 and behaviour_on_own_rows"
            )
        self.teacher = teacher

    def _sample(self) -> TensorDictBase:
        """A replay sample of ``batch_size`` rows: the agent's own, then `demo_ratio` of
        demonstrations when it has some; with a teacher, its actions on the own rows' states
        under `BEHAVIOUR_KEY` (the demonstrations' rows hold their own actions there)."""
        if self.demos is None:
            return self._with_teacher(self.replay.sample())
        demos = round(self.config.batch_size * self.config.demo_ratio)
        own = self._with_teacher(self.replay.sample(self.config.batch_size - demos))
        own = own.select(*REPLAY_KEYS, *([BEHAVIOUR_KEY] if self.teacher else []))
        demo = self.demos.sample(demos)
        if self.teacher is not None:
            demo.set(BEHAVIOUR_KEY, demo.get("action"))
        own.set(DEMO_KEY, torch.zeros(own.shape, dtype=torch.bool, device=self.device))
        demo.set(DEMO_KEY, torch.ones(demo.shape, dtype=torch.bool, device=self.device))
        return torch.cat([own, demo])

    def _with_teacher(self, sample: TensorDictBase) -> TensorDictBase:
        if self.teacher is not None:
            action = self.teacher(sample.get("observation"))
            sample.set(BEHAVIOUR_KEY, action.reshape(sample.get("action").shape))
        return sample

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """Store the collected transitions, then take ``utd_ratio`` gradient steps per env step
        (none until `warmup_steps` transitions are stored); returns the steps' mean metrics."""
        data = to_replay(batch, self.device)
        self.actor_encoder.update_normalizer(data["observation"])
        sync_obs_stats(self.actor_encoder, *self._encoder_copies())
        self.replay.extend(data)
        self.frames_stored += data.numel()
        if self.frames_stored < self.config.warmup_steps:
            return {}
        self._owed_updates += data.numel() * self.config.utd_ratio
        n_updates = int(self._owed_updates)
        self._owed_updates -= n_updates
        sums: dict[str, float] = {}
        for _ in range(n_updates):
            for k, v in self._gradient_step(self._sample()).items():
                sums[k] = sums.get(k, 0.0) + v
            self.updates += 1
        return {k: v / n_updates for k, v in sums.items()} if n_updates else {}

    # -- checkpoints -----------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """`_saved_parts` (weights, targets, optimiser states), the replay sampler's generator
        and the counters; not the replay contents."""
        return {
            **{key: part.state_dict() for key, part in self._saved_parts().items()},
            "replay_rng": self._replay_rng.get_state(),
            "steps": self.steps,
            "frames_stored": self.frames_stored,
            "updates": self.updates,
            "owed_updates": self._owed_updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for key, part in self._saved_parts().items():
            part.load_state_dict(state[key])
        self._replay_rng.set_state(state["replay_rng"])
        self.steps, self.updates = int(state["steps"]), int(state["updates"])
        self.frames_stored = int(state["frames_stored"])
        self._owed_updates = float(state["owed_updates"])
