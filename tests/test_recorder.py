"""matches.recorder: a recorded match read back from the .rrd holds what a replay needs."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb
import toy_tag
from rerun.chunk import RrdReader
from test_matches import Chaser, Still

from matches.match import play_match


def read_rrd(path) -> dict[str, dict[str, list]]:
    """{entity path: {column: values}} for every chunk, static chunks under "static:<path>"."""
    out: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(path).store().stream():
        key = ("static:" if chunk.is_static else "") + chunk.entity_path
        cols = out.setdefault(key, {})
        for name, values in chunk.to_record_batch().to_pydict().items():
            cols.setdefault(name, []).extend(values)
    return out


def read_blueprint(path) -> dict[str, dict[str, list]]:
    """{blueprint entity path: {component column: values}} of the .rrd's blueprint store."""
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    out: dict[str, dict[str, list]] = {}
    for chunk in reader.stream(store=store):
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:  # components; the log_time index has no Python datetime form
                out.setdefault(chunk.entity_path, {}).setdefault(name, []).extend(
                    batch.column(name).to_pylist()
                )
    return out


def views(blueprint: dict) -> dict[str, list[str]]:
    """{view kind ("3D", "2D", "TimeSeries", ...): [space origins]} of a blueprint."""
    out: dict[str, list[str]] = {}
    for cols in blueprint.values():
        for kind, origin in zip(
            cols.get("ViewBlueprint:class_identifier", []),
            cols.get("ViewBlueprint:space_origin", []),
            strict=True,
        ):
            out.setdefault(kind[0], []).append(origin[0])
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "m.rrd"
    env = lambda: toy_tag.parallel_env(max_steps=60)  # noqa: E731
    result = play_match(env, Chaser(), Still(), seed=1, recorder=path, names=("chaser", "still"))
    return result, read_rrd(path), path


def test_recording_holds_both_fighters_shapes_and_poses(recorded):
    result, data, path = recorded
    assert result.recording == str(path) and not list(path.parent.glob("*.part"))
    T = result.steps + 1  # reset state plus one pose per step
    for colour in ("red", "blue"):
        torso = data[f"static:/{colour}/body/torso"]
        assert (
            torso["Capsules3D:radii"] == [[pytest.approx(0.1)]]
            and len(torso["Boxes3D:half_sizes"][0]) == 1
        )
        assert "Ellipsoids3D:half_sizes" in data[f"static:/{colour}/body/head"]
        poses = data[f"/{colour}/body/torso"]
        assert poses["step"] == list(range(T)) and len(poses["Transform3D:translation"]) == T
        assert poses["time"][1] - poses["time"][0] == np.timedelta64(50, "ms")
    # the first logged pose is the env's pose after reset; quaternions are stored xyzw
    env = toy_tag.parallel_env(max_steps=60)
    env.reset(seed=1)
    pos, _ = env.draw_poses()
    assert data["/blue/body/head"]["Transform3D:translation"][0][0] == pytest.approx(pos[3])
    assert data["/red/body/torso"]["Transform3D:quaternion"][0][0] == [0.0, 0.0, 0.0, 1.0]


def test_capsules_are_centred_like_mujoco(recorded):
    _, data, _ = recorded
    # toy torso: radius 0.1, half length 0.2 centred 0.3 above the body frame -> from z=0.1
    torso = data["static:/red/body/torso"]
    assert torso["Capsules3D:lengths"] == [[pytest.approx(0.4)]]
    assert torso["Capsules3D:translations"][0][0] == pytest.approx([0.0, 0.0, 0.1])


def test_recording_holds_both_cameras_score_rewards_actions_and_events(recorded):
    result, data, _ = recorded
    T = result.steps + 1
    for colour in ("red", "blue"):
        assert data[f"static:/{colour}/camera"]["Image:format"]
        frames = data[f"/{colour}/camera"]["Image:buffer"]
        assert len(frames) == T and len(frames[0][0]) == 10 * 10 * 3
        assert len(data[f"/score/{colour}"]["Scalars:scalars"]) == T
        assert set(data) >= {f"/reward/{colour}/hit", f"/reward/{colour}/total"}
        assert len(data[f"/action/{colour}"]["Scalars:scalars"][0]) == 3  # (A,) per step
    assert data["/score/red"]["Scalars:scalars"][-1] == [3.0]
    assert data["/score/blue"]["Scalars:scalars"][-1] == [0.0]
    texts = [t[0] for t in data["/events"]["TextLog:text"]]
    assert sum("red hits blue on the" in t for t in texts) == 3
    assert texts[-1] == "red (chaser) wins (hits_to_win)"
    assert "chaser" in data["static:/match"]["TextDocument:text"][0][0]


