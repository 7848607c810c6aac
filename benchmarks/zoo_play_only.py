"""Make a zoo's champions play-only checkpoints, in place, after checking that each plays as before.

    python benchmarks/zoo_play_only.py                  # the package's zoo (arena/zoo/)
    python benchmarks/zoo_play_only.py --zoo DIR --games 4

`benchmarks/build_zoo.py` ships play-only copies (`agents.checkpoint.export_play_only`: no
optimiser states, schedulers or sampling generators); this converts champions shipped before it
did. For each champion of the manifest whose file is a full checkpoint: write its play-only
export beside it, then play ``--games`` greedy and ``--games`` exploring games of up to
``--max-steps`` steps against `random` and against `still` in the env it trained in (the
manifest's ``env_config``),
the full and the play-only agent acting side by side on every observation of the game (torch
seeded alike before each pair of calls); one differing action stops the script and leaves the
file as it was. Only then the export replaces the file. The manifest is not touched: the file
keeps the full checkpoint's steps and metadata, and its figures still hold, since the policy is
the same. Prints each file's size before and after.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.base import Policy
from agents.checkpoint import export_play_only, load, read
from arena import zoo
from arena.env import ENTRY_POINT
from matches.match import Entrant, EnvSpec, load_policy, play_match


class Twin(Policy):
    """Acts as `full`, after checking that `play` gives the same actions on the same input."""

    def __init__(self, full: Policy, play: Policy, seed: int):
        self.full, self.play = full, play
        self.observation_space, self.action_space = full.observation_space, full.action_space
        self.rng = np.random.default_rng(seed)
        self.steps = 0

    def initial_state(self, batch_size: int) -> Any:
        return self.full.initial_state(batch_size), self.play.initial_state(batch_size)

    def act(self, obs, state=None, *, reward=None, explore=False):
        a, b = state if state is not None else (None, None)
        seed = int(self.rng.integers(2**31))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            x, a = self.full.act(obs, a, reward=reward, explore=explore)
            torch.manual_seed(seed)
            y, b = self.play.act(obs, b, reward=reward, explore=explore)
        if not np.array_equal(x, y):
            raise SystemExit(
                f"the play-only export acts differently at step {self.steps} "
                f"(explore={explore}): max |diff| {np.abs(x - y).max():.3g}"
            )
        self.steps += 1
        return x, (a, b)


def check_same_play(
    champion: zoo.Champion, full: Path, play: Path, games: int, max_steps: int
) -> int:
    """Play `games` greedy and `games` exploring games against `random` and `still` with both
    checkpoints side by side; return the steps compared (SystemExit at the first differing
    action)."""
    env_config = dict(champion.env_config)
    spec = EnvSpec(ENTRY_POINT, env_config)
    env = spec.make()
    try:
        obs_space, act_space = env.observation_space("red"), env.action_space("red")
    finally:
        env.close()
    twin = Twin(
        load(full, observation_space=obs_space, device="cpu").policy(),
        load(play, observation_space=obs_space, device="cpu").policy(),
        seed=0,
    )
    for opponent in ("random", "still"):
        for explore in (False, True):
            for game in range(games):
                opp = load_policy(Entrant.parse(opponent), obs_space, act_space, seed=game)
                play_match(spec, twin, opp, seed=game, max_steps=max_steps, explore=explore)
    return twin.steps


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--zoo", default=str(zoo.folder()), help="the zoo folder to convert")
    parser.add_argument("--games", type=int, default=2, help="games per mode (greedy, explore)")
    parser.add_argument("--max-steps", type=int, default=300, help="env steps per game")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    where = Path(args.zoo)
    total = [0, 0]
    for champion in zoo.champions(where):
        path = champion.path
        before = path.stat().st_size
        if read(path).get("play_only"):
            print(f"{champion.ref}: {path.name} is play-only already ({before:,} bytes)")
            total = [total[0] + before, total[1] + before]
            continue
        tmp = path.with_name(f".{path.name}.play-only")
        try:
            export_play_only(path, tmp)
            steps = check_same_play(champion, path, tmp, args.games, args.max_steps)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        after = path.stat().st_size
        total = [total[0] + before, total[1] + after]
        left_out = ", ".join(read(path)["left_out"])
        print(
            f"{champion.ref}: {path.name} {before:,} -> {after:,} bytes (left out {left_out}); "
            f"{steps} steps acted alike"
        )
    print(f"zoo: {total[0]:,} -> {total[1]:,} bytes")


if __name__ == "__main__":
    main()
