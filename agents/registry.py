"""The agent registry: every agent `make` can build, by name.

Three sources, in this order of precedence:

1. the built-ins, listed in `BUILTIN` as ``name -> "module:Class"`` and imported the first time
   one is asked for (importing `agents` imports no algorithm);
2. classes decorated with `register` (``@register`` reads the class's own ``name`` and
   ``description``);
3. plugins: entry points in the ``arena.agents`` group of any installed distribution, e.g. in a
   plugin's ``pyproject.toml``::

       [project.entry-points."arena.agents"]
       reinforce = "arena_reinforce:ReinforceAgent"

   They are read once per process, the first time the registry is asked; a plugin that fails to
   load is logged and skipped, so it cannot break the built-ins. `reload` reads them again
   (tests, notebooks that install a plugin).

A name that none of them knows raises `UnknownAgentError`, a `KeyError` and an `ArenaError`,
whose message lists the available names.
"""

from __future__ import annotations

import importlib
import logging
import threading
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any

from agents.errors import ArenaError

if TYPE_CHECKING:
    import gymnasium as gym

    from agents.base import Agent

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "arena.agents"

#: The built-in agents: registry name -> ``"module:Class"``.
BUILTIN: dict[str, str] = {
    "random": "agents.baselines:RandomAgent",
    "still": "agents.baselines:StillAgent",
    "ppo": "agents.ppo:PPOAgent",
    "i2a-ppo": "agents.i2a_ppo:I2AAgent",
    "ddpg": "agents.ddpg:DDPGAgent",
    "sac": "agents.sac:SACAgent",
    "dt": "agents.decision_transformer:DecisionTransformerAgent",
}

_lock = threading.RLock()
_builtins: dict[str, type[Agent]] = {}  # the built-ins imported so far
_registered: dict[str, type[Agent]] = {}  # classes passed to `register`
_plugins: dict[str, type[Agent]] | None = None  # entry points, read once (None: not yet)


class UnknownAgentError(ArenaError, KeyError):
    """No agent is registered under the requested name."""

    def __str__(self) -> str:  # KeyError's own __str__ would show the message quoted
        return str(self.args[0]) if self.args else ""


def _import(target: str) -> Any:
    module, _, attr = target.partition(":")
    obj = importlib.import_module(module)
    for part in attr.split(".") if attr else ():
        obj = getattr(obj, part)
    return obj


def _describe_class(cls: Any) -> str:
    text = getattr(cls, "description", None) or (cls.__doc__ or "").strip()
    return text.split("\n")[0]


def _scan_plugins() -> dict[str, type[Agent]]:
    """Load every ``arena.agents`` entry point; log and skip those that fail to import or whose
    name is a built-in's or another registered class's."""
    found: dict[str, type[Agent]] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in BUILTIN or ep.name in found:
            log.warning("agent plugin %r (%s) ignored: the name is taken", ep.name, ep.value)
            continue
        try:
            cls = ep.load()
        except Exception as exc:  # a broken plugin must not break the built-in agents
            log.warning("agent plugin %r (%s) failed to load: %s", ep.name, ep.value, exc)
            continue
        if _registered.get(ep.name, cls) is not cls:
            log.warning("agent plugin %r (%s) ignored: the name is taken", ep.name, ep.value)
            continue
        own = getattr(cls, "name", ep.name)
        if own != ep.name:  # checkpoints store `cls.name` and look it up again
            log.warning("agent plugin %r (%s) names itself %r", ep.name, ep.value, own)
        found[ep.name] = cls
    return found


def _plugin_table() -> dict[str, type[Agent]]:
    global _plugins
    with _lock:
        if _plugins is None:
            _plugins = _scan_plugins()
        return _plugins


def reload() -> None:
    """Forget the entry points read so far; the next lookup reads them again."""
    global _plugins
    with _lock:
        importlib.invalidate_caches()  # new folders on sys.path, new .dist-info folders
        _plugins = None


def register(cls: type[Agent]) -> type[Agent]:
    """Class decorator: make `cls` constructible as ``agents.make(cls.name, ...)``.

    The name and the one-line description are the class's own ``name`` and ``description``.
    Registering another class under a taken name raises `ValueError`; a registered class takes
    precedence over a plugin of the same name. Entry points are not read here, so a plugin
    module may both decorate its class and name it in an entry point.
    """
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise ValueError(f"{cls!r} needs a class attribute `name` (its registry name)")
    if name in BUILTIN:
        raise ValueError(f"agent name {name!r} is a built-in agent's")
    with _lock:
        taken = _registered.get(name)
        if taken is not None and taken is not cls:
            raise ValueError(f"agent name {name!r} is already registered to {taken!r}")
        _registered[name] = cls
    return cls


def unregister(name: str) -> None:
    """Remove a class added with `register` (no effect on built-ins and plugins)."""
    with _lock:
        _registered.pop(name, None)


def _names() -> list[str]:
    return sorted({*BUILTIN, *_registered, *_plugin_table()})


def _lookup(name: str) -> type[Agent] | None:
    if name in BUILTIN:
        with _lock:
            if name not in _builtins:
                _builtins[name] = _import(BUILTIN[name])
            return _builtins[name]
    with _lock:
        return _registered.get(name) or _plugin_table().get(name)


def available() -> list[str]:
    """Names of every agent: built-ins, registered classes and ``arena.agents`` plugins."""
    return _names()


def describe() -> dict[str, str]:
    """``{name: one-line description}`` for every available agent (imports them all)."""
    return {name: _describe_class(factory(name)) for name in _names()}


def factory(name: str) -> type[Agent]:
    """The class registered as `name`; `UnknownAgentError` (a `KeyError`) if there is none."""
    cls = _lookup(name)
    if cls is None:
        raise UnknownAgentError(f"unknown agent {name!r}; available: {', '.join(_names())}")
    return cls


def make(
    name: str, observation_space: gym.Space, action_space: gym.spaces.Box, **kwargs: Any
) -> Agent:
    """Build the agent registered as `name` for the given (unbatched) spaces; `kwargs` go to its
    constructor (``config=``, ``device=``, ``seed=``)."""
    return factory(name)(observation_space, action_space, **kwargs)
