"""Fight statistics in the store: the schema 1 -> 2 migration, per-player aggregates and
head-to-head scores checked exactly on hand-made games."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from leaderboard.store import SCHEMA_VERSION, Store

#: The schema as it was at version 1 (`git show c34e841:leaderboard/store.py`), verbatim: the
#: database an earlier release wrote.
SCHEMA_V1 = """
CREATE TABLE IF NOT EXISTS players (
    id                INTEGER PRIMARY KEY,
    name              TEXT NOT NULL UNIQUE,
    algorithm         TEXT NOT NULL DEFAULT '',
    checkpoint_path   TEXT,
    checkpoint_sha256 TEXT,
    created           TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);
CREATE TABLE IF NOT EXISTS tournaments (
    id      INTEGER PRIMARY KEY,
    name    TEXT NOT NULL UNIQUE,
    format  TEXT NOT NULL,
    seed    INTEGER NOT NULL,
    config  TEXT NOT NULL DEFAULT '{}',
    status  TEXT NOT NULL DEFAULT 'running' CHECK (status IN ('running', 'finished', 'aborted')),
    created TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);
CREATE TABLE IF NOT EXISTS matches (
    id             INTEGER PRIMARY KEY,
    tournament_id  INTEGER REFERENCES tournaments(id),
    round          INTEGER NOT NULL DEFAULT 0,
    schedule_index INTEGER,
    red_id         INTEGER NOT NULL REFERENCES players(id),
    blue_id        INTEGER NOT NULL REFERENCES players(id),
    seed           INTEGER,
    result         TEXT NOT NULL CHECK (result IN ('red', 'blue', 'draw')),
    score_red      REAL,
    score_blue     REAL,
    steps          INTEGER,
    end_reason     TEXT,
    forfeit_reason TEXT,
    recording_path TEXT,
    created        TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    CHECK (red_id != blue_id),
    UNIQUE (tournament_id, schedule_index)
);
CREATE TABLE IF NOT EXISTS rating_history (
    id         INTEGER PRIMARY KEY,
    player_id  INTEGER NOT NULL REFERENCES players(id),
    match_id   INTEGER NOT NULL REFERENCES matches(id),
    elo_before REAL NOT NULL,
    elo_after  REAL NOT NULL,
    UNIQUE (player_id, match_id)
);
CREATE INDEX IF NOT EXISTS rating_history_player ON rating_history (player_id, id);
CREATE INDEX IF NOT EXISTS matches_tournament ON matches (tournament_id, schedule_index);
"""


@pytest.fixture
def v1_db(tmp_path: Path) -> Path:
    """A version-1 league: two players, a tournament, two matches with their rating rows."""
    path = tmp_path / "old.db"
    c = sqlite3.connect(path)
    c.executescript(SCHEMA_V1)
    c.execute("INSERT INTO players (name, algorithm) VALUES ('alice', 'sac'), ('bob', 'ppo')")
    c.execute("INSERT INTO tournaments (name, format, seed) VALUES ('old', 'round_robin', 3)")
    c.executemany(
        "INSERT INTO matches (tournament_id, schedule_index, red_id, blue_id, seed, result, "
        "score_red, score_blue, steps, end_reason) VALUES (1, ?, ?, ?, 7, ?, ?, ?, ?, ?)",
        [(0, 1, 2, "red", 3.0, 1.0, 120, "hits_to_win"), (1, 2, 1, "draw", 0.0, 0.0, 200, None)],
    )
    c.executemany(
        "INSERT INTO rating_history (player_id, match_id, elo_before, elo_after) VALUES (?,?,?,?)",
        [(1, 1, 1200, 1216), (2, 1, 1200, 1184), (2, 2, 1184, 1184.9), (1, 2, 1216, 1215.1)],
    )
    c.execute("PRAGMA user_version = 1")
    c.commit()
    c.close()
    return path


def test_version_1_database_migrates_and_keeps_its_rows(v1_db: Path) -> None:
    with Store(v1_db) as s:
        assert s._conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 2
        alice, bob = s.get_player("alice").id, s.get_player("bob").id
        m0, m1 = s.matches(s.get_tournament("old").id)
        assert (m0.red_id, m0.result, m0.score_red, m0.steps, m0.end_reason) == (
            alice,
            "red",
            3.0,
            120,
            "hits_to_win",
        )
        assert (m1.red_id, m1.result, m1.steps) == (bob, "draw", 200)
        assert s.elo(alice) == 1215.1 and s.elo(bob) == 1184.9
        assert [r.name for r in s.standings(n_bootstrap=0)] == ["alice", "bob"]
        # Old games' fight statistics are unknown, not zero.
        for m in (m0, m1):
            assert (m.hits_red, m.hits_blue, m.blocks_red, m.fell_red, m.fell_blue) == (None,) * 5
        old = s.fight_stats()[alice]
        assert (old.games, old.fight_games, old.fall_games) == (2, 0, 0)
        assert old.hits_per_game is None and old.blocks_per_game is None
        assert old.fall_loss_rate is None
        assert old.mean_steps == 160  # lengths were stored before
        assert old.end_reasons == {"hits_to_win": 1, "unknown": 1}
        # A new game gets statistics; the per-game figures count only the games that have them.
        s.record_match(
            red_id=bob,
            blue_id=alice,
            result="blue",
            steps=40,
            end_reason="knockdown",
            hits_red=1,
            hits_blue=2,
            blocks_red=0,
            blocks_blue=3,
            fell_red=True,
            fell_blue=False,
        )
        new = s.fight_stats()
        assert (new[alice].games, new[alice].fight_games) == (3, 1)
        assert (new[alice].hits_per_game, new[alice].hits_taken_per_game) == (2.0, 1.0)
        assert new[alice].blocks_per_game == 3.0 and new[alice].fall_loss_rate == 0.0
        assert new[bob].fall_loss_rate == 1.0
        assert new[alice].mean_steps == pytest.approx(120)
    with Store(v1_db) as s:  # reopening a migrated database changes nothing
        assert len(s.matches()) == 3


def test_new_and_migrated_databases_have_one_schema(v1_db: Path, tmp_path: Path) -> None:
    def schema(path: Path) -> list[tuple]:
        with Store(path) as s:
            return s._conn.execute(
                "SELECT type, name, sql FROM sqlite_master ORDER BY type, name"
            ).fetchall()

    assert schema(v1_db) == schema(tmp_path / "new.db")


def _game(s: Store, red: int, blue: int, result: str, hits, blocks, fell, **kw) -> None:
    """A game with fight statistics, each a ``(red, blue)`` pair."""
    s.record_match(
        red_id=red,
        blue_id=blue,
        result=result,
        hits_red=hits[0],
        hits_blue=hits[1],
        blocks_red=blocks[0],
        blocks_blue=blocks[1],
        fell_red=fell[0],
        fell_blue=fell[1],
        **kw,
    )


@pytest.fixture
def league(tmp_path: Path):
    """Four known games between a, b and c, and an idle player d."""
    with Store(tmp_path / "league.db") as s:
        a, b, c = (s.add_player(n).id for n in "abc")
        s.add_player("d")
        t = s.create_tournament("t", "round_robin", 0)
        # (red, blue, result, hits, blocks, fell, steps, end_reason): a beats b on hits; b
        # knocks a down; a and b draw at the time limit; c beats a on a forfeit, in tournament t.
        games = [
            (a, b, "red", (3, 1), (2, 0), (0, 0), 100, "hits_to_win"),
            (b, a, "red", (0, 1), (1, 1), (0, 1), 50, "knockdown"),
            (a, b, "draw", (1, 1), (0, 4), (0, 0), 200, "time_limit"),
            (c, a, "red", (0, 0), (0, 0), (0, 0), 0, "forfeit"),
        ]
        for *game, steps, reason in games:
            in_t = {"tournament_id": t.id, "schedule_index": 0} if game[0] == c else {}
            _game(s, *game, steps=steps, end_reason=reason, **in_t)
        yield s, (a, b, c), t.id


def test_fight_stats_sum_known_games_exactly(league) -> None:
    s, (a, b, c), t = league
    stats = s.fight_stats()
    sa, sb, sc = stats[a], stats[b], stats[c]
    assert (sa.games, sa.hits, sa.hits_taken, sa.blocks, sa.falls, sa.lost_by_fall) == (
        4,
        3 + 1 + 1 + 0,
        1 + 0 + 1 + 0,
        2 + 1 + 0 + 0,
        1,
        1,
    )
    assert sa.hits_per_game == 5 / 4 and sa.hits_taken_per_game == 2 / 4
    assert sa.blocks_per_game == 3 / 4 and sa.fall_loss_rate == 1 / 4
    assert sa.mean_steps == (100 + 50 + 200 + 0) / 4
    assert sa.end_reasons == {"forfeit": 1, "hits_to_win": 1, "knockdown": 1, "time_limit": 1}
    assert (sb.games, sb.hits, sb.hits_taken, sb.blocks, sb.falls) == (3, 2, 5, 5, 0)
    assert sb.fall_loss_rate == 0.0 and sb.mean_steps == pytest.approx(350 / 3)
    assert (sc.games, sc.hits, sc.blocks, sc.mean_steps) == (1, 0, 0, 0.0)
    idle = next(v for v in stats.values() if v.name == "d")
    assert (idle.games, idle.fight_games, idle.mean_steps, idle.end_reasons) == (0, 0, None, {})
    assert idle.hits_per_game is None
    # Scoped to the tournament: its one game and its two players.
    scoped = s.fight_stats(t)
    assert set(scoped) == {a, c}
    assert (scoped[a].games, scoped[a].hits, scoped[a].end_reasons) == (1, 0, {"forfeit": 1})


def test_head_to_head_from_both_sides(league) -> None:
    s, (a, b, c), t = league
    h2h = {(h.player_id, h.opponent_id): h for h in s.head_to_head()}
    assert set(h2h) == {(a, b), (b, a), (a, c), (c, a)}
    ab, ba = h2h[a, b], h2h[b, a]
    assert (ab.games, ab.wins, ab.losses, ab.draws, ab.score) == (3, 1, 1, 1, 0.5)
    assert (ba.wins, ba.losses, ba.draws) == (1, 1, 1)
    assert (h2h[c, a].score, h2h[a, c].score) == (1.0, 0.0)
    for (p, q), h in h2h.items():  # the two sides of a pairing add up
        assert h.score + h2h[q, p].score == 1.0 and h.games == h2h[q, p].games
    assert [(h.player_id, h.opponent_id) for h in s.head_to_head(t)] == [(a, c), (c, a)]


def test_fight_stats_are_given_for_both_sides_or_neither(league) -> None:
    s, (a, b, _), _ = league
    with pytest.raises(ValueError, match="hits"):
        s.record_match(red_id=a, blue_id=b, result="red", hits_red=1)
    with pytest.raises(ValueError, match="fell"):
        s.record_match(red_id=a, blue_id=b, result="red", fell_blue=True)
    s.record_match(red_id=a, blue_id=b, result="red")  # none at all: unknown
    stats = s.fight_stats()[a]
    assert (stats.games, stats.fight_games, stats.fall_games) == (5, 4, 4)
