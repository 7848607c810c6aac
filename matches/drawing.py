"""What the match recorder reads from an env to draw it, as structural protocols.

The recorder knows nothing about swords: any env whose ``unwrapped`` object has the three
`Drawable` methods gets its bodies drawn in Rerun. Shapes are static and attached to a body; each
step the env gives every body's world pose. An env may also have the `Scenery` methods: the
world-fixed shapes (floor, walls) and where the 3D view's eye starts. The env owns the concrete
shape type (for the swordfight env, `arena.env.drawing.Shape`); this package only states what it
reads of it. The world frame has z up, as in MuJoCo.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, Protocol, runtime_checkable

import numpy as np


class ShapeLike(Protocol):
    """One static shape fixed to a body, in that body's frame."""

    body: int  #: index into `Drawable.draw_bodies()` (ignored for `Scenery.draw_scenery()`)
    kind: Literal["capsule", "box", "sphere"]
    #: capsule: (radius, half_length) along the local z axis; box: half sizes; sphere: (radius,)
    size: tuple[float, ...]
    pos: tuple[float, float, float]  #: offset from the body frame, metres
    quat: tuple[float, float, float, float]  #: rotation from the body frame, (w, x, y, z)
    color: tuple[int, int, int]  #: RGB, 0-255
    name: str  #: readable name (e.g. the MJCF geom name)


@runtime_checkable
class Drawable(Protocol):
    """What the recorder needs from an env to draw it."""

    def draw_bodies(self) -> list[str]:
        """Entity paths of the bodies, e.g. ``"red/body/torso"``; the order indexes poses."""

    def draw_shapes(self) -> Sequence[ShapeLike]:
        """Every static shape, each attached to one body."""

    def draw_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Current world poses: positions ``(n_bodies, 3)`` and quaternions ``(n_bodies, 4)`` wxyz.

        Returns fresh arrays (the caller may keep them)."""


@runtime_checkable
class Scenery(Protocol):
    """Optional: what the recorder draws of the world around the bodies, and from where."""

    def draw_scenery(self) -> Sequence[ShapeLike]:
        """Static shapes fixed to the world (floor, walls), in the world frame."""

    def draw_eye(self) -> tuple[np.ndarray, np.ndarray]:
        """Where the 3D view's eye starts: its position ``(3,)`` and the point it looks at
        ``(3,)``, world frame, metres."""
