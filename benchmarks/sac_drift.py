"""Why SAC's actor leaves the upright pose: its greedy action over its first gradient steps.

    python benchmarks/sac_drift.py                     # the zoo recipe's SAC without action_l2
    python benchmarks/sac_drift.py --action-l2 30      # with TD3+BC's term toward the zero action
    python benchmarks/sac_drift.py --frozen-actor      # the critic alone learns

A SAC agent with the zoo recipe's start (`benchmarks/build_zoo.py`: output layer scaled by
``actor_init``, ``init_std`` 0.012, warm-up on its own policy, alpha 1e-3, actor learning rate
3e-5, half an update per env step) fights `still` from 1.5 m in 8 matches
(`arena.training.selfplay.SelfPlayEnv`, the env's defaults otherwise). After each batch of 512
env steps it prints the mean and largest |greedy
action| (the zero action is the upright pose), the actor's mean pre-tanh std, the norm of the
shared encoder's features, on 8 fixed first observations of matches of their own, and the
batch's mean episode length and actor loss. Learning starts
once ``--warmup`` steps are stored.
"""

from __future__ import annotations

import argparse
import math

import torch

from agents.sac import SACAgent, SACConfig
from agents.training import train
from arena.env.core import SwordfightConfig
from arena.training.selfplay import OpponentPool, SelfPlayEnv


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--action-l2", type=float, default=0.0)
    parser.add_argument("--actor-lr", type=float, default=3e-5)
    parser.add_argument("--frozen-actor", action="store_true", help="actor learning rate 0")
    parser.add_argument("--warmup", type=int, default=4096)
    parser.add_argument("--steps", type=int, default=10_240)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    config = SACConfig(
        actor_init=0.003,
        warmup_uniform=False,
        warmup_steps=args.warmup,
        utd_ratio=0.5,
        backup_entropy=False,
        init_std=0.012,
        target_entropy=-63,
        alpha_init=0.001,
        actor_lr=args.actor_lr,
        action_l2=args.action_l2,
    )
    env = SelfPlayEnv(
        8,
        OpponentPool(None, fixed="still"),
        latest=lambda: None,
        seed=args.seed,
        config=SwordfightConfig(start_distance=1.5),
    )
    agent = SACAgent(env.observation_space, env.action_space, config, device="cpu", seed=args.seed)
    if args.frozen_actor:
        for group in agent.actor_optim.param_groups:
            group["lr"] = 0.0
    greedy = agent.collector_policy(explore=False)
    # Probe observations from a match of their own (resetting the training env would cut its
    # episodes short).
    probe = SelfPlayEnv(
        8,
        OpponentPool(None, fixed="still"),
        latest=lambda: None,
        seed=args.seed + 1,
        config=SwordfightConfig(start_distance=1.5),
    ).reset()
    print("env steps  updates  mean|a|  max|a|  std     |features|  episode  actor loss")

    def report(m: dict[str, float]) -> None:
        with torch.no_grad():
            action = greedy(probe.clone())["action"]
            _, scale = agent.loss_module.actor(probe["observation"])
            features = agent.loss_module.encoder(probe["observation"])
        length = m.get("train/episode_length", math.nan)
        print(
            f"{m['frames']:>9,.0f}  {agent.updates:>7}  {action.abs().mean():7.3f}  "
            f"{action.abs().max():6.3f}  {scale.mean():.4f}  {features.norm(dim=-1).mean():10.2f}"
            f"  {length:7.0f}  {m.get('loss/actor', math.nan):10.4f}",
            flush=True,
        )

    train(
        agent, env, total_frames=args.steps, frames_per_batch=512, seed=args.seed, callback=report
    )


if __name__ == "__main__":
    main()
