"""Where the PettingZoo face's time goes beyond the physics-plus-cameras bound (issue 11).

    python benchmarks/env_overhead.py [--steps 400] [--rounds 8]

The same episode as `benchmarks/env_speed.py` (seed 0, its action sequence, no knockdown), in
thread CPU time on one core, each path's best and median round:

- per env step: the bound, the PettingZoo face, `SwordfightCore.step` alone (the face without
  its dicts) and `SwordfightCore.observe` alone (both cameras and the proprioception, on a state
  that does not move);
- the MuJoCo calls' own time per env step (``mj_step2``, ``mj_step``, ``mj_step1``, timed one by
  one) inside `SwordfightCore.step`, in a bare loop of the same calls, and in that loop with the
  observation between steps. The calls and their inputs are the same in all three, so what
  differs is what the rest of a step leaves in the CPU's caches.
"""

from __future__ import annotations

import argparse
import json
import time
import types
from collections.abc import Callable

import mujoco
import numpy as np
from env_speed import SEED, actions, bound, pettingzoo  # this folder (run as a script)

import arena.env.core as core_module
from arena import swordfight_v0


def _env() -> swordfight_v0.SwordfightParallelEnv:
    return swordfight_v0.parallel_env(max_steps=10**9, hits_to_win=10**6, knockdown_height=0.0)


def core_step(acts: np.ndarray) -> Callable[[], int]:
    env, batch = _env(), acts[:, None].astype(np.float64)  # (T, 1, 2, 21)

    def run() -> int:
        env.reset(seed=SEED)
        for a in batch:
            env.core.step(a)
        return len(acts)

    return run


def observe(acts: np.ndarray) -> Callable[[], int]:
    env = _env()

    def run() -> int:
        env.reset(seed=SEED)
        for _ in range(len(acts)):
            env.core.observe()
        return len(acts)

    return run


class _TimedMuJoCo(types.SimpleNamespace):
    """The `mujoco` module with its three stepping calls timed (thread CPU ns, summed)."""

    def __init__(self) -> None:
        super().__init__(**{k: getattr(mujoco, k) for k in dir(mujoco) if not k.startswith("__")})
        self.ns = 0
        for name in ("mj_step", "mj_step1", "mj_step2"):
            setattr(self, name, self._timed(getattr(mujoco, name)))

    def _timed(self, call):
        def run(*args, **kwargs):
            t = time.thread_time_ns()
            call(*args, **kwargs)
            self.ns += time.thread_time_ns() - t

        return run


def physics_time(acts: np.ndarray, rounds: int) -> dict[str, list[float]]:
    """Microseconds per env step in the MuJoCo calls: inside `SwordfightCore.step`, in a bare
    loop of the same calls, and in that loop with `observe` between steps."""
    env, timed = _env(), _TimedMuJoCo()
    m, layout, skip = env.model, env.core.layout, env.frame_skip
    ctrl = env.core.action_to_ctrl(acts.astype(np.float64))
    batch = acts[:, None].astype(np.float64)
    out: dict[str, list[float]] = {"in the env's step": [], "bare loop": [], "bare + observe": []}
    core_module.mujoco = timed  # the env module's name for mujoco, for this process only
    try:
        for _ in range(rounds):
            env.reset(seed=SEED)
            timed.ns = 0
            for a in batch:
                env.core.step(a)
            out["in the env's step"].append(timed.ns / len(acts) / 1e3)
            for key, with_obs in (("bare loop", False), ("bare + observe", True)):
                env.reset(seed=SEED)
                d, timed.ns = env.data, 0
                for t in range(len(acts)):
                    d.ctrl[layout.actuator] = ctrl[t]
                    timed.mj_step2(m, d)
                    timed.mj_step(m, d, nstep=skip - 1)
                    timed.mj_step1(m, d)
                    if with_obs:
                        env.core.observe()
                out[key].append(timed.ns / len(acts) / 1e3)
    finally:
        core_module.mujoco = mujoco
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400, help="env steps per episode")
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--out", help="write the figures as JSON here")
    args = parser.parse_args()
    acts = actions(args.steps)
    paths = {
        "bound": bound(acts),
        "pettingzoo": pettingzoo(acts),
        "core.step": core_step(acts),
        "core.observe": observe(acts),
    }
    per_step: dict[str, list[float]] = {k: [] for k in paths}
    for _ in range(args.rounds):  # interleaved
        for name, run in paths.items():
            t = time.thread_time()
            steps = run()
            per_step[name].append((time.thread_time() - t) / steps * 1e6)
    physics = physics_time(acts, args.rounds)
    result = {}
    for title, table in (("us per env step", per_step), ("MuJoCo calls, us per env step", physics)):
        print(title)
        for name, v in table.items():
            best, median = min(v), float(np.median(v))
            print(f"  {name:20s} best {best:6.1f}  median {median:6.1f}")
            result[f"{title}: {name}"] = {"best": best, "median": median}
    bound_best = result["us per env step: bound"]["best"]
    face_best = result["us per env step: pettingzoo"]["best"]
    print(f"PettingZoo face: {bound_best / face_best:.2f} of the bound (best rounds)")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"steps": args.steps, "rounds": args.rounds, **result}, f, indent=1)


if __name__ == "__main__":
    main()
