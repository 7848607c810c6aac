"""Head cameras: a ray-cast camera (default, no OpenGL) and an OpenGL one.

Both paint the scene *egocentrically*: the viewer's own geoms in "self" colours and the other
fighter's in "opponent" colours, whatever their team. Red's view of a situation therefore equals
blue's view of the mirrored situation, and one policy can play either colour.

The ray-cast camera shoots one ray per pixel with `mujoco.mj_multiRay` and colours each hit by
its geom's class, darkened with distance: fast (about 19,000 10x10 images/s), no OpenGL, and
identical on every machine.
"""

from __future__ import annotations

import mujoco
import numpy as np

from arena.env.physics import KIND_BODY, KIND_SHIELD, KIND_SWORD, Layout

# Egocentric palette (RGB, 0-1). Classes: 0 floor, 1 wall, 2 self body, 3 self sword, 4 self shield,
# 5 opponent body, 6 opponent sword, 7 opponent shield, 8 sky (no hit).
PALETTE = np.array(
    [
        [0.42, 0.45, 0.40],  # floor
        [0.55, 0.50, 0.45],  # walls
        [0.20, 0.45, 0.85],  # self body
        [0.85, 0.87, 0.90],  # self sword
        [0.35, 0.75, 0.95],  # self shield
        [0.90, 0.25, 0.20],  # opponent body
        [1.00, 0.95, 0.55],  # opponent sword
        [0.95, 0.60, 0.10],  # opponent shield
        [0.60, 0.75, 0.90],  # sky
    ],
    dtype=np.float64,
)
SKY = 8
CUTOFF = 12.0  #: metres; geoms further away are not seen
_SHADE = 0.6  #: brightness lost at the cutoff distance
_BINS = 64  #: distance shading levels


def geom_classes(layout: Layout, viewer: int) -> np.ndarray:
    """``(ngeom + 1,)`` palette class of each geom as seen by fighter `viewer`; index -1 is sky."""
    owner, kind = layout.geom_owner, layout.geom_kind
    cls = np.where(np.arange(len(owner)) == 0, 0, 1)  # geom 0 is the floor, other world geoms walls
    for who, offset in ((viewer, 2), (1 - viewer, 5)):
        mine = owner == who
        cls = np.where(mine & (kind == KIND_BODY), offset, cls)
        cls = np.where(mine & (kind == KIND_SWORD), offset + 1, cls)
        cls = np.where(mine & (kind == KIND_SHIELD), offset + 2, cls)
    return np.append(cls, SKY)


def ray_directions(height: int, width: int, fovy_deg: float) -> np.ndarray:
    """``(H*W, 3)`` unit ray directions in the camera frame (MuJoCo cameras look along -z)."""
    t = np.tan(np.radians(fovy_deg) / 2)
    ys = (1 - 2 * (np.arange(height) + 0.5) / height) * t
    xs = (2 * (np.arange(width) + 0.5) / width - 1) * t * width / height
    gx, gy = np.meshgrid(xs, ys)  # row 0 is the top of the image
    dirs = np.stack([gx, gy, -np.ones_like(gx)], axis=-1).reshape(-1, 3)
    return dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