def test_recording_carries_its_blueprint_scenery_and_eye(recorded):
    _, data, path = recorded
    bp = read_blueprint(path)
    v = views(bp)
    assert v["3D"] == ["/"] and sorted(v["2D"]) == ["/blue/camera", "/red/camera"]
    assert set(v["TimeSeries"]) == {"/score", "/reward/red", "/reward/blue"}
    assert v["TextLog"] == ["/events"] and v["TextDocument"] == ["/match"]
    (eye,) = [c for k, c in bp.items() if k.endswith("/EyeControls3D")]
    assert eye["EyeControls3D:position"][0][0] == pytest.approx([0.0, -6.0, 3.0])
    assert eye["EyeControls3D:look_target"][0][0] == pytest.approx([0.0, 0.0, 0.5])
    (timeline,) = [
        c["TimePanelBlueprint:timeline"] for c in bp.values() if "TimePanelBlueprint:timeline" in c
    ]
    assert timeline == [["time"]]
    # the 3D view shows the bodies, scenery and marks, not the images or plots
    (query,) = [c["ViewContents:query"][0] for c in bp.values() if "+ /**" in str(c)]
    assert {"- /red/camera", "- /score/**", "- /events/**"} <= set(query)
    floor = data["static:/scene/floor"]
    assert floor["Boxes3D:half_sizes"][0] == [pytest.approx([2.5, 2.5, 0.01])]
    assert floor["Boxes3D:centers"][0] == [pytest.approx([0.0, 0.0, -0.01])]
    assert data["static:/"]["ViewCoordinates:xyz"]  # z up


def test_hits_and_blocks_are_marked_at_their_contact_point_for_a_moment(tmp_path):
    from matches.recorder import MARK_SECONDS

    seen = []  # (step, event) as the env reported them

    class Logged(toy_tag.ToyTag):
        def step(self, actions):
            out = super().step(actions)
            seen.extend((self.t, ev) for ev in out[4]["red"]["events"])
            return out

    class Jabber(Chaser):
        """Closes in, then attacks every `every`-th step only: hits apart, and blocks where
        both attack at once."""

        def __init__(self, every: int):
            super().__init__()
            self.every, self.t = every, 0

        def act(self, obs, state=None, **kw):
            self.t += 1
            action, state = super().act(obs, state, **kw)
            action[:, 2] = np.where((action[:, 2] > 0) & (self.t % self.every == 0), 1.0, -1.0)
            return action, state

    r = play_match(
        lambda: Logged(max_steps=60), Jabber(15), Jabber(30), seed=1, recorder=tmp_path / "m.rrd"
    )
    marks = read_rrd(r.recording)["/contacts"]
    life = round(MARK_SECONDS / Logged.dt)  # 10 steps
    assert {ev["type"] for _, ev in seen} == {"hit", "block"}, seen
    assert [] in marks["Points3D:positions"]  # a mark went before the end
    assert marks["step"] == sorted(marks["step"])
    for step in range(r.steps + 1):  # what the viewer shows at each step: the latest row
        row = max((i for i, s in enumerate(marks["step"]) if s <= step), default=None)
        shown = [] if row is None else marks["Points3D:positions"][row]
        labels = [] if row is None else marks["Points3D:labels"][row]
        live = [ev for t, ev in seen if t <= step < t + life]
        assert shown == [pytest.approx(list(ev["pos"])) for ev in live], step
        assert labels == [ev["type"] for ev in live]


def test_env_without_drawable_still_records_cameras_and_score(tmp_path):
    env = lambda: toy_tag.parallel_env(max_steps=20, bare=True)  # noqa: E731
    r = play_match(env, Still(), Still(), seed=0, recorder=tmp_path / "bare.rrd")
    data = read_rrd(r.recording)
    assert not any("/body/" in k for k in data)
    v = views(read_blueprint(r.recording))  # nothing to draw in 3D: no 3D view
    assert "3D" not in v and sorted(v["2D"]) == ["/blue/camera", "/red/camera"]
    assert len(data["/red/camera"]["Image:buffer"]) == r.steps + 1 == 21
    assert data["/score/blue"]["Scalars:scalars"][-1] == [0.0]


