"""Learning evidence on the swordfight env: a fixed CPU budget of self-play, then evaluation.

    python benchmarks/selfplay_learning.py ppo --cpu-minutes 30 --out runs/bench_ppo

Trains `ALGO` by self-play (the default pool, curriculum and evaluation of `arena train`) until
the process has used ``--cpu-minutes`` of CPU time, then reports:

- standing: the fraction of the learner's steps with its head above 1 m, in the first and the
  last 10% of training (from RUN_DIR/metrics.jsonl),
- games against `random` (``--games``, colours alternating, full 1000-step matches): wins, draws,
  losses and the win rate (draws count half); the target is a win rate >= 0.8,
- the learner's Elo from the evaluation games during training.

Figures go to stdout and RUN_DIR/learning.json; curves are in RUN_DIR/metrics.jsonl and
RUN_DIR/metrics.rrd.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from arena.evaluation import evaluate_checkpoint
from arena.train import Trainer, load_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("algo")
    parser.add_argument("--cpu-minutes", type=float, default=30.0)
    parser.add_argument("--out", required=True)
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--games", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", action="append", default=[], help="config override key=value")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = load_config(
        args.algo, None, args.set, steps=10**9, num_envs=args.num_envs, seed=args.seed
    )
    trainer = Trainer(cfg, args.out)
    budget = args.cpu_minutes * 60
    start_cpu, start_wall = time.process_time(), time.perf_counter()

    def progress(m: dict[str, float]) -> bool:
        used = time.process_time() - start_cpu
        print(
            f"steps {m['steps']:>9.0f}  cpu {used / 60:5.1f} min  "
            f"ep {m.get('train/episode_length', float('nan')):6.1f}  "
            f"down {m.get('selfplay/knocked_down', float('nan')):.2f}  "
            f"standing {m.get('selfplay/standing', float('nan')):.2f}  "
            f"win {m.get('selfplay/win_rate', float('nan')):.2f}  "
            f"elo {m.get('elo/learner', 0):.0f}",
            flush=True,
        )
        return used >= budget

    summary = trainer.fit(progress)
    wall = time.perf_counter() - start_wall
    rows = [json.loads(x) for x in trainer.run.metrics.read_text().splitlines()]
    stand = [r["selfplay/standing"] for r in rows if r.get("selfplay/standing") is not None]
    k = max(1, len(stand) // 10)
    report = {
        "algo": args.algo,
        "steps": summary["steps"],
        "cpu_minutes": (time.process_time() - start_cpu) / 60,
        "wall_minutes": wall / 60,
        "standing_first_10pct": float(np.mean(stand[:k])),
        "standing_last_10pct": float(np.mean(stand[-k:])),
        "elo": summary["elo"],
        "vs_random": evaluate_checkpoint(
            summary["checkpoint"], opponent="random", episodes=args.games, seed=args.seed + 1
        ),
    }
    (trainer.run.root / "learning.json").write_text(json.dumps(report, indent=1))
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
