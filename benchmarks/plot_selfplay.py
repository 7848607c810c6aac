"""Curves of self-play runs (from their metrics.jsonl): episode length, knocked-down fraction,
win rate, score against `still` in the evaluation games and Elo against env steps.

    python benchmarks/plot_selfplay.py RUN_DIR [RUN_DIR ...] --to benchmarks/results/selfplay.png

(`arena plot RUN_DIR... --metric NAME --smooth 20` draws any of these with the same smoothing,
runs of one configuration grouped into a mean with a band.)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from arena.training.curves import read_metrics, rolling_mean  # noqa: E402

SMOOTH = 20  #: batches in the moving average of the training curves
PANELS = (
    ("train/episode_length", "episode length (steps)"),
    ("selfplay/knocked_down", "learner knocked down (fraction of episodes)"),
    ("selfplay/win_rate", "win rate in training"),
    ("eval/score_vs_still", "score vs still (evaluation games)"),
    ("elo/learner", "Elo (evaluation games)"),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--to", required=True)
    args = parser.parse_args()
    fig, axes = plt.subplots(1, len(PANELS), figsize=(5 * len(PANELS), 3.6))
    for run in args.runs:
        rows = [r for r in read_metrics(run) if "steps" in r]
        label = Path(run).name
        steps = np.array([r["steps"] for r in rows], float)
        for ax, (key, title) in zip(axes, PANELS, strict=True):
            y = np.array([r.get(key, np.nan) for r in rows], float)
            if key.startswith("eval/"):  # a few games now and then: the points themselves
                seen = np.isfinite(y)
                ax.plot(steps[seen], y[seen], marker="o", label=label)
            else:
                ax.plot(steps, rolling_mean(y, SMOOTH), label=label)
            ax.set_title(title, fontsize=10)
            ax.set_xlabel("env steps")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(args.to, dpi=90)
    print(f"wrote {args.to}")


if __name__ == "__main__":
    main()
