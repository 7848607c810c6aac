"""Self-play training throughput: env steps/s inside the training loop vs the env on its own.

    python benchmarks/train_speed.py [--algos ppo,sac] [--frames 8192] [--num-envs 16]

For each algorithm, measured back to back in one run (wall time; run it on a quiet machine):

- env alone: `SelfPlayEnv` stepped in this process with random learner actions and the learner
  (a fresh agent of that algorithm) as the opponent, i.e. the same env work training does;
- training on 1 core: `arena.train.Trainer` with the env in this process (``workers=0``);
- training on 2 cores: the matches split over 2 env worker processes (``workers=2``).

Prints steps/s and the ratio training / env alone (target >= 0.6 for PPO). Evaluation games and
snapshots are switched off so the loop measured is collection + learning.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import torch

import agents
from arena.selfplay import OpponentPool, SelfPlayEnv
from arena.train import Trainer, load_config

AGENT_SETTINGS = {
    "ppo": ["frames_per_batch=2048"],
    "sac": ["frames_per_batch=256", "agent.warmup_steps=1024", "agent.utd_ratio=0.5"],
    "ddpg": ["frames_per_batch=256", "agent.warmup_steps=1024", "agent.utd_ratio=0.5"],
}


def env_alone(algo: str, num_envs: int, frames: int) -> float:
    pool = OpponentPool(tempfile.mkdtemp(), fixed=None)
    env = SelfPlayEnv(num_envs, pool, latest=lambda: policy)
    agent = agents.make(algo, env.observation_space, env.action_space, device="cpu")
    policy = agent.policy()
    td = env.reset()
    steps = frames // num_envs
    t = time.perf_counter()
    for _ in range(steps):
        td["action"] = env.action_spec.rand()
        td = env.step_and_maybe_reset(td)[1]
    return steps * num_envs / (time.perf_counter() - t)


def training(algo: str, num_envs: int, frames: int, workers: int) -> float:
    overrides = [
        *AGENT_SETTINGS.get(algo, []),
        "eval.every=0",
        "pool.snapshot_every=100000000",
        "checkpoint_every=100000000",
    ]
    cfg = load_config(
        algo, None, overrides, steps=frames, num_envs=num_envs, workers=workers, device="cpu"
    )
    trainer = Trainer(cfg, tempfile.mkdtemp())
    marks: list[tuple[float, float]] = []  # (time, steps) after each batch

    def progress(m: dict[str, float]) -> None:
        marks.append((time.perf_counter(), m["steps"]))

    trainer.fit(progress)
    if len(marks) < 3:
        raise SystemExit("--frames too small: need at least 3 batches")
    # From the end of the first batch (process start-up, warm-up) to the end of the last.
    (t0, s0), (t1, s1) = marks[0], marks[-1]
    return (s1 - s0) / (t1 - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algos", default="ppo,sac")
    parser.add_argument("--frames", type=int, default=16384)
    parser.add_argument("--num-envs", type=int, default=16)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(
        f"{'algo':6s} {'env alone':>10s} {'train 1 core':>13s} {'ratio':>6s} "
        f"{'train 2 cores':>14s} {'ratio':>6s}"
    )
    for algo in args.algos.split(","):
        env_rate = env_alone(algo, args.num_envs, args.frames // 2)
        one = training(algo, args.num_envs, args.frames, workers=0)
        two = training(algo, args.num_envs, args.frames, workers=2)
        print(
            f"{algo:6s} {env_rate:10.0f} {one:13.0f} {one / env_rate:6.2f} "
            f"{two:14.0f} {two / env_rate:6.2f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
