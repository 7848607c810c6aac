"""The champion zoo: trained agents shipped inside the package, played by name as ``zoo:NAME``.

The zoo is a folder holding ``manifest.json`` and one checkpoint per champion. The manifest is
``{"version": 1, "champions": [ENTRY, ...]}``; each entry says how its champion was made and how
strong it is (`Champion`'s fields). `benchmarks/build_zoo.py` rebuilds the whole zoo from
nothing and writes the manifest; nothing else writes it.

The folder is this package's own unless ``ARENA_ZOO_DIR`` names another (tests build tiny zoos
in a temporary folder; the variable also reaches worker processes). Every place that accepts an
agent name or a checkpoint (tournament entrants, `arena eval` and its opponent, the training
opponent and pool) accepts ``zoo:NAME`` through `resolve` (or `entrant` for tournament entrants,
which keeps the display name ``zoo:NAME``). Checkpoints load with `agents.checkpoint.load`
(``weights_only``).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from agents.errors import ArenaError

PREFIX = "zoo:"  #: entrants and opponents named ``zoo:NAME`` are champions
ZOO_DIR_ENV = "ARENA_ZOO_DIR"  #: names another zoo folder than the package's
PACKAGE_DIR = Path(__file__).resolve().parent
MANIFEST = "manifest.json"
VERSION = 1


class ZooError(ArenaError, LookupError):
    """An unknown champion (the message names the available ones) or an unreadable manifest."""


@dataclass(frozen=True)
class Champion:
    """One manifest entry: who the champion is, how it was trained, and its figures."""

    name: str  #: played as ``zoo:NAME``
    algorithm: str  #: registry name of the agent
    file: str  #: checkpoint file name, inside the zoo folder
    config: dict[str, Any] = field(default_factory=dict)  #: the run's TrainConfig (config.toml)
    seed: int = 0  #: the run's seed
    env_config: dict[str, Any] = field(default_factory=dict)  #: swordfight options it trained in
    env_steps: int = 0  #: env steps it trained for
    cpu_seconds: float = 0.0  #: CPU time of the training run (this process and its children)
    wall_seconds: float = 0.0  #: wall time of the training run
    commit: str = ""  #: the git commit that trained it (``git rev-parse HEAD``)
    #: evaluation figures per opponent, ``{"random": {"win_rate": ..., ...}, "still": {...}}``
    #: (`arena eval` report keys), and how they were played under ``"eval"``
    figures: dict[str, Any] = field(default_factory=dict)
    #: offline champions: the match archive it learned from (`benchmarks/build_zoo.py`'s
    #: ``archive.json``: matchups, seeds, the checkpoints that played, games, steps, returns)
    dataset: dict[str, Any] = field(default_factory=dict)
    folder: Path = field(default=PACKAGE_DIR, compare=False, repr=False)  #: not in the manifest

    @property
    def ref(self) -> str:
        """The name to play it by: ``zoo:NAME``."""
        return PREFIX + self.name

    @property
    def path(self) -> Path:
        """Its checkpoint file."""
        return self.folder / self.file

    def headline(self) -> str:
        """Its figures in a few words, e.g. ``win 0.85 vs random, 0.90 vs still``."""
        rates = [
            f"{v['win_rate']:.2f} vs {opp}"
            for opp, v in self.figures.items()
            if isinstance(v, dict) and "win_rate" in v
        ]
        return f"win {', '.join(rates)}" if rates else "not evaluated"

    def to_dict(self) -> dict[str, Any]:
        """The manifest entry."""
        out = asdict(self)
        del out["folder"]
        return out


def folder() -> Path:
    """The zoo folder in use: ``$ARENA_ZOO_DIR`` if set, else the package's."""
    return Path(os.environ.get(ZOO_DIR_ENV) or PACKAGE_DIR)


def champions(where: str | os.PathLike | None = None) -> list[Champion]:
    """The champions of the manifest in `where` (default `folder()`), in manifest order; a folder
    without a manifest is an empty zoo."""
    where = Path(where) if where is not None else folder()
    path = where / MANIFEST
    if not path.is_file():
        return []
    try:
        data = json.loads(path.read_text())
        known = {f.name for f in fields(Champion)} - {"folder"}
        return [
            Champion(**{k: v for k, v in entry.items() if k in known}, folder=where)
            for entry in data.get("champions", [])
        ]
    except (ValueError, TypeError, AttributeError) as exc:
        raise ZooError(f"the zoo manifest {path} is unreadable ({exc})") from None


def champion(name: str, where: str | os.PathLike | None = None) -> Champion:
    """The champion called `name` (with or without the ``zoo:`` prefix), else `ZooError`."""
    name = name.removeprefix(PREFIX)
    known = champions(where)
    for c in known:
        if c.name == name:
            return c
    available = ", ".join(c.ref for c in known) or "none: the zoo is empty"
    raise ZooError(f"unknown champion {PREFIX}{name} (available: {available})")


def resolve(ref: str, where: str | os.PathLike | None = None) -> str:
    """An agent reference with ``zoo:NAME`` replaced by the champion's checkpoint path; any other
    reference (an agent name, a checkpoint path) comes back unchanged."""
    if not ref.startswith(PREFIX):
        return ref
    return str(champion(ref, where).path)


def entrant(text: str, where: str | os.PathLike | None = None) -> str:
    """A tournament entrant (``REF`` or ``NAME=REF``, see `matches.match.Entrant.parse`) with a
    ``zoo:NAME`` reference resolved to ``NAME=PATH``, so that it plays as ``zoo:NAME`` (or under
    the name given) while `matches` only ever sees a checkpoint path."""
    name, sep, ref = text.partition("=")
    if not sep:
        name, ref = text, text
    if not ref.startswith(PREFIX):
        return text
    return f"{name}={resolve(ref, where)}"


def load(name: str, where: str | os.PathLike | None = None, **kwargs: Any):
    """The champion's agent, loaded with `agents.checkpoint.load` (``weights_only``); keyword
    arguments (spaces, device) go to it."""
    from agents.checkpoint import load as load_checkpoint

    return load_checkpoint(champion(name, where).path, **kwargs)


def write_entry(entry: Champion, where: str | os.PathLike | None = None) -> Path:
    """Add `entry` to the manifest in `where` (default `folder()`), replacing a champion of the
    same name and keeping the order; returns the manifest's path."""
    where = Path(where) if where is not None else folder()
    entries = [c.to_dict() for c in champions(where) if c.name != entry.name]
    old = [c.name for c in champions(where)]
    entries.append(entry.to_dict())
    order = {n: i for i, n in enumerate(old)}
    entries.sort(key=lambda e: order.get(e["name"], len(order)))
    where.mkdir(parents=True, exist_ok=True)
    path = where / MANIFEST
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"version": VERSION, "champions": entries}, indent=1) + "\n")
    os.replace(tmp, path)
    return path
