"""Learning evidence on the swordfight env: a fixed time budget of self-play, then evaluation.

    python benchmarks/selfplay_learning.py ppo --minutes 20 --out runs/bench_ppo

Trains `ALGO` by self-play (the defaults of `arena train`: pool, curriculum, evaluation, and one
collector process on a 2-core machine) for ``--minutes`` of wall time on this machine, then
reports:

- time on feet during training: the mean episode length and the fraction of finished episodes
  in which the learner was knocked down, over the first and the last 10% of the batches
  (RUN_DIR/metrics.jsonl); in self-play the episode ends when either fighter falls,
- games (``--games``, colours alternating, full 1000-step limit) of the final checkpoint and of
  the untrained one (RUN_DIR/initial.pt, the same seed) against `random` and against `still`:
  win rate (draws half; the target against `random` is >= 0.8), hits, how games ended, and the
  mean game length; and against `still` once more with the actions sampled as in training.
  Against `still`, which stands and never attacks, the game length is how long the learner stays
  up (or how fast it knocks `still` down); greedy, both checkpoints stand about as well as
  `still` itself, so the sampled games are the ones that show what training changed,
- for reference, `still` against `random`: under the knockdown rule a fighter that merely stays
  upright beats `random`, which falls within a second,
- the learner's Elo from the evaluation games during training.

Figures go to stdout and RUN_DIR/learning.json; curves are in RUN_DIR/metrics.jsonl and
RUN_DIR/metrics.rrd.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import agents
from arena.env import ENTRY_POINT
from arena.training.config import load_config, resume_config
from arena.training.evaluation import evaluate_checkpoint
from arena.training.trainer import Trainer


def _first_last(rows: list[dict], key: str) -> tuple[float, float]:
    values = [r[key] for r in rows if r.get(key) is not None and np.isfinite(r[key])]
    k = max(1, len(values) // 10)
    return float(np.mean(values[:k])), float(np.mean(values[-k:]))


def _games(checkpoint: str, games: int, seed: int, env: dict) -> dict[str, dict]:
    out = {
        opp: evaluate_checkpoint(
            checkpoint, opponent=opp, episodes=games, seed=seed, env_config=env
        )
        for opp in ("random", "still")
    }
    # With the actions sampled as in training, the game length against `still` is how long the
    # policy stays up under its own exploration noise.
    out["still_sampled"] = evaluate_checkpoint(
        checkpoint, opponent="still", episodes=games, seed=seed, explore=True, env_config=env
    )
    return out


def _evaluate(run_dir: Path, games: int, seed: int) -> dict[str, dict]:
    """Games in the env the run trained in (its config's ``env`` table)."""
    env = resume_config(run_dir, []).env
    return {
        "final": _games(str(run_dir / "checkpoints" / "latest.pt"), games, seed, env),
        "untrained": _games(str(run_dir / "initial.pt"), games, seed, env),
        "reference": _still_vs_random(games, seed, env),
    }


def _still_vs_random(games: int, seed: int, env: dict) -> dict:
    from matches.match import Entrant, EnvSpec, load_policy, play_match

    spec = EnvSpec(ENTRY_POINT, env)
    probe = spec.make()
    spaces = probe.observation_space("red"), probe.action_space("red")
    probe.close()
    still = load_policy(Entrant.parse("still"), *spaces, seed=seed)
    rnd = load_policy(Entrant.parse("random"), *spaces, seed=seed)
    wins = 0.0
    for g in range(games):
        r = play_match(spec, still, rnd, seed=seed + g, a_colour=("red", "blue")[g % 2])
        wins += r.score_a
    return {"games": games, "still_win_rate": wins / games}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("algo")
    parser.add_argument("--minutes", type=float, default=20.0, help="wall-clock training budget")
    parser.add_argument("--out", default=None, help="run directory (default: a temp dir)")
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--games", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", action="append", default=[], help="config override key=value")
    parser.add_argument(
        "--eval-only", action="store_true", help="re-run the games of a finished --out run"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.eval_only:
        if not args.out:
            parser.error("--eval-only needs --out RUN_DIR")
        path = Path(args.out) / "learning.json"
        report = {
            **json.loads(path.read_text()),
            **_evaluate(Path(args.out), args.games, args.seed + 1),
        }
        path.write_text(json.dumps(report, indent=1))
        print(json.dumps(report, indent=1))
        return
    out = args.out or tempfile.mkdtemp(prefix=f"selfplay_{args.algo}_")
    cfg = load_config(
        args.algo, None, args.set, steps=10**9, num_envs=args.num_envs, seed=args.seed
    )
    trainer = Trainer(cfg, out)
    agents.save(trainer.agent, Path(out) / "initial.pt")
    budget = args.minutes * 60
    start = time.perf_counter()

    def progress(m: dict[str, float]) -> bool:
        used = time.perf_counter() - start
        print(
            f"steps {m['steps']:>9.0f}  {used / 60:5.1f} min  "
            f"episode {m.get('train/episode_length', float('nan')):6.1f}  "
            f"down {m.get('selfplay/knocked_down', float('nan')):.2f}  "
            f"win {m.get('selfplay/win_rate', float('nan')):.2f}  "
            f"elo {m.get('elo/learner', 0):.0f}",
            flush=True,
        )
        return used >= budget

    summary = trainer.fit(progress)
    wall = time.perf_counter() - start
    rows = [json.loads(x) for x in trainer.run.metrics.read_text().splitlines()]
    report = {
        "algo": args.algo,
        "steps": summary["steps"],
        "wall_minutes": wall / 60,
        "workers": trainer.workers,
        "episode_length_first_last_10pct": _first_last(rows, "train/episode_length"),
        "knocked_down_first_last_10pct": _first_last(rows, "selfplay/knocked_down"),
        "standing_first_last_10pct": _first_last(rows, "selfplay/standing"),
        "elo": summary["elo"],
        **_evaluate(trainer.run.root, args.games, args.seed + 1),
    }
    (trainer.run.root / "learning.json").write_text(json.dumps(report, indent=1))
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
