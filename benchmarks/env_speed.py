"""Swordfight env throughput, measured side by side in one run.

    python benchmarks/env_speed.py [--steps 400] [--rounds 5]

Every path plays the *same* episode: reset with seed 0, then the same sequence of random actions
(uniform in [-0.5, 0.5]; the knockdown rule off so that the episode never ends), so the physics
costs the same everywhere and the ratios isolate our overhead. Paths run interleaved for
``--rounds`` rounds and each keeps its best round, measured in thread CPU time (this machine is
shared: CPU time is far less noisy than wall time).

Rows (steps/s = env steps of one match, both fighters acting; "x bound" = ratio to the bound):

- bound: raw ``mj_step(frame_skip)`` with the same model and controls, plus the two ray-cast
  head-camera images
- pettingzoo: ``swordfight_v0.parallel_env`` with dict actions, infos and all
- batched N=8 / N=16: ``SwordfightTorchEnv`` (one process, one core), match-steps/s
- torchrl ``PettingZooWrapper`` around our parallel env
- self-play N=16: `arena.training.selfplay.SelfPlayEnv`, the env the trainer steps, with a fresh
  PPO agent's policy as the opponent (its greedy actions on its own observations, not the
  sequence: the physics then differs a little from the bound's), match-steps/s
- camera images/s: ray-cast vs OpenGL (``mujoco.Renderer`` with cheap settings; needs MUJOCO_GL)
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from arena import swordfight_v0  # noqa: E402
from arena.env.cameras import OpenGLCamera, RayCastCamera  # noqa: E402
from arena.env.core import NU  # noqa: E402
from arena.env.torchrl_env import SwordfightTorchEnv  # noqa: E402

SEED = 0


def actions(steps: int) -> np.ndarray:
    """(steps, 2, 21) the action sequence every path plays."""
    return np.random.default_rng(1).uniform(-0.5, 0.5, (steps, 2, NU)).astype(np.float32)


def bound(acts: np.ndarray) -> Callable[[], int]:
    env = swordfight_v0.parallel_env(max_steps=10**9, knockdown_height=0.0)
    m, L = env.model, env.core.layout
    cam = RayCastCamera(m, L, 10, 10)
    geomid, dist = np.empty((2, cam.n), np.int32), np.empty((2, cam.n))
    ctrl = env.core.action_to_ctrl(acts.astype(np.float64))  # (T, 2, 21) servo targets

    def run() -> int:
        env.reset(seed=SEED)
        d = env.data
        for t in range(len(acts)):
            d.ctrl[L.actuator] = ctrl[t]
            mujoco.mj_step(m, d, nstep=env.frame_skip)
            cam.cast(d, 0, geomid[0], dist[0])
            cam.cast(d, 1, geomid[1], dist[1])
            cam.shade(geomid, dist)  # both images
        return len(acts)

    return run


def pettingzoo(acts: np.ndarray) -> Callable[[], int]:
    env = swordfight_v0.parallel_env(max_steps=10**9, hits_to_win=10**6, knockdown_height=0.0)
    dicts = [{"red": a[0], "blue": a[1]} for a in acts]

    def run() -> int:
        env.reset(seed=SEED)
        for a in dicts:
            env.step(a)
        return len(acts)

    return run


def batched(acts: np.ndarray, n: int) -> Callable[[], int]:
    env = SwordfightTorchEnv(n, max_steps=10**9, hits_to_win=10**6, knockdown_height=0.0)
    red = [torch.from_numpy(np.repeat(a[None, 0], n, 0)) for a in acts]
    blue = [torch.from_numpy(np.repeat(a[None, 1], n, 0)) for a in acts]

    def run() -> int:
        td = env.reset()
        for i in range(n):  # the same episode in every match
            env.core.reset(i, SEED)
        for r, b in zip(red, blue, strict=True):
            td["red", "action"], td["blue", "action"] = r, b
            env.step(td)
        return len(acts) * n

    return run


def wrapper(acts: np.ndarray) -> Callable[[], int]:
    from pettingzoo.utils import BaseParallelWrapper
    from torchrl.envs import PettingZooWrapper

    class NoInfo(BaseParallelWrapper):
        """torchrl's wrapper turns info values into tensors; ours hold dicts and event lists."""

        def reset(self, seed=None, options=None):
            obs, _ = self.env.reset(seed=SEED, options=options)
            return obs, {a: {} for a in obs}

        def step(self, actions):
            obs, rew, term, trunc, _ = self.env.step(actions)
            return obs, rew, term, trunc, {a: {} for a in obs}

    inner = swordfight_v0.parallel_env(max_steps=10**9, hits_to_win=10**6, knockdown_height=0.0)
    env = PettingZooWrapper(NoInfo(inner), done_on_any=True)
    red = [torch.from_numpy(a[None, 0]) for a in acts]
    blue = [torch.from_numpy(a[None, 1]) for a in acts]
    group = {"red": "red", "blue": "blue"}
    for colour in ("red", "blue"):  # the wrapper groups agents; find each fighter's group key
        group[colour] = next(g for g, agents in env.group_map.items() if colour in agents)

    def run() -> int:
        td = env.reset()
        for r, b in zip(red, blue, strict=True):
            td[group["red"], "action"] = r if group["red"] != group["blue"] else torch.cat([r, b])
            if group["red"] != group["blue"]:
                td[group["blue"], "action"] = b
            td = env.step(td)["next"]
        return len(acts)

    return run


