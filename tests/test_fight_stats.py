"""Fight statistics from a match to the store: who fell, the stored hits, blocks and falls of
every tournament game, and the swordfight env's knockdown seen through `run_job`."""

from __future__ import annotations

from pathlib import Path

import pytest

from arena.env import ENTRY_POINT
from leaderboard.store import Store
from matches.match import Entrant, EnvSpec, MatchJob, _FightTally, run_job
from matches.tournament import TournamentConfig, run_tournament

SIDES = ("red", "blue")


@pytest.mark.parametrize(
    ("end_reason", "winner", "fell"),
    [
        ("knockdown", "blue", {"red": True, "blue": False}),
        ("knockdown", "red", {"red": False, "blue": True}),
        ("knockdown", None, {"red": True, "blue": True}),  # both down, level on hits
        ("hits_to_win", "red", {"red": False, "blue": False}),
        ("forfeit", "blue", {"red": False, "blue": False}),
    ],
)
def test_falls_are_inferred_from_a_knockdown_end(end_reason, winner, fell) -> None:
    assert _FightTally(SIDES).fell(end_reason, winner) == fell


def test_falls_the_env_reports_win_over_the_inference() -> None:
    tally = _FightTally(SIDES)
    step = {"red": {"down": False}, "blue": {"down": False}}
    tally.on_step(1, {}, {}, {}, {}, {}, {}, step)
    assert tally.fell("knockdown", "blue") == {"red": False, "blue": False}
    # Both went down in one step and red won on hits: only the env's report shows red fell.
    tally.on_step(2, {}, {}, {}, {}, {}, {}, {"red": {"down": True}, "blue": {"down": True}})
    tally.on_step(3, {}, {}, {}, {}, {}, {}, step)  # a later step does not undo a fall
    assert tally.fell("knockdown", "red") == {"red": True, "blue": True}


def test_swordfight_knockdown_marks_the_one_that_fell() -> None:
    env = EnvSpec(ENTRY_POINT, {"max_steps": 80})
    job = MatchJob(0, Entrant("random", "random"), Entrant("still", "still"), 0, env)
    r = run_job(job)
    assert r.end_reason == "knockdown", "a random fighter falls within 80 steps (2 s)"
    loser = "red" if r.winner_colour == "blue" else "blue"
    assert r.fell == {loser: True, r.winner_colour: False}


def test_tournament_stores_every_games_fight_statistics(tmp_path: Path) -> None:
    cfg = TournamentConfig(
        entrants=("random", "still", "random2=random"),
        env=EnvSpec("toy_tag", {"max_steps": 30}),
        db=str(tmp_path / "league.db"),
        name="t",
    )
    run_tournament(cfg)
    with Store(cfg.db) as store:
        rows = store.matches()
        stats = store.fight_stats()
    assert len(rows) == 6
    for m in rows:
        # The toy keeps score as hits landed; it has no knockdowns.
        assert (m.hits_red, m.hits_blue) == (m.score_red, m.score_blue)
        assert m.blocks_red is not None and m.blocks_blue is not None
        assert (m.fell_red, m.fell_blue) == (0, 0)
    assert sum(s.hits for s in stats.values()) == sum(m.hits_red + m.hits_blue for m in rows)
    assert sum(s.hits for s in stats.values()) == sum(s.hits_taken for s in stats.values())
    assert sum(s.blocks for s in stats.values()) == sum(m.blocks_red + m.blocks_blue for m in rows)
    assert all(s.fight_games == s.games == 4 and s.fall_loss_rate == 0 for s in stats.values())


@pytest.fixture
def league_db(tmp_path: Path) -> Path:
    """a and b play three games with known statistics; c draws a once with none recorded."""
    path = tmp_path / "league.db"
    with Store(path) as s:
        a, b, c = (s.add_player(n).id for n in "abc")
        for red, blue, result, hits, blocks, fell, steps, reason in [
            (a, b, "red", (3, 1), (2, 0), (0, 0), 100, "hits_to_win"),
            (b, a, "red", (0, 1), (1, 1), (0, 1), 50, "knockdown"),
            (a, b, "draw", (1, 1), (0, 4), (0, 0), 200, "time_limit"),
        ]:
            s.record_match(
                red_id=red,
                blue_id=blue,
                result=result,
                steps=steps,
                end_reason=reason,
                hits_red=hits[0],
                hits_blue=hits[1],
                blocks_red=blocks[0],
                blocks_blue=blocks[1],
                fell_red=fell[0],
                fell_blue=fell[1],
            )
        s.record_match(red_id=c, blue_id=a, result="draw")
    return path


def test_leaderboard_cli_shows_fight_statistics_in_every_format(league_db: Path) -> None:
    import csv
    import io
    import json

    from typer.testing import CliRunner

    from arena.cli import app

    runner = CliRunner()

    def board(fmt: str, *extra: str) -> str:
        res = runner.invoke(app, ["leaderboard", "--db", str(league_db), "--format", fmt, *extra])
        assert res.exit_code == 0, res.output
        return res.output

    rows = {r["player"]: r for r in json.loads(board("json"))}
    a, b, c = rows["a"], rows["b"], rows["c"]
    assert (a["games"], a["fight_games"], a["wins"], a["losses"], a["draws"]) == (4, 3, 1, 1, 2)
    assert (a["hits_per_game"], a["hits_taken_per_game"], a["blocks_per_game"]) == (
        1.67,  # 3 + 1 + 1 hits in 3 games
        0.67,
        1.0,
    )
    assert (a["lost_by_fall"], a["mean_steps"]) == (0.333, 116.7)
    assert a["end_reasons"] == {"hits_to_win": 1, "knockdown": 1, "time_limit": 1, "unknown": 1}
    assert (b["hits_per_game"], b["blocks_per_game"], b["lost_by_fall"]) == (0.67, 1.67, 0.0)
    # c's one game recorded no statistics: unknown, not zero.
    assert (c["games"], c["fight_games"], c["hits_per_game"], c["lost_by_fall"]) == (
        1,
        0,
        None,
        None,
    )
    assert c["mean_steps"] is None

    csv_rows = {r["player"]: r for r in csv.DictReader(io.StringIO(board("csv")))}
    assert csv_rows["a"]["hits_per_game"] == "1.67" and csv_rows["a"]["lost_by_fall"] == "0.333"
    assert csv_rows["c"]["hits_per_game"] == "" and "end_reasons" not in csv_rows["a"]

    md = board("markdown").splitlines()
    assert "W/L/D count games" in md[0]
    assert md[2].endswith("| W/L/D games | hits | taken | blocks | fell | len |")
    line_a = next(line for line in md if "| a |" in line)
    assert line_a.endswith("| 1/1/2 | 1.67 | 0.67 | 1.00 | 33% | 117 |")
    line_c = next(line for line in md if "| c |" in line)
    assert line_c.endswith("| 0/0/1 | - | - | - | - | - |")  # its draw: no statistics

    table = board("table")
    assert "W/L/D count games" in table and "33%" in table and "1.67" in table


def test_leaderboard_plot_draws_the_head_to_head_matrix(league_db: Path, tmp_path: Path) -> None:
    import matplotlib.image
    from typer.testing import CliRunner

    from arena.cli import app

    png = tmp_path / "board.png"
    res = CliRunner().invoke(app, ["leaderboard", "--db", str(league_db), "--plot", str(png)])
    assert res.exit_code == 0, res.output
    height, width, _ = matplotlib.image.imread(png).shape
    assert width > 1.5 * height  # the rating chart and the matrix side by side
