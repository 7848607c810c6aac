"""Save played matches as trajectory datasets (the format the Decision Transformer trains from).

Each game gives two episodes, one per fighter, with that fighter's own (egocentric)
observations: ``observations[t]`` is what it saw before ``actions[t]``, which earned
``rewards[t]``. The dataset is `agents.datasets` (a directory with one exclusive writer), so
worker processes do not write it: an `EpisodeCollector` buffers a game's episodes in numpy, they
travel back with the `MatchResult`, and the tournament appends them to one `MatchArchive` in
schedule order (the dataset's episode order then does not depend on worker timing).

Episode ``meta``: match index, seed, colour, entrant, opponent, outcome (1 win, 0.5 draw, 0 loss),
end reason and forfeit. A game forfeited before its first step adds no episodes.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Episode:
    """One fighter's side of one game, in numpy (picklable)."""

    observations: np.ndarray | dict[str, np.ndarray]  #: (T, ...) or {key: (T, ...)}
    actions: np.ndarray  #: (T, A) float32
    rewards: np.ndarray  #: (T,) float32
    terminated: bool
    truncated: bool
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.rewards)


def _stack(items: list[Any]) -> np.ndarray | dict[str, np.ndarray]:
    if isinstance(items[0], Mapping):
        return {k: _stack([it[k] for it in items]) for k in items[0]}
    return np.stack([np.asarray(it) for it in items])


class EpisodeCollector:
    """A `matches.match.MatchObserver` that buffers both fighters' trajectories.

    After the match, ``episodes`` holds one `Episode` per fighter (none if no step was played).
    """

    def on_reset(self, env: Any, obs: dict, infos: dict, colours: Mapping[str, str]) -> None:
        self.colours = dict(colours)
        self.obs: dict[str, list[Any]] = {c: [] for c in colours}
        self.actions: dict[str, list[np.ndarray]] = {c: [] for c in colours}
        self.rewards: dict[str, list[float]] = {c: [] for c in colours}
        self.flags: dict[str, tuple[bool, bool]] = dict.fromkeys(colours, (False, False))
        self.episodes: list[Episode] = []

    def on_step(self, step, prev_obs, actions, obs, rewards, terminations, truncations, infos):
        for c in actions:
            if c not in self.obs:
                continue
            self.obs[c].append(prev_obs[c])
            self.actions[c].append(np.asarray(actions[c], dtype=np.float32))
            self.rewards[c].append(float(rewards.get(c, 0.0)))
            self.flags[c] = (bool(terminations.get(c)), bool(truncations.get(c)))

    def on_end(self, result: Any) -> None:
        self.episodes = []
        for c, name in self.colours.items():
            if not self.rewards[c]:
                continue
            terminated, truncated = self.flags[c]
            if not (terminated or truncated):  # the runner stopped it: cap or forfeit
                truncated = True
            opponent = next(n for k, n in self.colours.items() if k != c)
            won = result.winner_colour
            self.episodes.append(
                Episode(
                    observations=_stack(self.obs[c]),
                    actions=np.stack(self.actions[c]),
                    rewards=np.asarray(self.rewards[c], dtype=np.float32),
                    terminated=terminated,
                    truncated=truncated,
                    meta={
                        "match": result.index,
                        "seed": result.seed,
                        "colour": c,
                        "entrant": name,
                        "opponent": opponent,
                        "outcome": 0.5 if won is None else float(won == c),
                        "end_reason": result.end_reason,
                        "forfeit": result.forfeit,
                        "steps": result.steps,
                    },
                )
            )
        return None


class MatchArchive:
    """Appends games' episodes to one `agents.datasets.TrajectoryWriter` dataset.

    Use as a context manager, or call `close`. ``observation_space`` / ``action_space`` are one
    fighter's (both fighters share them in a symmetric env).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        observation_space: Any,
        action_space: Any,
        max_steps: int = 1_000_000,
    ):
        from agents.datasets import TrajectoryWriter  # torch-heavy: only when archiving

        self.path = path
        self.writer = TrajectoryWriter(path, observation_space, action_space, max_steps=max_steps)

    def add(self, episodes: list[Episode]) -> list[int]:
        """Append episodes; returns their episode ids."""
        return self.writer.add_episodes(episodes)

    def close(self) -> None:
        self.writer.close()

    def __enter__(self) -> MatchArchive:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
