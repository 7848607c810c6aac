"""Does a fighter raise the guard its teacher taught? Each entrant against zoo:ppo, the arm
measured against `build_zoo.GUARD_HOLD`'s pose where that guard is held.

    python benchmarks/guard_follow.py zoo:dt zoo:i2a-ppo zoo:sac zoo:ddpg zoo:ppo [--games 20]
        [--seed 11] [--opponent zoo:ppo] [--out FILE.json]

`build_zoo.GUARD_HOLD` teaches four of the recipes a guard: their teacher's shield arm (actions
18-20) held at one pose on the states where the opponent's sword tip is within 0.4 m of the
learner's torso. Entrants are `skill.py`'s (``zoo:NAME``, a checkpoint, ``NAME=REF``); each plays
``--games`` greedy games against ``--opponent`` in the env's defaults, colours alternating, game
``g`` on ``game_seed(seed, g)``, every entrant on the same seeds. On each step where the
opponent's tip is within that distance of the entrant's torso (and on the steps within 0.6 m)
it takes the mean absolute difference between the entrant's shield-arm action and the pose; it
also counts the blade contacts on the entrant that its shield took (blocks / (blocks + hits
taken)). A fighter that never learned the guard reads about what zoo:ppo, which holds no
guard of its own, reads. Prints one line per entrant and, with ``--out``, writes them as JSON.
"""

from __future__ import annotations

import argparse
import json
import tomllib
from pathlib import Path

import build_zoo  # benchmarks/build_zoo.py, beside this script
import numpy as np
import skill  # benchmarks/skill.py, beside this script
import torch

from arena.env.core import SwordfightConfig
from arena.training.trainer import blade_within
from matches.match import Entrant

WIDER = 0.6  #: metres: the steps as the blade comes, before the guard is due


def guard() -> tuple[list[int], np.ndarray, float]:
    """`build_zoo.GUARD_HOLD`'s held action indices, their pose and its distance."""
    hold, within = (tomllib.loads(o) for o in build_zoo.GUARD_HOLD)
    index = sorted(int(i) for i in hold["teacher_hold"])
    pose = np.array([hold["teacher_hold"][str(i)] for i in index], np.float32)
    return index, pose, float(within["teacher_hold_within"])


class _ArmWatch:
    """`matches.match.MatchObserver` of one game: the entrant's shield-arm distance to the pose
    on the steps where the opponent's tip is near its torso."""

    def __init__(self, colour: str, index: list[int], pose: np.ndarray, radii: tuple[float, ...]):
        self.colour, self.index, self.pose = colour, index, pose
        # the trainer's own rule for where the teacher holds the pose (`teacher_hold_within`)
        self.near = {r: blade_within(SwordfightConfig(), r) for r in radii}
        self.gaps: dict[float, list[float]] = {r: [] for r in radii}

    def on_reset(self, env, obs, infos, colours) -> None:
        pass

    def on_step(self, step, prev_obs, actions, obs, rewards, terms, truncs, infos) -> None:
        seen = {"proprio": np.asarray(prev_obs[self.colour]["proprio"])[None]}
        arm = np.clip(np.asarray(actions[self.colour], np.float32)[self.index], -1.0, 1.0)
        gap = float(np.abs(arm - self.pose).mean())
        for r, near in self.near.items():
            if near(seen)[0]:
                self.gaps[r].append(gap)

    def on_end(self, result) -> None:
        pass


def follow(entrant: Entrant, opponent: Entrant, games: int, seed: int) -> dict:
    """``games`` games of ``entrant`` against ``opponent`` and the figures above."""
    index, pose, within = guard()
    radii = (within, WIDER)
    gaps: dict[float, list[float]] = {r: [] for r in radii}
    blocks = taken = wins = 0
    games_watched = skill.watched_games(
        entrant, opponent, games, seed, lambda mine, _: _ArmWatch(mine, index, pose, radii)
    )
    for mine, theirs, r, watch in games_watched:
        for radius in radii:
            gaps[radius] += watch.gaps[radius]
        blocks += r.blocks[mine]
        taken += r.hits[theirs]
        wins += r.winner_colour == mine
    return {
        "entrant": entrant.name,
        "opponent": opponent.name,
        "games": games,
        "wins": wins,
        "pose": pose.tolist(),
        "near": {
            f"{radius}": {
                "steps": len(gaps[radius]),
                "arm_to_pose": float(np.mean(gaps[radius])) if gaps[radius] else None,
            }
            for radius in radii
        },
        "blocks": blocks,
        "contacts": blocks + taken,
        "block_share": blocks / (blocks + taken) if blocks + taken else None,
    }


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("entrants", nargs="+", help="zoo:NAME, a checkpoint, or NAME=REF")
    p.add_argument("--opponent", default="zoo:ppo")
    p.add_argument("--games", type=int, default=20)
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--out", type=Path, help="write the figures as JSON here")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    entrants, opponent = skill.entrants_against(p, args.entrants, args.opponent)
    rows = []
    for e in entrants:
        row = follow(e, opponent, args.games, args.seed)
        near = "; ".join(
            f"tip within {k} m on {v['steps']} steps, arm {v['arm_to_pose']:.3f} from the pose"
            for k, v in row["near"].items()
            if v["steps"]
        )
        share = row["block_share"]
        print(
            f"{row['entrant']} vs {row['opponent']}: {row['wins']} wins of {row['games']}; "
            f"{near}; its shield took {row['blocks']} of {row['contacts']} contacts"
            + (f" ({share:.2f})" if share is not None else ""),
            flush=True,
        )
        rows.append(row)
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1) + "\n")
    return rows


if __name__ == "__main__":
    main()
