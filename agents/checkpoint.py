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
    }

`load` reads it with ``torch.load(..., weights_only=True)``: torch's restricted unpickler refuses
any global that is not a tensor/primitive, so a crafted file cannot run code. Every failure to read
a file becomes a `CheckpointError` naming it, never a bare torch traceback.

The agent is rebuilt as ``agents.make(algorithm, obs_space, act_space, config=...)`` with its
config decoded by `agents.codec.from_dict` into the agent class's ``config_class`` (lists become
tuples, unknown keys and values of the wrong type a `CheckpointError` naming the file). A field
missing from a stored config takes the class's default, or, where the config class maps it in
``legacy_values``, the value that reproduces what checkpoints written before the field existed
hold (a new network layout stays loadable that way).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import tempfile
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch

from agents import codec
from agents.base import Agent
from agents.errors import CheckpointError, ConfigError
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


def save(agent: Agent, path: str | os.PathLike, **extra: Any) -> Path:
    """Write `agent` to `path` atomically (temp file in the same folder, then ``os.replace``)."""
    path = Path(path)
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
        "state_dict": agent.state_dict(),
        "extra": dict(extra),
    }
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
        reason = str(exc).strip().split("\n")[0][:200]
        raise CheckpointError(
            f"{path} is not a readable arena checkpoint ({type(exc).__name__}: {reason})"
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
    return payload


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
) -> Agent:
    """Rebuild the agent saved at `path`.

    If `observation_space` / `action_space` are given they must equal the stored ones; a mismatch
    raises `CheckpointError` naming both.
    """
    payload = read(path)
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
    if payload["config"] is not None:
        if cls.config_class is None:
            raise CheckpointError(f"{path}: agent {name!r} has a config but no config_class")
        stored = {**getattr(cls.config_class, "legacy_values", {}), **payload["config"]}
        try:
            kwargs["config"] = codec.from_dict(cls.config_class, stored)
        except ConfigError as exc:
            raise CheckpointError(f"{path}: its {name} config does not fit: {exc}") from None
    stored_versions, here = payload.get("versions", {}), _versions()
    if stored_versions.get("torchrl") != here["torchrl"]:
        log.warning("%s was saved with torchrl %s, running %s", path, stored_versions, here)
    agent = make(name, obs_space, act_space, **kwargs)
    agent.load_state_dict(payload["state_dict"])
    agent.steps = int(payload.get("steps", 0))
    return agent
