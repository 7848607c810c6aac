"""Swordfight: two MuJoCo humanoids with a sword and a shield fight in a walled arena.

=================  ==========================================================================
Import             ``from arena import swordfight_v0``
Parallel API       ``env = swordfight_v0.parallel_env(**config)``; AEC: ``swordfight_v0.env()``
Agents             ``["red", "blue"]`` (identical bodies and physics)
Action space       ``Box(-1, 1, (21,), float32)`` per fighter; position-servo targets, see below
Observation space  ``Dict({"vision": Box(0, 255, (H, W, 3), uint8), "proprio": Box(-inf, inf, (D,),
                   float32)})`` with H = W = 10 and D = 67 by default (55 with
                   ``opponent_state=False``)
Timing             physics dt 0.005 s, ``frame_skip`` 5: one env step is 0.025 s (40 Hz)
Episode            terminated when a fighter reaches ``hits_to_win`` (3) hits or is knocked
                   down (head below ``knockdown_height``, 0.8 m); truncated after
                   ``max_steps`` (1000) steps or if the simulation goes unstable
=================  ==========================================================================

**Fighters.** Each humanoid has the DeepMind humanoid's 21 joints (abdomen z/y/x; hip x/z/y,
knee, ankle y/x per leg; shoulder 1/2 and elbow per arm), a 0.75 m blade fixed to the right hand,
a shield on the left forearm and a camera in the head. The two fighters collide with each other,
the floor and the walls, not with themselves. They start ``start_distance`` (1.5 m) apart, torso
to torso, facing each other: within reach of a lunge, as fencers start en garde. Starts are
mirrored (blue's pose is red's rotated 180 degrees about the vertical) with small seeded noise
shared by both.

**Actions.** Position servos: an action ``a`` in [-1, 1] sets each joint's target angle
piecewise linearly, -1 the joint's lower limit, 0 the upright reference pose, +1 its upper limit.
The zero action stands still. Values outside [-1, 1] are clipped; an action of the wrong shape or
holding NaN/inf raises ``ValueError`` naming the fighter.

**Observations** are egocentric and side-agnostic, so one policy plays either colour:

- ``"vision"``: the head camera. Default ``camera="raycast"``: one ray per pixel
  (``mujoco.mj_multiRay``), coloured by what it hits with distance shading; no OpenGL needed.
  ``camera="opengl"`` renders with ``mujoco.Renderer``. Both paint the viewer's own geoms and the
  opponent's in fixed "self" and "opponent" colours, never by team.
- ``"proprio"``: own joint angles (21) and velocities (21), torso height, the up vector, torso
  velocity and angular velocity, own sword tip; then the opponent's relative position, relative
  velocity, heading (its forward axis) and sword tip; every vector in the fighter's own torso
  frame (MuJoCo frame sensors, computed in C). See `arena.env.core.proprio_names`.

**Knockdown.** A fighter whose head drops below ``knockdown_height`` (0.8 m; 1.48 m standing) is
down: the episode ends and that fighter loses, whatever the score (both down in the same step:
the score decides). As in RoboSumo (Bansal et al. 2017), falling loses; without the rule a fallen
humanoid lies there for the rest of the episode and "standing" is hardly learnable.
``knockdown_height=0`` turns it off.

**Rewards** (each term in ``info[agent]["reward_terms"]``; the reward is exactly their sum):
``hit`` (+w to the attacker, -w to the one hit: zero-sum; a contact counts once), ``knockdown``
(+3 to the fighter left standing, -3 to the one down: a bout's worth), ``upright``
(head above pelvis), ``approach`` (distance closed this step), ``control`` (action cost). The
last three are scaled by ``shaping`` in [0, 1]. A blade on the shield is a block: reported in info,
no reward.

**Info** per agent: ``reward_terms``, ``score`` ({"red": hits, "blue": hits}), ``hits``,
``blocks``, ``down`` (this fighter was knocked down this step), ``events`` (this step's hits and
blocks: type, attacker, target, body part), ``diverged``, ``step``; on the final step also
``winner`` ("red", "blue" or None for a draw) and ``end_reason`` ("hits_to_win", "knockdown",
"time_limit" or "diverged").

**Arguments**: the fields of `arena.env.core.SwordfightConfig` (``arena_size``, ``max_steps``,
``hits_to_win``, ``knockdown_height``, ``start_distance``, ``start_noise``, ``camera``,
``camera_height``, ``camera_width``, ``opponent_state``, ``frame_skip``, ``rewards``;
``shaping`` as a shortcut), plus ``render_mode`` (None or "rgb_array": a third-person frame
through OpenGL).

**Version history**: v0 (initial release). Defaults changed before the first tagged release:
the knockdown rule (``knockdown_height=0.8``); ``start_distance`` 2.0 -> 1.5 m, then 1.5 -> 2.5 m:
at 1.5 m and 2.0 m the blades reach without a step (fighters holding the zero action land 0.9
and 1.1 hits per episode, 40 seeded 200-step episodes each), at 2.5 m 0.10
(`benchmarks/reach.py`), so a fight starts out of reach and a fighter must close in to score.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import parallel_to_aec

from arena.env.core import NU, TERMS, SwordfightConfig, SwordfightCore
from arena.env.drawing import Shape
from arena.env.physics import FIGHTERS

__all__ = ["parallel_env", "env", "raw_env", "SwordfightParallelEnv"]

_SHAPE_KINDS = {
    mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule",
    mujoco.mjtGeom.mjGEOM_BOX: "box",
    mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
}


def observation_space(config: SwordfightConfig) -> spaces.Dict:
    """The observation space of one fighter under `config`."""
    h, w = config.camera_height, config.camera_width
    return spaces.Dict(
        {
            "vision": spaces.Box(0, 255, (h, w, 3), np.uint8),
            "proprio": spaces.Box(-np.inf, np.inf, (config.proprio_dim,), np.float32),
        }
    )


class SwordfightParallelEnv(ParallelEnv):
    """PettingZoo parallel face over a one-match `SwordfightCore`."""

    metadata = {"name": "swordfight_v0", "render_modes": ["rgb_array"], "render_fps": 40}

    def __init__(self, render_mode: str | None = None, **config: Any):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = SwordfightConfig.from_kwargs(**config)
        self.render_mode = render_mode
        self.core = SwordfightCore(self.config, num_matches=1)
        self.possible_agents = list(FIGHTERS)
        self.agents: list[str] = []
        self._obs_space = observation_space(self.config)
        self._act_space = spaces.Box(-1.0, 1.0, (NU,), np.float32)
        self._renderer: mujoco.Renderer | None = None
        self._scene_camera: mujoco.MjvCamera | None = None

    # Exposed for tools and benchmarks.
    @property
    def model(self) -> mujoco.MjModel:
        return self.core.model

    @property
    def data(self) -> mujoco.MjData:
        return self.core.datas[0]

    @property
    def frame_skip(self) -> int:
        return self.config.frame_skip

    @property
    def dt(self) -> float:
        """Seconds per env step."""
        return self.config.dt

    def observation_space(self, agent: str) -> spaces.Dict:
        """The same space object on every call."""
        self._check_agent(agent)
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        self._check_agent(agent)
        return self._act_space

    def _check_agent(self, agent: str) -> None:
        if agent not in FIGHTERS:
            raise KeyError(f"unknown agent {agent!r}; agents are {FIGHTERS}")

    def reset(self, seed: int | None = None, options: dict | None = None):
        self.core.reset(0, seed)
        self.agents = list(self.possible_agents)
        self._last = self.core.observe()
        obs = self._split(self._last)
        infos = self._infos(None)
        return obs, infos

    def _split(self, obs: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
        vision, proprio = obs["vision"][0], obs["proprio"][0]
        return {a: {"vision": vision[f], "proprio": proprio[f]} for f, a in enumerate(FIGHTERS)}

    def _infos(self, out: dict | None) -> dict[str, dict[str, Any]]:
        core = self.core
        score = core.score[0].tolist()
        blocks = core.blocks[0].tolist()
        shared = {
            "score": dict(zip(FIGHTERS, score, strict=True)),
            "events": list(out["events"][0]) if out else [],
            "diverged": bool(core.diverged[0]),
            "step": int(core.steps[0]),
        }
        if out is not None and out["ended"][0]:
            w = int(out["winner"][0])
            shared["winner"] = None if w < 0 else FIGHTERS[w]
            if core.diverged[0]:
                shared["end_reason"] = "diverged"
            elif out["down"][0].any():
                shared["end_reason"] = "knockdown"
            elif out["terminated"][0]:
                shared["end_reason"] = "hits_to_win"
            else:
                shared["end_reason"] = "time_limit"
        terms = out["terms"][0].tolist() if out else [[0.0] * len(TERMS)] * 2
        return {
            a: {
                **shared,
                "score": dict(shared["score"]),
                "events": list(shared["events"]),
                "hits": score[f],
                "blocks": blocks[f],
                "down": bool(out["down"][0][f]) if out else False,
                "reward_terms": dict(zip(TERMS, terms[f], strict=True)),
            }
            for f, a in enumerate(FIGHTERS)
        }

    def step(self, actions: dict[str, np.ndarray]):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for fighter(s) {missing}")
        batch = np.empty((1, 2, NU))
        for f, a in enumerate(FIGHTERS):
            act = np.asarray(actions[a], dtype=np.float64)
            if act.shape != (NU,):
                raise ValueError(
                    f"action for fighter {a!r} must have shape ({NU},), got {act.shape}"
                )
            batch[0, f] = act
        out = self.core.step(batch)
        self._last = out["obs"]
        ended = bool(out["ended"][0])
        obs = self._split(out["obs"])
        rewards = dict(zip(FIGHTERS, out["reward"][0].tolist(), strict=True))
        terminated = dict.fromkeys(FIGHTERS, bool(out["terminated"][0]))
        truncated = dict.fromkeys(FIGHTERS, bool(out["truncated"][0]))
        infos = self._infos(out)
        if ended:
            self.agents = []
        return obs, rewards, terminated, truncated, infos

    # ------------------------------------------------------------------ cameras and drawing
    def camera_images(self) -> dict[str, np.ndarray]:
        """Each fighter's latest head-camera image (the "vision" observation), copies."""
        return {a: self._last["vision"][0, f].copy() for f, a in enumerate(FIGHTERS)}

    def draw_bodies(self) -> list[str]:
        names = []
        for f, colour in enumerate(FIGHTERS):
            for b in self.core.layout.fighter_bodies[f]:
                name = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, int(b))
                names.append(f"{colour}/body/{name.partition('/')[2]}")
        return names

    def draw_shapes(self) -> list[Shape]:
        m, L = self.model, self.core.layout
        index = {int(b): i for i, b in enumerate(L.fighter_bodies.reshape(-1))}
        shapes = []
        for g in range(m.ngeom):
            body = int(m.geom_bodyid[g])
            kind = _SHAPE_KINDS.get(int(m.geom_type[g]))
            if body not in index or kind is None:
                continue
            size = m.geom_size[g]
            dims = {"capsule": (size[0], size[1]), "sphere": (size[0],), "box": tuple(size)}[kind]
            colour = m.geom_rgba[g, :3]
            shapes.append(
                Shape(
                    body=index[body],
                    kind=kind,
                    size=tuple(float(x) for x in dims),
                    pos=tuple(float(x) for x in m.geom_pos[g]),
                    quat=tuple(float(x) for x in m.geom_quat[g]),
                    color=tuple(int(c) for c in np.clip(colour * 255, 0, 255)),
                    name=L.geom_part[g],
                )
            )
        return shapes

    def draw_poses(self) -> tuple[np.ndarray, np.ndarray]:
        bodies = self.core.layout.fighter_bodies.reshape(-1)
        return self.data.xpos[bodies].copy(), self.data.xquat[bodies].copy()

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self.model, 480, 640)
            except Exception as exc:
                raise RuntimeError(
                    f"render_mode='rgb_array' needs OpenGL, which failed to start ({exc}). Set "
                    "MUJOCO_GL=egl (or MUJOCO_GL=osmesa) before importing mujoco."
                ) from exc
            cam = mujoco.MjvCamera()
            cam.lookat[:] = (0.0, 0.0, 0.8)
            cam.distance, cam.elevation, cam.azimuth = 2.2 * self.config.arena_size, -25.0, 90.0
            self._scene_camera = cam
        self._renderer.update_scene(self.data, camera=self._scene_camera)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.core.close()


def parallel_env(render_mode: str | None = None, **config: Any) -> SwordfightParallelEnv:
    """The swordfight env, PettingZoo parallel API."""
    return SwordfightParallelEnv(render_mode=render_mode, **config)


def raw_env(render_mode: str | None = None, **config: Any):
    """The swordfight env, PettingZoo AEC API."""
    return parallel_to_aec(parallel_env(render_mode=render_mode, **config))


env = raw_env
