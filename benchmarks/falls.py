"""When a champion falls: each entrant against `still`, and the games it lost by going down.

    python benchmarks/falls.py zoo:sac zoo:ddpg [--games 80] [--seed 7] [--out FILE.json]
    python benchmarks/falls.py runs/sac/pool/snap_0000081920.pt     # a checkpoint, a snapshot

Entrants are `skill.py`'s (``zoo:NAME``, a checkpoint, ``NAME=REF``). Each plays ``--games``
greedy games against `still` in the env's defaults (the 2.5 m start, the full 1000-step limit),
colours alternating, every game on a seed of its own (`skill.play`; ``--seed`` other than the
skill benchmark's 0 gives games that benchmark never played), and every entrant on the same
seeds, so that the counts compare policies rather than draws of games. For every game in which
the entrant went down and did not win, it prints the step of the game's end (a knockdown ends
the game), the hits it had landed and taken by then, and the step of its first hit: whether it
falls on the approach, or while it presses an attack that has landed. Prints one block per
entrant and, with ``--out``, writes them as JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import skill  # benchmarks/skill.py, beside this script
import torch

from arena.env import ENTRY_POINT
from matches.match import EnvSpec
from matches.tournament import TournamentError, validate_entrants


def falls(results, name: str) -> dict:
    """The games of `results` (``name`` against `still`) and those ``name`` lost by falling
    (it went down and did not win: `skill.lost_by_fall`'s rule)."""
    rows = []
    for r in results:
        me, them = skill._sides(r, name)
        if r.fell.get(me) and r.winner_colour != me:
            rows.append(
                {
                    "seed": r.seed,
                    "step": r.steps,
                    "hits_landed": r.hits[me],
                    "hits_taken": r.hits[them],
                    "first_hit_step": r.first_hit.get(me),
                }
            )
    return {
        "entrant": name,
        "games": len(results),
        "wins": skill.win_share(results, name)["wins"],
        "falls": len(rows),
        "median_game_steps": statistics.median(r.steps for r in results),
        "fall_games": sorted(rows, key=lambda row: row["step"]),
    }


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("entrants", nargs="+", help="zoo:NAME, a checkpoint, or NAME=REF")
    p.add_argument("--games", type=int, default=80, help="games per entrant")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--out", type=Path, help="write the blocks as JSON here")
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    entrants = skill.champions_from(args.entrants)
    (still,) = skill.champions_from(["still"])
    env = EnvSpec(ENTRY_POINT, {})
    try:  # a checkpoint that does not load would forfeit every game: a figure of nothing
        validate_entrants([*entrants, still], env)
    except TournamentError as exc:
        p.error(str(exc))
    blocks = []
    for e in entrants:  # each alone, so that every entrant plays the same seeds
        (results,) = skill.play(
            [(e, still)],
            games=args.games,
            seed=args.seed,
            workers=args.workers,
            env=env,
            log=None,
        )
        blocks.append(falls(results, e.name))
    for b in blocks:
        print(
            f"{b['entrant']}: {b['wins']} wins, {b['falls']} falls in {b['games']} games against "
            f"`still` (median game {b['median_game_steps']:g} steps)"
        )
        for row in b["fall_games"]:
            print(
                f"  down at step {row['step']}: {row['hits_landed']} hits landed, "
                f"{row['hits_taken']} taken, first hit at step {row['first_hit_step']}"
            )
    if args.out:
        args.out.write_text(json.dumps(blocks, indent=1) + "\n")
    return blocks


if __name__ == "__main__":
    main()
