"""Swordfight env throughput, measured side by side in one run.

    python benchmarks/env_speed.py [--steps 2000]

Prints steps/s (one "step" = one env step of one match, both fighters acting) and each figure's
ratio to the physical bound: raw ``mj_step`` with the same model and frame skip plus the two
ray-cast head cameras, in a plain loop. Rows:

- bound: raw mj_step(frame_skip) + 2 ray-cast images
- pettingzoo: ``swordfight_v0.parallel_env`` step with dict actions
- batched N=8 / N=16: ``SwordfightTorchEnv`` (one process), match-steps/s
- torchrl PettingZooWrapper around our parallel env
- camera images/s: ray-cast vs OpenGL (``mujoco.Renderer``, cheap settings; needs MUJOCO_GL)
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from arena import swordfight_v0  # noqa: E402
from arena.cameras import OpenGLCamera, RayCastCamera  # noqa: E402
from arena.core import NU  # noqa: E402
from arena.torchrl_env import SwordfightTorchEnv  # noqa: E402


def timed(fn, steps: int) -> float:
    fn(max(steps // 10, 10))  # warm up
    t = time.perf_counter()
    fn(steps)
    return steps / (time.perf_counter() - t)


def bound(steps: int) -> float:
    env = swordfight_v0.parallel_env()
    env.reset(seed=0)
    m, d, L = env.model, env.data, env.core.layout
    cam = RayCastCamera(m, L, 10, 10)
    img = np.empty((10, 10, 3), np.uint8)
    acts = np.random.default_rng(0).uniform(-0.3, 0.3, (steps, m.nu))

    def run(k: int) -> None:
        for t in range(k):
            d.ctrl[:] = acts[t % steps]
            mujoco.mj_step(m, d, nstep=env.frame_skip)
            cam.render(d, 0, img)
            cam.render(d, 1, img)

    return timed(run, steps)


def pettingzoo(steps: int) -> float:
    env = swordfight_v0.parallel_env(max_steps=10**9)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = [{a: rng.uniform(-0.3, 0.3, NU).astype(np.float32) for a in ("red", "blue")} for _ in range(100)]

    def run(k: int) -> None:
        for t in range(k):
            env.step(acts[t % 100])

    return timed(run, steps)


def batched(n: int, steps: int) -> float:
    env = SwordfightTorchEnv(n, max_steps=10**9)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    acts = [(torch.rand(n, NU, generator=gen) - 0.5) * 0.6 for _ in range(20)]

    def run(k: int) -> None:
        for t in range(k):
            td["red", "action"] = acts[t % 20]
            td["blue", "action"] = acts[(t + 7) % 20]
            env.step(td)

    return timed(run, max(steps // n, 20)) * n


def wrapper(steps: int) -> float:
    from pettingzoo.utils import BaseParallelWrapper
    from torchrl.envs import PettingZooWrapper

    class NoInfo(BaseParallelWrapper):
        """torchrl's wrapper turns info values into tensors; ours hold dicts and event lists."""

        def reset(self, seed=None, options=None):
            obs, _ = self.env.reset(seed=seed, options=options)
            return obs, {a: {} for a in obs}

        def step(self, actions):
            obs, rew, term, trunc, _ = self.env.step(actions)
            return obs, rew, term, trunc, {a: {} for a in obs}

    env = PettingZooWrapper(NoInfo(swordfight_v0.parallel_env(max_steps=10**9)), done_on_any=True)
    td = env.reset()

    def run(k: int) -> None:
        nonlocal td
        for _ in range(k):
            td = env.rand_step(td)

    return timed(run, steps)


def cameras(steps: int) -> tuple[float, float | None]:
    env = swordfight_v0.parallel_env()
    env.reset(seed=0)
    m, d, L = env.model, env.data, env.core.layout
    img = np.empty((10, 10, 3), np.uint8)
    rc = RayCastCamera(m, L, 10, 10)
    rate_rc = timed(lambda k: [rc.render(d, t % 2, img) for t in range(k)], steps)
    try:
        gl = OpenGLCamera(m, L, 10, 10)
    except RuntimeError:
        return rate_rc, None
    rate_gl = timed(lambda k: [gl.render(d, t % 2, img) for t in range(k)], steps)
    return rate_rc, rate_gl


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    s = args.steps
    ref = bound(s)
    rows = [
        ("bound: mj_step x5 + 2 ray-cast cameras", ref),
        ("pettingzoo parallel_env", pettingzoo(s)),
        ("batched torchrl face, N=8", batched(8, 4 * s)),
        ("batched torchrl face, N=16", batched(16, 4 * s)),
        ("torchrl PettingZooWrapper(parallel_env)", wrapper(s // 2)),
    ]
    print(f"{'path':44s} {'steps/s':>10s} {'x bound':>8s}")
    for name, rate in rows:
        print(f"{name:44s} {rate:10.0f} {rate / ref:8.2f}")
    print(f"batched N=16 / PettingZooWrapper: {rows[3][1] / rows[4][1]:.2f}x")
    rc, gl = cameras(s)
    print(f"ray-cast camera: {rc:.0f} images/s")
    print(f"OpenGL camera:   {gl:.0f} images/s" if gl else "OpenGL camera: unavailable")


if __name__ == "__main__":
    main()
