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
                   ``max_steps`` (1000; alias ``max_cycles``) steps or if the simulation
                   goes unstable
=================  ==========================================================================

**Fighters.** Each humanoid has the DeepMind humanoid's 21 joints (abdomen z/y/x; hip x/z/y,
knee, ankle y/x per leg; shoulder 1/2 and elbow per arm), a 0.75 m blade fixed to the right hand,
a shield on the left forearm and a camera in the head. The two fighters collide with each other,
the floor and the walls, not with themselves. They start ``start_distance`` (2.5 m) apart, torso
to torso, facing each other: out of reach, so a fighter must step in to score. Starts are
mirrored (blue's pose is red's rotated 180 degrees about the vertical) with small seeded noise
shared by both.

**Actions.** Position servos: an action ``a`` in [-1, 1] sets each joint's target angle
piecewise linearly, -1 the joint's lower limit, 0 the upright reference pose, +1 its upper limit.
The zero action stands still. Values outside [-1, 1] are clipped; an action of the wrong shape,
not real numbers (complex, text) or holding NaN/inf raises ``ValueError`` naming the fighter, and
so does an action for an agent that is not in the game.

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
(head above pelvis), ``approach`` (distance closed this step), ``control`` (action cost) and
``block`` (+w to the fighter whose shield stopped a blade; w = 0 by default, so blocks earn
nothing unless a trainer asks, as a defence drill does) and ``guard`` (+w per step times how near
the shield is to the line from the torso to the opponent's sword tip while that tip is within
0.9 m: `arena.env.rewards.guard_cover`; w = 0 by default) and ``balance`` (-w per step times
how far the extrapolated centre of mass lies beyond 0.3 m of the feet's centre:
`arena.env.rewards.balance_excess`; w = 0 by default). The last six are scaled by
``shaping`` in [0, 1]. A blade on the shield is a block: reported in info, not a hit. A blade
on any other part of the other fighter is a hit, its sword's cross-guard included
(``cross_guard_hits=False`` takes the cross-guard off target: a touch on the weapon, as a blade
on the blade is).

**Info** per agent: ``reward_terms``, ``score`` ({"red": hits, "blue": hits}), ``hits``,
``blocks``, ``down`` (this fighter was knocked down this step), ``events`` (this step's hits and
blocks: type, attacker, target, body part, ``pos`` the world contact point), ``diverged``,
``step``; on the final step also ``winner`` ("red", "blue" or None for a draw) and
``end_reason`` ("hits_to_win", "knockdown", "time_limit" or "diverged").

With ``numeric_infos=True`` each agent's info holds the same keys on every step, each a number or
a fixed-shape array, which is what torchrl's ``PettingZooWrapper`` needs to build specs:
``reward_terms`` (float32, in `TERMS` order), ``score`` (float32 (2,): red's and blue's hits),
``hits``, ``blocks``, ``down``, ``diverged``, ``step``, ``outcome`` (+1 this fighter won, -1 it
lost, 0 a draw or not over) and ``end_reason`` (an index into `END_REASONS`, 0 while the episode
runs); no ``events`` (the hit and block counts are there). Use it as
``PettingZooWrapper(swordfight_v0.parallel_env(numeric_infos=True))``.

