"""The live view of ``render_mode="human"``: the fight streamed to a Rerun viewer as it plays.

Where the stream goes is decided on the first frame:

1. a Rerun viewer already listening on ``127.0.0.1:9876`` (Rerun's default port: one you started
   with ``rerun``, or one on your own machine reached from a remote one through
   ``ssh -R 9876:localhost:9876``): connect to it;
2. else, where there is a display: spawn a viewer (the ``rerun`` executable rerun-sdk installs);
3. else (headless, as in CI): nothing is shown and one warning says so. Nothing is buffered
   either, so a long headless run in human mode does not grow in memory.

Drawn: every body's shapes (the env's `arena.env.drawing.Shape` list, logged once, static) posed
each frame (``/red/body/<part>``), both head cameras (``/red/camera``) and the score
(``/score/red``), on a ``frame`` timeline (env steps and resets since the env was made) and a
``time`` one (seconds, ``dt`` per frame). Rerun is imported on the first frame only: the env's
other modes do not need it.
"""

from __future__ import annotations

import logging
import os
import socket
import sys
import uuid
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from arena.env.drawing import Shape

log = logging.getLogger(__name__)

VIEWER_PORT = 9876  #: Rerun's default gRPC port, where a running viewer listens


def _viewer_listening(port: int = VIEWER_PORT) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def _has_display() -> bool:
    if sys.platform != "linux":
        return True  # macOS and Windows always have a desktop to open a window on
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def attach_viewer(rec: Any) -> str | None:
    """Send `rec` to a live viewer (see the module docstring); return where, or None if none."""
    if _viewer_listening():
        url = f"rerun+http://127.0.0.1:{VIEWER_PORT}/proxy"
        rec.connect_grpc(url)
        return url
    if _has_display():
        try:
            rec.spawn(port=VIEWER_PORT, memory_limit="25%")
        except Exception as exc:  # no rerun executable, or it failed to start
            log.warning("render_mode='human': could not spawn a Rerun viewer (%s)", exc)
            return None
        return "a spawned Rerun viewer"
    return None


def _quat_xyzw(wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo's (w, x, y, z) -> Rerun's (x, y, z, w); works on (..., 4)."""
    return np.concatenate([wxyz[..., 1:], wxyz[..., :1]], axis=-1)


def _archetype(kind: str, shapes: Sequence[Shape]) -> Any:
    """One Rerun archetype for the shapes of one kind on one body, in the body frame."""
    import rerun as rr

    quat = np.array([s.quat for s in shapes], dtype=np.float64)  # (S, 4) wxyz
    pos = np.array([s.pos for s in shapes], dtype=np.float64)  # (S, 3)
    common = {
        "quaternions": _quat_xyzw(quat),
        "colors": [s.color for s in shapes],
        "labels": [s.name for s in shapes],
        "show_labels": False,
    }
    if kind == "capsule":
        # MuJoCo's capsule is centred on its pos, half length along local z; Rerun's starts at
        # its translation and runs `length` along +z: start at pos - R(quat) (0, 0, half).
        radius, half = (np.array([s.size[i] for s in shapes]) for i in (0, 1))
        w, u = quat[:, :1], quat[:, 1:]
        z = np.zeros_like(pos)
        z[:, 2] = half
        start = pos - (z + 2.0 * np.cross(u, np.cross(u, z) + w * z))
        return rr.Capsules3D(lengths=2 * half, radii=radius, translations=start, **common)
    if kind == "box":
        return rr.Boxes3D(
            half_sizes=[s.size for s in shapes], centers=pos, fill_mode="solid", **common
        )
    return rr.Ellipsoids3D(  # sphere
        half_sizes=[(s.size[0],) * 3 for s in shapes], centers=pos, fill_mode="solid", **common
    )


class LiveView:
    """A Rerun recording stream fed one frame per `frame` call; see the module docstring."""

    def __init__(self, bodies: Sequence[str], shapes: Sequence[Shape], dt: float):
        self.bodies, self.shapes, self.dt = list(bodies), list(shapes), dt
        self.rec: Any = None
        self.target: str | None = None
        self._opened = False

    def _open(self) -> None:
        import rerun as rr

        self._opened = True
        rec = rr.RecordingStream("swordfight_v0", recording_id=uuid.uuid4())
        self.target = attach_viewer(rec)
        if self.target is None:
            log.warning(
                "render_mode='human': no display and no Rerun viewer listening on port %d, so "
                "nothing is shown. Start one with `rerun` (or forward it with "
                "`ssh -R %d:localhost:%d`), or use render_mode='rgb_array'.",
                VIEWER_PORT,
                VIEWER_PORT,
                VIEWER_PORT,
            )
            rec.disconnect()
            return
        log.info("render_mode='human': streaming to %s", self.target)
        groups: dict[tuple[int, str], list[Shape]] = {}
        for s in self.shapes:
            groups.setdefault((s.body, s.kind), []).append(s)
        for (body, kind), shapes in groups.items():
            rec.log(self.bodies[body], _archetype(kind, shapes), static=True)
        self.rec = rec

    def frame(
        self,
        index: int,
        pos: np.ndarray,
        quat: np.ndarray,
        images: Mapping[str, np.ndarray],
        score: Mapping[str, int],
    ) -> None:
        """Log frame `index` (a second call with the same index redraws it): body poses `pos`
        (B, 3) and `quat` (B, 4, wxyz), head camera images (colour -> (H, W, 3) uint8) and the
        score (colour -> hits)."""
        if not self._opened:
            self._open()
        if self.rec is None:
            return
        import rerun as rr

        rec = self.rec
        rec.set_time("frame", sequence=index)
        rec.set_time("time", duration=index * self.dt)
        q = _quat_xyzw(np.asarray(quat))
        for b, body in enumerate(self.bodies):
            rec.log(body, rr.Transform3D(translation=pos[b], quaternion=q[b]))
        for colour, img in images.items():
            rec.log(f"{colour}/camera", rr.Image(img))
        for colour, hits in score.items():
            rec.log(f"score/{colour}", rr.Scalars(float(hits)))

    def close(self) -> None:
        if self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()
            self.rec = None
