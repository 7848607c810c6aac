"""Is there a guard? Shield-arm poses that stop zoo:ppo's strike, found by random search.

    python benchmarks/guard_pose.py [--poses 40] [--games 6] [--top 5] [--confirm 20]
    python benchmarks/guard_pose.py --reflex 0.927,-0.699,-0.036 --within 0.4,0.5,0.6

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

``--reflex POSE`` asks instead whether a guard raised only as the blade comes stands: POSE held
only on the steps where the opponent's sword tip is within each ``--within`` distance of the
defender's torso (the rule `teacher_hold_within` teaches), by each of ``--bodies``, ``--confirm``
games against zoo:ppo and against `still`, beside the same bodies holding nothing (default
--out benchmarks/results/guard_reflex.json).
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
    """`policy` with its shield-arm actions replaced by `pose` (an empty pose: unchanged), on
    every step or, given `within` (metres), where the opponent's sword tip is that near its
    torso: the rule of `arena.training.trainer.blade_within`, which `teacher_hold_within`
    teaches."""

    def __init__(self, policy, pose, within: float | None = None):
        from arena.env.core import SwordfightConfig
        from arena.training.trainer import blade_within

        self.policy, self.pose = policy, np.asarray(pose, np.float32)
        self.where = None if within is None else blade_within(SwordfightConfig(), within)

    def __getattr__(self, name):
        return getattr(self.policy, name)

    def act(self, obs, state=None, **kw):
        action, state = self.policy.act(obs, state, **kw)
        if self.pose.size:
            action = np.array(action, np.float32)
            rows = slice(None) if self.where is None else self.where(obs)
            action[rows, ARM] = self.pose
        return action, state


def play(
    pose: list[float],
    games: int,
    seed0: int,
    within: float | None = None,
    body: str = ATTACKER,
    opponent: str = ATTACKER,
) -> dict:
    """`games` greedy games of `body` holding `pose` (`HeldArm`) against `opponent`."""
    from arena import zoo
    from arena.env import ENTRY_POINT
    from matches.match import Entrant, EnvSpec, load_policy, play_match

    torch.set_num_threads(1)
    spec = EnvSpec(ENTRY_POINT, {})
    env = spec.make()
    spaces = env.observation_space("red"), env.action_space("red")
    env.close()

    def policy(name: str):  # an agent name, a checkpoint or zoo:NAME
        text = zoo.entrant(name) if name.startswith("zoo:") else name
        return load_policy(Entrant.parse(text), *spaces, seed=0)

    blocks = hits = wins = falls = 0
    for i in range(games):
        r = play_match(
            spec,
            HeldArm(policy(body), pose, within),
            policy(opponent),
            seed=seed0 + i,
            a_colour="red" if i % 2 == 0 else "blue",
            names=("guard", "opponent"),
        )
        blocks += r.blocks[r.a_colour]
        hits += r.hits[r.b_colour]
        wins += r.winner == "guard"
        falls += bool(r.fell.get(r.a_colour))
    contacts = blocks + hits
    return {
        "pose": [round(float(x), 3) for x in pose],
        "within": within,
        "body": body,
        "opponent": opponent,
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
    p.add_argument("--out", help="default: benchmarks/results/guard_pose.json (guard_reflex.json)")
    p.add_argument(
        "--reflex",
        metavar="POSE",
        help="instead of the search: hold POSE (three comma-separated values) only where the "
        "opponent's sword tip is within each --within distance, against zoo:ppo and still",
    )
    p.add_argument("--within", default="0.4,0.5,0.55,0.6", help="--reflex: distances in metres")
    p.add_argument("--bodies", default="zoo:ppo", help="--reflex: the defenders (comma-separated)")
    args = p.parse_args(argv)
    results = ROOT / "benchmarks" / "results"
    if args.reflex:
        return reflex(args, Path(args.out or results / "guard_reflex.json"))
    args.out = args.out or str(results / "guard_pose.json")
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


def reflex(args: argparse.Namespace, out: Path) -> None:
    """The guard raised as the blade comes: `--reflex` POSE held where the opponent's sword tip
    is within each `--within` distance, by each of `--bodies`, `--confirm` games against zoo:ppo
    and against `still` (seeds from 10,000), beside the same bodies without a held arm."""
    pose = [float(x) for x in args.reflex.split(",")]
    if len(pose) != 3 or not all(-1 <= x <= 1 for x in pose):
        raise SystemExit(f"--reflex: three values in [-1, 1], got {args.reflex!r}")
    distances = [None, *(float(x) for x in args.within.split(","))]
    jobs = [
        (pose if d is not None else [], args.confirm, 10_000, d, body, opponent)
        for body in args.bodies.split(",")
        for d in distances
        for opponent in (ATTACKER, "still")
    ]
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(play, *zip(*jobs, strict=True)))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps({"pose": pose, "arm_actions": [ARM.start, ARM.stop], "rows": rows}, indent=1)
    )
    print("| body | held within | opponent | games | blocked | wins | falls |")
    print("|---|---:|---|---:|---:|---:|---:|")
    for r in rows:
        share = r["block_share"] or 0.0
        print(
            f"| {r['body']} | {r['within'] or 'never'} | {r['opponent']} | {r['games']} | "
            f"{share:.2f} ({r['blocks']} of {r['blocks'] + r['hits_taken']}) | {r['wins']} | "
            f"{r['falls']} |"
        )


if __name__ == "__main__":
    main()
