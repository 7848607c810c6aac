"""`arena eval`: a checkpoint's mean return on a Gymnasium task, or its record against an
opponent."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

SWORDFIGHT_ENTRY = "arena.swordfight_v0"


class EvalError(ValueError):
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
) -> dict[str, Any]:
    """Evaluate `checkpoint`.

    With ``env="gym:ENV_ID"``: ``{"mean_return", "episodes"}`` acting deterministically. Otherwise
    `episodes` swordfight games against `opponent` (colours alternate): wins, draws, losses,
    win rate (draws half), hits landed and taken per game, mean return, mean game length in steps
    and how the games ended (``end_reasons``: e.g. {"knockdown": 7, "time_limit": 3}).
    ``explore`` samples actions as in training instead of acting greedily. ``env_config`` holds
    swordfight options for the games (a run's ``env`` table, e.g. ``{"start_distance": 1.5}``).
    """
    from agents.checkpoint import CheckpointError, load

    if episodes < 1:
        raise EvalError("episodes must be >= 1")
    if env is not None:
        if not env.startswith("gym:"):
            raise EvalError(f"--env expects gym:ENV_ID, got {env!r}")
        from agents.training import evaluate, make_gym_env

        gym_env = make_gym_env(env[4:], num_envs=1, seed=seed)
        try:
            agent = load(
                checkpoint,
                observation_space=gym_env.observation_space,
                action_space=gym_env.action_space,
            )
        except (CheckpointError, FileNotFoundError) as exc:
            raise EvalError(str(exc)) from None
        return {"mean_return": evaluate(agent, gym_env, episodes, seed=seed), "episodes": episodes}

    from matches.match import Entrant, EnvSpec, load_policy, play_match

    spec = EnvSpec(SWORDFIGHT_ENTRY, {**(env_config or {}), "max_steps": max_steps})
    probe = spec.make()
    obs_space, act_space = probe.observation_space("red"), probe.action_space("red")
    probe.close()
    try:
        learner = load(checkpoint, observation_space=obs_space, action_space=act_space).policy()
        opp = load_policy(Entrant.parse(opponent), obs_space, act_space, seed=seed)
    except (CheckpointError, FileNotFoundError, KeyError) as exc:
        raise EvalError(str(exc)) from None
    wins = draws = losses = 0
    hits, taken, returns, lengths = [], [], [], []
    reasons: dict[str, int] = {}
    for g in range(episodes):
        colour = ("red", "blue")[g % 2]
        other = ("blue", "red")[g % 2]
        r = play_match(
            spec,
            learner,
            opp,
            seed=seed + g,
            a_colour=colour,
            names=("learner", "opponent"),
            explore=explore,
        )
        wins += r.winner == "learner"
        losses += r.winner == "opponent"
        draws += r.winner is None
        hits.append(r.hits[colour])
        taken.append(r.hits[other])
        returns.append(r.returns[colour])
        lengths.append(r.steps)
        reasons[r.end_reason] = reasons.get(r.end_reason, 0) + 1
    return {
        "opponent": opponent,
        "games": episodes,
        "wins": wins,
        "draws": draws,
        "losses": losses,
        "win_rate": (wins + 0.5 * draws) / episodes,
        "hits_per_game": float(np.mean(hits)),
        "hits_taken_per_game": float(np.mean(taken)),
        "mean_return": float(np.mean(returns)),
        "steps_per_game": float(np.mean(lengths)),
        "end_reasons": reasons,
    }
