"""Is the start out of reach? Blade contacts between fighters that do not try to fight.

    python benchmarks/reach.py [--distances 1.5,2.0,2.5,3.0] [--episodes 40] [--steps 200]

For each start distance, `--episodes` seeded episodes of `still` against `still` (both hold the
zero action: the upright reference pose) and of `random` against `random`, up to `--steps` env
steps each (hits do not end an episode here: ``hits_to_win`` is set out of reach, the knockdown
rule stays on). Reports hits per episode (both fighters' together) and the share of episodes
with any hit. A start is out of reach when fighters that hold still land fewer than 0.15 hits
per episode: their blades cannot touch the other body without a step. Prints a table and, with
``--out FILE.json``, writes the figures.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from arena.env import swordfight_v0


def hits_per_episode(distance: float, policy: str, episodes: int, steps: int) -> list[int]:
    """Hits (both fighters) in each of `episodes` seeded episodes at `distance`."""
    env = swordfight_v0.parallel_env(start_distance=distance, max_steps=steps, hits_to_win=10**6)
    rng = np.random.default_rng(0)
    out = []
    for ep in range(episodes):
        env.reset(seed=ep)
        hits = 0
        while env.agents:
            if policy == "still":
                actions = {a: np.zeros(21, np.float32) for a in env.agents}
            else:
                actions = {a: rng.uniform(-1, 1, 21).astype(np.float32) for a in env.agents}
            _, _, _, _, infos = env.step(actions)
            hits += sum(e["type"] == "hit" for e in next(iter(infos.values()))["events"])
        out.append(hits)
    env.close()
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--distances", default="1.5,2.0,2.5,3.0")
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    rows = []
    print(f"{'start m':>8} {'policy':>7} {'hits/episode':>13} {'episodes with a hit':>20}")
    for d in (float(x) for x in args.distances.split(",")):
        for policy in ("still", "random"):
            hits = hits_per_episode(d, policy, args.episodes, args.steps)
            row = {
                "start_distance": d,
                "policy": policy,
                "episodes": args.episodes,
                "steps": args.steps,
                "hits_per_episode": float(np.mean(hits)),
                "share_with_hit": float(np.mean([h > 0 for h in hits])),
            }
            rows.append(row)
            print(
                f"{d:>8.2f} {policy:>7} {row['hits_per_episode']:>13.3f}"
                f" {row['share_with_hit']:>20.2f}"
            )
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
