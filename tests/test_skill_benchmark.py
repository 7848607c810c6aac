"""The skill benchmark (benchmarks/skill.py): its figures from hand-made games, and its core run
end to end on baselines with short games (the JSON shape, and met/not-met following the figures)."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from arena.env.core import proprio_names
from matches.match import Entrant, MatchResult

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def skill():
    spec = importlib.util.spec_from_file_location("skill", ROOT / "benchmarks" / "skill.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["skill"] = module  # dataclasses look their module up while the file runs
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules["skill"]
    return module


def _game(
    *,
    a_colour: str = "red",
    winner_colour: str | None = "red",
    hits: tuple[int, int] = (0, 0),
    blocks: tuple[int, int] = (0, 0),
    first_hit: tuple[int | None, int | None] = (None, None),
    fell: tuple[bool, bool] = (False, False),
    end_reason: str = "time_limit",
    parts: tuple[dict, dict] = ({}, {}),
) -> MatchResult:
    """A game of entrant "c" (playing `a_colour`) against "o"; tuples are (red, blue)."""
    b_colour = "blue" if a_colour == "red" else "red"
    names = {a_colour: "c", b_colour: "o"}
    rb = ("red", "blue")
    return MatchResult(
        a="c",
        b="o",
        a_colour=a_colour,
        b_colour=b_colour,
        winner=None if winner_colour is None else names[winner_colour],
        winner_colour=winner_colour,
        score=dict(zip(rb, hits, strict=True)),
        hits=dict(zip(rb, hits, strict=True)),
        blocks=dict(zip(rb, blocks, strict=True)),
        hits_by_part=dict(zip(rb, parts, strict=True)),
        steps=100,
        end_reason=end_reason,
        forfeit=None,
        returns={"red": 0.0, "blue": 0.0},
        seed=0,
        fell=dict(zip(rb, fell, strict=True)),
        first_hit=dict(zip(rb, first_hit, strict=True)),
    )


def test_win_share_counts_the_entrant_on_either_colour_and_draws_as_not_won(skill):
    games = [
        _game(a_colour="red", winner_colour="red"),  # c wins as red
        _game(a_colour="blue", winner_colour="blue"),  # c wins as blue
        _game(a_colour="blue", winner_colour="red"),  # c loses as blue
        _game(winner_colour=None),  # a draw
    ]
    s = skill.win_share(games, "c")
    assert (s["wins"], s["draws"], s["losses"]) == (2, 1, 1)
    assert s["win_rate"] == 0.5
    assert skill.win_share(games, "o")["wins"] == 1


def test_median_first_hit_counts_games_without_a_hit_as_never(skill):
    dt = 0.025
    # c's first hits at steps 40, 120 and never: the median is 120 steps = 3 s
    games = [
        _game(first_hit=(40, None)),
        _game(a_colour="blue", first_hit=(7, 120)),  # c is blue: 120 counts, red's 7 does not
        _game(first_hit=(None, 10)),
    ]
    f = skill.first_hit(games, "c", dt)
    assert f["median_s"] == pytest.approx(120 * dt)
    assert f["hit_share"] == pytest.approx(2 / 3)
    # two of three without a hit: the median is infinite, reported as None, and not met
    f = skill.first_hit([games[0], games[2], games[2]], "c", dt)
    assert f["median_s"] is None
    assert skill.figure("median_first_hit_s", f["median_s"])["met"] is False
    assert skill.figure("median_first_hit_s", 3.0)["met"] is True


def test_lost_by_fall_needs_a_fall_and_no_win(skill):
    games = [
        _game(winner_colour="blue", fell=(True, False), end_reason="knockdown"),  # lost by a fall
        _game(winner_colour="red", fell=(True, True), end_reason="knockdown"),  # fell but won
        _game(a_colour="blue", winner_colour="red", fell=(False, False)),  # lost, standing
        _game(winner_colour=None, fell=(False, False)),
    ]
    assert skill.lost_by_fall(games, "c") == 0.25


def _neighbour(name: str, skill):
    """benchmarks/NAME.py, a script that imports its neighbour skill.py."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["skill"] = skill
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules["skill"]
    return module


