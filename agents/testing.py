"""`check_agent`: the contract of `agents.base`, checked on one agent (built-in or yours).

As PettingZoo ships ``parallel_api_test``, this ships the checks every built-in agent passes in
``tests/test_agent_contract.py``; run them on your own agent before you register it::

    from agents.testing import check_agent
    check_agent(MyAgent)         # a class, a factory, or a registered name ("my-agent")

Each failure raises `AgentCheckError` (an `AssertionError`) naming the agent and the check:

- ``fields``: ``name``, one-line ``description``, ``kind`` in `agents.base.KINDS`,
  ``config_class`` a frozen dataclass of primitives and tuples (or None) whose defaults rebuild
  from ``dataclasses.asdict``, ``selfplay_defaults`` naming config fields, ``search_space``
  ranges over config fields of the right types (`agents.search.check_space`), and ``kind ==
  "offline"`` exactly for an `OfflineAgent`;
- ``construct``: the constructor ``(observation_space, action_space, config=None, *, device,
  seed)`` on a dict observation space like the swordfight env's (uint8 ``(10, 10, 3)`` vision
  and a float32 vector) and on a plain vector `Box`, storing spaces, seed, default config,
  ``steps == 0`` (offline agents are then `prepare`\\ d on a tiny random dataset);
- ``act``: ``policy().act`` on batches of 1 and 3, greedy and exploring, first and second step:
  float32 ``(B, A)``, finite, within ``[-1, 1]``;
- ``seed``: two agents built with the same seed act the same, greedily (and a learning agent's
  policy acts the same greedily when asked twice);
- ``state_dict``: tensors and primitives only;
- ``checkpoint``: `agents.checkpoint.save` then `load` (``weights_only``) gives the same type,
  config, ``steps`` and greedy actions, before and after an update; so does a play-only
  checkpoint (``save(..., play_only=True)``), which also explores as the full one does (same
  torch seed), is no larger, and which ``load(..., resume=True)`` refuses; ``training_only``
  names ``state_dict`` entries;
- ``update``: on- and off-policy agents train 256 frames with `agents.training.train` on
  `agents.toy.ReachEnv` (image variant for a dict space; small warm-up, batch and buffer where
  the config has those fields); offline agents `prepare` and take 3 `update` steps on a tiny
  dataset (and one `finetune_round` if `FineTunable`). Metrics must be finite floats. Agents
  of kind ``"none"`` skip it.

The agent is built on CPU; each built-in passes in a few seconds with one torch thread.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents import registry
from agents.base import KINDS, Agent, FineTunable, OfflineAgent, Policy

#: Like the swordfight env's observation (and `agents.toy.ReachEnv(image=True)`'s).
DICT_SPACE = gym.spaces.Dict(
    vision=gym.spaces.Box(0, 255, (10, 10, 3), np.uint8),
    proprio=gym.spaces.Box(-1.0, 1.0, (2,), np.float32),
)
#: A plain vector observation (`agents.toy.ReachEnv()`'s).
VECTOR_SPACE = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
ACTION_SPACE = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

#: Config fields shrunk (never grown) for the short update check.
SMALL = {
    "warmup_steps": 64,
    "batch_size": 32,
    "buffer_size": 2048,
    "utd_ratio": 0.1,
    "minibatch_size": 64,
}
TRAIN_FRAMES, FRAMES_PER_BATCH = 256, 64
_TRAIN_KEYS = {"frames", "steps", "time/fps", "train/episode_return", "train/episode_length"}


class AgentCheckError(AssertionError):
    """An agent fails a check of `check_agent`; the message names the agent and the check."""


AgentFactory = Callable[..., Agent]


def check_agent(
    factory_or_name: str | AgentFactory,
    *,
    observation_space: gym.Space | None = None,
    action_space: gym.spaces.Box | None = None,
    seed: int = 0,
) -> list[str]:
    """Check an agent against the contract of `agents.base` (see the module docstring).

    `factory_or_name` is a registered name, an `Agent` class or any callable with the
    constructor's signature. `observation_space` / `action_space` replace the default spaces
    (both a dict and a vector observation space, 2-D actions). A class that is not registered
    yet is registered for the duration of the check (checkpoints find agents by name).
    Returns the names of the checks that ran.
    """
    spaces = [observation_space] if observation_space is not None else [DICT_SPACE, VECTOR_SPACE]
    act_space = action_space if action_space is not None else ACTION_SPACE
    label = factory_or_name if isinstance(factory_or_name, str) else _name_of(factory_or_name)
    build = factory_or_name
    if isinstance(factory_or_name, str):
        with _check(label, "registry"):
            build = registry.factory(factory_or_name)
    done: list[str] = []
    with tempfile.TemporaryDirectory(prefix="check-agent-") as tmp:
        tmp_path = Path(tmp)
        with _check(label, "construct"):
            first = build(spaces[0], act_space, device="cpu", seed=seed)
            if not isinstance(first, Agent):
                raise AssertionError(f"built a {type(first).__name__}, not an agents.base.Agent")
        cls = type(first)
        with _check(label, "fields"):
            _check_fields(cls)
        done.append("fields")
        with _registered(cls, label):
            for i, space in enumerate(spaces):
                what = "dict" if isinstance(space, gym.spaces.Dict) else "vector"
                data = tmp_path / f"data-{i}"
                with _check(label, f"construct ({what} observations)"):
                    agent = first if i == 0 else build(space, act_space, device="cpu", seed=seed)
                    _check_constructed(agent, cls, space, act_space, seed)
                    if isinstance(agent, OfflineAgent):
                        _write_dataset(data, space, act_space, seed)
                        agent.prepare(_dataset(data))
                with _check(label, f"act ({what} observations)"):
                    _check_act(agent.policy(), space, act_space, seed)
                with _check(label, f"seed ({what} observations)"):
                    twin = build(space, act_space, device="cpu", seed=seed)
                    if isinstance(twin, OfflineAgent):
                        twin.prepare(_dataset(data))
                    _same_greedy_actions(agent, twin, space, seed, "two agents built with seed")
                    if cls.kind != "none":  # baselines may act at random; learners act greedily
                        _repeatable(agent.policy(), space, seed)
                with _check(label, f"state_dict ({what} observations)"):
                    _check_plain_state(agent)
                with _check(label, f"checkpoint ({what} observations)"):
                    _check_round_trip(agent, tmp_path / f"agent-{i}.pt", seed)
            done += ["construct", "act", "seed", "state_dict", "checkpoint"]
            if cls.kind != "none":
                space = spaces[0]
                with _check(label, "update"):
                    if isinstance(first, OfflineAgent):
                        agent = _check_offline_update(first, tmp_path, space, act_space, seed)
                    else:
                        agent = _check_online_update(build, cls, space, seed)
                with _check(label, "checkpoint (after update)"):
                    _check_round_trip(agent, tmp_path / "trained.pt", seed)
                done.append("update")
    return done


# -- plumbing ---------------------------------------------------------------------------------


def _name_of(factory: Any) -> str:
    return str(getattr(factory, "name", None) or getattr(factory, "__name__", factory))


@contextmanager
def _check(agent: str, check: str) -> Iterator[None]:
    try:
        yield
    except AgentCheckError:
        raise
    except Exception as exc:  # AssertionError and anything the agent raised
        detail = str(exc) or type(exc).__name__
        raise AgentCheckError(f"agent {agent!r} fails check {check!r}: {detail}") from exc


@contextmanager
def _registered(cls: type[Agent], label: str) -> Iterator[None]:
    """Checkpoints rebuild agents through the registry: register `cls` while checking it."""
    try:
        found = registry.factory(cls.name)
    except KeyError:
        found = None
    if found is not None and found is not cls:
        raise AgentCheckError(
            f"agent {label!r} fails check 'fields': the name {cls.name!r} is registered to "
            f"another class, {found!r}"
        )
    if found is None:
        registry.register(cls)
    try:
        yield
    finally:
        if found is None:
            registry.unregister(cls.name)


# -- the checks -------------------------------------------------------------------------------


def _check_fields(cls: type[Agent]) -> None:
    from agents.checkpoint import _check_plain

    name, description = getattr(cls, "name", None), getattr(cls, "description", None)
    assert isinstance(name, str) and name, f"`name` must be a non-empty str, got {name!r}"
    assert isinstance(description, str) and description.strip(), "`description` is empty"
    assert "\n" not in description.strip(), "`description` must be one line"
    assert getattr(cls, "kind", None) in KINDS, f"`kind` {cls.kind!r} is not one of {KINDS}"
    offline = issubclass(cls, OfflineAgent)
    assert offline == (cls.kind == "offline"), (
        f"kind {cls.kind!r} but {'an' if offline else 'not an'} OfflineAgent"
    )
    if cls.kind in ("on-policy", "off-policy"):
        assert cls.collector_policy is not Agent.collector_policy, "no `collector_policy`"
    config_class = cls.config_class
    fields: set[str] = set()
    if config_class is not None:
        assert dataclasses.is_dataclass(config_class) and isinstance(config_class, type), (
            f"`config_class` {config_class!r} is not a dataclass"
        )
        assert config_class.__dataclass_params__.frozen, "`config_class` is not frozen"
        default = config_class()
        _check_plain(dataclasses.asdict(default), "config")
        assert config_class(**dataclasses.asdict(default)) == default, (
            "config_class(**asdict(config)) != config: checkpoints could not rebuild it"
        )
        fields = {f.name for f in dataclasses.fields(config_class)}
    defaults = cls.selfplay_defaults
    assert isinstance(defaults, Mapping), "`selfplay_defaults` must be a mapping"
    unknown = sorted(set(defaults) - fields)
    assert not unknown, f"`selfplay_defaults` names {unknown}, which are not config fields"
    if defaults:
        dataclasses.replace(config_class(), **defaults)
    from agents.search import check_space  # `arena tune`'s ranges: config fields, right types

    assert isinstance(cls.search_space, Mapping), "`search_space` must be a mapping"
    check_space(cls.search_space, config_class)


def _check_constructed(agent, cls, space, act_space, seed) -> None:
    assert type(agent) is cls, f"built a {type(agent).__name__}, then a {cls.__name__}"
    assert agent.observation_space == space, "`observation_space` is not the one given"
    assert agent.action_space == act_space, "`action_space` is not the one given"
    expected = None if cls.config_class is None else cls.config_class()
    assert agent.config == expected, f"`config` is {agent.config!r}, expected {expected!r}"
    assert agent.seed == seed, f"`seed` is {agent.seed!r}, expected {seed}"
    assert agent.steps == 0, f"a new agent has `steps` {agent.steps}"


def sample_observation(space: gym.Space, batch: int, rng: np.random.Generator) -> Any:
    """A batch of `batch` observations of `space` (an array, or a dict of arrays)."""
    if isinstance(space, gym.spaces.Dict):
        return {key: sample_observation(s, batch, rng) for key, s in space.spaces.items()}
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(f"agents act on Box and Dict-of-Box spaces, got {space}")
    shape = (batch, *space.shape)
    low = np.broadcast_to(space.low, space.shape).astype(np.float64)
    high = np.broadcast_to(space.high, space.shape).astype(np.float64)
    bounded = np.isfinite(low) & np.isfinite(high)
    lo, hi = np.where(bounded, low, 0.0), np.where(bounded, high, 1.0)
    x = np.where(bounded, lo + rng.uniform(size=shape) * (hi - lo), rng.normal(size=shape))
    if np.issubdtype(space.dtype, np.integer):
        x = np.floor(x + 0.5)
    return x.astype(space.dtype)


def _check_actions(actions: Any, batch: int, act_space: gym.spaces.Box, what: str) -> None:
    assert isinstance(actions, np.ndarray), f"{what}: actions are a {type(actions).__name__}"
    assert actions.dtype == np.float32, f"{what}: actions are {actions.dtype}, not float32"
    expected = (batch, *act_space.shape)
    assert actions.shape == expected, f"{what}: actions have shape {actions.shape} != {expected}"
    assert np.isfinite(actions).all(), f"{what}: actions are not finite"
    assert np.abs(actions).max() <= 1.0, f"{what}: actions leave [-1, 1]"


def _check_act(policy: Policy, space, act_space, seed: int) -> None:
    assert isinstance(policy, Policy), f"policy() gave a {type(policy).__name__}, not a Policy"
    assert policy.observation_space == space and policy.action_space == act_space, (
        "the policy's spaces are not the agent's"
    )
    rng = np.random.default_rng(seed)
    for batch in (1, 3):
        obs = sample_observation(space, batch, rng)
        for explore in (False, True):
            what = f"batch {batch}, explore={explore}"
            state = policy.initial_state(batch)
            actions, state = policy.act(obs, state, explore=explore)
            _check_actions(actions, batch, act_space, what)
            reward = np.zeros(batch, np.float32)
            actions, _ = policy.act(obs, state, reward=reward, explore=explore)
            _check_actions(actions, batch, act_space, f"{what}, second step")


def _greedy(agent: Agent, obs: Any, batch: int) -> list[np.ndarray]:
    policy = agent.policy()
    actions, state = policy.act(obs, policy.initial_state(batch))
    second, _ = policy.act(obs, state, reward=np.ones(batch, np.float32))
    return [actions, second]


def _same_greedy_actions(a: Agent, b: Agent, space, seed: int, what: str) -> None:
    obs = sample_observation(space, 3, np.random.default_rng(seed + 1))
    for step, (x, y) in enumerate(zip(_greedy(a, obs, 3), _greedy(b, obs, 3), strict=True)):
        assert np.array_equal(x, y), f"{what} act differently at step {step}:\n{x}\n{y}"


def _repeatable(policy: Policy, space, seed: int) -> None:
    obs = sample_observation(space, 3, np.random.default_rng(seed + 2))
    first, _ = policy.act(obs, policy.initial_state(3))
    again, _ = policy.act(obs, policy.initial_state(3))
    assert np.array_equal(first, again), "one policy's greedy actions differ on the same input"


def _check_plain_state(agent: Agent) -> None:
    from agents.checkpoint import _check_plain

    state = agent.state_dict()
    assert isinstance(state, dict), f"state_dict() gave a {type(state).__name__}"
    _check_plain(state, "state_dict()")


def _check_round_trip(agent: Agent, path: Path, seed: int) -> None:
    from agents import checkpoint

    agent.steps, steps = 1234, agent.steps
    try:
        checkpoint.save(agent, path)
    finally:
        agent.steps = steps
    loaded = checkpoint.load(path, device="cpu")
    assert type(loaded) is type(agent), f"loaded a {type(loaded).__name__}"
    assert loaded.config == agent.config, "the loaded config differs"
    assert loaded.steps == 1234, f"`steps` came back as {loaded.steps}"
    assert loaded.observation_space == agent.observation_space, "the observation space changed"
    _same_greedy_actions(agent, loaded, agent.observation_space, seed, "saved and loaded agents")
    _check_play_only_round_trip(agent, loaded, path, seed)


def _check_play_only_round_trip(agent: Agent, loaded: Agent, full: Path, seed: int) -> None:
    """The play-only export of `agent` loads, acts as `loaded` (its full checkpoint) greedily
    and exploring, and refuses to resume."""
    import torch

    from agents import checkpoint
    from agents.errors import CheckpointError

    path = full.with_name(f"{full.stem}-play.pt")
    declared = set(agent.training_only)
    found = checkpoint.training_only_keys(agent, agent.state_dict())
    assert declared <= found, (
        f"`training_only` names {sorted(declared - found)}, which are not state_dict entries "
        "(nor ENTRY/PREFIX with tensors of that entry named so)"
    )
    checkpoint.save(agent, path, play_only=True)
    assert path.stat().st_size <= full.stat().st_size, "the play-only file is larger"
    play = checkpoint.load(path, device="cpu")
    assert type(play) is type(agent) and play.config == agent.config, "play-only: not the same"
    assert play.steps == agent.steps, f"play-only: `steps` came back as {play.steps}"
    space = agent.observation_space
    _same_greedy_actions(agent, play, space, seed, "an agent and its play-only export")
    obs = sample_observation(space, 3, np.random.default_rng(seed + 3))
    a, b = loaded.policy(), play.policy()
    sa, sb = a.initial_state(3), b.initial_state(3)
    for step in range(3):
        reward = None if step == 0 else np.full(3, 0.5, np.float32)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed + step)
            x, sa = a.act(obs, sa, reward=reward, explore=True)
            torch.manual_seed(seed + step)
            y, sb = b.act(obs, sb, reward=reward, explore=True)
        assert np.array_equal(x, y), (
            f"full and play-only checkpoints explore differently at step {step}:\n{x}\n{y}"
        )
    try:
        checkpoint.load(path, device="cpu", resume=True)
    except CheckpointError as exc:
        assert "play-only" in str(exc), f"resuming a play-only file says {exc}"
    else:
        raise AssertionError("load(play-only file, resume=True) did not refuse it")


def _small_config(cls: type[Agent]) -> Any:
    if cls.config_class is None:
        return None
    default = cls.config_class()
    names = {f.name for f in dataclasses.fields(default)}
    small = {k: min(v, getattr(default, k)) for k, v in SMALL.items() if k in names}
    return dataclasses.replace(default, **small)


def _finite_metrics(metrics: Mapping[str, Any], what: str, skip: set[str] = frozenset()) -> None:
    assert isinstance(metrics, Mapping), f"{what} gave a {type(metrics).__name__}, not a dict"
    for key, value in metrics.items():
        if key in skip:
            continue
        assert isinstance(key, str), f"{what}: metric name {key!r} is not a str"
        assert isinstance(value, int | float) and not isinstance(value, bool), (
            f"{what}: metric {key!r} is a {type(value).__name__}, not a float"
        )
        assert math.isfinite(value), f"{what}: metric {key!r} is {value}"


def _check_online_update(build, cls: type[Agent], space, seed: int) -> Agent:
    from agents.toy import ReachEnv
    from agents.training import train

    image = isinstance(space, gym.spaces.Dict)
    env = ReachEnv(num_envs=4, seed=seed, image=image, horizon=10)
    agent = build(
        env.observation_space, env.action_space, _small_config(cls), device="cpu", seed=seed
    )
    history = train(agent, env, TRAIN_FRAMES, FRAMES_PER_BATCH, seed=seed)
    assert len(history) == TRAIN_FRAMES // FRAMES_PER_BATCH, f"{len(history)} batches"
    assert agent.steps == TRAIN_FRAMES, f"`steps` is {agent.steps} after {TRAIN_FRAMES} frames"
    for m in history:
        _finite_metrics(m, "update", skip={"train/episode_return", "train/episode_length"})
    assert set(history[-1]) - _TRAIN_KEYS, "the last update reported no metrics"
    return agent


@dataclass
class _Episode:
    observations: Any
    actions: np.ndarray
    rewards: np.ndarray
    terminated: bool = True
    truncated: bool = False
    meta: dict[str, Any] = field(default_factory=dict)


def _episodes(space, act_space, seed: int, lengths=(3, 7, 12)) -> list[_Episode]:
    rng = np.random.default_rng(seed)
    return [
        _Episode(
            sample_observation(space, n, rng),
            rng.uniform(-1.0, 1.0, (n, *act_space.shape)).astype(np.float32),
            rng.normal(size=n).astype(np.float32),
        )
        for n in lengths
    ]


def _write_dataset(path: Path, space, act_space, seed: int) -> None:
    from agents.datasets import TrajectoryWriter

    with TrajectoryWriter(path, space, act_space, max_steps=4096) as writer:
        writer.add_episodes(_episodes(space, act_space, seed))


def _dataset(path: Path) -> Any:
    from agents.datasets import TrajectoryDataset

    return TrajectoryDataset(path)


def _check_offline_update(agent: OfflineAgent, tmp: Path, space, act_space, seed: int) -> Agent:
    import torch

    from agents.datasets import TrajectoryWriter

    dataset = _dataset(tmp / "data-0")
    k = agent.context_len
    assert isinstance(k, int) and k > 0, f"`context_len` is {k!r}"
    gen = torch.Generator().manual_seed(seed)
    for step in range(3):
        metrics = agent.update(dataset.sample(4, k, gen))
        _finite_metrics(metrics, f"update {step}")
    assert metrics, "update reported no metrics"
    if isinstance(agent, FineTunable):
        agent.observe_returns(np.array([0.5, -0.5]))
        with TrajectoryWriter(tmp / "online", space, act_space, max_steps=4096) as writer:
            played = _episodes(space, act_space, seed + 1, lengths=(5, 9))
            metrics = agent.finetune_round(played, writer, dataset, 2, 4)
        _finite_metrics(metrics, "finetune_round")
    return agent
