"""The batched simulation core: N swordfights stepped in one call, on numpy arrays.

Both env faces (PettingZoo in `swordfight_v0`, torchrl in `torchrl_env`) are thin views over this
class; all physics, observation, reward and episode logic lives here once.

Per match the core steps MuJoCo, reads contacts and renders the two head cameras; everything
else (egocentric features, rewards, episode ends) is computed vectorised over all N matches.
Arrays are shaped ``(N, 2, ...)``: match, then fighter (0 red, 1 blue).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import mujoco
import numpy as np

from arena.env.cameras import OpenGLCamera, RayCastCamera
from arena.env.physics import (
    FIGHTERS,
    FRAME_SKIP,
    JOINTS,
    KIND_BODY,
    KIND_SHIELD,
    KIND_SWORD,
    OBS_SENSORS,
    TIMESTEP,
    Layout,
    build_spec,
)
from arena.env.rewards import TERMS, RewardConfig, balance_excess, guard_cover, reward_terms

_GUARD = TERMS.index("guard")  #: the guard term's column, computed only where it has a weight
_BALANCE = TERMS.index("balance")  #: likewise the balance term's

NU = len(JOINTS)  #: actuators per fighter
START_HEIGHT = 1.29  #: torso height at reset, metres (feet just above the floor)
HEAD_HEIGHT = 1.48  #: head height at reset, metres
_DIVERGED_SPEED = 1e3  #: a dof velocity above this (m/s or rad/s) counts as a blow-up

_BADQACC, _BADQPOS, _BADQVEL = (
    int(w)
    for w in (
        mujoco.mjtWarning.mjWARN_BADQACC,
        mujoco.mjtWarning.mjWARN_BADQPOS,
        mujoco.mjtWarning.mjWARN_BADQVEL,
    )
)


# The step path works on tiny arrays, where the call costs more than the work: it tests boolean
# arrays with `np.count_nonzero` (about 3x cheaper than ``.any()``/``.all()``) and calls ufunc
# reductions directly (``a.sum()`` and friends go through a Python wrapper to the same C loop).
_count = np.count_nonzero
_any, _max, _sum = np.logical_or.reduce, np.maximum.reduce, np.add.reduce


# Event codes of a contact pair, see `_event_table`.
_NO_EVENT, _HIT, _BLOCK = 0, 1, 2


@dataclass(frozen=True)
class SwordfightConfig:
    """Everything that defines a swordfight; both faces take these as keyword arguments."""

    arena_size: float = 3.0  #: half width of the square floor inside the walls, metres
    max_steps: int = 1000  #: truncation, env steps (25 s at 40 Hz)
    hits_to_win: int = 3  #: a fighter reaching this many hits ends the episode
    #: a fighter whose head drops below this height (metres; about 1.48 standing) is knocked down:
    #: the episode ends and the fighter loses. 0 turns the rule off.
    knockdown_height: float = 0.8
    #: torso-to-torso distance at reset, metres: out of reach, so a fighter must step in before
    #: its blade can touch the other (fighters holding the zero action land 0.10 hits per
    #: episode at 2.5 m, 0.9 at 1.5 m: `benchmarks/reach.py`)
    start_distance: float = 2.5
    start_noise: float = 0.03  #: std of the seeded reset noise (rad for joints and yaw, m for xy)
    camera: str = "raycast"  #: "raycast" (no OpenGL) or "opengl" (mujoco.Renderer)
    camera_height: int = 10  #: head camera image height, pixels
    camera_width: int = 10  #: head camera image width, pixels
    opponent_state: bool = True  #: False hides the opponent from "proprio": vision only
    #: a blade on the other fighter's cross-guard (the part ``guard``, at its sword hand) is a
    #: hit, as on any part but its blade and shield; False: it touches the weapon, neither a
    #: hit nor a block, as in fencing, where the guard is off target
    cross_guard_hits: bool = True
    frame_skip: int = FRAME_SKIP  #: physics steps per env step (physics dt is 0.005 s)
    rewards: RewardConfig = field(default_factory=RewardConfig)

    def __post_init__(self) -> None:
        if isinstance(self.rewards, dict):
            object.__setattr__(self, "rewards", RewardConfig(**self.rewards))
        if self.camera not in ("raycast", "opengl"):
            raise ValueError(f"camera must be 'raycast' or 'opengl', got {self.camera!r}")
        for name in ("max_steps", "hits_to_win", "camera_height", "camera_width", "frame_skip"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.knockdown_height < HEAD_HEIGHT:
            raise ValueError(
                f"knockdown_height must be in [0, {HEAD_HEIGHT}) metres, "
                f"got {self.knockdown_height}"
            )
        if self.start_distance >= 2 * self.arena_size - 0.5:
            raise ValueError("start_distance does not fit inside the arena")

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> SwordfightConfig:
        """Build from keyword arguments; ``shaping=`` is accepted as a shortcut for the rewards,
        ``max_cycles=`` (PettingZoo's name for the episode limit) as an alias of ``max_steps``."""
        shaping = kwargs.pop("shaping", None)
        if "max_cycles" in kwargs:
            cycles = kwargs.pop("max_cycles")
            if kwargs.setdefault("max_steps", cycles) != cycles:
                raise TypeError(
                    f"max_cycles={cycles} and max_steps={kwargs['max_steps']} disagree; "
                    "max_cycles is an alias of max_steps: give one"
                )
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise TypeError(f"unknown swordfight option(s) {unknown}; valid: {sorted(names)}")
        config = cls(**kwargs)
        if shaping is not None:
            r = config.rewards
            config = cls(
                **{**kwargs, "rewards": RewardConfig(**{**r.__dict__, "shaping": shaping})}
            )
        return config

    @property
    def dt(self) -> float:
        """Seconds per env step."""
        return TIMESTEP * self.frame_skip

    @property
    def proprio_dim(self) -> int:
        return len(proprio_names(self.opponent_state))


def proprio_names(opponent_state: bool = True) -> list[str]:
    """Name of every entry of the "proprio" vector, in order. Vectors are in the fighter's torso
    frame (x forward, z up when standing; MuJoCo sensors): egocentric, so side-agnostic."""
    names = [f"qpos/{j}" for j in JOINTS] + [f"qvel/{j}" for j in JOINTS] + ["torso_height"]
    keys = [key for key, *_ in OBS_SENSORS]
    if not opponent_state:
        keys = [k for k in keys if not k.startswith("opp_")]
    return names + [f"{k}/{axis}" for k in keys for axis in "xyz"]


def _event_table(layout: Layout, cross_guard_hits: bool = True) -> np.ndarray:
    """``(2, ngeom, ngeom)``: for attacker f, what a contact between geoms (a, b) means
    (`SwordfightConfig.cross_guard_hits`: whether the cross-guard is body)."""
    owner, kind = layout.geom_owner, layout.geom_kind
    n = len(owner)
    table = np.zeros((2, n, n), np.int8)
    on_target = kind == KIND_BODY
    if not cross_guard_hits:
        on_target &= np.array([part != "guard" for part in layout.geom_part])
    for f in (0, 1):
        sword = (owner == f) & (kind == KIND_SWORD)
        body = (owner == 1 - f) & on_target
        shield = (owner == 1 - f) & (kind == KIND_SHIELD)
        for target, code in ((body, _HIT), (shield, _BLOCK)):
            pair = sword[:, None] & target[None, :]
            table[f][pair | pair.T] = code
    return table


class SwordfightCore:
    """N independent swordfights over one compiled model.

    `reset(i, seed)` starts match i; `step(actions)` advances every match that is not done (a
    finished match stays frozen until it is reset). Results are fresh arrays every call.
    """

    def __init__(self, config: SwordfightConfig | None = None, num_matches: int = 1):
        self.config = config or SwordfightConfig()
        self.num_matches = n = int(num_matches)
        self.model = build_spec(self.config.arena_size).compile()
        self.layout = L = Layout.of(self.model)
        self.datas = [mujoco.MjData(self.model) for _ in range(n)]
        self.events_table = _event_table(L, self.config.cross_guard_hits)
        h, w = self.config.camera_height, self.config.camera_width
        cam_cls = RayCastCamera if self.config.camera == "raycast" else OpenGLCamera
        self.camera = cam_cls(self.model, L, h, w)
        self.reward_weights = self.config.rewards.weights()
        self.rngs = [np.random.default_rng(i) for i in range(n)]
        # Episode state, (N, ...) arrays.
        self.steps = np.zeros(n, np.int64)
        self.score = np.zeros((n, 2), np.int64)  # hits landed
        self.blocks = np.zeros((n, 2), np.int64)  # opponent blades stopped by this fighter's shield
        self.touching = np.zeros((n, 2, 3), bool)  # attacker f's blade on [_, body, shield] now
        self.dist = np.zeros(n)
        self.done = np.ones(n, bool)
        self.diverged = np.zeros(n, bool)
        # Each match's state is read as one raw row [qpos | qvel | sensordata]; these index it.
        nq, nv = self.model.nq, self.model.nv
        self._raw_width = nq + nv + self.model.nsensordata
        n_obs = 3 * sum(1 for k, *_ in OBS_SENSORS if self.config.opponent_state or "opp" not in k)
        self._proprio_index = np.concatenate(
            [
                L.joint_qpos,
                nq + L.joint_dof,
                nq + nv + L.world_sensor[:, 0, 2:3],
                nq + nv + L.obs_sensor[:, :n_obs],
            ],
            axis=1,
        )  # (2, D)
        # One gather reads the observation and the reward features: proprio columns, then
        # torso x, y, head z, pelvis z (world frame).
        self._gather_index = np.concatenate(
            [
                self._proprio_index,
                nq + nv + L.world_sensor[:, 0, :2],
                nq + nv + L.world_sensor[:, 1, 2:3],
                nq + nv + L.world_sensor[:, 2, 2:3],
            ],
            axis=1,
        )  # (2, D + 4)
        self._is_sword = L.geom_kind == KIND_SWORD
        self._proprio_dim = self.config.proprio_dim
        # Each match's state arrays, as views (MuJoCo allocates them once; a reset keeps them).
        self._state_views = [(d.qpos, d.qvel, d.sensordata) for d in self.datas]
        self._ctrl_views = [d.ctrl for d in self.datas]
        self._warning_counts = [d.warning.number for d in self.datas]
        self._neg_ctrl_low = -L.ctrl_low
        self._no_winner = np.full(n, -1)

    # ------------------------------------------------------------------ reset
    def reset(
        self, index: int, seed: int | None = None, start_distance: float | None = None
    ) -> None:
        """Start a new episode in match `index` (reseeding its generator when `seed` is given),
        the fighters `start_distance` apart (default: the config's; a training curriculum may
        start them closer)."""
        if seed is not None:
            self.rngs[index] = np.random.default_rng(seed)
        rng, cfg, L = self.rngs[index], self.config, self.layout
        d = self.datas[index]
        mujoco.mj_resetData(self.model, d)
        # Mirrored start: blue's pose is red's rotated 180 degrees about the vertical axis, so the
        # seeded noise is shared and neither side starts better placed.
        joint_noise = rng.normal(0.0, cfg.start_noise, NU)
        xy_noise = rng.normal(0.0, cfg.start_noise, 2)
        yaw_noise = rng.normal(0.0, cfg.start_noise)
        distance = cfg.start_distance if start_distance is None else start_distance
        for f, sign in ((0, -1.0), (1, 1.0)):
            adr = L.root_qpos[f]
            x, y = sign * (distance / 2 + xy_noise[0]), sign * xy_noise[1]
            yaw = yaw_noise + (0.0 if f == 0 else math.pi)
            d.qpos[adr : adr + 3] = (x, y, START_HEIGHT)
            d.qpos[adr + 3 : adr + 7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
            d.qpos[L.joint_qpos[f]] = np.clip(joint_noise, L.ctrl_low[f], L.ctrl_high[f])
        mujoco.mj_forward(self.model, d)
        self.steps[index] = 0
        self.score[index] = 0
        self.blocks[index] = 0
        self.touching[index] = False
        self.done[index] = False
        self.diverged[index] = False
        torso = d.xpos[L.torso]
        self.dist[index] = np.linalg.norm(torso[0, :2] - torso[1, :2])

    def reset_all(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Reset every match (match i seeded with ``seed + i``); return all observations."""
        for i in range(self.num_matches):
            self.reset(i, None if seed is None else seed + i)
        return self.observe()

    # ------------------------------------------------------------------ actions
    def action_to_ctrl(self, actions: np.ndarray) -> np.ndarray:
        """``(N, 2, 21)`` actions in [-1, 1] -> servo targets (radians).

        Piecewise linear so that the zero action is the upright reference pose (joint angle 0):
        [-1, 0] spans [low, 0] and [0, 1] spans [0, high] of each joint's range.
        """
        # a * (-low) is bit for bit -a * low: IEEE negation is exact.
        return actions * np.where(actions >= 0, self.layout.ctrl_high, self._neg_ctrl_low)

    def validate_actions(self, actions: np.ndarray) -> np.ndarray:
        """Check shape and finiteness (raising ValueError naming the fighter), then clip."""
        actions = np.asarray(actions, dtype=np.float64)
        expected = (self.num_matches, 2, NU)
        if actions.shape != expected:
            raise ValueError(f"actions must have shape {expected}, got {actions.shape}")
        if _count(np.isfinite(actions)) != actions.size:
            m, f = np.argwhere(~np.isfinite(actions).all(axis=2))[0]
            raise ValueError(f"action for fighter {FIGHTERS[f]!r} (match {m}) holds NaN or inf")
        clipped = np.maximum(actions, -1.0)
        return np.minimum(clipped, 1.0, out=clipped)

    # ------------------------------------------------------------------ step
    def step(self, actions: np.ndarray) -> dict[str, Any]:
        """Advance every running match by one env step (``frame_skip`` physics steps).

        Returns a dict of fresh arrays: ``obs`` ({"vision": (N,2,H,W,3), "proprio": (N,2,D)}),
        ``reward`` (N,2), ``terms`` (N,2,8) in `TERMS` order, ``terminated``/``truncated``
        (N,), ``diverged`` (N,), ``score``/``blocks`` (N,2), ``down`` (N,2: knocked down this
        step), ``events`` (a list per match of {"type", "attacker", "target", "part", "pos"}
        dicts, "pos" the world contact point in metres), ``winner`` (N,) -1 draw/none, 0, 1.

        A knocked-down fighter loses whatever the score; if both go down in the same step the
        score decides. Otherwise the fighter with more hits wins.
        """
        actions = self.validate_actions(actions)
        n, L, m = self.num_matches, self.layout, self.model
        running = ~self.done
        ctrl = self.action_to_ctrl(actions)
        new_hits = np.zeros((n, 2))
        new_blocks = np.zeros((n, 2))  # blades each fighter's shield stopped this step
        events: list[list[dict[str, Any]]] = [[] for _ in range(n)]
        skip = self.config.frame_skip
        all_running = _count(running) == n
        blew_up = False
        for i in range(n) if all_running else np.flatnonzero(running):
            d = self.datas[i]
            self._ctrl_views[i][L.actuator] = ctrl[i]
            # (mj_step2, mj_step1) x frame_skip, as dm_control steps: the same work as mj_step,
            # but it ends with positions, sensors, cameras and contacts computed for the state
            # reached, not one physics step behind it. The middle pairs are whole mj_steps.
            mujoco.mj_step2(m, d)
            if skip > 1:
                mujoco.mj_step(m, d, nstep=skip - 1)
            mujoco.mj_step1(m, d)
            # On NaN or huge values MuJoCo warns and resets the data (the counts restart at
            # reset); also catch a blow-up short of its limits (NaN compares false and fails).
            warned = self._warning_counts[i]
            unstable = warned[_BADQACC] or warned[_BADQPOS] or warned[_BADQVEL]
            if unstable or not _max(np.abs(self._state_views[i][1])) < _DIVERGED_SPEED:
                self.diverged[i] = blew_up = True
                continue
            if d.ncon:
                self._contacts(i, d, new_hits, new_blocks, events[i])
        # The common case, every match running and none blown up, skips the masks below (a match
        # that blew up earlier is done, so it is not running).
        all_live = all_running and not blew_up
        self.steps += 1 if all_running else running
        obs = self.observe()
        feats = self._features
        knocked_down = feats["head_height"] < self.config.knockdown_height
        live = running if all_live else running & ~self.diverged
        down = knocked_down if all_live else live[:, None] & knocked_down
        dist_prev = self.dist
        self.dist = (
            feats["dist"].copy() if all_running else np.where(running, feats["dist"], dist_prev)
        )
        terms = reward_terms(
            self.reward_weights,
            new_hits,
            down,
            feats["head_above_pelvis"],
            dist_prev,
            self.dist,
            _sum(actions * actions, axis=2) / NU,
            new_blocks,
            self._guard_cover() if self.reward_weights[_GUARD] else 0.0,
            self._balance_excess() if self.reward_weights[_BALANCE] else 0.0,
        )
        if not all_live:
            frozen = ~live
            if _count(frozen):
                terms[frozen] = 0.0
        reward = _sum(terms, axis=2)
        knocked = _any(down, axis=1)
        terminated = (_max(self.score, axis=1) >= self.config.hits_to_win) | knocked
        timeout = self.steps >= self.config.max_steps
        if all_live:
            truncated = ~terminated & timeout
        else:
            terminated &= running
            truncated = running & ~terminated & (timeout | self.diverged)
        ended = terminated | truncated
        self.done |= ended
        winner = self._no_winner.copy()  # -1: only meaningful where a match ended
        if _count(ended):
            lead = self.score[:, 0] - self.score[:, 1]
            winner[lead > 0], winner[lead < 0] = 0, 1
            one_down = down[:, 0] != down[:, 1]
            winner[one_down] = down[one_down, 0].astype(int)  # red down: blue (1) wins
        return {
            "obs": obs,
            "reward": reward,
            "terms": terms,
            "terminated": terminated,
            "truncated": truncated,
            "ended": ended,
            "diverged": self.diverged.copy(),
            "score": self.score.copy(),
            "blocks": self.blocks.copy(),
            "down": down,
            "events": events,
            "winner": winner,
        }

    def _contacts(
        self, i: int, d: mujoco.MjData, new_hits: np.ndarray, new_blocks: np.ndarray, events: list
    ) -> None:
        pairs = d.contact.geom  # (ncon, 2)
        if not _count(self._is_sword.take(pairs)) and not _count(self.touching[i]):
            return  # the common case: feet on the floor, no blade touching anything
        touching = np.zeros((2, 3), bool)
        first_target = [[-1, -1, -1], [-1, -1, -1]]
        first_contact = [[-1, -1, -1], [-1, -1, -1]]  # its index in d.contact
        for f in (0, 1):
            codes = self.events_table[f][pairs[:, 0], pairs[:, 1]]
            for code in (_HIT, _BLOCK):
                where = np.flatnonzero(codes == code)
                if len(where):
                    touching[f, code] = True
                    a, b = pairs[where[0]]
                    first_target[f][code] = b if self.layout.geom_owner[b] == 1 - f else a
                    first_contact[f][code] = where[0]
        # A blade on the shield is a block, even where it also grazes the body behind it.
        touching[:, _HIT] &= ~touching[:, _BLOCK]
        # A contact counts once: a new hit (or block) needs the blade to have left first.
        rising = touching & ~self.touching[i]
        self.touching[i] = touching
        for f, code in zip(*np.nonzero(rising), strict=True):
            target = 1 - f
            if code == _HIT:
                self.score[i, f] += 1
                new_hits[i, f] += 1
            else:
                self.blocks[i, target] += 1
                new_blocks[i, target] += 1
            events.append(
                {
                    "type": "hit" if code == _HIT else "block",
                    "attacker": FIGHTERS[f],
                    "target": FIGHTERS[target],
                    "part": self.layout.geom_part[first_target[f][code]],
                    "pos": tuple(float(x) for x in d.contact.pos[first_contact[f][code]]),
                }
            )

    def _guard_cover(self) -> np.ndarray:
        """``(N, 2)`` each fighter's `guard_cover` in the state just reached (the guard term's
        feature, computed only where that term has a weight)."""
        L = self.layout
        out = np.zeros((self.num_matches, 2))
        for i, d in enumerate(self.datas):
            out[i] = guard_cover(
                d.xpos[L.torso], d.site_xpos[L.sword_tip[::-1]], d.geom_xpos[L.shield]
            )
        return out

    def _balance_excess(self) -> np.ndarray:
        """``(N, 2)`` each fighter's `balance_excess` in the state just reached (computed only
        where the balance term has a weight). The torso is each fighter's root body, so its
        subtree's centre of mass is the fighter's, sword and shield included."""
        L, m = self.layout, self.model
        out = np.zeros((self.num_matches, 2))
        for i, d in enumerate(self.datas):
            mujoco.mj_subtreeVel(m, d)  # fills subtree_linvel; the dynamics never read it
            out[i] = balance_excess(
                d.subtree_com[L.torso], d.subtree_linvel[L.torso], d.geom_xpos[L.feet]
            )
        return out

    # ------------------------------------------------------------------ observations
    def observe(self) -> dict[str, np.ndarray]:
        """Fresh observations of every match: {"vision": (N,2,H,W,3) uint8, "proprio": (N,2,D)}."""
        n, D = self.num_matches, self._proprio_dim
        raw = np.empty((n, self._raw_width))
        for i, state in enumerate(self._state_views):
            np.concatenate(state, out=raw[i])  # [qpos | qvel | sensordata]
        vision = self.camera.render_all(self.datas)
        gathered = raw[:, self._gather_index]  # (N, 2, D + 4)
        proprio = gathered[..., :D].astype(np.float32)  # layout: proprio_names()
        if _count(np.isfinite(proprio)) != proprio.size:  # no NaN ever reaches an observation
            np.nan_to_num(proprio, copy=False, nan=0.0, posinf=1e6, neginf=-1e6)
        head = gathered[..., D + 2]  # (N, 2)
        torso_dxy = gathered[:, 0, D : D + 2] - gathered[:, 1, D : D + 2]  # (N, 2) red - blue
        self._features = {
            "dist": np.hypot(torso_dxy[:, 0], torso_dxy[:, 1]),
            "head_above_pelvis": head - gathered[..., D + 3],
            "head_height": head,
        }
        return {"vision": vision, "proprio": proprio}

    # ------------------------------------------------------------------ drawing
    def head_heights(self) -> np.ndarray:
        """``(N, 2)`` head heights above the floor, metres (from the last observation)."""
        return self._features["head_height"].copy()

    def close(self) -> None:
        if isinstance(self.camera, OpenGLCamera):
            self.camera.close()


__all__ = ["SwordfightConfig", "SwordfightCore", "NU", "TERMS", "proprio_names"]
