"""SQLite store for players, tournaments, matches and Elo history.

One file holds the whole league. Open it with ``Store(path)`` in every process that uses it (a
`Store` is one connection: never share it between processes or threads; pass the *path* to
workers). Two processes may write at once: each write is one ``BEGIN IMMEDIATE`` transaction,
which takes SQLite's write lock up front, and a writer that finds the lock taken waits up to
``busy_timeout_s`` (30 s) for it. The database runs in WAL mode, so readers never block writers.

Tables::

    players        id, name UNIQUE, algorithm, checkpoint_path, checkpoint_sha256, created
    tournaments    id, name UNIQUE, format, seed, config (JSON), status, created
    matches        id, tournament_id, round, schedule_index, red_id, blue_id, seed,
                   result ('red' | 'blue' | 'draw'), score_red, score_blue, steps, end_reason,
                   forfeit_reason, recording_path, created;
                   UNIQUE(tournament_id, schedule_index)
    rating_history id, player_id, match_id, elo_before, elo_after

`Store.record_match` writes a match row *and* both players' Elo updates in one transaction, so
the store never holds a result without its rating change or the reverse. It reads each player's
latest rating inside that transaction, so concurrent writers never lose an update, and the
``UNIQUE(tournament_id, schedule_index)`` constraint makes a resumed tournament unable to record
a game twice (`DuplicateMatchError`).

Elo is global (one rating per player across all tournaments, starting at ``initial_rating``):
it survives restarts and resumes because it is read back from ``rating_history``.

Resuming a tournament::

    store = Store("league.db")
    t = store.get_tournament("spring")                 # or create_tournament(...)
    done = {m.schedule_index: m for m in store.matches(t.id)}
    # rebuild the bracket (see leaderboard.brackets), report done[i] for issued indices in done,
    # play the rest and record each with store.record_match(tournament_id=t.id, ...)
"""

from __future__ import annotations

import json
import logging
import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from .bradley_terry import fit_bradley_terry
from .elo import DEFAULT_K, INITIAL_RATING, Game, update
from .errors import ConflictError, DuplicateMatchError, StoreError

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
Result = Literal["red", "blue", "draw"]
TournamentStatus = Literal["running", "finished", "aborted"]

_SCHEMA = """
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


@dataclass(frozen=True)
class PlayerRow:
    """A registered player (an agent checkpoint)."""

    id: int
    name: str
    algorithm: str
    checkpoint_path: str | None
    checkpoint_sha256: str | None
    created: str


@dataclass(frozen=True)
class TournamentRow:
    """A tournament: its bracket format, seed and config (a JSON object)."""

    id: int
    name: str
    format: str
    seed: int
    config: dict[str, Any]
    status: str
    created: str


@dataclass(frozen=True)
class MatchRow:
    """One recorded match. ``result`` is the winning side or 'draw'."""

    id: int
    tournament_id: int | None
    round: int
    schedule_index: int | None
    red_id: int
    blue_id: int
    seed: int | None
    result: str
    score_red: float | None
    score_blue: float | None
    steps: int | None
    end_reason: str | None
    forfeit_reason: str | None
    recording_path: str | None
    created: str

    @property
    def winner_id(self) -> int | None:
        """The winner's player id, None for a draw."""
        return {"red": self.red_id, "blue": self.blue_id}.get(self.result)

    @property
    def score(self) -> float:
        """Red's game score: 1 win, 0.5 draw, 0 loss."""
        return {"red": 1.0, "draw": 0.5, "blue": 0.0}[self.result]


@dataclass(frozen=True)
class RecordedMatch:
    """What `Store.record_match` wrote: the match id and both Elo moves (None when unrated)."""

    match_id: int
    red_before: float | None = None
    red_after: float | None = None
    blue_before: float | None = None
    blue_after: float | None = None


@dataclass(frozen=True)
class EloPoint:
    """One step of a player's Elo history."""

    match_id: int
    elo_before: float
    elo_after: float
    created: str


