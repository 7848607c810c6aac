"""Where the blades land. Each entrant against an opponent: every new contact of the entrant's
blade on the opponent, a hit or a block, by the part it touched, and where the blade's tip was
and how it moved in the target's torso frame.

    python benchmarks/contacts.py zoo:dt zoo:i2a-ppo [--opponent zoo:ppo] [--games 20]
        [--seed 11] [--out FILE.json]

Entrants are `skill.py`'s (``zoo:NAME``, a checkpoint, ``NAME=REF``); each plays ``--games``
greedy games against ``--opponent`` in the env's defaults, colours alternating, game ``g`` on
``game_seed(seed, g)``, every entrant on the same seeds (those of `guard_follow.py`). A contact
is the env's own event (``infos[colour]["events"]``): its type, the target's part, and the step.
The tip is the target's ``opp_sword_tip`` observation on that step (the torso frame: x forward,
y to its left, where it holds the shield, z up); its motion is the mean change per env step over
the three steps before. Every geom of a fighter but its blade and shield is body, so a blade on
the target's cross-guard (part ``guard``, at its sword hand) is a hit. Prints, per entrant and
type, the count, the parts and the tip's mean place and sideways motion; ``--out`` writes every
contact as JSON.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np
import skill  # benchmarks/skill.py, beside this script
import torch

from arena.env.core import proprio_names
from matches.match import Entrant

_NAMES = proprio_names(True)
TIP = slice(_NAMES.index("opp_sword_tip/x"), _NAMES.index("opp_sword_tip/z") + 1)
MOTION_STEPS = 3  #: the tip's motion: its mean change per step over this many steps


class _ContactWatch:
    """`matches.match.MatchObserver` of one game: the attacker's new blade contacts."""

    def __init__(self, attacker: str, target: str):
        self.attacker, self.target = attacker, target
        self.tips: list[np.ndarray] = []  # the attacker's tip in the target's frame, per step
        self.contacts: list[dict] = []

    def on_reset(self, env, obs, infos, colours) -> None:
        self.tips.append(np.asarray(obs[self.target]["proprio"])[TIP].copy())

    def on_step(self, step, prev_obs, actions, obs, rewards, terms, truncs, infos) -> None:
        self.tips.append(np.asarray(obs[self.target]["proprio"])[TIP].copy())
        for event in infos[self.target]["events"]:
            if event["attacker"] != self.attacker:
                continue
            recent = np.array(self.tips[-MOTION_STEPS - 1 :])
            motion = (recent[-1] - recent[0]) / max(len(recent) - 1, 1)
            self.contacts.append(
                {
                    "type": event["type"],
                    "part": event["part"],
                    "step": int(step),
                    "tip": [round(float(v), 4) for v in recent[-1]],
                    "motion": [round(float(v), 4) for v in motion],
                }
            )

    def on_end(self, result) -> None:
        pass


def contacts(entrant: Entrant, opponent: Entrant, games: int, seed: int) -> dict:
    """``games`` games of ``entrant`` against ``opponent``: its blade's contacts on it."""
    rows: list[dict] = []
    hits = blocks = 0
    for g, (mine, theirs, r, watch) in enumerate(
        skill.watched_games(entrant, opponent, games, seed, _ContactWatch)
    ):
        rows += [dict(c, game=g) for c in watch.contacts]
        hits += r.hits[mine]
        blocks += r.blocks[theirs]
    return {
        "entrant": entrant.name,
        "opponent": opponent.name,
        "games": games,
        "hits": hits,  # the match results' counts, which the events must add up to
        "blocks": blocks,
        "by_type": {t: summary([c for c in rows if c["type"] == t]) for t in ("hit", "block")},
        "contacts": rows,
    }


def summary(rows: list[dict]) -> dict:
    """Count, parts, and the tip's mean place and motion over some contacts."""
    if not rows:
        return {"count": 0}
    tip, motion = np.array([c["tip"] for c in rows]), np.array([c["motion"] for c in rows])
    return {
        "count": len(rows),
        "parts": dict(Counter(c["part"] for c in rows).most_common()),
        "tip_mean": tip.mean(0).round(3).tolist(),
        "motion_mean": motion.mean(0).round(4).tolist(),
        "median_step": float(np.median([c["step"] for c in rows])),
    }


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("entrants", nargs="+", help="zoo:NAME, a checkpoint, or NAME=REF")
    p.add_argument("--opponent", default="zoo:ppo")
    p.add_argument("--games", type=int, default=20)
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--out", type=Path, help="write every contact as JSON here")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    entrants, opponent = skill.entrants_against(p, args.entrants, args.opponent)
    rows = []
    for e in entrants:
        row = contacts(e, opponent, args.games, args.seed)
        for kind, s in row["by_type"].items():
            if not s["count"]:
                print(f"{row['entrant']} on {row['opponent']}: no {kind}", flush=True)
                continue
            parts = ", ".join(f"{k} {v}" for k, v in s["parts"].items())
            tip, motion = s["tip_mean"], s["motion_mean"]
            print(
                f"{row['entrant']} on {row['opponent']}: {s['count']} {kind}s ({parts}); tip at "
                f"x {tip[0]:+.2f}, y {tip[1]:+.2f}, z {tip[2]:+.2f} m, moving "
                f"y {motion[1]:+.3f} m per step",
                flush=True,
            )
        rows.append(row)
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1) + "\n")
    return rows


if __name__ == "__main__":
    main()
