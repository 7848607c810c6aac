"""The contract every agent meets: `Policy` (acts), `Agent` (learns), `OfflineAgent` and
`FineTunable` (learn from datasets). `agents.registry` finds agents by name;
`agents.testing.check_agent` checks an agent against this page.

Policy
    Acts on a *batch* of observations given as numpy arrays, the way a match runner or a
    tournament holds them. Observations are a plain vector batch ``(B, D)`` or a dict of named
    entries, each batched (``{"vision": (B, H, W, 3) uint8, "proprio": (B, D) float32}``).
    Actions are ``(B, A)`` float32 in ``[-1, 1]``. Per-episode memory (a Decision Transformer's
    context, anything recurrent) lives in the ``state`` value `Policy.act` returns and is handed
    back on the next call, never in the policy object, so one policy plays many matches at once.

Agent
    Owns networks and optimisers. Class fields: ``name`` (the registry name, stored in
    checkpoints), ``description`` (one line for ``arena train --help``), ``kind`` (below),
    ``config_class`` (a frozen dataclass of primitives and tuples, or None) and
    ``selfplay_defaults`` (config fields that differ from the defaults for self-play on the
    swordfight env); optionally ``search_space``, the ranges `arena tune` searches (config field
    -> `agents.search.Float` / `Int` / `Choice`; plain data, so a plugin is tunable without
    editing arena; empty: not tunable unless ``arena tune --space FILE.toml`` gives ranges);
    optionally ``training_only``, the ``state_dict`` entries a play-only checkpoint leaves out
    beyond the optimiser states it finds itself (`agents.checkpoint`).
    Every agent is built as
    ``Agent(observation_space, action_space, config=None, *, device="auto", seed=0)`` from the
    spaces of ONE env; `Agent.__init__` stores them, ``config`` (``config_class()`` when None),
    ``seed``, ``device`` (resolved) and ``steps = 0``. Then, for each ``kind``, the trainer calls:

    - ``"on-policy"`` and ``"off-policy"``: ``collector_policy(explore=True)`` once, a
      tensordict module that a torchrl collector runs (reads ``"observation"``, writes
      ``"action"`` and whatever `update` needs); then for every collected batch it adds the
      batch's frames to ``steps`` and calls ``update(batch)``, a TensorDict ``[N_envs, T]`` in
      torchrl's layout (``"observation"``, ``"action"``, ``("next", "reward" | "done" |
      "terminated" | "truncated" | "observation")`` plus what `collector_policy` wrote). An
      on-policy agent runs its epochs on that rollout; an off-policy agent adds it to its replay
      buffer and takes its gradient steps (and handles its own warm-up).
    - ``"offline"`` (an `OfflineAgent`): ``prepare(dataset)`` once with the
      `agents.datasets.TrajectoryDataset`, then ``update(dataset.sample(batch_size,
      agent.context_len))`` for every gradient step. A `FineTunable` agent may then play
      self-play games with ``policy().act(..., explore=True)`` and learn from them:
      ``finetune_round(episodes, writer, offline_dataset, updates, batch_size)`` per round.
    - ``"none"`` (baselines): nothing; the agent only gives a policy.

    Kickstarting (Schmitt et al. 2018, https://arxiv.org/abs/1803.03835): an agent that can
    learn from a teacher overrides ``set_teacher(teacher)``; the trainer calls it once, before
    the first batch, with a `Teacher` (observations in the collector's layout -> the teacher's
    greedy actions) when ``--set teacher=ENTRANT`` asks for one. The default refuses.

    For every kind: ``policy()`` for evaluation games, opponent snapshots and tournaments (it
    shares the agent's weights), and ``state_dict()`` / ``load_state_dict()`` for checkpoints
    (`agents.checkpoint`: tensors and primitives only, read back with ``weights_only=True``;
    ``steps`` is saved beside them). `update` returns named float metrics (``loss/critic``).

This package never imports `arena`.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import gymnasium as gym
import numpy as np

from agents.errors import ConfigError

if TYPE_CHECKING:
    import torch

    from agents.datasets import TrajectoryDataset, TrajectoryWriter

Observation = np.ndarray | dict[str, np.ndarray]
#: ``teacher(obs)``: a batch of observations as the collector holds them (a ``(B, ...)`` tensor
#: or TensorDict under ``"observation"``) -> the teacher's greedy actions, ``(B, A)`` in [-1, 1].
#: A teacher that holds some dimensions (`agents.policy.policy_teacher`) also takes
#: ``teacher(obs, base=ACTIONS)``: ``ACTIONS`` with only its hold laid over them.
Teacher = Callable[..., "torch.Tensor"]
Kind = Literal["on-policy", "off-policy", "offline", "none"]
KINDS: tuple[str, ...] = ("on-policy", "off-policy", "offline", "none")


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """``"auto"`` -> CUDA when available, else CPU; anything else -> ``torch.device(device)``."""
    import torch  # here, so that the Policy protocol can be imported without torch

    if isinstance(device, torch.device):
        return device
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def rng_devices(*devices: str | torch.device | None) -> list[int]:
    """The CUDA devices that a `torch.random.fork_rng` around `torch.manual_seed` must save and
    restore: every one where CUDA is in use (one of `devices`, or initialised already), since
    `manual_seed` reseeds them all; none elsewhere, so that a CPU process never starts CUDA."""
    import torch

    cuda = any(d is not None and torch.device(d).type == "cuda" for d in devices)
    return list(range(torch.cuda.device_count())) if cuda or torch.cuda.is_initialized() else []


class Policy(abc.ABC):
    """Maps a batch of observations to a batch of actions in [-1, 1]."""

    #: The observation space of ONE env (unbatched) this policy was built for.
    observation_space: gym.Space
    #: The action space of ONE env: a `gym.spaces.Box` with bounds [-1, 1].
    action_space: gym.spaces.Box

    def initial_state(self, batch_size: int) -> Any:
        """Per-episode state for `batch_size` fresh episodes (None for memoryless policies)."""
        return None

    @abc.abstractmethod
    def act(
        self,
        obs: Observation,
        state: Any = None,
        *,
        reward: np.ndarray | None = None,
        explore: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """Return ``(actions (B, A) float32, new_state)``.

        ``reward`` is the ``(B,)`` reward the previous action earned (None on an episode's first
        step); return-conditioned policies need it, the others ignore it. ``explore`` samples from
        the behaviour distribution instead of acting greedily.
        """


class Agent(abc.ABC):
    """A learning algorithm: networks, optimisers, `policy()` and `update(batch)`; see the module
    docstring for what the trainer calls for each ``kind``."""

    #: Registry name; checkpoints store it and `agents.registry.factory` finds the class by it.
    name: ClassVar[str]
    #: One line shown by ``arena train --help`` and `agents.describe`.
    description: ClassVar[str]
    #: How the trainer feeds it (see the module docstring).
    kind: ClassVar[Kind]
    #: The frozen dataclass type of ``config`` (None for agents without one); checkpoints store
    #: ``dataclasses.asdict(config)`` and rebuild it with ``config_class(**fields)``.
    config_class: ClassVar[type | None] = None
    #: Agent config fields for self-play on the swordfight env that differ from the config's
    #: defaults (the trainer applies them; ``--set agent.KEY=...`` overrides them).
    selfplay_defaults: ClassVar[Mapping[str, Any]] = MappingProxyType({})
    #: Hyper-parameter ranges for `arena tune`: config field -> `agents.search.Float`, `Int` or
    #: `Choice` (`agents.search.check_space` holds them against ``config_class``).
    search_space: ClassVar[Mapping[str, Any]] = MappingProxyType({})
    #: Top-level `state_dict` entries that only resuming training needs, beyond the optimiser
    #: states `agents.checkpoint.training_only_keys` finds by their form: schedulers, sampling
    #: generators, schedule counters. A play-only checkpoint leaves them out, and loading one
    #: takes them from the freshly built agent; so never name an entry holding weights that
    #: acting uses. ``ENTRY/PREFIX`` names the tensors of entry ENTRY (a module's state dict)
    #: whose names start with PREFIX: critics and target networks. An agent whose layout depends
    #: on its config sets it per instance, in ``__init__``.
    training_only: frozenset[str] = frozenset()

    observation_space: gym.Space
    action_space: gym.spaces.Box
    #: An instance of ``config_class`` (None for agents without one).
    config: Any = None
    #: Seeds the agent's initialisation and its own generators.
    seed: int = 0
    #: Env steps this agent has learned from (the training loop counts them; saved in
    #: checkpoints). Offline agents count dataset steps.
    steps: int = 0

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.spaces.Box,
        config: Any = None,
        *,
        device: str | torch.device = "auto",
        seed: int = 0,
    ):
        if config is None and self.config_class is not None:
            config = self.config_class()
        elif config is not None and (
            self.config_class is None or not isinstance(config, self.config_class)
        ):
            expected = "no config" if self.config_class is None else self.config_class.__name__
            raise ConfigError(
                f"agent {self.name!r} takes {expected}, got a {type(config).__name__}"
            )
        self.observation_space, self.action_space = observation_space, action_space
        self.config = config
        self.device = resolve_device(device)
        self.seed = seed
        self.steps = 0

    @abc.abstractmethod
    def policy(self) -> Policy:
        """A numpy-facing policy for matches and evaluation (shares this agent's weights)."""

    def collector_policy(self, explore: bool = True) -> Any:
        """A tensordict module for torchrl collectors: reads ``"observation"``, writes
        ``"action"`` (and whatever `update` needs, e.g. ``"sample_log_prob"``); ``explore=False``
        acts greedily whatever the collector's exploration type."""
        raise NotImplementedError(f"agent {self.name!r} does not collect experience")

    def update(self, batch: Any) -> dict[str, float]:
        """Learn from `batch`; return named metrics (``loss/critic``, ...)."""
        return {}

    def set_teacher(self, teacher: Teacher) -> None:
        """Learn from `teacher`'s actions beside the agent's own objective (kickstarting)."""
        raise ConfigError(f"teacher: agent {self.name!r} does not learn from a teacher")

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: weights, optimiser states, counters (tensors/primitives)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:  # noqa: B027 (optional hook)
        """Inverse of `state_dict`."""


class OfflineAgent(Agent):
    """An agent that learns from a trajectory dataset (kind ``"offline"``)."""

    kind: ClassVar[Kind] = "offline"
    #: Gradient steps taken (``steps`` counts the env steps of the data learned from).
    updates: int = 0

    @property
    @abc.abstractmethod
    def context_len(self) -> int:
        """Steps per window in the batches `update` takes (``dataset.sample(B, context_len)``)."""

    @abc.abstractmethod
    def prepare(self, dataset: TrajectoryDataset) -> None:
        """Fit what depends on the data (normalisers, return scales) before the first `update`."""


class FineTunable(OfflineAgent):
    """An offline agent that can also fine-tune on the games it plays."""

    @abc.abstractmethod
    def finetune_round(
        self,
        episodes: Any,
        writer: TrajectoryWriter,
        offline_dataset: TrajectoryDataset | None,
        updates: int,
        batch_size: int | None = None,
    ) -> dict[str, float]:
        """One round: append `episodes` (played by ``policy()`` with ``explore=True``; objects
        with ``observations``, ``actions``, ``rewards``, ``terminated``, ``truncated`` and
        ``meta``, as `matches.archive.Episode`) to `writer`'s dataset, then take `updates`
        gradient steps on batches from `offline_dataset` (may be None) and the played episodes.
        Returns metrics, ``online/...`` among them."""

    @abc.abstractmethod
    def observe_returns(self, returns: np.ndarray) -> None:
        """Episode returns reached by the agent's games (a return-conditioned agent raises its
        target return to the best)."""
