"""The small interface an env offers so the match recorder can draw it.

The recorder knows nothing about swords: any env whose ``unwrapped`` object implements `Drawable`
gets its bodies drawn in Rerun. Shapes are static and attached to a body; each step the env gives
every body's world pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Shape:
    """One static shape fixed to a body, in that body's frame."""

    body: int  #: index into `Drawable.draw_bodies()`
    kind: Literal["capsule", "box", "sphere"]
    #: capsule: (radius, half_length) along the local z axis; box: half sizes (x, y, z);
    #: sphere: (radius,)
    size: tuple[float, ...]
    pos: tuple[float, float, float]  #: offset from the body frame, metres
    quat: tuple[float, float, float, float]  #: rotation from the body frame, (w, x, y, z)
    color: tuple[int, int, int]  #: RGB, 0-255
    name: str = ""  #: readable name (e.g. the MJCF geom name)


@runtime_checkable
class Drawable(Protocol):
    """What the recorder needs from an env to draw it."""

    def draw_bodies(self) -> list[str]:
        """Entity paths of the bodies, e.g. ``"red/body/torso"``; the order indexes poses."""

    def draw_shapes(self) -> list[Shape]:
        """Every static shape, each attached to one body."""

    def draw_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Current world poses: positions ``(n_bodies, 3)`` and quaternions ``(n_bodies, 4)`` wxyz.

        Returns fresh arrays (the caller may keep them)."""
