"""Record a match to a Rerun ``.rrd`` file, buffered in numpy and written in columns at the end.

What is drawn comes from the env (`matches.drawing.Drawable` on ``env.unwrapped``); an env
without it still gets its cameras, rewards, score, events and actions recorded. Entity paths:

- ``/red/body/<part>``: the body's static shapes (Capsules3D / Boxes3D / Ellipsoids3D, in the
  body frame, logged once) and its world pose per step (Transform3D),
- ``/red/camera``: the head camera image per step,
- ``/score/red``, ``/reward/red/<term>``, ``/reward/red/total``, ``/action/red``: Scalars (the
  score line in the fighter's colour, `SERIES_COLOUR`),
- ``/events``: TextLog lines for hits, blocks and the result, naming the body part,
- ``/contacts``: Points3D at the contact point of each hit (orange) and block (cyan), shown for
  `MARK_SECONDS` from the step it happened (events that carry a ``"pos"``),
- ``/scene/<name>``: the world-fixed shapes (floor, walls) of an env with `Scenery`, static,
- ``/match``: a static TextDocument with the entrants, seed and result.

The file carries a default blueprint (`blueprint`): the 3D scene (its eye where the env's
``draw_eye`` puts it), both head cameras, the score and reward-term plots and the event log, on
the ``time`` timeline, the blueprint and selection panels folded away
(`tools/replay_screenshot.py` shows it in the web viewer). Timelines ``step`` (env steps; 0 is
the state after reset) and ``time`` (seconds, ``env.dt`` per step, 1 if the env has no ``dt``).
Logging a whole match with `send_columns` costs about 120 us per frame against 1-5 ms per frame
with one `log` call per step (DESIGN.md), hence the buffers.
Each recorder owns its own `rr.RecordingStream`, so matches recorded in parallel worker processes
never share a stream. The stream is encoded in memory and the bytes are written by this module
(a temp file, then a rename), never by Rerun's file sink: that sink only logs a failed write (a
full disk left a truncated file renamed into place, or a flush that never returned). Before
writing, the recorder checks that the folder has room for the file and `RESERVE_BYTES` more;
too little room, or any write error, raises `OSError` and leaves no file behind, so a recording
fails whole and at once (`matches.match.play_match` then keeps the game and drops its recording).
"""

from __future__ import annotations

import errno
import logging
import os
import shutil
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from matches.drawing import ShapeLike

log = logging.getLogger(__name__)

#: free space a recording must leave on its disk (for the league store, the other recordings)
RESERVE_BYTES = 16 * 2**20
#: how long a hit or block stays marked at its contact point in the 3D view, seconds
MARK_SECONDS = 0.5
#: marker colour (RGB) and radius (metres) per event type
MARK_STYLE = {"hit": ((255, 150, 0), 0.06), "block": ((60, 200, 255), 0.05)}
#: score line colour (RGB) of the fighters named after a colour (else Rerun picks one)
SERIES_COLOUR = {"red": (220, 60, 50), "blue": (60, 110, 230)}


