"""The contracts every agent meets: `Policy` (acts), `Agent` (learns), and the registry.

A `Policy` acts on a *batch* of observations given as numpy arrays, the way a match runner or a
tournament holds them. Observations are either a plain vector batch ``(B, D)`` or a dict of named
entries, each batched (``{"vision": (B, H, W, 3) uint8, "proprio": (B, D) float32}``). Actions are
``(B, A)`` float32 in ``[-1, 1]``.

Per-episode memory (a Decision Transformer's context, anything recurrent) lives in the ``state``
value the policy returns and is handed back on the next call, never in the policy object, so one
policy can play many matches at once.

An `Agent` owns networks and optimisers. It is built from gymnasium spaces, gives a `Policy`, and
learns from batches in torchrl's layout (see `Agent.update`). This package never imports `arena`.
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any, ClassVar, Literal

import gymnasium as gym
import numpy as np

log = logging.getLogger(__name__)

Observation = np.ndarray | dict[str, np.ndarray]
ENTRY_POINT_GROUP = "arena.agents"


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
    """A learning algorithm: networks, optimisers, `policy()` and `update(batch)`.

    ``kind`` tells the training loop how to feed it:

    - ``"on-policy"``: `update` receives a fresh rollout TensorDict shaped ``[N_envs, T]`` in
      torchrl's layout (``"observation"``, ``"action"``, ``("next", "reward"|"done"|"terminated"|
      "truncated"|"observation")`` plus whatever `collector_policy` wrote, e.g. log-probs) and
      runs its epochs on it.
    - ``"off-policy"``: `update` receives freshly collected transitions in the same layout, adds
      them to its replay buffer and takes its gradient steps.
    - ``"offline"``: `update` receives a batch sampled from a trajectory dataset.
    """

    name: ClassVar[str]
    description: ClassVar[str]
    kind: ClassVar[Literal["on-policy", "off-policy", "offline", "none"]]

    observation_space: gym.Space
    action_space: gym.spaces.Box
    #: A frozen dataclass; ``make(name, obs_space, act_space, config=...)`` rebuilds the agent.
    config: Any = None
    #: The dataclass type of ``config`` (None for agents without one); checkpoints rebuild it.
    config_class: ClassVar[type | None] = None
    #: Env steps this agent has learned from (saved in checkpoints).
    steps: int = 0

    @abc.abstractmethod
    def policy(self) -> Policy:
        """A numpy-facing policy for matches and evaluation (shares this agent's weights)."""

    def collector_policy(self, explore: bool = True) -> Any:
        """A tensordict module for torchrl collectors: reads ``"observation"``, writes
        ``"action"`` (and whatever `update` needs, e.g. ``"sample_log_prob"``)."""
        raise NotImplementedError(f"agent {self.name!r} does not collect experience")

    def update(self, batch: Any) -> dict[str, float]:
        """Learn from `batch`; return named metrics (``loss/critic``, ...)."""
        return {}

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: weights, optimiser states, counters (tensors/primitives)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:  # noqa: B027 (optional hook)
        """Inverse of `state_dict`."""


AgentFactory = Callable[..., Agent]
_REGISTRY: dict[str, tuple[AgentFactory, str]] = {}


def register(name: str, description: str) -> Callable[[AgentFactory], AgentFactory]:
    """Class decorator: make an agent constructible as ``agents.make(name, ...)``."""

    def deco(factory: AgentFactory) -> AgentFactory:
        if name in _REGISTRY and _REGISTRY[name][0] is not factory:
            raise ValueError(f"agent name {name!r} is already registered")
        _REGISTRY[name] = (factory, description)
        return factory

    return deco


def _load_builtin_and_plugins() -> None:
    # Importing the built-in modules runs their @register decorators.
    from agents import _builtin  # noqa: F401

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in _REGISTRY:
            continue
        try:
            obj = ep.load()
        except Exception as exc:  # a broken plugin must not break the built-in agents
            log.warning("agent plugin %r (%s) failed to load: %s", ep.name, ep.value, exc)
            continue
        description = getattr(obj, "description", "") or (obj.__doc__ or "").strip().split("\n")[0]
        _REGISTRY[ep.name] = (obj, description)


def available() -> list[str]:
    """Names of every registered agent: built-ins and ``arena.agents`` entry-point plugins."""
    _load_builtin_and_plugins()
    return sorted(_REGISTRY)


def describe() -> dict[str, str]:
    """``{name: one-line description}`` for every registered agent."""
    _load_builtin_and_plugins()
    return {name: _REGISTRY[name][1] for name in sorted(_REGISTRY)}


def factory(name: str) -> AgentFactory:
    """The class (or factory) registered as `name`."""
    _load_builtin_and_plugins()
    if name not in _REGISTRY:
        raise KeyError(f"unknown agent {name!r}; available: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name][0]


def make(name: str, observation_space: gym.Space, action_space: gym.spaces.Box, **kwargs) -> Agent:
    """Build the agent registered as `name` for the given (unbatched) spaces."""
    _load_builtin_and_plugins()
    if name not in _REGISTRY:
        raise KeyError(f"unknown agent {name!r}; available: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name][0](observation_space, action_space, **kwargs)
