"""One configuration trained and scored: what a trial (and each re-evaluation run) does.

The score is what the run's own evaluations measure (`arena.training.trainer.Trainer.evaluate`),
so it needs no separate evaluation pass:

- on a Gymnasium task, ``eval/return``: the greedy return over ``eval.episodes`` episodes whose
  seed is ``eval.seed``, the same episodes for every trial and every training seed;
- on the swordfight env, ``eval/score_vs_baselines``: the mean score (win 1, draw 0.5) of
  ``eval.games`` games against each opponent of a fixed panel (`still`, `random` and a zoo
  champion or a checkpoint), with no pool snapshots, so trials meet the same opponents.

Every evaluation before the last is an intermediate value a pruner may stop the trial at; the
value of the run is its final evaluation, at its last step.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.errors import ArenaError
from arena.training.config import TrainConfig
from arena.training.trainer import Trainer

GYM_METRIC = "eval/return"
PANEL_METRIC = "eval/score_vs_baselines"
#: The panel a swordfight trial is scored against, unless given.
DEFAULT_PANEL = ("still", "random", "zoo:ppo")


class TuneError(ArenaError, RuntimeError):
    """A study cannot start or go on (named in the message)."""


def objective_metric(cfg: TrainConfig) -> str:
    """The metric a run of `cfg` is scored by."""
    return GYM_METRIC if cfg.gym_env else PANEL_METRIC


def scored(
    cfg: TrainConfig,
    *,
    eval_every: int,
    episodes: int = 10,
    panel: Sequence[str] = DEFAULT_PANEL,
    panel_games: int = 4,
    collectors: int | None = None,
) -> TrainConfig:
    """`cfg` with the evaluations a score needs: every `eval_every` env steps, `episodes`
    greedy episodes (Gymnasium) or `panel_games` games against each of `panel` (swordfight:
    no snapshots, no recordings). ``collectors`` replaces ``workers`` (collector processes of
    the run) where the run's own is ``-1`` (auto)."""
    ev = cfg.eval
    if cfg.gym_env:
        ev = dataclasses.replace(ev, every=eval_every, episodes=episodes)
    else:
        ev = dataclasses.replace(
            ev,
            every=eval_every,
            baselines=tuple(panel),
            games=panel_games,
            snapshots=0,
            record=False,
        )
    changes: dict[str, Any] = {"eval": ev}
    if collectors is not None and cfg.workers == -1:
        changes["workers"] = collectors
    return dataclasses.replace(cfg, **changes)


@dataclass(frozen=True)
class RunResult:
    """What a scored run gives back."""

    value: float  #: the final evaluation's score (NaN if it ended without one)
    steps: int  #: env steps trained
    pruned: bool  #: stopped early by `report`
    run_dir: str
    curve: tuple[tuple[int, float], ...]  #: (env steps, score) of every evaluation


def run_scored(
    cfg: TrainConfig,
    run_dir: str | Path,
    report: Callable[[int, float], bool] | None = None,
    progress: Callable[[dict[str, float]], None] | None = None,
) -> RunResult:
    """Train `cfg` in a fresh `run_dir` (a leftover of a run killed before the end is removed)
    and score it. ``report(steps, value)`` hears of each evaluation before the last; returning
    True stops the run there (pruned). ``progress(metrics)`` hears of every batch."""
    if cfg.eval.every <= 0:
        raise TuneError("a scored run needs eval.every > 0")
    metric = objective_metric(cfg)
    run_dir = Path(run_dir)
    if run_dir.exists():
        shutil.rmtree(run_dir)
    trainer = Trainer(cfg, run_dir)
    curve: list[tuple[int, float]] = []
    pruned = [False]

    def on_batch(m: dict[str, float]) -> bool:
        if progress:
            progress(m)
        value = m.get(metric)
        if value is None:
            return False
        steps = int(m.get("steps", trainer.agent.steps))
        curve.append((steps, float(value)))
        if report is not None and steps < cfg.steps and report(steps, float(value)):
            pruned[0] = True
            return True
        return False

    trainer.fit(on_batch)
    final = curve[-1][1] if curve else math.nan  # (pruned: the value it was stopped at)
    return RunResult(final, int(trainer.agent.steps), pruned[0], str(run_dir), tuple(curve))


def default_eval_every(steps: int) -> int:
    """Five evaluations per run by default (the last at its final step)."""
    return max(1, steps // 5)
