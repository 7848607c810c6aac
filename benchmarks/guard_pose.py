"""Is there a guard? Shield-arm poses that stop zoo:ppo's strike, found by random search.

    python benchmarks/guard_pose.py [--poses 40] [--games 6] [--top 5] [--confirm 20]

Every champion the zoo has taught strikes like zoo:ppo, and none of them blocks: 4% of the blade
contacts between champions land on a shield (benchmarks/skill.py). The self-play learners
explore with a std of about 0.05 around the zero action, the upright reference pose, whose
shield arm hangs at the side, and a leg with a reward for blocks (``env.rewards.block``) did not
move them: exploration never reaches a guard. This script asks whether one exists.

A defender plays zoo:ppo's own greedy actions with its shield arm (actions 18-20: the left
shoulder's two joints and the elbow, servo targets in [-1, 1]) held at a fixed pose; the
attacker is zoo:ppo. ``--poses`` poses drawn uniformly from [-1, 1]^3 (``--seed``) play
``--games`` greedy games each (colours alternate, game i on seed i; the env's defaults: the 2.5 m
start, the full 1000 steps). A pose is steady where the defender fell in at most ``--max-falls``
(0.1) of its games. The ``--top`` steady poses with the largest share of the contacts on the
defender that its shield took (blocks / (blocks + hits taken)) play ``--confirm`` games more on
fresh seeds, and the guard is the steady confirmed pose with the largest share (none steady:
the largest share). zoo:ppo without a held arm is the reference row. Also reported: the
defender's wins and falls. zoo:ppo's legs balance a body whose arm it does not move, and the
learners taught a pose fall more than it does: taught the best unsteady guard (58% blocked,
4 falls in 20 games), I2A-PPO fell in 41-53% of its training episodes and SAC and DDPG in most.

What it found (docs/benchmarks.md, "Defence"): poses that block most of zoo:ppo's contacts
exist, with the shield arm across the front, and every one of them fells the body that holds it
more often: the steady poses confirmed blocked nothing, the least unsteady blocking one 15% of
the contacts (3 falls in 20 games). A learner taught a guard
(`arena.training.config.TrainConfig.teacher_hold`) inherits the falls. Writes ``--out`` (default
benchmarks/results/guard_pose.json).
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
ARM = slice(18, 21)  #: the shield arm's actions: left_shoulder1, left_shoulder2, left_elbow
ATTACKER = "zoo:ppo"


class HeldArm:
    """`policy` with its shield-arm actions replaced by `pose` (an empty pose: unchanged)."""

    def __init__(self, policy, pose):
        self.policy, self.pose = policy, np.asarray(pose, np.float32)

    def __getattr__(self, name):
        return getattr(self.policy, name)

    def act(self, obs, state=None, **kw):
        action, state = self.policy.act(obs, state, **kw)
        if self.pose.size:
            action = np.array(action, np.float32)
            action[:, ARM] = self.pose
        return action, state


def play(pose: list[float], games: int, seed0: int) -> dict:
    """`games` greedy games of zoo:ppo holding `pose` against zoo:ppo."""
    from arena import zoo
    from arena.env import ENTRY_POINT
    from matches.match import Entrant, EnvSpec, load_policy, play_match

    torch.set_num_threads(1)
    spec = EnvSpec(ENTRY_POINT, {})
    env = spec.make()
    spaces = env.observation_space("red"), env.action_space("red")
    env.close()
    ref = zoo.entrant(ATTACKER).partition("=")[2]

    def policy():
        return load_policy(Entrant(ATTACKER, ref, "checkpoint"), *spaces, seed=0)

    blocks = hits = wins = falls = 0
    for i in range(games):
        r = play_match(
            spec,
            HeldArm(policy(), pose),
            policy(),
            seed=seed0 + i,
            a_colour="red" if i % 2 == 0 else "blue",
            names=("guard", ATTACKER),
        )
        blocks += r.blocks[r.a_colour]
        hits += r.hits[r.b_colour]
        wins += r.winner == "guard"
        falls += bool(r.fell.get(r.a_colour))
    contacts = blocks + hits
    return {
        "pose": [round(float(x), 3) for x in pose],
        "games": games,
        "seed": seed0,
        "blocks": blocks,
        "hits_taken": hits,
        "block_share": blocks / contacts if contacts else None,
        "wins": wins,
        "falls": falls,
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--poses", type=int, default=40)
    p.add_argument("--games", type=int, default=6, help="games per pose in the search")
    p.add_argument("--top", type=int, default=5, help="poses confirmed")
    p.add_argument("--confirm", type=int, default=20, help="games per confirmed pose")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--max-falls", type=float, default=0.1, help="share of games: steady")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "guard_pose.json"))
    args = p.parse_args(argv)
    poses = np.random.default_rng(args.seed).uniform(-1, 1, (args.poses, 3)).round(3).tolist()
    fresh = 10_000  # the confirmation's seeds: none the search played

    def share(row: dict) -> float:
        return row["block_share"] or 0.0

    def steady(rows: list[dict]) -> list[dict]:
        return [r for r in rows if r["falls"] <= args.max_falls * r["games"]]

    with ProcessPoolExecutor(args.workers) as pool:
        search = list(
            pool.map(play, [[], *poses], [args.games] * (len(poses) + 1), [0] * (len(poses) + 1))
        )
        reference, search = search[0], search[1:]
        top = sorted(steady(search) or search, key=share, reverse=True)[: args.top]
        confirmed = list(
            pool.map(play, [r["pose"] for r in top], [args.confirm] * len(top), [fresh] * len(top))
        )
        ref_confirmed = pool.submit(play, [], args.confirm, fresh).result()
    guard = max(steady(confirmed) or confirmed, key=share)
    out = {
        "attacker": ATTACKER,
        "arm_actions": [ARM.start, ARM.stop],
        "search": {"poses": args.poses, "games": args.games, "seed": args.seed, "rows": search},
        "reference": {"search": reference, "confirmed": ref_confirmed},
        "confirmed": confirmed,
        "max_falls": args.max_falls,
        "guard": guard,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print("| pose (left_shoulder1, left_shoulder2, left_elbow) | games | blocked | wins | falls |")
    print("|---|---:|---:|---:|---:|")
    for row in [ref_confirmed, *confirmed]:
        name = row["pose"] or f"{ATTACKER} itself"
        print(
            f"| {name} | {row['games']} | {share(row):.2f} ({row['blocks']} of "
            f"{row['blocks'] + row['hits_taken']}) | {row['wins']} | {row['falls']} |"
        )
    print(f"guard: {guard['pose']}")


if __name__ == "__main__":
    main()