class RayCastCamera:
    """Renders the fighters' head cameras by ray casting, shading many images in one pass."""

    def __init__(self, model: mujoco.MjModel, layout: Layout, height: int, width: int):
        self.model, self.layout, self.hw = model, layout, (height, width)
        self.dirs = ray_directions(height, width, float(model.cam_fovy[layout.camera[0]]))
        self.n = height * width
        # (2, ngeom + 1) palette class of each geom per viewer; geom id -1 (a miss) is the sky.
        self.classes = np.stack([geom_classes(layout, v) for v in (0, 1)])
        self._viewers = np.arange(2)[:, None]
        # Colour lookup table (class, distance bin) -> RGB, so shading is one gather.
        bins = (np.arange(_BINS) + 0.5) / _BINS  # fraction of the cutoff distance
        lut = PALETTE[:, None, :] * (1.0 - _SHADE * bins)[None, :, None]
        lut[SKY] = PALETTE[SKY]  # the sky is not shaded (misses report distance -1)
        self.lut = np.round(lut * 255).astype(np.uint8)  # (classes, _BINS, 3)
        self._vec = np.empty((self.n, 3))
        self._buffers: tuple[np.ndarray, np.ndarray] | None = None

    def cast(self, data: mujoco.MjData, viewer: int, geomid: np.ndarray, dist: np.ndarray) -> None:
        """Cast fighter `viewer`'s rays; write hit geom ids and distances ((H*W,) each)."""
        cam = self.layout.camera[viewer]
        np.dot(self.dirs, data.cam_xmat[cam].reshape(3, 3).T, out=self._vec)  # world directions
        mujoco.mj_multiRay(
            self.model,
            data,
            data.cam_xpos[cam],
            self._vec.reshape(-1),
            None,
            True,
            int(self.layout.head[viewer]),
            geomid,
            dist,
            None,
            self.n,
            CUTOFF,
        )

    def shade(self, geomid: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """``(..., 2, H*W)`` hits of both viewers -> ``(..., 2, H, W, 3)`` uint8 images."""
        cls = self.classes[self._viewers, geomid]
        dist_bin = np.minimum((dist * (_BINS / CUTOFF)).astype(np.intp), _BINS - 1)
        return self.lut[cls, dist_bin].reshape(*geomid.shape[:-1], *self.hw, 3)

    def render_all(self, datas: list[mujoco.MjData], out: np.ndarray | None = None) -> np.ndarray:
        """Both head cameras of every match, ``(N, 2, H, W, 3)`` uint8: into `out` if given,
        else a fresh array; returned either way."""
        n = len(datas)
        if self._buffers is None or len(self._buffers[0]) != n:
            self._buffers = (np.empty((n, 2, self.n), np.int32), np.empty((n, 2, self.n)))
        geomid, dist = self._buffers
        for i, d in enumerate(datas):
            self.cast(d, 0, geomid[i, 0], dist[i, 0])
            self.cast(d, 1, geomid[i, 1], dist[i, 1])
        images = self.shade(geomid, dist)  # a fresh array
        if out is None:
            return images
        out[...] = images
        return out

    def render(self, data: mujoco.MjData, viewer: int, out: np.ndarray) -> None:
        """Fighter `viewer`'s image into `out` ((H, W, 3) uint8)."""
        geomid, dist = np.empty((2, self.n), np.int32), np.full((2, self.n), -1.0)
        geomid[1 - viewer] = -1
        self.cast(data, viewer, geomid[viewer], dist[viewer])
        out[...] = self.shade(geomid, dist)[viewer]


class OpenGLCamera:
    """Renders head cameras with `mujoco.Renderer` and cheap visual settings.

    Geom colours are swapped to the egocentric palette for each viewer (and restored after), so
    the images are as side-agnostic as the ray-cast ones. Needs an OpenGL context: set
    ``MUJOCO_GL=egl`` (headless GPU/Mesa) or ``osmesa``.
    """

    def __init__(self, model: mujoco.MjModel, layout: Layout, height: int, width: int):
        self.model, self.layout = model, layout
        try:
            self.renderer = mujoco.Renderer(model, height, width)
        except Exception as exc:  # no GL context
            raise RuntimeError(
                f"camera='opengl' needs OpenGL, which failed to start ({exc}). Set MUJOCO_GL=egl "
                "(or MUJOCO_GL=osmesa) before importing mujoco, or use camera='raycast'."
            ) from exc
        flags = self.renderer.scene.flags
        for flag in (
            mujoco.mjtRndFlag.mjRND_SHADOW,
            mujoco.mjtRndFlag.mjRND_REFLECTION,
            mujoco.mjtRndFlag.mjRND_SKYBOX,
            mujoco.mjtRndFlag.mjRND_FOG,
        ):
            flags[flag] = 0
        self.rgba = []
        for viewer in (0, 1):
            rgba = np.ones((model.ngeom, 4), np.float32)
            rgba[:, :3] = PALETTE[geom_classes(layout, viewer)[:-1]]
            self.rgba.append(rgba)

    def render(self, data: mujoco.MjData, viewer: int, out: np.ndarray) -> None:
        original = self.model.geom_rgba.copy()
        self.model.geom_rgba[:] = self.rgba[viewer]
        try:
            self.renderer.update_scene(data, camera=int(self.layout.camera[viewer]))
            out[...] = self.renderer.render()
        finally:
            self.model.geom_rgba[:] = original

    def render_all(self, datas: list[mujoco.MjData], out: np.ndarray | None = None) -> np.ndarray:
        """Both head cameras of every match, ``(N, 2, H, W, 3)`` uint8: into `out` if given,
        else a fresh array; returned either way."""
        if out is None:
            h, w = self.renderer.height, self.renderer.width
            out = np.empty((len(datas), 2, h, w, 3), np.uint8)
        for i, d in enumerate(datas):
            self.render(d, 0, out[i, 0])
            self.render(d, 1, out[i, 1])
        return out

    def close(self) -> None:
        self.renderer.close()


class SceneCamera:
    """The third-person view of ``render_mode="rgb_array"``: the whole arena from above one side,
    through `mujoco.Renderer` (OpenGL, opened on the first frame)."""

    def __init__(self, model: mujoco.MjModel, arena_size: float, height=480, width=640):
        self.model, self.height, self.width = model, height, width
        self.camera = mujoco.MjvCamera()
        self.camera.lookat[:] = (0.0, 0.0, 0.8)
        self.camera.distance = 2.2 * arena_size
        self.camera.elevation, self.camera.azimuth = -25.0, 90.0
        self.renderer: mujoco.Renderer | None = None

    def eye(self) -> tuple[np.ndarray, np.ndarray]:
        """The camera's position and the point it looks at, world frame (what a 3D viewer needs
        to start from the same view)."""
        c = self.camera
        lookat = np.array(c.lookat, dtype=np.float64)
        el, az = np.radians(c.elevation), np.radians(c.azimuth)
        forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        return lookat - c.distance * forward, lookat

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """One (height, width, 3) uint8 frame of `data`."""
        if self.renderer is None:
            try:
                self.renderer = mujoco.Renderer(self.model, self.height, self.width)
            except Exception as exc:
                raise RuntimeError(
                    f"render_mode='rgb_array' needs OpenGL, which failed to start ({exc}). Set "
                    "MUJOCO_GL=egl (or MUJOCO_GL=osmesa) before importing mujoco."
                ) from exc
        self.renderer.update_scene(data, camera=self.camera)
        return self.renderer.render()

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