def test_falls_lists_the_games_the_entrant_lost_by_going_down(skill, capsys):
    falls = _neighbour("falls", skill)
    games = [
        _game(winner_colour="blue", hits=(2, 0), first_hit=(50, None), fell=(True, False)),
        _game(a_colour="blue", winner_colour="red", fell=(False, True)),  # c is blue, fell
        _game(a_colour="blue", winner_colour="blue", fell=(True, False)),  # the opponent fell
        _game(winner_colour="red", fell=(True, True)),  # c fell but won
    ]
    out = falls.falls(games, "c")
    assert (out["games"], out["wins"], out["falls"]) == (4, 2, 2)
    assert out["fall_games"][0] == {
        "seed": 0,
        "step": 100,
        "hits_landed": 2,
        "hits_taken": 0,
        "first_hit_step": 50,
    }
    assert out["fall_games"][1]["first_hit_step"] is None
    with pytest.raises(SystemExit):  # a checkpoint that is not there: an error, not 40 forfeits
        falls.main(["gone=/nonexistent/snap.pt", "--games", "2"])
    assert "gone: checkpoint /nonexistent/snap.pt does not exist" in capsys.readouterr().err


def test_lean_measures_the_centre_of_mass_against_the_feet_and_times_the_falls(skill, capsys):
    lean = _neighbour("lean", skill)
    rows = [
        {"seed": 1, "winner": "red", "fell": False, "dist": [0.1, 0.2, 0.4, 0.1]},
        {"seed": 2, "winner": "blue", "fell": True, "dist": [0.1, 0.7, 0.5, 0.9]},
    ]
    out = lean.summary("c", rows)
    assert (out["games"], out["wins"], out["falls"], out["steps"]) == (2, 1, 1, 8)
    assert out["share_beyond_margin"] == 4 / 8 and out["share_beyond_far"] == 2 / 8
    assert out["steps_from_far_to_fall"] == [3]  # passed 0.6 m on step 2 of 4
    (block,) = [lean.lean(e, games=1, seed=0) for e in skill.champions_from(["still"])]
    assert block["games"] == 1 and block["steps"] > 100  # `still` against `still`: it stands
    assert block["median_m"] < 0.1  # the zero action stands over its feet
    with pytest.raises(SystemExit):
        lean.main(["gone=/nonexistent/snap.pt", "--games", "1"])
    assert "gone: checkpoint /nonexistent/snap.pt does not exist" in capsys.readouterr().err


def test_guard_follow_measures_the_arm_against_the_taught_pose(skill, monkeypatch, capsys):
    spec = importlib.util.spec_from_file_location("build_zoo", ROOT / "benchmarks" / "build_zoo.py")
    build_zoo = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "build_zoo", build_zoo)  # its dataclasses look it up
    spec.loader.exec_module(build_zoo)
    guard_follow = _neighbour("guard_follow", skill)
    index, pose, within = guard_follow.guard()  # read from the recipes' GUARD_HOLD
    assert index == [18, 19, 20] and within == 0.4 and pose.shape == (3,)
    watch = guard_follow._ArmWatch("red", index, pose, (0.4, 0.6))
    names = proprio_names(True)
    obs, tip = np.zeros(len(names)), names.index("opp_sword_tip/x")
    for distance, arm in ((0.3, pose), (0.5, pose + 0.2), (0.9, pose - 1.0)):
        obs[tip : tip + 3] = (distance, 0.0, 0.0)
        action = np.zeros(21, np.float32)
        action[18:21] = arm
        watch.on_step(1, {"red": {"proprio": obs.copy()}}, {"red": action}, *([None] * 5))
    assert watch.gaps[0.4] == [pytest.approx(0.0)]  # within 0.4 m: the pose held
    assert watch.gaps[0.6] == [pytest.approx(0.0), pytest.approx(0.2)]  # 0.9 m: not counted
    (row,) = [guard_follow.follow(e, e, games=1, seed=0) for e in skill.champions_from(["still"])]
    assert row["games"] == 1 and row["contacts"] == 0 and row["block_share"] is None
    with pytest.raises(SystemExit):
        guard_follow.main(["gone=/nonexistent/snap.pt", "--opponent", "still", "--games", "1"])
    assert "gone: checkpoint /nonexistent/snap.pt does not exist" in capsys.readouterr().err


