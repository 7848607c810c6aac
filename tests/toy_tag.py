"""A tiny two-player "tag" game: a PettingZoo ParallelEnv in pure numpy for the matches tests.

It mimics the swordfight env's surface without any physics: agents ``["red", "blue"]``, Dict
observations ``{"vision": uint8 (10, 10, 3), "proprio": float32 (4,)}``, Box actions
``(3,)`` in [-1, 1] (move x, move y, attack), the `matches.drawing.Drawable` and `Scenery`
methods, ``camera_images()``, ``dt`` and the info keys ``reward_terms``, ``score``, ``events``
(with a contact ``pos``), ``diverged`` and, at the final step, ``winner`` and ``end_reason``.

An attack (action[2] > 0) lands a hit on an opponent within `reach`; if the opponent attacks in
the same step it is a block instead. ``bare=True`` leaves out every optional info key and the
Drawable methods, for testing the defaults of a plain two-player env.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv


class Shape(NamedTuple):
    """The toy's own shape type: the recorder reads shapes structurally (`ShapeLike`)."""

    body: int
    kind: str
    size: tuple[float, ...]
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    color: tuple[int, int, int]
    name: str = ""


AGENTS = ["red", "blue"]
COLOURS = {"red": (220, 40, 40), "blue": (40, 80, 220)}


class BareTag(ParallelEnv):
    """The game with only the PettingZoo surface (no Drawable, no optional info keys)."""

    metadata = {"name": "toy_tag_v0", "render_modes": []}

    def __init__(
        self,
        max_steps: int = 60,
        hits_to_win: int = 3,
        reach: float = 0.5,
        bare: bool = False,
        step_delay: float = 0.0,
    ):
        self.max_steps, self.hits_to_win = max_steps, hits_to_win
        self.reach, self.bare = reach, bare
        self.step_delay = step_delay  # seconds slept per step: slow games for kill tests
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        obs_space = spaces.Dict(
            {
                "vision": spaces.Box(0, 255, (10, 10, 3), np.uint8),
                "proprio": spaces.Box(-np.inf, np.inf, (4,), np.float32),
            }
        )
        act_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self._obs_spaces = {a: obs_space for a in AGENTS}
        self._act_spaces = {a: act_space for a in AGENTS}
        self.pos = np.zeros((2, 2))

    def observation_space(self, agent):
        return self._obs_spaces[agent]

    def action_space(self, agent):
        return self._act_spaces[agent]

    # -- game ----------------------------------------------------------------------------------
    def _image(self, i: int) -> np.ndarray:
        img = np.zeros((10, 10, 3), np.uint8)
        for j, a in enumerate(AGENTS):
            rel = self.pos[j] - self.pos[i]
            x, y = np.clip(((rel + 2.0) / 4.0 * 10).astype(int), 0, 9)
            img[y, x] = COLOURS[a]
        return img

    def _obs(self) -> dict:
        out = {}
        for i, a in enumerate(AGENTS):
            me, other = self.pos[i], self.pos[1 - i]
            out[a] = {
                "vision": self._image(i),
                "proprio": np.concatenate([me, other - me]).astype(np.float32),
            }
        return out

    def reset(self, seed=None, options=None):
        self.rng = np.random.default_rng(seed)
        self.pos = self.rng.uniform(-1.0, 1.0, (2, 2))
        self.t = 0
        self.score = {a: 0 for a in AGENTS}
        self.agents = list(AGENTS)
        infos = {a: {} if self.bare else {"score": dict(self.score)} for a in AGENTS}
        return self._obs(), infos

    def step(self, actions):
        if self.step_delay:
            time.sleep(self.step_delay)
        act = np.stack([np.asarray(actions[a], np.float64) for a in AGENTS])
        self.pos = np.clip(self.pos + 0.1 * act[:, :2], -2.0, 2.0)
        self.t += 1
        close = np.linalg.norm(self.pos[0] - self.pos[1]) < self.reach
        attack = act[:, 2] > 0
        events, reward = [], np.zeros(2)
        contact = (*(0.5 * (self.pos[0] + self.pos[1])), 0.8)  # between the two, head high
        for i, a in enumerate(AGENTS):
            if close and attack[i]:
                target = AGENTS[1 - i]
                ev = {"attacker": a, "target": target, "pos": contact}
                if attack[1 - i]:
                    events.append({"type": "block", **ev, "part": "sword"})
                else:
                    part = "head" if self.rng.random() < 0.3 else "torso"
                    events.append({"type": "hit", **ev, "part": part})
                    self.score[a] += 1
                    reward[i] += 1.0
                    reward[1 - i] -= 1.0
        won = [a for a in AGENTS if self.score[a] >= self.hits_to_win]
        terminated = bool(won)
        truncated = not terminated and self.t >= self.max_steps
        rewards = {a: float(reward[i]) for i, a in enumerate(AGENTS)}
        infos = {}
        for i, a in enumerate(AGENTS):
            if self.bare:
                infos[a] = {}
                continue
            infos[a] = {
                "reward_terms": {"hit": max(reward[i], 0.0), "hurt": min(reward[i], 0.0)},
                "score": dict(self.score),
                "events": list(events),
                "diverged": False,
            }
            if terminated or truncated:
                a0, a1 = self.score["red"], self.score["blue"]
                infos[a]["winner"] = None if a0 == a1 else ("red" if a0 > a1 else "blue")
                infos[a]["end_reason"] = "hits_to_win" if terminated else "time_limit"
        obs = self._obs()
        terms = {a: terminated for a in AGENTS}
        truncs = {a: truncated for a in AGENTS}
        if terminated or truncated:
            self.agents = []
        return obs, rewards, terms, truncs, infos