def selfplay(acts: np.ndarray, n: int) -> Callable[[], int]:
    import tempfile

    import agents
    from arena.env.core import SwordfightConfig
    from arena.training.selfplay import OpponentPool, SelfPlayEnv

    pool = OpponentPool(tempfile.mkdtemp(), fixed=None)
    config = SwordfightConfig(max_steps=10**9, hits_to_win=10**6, knockdown_height=0.0)
    env = SelfPlayEnv(n, pool, latest=lambda: policy, config=config)
    policy = agents.make("ppo", env.observation_space, env.action_space, device="cpu").policy()
    learner = [torch.from_numpy(np.repeat(a[None, 0], n, 0)) for a in acts]

    def run() -> int:
        td = env.reset()
        for i in range(n):  # the same start in every match
            env.core.reset(i, SEED)
        for a in learner:
            td["action"] = a
            td = env.step(td)["next"]
        return len(acts) * n

    return run


def measure(paths: dict[str, Callable[[], int]], rounds: int) -> dict[str, float]:
    """Best steps/s (thread CPU time) of each path over interleaved rounds."""
    best: dict[str, float] = {}
    for _ in range(rounds):
        for name, run in paths.items():
            t = time.thread_time()
            steps = run()
            rate = steps / (time.thread_time() - t)
            best[name] = max(best.get(name, 0.0), rate)
    return best


def cameras(rounds: int, images: int = 2000) -> dict[str, float]:
    env = swordfight_v0.parallel_env()
    env.reset(seed=SEED)
    m, d, L = env.model, env.data, env.core.layout
    img = np.empty((10, 10, 3), np.uint8)
    rc = RayCastCamera(m, L, 10, 10)
    cams: dict[str, object] = {"ray-cast camera": rc}
    try:
        cams["OpenGL camera"] = OpenGLCamera(m, L, 10, 10)
    except RuntimeError as exc:
        print(f"OpenGL camera unavailable: {exc}")

    def runner(cam) -> Callable[[], int]:
        if cam is rc:  # the env's path: cast both fighters' rays, shade both images at once
            geomid, dist = np.empty((2, rc.n), np.int32), np.empty((2, rc.n))

            def run() -> int:
                for _ in range(images // 2):
                    rc.cast(d, 0, geomid[0], dist[0])
                    rc.cast(d, 1, geomid[1], dist[1])
                    rc.shade(geomid, dist)
                return images

            return run

        def run() -> int:
            for t in range(images):
                cam.render(d, t % 2, img)
            return images

        return run

    return measure({k: runner(c) for k, c in cams.items()}, rounds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=400, help="env steps per episode")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    acts = actions(args.steps)
    paths = {
        "bound: mj_step x5 + 2 ray-cast cameras": bound(acts),
        "pettingzoo parallel_env": pettingzoo(acts),
        "batched torchrl face, N=8": batched(acts, 8),
        "batched torchrl face, N=16": batched(acts, 16),
        "torchrl PettingZooWrapper(parallel_env)": wrapper(acts),
        "self-play N=16, PPO net opponent": selfplay(acts, 16),
    }
    rates = measure(paths, args.rounds)
    ref = rates["bound: mj_step x5 + 2 ray-cast cameras"]
    print(f"{'path (one core, thread CPU time)':44s} {'steps/s':>10s} {'x bound':>8s}")
    for name, rate in rates.items():
        print(f"{name:44s} {rate:10.0f} {rate / ref:8.2f}")
    wrap = rates["torchrl PettingZooWrapper(parallel_env)"]
    print(f"batched N=16 / PettingZooWrapper: {rates['batched torchrl face, N=16'] / wrap:.2f}x")
    for name, rate in cameras(args.rounds).items():
        print(f"{name}: {rate:.0f} images/s")


if __name__ == "__main__":
    main()
