"""Self-play training throughput: env steps/s inside the training loop vs the env on its own.

    python benchmarks/train_speed.py [--algos ppo,sac] [--frames 8192] [--num-envs 16]
    python benchmarks/train_speed.py --update [--rounds 5]

For each algorithm, measured back to back in one run, interleaved over ``--rounds`` rounds with
the best of each kept (wall time; run it on a quiet machine):

- env alone: `SelfPlayEnv` stepped in this process with random learner actions and the learner
  (a fresh agent of that algorithm) as the opponent, i.e. the same env work training does;
- training on 1 core: `arena.training.trainer.Trainer` with the env in this process (``workers=0``);
- training on 2 cores: one collector process steps the matches while this one learns
  (``workers=1``; ``--workers 0,1,2`` also measures two collector processes).

Prints steps/s and the ratio training / env alone (target >= 0.6 for PPO). Evaluation games and
snapshots are switched off so the loop measured is collection + learning.

``--update`` times one SAC gradient step instead (batch 256, default nets, the swordfight env's
spaces, a replay of random transitions), for each network layout alternately in this process
(``shared_encoder`` True, the default, and False, the older one), and prints the best ms per
step of each, their ratio, and the env steps/s that the step alone allows at 0.25 updates per
env step.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import torch

import agents
from arena.training.config import load_config
from arena.training.selfplay import OpponentPool, SelfPlayEnv
from arena.training.trainer import Trainer

AGENT_SETTINGS = {
    "ppo": ["frames_per_batch=2048"],
    "sac": ["frames_per_batch=256", "agent.warmup_steps=1024", "agent.utd_ratio=0.25"],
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


def update_times(rounds: int, steps: int = 10) -> dict[str, float]:
    """Best seconds per SAC gradient step of each layout, timed alternately."""
    from tensordict import TensorDict

    from arena.env.core import SwordfightConfig
    from arena.env.swordfight_v0 import observation_space

    obs_space, act_space = observation_space(SwordfightConfig()), SelfPlayEnv.ACTION_SPACE
    n, gen = 4096, torch.Generator().manual_seed(0)

    def obs() -> TensorDict:
        shape = obs_space["vision"].shape
        vision = torch.randint(0, 256, (n, *shape), dtype=torch.uint8, generator=gen)
        proprio = torch.randn(n, *obs_space["proprio"].shape, generator=gen)
        return TensorDict(vision=vision, proprio=proprio, batch_size=[n])

    flag = torch.zeros(n, 1, dtype=torch.bool)
    batch = TensorDict(
        {
            "observation": obs(),
            "action": torch.rand(n, *act_space.shape, generator=gen) * 2 - 1,
            ("next", "observation"): obs(),
            ("next", "reward"): torch.randn(n, 1, generator=gen),
            ("next", "done"): flag,
            ("next", "terminated"): flag,
        },
        batch_size=[n],
    )
    layouts = {"shared": True, "separate": False}
    learners = {}
    for name, shared in layouts.items():
        config = agents.registry.factory("sac").config_class(
            shared_encoder=shared, warmup_steps=10**9, buffer_size=3 * n
        )
        learners[name] = agents.make("sac", obs_space, act_space, config=config, device="cpu")
        learners[name].update(batch)  # fills the replay, takes no step
    best = dict.fromkeys(layouts, float("inf"))
    for _ in range(rounds):
        for name, agent in learners.items():
            agent._gradient_step(agent.replay.sample())  # warm
            t = time.perf_counter()
            for _ in range(steps):
                agent._gradient_step(agent.replay.sample())
            best[name] = min(best[name], (time.perf_counter() - t) / steps)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algos", default="ppo,sac")
    parser.add_argument("--frames", type=int, default=16384)
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--workers", default="0,1", help="collector processes to measure")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds; best kept")
    parser.add_argument("--update", action="store_true", help="time SAC's gradient step only")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.update:
        best = update_times(args.rounds)
        for name, seconds in best.items():
            print(f"sac {name:8s} {seconds * 1e3:7.1f} ms/update  <= {4 / seconds:5.0f} steps/s")
        print(f"separate / shared: {best['separate'] / best['shared']:.2f}")
        return
    workers = [int(w) for w in args.workers.split(",")]
    print(
        f"{'algo':6s} {'env alone':>10s}"
        + "".join(f" {f'workers={w}':>10s} {'ratio':>6s}" for w in workers)
    )
    for algo in args.algos.split(","):
        # Shared machines are noisy: interleave the measurements and keep each one's best round.
        env_rate, rates = 0.0, dict.fromkeys(workers, 0.0)
        for _ in range(args.rounds):
            env_rate = max(env_rate, env_alone(algo, args.num_envs, args.frames // 2))
            for w in workers:
                rates[w] = max(rates[w], training(algo, args.num_envs, args.frames, workers=w))
        line = f"{algo:6s} {env_rate:10.0f}"
        for w in workers:
            line += f" {rates[w]:10.0f} {rates[w] / env_rate:6.2f}"
        print(line, flush=True)


if __name__ == "__main__":
    main()