class ToyTag(BareTag):
    """The game with the swordfight env's optional surface: Drawable, cameras, ``dt``."""

    dt = 0.05  # seconds per env step

    # -- Drawable ------------------------------------------------------------------------------
    def draw_bodies(self) -> list[str]:
        return ["red/body/torso", "red/body/head", "blue/body/torso", "blue/body/head"]

    def draw_shapes(self) -> list[Shape]:
        shapes = []
        for i, a in enumerate(AGENTS):
            c = COLOURS[a]
            q = (1.0, 0.0, 0.0, 0.0)
            shapes.append(Shape(2 * i, "capsule", (0.1, 0.2), (0, 0, 0.3), q, c, "torso"))
            shapes.append(Shape(2 * i, "box", (0.05, 0.3, 0.02), (0.1, 0, 0.4), q, c, "sword"))
            shapes.append(Shape(2 * i + 1, "sphere", (0.1,), (0, 0, 0), q, c, "head"))
        return shapes

    def draw_poses(self) -> tuple[np.ndarray, np.ndarray]:
        pos = np.zeros((4, 3))
        pos[0::2, :2] = self.pos
        pos[1::2, :2] = self.pos
        pos[1::2, 2] = 0.8
        quat = np.tile([1.0, 0.0, 0.0, 0.0], (4, 1))
        return pos, quat

    def camera_images(self) -> dict[str, np.ndarray]:
        return {a: self._image(i) for i, a in enumerate(AGENTS)}

    # -- Scenery -------------------------------------------------------------------------------
    def draw_scenery(self) -> list[Shape]:
        q, grey = (1.0, 0.0, 0.0, 0.0), (120, 120, 120)
        return [Shape(-1, "box", (2.5, 2.5, 0.01), (0.0, 0.0, -0.01), q, grey, "floor")]

    def draw_eye(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([0.0, -6.0, 3.0]), np.array([0.0, 0.0, 0.5])


def parallel_env(bare: bool = False, **config) -> BareTag:
    """Build the toy tag env (the factory a `matches.EnvSpec` names)."""
    return BareTag(bare=True, **config) if bare else ToyTag(**config)
