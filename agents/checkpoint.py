"""Safe agent checkpoints: one file, written atomically, loaded without running pickled code.

A checkpoint is ``torch.save`` of a plain dict (tensors and primitives only)::

    {
        "format": "arena-checkpoint", "version": 1,
        "algorithm": agent.name,                    # registry name
        "config": dataclasses.asdict(agent.config), # or None (baselines)
        "observation_space": {...}, "action_space": {...},  # plain dicts, see `space_to_dict`
        "versions": {"torch": ..., "torchrl": ..., "tensordict": ..., "agents": ...},
        "steps": agent.steps,
        "state_dict": agent.state_dict(),
        "extra": {...},                             # caller metadata (trainer, run id, ...)
        "play_only": False,                         # True: a play-only export (below)
        "left_out": [],                             # the state_dict entries it left out
    }

`load` reads it with ``torch.load(..., weights_only=True)``: torch's restricted unpickler refuses
any global that is not a tensor/primitive, so a crafted file cannot run code. Every failure to read
a file becomes a `CheckpointError` naming it, never a bare torch traceback.

Loading is strict: the agent is built from the stored algorithm and config, then takes the stored
weights only if they fit it exactly (the same entries, every tensor present and of its shape), so
a file that unpickles but is broken (a changed shape, a missing tensor, an unknown config key,
metadata naming another algorithm) is a `CheckpointError` too, never an agent that half works.

The agent is rebuilt as ``agents.make(algorithm, obs_space, act_space, config=...)`` with its
config decoded by `agents.codec.from_dict` into the agent class's ``config_class`` (lists become
tuples, unknown keys and values of the wrong type a `CheckpointError` naming the file). A field
missing from a stored config takes the class's default, or, where the config class maps it in
``legacy_values``, the value that reproduces what checkpoints written before the field existed
hold (a new network layout stays loadable that way).

Play-only exports
    ``save(agent, path, play_only=True)`` (or `export_play_only` on a file) writes the same
    format without the state that only resuming training needs: ``"play_only": True`` and
    ``"left_out"`` names the ``state_dict`` entries it dropped. They are
    `training_only_keys`: every entry in the form of a ``torch.optim.Optimizer`` state dict
    (``{"state", "param_groups"}``: Adam's moments, found without the agent declaring them),
    and the entries the agent class names in ``Agent.training_only`` (schedulers, sampling
    generators, the replay schedule's counters). A name ``ENTRY/PREFIX`` there leaves out the
    tensors of entry ENTRY (a module's state dict) whose names start with PREFIX: weights the
    policy never reads, such as DDPG's critic and target networks inside its loss module. No
    other weights: an entry's modules may share parameters with the policy (PPO's shared
    encoder, SAC's loss module, whose critic shares the actor's encoder).

    `load` is as strict about a play-only file: every entry but the ones it names in
    ``left_out`` must be there and fit, and it may only leave out training-only entries of its
    agent. The entries left out are taken from the freshly built agent (a new optimiser, a
    fresh generator), so the loaded agent acts exactly as the full checkpoint's. Training
    cannot resume from it: ``load(path, resume=True)``, as the trainer resumes, refuses it
    with a `CheckpointError` saying so (resume from the full checkpoint it was exported from).
    A file without ``"play_only"`` (written before it existed) is a full checkpoint.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import tempfile
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
from torch.nn.parameter import is_lazy

from agents import codec
from agents.base import Agent
from agents.errors import ArenaError, CheckpointError, ConfigError
from agents.registry import factory, make
from agents.spaces import space_from_dict, space_to_dict

log = logging.getLogger(__name__)

FORMAT = "arena-checkpoint"
VERSION = 1
_PRIMITIVES = (str, int, float, bool, bytes, type(None), torch.Tensor, torch.Size, torch.dtype)


def _versions() -> dict[str, str]:
    out = {}
    for key, dist in (
        ("torch", "torch"),
        ("torchrl", "torchrl"),
        ("tensordict", "tensordict"),
        ("agents", "swordfight-arena"),
    ):
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[key] = "unknown"
    return out


def _check_plain(obj: Any, where: str) -> None:
    """Raise TypeError unless `obj` is made of containers, tensors and primitives only."""
    if isinstance(obj, _PRIMITIVES):
        return
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            _check_plain(k, where)
            _check_plain(v, f"{where}[{k!r}]")
    elif isinstance(obj, list | tuple):
        for i, v in enumerate(obj):
            _check_plain(v, f"{where}[{i}]")
    else:
        raise TypeError(
            f"{where} holds a {type(obj).__name__}; checkpoints hold tensors and primitives only"
        )


def training_only_keys(agent: Agent, state: Mapping[str, Any]) -> set[str]:
    """The entries of `state` (`agent`'s ``state_dict()``) that only resuming training needs:
    the optimiser states (by their form) and those the agent's class declares in
    ``training_only``, ``ENTRY/PREFIX`` ones where entry ENTRY holds tensors named so; see the
    module docstring."""
    declared = agent.training_only
    keys = {k for k, v in state.items() if k in declared or _is_optimizer_state(v)}
    for name in declared:
        entry, sep, prefix = name.partition(PART)
        if sep and any(k.startswith(prefix) for k in state.get(entry, {})):
            keys.add(name)
    return keys


#: Separates an entry from the prefix of its tensors' names in a `training_only` name.
PART = "/"


def _split(left_out: Sequence[str]) -> tuple[set[str], dict[str, list[str]]]:
    """`left_out` as whole entries and, per entry, the prefixes of the tensors left out."""
    whole, parts = set(), {}
    for name in left_out:
        entry, sep, prefix = name.partition(PART)
        if sep:
            parts.setdefault(entry, []).append(prefix)
        else:
            whole.add(name)
    return whole, parts


def _is_left_out(key: str, prefixes: Sequence[str]) -> bool:
    return any(key.startswith(p) for p in prefixes)


def _is_optimizer_state(value: Any) -> bool:
    """Whether `value` has the form of ``torch.optim.Optimizer.state_dict()``."""
    return isinstance(value, Mapping) and set(value) == {"state", "param_groups"}


def _play_only_state(agent: Agent, state: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """`state` without its training-only entries and tensors, and their names."""
    left_out = training_only_keys(agent, state)
    whole, parts = _split(sorted(left_out))
    kept = {k: v for k, v in state.items() if k not in whole}
    for entry, prefixes in parts.items():
        kept[entry] = {k: v for k, v in kept[entry].items() if not _is_left_out(k, prefixes)}
    return kept, sorted(left_out)


def save(agent: Agent, path: str | os.PathLike, *, play_only: bool = False, **extra: Any) -> Path:
    """Write `agent` to `path` atomically (temp file in the same folder, then ``os.replace``);
    ``play_only``: a play-only export (see the module docstring), which training cannot resume
    from."""
    state, left_out = agent.state_dict(), []
    if play_only:
        state, left_out = _play_only_state(agent, state)
    config = agent.config
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "algorithm": agent.name,
        "config": None if config is None else dataclasses.asdict(config),
        "observation_space": space_to_dict(agent.observation_space),
        "action_space": space_to_dict(agent.action_space),
        "versions": _versions(),
        "steps": int(agent.steps),
        "state_dict": state,
        "extra": dict(extra),
        "play_only": bool(play_only),
        "left_out": left_out,
    }
    return _write(payload, Path(path))


def export_play_only(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Write a play-only copy of the checkpoint `src` to `dst` (it may be `src` itself): the same
    metadata (config, versions, steps, extra), the state without its training-only entries.
    `src` must load (a broken file is a `CheckpointError`, never exported); a play-only `src`
    stays play-only."""
    payload = read(src)
    agent = load(src, device="cpu")
    state, left_out = _play_only_state(agent, payload["state_dict"])
    payload = {
        **payload,
        "state_dict": state,
        "play_only": True,
        "left_out": sorted({*left_out, *payload.get("left_out", [])}),
    }
    return _write(payload, Path(dst))


def _write(payload: dict[str, Any], path: Path) -> Path:
    _check_plain(payload, "checkpoint")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read(path: str | os.PathLike) -> dict[str, Any]:
    """The checkpoint's raw dict, validated (format tag, version, keys), else `CheckpointError`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, foreign pickle, forbidden global, ...
        raise CheckpointError(
            f"{path} is not a readable arena checkpoint ({_load_failure(exc)})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an arena checkpoint (no {FORMAT!r} format tag)")
    if not isinstance(payload.get("version"), int) or payload["version"] > VERSION:
        raise CheckpointError(
            f"{path} has checkpoint version {payload.get('version')!r}; this reads <= {VERSION}"
        )
    missing = {"algorithm", "config", "observation_space", "action_space", "state_dict"} - set(
        payload
    )
    if missing:
        raise CheckpointError(f"{path} is missing {sorted(missing)}")
    play_only, left_out = payload.get("play_only", False), payload.get("left_out", [])
    if not isinstance(play_only, bool):
        raise CheckpointError(f"{path}: play_only is {play_only!r}, not True or False")
    if not isinstance(left_out, list | tuple) or not all(isinstance(k, str) for k in left_out):
        raise CheckpointError(f"{path}: left_out is {left_out!r}, not a list of entry names")
    if left_out and not play_only:
        raise CheckpointError(f"{path} leaves out {sorted(left_out)} but is not play-only")
    return payload


def _load_failure(exc: Exception) -> str:
    """Why ``torch.load`` failed, on one line. Its weights-only refusal opens with a paragraph on
    PyTorch 2.6 (and a hint to load with ``weights_only=False``, which arena never does); the
    reason (``unsupported GLOBAL posix.system ...``) is in the paragraph after it."""
    text = str(exc).strip()
    paragraphs = [" ".join(p.split()) for p in text.split("\n\n") if p.strip()]
    if paragraphs and paragraphs[0].startswith("Weights only load failed"):
        reasons = [p for p in paragraphs[1:] if not p.startswith("Check the documentation")]
        if reasons:
            return f"refused by the weights-only unpickler: {reasons[0][:300]}"
    return f"{type(exc).__name__}: {' '.join(text.split())[:300]}"


def _one_line(exc: Exception, limit: int = 400) -> str:
    """An exception's message on one line, cut at `limit` characters."""
    lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
    text = "; ".join(lines).replace(":; ", ": ") or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _load_weights(path: Path, agent: Agent, state: Any, left_out: list[str]) -> None:
    """`agent.load_state_dict(state)`, strictly: the same top-level entries as the freshly built
    agent has (so a file whose metadata names another algorithm, e.g. a PPO file claiming
    ``random``, is refused rather than played as that algorithm), and every tensor in place and of
    its shape (torch's strict loading, then `_missing_tensors` for parts whose own loading lets a
    missing tensor pass); any failure a `CheckpointError` naming the file. A play-only file's
    `left_out` entries must be training-only ones of the agent: they are taken from the freshly
    built agent."""
    what = f"{path}: its weights do not fit a {agent.name!r} agent"
    if not isinstance(state, Mapping):
        raise CheckpointError(f"{what} (state_dict is a {type(state).__name__}, not a dict)")
    fresh = agent.state_dict()
    not_training = set(left_out) - training_only_keys(agent, fresh)
    if not_training:
        raise CheckpointError(
            f"{path}: a play-only file leaving out {sorted(not_training)}, which are not "
            f"training-only state of a {agent.name!r} agent"
        )
    whole, partial = _split(left_out)
    expected, given = set(fresh) - whole, set(state)
    if expected != given:
        parts = []
        if expected - given:
            parts.append(f"missing {sorted(expected - given)}")
        if given - expected:
            parts.append(f"unexpected {sorted(map(str, given - expected))}")
        hint = "; was it saved by another algorithm?" if given - expected else ""
        raise CheckpointError(f"{what} ({'; '.join(parts)}){hint}")
    training = training_only_keys(agent, fresh)
    shapes = _tensor_shapes({k: v for k, v in fresh.items() if k not in training})
    state = dict(state)
    for entry, prefixes in partial.items():  # the tensors left out, from the fresh agent
        if not isinstance(state[entry], Mapping):
            raise CheckpointError(f"{what} ({entry} is a {type(state[entry]).__name__})")
        fill = {k: v for k, v in fresh[entry].items() if _is_left_out(k, prefixes)}
        state[entry] = {**fill, **state[entry]}
    try:
        agent.load_state_dict({**{k: fresh[k] for k in whole}, **state})
    except Exception as exc:  # a changed or missing tensor, an optimiser of another shape, ...
        raise CheckpointError(f"{what} ({_one_line(exc)})") from None
    problem = _missing_tensors(shapes, {k: v for k, v in state.items() if k not in training})
    if problem:
        raise CheckpointError(f"{what} ({problem})")


def _optimisers(agent: Agent) -> dict[str, Any]:
    """The agent's optimisers and learning-rate schedulers, by attribute name."""
    kinds = (torch.optim.Optimizer, torch.optim.lr_scheduler.LRScheduler)
    return {k: v for k, v in vars(agent).items() if isinstance(v, kinds)}


def _learning_rates(agent: Agent) -> dict[str, list[float]]:
    """Each optimiser's param groups' base learning rates (``initial_lr`` where a scheduler
    set one, else ``lr``), as a freshly built agent has them."""
    return {
        k: [float(g.get("initial_lr", g["lr"])) for g in v.param_groups]
        for k, v in _optimisers(agent).items()
        if isinstance(v, torch.optim.Optimizer)
    }


def _restore_learning_rates(agent: Agent, rates: dict[str, list[float]]) -> None:
    """Put the base rates `rates` back after an optimiser state's load restored the saved ones:
    a scheduled group's current rate is rescaled by the new base over the saved one, and each
    scheduler's ``base_lrs`` follow."""
    objects = _optimisers(agent)
    for key, bases in rates.items():
        for group, base in zip(objects[key].param_groups, bases, strict=True):
            if "initial_lr" in group:
                group["lr"] = group["lr"] * base / group["initial_lr"]
                group["initial_lr"] = base
            else:
                group["lr"] = base
    for obj in objects.values():
        if isinstance(obj, torch.optim.lr_scheduler.LRScheduler):
            obj.base_lrs = [g["initial_lr"] for g in obj.optimizer.param_groups]


def _tensor_shapes(state: Mapping[str, Any], prefix: str = "") -> dict[str, torch.Size]:
    """Every tensor in `state`'s nested mappings by its dotted path, with its shape (lazy
    parameters, whose shape is not known yet, left out)."""
    out: dict[str, torch.Size] = {}
    for key, value in state.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_tensor_shapes(value, f"{name}."))
        elif isinstance(value, torch.Tensor) and not is_lazy(value):
            out[name] = value.shape
    return out


