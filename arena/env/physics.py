"""Scene assembly with `mujoco.MjSpec` and named accessors for the two fighters.

The fighter in ``assets/fighter.xml`` is attached twice, with prefixes ``red/`` and ``blue/``, to a
world holding a floor and four walls. `Layout` gathers every index the simulation core needs
(joint addresses, body and geom ids, actuator ranges) as arrays shaped ``(2, ...)`` — fighter 0 is
red, fighter 1 is blue — so the core reads both fighters with one fancy-index per quantity.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import mujoco
import numpy as np

FIGHTERS = ("red", "blue")
ASSET = Path(__file__).parent / "assets" / "fighter.xml"

#: The 21 actuated joints, in the DeepMind humanoid's order.
JOINTS = (
    "abdomen_z",
    "abdomen_y",
    "abdomen_x",
    "right_hip_x",
    "right_hip_z",
    "right_hip_y",
    "right_knee",
    "right_ankle_y",
    "right_ankle_x",
    "left_hip_x",
    "left_hip_z",
    "left_hip_y",
    "left_knee",
    "left_ankle_y",
    "left_ankle_x",
    "right_shoulder1",
    "right_shoulder2",
    "right_elbow",
    "left_shoulder1",
    "left_shoulder2",
    "left_elbow",
)

TIMESTEP = 0.005  #: physics step, seconds (200 Hz)
FRAME_SKIP = 5  #: physics steps per env step: the agents act at 40 Hz (0.025 s per env step)

# Collision bits: a contact happens when (contype_a & conaffinity_b) | (contype_b & conaffinity_a).
# World geoms (floor, walls) use bit 0, red bit 1, blue bit 2: each fighter collides with the world
# and the other fighter, never with itself.
_WORLD_BIT, _FIGHTER_BITS = 1, (2, 4)

_TINTS = ((1.25, 0.6, 0.55), (0.55, 0.75, 1.35))  # team colours for third-person views

# Geom kinds, for hits and blocks.
KIND_WORLD, KIND_BODY, KIND_SWORD, KIND_SHIELD = 0, 1, 2, 3


def _fighter_spec() -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(ASSET))
    # Map each servo's ctrl range onto its joint's range (the env maps actions onto ctrl).
    joints = {j.name: j for j in spec.joints}
    for act in spec.actuators:
        act.ctrlrange = np.deg2rad(joints[act.target].range)
        act.ctrllimited = 1
    return spec


def build_spec(arena_size: float = 3.0, wall_height: float = 0.5) -> mujoco.MjSpec:
    """The two-fighter scene: floor, four walls at ``+-arena_size`` metres, red and blue."""
    spec = mujoco.MjSpec()
    spec.modelname = "swordfight"
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.quality.shadowsize = 0
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480
    world = spec.worldbody
    light = world.add_light()
    light.pos, light.dir, light.castshadow = [0, 0, 4], [0, 0, -1], False

    def world_geom(**kw) -> None:
        g = world.add_geom(**kw)
        g.contype, g.conaffinity = _WORLD_BIT, _FIGHTER_BITS[0] | _FIGHTER_BITS[1]

    world_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[arena_size, arena_size, 0.1],
        rgba=[0.42, 0.45, 0.40, 1],
    )
    wall_t = 0.05
    for name, pos, size in (
        (
            "wall_px",
            [arena_size + wall_t, 0, wall_height],
            [wall_t, arena_size + 2 * wall_t, wall_height],
        ),
        (
            "wall_nx",
            [-arena_size - wall_t, 0, wall_height],
            [wall_t, arena_size + 2 * wall_t, wall_height],
        ),
        ("wall_py", [0, arena_size + wall_t, wall_height], [arena_size, wall_t, wall_height]),
        ("wall_ny", [0, -arena_size - wall_t, wall_height], [arena_size, wall_t, wall_height]),
    ):
        world_geom(
            name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos, size=size, rgba=[0.55, 0.5, 0.45, 1]
        )

    for i, colour in enumerate(FIGHTERS):
        frame = world.add_frame()
        spec.attach(_fighter_spec(), prefix=f"{colour}/", frame=frame)
        tint = np.array(_TINTS[i])
        for g in spec.geoms:
            if g.name.startswith(f"{colour}/"):
                if g.name.partition("/")[2] not in ("sword", "shield", "guard"):
                    g.rgba = np.append(np.clip(np.asarray(g.rgba[:3]) * tint, 0, 1), 1.0)
                g.contype = _FIGHTER_BITS[i]
                g.conaffinity = _WORLD_BIT | _FIGHTER_BITS[1 - i]
    _add_sensors(spec)
    return spec


#: Observation sensors of each fighter, in "proprio" order after the joint angles and velocities
#: (computed by MuJoCo in C, egocentric: in the fighter's torso frame). (name, type, object,
#: reference) with "self"/"opp" standing for the fighter and its opponent. XBODY is a body's own
#: frame (BODY would be its inertial frame).
_S, _O = mujoco.mjtSensor, mujoco.mjtObj
_SELF, _OPP = (_O.mjOBJ_XBODY, "self/torso"), (_O.mjOBJ_XBODY, "opp/torso")
OBS_SENSORS = (
    ("up", _S.mjSENS_FRAMEZAXIS, (_O.mjOBJ_XBODY, "world"), _SELF),
    ("vel", _S.mjSENS_VELOCIMETER, (_O.mjOBJ_SITE, "self/torso_site"), None),
    ("angvel", _S.mjSENS_GYRO, (_O.mjOBJ_SITE, "self/torso_site"), None),
    ("sword_tip", _S.mjSENS_FRAMEPOS, (_O.mjOBJ_SITE, "self/sword_tip"), _SELF),
    ("opp_pos", _S.mjSENS_FRAMEPOS, _OPP, _SELF),
    ("opp_vel", _S.mjSENS_FRAMELINVEL, _OPP, _SELF),
    ("opp_heading", _S.mjSENS_FRAMEXAXIS, _OPP, _SELF),
    ("opp_sword_tip", _S.mjSENS_FRAMEPOS, (_O.mjOBJ_SITE, "opp/sword_tip"), _SELF),
)
#: World positions for rewards and bookkeeping (not observed).
WORLD_SENSORS = ("torso", "head", "pelvis")
#: each fighter's foot capsules, two per foot (the balance term's support)
FOOT_GEOMS = ("right_right_foot", "left_right_foot", "left_left_foot", "right_left_foot")


def _add_sensors(spec: mujoco.MjSpec) -> None:
    for i, colour in enumerate(FIGHTERS):
        other = FIGHTERS[1 - i]

        def name(ref: str, colour: str = colour, other: str = other) -> str:
            return ref.replace("self/", f"{colour}/").replace("opp/", f"{other}/")

        for key, kind, (objtype, obj), ref in OBS_SENSORS:
            sensor = spec.add_sensor(
                name=f"{colour}/obs_{key}", type=kind, objtype=objtype, objname=name(obj)
            )
            if ref is not None:
                sensor.reftype, sensor.refname = ref[0], name(ref[1])
        for body in WORLD_SENSORS:
            spec.add_sensor(
                name=f"{colour}/world_{body}",
                type=_S.mjSENS_FRAMEPOS,
                objtype=_O.mjOBJ_XBODY,
                objname=f"{colour}/{body}",
            )


@lru_cache(maxsize=8)
def build_model(arena_size: float = 3.0) -> mujoco.MjModel:
    """Compile (and cache) the scene. Treat the returned model as read-only."""
    return build_spec(arena_size).compile()


def _id(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        raise KeyError(f"{name!r} not found in the swordfight model")
    return i


@dataclass(frozen=True)
class Layout:
    """Indices into the model for both fighters; every array's first axis is the fighter."""

    root_qpos: np.ndarray  # (2,) address of each free joint's 7 qpos
    root_dof: np.ndarray  # (2,) address of each free joint's 6 dofs
    joint_qpos: np.ndarray  # (2, 21)
    joint_dof: np.ndarray  # (2, 21)
    actuator: np.ndarray  # (2, 21) actuator ids in JOINTS order
    ctrl_low: np.ndarray  # (2, 21) radians
    ctrl_high: np.ndarray  # (2, 21) radians
    torso: np.ndarray  # (2,) body ids
    head: np.ndarray  # (2,)
    pelvis: np.ndarray  # (2,)
    camera: np.ndarray  # (2,) camera ids
    sword_tip: np.ndarray  # (2,) site ids
    shield: np.ndarray  # (2,) geom ids
    feet: np.ndarray  # (2, 4) geom ids of the foot capsules
    geom_owner: np.ndarray  # (ngeom,) -1 world, 0 red, 1 blue
    geom_kind: np.ndarray  # (ngeom,) KIND_*
    fighter_bodies: np.ndarray  # (2, nbody_per_fighter) body ids
    geom_part: tuple[str, ...]  # (ngeom,) readable part name ("torso", "sword", "floor")
    obs_sensor: np.ndarray  # (2, 3 * len(OBS_SENSORS)) sensordata indices, OBS_SENSORS order
    world_sensor: np.ndarray  # (2, len(WORLD_SENSORS), 3) sensordata indices of world positions

    @classmethod
    def of(cls, model: mujoco.MjModel) -> Layout:
        J, B, G = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_GEOM
        A = mujoco.mjtObj.mjOBJ_ACTUATOR
        root = [_id(model, J, f"{c}/root") for c in FIGHTERS]
        joints = np.array([[_id(model, J, f"{c}/{j}") for j in JOINTS] for c in FIGHTERS])
        actuator = np.array([[_id(model, A, f"{c}/{j}") for j in JOINTS] for c in FIGHTERS])
        body = lambda name: np.array([_id(model, B, f"{c}/{name}") for c in FIGHTERS])  # noqa: E731

        owner = np.full(model.ngeom, -1, np.int64)
        kind = np.full(model.ngeom, KIND_WORLD, np.int64)
        parts = []
        for g in range(model.ngeom):
            name = mujoco.mj_id2name(model, G, g) or f"geom{g}"
            colour, _, part = name.partition("/")
            if colour in FIGHTERS:
                owner[g] = FIGHTERS.index(colour)
                kind[g] = {"sword": KIND_SWORD, "shield": KIND_SHIELD}.get(part, KIND_BODY)
                parts.append(part)
            else:
                parts.append(name)
        bodies = [
            [
                b
                for b in range(model.nbody)
                if (mujoco.mj_id2name(model, B, b) or "").startswith(f"{c}/")
            ]
            for c in FIGHTERS
        ]

        def sensor(name: str) -> np.ndarray:
            i = _id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
            return model.sensor_adr[i] + np.arange(model.sensor_dim[i])

        obs_sensor = np.array(
            [
                np.concatenate([sensor(f"{c}/obs_{key}") for key, *_ in OBS_SENSORS])
                for c in FIGHTERS
            ]
        )
        world_sensor = np.array(
            [[sensor(f"{c}/world_{b}") for b in WORLD_SENSORS] for c in FIGHTERS]
        )
        return cls(
            obs_sensor=obs_sensor,
            world_sensor=world_sensor,
            root_qpos=model.jnt_qposadr[root],
            root_dof=model.jnt_dofadr[root],
            joint_qpos=model.jnt_qposadr[joints],
            joint_dof=model.jnt_dofadr[joints],
            actuator=actuator,
            ctrl_low=model.actuator_ctrlrange[actuator, 0].copy(),
            ctrl_high=model.actuator_ctrlrange[actuator, 1].copy(),
            torso=body("torso"),
            head=body("head"),
            pelvis=body("pelvis"),
            camera=np.array(
                [_id(model, mujoco.mjtObj.mjOBJ_CAMERA, f"{c}/head_cam") for c in FIGHTERS]
            ),
            sword_tip=np.array(
                [_id(model, mujoco.mjtObj.mjOBJ_SITE, f"{c}/sword_tip") for c in FIGHTERS]
            ),
            shield=np.array([_id(model, G, f"{c}/shield") for c in FIGHTERS]),
            feet=np.array([[_id(model, G, f"{c}/{g}") for g in FOOT_GEOMS] for c in FIGHTERS]),
            geom_owner=owner,
            geom_kind=kind,
            fighter_bodies=np.array(bodies),
            geom_part=tuple(parts),
        )