def test_contacts_follow_the_attackers_blade_in_the_targets_frame(skill):
    contacts = _neighbour("contacts", skill)
    names = proprio_names(True)
    tip = names.index("opp_sword_tip/x")
    watch = contacts._ContactWatch("red", "blue")

    def seen(x: float, y: float) -> dict:
        obs = np.zeros(len(names), np.float32)
        obs[tip : tip + 3] = (x, y, 0.0)
        return {"blue": {"proprio": obs}}

    watch.on_reset(None, seen(1.0, 0.0), None, None)
    mine = {"type": "block", "attacker": "red", "target": "blue", "part": "shield"}
    theirs = {"type": "hit", "attacker": "blue", "target": "red", "part": "torso"}
    for step, y in enumerate((0.0, 0.1, 0.2, 0.3), start=1):  # the tip sweeps 0.1 m a step
        events = [mine, theirs] if step == 4 else []
        watch.on_step(
            step, None, None, seen(1.0 - 0.1 * step, y), *([None] * 3), {"blue": {"events": events}}
        )
    (row,) = watch.contacts  # blue's blade on red is not red's contact
    assert row["type"] == "block" and row["part"] == "shield" and row["step"] == 4
    assert row["tip"] == pytest.approx([0.6, 0.3, 0.0])
    assert row["motion"] == pytest.approx([-0.1, 0.1, 0.0])  # the mean over the last 3 steps
    # a real game: the events add up to the match's own hit and block counts
    ppo, still = skill.champions_from([f"ppo={ROOT / 'arena' / 'zoo' / 'ppo.pt'}", "still"])
    out = contacts.contacts(ppo, still, games=1, seed=0)
    assert out["hits"] > 0 and out["by_type"]["hit"]["count"] == out["hits"]
    assert out["by_type"]["block"].get("count", 0) == out["blocks"]
    assert sum(out["by_type"]["hit"]["parts"].values()) == out["hits"]


def test_bout_figures(skill):
    games = [
        _game(hits=(3, 1), blocks=(2, 0), end_reason="hits_to_win"),
        _game(hits=(0, 3), blocks=(0, 1), end_reason="hits_to_win"),
        _game(hits=(1, 1), blocks=(1, 1), end_reason="time_limit"),
        _game(hits=(0, 0), end_reason="knockdown"),
    ]
    f = skill.bout_figures(games)
    assert f["ended_by_hits"] == 0.5
    assert f["both_hit"] == 0.5
    # 5 blocks against 9 hits landed (= hits taken): 5 of 14 blade contacts were blocked
    assert f["block_share"] == pytest.approx(5 / 14)
    assert f["end_reasons"] == {"hits_to_win": 2, "time_limit": 1, "knockdown": 1}
    assert skill.bout_figures([games[3]])["block_share"] is None
    # its two sides: "c" (red in every game) blocked 3 and took 5 hits, "o" blocked 2 and took 4
    c, o = skill.side_blocks(games, "c"), skill.side_blocks(games, "o")
    assert (c["blocks"], c["hits_taken"], o["blocks"], o["hits_taken"]) == (3, 5, 2, 4)
    assert c["share"] == pytest.approx(3 / 8) and o["share"] == pytest.approx(2 / 6)
    swapped = _game(
        a_colour="blue", hits=(2, 0), blocks=(1, 0), parts=({"guard": 1, "torso": 1}, {})
    )  # "c" plays blue: red's two hits landed on its cross-guard and torso
    assert skill.side_blocks([swapped], "c") == {
        "blocks": 0,
        "hits_taken": 2,
        "share": 0.0,
        "hits_taken_by_part": {"guard": 1, "torso": 1},
    }
    assert skill.side_blocks([swapped], "o")["hits_taken_by_part"] == {}
    hit = _game(hits=(3, 1), parts=({"guard": 2, "head": 1}, {"guard": 1}))
    assert skill.bout_figures([hit, swapped])["hits_by_part"] == {"guard": 4, "head": 1, "torso": 1}
    assert skill.side_blocks([games[3]], "c")["share"] is None


def test_block_share_interval_resamples_games(skill):
    # 10 games: 5 with 3 blocks of 4 contacts, 5 with none of 4: the share is 15 / 40
    games = [_game(hits=(1, 0), blocks=(2, 1))] * 5 + [_game(hits=(2, 2))] * 5
    assert skill.bout_figures(games)["block_share"] == pytest.approx(0.375)
    lo, hi = skill.block_share_interval(games, bootstrap=2000, seed=0)
    assert 0.1 < lo < 0.375 < hi < 0.65  # each resample's share is k * 3 / 40, k ~ B(10, 1/2)
    assert skill.block_share_interval(games, bootstrap=2000, seed=0) == [lo, hi]  # seeded
    same = [_game(hits=(1, 0), blocks=(2, 1))] * 10  # every game alike: no spread
    assert skill.block_share_interval(same, bootstrap=200, seed=0) == [0.75, 0.75]
    assert skill.block_share_interval([_game(hits=(0, 0))], bootstrap=50, seed=0) is None