def _missing_tensors(expected: Mapping[str, torch.Size], state: Mapping[str, Any]) -> str:
    """What of the fresh agent's tensors (`expected`, from `_tensor_shapes`, training-only
    entries left out) `state` lacks or holds in another shape, on one line; "" if nothing.
    Torch's strict loading finds these in a module; this also finds them in a part that loads
    leniently (torchrl's DDPG loss module takes a state dict missing a tensor)."""
    given = _tensor_shapes(state)
    missing = sorted(set(expected) - set(given))
    changed = sorted(k for k in set(expected) & set(given) if expected[k] != given[k])
    parts = []
    if missing:
        parts.append(f"missing tensors {missing[:5]}{' ...' if len(missing) > 5 else ''}")
    for k in changed[:3]:
        parts.append(f"{k} has shape {tuple(given[k])}, not {tuple(expected[k])}")
    return "; ".join(parts)


def metadata_of(path: str | os.PathLike) -> dict[str, Any]:
    """Everything but the weights: algorithm, config, spaces, versions, steps, extra."""
    payload = read(path)
    out = {k: v for k, v in payload.items() if k != "state_dict"}
    out["observation_space"] = space_from_dict(payload["observation_space"])
    out["action_space"] = space_from_dict(payload["action_space"])
    return out


