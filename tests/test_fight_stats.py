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