**Arguments**: the fields of `arena.env.core.SwordfightConfig` (``arena_size``, ``max_steps``,
``hits_to_win``, ``knockdown_height``, ``start_distance``, ``start_noise``, ``camera``,
``camera_height``, ``camera_width``, ``opponent_state``, ``cross_guard_hits``, ``frame_skip``,
``rewards``; ``shaping`` as a shortcut, ``max_cycles`` as PettingZoo's name for ``max_steps``), plus
``numeric_infos`` (above) and ``render_mode``: None, "rgb_array" (a third-person frame through
OpenGL) or "human" (the fight streamed live to a Rerun viewer on every reset and step: one already
running on port 9876, else a spawned one where there is a display, else nothing shown, with a
warning; see `arena.env.viewer`).

**Version history**: v0 (initial release). Defaults changed before the first tagged release:
the knockdown rule (``knockdown_height=0.8``); ``start_distance`` 2.0 -> 1.5 m, then 1.5 -> 2.5 m:
at 1.5 m and 2.0 m the blades reach without a step (fighters holding the zero action land 0.9
and 1.1 hits per episode, 40 seeded 200-step episodes each), at 2.5 m 0.10
(`benchmarks/reach.py`), so a fight starts out of reach and a fighter must close in to score.
Added since, with no change to a default game: the ``block``, ``guard`` and ``balance`` reward
terms (weight 0) and ``cross_guard_hits`` (True: the cross-guard stays a target).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import parallel_to_aec

from arena.env.cameras import SceneCamera
from arena.env.core import NU, TERMS, SwordfightConfig, SwordfightCore
from arena.env.drawing import Shape
from arena.env.physics import FIGHTERS

__all__ = ["parallel_env", "env", "raw_env", "SwordfightParallelEnv", "END_REASONS"]

#: ``info["end_reason"]`` values; with ``numeric_infos=True`` the info holds the index ("" while
#: the episode runs).
END_REASONS = ("", "hits_to_win", "knockdown", "time_limit", "diverged")

_FLOATS = (np.dtype(np.float32), np.dtype(np.float64))  # actions taken without a conversion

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

    metadata = {"name": "swordfight_v0", "render_modes": ["human", "rgb_array"], "render_fps": 40}

    def __init__(self, render_mode: str | None = None, numeric_infos: bool = False, **config: Any):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(
                f"render_mode must be None, 'human' or 'rgb_array', got {render_mode!r}"
            )
        self.config = SwordfightConfig.from_kwargs(**config)
        self.render_mode = render_mode
        self.numeric_infos = bool(numeric_infos)
        self.core = SwordfightCore(self.config, num_matches=1)
        self.possible_agents = list(FIGHTERS)
        self._agent_set = frozenset(FIGHTERS)
        self.agents: list[str] = []
        self._obs_space = observation_space(self.config)
        self._act_space = spaces.Box(-1.0, 1.0, (NU,), np.float32)
        self._scene = SceneCamera(self.model, self.config.arena_size)
        self._view = None  # the live Rerun view of render_mode="human", made on the first frame
        self._frame = -1  # resets and steps so far, the live view's frame index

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
        self._frame += 1
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def _split(self, obs: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
        vision, proprio = obs["vision"][0], obs["proprio"][0]
        return {a: {"vision": vision[f], "proprio": proprio[f]} for f, a in enumerate(FIGHTERS)}

    def _infos(self, out: dict | None) -> dict[str, dict[str, Any]]:
        core = self.core
        score = core.score[0].tolist()
        blocks = core.blocks[0].tolist()
        end_reason = ""
        if out is not None and out["ended"][0]:
            if core.diverged[0]:
                end_reason = "diverged"
            elif out["down"][0].any():
                end_reason = "knockdown"
            elif out["terminated"][0]:
                end_reason = "hits_to_win"
            else:
                end_reason = "time_limit"
        if self.numeric_infos:
            return self._numeric_infos(out, score, blocks, end_reason)
        events = out["events"][0] if out else ()
        diverged, step = bool(core.diverged[0]), int(core.steps[0])
        winner = None
        if end_reason:
            w = int(out["winner"][0])
            winner = None if w < 0 else FIGHTERS[w]
        terms = out["terms"][0].tolist() if out else [[0.0] * len(TERMS)] * 2
        down = out["down"][0].tolist() if out else [False, False]
        infos = {}
        for f, a in enumerate(FIGHTERS):  # each agent's info its own dicts and lists
            info = {
                "score": dict(zip(FIGHTERS, score, strict=True)),
                "events": list(events),
                "diverged": diverged,
                "step": step,
            }
            if end_reason:
                info["winner"] = winner
                info["end_reason"] = end_reason
            info["hits"] = score[f]
            info["blocks"] = blocks[f]
            info["down"] = down[f]
            info["reward_terms"] = dict(zip(TERMS, terms[f], strict=True))
            infos[a] = info
        return infos

    def _numeric_infos(
        self, out: dict | None, score: list[int], blocks: list[int], end_reason: str
    ) -> dict[str, dict[str, Any]]:
        """The same facts as numbers of fixed shapes, the same keys every step (what torchrl's
        `PettingZooWrapper` turns into specs): no events list, winner and end reason as codes."""
        terms = out["terms"][0] if out else np.zeros((2, len(TERMS)))
        winner = int(out["winner"][0]) if end_reason else -1
        return {
            a: {
                "reward_terms": terms[f].astype(np.float32),  # (T,) in TERMS order
                "score": np.array(score, np.float32),  # (2,) hits of red, blue
                "hits": score[f],
                "blocks": blocks[f],
                "down": bool(out["down"][0][f]) if out else False,
                "diverged": bool(self.core.diverged[0]),
                "step": int(self.core.steps[0]),
                # +1 this fighter won, -1 it lost, 0 a draw or not over
                "outcome": 0 if winner < 0 else (1 if winner == f else -1),
                "end_reason": END_REASONS.index(end_reason),
            }
            for f, a in enumerate(FIGHTERS)
        }

    def step(self, actions: dict[str, np.ndarray]):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        # While it runs, every fighter is an agent: a dict with exactly their keys is the norm.
        if type(actions) is not dict or actions.keys() != self._agent_set:
            missing = [a for a in self.agents if a not in actions]
            if missing:
                raise ValueError(f"no action for fighter(s) {missing}")
            unknown = [a for a in actions if a not in self.agents]
            if unknown:
                raise ValueError(
                    f"actions for unknown agent(s) {unknown}; agents are {self.agents}"
                )
        batch = np.empty((1, 2, NU))
        for f, a in enumerate(FIGHTERS):
            act = actions[a]
            if type(act) is np.ndarray and act.dtype in _FLOATS and act.shape == (NU,):
                batch[0, f] = act  # the common case: the assignment casts as np.asarray would
                continue
            if np.iscomplexobj(act):
                raise ValueError(f"action for fighter {a!r} must be real numbers, got complex")
            try:
                act = np.asarray(act, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"action for fighter {a!r} is not numbers: {exc}") from None
            if act.shape != (NU,):
                raise ValueError(
                    f"action for fighter {a!r} must have shape ({NU},), got {act.shape}"
                )
            batch[0, f] = act
        out = self.core.step(batch)
        self._last = out["obs"]
        ended = bool(out["ended"][0])
        obs = self._split(out["obs"])
        reward = out["reward"][0].tolist()
        rewards = {a: reward[f] for f, a in enumerate(FIGHTERS)}
        terminated = dict.fromkeys(FIGHTERS, bool(out["terminated"][0]))
        truncated = dict.fromkeys(FIGHTERS, bool(out["truncated"][0]))
        infos = self._infos(out)
        if ended:
            self.agents = []
        self._frame += 1
        if self.render_mode == "human":
            self.render()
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

    def draw_scenery(self) -> list[Shape]:
        """The floor and the four walls, in the world frame (``body`` -1). The floor, a MuJoCo
        plane, is drawn as a box 2 cm thick whose top is the ground."""
        m, L = self.model, self.core.layout
        shapes = []
        for g in np.flatnonzero(L.geom_owner == -1):
            colour = tuple(int(c) for c in np.clip(m.geom_rgba[g, :3] * 255, 0, 255))
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or f"geom{g}"
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
                size, pos = (*m.geom_size[g, :2], 0.01), m.geom_pos[g] - (0.0, 0.0, 0.01)
            elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                size, pos = m.geom_size[g], m.geom_pos[g]
            else:
                continue
            shapes.append(
                Shape(
                    body=-1,
                    kind="box",
                    size=tuple(float(x) for x in size),
                    pos=tuple(float(x) for x in pos),
                    quat=tuple(float(x) for x in m.geom_quat[g]),
                    color=colour,
                    name=name,
                )
            )
        return shapes

    def draw_eye(self) -> tuple[np.ndarray, np.ndarray]:
        """The third-person camera of ``render_mode="rgb_array"``: its position and the point it
        looks at (world frame, metres), beside the line the fighters start on, above the walls."""
        return self._scene.eye()

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        """``"rgb_array"``: a third-person (480, 640, 3) frame. ``"human"``: the current state
        to the live Rerun view (`arena.env.viewer`; reset and step draw it too), None."""
        if self.render_mode == "rgb_array":
            return self._scene.render(self.data)
        if self.render_mode == "human":
            from arena.env.viewer import LiveView

            if self._view is None:
                self._view = LiveView(self.draw_bodies(), self.draw_shapes(), self.dt)
            score = dict(zip(FIGHTERS, self.core.score[0].tolist(), strict=True))
            self._view.frame(self._frame, *self.draw_poses(), self.camera_images(), score)
        return None

    def close(self) -> None:
        self._scene.close()
        if self._view is not None:
            self._view.close()
            self._view = None
        self.core.close()


def parallel_env(render_mode: str | None = None, **config: Any) -> SwordfightParallelEnv:
    """The swordfight env, PettingZoo parallel API."""
    return SwordfightParallelEnv(render_mode=render_mode, **config)


def raw_env(render_mode: str | None = None, **config: Any):
    """The swordfight env, PettingZoo AEC API."""
    return parallel_to_aec(parallel_env(render_mode=render_mode, **config))


env = raw_env