def load(
    path: str | os.PathLike,
    *,
    observation_space: gym.Space | None = None,
    action_space: gym.Space | None = None,
    device: str = "auto",
    resume: bool = False,
    config: Mapping[str, Any] | None = None,
) -> Agent:
    """Rebuild the agent saved at `path`.

    If `observation_space` / `action_space` are given they must equal the stored ones; a mismatch
    raises `CheckpointError` naming both. ``resume``: the caller goes on training the agent, so a
    play-only export (no optimiser states) is a `CheckpointError` saying so. ``config``: agent
    options over the stored ones (a resumed run's ``agent`` table, where a later leg may change
    them); where they change any, the optimisers' learning rates follow the new config rather
    than the saved optimiser states (a scheduled rate keeps its schedule, rescaled to the new
    base rate). An option that changes the network's shape cannot take the stored weights: a
    `CheckpointError` naming the file.
    """
    payload = read(path)
    if resume and payload.get("play_only", False):
        dropped = ", ".join(payload.get("left_out", [])) or "nothing"
        raise CheckpointError(
            f"{path} is a play-only export (it left out {dropped}): it plays, but training "
            "cannot resume from it; resume from the full checkpoint it was exported from"
        )
    try:
        obs_space = space_from_dict(payload["observation_space"])
        act_space = space_from_dict(payload["action_space"])
    except Exception as exc:
        raise CheckpointError(f"{path} has malformed spaces ({exc})") from None
    for what, given, stored in (
        ("observation", observation_space, obs_space),
        ("action", action_space, act_space),
    ):
        if given is not None and given != stored:
            raise CheckpointError(
                f"{path}: {what} space mismatch: the checkpoint was saved for {stored}, "
                f"but {given} was requested"
            )
    name = payload["algorithm"]
    try:
        cls = factory(name)
    except KeyError as exc:
        raise CheckpointError(
            f"{path} holds agent {name!r}, which is not registered: {exc}"
        ) from None
    kwargs: dict[str, Any] = {"device": device}
    changed = False  # the options given change the stored config
    if payload["config"] is not None:
        if cls.config_class is None:
            raise CheckpointError(f"{path}: agent {name!r} has a config but no config_class")
        if not isinstance(payload["config"], Mapping):
            raise CheckpointError(f"{path}: its config is a {type(payload['config']).__name__}")
        stored = {**getattr(cls.config_class, "legacy_values", {}), **payload["config"]}
        try:
            kwargs["config"] = codec.from_dict(cls.config_class, stored)
        except ConfigError as exc:
            raise CheckpointError(f"{path}: its {name} config does not fit: {exc}") from None
        if config:
            try:
                given = codec.from_dict(cls.config_class, {**stored, **config}, where="agent.")
            except ConfigError as exc:
                raise CheckpointError(f"{path}: {exc}") from None
            changed, kwargs["config"] = given != kwargs["config"], given
    elif config:
        raise CheckpointError(f"{path}: agent {name!r} takes no options, got {dict(config)}")
    stored_versions, here = payload.get("versions", {}), _versions()
    if stored_versions.get("torchrl") != here["torchrl"]:
        log.warning("%s was saved with torchrl %s, running %s", path, stored_versions, here)
    try:
        agent = make(name, obs_space, act_space, **kwargs)
    except (ArenaError, RuntimeError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: cannot build its {name} agent ({_one_line(exc)})") from None
    rates = _learning_rates(agent) if changed else None  # the new config's, before the load
    _load_weights(path, agent, payload["state_dict"], list(payload.get("left_out", [])))
    if rates is not None:
        _restore_learning_rates(agent, rates)
    try:
        agent.steps = int(payload.get("steps", 0))
    except (TypeError, ValueError):
        raise CheckpointError(f"{path}: steps is {payload.get('steps')!r}, not a count") from None
    return agent
