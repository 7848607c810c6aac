"""Why bouts are short: how long a fighter stays up when its servo targets are disturbed a little.

    python benchmarks/balance.py [--episodes 20] [--steps 1000] [--out FILE.json]

Red holds the zero action (the upright reference pose) plus a disturbance, blue holds the zero
action, from the default out-of-reach start; nothing else touches red. Each row plays
`--episodes` seeded episodes and reports the share in which red was knocked down (head below the
env's ``knockdown_height``) and the mean number of env steps red stayed up (capped at `--steps`).

Disturbances, in action units (an action of 0.05 turns a knee 8 degrees, a hip 5.5):
- ``none``: the zero action itself;
- ``fixed STD``: one pose offset drawn per episode from N(0, STD) and held, as a policy whose
  mean is a little off neutral would;
- ``noise STD``: fresh N(0, STD) every step, the Gaussian exploration of an on-policy learner
  (PPO's self-play default is std exp(-3) = 0.05);
- ``smoothed STD``: the same noise through a first-order low-pass on the servo targets
  (``target = 0.8 * target + 0.2 * action``), what a smoothing env option would do.

Prints a table and, with ``--out``, writes the rows as JSON.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from arena.env import swordfight_v0
from arena.env.core import NU

CASES = [
    ("none", 0.0),
    ("fixed", 0.02),
    ("fixed", 0.05),
    ("noise", 0.01),
    ("noise", 0.02),
    ("noise", 0.05),
    ("smoothed", 0.05),
]
SMOOTHING = 0.8


def stand(kind: str, std: float, episodes: int, steps: int) -> tuple[list[bool], list[int]]:
    """Per episode: whether red went down, and how many steps it stayed up."""
    env = swordfight_v0.parallel_env(max_steps=steps, hits_to_win=10**6)
    downs, ups = [], []
    for ep in range(episodes):
        env.reset(seed=ep)
        rng = np.random.default_rng(ep)
        red, blue = env.agents
        offset = rng.normal(0.0, std, NU) if kind == "fixed" else np.zeros(NU)
        target = np.zeros(NU)
        down, t = False, 0
        while env.agents:
            if kind in ("noise", "smoothed"):
                x = rng.normal(0.0, std, NU)
                target = SMOOTHING * target + (1 - SMOOTHING) * x if kind == "smoothed" else x
            else:
                target = offset
            actions = {
                red: np.clip(target, -1, 1).astype(np.float32),
                blue: np.zeros(NU, np.float32),
            }
            _, _, _, _, infos = env.step(actions)
            t += 1
            down = bool(infos[red]["down"])
            if down:
                break
        downs.append(down)
        ups.append(t)
    env.close()
    return downs, ups


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    rows = []
    print(f"{'disturbance':>16} {'knocked down':>13} {'mean steps up':>14}")
    for kind, std in CASES:
        downs, ups = stand(kind, std, args.episodes, args.steps)
        row = {
            "disturbance": kind,
            "std": std,
            "episodes": args.episodes,
            "steps": args.steps,
            "knocked_down": float(np.mean(downs)),
            "mean_steps_up": float(np.mean(ups)),
        }
        rows.append(row)
        label = kind if kind == "none" else f"{kind} {std:g}"
        print(f"{label:>16} {row['knocked_down']:>13.2f} {row['mean_steps_up']:>14.1f}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