@dataclass(frozen=True)
class StandingRow:
    """One line of `Store.standings`."""

    player_id: int
    name: str
    elo: float
    bt: float  #: Bradley–Terry rating (Elo scale, mean ``initial_rating``)
    bt_lower: float | None  #: bootstrap interval, None when not computed
    bt_upper: float | None
    wins: int
    losses: int
    draws: int

    @property
    def games(self) -> int:
        """Games played (in the standings' scope)."""
        return self.wins + self.losses + self.draws


class Store:
    """A connection to one league database; see the module docstring.

    ``k`` and ``initial_rating`` set the Elo rule `record_match` applies. Use as a context
    manager or call `close`.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        k: float = DEFAULT_K,
        initial_rating: float = INITIAL_RATING,
        busy_timeout_s: float = 30.0,
    ) -> None:
        self.path = Path(path)
        self.k = float(k)
        self.initial_rating = float(initial_rating)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._conn = sqlite3.connect(
                self.path, timeout=busy_timeout_s, isolation_level=None, check_same_thread=True
            )
        except (OSError, sqlite3.Error) as e:
            raise StoreError(
                path, f"cannot create or open the database file; is its folder writable? ({e})"
            ) from e
        try:
            self._conn.row_factory = sqlite3.Row
            self._conn.execute(f"PRAGMA busy_timeout = {int(busy_timeout_s * 1000)}")
            self._conn.execute("PRAGMA foreign_keys = ON")
            mode = self._conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if mode.lower() != "wal":
                log.warning("%s: journal mode is %s, not WAL", self.path, mode)
            self._conn.execute("PRAGMA synchronous = NORMAL")  # safe with WAL, much faster
            with self._transaction() as c:
                version = c.execute("PRAGMA user_version").fetchone()[0]
                if version > SCHEMA_VERSION:
                    raise StoreError(path, f"schema version {version} is newer than this code's")
                for statement in _SCHEMA.split(";"):
                    if statement.strip():
                        c.execute(statement)
                c.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        except StoreError:
            self._conn.close()
            raise
        except sqlite3.Error as e:
            self._conn.close()
            raise StoreError(path, f"not a usable arena database ({e})") from e

    # ---------------------------------------------------------------- plumbing
    def close(self) -> None:
        """Close the connection."""
        self._conn.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        """One write transaction: BEGIN IMMEDIATE takes the write lock now (waiting up to the
        busy timeout), so the reads inside see the latest committed state and nobody writes in
        between; any exception rolls everything back."""
        self._conn.execute("BEGIN IMMEDIATE")
        try:
            yield self._conn
        except BaseException:
            self._conn.execute("ROLLBACK")
            raise
        self._conn.execute("COMMIT")

    def _wrap(self, e: sqlite3.Error) -> StoreError:
        return StoreError(self.path, str(e))

    # ---------------------------------------------------------------- players
    def add_player(
        self,
        name: str,
        *,
        algorithm: str = "",
        checkpoint_path: str | Path | None = None,
        checkpoint_sha256: str | None = None,
        exist_ok: bool = False,
    ) -> PlayerRow:
        """Register a player. With ``exist_ok``, an existing player of that name is returned if
        its algorithm and checkpoint hash match (a `ConflictError` if they differ)."""
        ckpt = None if checkpoint_path is None else str(checkpoint_path)
        try:
            with self._transaction() as c:
                row = c.execute("SELECT * FROM players WHERE name = ?", (name,)).fetchone()
                if row is not None:
                    existing = PlayerRow(**row)
                    if not exist_ok:
                        raise ConflictError(f"player {name!r} already exists")
                    if (existing.algorithm, existing.checkpoint_sha256) != (
                        algorithm,
                        checkpoint_sha256,
                    ):
                        raise ConflictError(
                            f"player {name!r} exists with algorithm={existing.algorithm!r}, "
                            f"sha256={existing.checkpoint_sha256!r}; use another name"
                        )
                    return existing
                cur = c.execute(
                    "INSERT INTO players (name, algorithm, checkpoint_path, checkpoint_sha256) "
                    "VALUES (?, ?, ?, ?)",
                    (name, algorithm, ckpt, checkpoint_sha256),
                )
                player_id = cur.lastrowid
        except sqlite3.Error as e:
            raise self._wrap(e) from e
        return self.get_player(player_id)

    def get_player(self, player: int | str) -> PlayerRow:
        """A player by id or name (KeyError if unknown)."""
        column = "name" if isinstance(player, str) else "id"
        row = self._conn.execute(f"SELECT * FROM players WHERE {column} = ?", (player,)).fetchone()
        if row is None:
            raise KeyError(f"no player {player!r} in {self.path}")
        return PlayerRow(**row)

    def players(self) -> list[PlayerRow]:
        """All players, by id."""
        return [PlayerRow(**r) for r in self._conn.execute("SELECT * FROM players ORDER BY id")]

    # ---------------------------------------------------------------- tournaments
    def create_tournament(
        self, name: str, format: str, seed: int, config: dict[str, Any] | None = None
    ) -> TournamentRow:
        """Create a tournament (`ConflictError` if the name is taken; resume with `get_tournament`).

        ``config`` must be JSON-serialisable; store the bracket's ``seeding`` in it so a resumed
        run rebuilds the same bracket.
        """
        text = json.dumps(config or {}, sort_keys=True)
        try:
            with self._transaction() as c:
                cur = c.execute(
                    "INSERT INTO tournaments (name, format, seed, config) VALUES (?, ?, ?, ?)",
                    (name, format, int(seed), text),
                )
                tid = cur.lastrowid
        except sqlite3.IntegrityError as e:
            raise ConflictError(f"tournament {name!r} already exists in {self.path}") from e
        except sqlite3.Error as e:
            raise self._wrap(e) from e
        return self.get_tournament(tid)

    def get_tournament(self, tournament: int | str) -> TournamentRow:
        """A tournament by id or name (KeyError if unknown)."""
        column = "name" if isinstance(tournament, str) else "id"
        row = self._conn.execute(
            f"SELECT * FROM tournaments WHERE {column} = ?", (tournament,)
        ).fetchone()
        if row is None:
            raise KeyError(f"no tournament {tournament!r} in {self.path}")
        d = dict(row)
        d["config"] = json.loads(d["config"])
        return TournamentRow(**d)

    def resume_tournament(
        self, name: str, format: str, seed: int, config: dict[str, Any] | None = None
    ) -> tuple[TournamentRow, bool]:
        """Get tournament ``name``, or create it. Returns ``(tournament, resumed)``.

        Resuming checks that format, seed and config match what was stored (`ConflictError` if not),
        since a different bracket would give the stored schedule indices another meaning.
        """
        try:
            t = self.get_tournament(name)
        except KeyError:
            try:
                return self.create_tournament(name, format, seed, config), False
            except ConflictError:  # another process created it just now
                t = self.get_tournament(name)
        wanted = (format, int(seed), json.loads(json.dumps(config or {}, sort_keys=True)))
        if (t.format, t.seed, t.config) != wanted:
            raise ConflictError(
                f"tournament {name!r} exists with format={t.format!r}, seed={t.seed}, "
                f"config={t.config}; cannot resume it with different settings"
            )
        return t, True

    def set_tournament_status(self, tournament_id: int, status: TournamentStatus) -> None:
        """Mark a tournament 'running', 'finished' or 'aborted'."""
        try:
            with self._transaction() as c:
                cur = c.execute(
                    "UPDATE tournaments SET status = ? WHERE id = ?", (status, tournament_id)
                )
                if cur.rowcount != 1:
                    raise KeyError(f"no tournament {tournament_id} in {self.path}")
        except sqlite3.Error as e:
            raise self._wrap(e) from e

    def tournaments(self) -> list[TournamentRow]:
        """All tournaments, by id."""
        ids = [r[0] for r in self._conn.execute("SELECT id FROM tournaments ORDER BY id")]
        return [self.get_tournament(i) for i in ids]

    # ---------------------------------------------------------------- matches
    def record_match(
        self,
        *,
        red_id: int,
        blue_id: int,
        result: Result,
        tournament_id: int | None = None,
        round: int = 0,
        schedule_index: int | None = None,
        seed: int | None = None,
        score_red: float | None = None,
        score_blue: float | None = None,
        steps: int | None = None,
        end_reason: str | None = None,
        forfeit_reason: str | None = None,
        recording_path: str | Path | None = None,
        rated: bool = True,
    ) -> RecordedMatch:
        """Write one match and (if ``rated``) both players' Elo updates in one transaction.

        ``result`` is the winning side ('red' / 'blue') or 'draw'; a forfeit is a win for the
        side that did not forfeit, with ``forfeit_reason`` set. The Elo update starts from each
        player's latest stored rating, read inside the transaction. Raises
        `DuplicateMatchError` if ``(tournament_id, schedule_index)`` is already recorded (then
        nothing is written), KeyError for unknown players.
        """
        if result not in ("red", "blue", "draw"):
            raise ValueError(f"result must be 'red', 'blue' or 'draw', got {result!r}")
        if red_id == blue_id:
            raise ValueError(f"a player cannot play itself (player {red_id})")
        score = {"red": 1.0, "draw": 0.5, "blue": 0.0}[result]
        row = (
            tournament_id,
            int(round),
            schedule_index,
            red_id,
            blue_id,
            seed,
            result,
            score_red,
            score_blue,
            steps,
            end_reason,
            forfeit_reason,
            None if recording_path is None else str(recording_path),
        )
        try:
            with self._transaction() as c:
                for pid in (red_id, blue_id):
                    if c.execute("SELECT 1 FROM players WHERE id = ?", (pid,)).fetchone() is None:
                        raise KeyError(f"no player {pid} in {self.path}")
                cur = c.execute(
                    "INSERT INTO matches (tournament_id, round, schedule_index, red_id, blue_id, "
                    "seed, result, score_red, score_blue, steps, end_reason, forfeit_reason, "
                    "recording_path) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    row,
                )
                match_id = cur.lastrowid
                if not rated:
                    return RecordedMatch(match_id)
                red_before = self._elo(c, red_id)
                blue_before = self._elo(c, blue_id)
                red_after, blue_after = update(red_before, blue_before, score, self.k)
                self._insert_ratings(
                    c,
                    match_id,
                    ((red_id, red_before, red_after), (blue_id, blue_before, blue_after)),
                )
        except sqlite3.IntegrityError as e:
            if "matches.tournament_id, matches.schedule_index" in str(e):
                raise DuplicateMatchError(
                    self.path,
                    f"tournament {tournament_id} already has a match at schedule index "
                    f"{schedule_index}",
                ) from e
            raise self._wrap(e) from e
        except sqlite3.Error as e:
            raise self._wrap(e) from e
        return RecordedMatch(match_id, red_before, red_after, blue_before, blue_after)

    def _elo(self, c: sqlite3.Connection, player_id: int) -> float:
        row = c.execute(
            "SELECT elo_after FROM rating_history WHERE player_id = ? ORDER BY id DESC LIMIT 1",
            (player_id,),
        ).fetchone()
        return self.initial_rating if row is None else float(row[0])

    def _insert_ratings(
        self, c: sqlite3.Connection, match_id: int, rows: tuple[tuple[int, float, float], ...]
    ) -> None:
        c.executemany(
            "INSERT INTO rating_history (player_id, match_id, elo_before, elo_after) "
            "VALUES (?, ?, ?, ?)",
            [(pid, match_id, before, after) for pid, before, after in rows],
        )

    def matches(self, tournament_id: int | None = None) -> list[MatchRow]:
        """Matches of one tournament (by schedule index), or all matches (by id) if None."""
        if tournament_id is None:
            cur = self._conn.execute("SELECT * FROM matches ORDER BY id")
        else:
            cur = self._conn.execute(
                "SELECT * FROM matches WHERE tournament_id = ? ORDER BY schedule_index, id",
                (tournament_id,),
            )
        return [MatchRow(**r) for r in cur]

    def played_indices(self, tournament_id: int) -> set[int]:
        """Schedule indices already recorded for a tournament (skip these on resume)."""
        cur = self._conn.execute(
            "SELECT schedule_index FROM matches WHERE tournament_id = ? "
            "AND schedule_index IS NOT NULL",
            (tournament_id,),
        )
        return {r[0] for r in cur}

    def games(self, tournament_id: int | None = None) -> list[Game]:
        """Results as `Game` ``(red_id, blue_id, red score)``, for `fit_bradley_terry`."""
        return [Game(m.red_id, m.blue_id, m.score) for m in self.matches(tournament_id)]

    # ---------------------------------------------------------------- ratings
    def elo(self, player_id: int) -> float:
        """Current Elo of one player (``initial_rating`` before its first rated match)."""
        return self._elo(self._conn, player_id)

    def elo_ratings(self) -> dict[int, float]:
        """Current Elo of every player, ``{player_id: elo}``."""
        ratings = {p.id: self.initial_rating for p in self.players()}
        cur = self._conn.execute(
            "SELECT player_id, elo_after FROM rating_history WHERE id IN "
            "(SELECT MAX(id) FROM rating_history GROUP BY player_id)"
        )
        ratings.update({r[0]: float(r[1]) for r in cur})
        return ratings

    def elo_history(self, player: int | str) -> list[EloPoint]:
        """A player's Elo after each of its rated matches, oldest first."""
        pid = self.get_player(player).id
        cur = self._conn.execute(
            "SELECT h.match_id, h.elo_before, h.elo_after, m.created FROM rating_history h "
            "JOIN matches m ON m.id = h.match_id WHERE h.player_id = ? ORDER BY h.id",
            (pid,),
        )
        return [EloPoint(*r) for r in cur]

    def standings(
        self,
        tournament_id: int | None = None,
        *,
        n_bootstrap: int = 200,
        seed: int = 0,
    ) -> list[StandingRow]:
        """Leaderboard: Elo, Bradley–Terry with bootstrap interval, W/L/D, best BT first.

        With ``tournament_id`` the games (hence W/L/D and Bradley–Terry) are that tournament's
        and only its players appear; Elo is always the global current rating.
        ``n_bootstrap=0`` skips the intervals.
        """
        matches = self.matches(tournament_id)
        players = {p.id: p for p in self.players()}
        if tournament_id is not None:
            ids = {m.red_id for m in matches} | {m.blue_id for m in matches}
            players = {i: p for i, p in players.items() if i in ids}
        if not players:
            return []
        wld = {i: [0, 0, 0] for i in players}
        for m in matches:
            if m.result == "draw":
                wld[m.red_id][2] += 1
                wld[m.blue_id][2] += 1
            else:
                wld[m.winner_id][0] += 1
                wld[m.blue_id if m.result == "red" else m.red_id][1] += 1
        fit = fit_bradley_terry(
            [Game(m.red_id, m.blue_id, m.score) for m in matches],
            players=list(players),
            anchor_rating=self.initial_rating,
            n_bootstrap=n_bootstrap,
            rng=seed,
        )
        elo = self.elo_ratings()
        rows = []
        for pid, p in players.items():
            lo, hi = fit.interval(pid) if n_bootstrap > 0 else (None, None)
            w, l, d = wld[pid]
            rows.append(StandingRow(pid, p.name, elo[pid], fit.rating(pid), lo, hi, w, l, d))
        rows.sort(key=lambda r: (-r.bt, -r.elo, r.player_id))
        return rows
