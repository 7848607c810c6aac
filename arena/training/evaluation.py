"""Evaluation games: a checkpoint's record against an opponent or its mean return on a Gymnasium
task (`arena eval`), and the learner's games against baselines and pool snapshots during
training, rated with Elo (`TrainingElo`, `evaluate_learner`)."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agents.base import Policy
from agents.errors import ArenaError
from arena.env import ENTRY_POINT
from arena.zoo import resolve

if TYPE_CHECKING:
    from matches.match import MatchResult


@dataclass(frozen=True)
class EvalOptions:
    """The options of `evaluate_checkpoint` (what `arena eval` decodes ``--config/--set`` into)."""

    env: str | None = None  #: "gym:ENV_ID": mean return on a Gymnasium task instead
    opponent: str = "random"  #: swordfight opponent: agent name or checkpoint
    episodes: int = 10  #: episodes (games) to play
    max_steps: int = 1000  #: swordfight: env steps per game
    seed: int = 0
    explore: bool = False  #: sample actions as in training (default: greedy)
    env_config: dict[str, Any] = field(default_factory=dict)  #: swordfight options


class EvalError(ArenaError, ValueError):
    """The checkpoint or the opponent cannot be evaluated (named in the message)."""


def evaluate_checkpoint(
    checkpoint: str,
    *,
    env: str | None = None,
    opponent: str = "random",
    episodes: int = 10,
    max_steps: int = 1000,
    seed: int = 0,
    explore: bool = False,
    env_config: Mapping[str, Any] | None = None,
    progress: Callable[[int, int, MatchResult | None], None] | None = None,
) -> dict[str, Any]:
    """Evaluate `checkpoint` (a path or a champion's ``zoo:NAME``, as is `opponent`).

    With ``env="gym:ENV_ID"``: ``{"mean_return", "episodes"}`` acting deterministically. Otherwise
    `episodes` swordfight games against `opponent` (colours alternate): wins, draws, losses,
    win rate (draws half), hits landed and taken per game, mean return, mean game length in steps
    and how the games ended (``end_reasons``: e.g. {"knockdown": 7, "time_limit": 3}), the share
    of games lost by falling and the median time to the learner's first hit (``None`` when it
    landed none in most games).
    ``explore`` samples actions as in training instead of acting greedily. ``env_config`` holds
    swordfight options for the games (a run's ``env`` table, e.g. ``{"start_distance": 1.5}``).
    ``progress(done, total, result)`` hears of the start (``result`` None) and of each game
    (on a Gymnasium task: of the start and the end).
    """
    from agents.checkpoint import CheckpointError, load

    if episodes < 1:
        raise EvalError(f"episodes must be >= 1, got {episodes}")
    if max_steps < 1:
        raise EvalError(f"max_steps must be >= 1, got {max_steps}")
    checkpoint = resolve(checkpoint)  # a champion's zoo:NAME -> its checkpoint
    if env is not None:
        if not env.startswith("gym:"):
            raise EvalError(f"--env expects gym:ENV_ID, got {env!r}")
        import gymnasium

        from agents.training import evaluate, make_gym_env

        try:
            gym_env = make_gym_env(env[4:], num_envs=1, seed=seed)
        except gymnasium.error.Error as exc:
            raise EvalError(f"--env {env}: {exc}") from None
        try:
            agent = load(
                checkpoint,
                observation_space=gym_env.observation_space,
                action_space=gym_env.action_space,
                device="cpu",  # one env, one action at a time
            )
        except (CheckpointError, FileNotFoundError) as exc:
            raise EvalError(str(exc)) from None
        if progress:
            progress(0, episodes, None)
        mean_return = evaluate(agent, gym_env, episodes, seed=seed)
        if progress:
            progress(episodes, episodes, None)
        return {"mean_return": mean_return, "episodes": episodes}

    from matches.match import Entrant, EnvSpec, load_policy
    from matches.series import SeriesSummary, play_series

    spec = EnvSpec(ENTRY_POINT, {**(env_config or {}), "max_steps": max_steps})
    try:
        probe = spec.make()
    except (TypeError, ValueError) as exc:  # an unknown or out-of-range env_config option
        raise EvalError(f"env_config: {exc}") from None
    obs_space, act_space = probe.observation_space("red"), probe.action_space("red")
    dt = probe.dt  # seconds per env step
    probe.close()
    try:
        learner = load(
            checkpoint, observation_space=obs_space, action_space=act_space, device="cpu"
        ).policy()
        opp = load_policy(Entrant.parse(resolve(opponent)), obs_space, act_space, seed=seed)
    except (CheckpointError, FileNotFoundError, KeyError) as exc:
        raise EvalError(str(exc)) from None
    done: list[MatchResult] = []

    def played(result: MatchResult) -> None:
        done.append(result)
        if progress:
            progress(len(done), episodes, result)

    if progress:
        progress(0, episodes, None)
    results = play_series(
        spec,
        learner,
        opp,
        episodes,
        seed=seed,
        names=("learner", "opponent"),
        explore=explore,
        progress=played,
    )
    report = {"opponent": opponent, **SeriesSummary.of(results).to_dict()}
    first = report["median_first_hit_step"]
    report["median_first_hit_s"] = None if first is None else first * dt
    return report


# ---------------------------------------------------------------------- during training
class TrainingElo:
    """The learner's Elo against pool snapshots and baselines, kept in RUN_DIR/elo.json."""

    LEARNER = "learner"

    def __init__(self, path: Path, k: float):
        from leaderboard.elo import EloTable

        self.path, self.table = path, EloTable(k=k)
        self.games: list[dict[str, Any]] = []
        if path.exists():
            state = json.loads(path.read_text())
            self.table.ratings.update(state["ratings"])
            self.games = state["games"]

    @property
    def rating(self) -> float:
        return self.table.rating(self.LEARNER)

    def record(self, opponent: str, score: float, step: int) -> None:
        from leaderboard.elo import Game

        self.table.apply(Game(self.LEARNER, opponent, score))
        self.games.append({"step": step, "opponent": opponent, "score": score, "elo": self.rating})

    def state(self) -> dict[str, Any]:
        """Ratings and games as plain data (a copy: `restore` takes it back)."""
        return {"ratings": dict(self.table.ratings), "games": list(self.games)}

    def restore(self, state: Mapping[str, Any]) -> None:
        """Back to a `state()` taken earlier: an evaluation cut short leaves no games behind."""
        self.table.ratings.clear()
        self.table.ratings.update(state["ratings"])
        self.games = list(state["games"])


def evaluate_learner(
    learner: Policy,
    opponents: Sequence[tuple[str, Policy]],
    elo: TrainingElo,
    *,
    env_config: Mapping[str, Any],
    games: int,
    max_steps: int,
    seed: int,
    step: int,
    record: str | None = None,
) -> dict[str, list[float]]:
    """A series of `games` games of `learner` against each named opponent (`play_series`: colours
    alternate), each game applied to `elo` at `step`; the very first game is recorded to
    `record` if given. Returns the learner's scores per opponent name."""
    from matches.match import EnvSpec
    from matches.series import game_seed, play_series

    spec = EnvSpec(ENTRY_POINT, {**env_config, "max_steps": max_steps})
    scores: dict[str, list[float]] = {}
    for o_i, (name, opp) in enumerate(opponents):
        results = play_series(
            spec,
            learner,
            opp,
            games,
            seed=game_seed(seed, step, o_i),
            names=("learner", name),
            recorder=(lambda g: record if g == 0 else None) if o_i == 0 else None,
        )
        for result in results:
            elo.record(name, result.score_a, step)
            scores.setdefault(name, []).append(result.score_a)
    return scores


def evaluate_learner_on(
    runner: Any,
    learner: str,
    opponents: Sequence[tuple[str, str]],
    elo: TrainingElo,
    *,
    env_config: Mapping[str, Any],
    games: int,
    max_steps: int,
    seed: int,
    step: int,
    record: str | None = None,
) -> dict[str, list[float]]:
    """`evaluate_learner` as match jobs on `runner` (a `matches.tournament.MatchRunner`, e.g.
    over Ray tasks): the learner is the checkpoint `learner`, each opponent a ``(name, ref)``
    (an agent name, a checkpoint or a champion's ``zoo:NAME``). The games, their seeds and
    colours, the recording of the very first game and the order they reach `elo` are those of
    `evaluate_learner`; they are played side by side. Each side's policy is seeded from its
    game's seed (as in a tournament), so games of an opponent that draws random actions can
    differ from `evaluate_learner`'s."""
    import dataclasses

    from matches.match import Entrant, EnvSpec, pairing_jobs
    from matches.series import game_seed

    spec = EnvSpec(ENTRY_POINT, {**env_config, "max_steps": max_steps})
    me = Entrant("learner", learner, "checkpoint")
    jobs = []
    for o_i, (name, ref) in enumerate(opponents):
        opp = Entrant.parse(f"{name}={resolve(ref)}")
        jobs += pairing_jobs(me, opp, seed=game_seed(seed, step, o_i), env=spec, games=games)
    if record is not None and jobs:
        jobs[0] = dataclasses.replace(jobs[0], record_path=record)
    scores: dict[str, list[float]] = {}
    for job, result in zip(jobs, runner.run(jobs), strict=True):
        elo.record(job.b.name, result.score_a, step)
        scores.setdefault(job.b.name, []).append(result.score_a)
    return scores