def test_swordfight_recording_holds_both_fighters(tmp_path):
    from arena import swordfight_v0

    env = lambda: swordfight_v0.parallel_env(max_steps=10)  # noqa: E731
    r = play_match(env, Still(21), Still(21), seed=0, recorder=tmp_path / "sf.rrd")
    assert r.steps == 10 and r.forfeit is None
    data = read_rrd(r.recording)
    bodies = swordfight_v0.parallel_env().draw_bodies()
    for colour in ("red", "blue"):
        mine = [b for b in bodies if b.startswith(f"{colour}/body/")]
        assert len(mine) == 16 and all(len(data[f"/{b}"]["step"]) == 11 for b in mine)
        assert any(k.startswith(f"static:/{colour}/body/") for k in data)
        assert len(data[f"/{colour}/camera"]["Image:buffer"]) == 11
        assert len(data[f"/score/{colour}"]["Scalars:scalars"]) == 11
        assert any(
            k.startswith(f"/reward/{colour}/") and k != f"/reward/{colour}/total" for k in data
        )
    assert data["/red/body/torso"]["time"][1] == np.timedelta64(25, "ms")


def test_swordfight_recording_draws_the_floor_and_walls_sized_from_the_config(tmp_path):
    """The CI check of the view: the blueprint, the floor and the walls are in the .rrd."""
    from arena import swordfight_v0

    env = lambda: swordfight_v0.parallel_env(max_steps=5, arena_size=2.0)  # noqa: E731
    r = play_match(env, Still(21), Still(21), seed=0, recorder=tmp_path / "sf.rrd")
    data = read_rrd(r.recording)
    floor = data["static:/scene/floor"]
    assert floor["Boxes3D:half_sizes"][0] == [pytest.approx([2.0, 2.0, 0.01])]
    walls = {k.rpartition("/")[2]: v for k, v in data.items() if k.startswith("static:/scene/wall")}
    centres = {k: w["Boxes3D:centers"][0][0][:2] for k, w in walls.items()}
    assert centres == {
        "wall_px": pytest.approx([2.05, 0.0]),
        "wall_nx": pytest.approx([-2.05, 0.0]),
        "wall_py": pytest.approx([0.0, 2.05]),
        "wall_ny": pytest.approx([0.0, -2.05]),
    }
    # what the web viewer's screenshot showed wrong (tools/replay_screenshot.py): limbs drawn as
    # wireframes, score lines in Rerun's colours, side panels taking the views' room
    solid = rr.components.FillMode.Solid.value
    assert data["static:/red/body/torso"]["Capsules3D:fill_mode"] == [[solid]]
    assert data["static:/score/red"]["SeriesLines:colors"] == [[0xDC3C32FF]]  # SERIES_COLOUR
    bp = read_blueprint(r.recording)
    panels = {k: c["PanelBlueprint:state"] for k, c in bp.items() if "PanelBlueprint:state" in c}
    collapsed = [[rrb.PanelState.Collapsed.value]]
    assert panels == {"/blueprint_panel": collapsed, "/selection_panel": collapsed}
    v = views(bp)
    assert v["3D"] == ["/"] and sorted(v["2D"]) == ["/blue/camera", "/red/camera"]
    (eye,) = [c for k, c in bp.items() if k.endswith("/EyeControls3D")]
    position, target = swordfight_v0.parallel_env(arena_size=2.0).draw_eye()
    assert eye["EyeControls3D:position"][0][0] == pytest.approx(position, abs=1e-5)
    assert position[1] < -2.0 and position[2] > 1.0  # beside the arena, above the walls
    # and rerun's own check loads the file and interprets every chunk in it
    from arena.cli.league import _rerun_binary  # the viewer `arena replay` starts

    check = subprocess.run(
        [_rerun_binary(), "rrd", "verify", r.recording], capture_output=True, text=True, timeout=120
    )
    assert check.returncode == 0, check.stdout + check.stderr
