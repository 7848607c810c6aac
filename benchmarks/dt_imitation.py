"""Does a Decision Transformer imitate its teacher? Games of a DT checkpoint against `still`, with
the teacher's greedy action computed on the DT's own observations at every step.

    python benchmarks/dt_imitation.py /tmp/zoo_dt/dt.pt [--teacher zoo:ppo] [--games 4]
        [--targets 5.06,6.3,8.95]

For each target return (default: the checkpoint's own), `--games` games against `still` from
the env's defaults (seeds ``--seed``, ``--seed + 1``, ...). Prints, per game, how it ended and
the RMS difference between the DT's and the teacher's actions (over the 21 actuators) averaged
over step ranges: where the two part, imitation broke.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from agents.checkpoint import load
from arena import zoo
from arena.env import ENTRY_POINT
from matches.match import Entrant, EnvSpec, load_policy, play_match

BINS = ((0, 20), (20, 50), (50, 70), (70, 90), (90, 200), (200, 1000))  #: step ranges


class Shadowed:
    """A policy that acts as `learner` and records how far that is from `teacher`'s action on
    the same observation (``gaps``: one RMS difference per step)."""

    def __init__(self, learner, teacher):
        self.learner, self.teacher = learner, teacher
        self.observation_space, self.action_space = learner.observation_space, learner.action_space
        self.gaps: list[float] = []
        self._teacher_state = None

    def initial_state(self, batch_size: int):
        self._teacher_state = self.teacher.initial_state(batch_size)
        return self.learner.initial_state(batch_size)

    def act(self, obs, state=None, *, reward=None, explore=False):
        action, state = self.learner.act(obs, state, reward=reward, explore=explore)
        taught, self._teacher_state = self.teacher.act(obs, self._teacher_state, reward=reward)
        self.gaps.append(float(np.sqrt(np.mean((action - taught) ** 2))))
        return action, state


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", help="a DT checkpoint (or zoo:NAME)")
    parser.add_argument("--teacher", default="zoo:ppo", help="checkpoint or zoo:NAME")
    parser.add_argument("--games", type=int, default=4)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--targets", help="comma-separated target returns")
    args = parser.parse_args()
    torch.set_num_threads(1)
    spec = EnvSpec(ENTRY_POINT, {})
    env = spec.make()
    obs_space, act_space = env.observation_space("red"), env.action_space("red")
    env.close()
    dt = load(zoo.resolve(args.checkpoint), observation_space=obs_space, device="cpu")
    teacher = load(zoo.resolve(args.teacher), observation_space=obs_space, device="cpu").policy()
    still = load_policy(Entrant.parse("still"), obs_space, act_space, seed=0)
    targets = [float(t) for t in args.targets.split(",")] if args.targets else [None]
    for target in targets:
        print(f"target return {target if target is not None else 'of the checkpoint'}:")
        for g in range(args.games):
            learner = Shadowed(dt.policy(target_return=target), teacher)
            r = play_match(spec, learner, still, seed=args.seed + g, names=("dt", "still"))
            gaps = np.array(learner.gaps)
            by_step = "  ".join(
                f"{a}-{b}: {gaps[a:b].mean():.3f}" for a, b in BINS if len(gaps) > a
            )
            print(
                f"  seed {args.seed + g}: {r.winner or 'draw'} in {r.steps} steps "
                f"({r.end_reason}, hits {r.hits}); |dt - teacher| by step {by_step}",
                flush=True,
            )


if __name__ == "__main__":
    main()