def test_targets_judge_their_figures(skill):
    assert skill.figure("win_rate_vs_random", 0.95)["met"]
    assert not skill.figure("win_rate_vs_random", 0.949)["met"]
    assert skill.figure("lost_by_fall", 0.05)["met"]
    assert not skill.figure("lost_by_fall", 0.06)["met"]
    assert skill.figure("robust_learner_win_rate", 0.49)["met"]
    assert not skill.figure("robust_learner_win_rate", 0.5)["met"]
    assert not skill.figure("block_share", None)["met"]
    with pytest.raises(ValueError, match="operator"):
        skill.Target("==", 1.0)


def test_pairings_are_a_round_robin_with_a_lone_champions_copy(skill):
    one = skill.pairings([Entrant("c", "random")])
    assert [(a.name, b.name) for a, b in one] == [
        ("c", "random"),
        ("c", "still"),
        ("random", "still"),
        ("c", "c (copy)"),
    ]
    two = skill.pairings([Entrant("c", "random"), Entrant("d", "still")])
    assert len(two) == 6 and all(not b.name.endswith("(copy)") for _, b in two)


def test_robustness_config_trains_ppo_against_the_champion_alone(skill):
    cfg = skill.robustness_config("zoo:ppo", steps=200_000, seed=3, overrides=["num_envs=4"])
    assert (cfg.algo, cfg.opponent, cfg.steps, cfg.seed, cfg.num_envs) == (
        "ppo",
        "zoo:ppo",
        200_000,
        3,
        4,
    )
    assert cfg.eval.every == 0


def _figures(report):
    for rows in report["per_champion"].values():
        yield from rows.values()
    for b in report["between_champions"]:
        yield from (b[k] for k in ("ended_by_hits", "both_hit", "block_share"))
    yield report["bradley_terry"]


def test_benchmark_core_on_baselines(skill):
    """The whole benchmark but robustness, `random` playing the champion, 2 games of 30 steps."""
    report = skill.benchmark(
        [Entrant("champ", "random")], games=2, max_steps=30, workers=1, bootstrap=20, log=None
    )
    json.dumps(report)  # plain data
    assert report["best"] == "champ" and report["single_champion"]
    rows = report["per_champion"]["champ"]
    assert set(rows) == {
        "win_rate_vs_random",
        "win_rate_vs_still",
        "median_first_hit_s",
        "lost_by_fall",
        "best_win_rate_vs_random",
        "best_win_rate_vs_still",
    }
    assert rows["win_rate_vs_random"]["games"] == 2
    (bout,) = report["between_champions"]
    assert bout["against_own_copy"] and bout["games"] == 2
    assert "interval_95" in bout["block_share"]  # None where no game had a contact
    sides = bout["block_share"]["by_champion"]
    assert set(sides) == {"champ", "champ (copy)"}
    assert sum(x["blocks"] for x in sides.values()) == bout["block_share"]["blocks"]
    assert sum(x["hits_taken"] for x in sides.values()) == bout["block_share"]["hits"]
    assert set(report["pairings"]) == {
        "champ vs random",
        "champ vs still",
        "random vs still",
        "champ vs champ (copy)",
    }
    bt = report["bradley_terry"]
    assert set(bt["ratings"]) == {"champ", "random", "still"}  # no copy in the fit
    assert bt["games"] == 6
    for f in _figures(report):
        op, threshold = f["target"].split()[:2]
        target = skill.Target(op, float(threshold))
        met = f["value"] is not None and target.met(f["value"])
        if f is bt:
            met = met and bt["separated"]
        assert f["met"] is met, f
        if f["value"] is not None:
            assert math.isfinite(f["value"])
    table = skill.markdown(report)
    assert table.count("\n") == 2 + 11  # header, 10 figures and the robustness line
    assert "champ vs its own copy" in table


def test_env_options_are_a_labelled_what_if_and_bad_ones_name_themselves(skill, capsys):
    report = skill.benchmark(
        [Entrant("champ", "random")],
        games=2,
        max_steps=30,
        workers=1,
        bootstrap=20,
        env_options={"cross_guard_hits": False},
        log=None,
    )
    assert report["env"]["config"] == {"cross_guard_hits": False}
    said = (
        "A what-if on env options cross_guard_hits=False: the targets are judged on the defaults."
    )
    assert skill.markdown(report).rstrip().splitlines()[-1] == said
    for argv, said in (
        (["--env", "nosuch=1"], "--env: unknown swordfight option(s) ['nosuch']"),
        (["--env", "start_distance=9"], "--env: start_distance does not fit inside the arena"),
        (["--env", "cross_guard_hits=false", "--robustness"], "leave out --env"),
    ):
        with pytest.raises(SystemExit):
            skill.main([*argv, "--entrant", "random", "--out", "/nonexistent/skill.json"])
        assert said in capsys.readouterr().err
