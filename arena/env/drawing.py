"""The shapes the swordfight env exposes for drawing (read by `matches.recorder` through its
`matches.drawing.Drawable` protocol; the env imports nothing of the recorder's)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class Shape:
    """One static shape fixed to a body, in that body's frame."""

    body: int  #: index into ``draw_bodies()``; -1 for the world (``draw_scenery()``)
    kind: Literal["capsule", "box", "sphere"]
    #: capsule: (radius, half_length) along the local z axis; box: half sizes (x, y, z);
    #: sphere: (radius,)
    size: tuple[float, ...]
    pos: tuple[float, float, float]  #: offset from the body frame, metres
    quat: tuple[float, float, float, float]  #: rotation from the body frame, (w, x, y, z)
    color: tuple[int, int, int]  #: RGB, 0-255
    name: str = ""  #: readable name (e.g. the MJCF geom name)