def _quat_xyzw(wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo's (w, x, y, z) -> Rerun's (x, y, z, w); works on (..., 4)."""
    return np.concatenate([wxyz[..., 1:], wxyz[..., :1]], axis=-1)


def _rotate(q_wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vector `v` (3,) by the unit quaternion `q_wxyz` (4,)."""
    w, u = q_wxyz[0], q_wxyz[1:]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def _image_of(ob: Any) -> np.ndarray | None:
    """The camera image inside one agent's observation, if it has one (uint8 (H, W, 3))."""
    if isinstance(ob, Mapping):
        if "vision" in ob:
            return _image_of(ob["vision"])
        for v in ob.values():
            img = _image_of(v)
            if img is not None:
                return img
        return None
    if isinstance(ob, np.ndarray) and ob.dtype == np.uint8 and ob.ndim == 3 and ob.shape[2] == 3:
        return ob
    return None


class MatchRecorder:
    """A `matches.match.MatchObserver` that writes one match to `path` (.rrd)."""

    def __init__(self, path: str | os.PathLike, *, images: bool = True, application_id="arena"):
        self.path = Path(path)
        self.images = images
        self.application_id = application_id

    # -- buffering ---------------------------------------------------------------------------
    def on_reset(self, env: Any, obs: dict, infos: dict, colours: Mapping[str, str]) -> None:
        self.env = getattr(env, "unwrapped", env)
        self.colours = dict(colours)  # colour -> entrant name
        self.dt = float(getattr(self.env, "dt", 1.0) or 1.0)
        self.drawable = all(
            callable(getattr(self.env, m, None))
            for m in ("draw_bodies", "draw_shapes", "draw_poses")
        )
        self.bodies: list[str] = list(self.env.draw_bodies()) if self.drawable else []
        self.shapes: list[ShapeLike] = list(self.env.draw_shapes()) if self.drawable else []
        scenery = getattr(self.env, "draw_scenery", None)
        self.scenery: list[ShapeLike] = list(scenery()) if callable(scenery) else []
        eye = getattr(self.env, "draw_eye", None)
        self.eye = tuple(np.asarray(v, dtype=np.float64) for v in eye()) if callable(eye) else None
        # Images come from the observation when it holds them (free); otherwise from the env's
        # camera_images(), which renders again and costs about as much as the obs did.
        self.image_source = None
        if self.images:
            if all(_image_of(obs.get(c)) is not None for c in self.colours):
                self.image_source = "obs"
            elif callable(getattr(self.env, "camera_images", None)):
                self.image_source = "camera"
        self.steps: list[int] = [0]
        self.pos: list[np.ndarray] = []
        self.quat: list[np.ndarray] = []
        self.frames: dict[str, list[np.ndarray]] = {c: [] for c in self.colours}
        self.frame_steps: dict[str, list[int]] = {c: [] for c in self.colours}
        self.score: dict[str, list[float]] = {c: [] for c in self.colours}
        self.score_steps: list[int] = []
        self.hits = dict.fromkeys(self.colours, 0)
        self.rewards: dict[str, list[float]] = {c: [] for c in self.colours}
        self.terms: dict[str, dict[str, list[tuple[int, float]]]] = {c: {} for c in self.colours}
        self.actions: dict[str, list[np.ndarray]] = {c: [] for c in self.colours}
        self.action_steps: dict[str, list[int]] = {c: [] for c in self.colours}
        self.events: list[tuple[int, str, str]] = []
        self.marks: list[tuple[int, str, np.ndarray]] = []  # (step, "hit" | "block", (3,) point)
        self._capture(0, obs, infos)

    def on_step(self, step, prev_obs, actions, obs, rewards, terminations, truncations, infos):
        self.steps.append(step)
        for c, a in actions.items():
            if c in self.actions:
                self.actions[c].append(np.asarray(a, dtype=np.float32).reshape(-1))
                self.action_steps[c].append(step)
        for c in self.colours:
            self.rewards[c].append(float(rewards.get(c, 0.0)))
            for term, value in ((infos.get(c) or {}).get("reward_terms") or {}).items():
                self.terms[c].setdefault(term, []).append((step, float(value)))
        seen = next((i["events"] for i in infos.values() if i and "events" in i), ())
        for ev in seen or ():
            self.events.append((step, *_describe(ev)))
            if ev.get("type") == "hit" and ev.get("attacker") in self.hits:
                self.hits[ev["attacker"]] += 1
            if ev.get("type") in MARK_STYLE and ev.get("pos") is not None:
                self.marks.append((step, ev["type"], np.asarray(ev["pos"], dtype=np.float32)))
        self._capture(step, obs, infos)

    def _capture(self, step: int, obs: dict, infos: dict) -> None:
        if self.drawable:
            p, q = self.env.draw_poses()
            self.pos.append(np.asarray(p, dtype=np.float32))
            self.quat.append(np.asarray(q, dtype=np.float32))
        if self.image_source == "obs":
            for c in self.colours:
                if c in obs:
                    self.frames[c].append(np.array(_image_of(obs[c])))
                    self.frame_steps[c].append(step)
        elif self.image_source == "camera":
            for c, img in self.env.camera_images().items():
                if c in self.frames:
                    self.frames[c].append(np.asarray(img, dtype=np.uint8))
                    self.frame_steps[c].append(step)
        score = next((i["score"] for i in infos.values() if i and "score" in i), None)
        score = score if score is not None else self.hits
        self.score_steps.append(step)
        for c in self.colours:
            self.score[c].append(float(score.get(c, 0)))

    # -- writing -----------------------------------------------------------------------------
    def on_end(self, result: Any) -> str:
        """Write everything buffered to the .rrd file; return its path. Raises `OSError` (and
        writes nothing) where the file does not fit on its disk or cannot be written."""
        import rerun as rr

        rec = rr.RecordingStream(self.application_id, recording_id=uuid.uuid4())
        memory = rec.memory_recording()
        # As `save(default_blueprint=...)` would: the viewer's default, not forced on the user.
        rec.send_blueprint(self.blueprint(), make_active=False, make_default=True)

        def index(steps: list[int]) -> list:
            s = np.asarray(steps, dtype=np.int64)
            return [rr.TimeColumn("step", sequence=s), rr.TimeColumn("time", duration=s * self.dt)]

        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("/match", rr.TextDocument(_summary(result, self.colours)), static=True)
        for i, shape in enumerate(self.scenery):
            for archetype in _shape_archetypes({shape.kind: [shape]}):
                rec.log(f"/scene/{_entity_name(shape.name) or f'shape{i}'}", archetype, static=True)
        self._write_bodies(rec, index(self.steps))
        self._write_marks(rec, index)
        for c in self.colours:
            if self.frames[c]:
                frames = np.stack(self.frames[c])  # (T, H, W, 3)
                h, w = frames.shape[1:3]
                fmt = rr.components.ImageFormat(
                    width=w, height=h, color_model="RGB", channel_datatype="U8"
                )
                rec.log(f"/{c}/camera", rr.Image.from_fields(format=fmt), static=True)
                rec.send_columns(
                    f"/{c}/camera",
                    indexes=index(self.frame_steps[c]),
                    columns=rr.Image.columns(buffer=frames.reshape(len(frames), -1)),
                )
            if c in SERIES_COLOUR:
                rec.log(f"/score/{c}", rr.SeriesLines(colors=SERIES_COLOUR[c]), static=True)
            rec.send_columns(
                f"/score/{c}",
                indexes=index(self.score_steps),
                columns=rr.Scalars.columns(scalars=np.asarray(self.score[c])),
            )
            if self.rewards[c]:
                rec.send_columns(
                    f"/reward/{c}/total",
                    indexes=index(self.steps[1:]),
                    columns=rr.Scalars.columns(scalars=np.asarray(self.rewards[c])),
                )
            for term, pairs in self.terms[c].items():
                steps, values = zip(*pairs, strict=True)
                rec.send_columns(
                    f"/reward/{c}/{term}",
                    indexes=index(list(steps)),
                    columns=rr.Scalars.columns(scalars=np.asarray(values)),
                )
            if self.actions[c]:
                rec.send_columns(
                    f"/action/{c}",
                    indexes=index(self.action_steps[c]),
                    columns=rr.Scalars.columns(scalars=np.stack(self.actions[c])),  # (T, A)
                )
        events = list(self.events)
        events.append((self.steps[-1], *_result_line(result)))
        rec.send_columns(
            "/events",
            indexes=index([e[0] for e in events]),
            columns=rr.TextLog.columns(text=[e[1] for e in events], level=[e[2] for e in events]),
        )
        rec.flush()
        data = memory.drain_as_bytes()
        rec.disconnect()
        _write_file(self.path, data)
        return str(self.path)

    def blueprint(self) -> Any:
        """The viewer layout saved with the recording: on the left the 3D scene over the head
        cameras, on the right the score, the reward terms (a tab per fighter) and the event log
        (beside the match summary)."""
        import rerun.blueprint as rrb

        left = []
        if self.bodies or self.scenery:
            not_3d = ["/score/**", "/reward/**", "/action/**", "/events/**", "/match"]
            not_3d += [f"/{c}/camera" for c in self.colours]
            eye = None
            if self.eye is not None:
                eye = rrb.EyeControls3D(position=self.eye[0], look_target=self.eye[1])
            left.append(
                rrb.Spatial3DView(
                    origin="/",
                    name="arena",
                    contents=["+ /**", *(f"- {p}" for p in not_3d)],
                    eye_controls=eye,
                    line_grid=not self.scenery,  # a drawn floor replaces the grid
                )
            )
        cameras = [
            rrb.Spatial2DView(origin=f"/{c}/camera", name=f"{c} camera")
            for c in self.colours
            if self.frames[c]
        ]
        if cameras:
            left.append(rrb.Horizontal(*cameras))
        right, right_shares = [rrb.TimeSeriesView(origin="/score", name="score")], [1]
        if any(self.rewards.values()):
            rewards = [
                rrb.TimeSeriesView(origin=f"/reward/{c}", name=f"reward {c}")
                for c in self.colours
                if self.rewards[c]
            ]
            right, right_shares = [*right, rrb.Tabs(*rewards)], [*right_shares, 2]
        log_tabs = rrb.Tabs(
            rrb.TextLogView(origin="/events", name="events"),
            rrb.TextDocumentView(origin="/match", name="match"),
        )
        right, right_shares = [*right, log_tabs], [*right_shares, 1]
        columns = [rrb.Vertical(*right, row_shares=right_shares)]
        if left:
            columns.insert(0, rrb.Vertical(*left, row_shares=[3, 1][: len(left)]))
        return rrb.Blueprint(
            rrb.Horizontal(*columns, column_shares=[3, 2][-len(columns) :]),
            rrb.TimePanel(timeline="time"),
            # the views get the window: the blueprint tree and the selection start folded away
            rrb.BlueprintPanel(state="collapsed"),
            rrb.SelectionPanel(state="collapsed"),
        )

    def _write_marks(self, rec: Any, index: Any) -> None:
        """Each hit and block as a point at its contact, from its step for `MARK_SECONDS`: one row
        wherever the set of live marks changes (an empty row clears them)."""
        import rerun as rr

        if not self.marks:
            return
        life = max(1, round(MARK_SECONDS / self.dt))  # steps
        ends = {s + life for s, *_ in self.marks if s + life <= self.steps[-1]}
        changes = sorted({s for s, *_ in self.marks} | ends)  # marks alive at the end stay
        steps, lengths, pos, colors, radii, labels = [], [], [], [], [], []
        for t in changes:
            live = [(kind, p) for s, kind, p in self.marks if s <= t < s + life]
            steps.append(t)
            lengths.append(len(live))
            for kind, p in live:
                colour, radius = MARK_STYLE[kind]
                pos.append(p)
                colors.append(colour)
                radii.append(radius)
                labels.append(kind)
        rec.send_columns(
            "/contacts",
            indexes=index(steps),
            columns=rr.Points3D.columns(
                positions=np.asarray(pos, dtype=np.float32).reshape(-1, 3),
                colors=colors,
                radii=radii,
                labels=labels,
            ).partition(lengths),
        )

    def _write_bodies(self, rec: Any, indexes: list) -> None:
        import rerun as rr

        if not self.bodies:
            return
        by_body: dict[int, dict[str, list[ShapeLike]]] = {}
        for s in self.shapes:
            by_body.setdefault(s.body, {}).setdefault(s.kind, []).append(s)
        for b, kinds in by_body.items():
            for archetype in _shape_archetypes(kinds):
                rec.log(f"/{self.bodies[b].lstrip('/')}", archetype, static=True)
        pos = np.stack(self.pos)  # (T, n_bodies, 3)
        quat = _quat_xyzw(np.stack(self.quat))  # (T, n_bodies, 4)
        for b, body in enumerate(self.bodies):
            rec.send_columns(
                f"/{body.lstrip('/')}",
                indexes=indexes,
                columns=rr.Transform3D.columns(translation=pos[:, b], quaternion=quat[:, b]),
            )


def _write_file(path: Path, data: bytes) -> None:
    """Write `data` to `path` whole or not at all: check the room first (`RESERVE_BYTES` to
    spare), write a temp file beside it, rename it into place; on any failure remove the temp
    file and raise `OSError` naming the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    free = shutil.disk_usage(path.parent).free
    if free < len(data) + RESERVE_BYTES:
        raise OSError(
            errno.ENOSPC,
            f"{len(data) / 2**20:.1f} MiB recording does not fit: {free / 2**20:.1f} MiB free, "
            f"{RESERVE_BYTES // 2**20} MiB kept in reserve",
            str(path),
        )
    tmp = path.with_name(path.name + ".part")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _shape_archetypes(kinds: Mapping[str, list[ShapeLike]]) -> list[Any]:
    """One Rerun archetype per shape kind of one body, in the body frame."""
    import rerun as rr

    out = []
    for kind, shapes in kinds.items():
        quats = np.array([s.quat for s in shapes], dtype=np.float64)
        pos = np.array([s.pos for s in shapes], dtype=np.float64)
        colors = [s.color for s in shapes]
        labels = [s.name for s in shapes]
        if kind == "capsule":
            # MuJoCo: centred, half-length along local z. Rerun: from the origin to +z * length.
            radius = np.array([s.size[0] for s in shapes])
            half = np.array([s.size[1] for s in shapes])
            start = np.array(
                [
                    p - _rotate(q, np.array([0.0, 0.0, h]))
                    for p, q, h in zip(pos, quats, half, strict=True)
                ]
            )
            out.append(
                rr.Capsules3D(
                    lengths=2 * half,
                    radii=radius,
                    translations=start,
                    quaternions=_quat_xyzw(quats),
                    colors=colors,
                    labels=labels,
                    show_labels=False,
                    fill_mode="solid",  # Rerun's default draws capsules as wireframes
                )
            )
        elif kind == "box":
            out.append(
                rr.Boxes3D(
                    half_sizes=[s.size for s in shapes],
                    centers=pos,
                    quaternions=_quat_xyzw(quats),
                    colors=colors,
                    labels=labels,
                    show_labels=False,
                    fill_mode="solid",
                )
            )
        elif kind == "sphere":
            out.append(
                rr.Ellipsoids3D(
                    half_sizes=[(s.size[0],) * 3 for s in shapes],
                    centers=pos,
                    quaternions=_quat_xyzw(quats),
                    colors=colors,
                    labels=labels,
                    show_labels=False,
                    fill_mode="solid",
                )
            )
        else:
            log.warning("cannot draw shape kind %r; skipped", kind)
    return out


def _entity_name(name: str) -> str:
    """`name` as one entity-path part (no slashes or spaces)."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def _describe(ev: Mapping[str, Any]) -> tuple[str, str]:
    a, t, part = ev.get("attacker", "?"), ev.get("target", "?"), ev.get("part", "?")
    if ev.get("type") == "hit":
        return f"{a} hits {t} on the {part}", "INFO"
    if ev.get("type") == "block":
        return f"{t} blocks {a} with the {part}", "DEBUG"
    return str(dict(ev)), "DEBUG"


def _result_line(result: Any) -> tuple[str, str]:
    if result.forfeit:
        return result.forfeit, "WARN"
    if result.winner is None:
        return f"draw ({result.end_reason})", "INFO"
    return f"{result.winner_colour} ({result.winner}) wins ({result.end_reason})", "INFO"


def _summary(result: Any, colours: Mapping[str, str]) -> str:
    sides = ", ".join(f"{c}: {n}" for c, n in colours.items())
    score = " - ".join(str(result.score.get(c, 0)) for c in colours)
    return (
        f"{sides}\nseed {result.seed}, {result.steps} steps\nscore {score}\n"
        f"{_result_line(result)[0]}"
    )
