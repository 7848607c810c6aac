"""SQLite store for players, tournaments, matches, fight statistics and Elo history.

One file holds the whole league. Open it with ``Store(path)`` in every process that uses it (a
`Store` is one connection: never share it between processes or threads; pass the *path* to
workers). Two processes may write at once: each write is one ``BEGIN IMMEDIATE`` transaction,
which takes SQLite's write lock up front, and a writer that finds the lock taken waits up to
``busy_timeout_s`` (30 s) for it. The database runs in WAL mode, so readers never block writers;
the switch to WAL is retried while another connection holds the file, so processes opening a new
database together all succeed.

Whose file it is: ``Store(path)`` writes only into a new or empty file or an arena store (marked
by ``PRAGMA application_id`` `APPLICATION_ID`; a store from before that mark by its schema
version and tables). Any other SQLite file is refused untouched (no schema added, no switch to
WAL). ``Store(path, readonly=True)`` never writes (SQLite's ``mode=ro``): it reads a store on a
read-only file or file system, and refuses a missing, empty or foreign file (an arena store of an
older schema version it first migrates, where the file can be written).

Tables::

    players        id, name UNIQUE, algorithm, checkpoint_path, checkpoint_sha256, created
    tournaments    id, name UNIQUE, format, seed, config (JSON), status, created
    matches        id, tournament_id, round, schedule_index, red_id, blue_id, seed,
                   result ('red' | 'blue' | 'draw'), score_red, score_blue, steps, end_reason,
                   forfeit_reason, recording_path, created,
                   hits_red, hits_blue, blocks_red, blocks_blue, fell_red, fell_blue;
                   UNIQUE(tournament_id, schedule_index)
    rating_history id, player_id, match_id, elo_before, elo_after
    fighter_games  (a view) each match twice, once from each fighter's side: match_id,
                   tournament_id, colour, player_id, opponent_id, score (1 / 0.5 / 0),
                   hits, hits_taken, blocks, fell, steps, end_reason

Recordings: ``recording_path`` is kept relative to the database's folder (absolute when the file
lies outside it), whatever working directory the caller passed it from, so `Store.recording_file`
finds the file from any directory; rows stored before that was so hold a path relative to where
their tournament ran, which `recording_file` still tries.

Fight statistics: ``hits_*`` are hits landed, ``blocks_*`` blocks made (as the one attacked),
``fell_*`` 1 where that fighter went down (a knockdown), 0 where it did not; ``steps`` is the
game's length and ``end_reason`` how it ended ("hits_to_win", "knockdown", "time_limit",
"max_steps", "forfeit", "diverged", ...). NULL means unknown: matches recorded before schema
version 2, or by a caller that did not pass them. `Store.fight_stats` and `Store.head_to_head`
aggregate them in SQL.

Schema versions (``PRAGMA user_version``) and migrations: a new database is created at version 1
and then migrated like an old one, so both end with the same schema; each migration runs inside
the opening transaction. Version 1: the tables above without the fight statistics. Version 2:
``matches`` gains the six fight-statistic columns (NULL for the matches already stored) and the
``fighter_games`` view.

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
import os
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from .bradley_terry import fit_bradley_terry
from .elo import DEFAULT_K, INITIAL_RATING, Game, update
from .errors import ConflictError, DuplicateMatchError, StoreError

log = logging.getLogger(__name__)

SCHEMA_VERSION = 2
#: ``PRAGMA application_id`` of an arena store ("ARNA"): what marks a file as arena's
APPLICATION_ID = 0x41524E41
#: the tables every arena store has (a store written before the application id is known by them)
_ARENA_TABLES = frozenset({"players", "tournaments", "matches", "rating_history"})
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

#: ``{version: SQL}``: the statements that take a database from ``version - 1`` to ``version``
_MIGRATIONS = {
    2: """
ALTER TABLE matches ADD COLUMN hits_red    INTEGER CHECK (hits_red >= 0);
ALTER TABLE matches ADD COLUMN hits_blue   INTEGER CHECK (hits_blue >= 0);
ALTER TABLE matches ADD COLUMN blocks_red  INTEGER CHECK (blocks_red >= 0);
ALTER TABLE matches ADD COLUMN blocks_blue INTEGER CHECK (blocks_blue >= 0);
ALTER TABLE matches ADD COLUMN fell_red    INTEGER CHECK (fell_red IN (0, 1));
ALTER TABLE matches ADD COLUMN fell_blue   INTEGER CHECK (fell_blue IN (0, 1));
CREATE VIEW fighter_games AS
    SELECT id AS match_id, tournament_id, 'red' AS colour, red_id AS player_id,
           blue_id AS opponent_id,
           CASE result WHEN 'red' THEN 1.0 WHEN 'draw' THEN 0.5 ELSE 0.0 END AS score,
           hits_red AS hits, hits_blue AS hits_taken, blocks_red AS blocks, fell_red AS fell,
           steps, end_reason
    FROM matches
    UNION ALL
    SELECT id, tournament_id, 'blue', blue_id, red_id,
           CASE result WHEN 'blue' THEN 1.0 WHEN 'draw' THEN 0.5 ELSE 0.0 END,
           hits_blue, hits_red, blocks_blue, fell_blue, steps, end_reason
    FROM matches;
""",
}


def _execute_script(c: sqlite3.Connection, script: str) -> None:
    """Run ``;``-separated statements inside the current transaction (`executescript` would
    commit it first)."""
    for statement in script.split(";"):
        if statement.strip():
            c.execute(statement)


@dataclass(frozen=True)
class _FileKind:
    """What an SQLite file holds, read from its header and schema (`_inspect`)."""

    application_id: int
    user_version: int
    tables: tuple[str, ...]  #: its tables and views (SQLite's own left out)
    objects: int  #: everything in ``sqlite_master`` (tables, views, indexes, triggers)

    @property
    def empty(self) -> bool:
        """A new or empty file: nothing in it yet, no header marks."""
        return self.objects == 0 and self.user_version == 0 and self.application_id == 0

    @property
    def arena(self) -> bool:
        """Arena's store: its application id, or (a store from before the id was written) a
        schema version and arena's tables."""
        if self.application_id == APPLICATION_ID:
            return True
        return (
            self.application_id == 0
            and self.user_version >= 1
            and _ARENA_TABLES <= set(self.tables)
        )


def _inspect(c: sqlite3.Connection) -> _FileKind:
    """Read what the file is without writing anything, in one read transaction (so that another
    process creating the schema meanwhile is seen whole or not at all); raises
    `sqlite3.DatabaseError` for a file that is not SQLite."""
    own = not c.in_transaction
    if own:
        c.execute("BEGIN")
    try:
        rows = c.execute("SELECT type, name FROM sqlite_master").fetchall()
        application_id = c.execute("PRAGMA application_id").fetchone()[0]
        user_version = c.execute("PRAGMA user_version").fetchone()[0]
    finally:
        if own:
            c.execute("COMMIT")
    tables = sorted(
        name for kind, name in rows if kind in ("table", "view") and not name.startswith("sqlite_")
    )
    return _FileKind(application_id, user_version, tuple(tables), len(rows))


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
    recording_path: str | None  #: relative to the database's folder (`Store.recording_file`)
    created: str
    hits_red: int | None = None  #: hits landed (None: not recorded)
    hits_blue: int | None = None
    blocks_red: int | None = None  #: blocks made
    blocks_blue: int | None = None
    fell_red: int | None = None  #: 1 if that fighter went down, 0 if not (None: not recorded)
    fell_blue: int | None = None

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


@dataclass(frozen=True)
class FightStats:
    """One player's fight statistics over its games (`Store.fight_stats`).

    Totals count the games where the statistic is known (``fight_games`` for hits and blocks,
    ``fall_games`` for falls); the per-game properties are None where no game is.
    """

    player_id: int
    name: str
    games: int  #: games played (in the scope asked for)
    fight_games: int  #: of which hits and blocks are known
    hits: int  #: hits landed, over ``fight_games``
    hits_taken: int
    blocks: int  #: blocks made
    fall_games: int  #: games in which whether it fell is known
    falls: int  #: games in which it went down
    lost_by_fall: int  #: games it went down in and lost
    mean_steps: float | None  #: mean game length in env steps (None: no lengths)
    end_reasons: dict[str, int]  #: ``{end_reason: games}`` ("unknown" where not stored)

    @property
    def hits_per_game(self) -> float | None:
        """Hits landed per game (None: none recorded)."""
        return self.hits / self.fight_games if self.fight_games else None

    @property
    def hits_taken_per_game(self) -> float | None:
        """Hits taken per game (None: none recorded)."""
        return self.hits_taken / self.fight_games if self.fight_games else None

    @property
    def blocks_per_game(self) -> float | None:
        """Blocks made per game (None: none recorded)."""
        return self.blocks / self.fight_games if self.fight_games else None

    @property
    def fall_loss_rate(self) -> float | None:
        """Share of its games (where falls are known) that it lost by going down."""
        return self.lost_by_fall / self.fall_games if self.fall_games else None


@dataclass(frozen=True)
class HeadToHead:
    """One player's games against one opponent (`Store.head_to_head`), from the player's side."""

    player_id: int
    opponent_id: int
    games: int
    wins: int
    losses: int
    draws: int

    @property
    def score(self) -> float:
        """Points per game against this opponent: 1 a win, 0.5 a draw."""
        return (self.wins + 0.5 * self.draws) / self.games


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
        readonly: bool = False,
    ) -> None:
        self.path = Path(path)
        self.k = float(k)
        self.initial_rating = float(initial_rating)
        self.readonly = bool(readonly)
        self._busy_timeout_s = float(busy_timeout_s)
        if readonly:
            self._open_readonly()
        else:
            self._open_writable()

    def _connect(self, target: str | Path, *, uri: bool = False) -> sqlite3.Connection:
        conn = sqlite3.connect(
            target,
            timeout=self._busy_timeout_s,
            isolation_level=None,
            check_same_thread=True,
            uri=uri,
        )
        conn.row_factory = sqlite3.Row
        # Before any other statement, so that every lock this connection waits for (the schema
        # read, the journal-mode switch, the first transaction) waits up to the timeout.
        conn.execute(f"PRAGMA busy_timeout = {int(self._busy_timeout_s * 1000)}")
        return conn

    def _open_writable(self) -> None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._conn = self._connect(self.path)
        except (OSError, sqlite3.Error) as e:
            raise StoreError(
                self.path,
                f"cannot create or open the database file; is its folder writable? ({e})",
            ) from e
        try:
            # What the file is decides whether arena may write into it at all: nothing is
            # written (not even the switch to WAL) into an SQLite file that is not arena's.
            self._check_arena_file(_inspect(self._conn))
            self._conn.execute("PRAGMA foreign_keys = ON")
            self._use_wal()
            self._conn.execute("PRAGMA synchronous = NORMAL")  # safe with WAL, much faster
            with self._transaction() as c:
                # Read again under the write lock: another process may have created it since.
                found = _inspect(c)
                self._check_arena_file(found)
                version = found.user_version
                fresh = found.empty
                if fresh:  # a new file: create version 1, then migrate like any other
                    _execute_script(c, _SCHEMA)
                    version = 1
                for v in range(version + 1, SCHEMA_VERSION + 1):
                    _execute_script(c, _MIGRATIONS[v])
                    if not fresh:
                        log.info("%s: migrated the schema to version %d", self.path, v)
                c.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                c.execute(f"PRAGMA application_id = {APPLICATION_ID}")
        except StoreError:
            self._conn.close()
            raise
        except sqlite3.Error as e:
            self._conn.close()
            raise StoreError(self.path, f"not a usable arena database ({e})") from e

    def _open_readonly(self) -> None:
        """Open for reading only (``mode=ro``): nothing is ever written, so it works on a file or
        folder this process cannot write. A read-only folder without the WAL index (``-shm``)
        is read as an immutable file, since no one can be writing it."""
        if self.path.is_dir():
            raise StoreError(self.path, "is a directory, not a database file")
        if not self.path.is_file():
            raise StoreError(self.path, "does not exist")
        target = Path(os.path.abspath(self.path)).as_uri()
        try:
            try:
                self._conn = self._connect(f"{target}?mode=ro", uri=True)
                found = _inspect(self._conn)
            except sqlite3.OperationalError as e:
                if "unable to open" not in str(e):
                    raise
                self._conn.close()
                self._conn = self._connect(f"{target}?mode=ro&immutable=1", uri=True)
                found = _inspect(self._conn)
        except sqlite3.Error as e:
            raise StoreError(self.path, f"not a usable arena database ({e})") from e
        try:
            if found.empty:
                raise StoreError(self.path, "is empty: no league has been stored in it yet")
            self._check_arena_file(found)
            old = found.user_version < SCHEMA_VERSION
            if old and not (os.access(self.path, os.W_OK) and os.access(self.path.parent, os.W_OK)):
                raise StoreError(
                    self.path,
                    f"has schema version {found.user_version}, older than this code's "
                    f"({SCHEMA_VERSION}), and cannot be migrated here: it is not writable",
                )
            self._conn.execute("PRAGMA query_only = ON")
        except BaseException:
            self._conn.close()
            raise
        if old:  # arena's own store, just older: migrate it as any writer would, then read
            self._conn.close()
            Store(self.path, busy_timeout_s=self._busy_timeout_s).close()
            self._open_readonly()

    def _check_arena_file(self, found: _FileKind) -> None:
        """Raise `StoreError` unless the file is new, empty or an arena store of a known
        version (see `_inspect`)."""
        if found.empty:
            return
        if not found.arena:
            tables = ", ".join(found.tables) or "no tables"
            raise StoreError(
                self.path,
                f"is an SQLite database but not an arena store (application id "
                f"{found.application_id}, user_version {found.user_version}, holds {tables}); "
                "arena uses only new or empty files and its own stores",
            )
        if found.user_version > SCHEMA_VERSION:
            raise StoreError(
                self.path, f"schema version {found.user_version} is newer than this code's"
            )

    def _use_wal(self) -> None:
        """Switch to WAL unless the file already is. The switch takes an exclusive lock, and
        SQLite reports a competing lock at once instead of calling the busy handler (it would
        deadlock otherwise), so several processes opening a new file together must retry it."""
        deadline = time.monotonic() + self._busy_timeout_s
        delay = 0.005
        while True:
            try:
                mode = self._conn.execute("PRAGMA journal_mode").fetchone()[0]
                if mode.lower() != "wal":
                    mode = self._conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
                break
            except sqlite3.OperationalError as e:
                if "locked" not in str(e) and "busy" not in str(e):
                    raise
                if time.monotonic() > deadline:
                    raise
                time.sleep(delay)
                delay = min(2 * delay, 0.2)
        if mode.lower() != "wal":
            log.warning("%s: journal mode is %s, not WAL", self.path, mode)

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
        hits_red: int | None = None,
        hits_blue: int | None = None,
        blocks_red: int | None = None,
        blocks_blue: int | None = None,
        fell_red: bool | None = None,
        fell_blue: bool | None = None,
        rated: bool = True,
    ) -> RecordedMatch:
        """Write one match and (if ``rated``) both players' Elo updates in one transaction.

        ``result`` is the winning side ('red' / 'blue') or 'draw'; a forfeit is a win for the
        side that did not forfeit, with ``forfeit_reason`` set. ``recording_path`` is a path as
        seen from the working directory (stored relative to the database's folder). The fight
        statistics (hits landed, blocks made, whether the fighter went down) are given for both
        sides or for neither (None: unknown). The Elo update starts from each player's latest
        stored rating, read inside the transaction. Raises
        `DuplicateMatchError` if ``(tournament_id, schedule_index)`` is already recorded (then
        nothing is written), KeyError for unknown players.
        """
        if result not in ("red", "blue", "draw"):
            raise ValueError(f"result must be 'red', 'blue' or 'draw', got {result!r}")
        if red_id == blue_id:
            raise ValueError(f"a player cannot play itself (player {red_id})")
        fight = {
            "hits": (hits_red, hits_blue),
            "blocks": (blocks_red, blocks_blue),
            "fell": (fell_red, fell_blue),
        }
        for what, pair in fight.items():
            if (pair[0] is None) != (pair[1] is None):
                raise ValueError(f"give {what} for both sides or for neither, got {pair}")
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
            None if recording_path is None else self._stored_path(recording_path),
            *(None if v is None else int(v) for pair in fight.values() for v in pair),
        )
        try:
            with self._transaction() as c:
                for pid in (red_id, blue_id):
                    if c.execute("SELECT 1 FROM players WHERE id = ?", (pid,)).fetchone() is None:
                        raise KeyError(f"no player {pid} in {self.path}")
                cur = c.execute(
                    "INSERT INTO matches (tournament_id, round, schedule_index, red_id, blue_id, "
                    "seed, result, score_red, score_blue, steps, end_reason, forfeit_reason, "
                    "recording_path, hits_red, hits_blue, blocks_red, blocks_blue, fell_red, "
                    f"fell_blue) VALUES ({', '.join('?' * len(row))})",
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

    def _stored_path(self, path: str | Path) -> str:
        """`path` (from the working directory) as the store keeps it: relative to the
        database's folder when the file lies inside it, else absolute."""
        full = Path(os.path.abspath(path))
        folder = Path(os.path.abspath(self.path.parent))
        return str(full.relative_to(folder) if full.is_relative_to(folder) else full)

    def set_recording_path(self, match_id: int, path: str | Path | None) -> None:
        """Point a match at its recording (None: none), e.g. after renaming the file."""
        stored = None if path is None else self._stored_path(path)
        try:
            with self._transaction() as c:
                cur = c.execute(
                    "UPDATE matches SET recording_path = ? WHERE id = ?", (stored, match_id)
                )
                if cur.rowcount != 1:
                    raise KeyError(f"no match {match_id} in {self.path}")
        except sqlite3.Error as e:
            raise self._wrap(e) from e

    def recording_file(self, match: MatchRow) -> Path | None:
        """Where `match`'s recording is, from this working directory (None: not recorded): the
        stored path against the database's folder; for a row from before paths were stored that
        way, against the working directory if the file is there and not beside the database.
        The path may not exist (a deleted recording)."""
        if not match.recording_path:
            return None
        beside_db = self.path.parent / match.recording_path  # an absolute path stays itself
        if not beside_db.exists() and Path(match.recording_path).exists():
            return Path(match.recording_path)
        return beside_db

    def get_match(self, match_id: int) -> MatchRow:
        """A match by id (KeyError if unknown)."""
        row = self._conn.execute("SELECT * FROM matches WHERE id = ?", (match_id,)).fetchone()
        if row is None:
            raise KeyError(f"no match {match_id} in {self.path}")
        return MatchRow(**row)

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

    # ---------------------------------------------------------------- fight statistics
    def fight_stats(self, tournament_id: int | None = None) -> dict[int, FightStats]:
        """``{player_id: FightStats}``: hits landed and taken, blocks, falls, game lengths and
        end reasons summed over each player's games (one SQL query over ``fighter_games``).

        With ``tournament_id`` only that tournament's games and players count; without, every
        player appears, those with no games with zero games.
        """
        scope = "" if tournament_id is None else "WHERE g.tournament_id = :t"
        cur = self._conn.execute(
            "SELECT p.id AS player_id, p.name, COUNT(g.match_id) AS games, "
            "COUNT(g.hits) AS fight_games, TOTAL(g.hits) AS hits, "
            "TOTAL(g.hits_taken) AS hits_taken, TOTAL(g.blocks) AS blocks, "
            "COUNT(g.fell) AS fall_games, TOTAL(g.fell) AS falls, "
            "TOTAL(g.fell = 1 AND g.score = 0) AS lost_by_fall, AVG(g.steps) AS mean_steps "
            f"FROM players p {'JOIN' if tournament_id is not None else 'LEFT JOIN'} "
            f"fighter_games g ON g.player_id = p.id {scope} GROUP BY p.id ORDER BY p.id",
            {"t": tournament_id},
        )
        rows = {r["player_id"]: dict(r) for r in cur}
        reasons: dict[int, dict[str, int]] = {pid: {} for pid in rows}
        cur = self._conn.execute(
            "SELECT player_id, COALESCE(end_reason, 'unknown'), COUNT(*) FROM fighter_games g "
            f"{scope} GROUP BY player_id, end_reason ORDER BY player_id, end_reason",
            {"t": tournament_id},
        )
        for pid, reason, n in cur:
            reasons[pid][reason] = n
        counts = ("hits", "hits_taken", "blocks", "falls", "lost_by_fall")
        return {
            pid: FightStats(
                **{k: int(v) if k in counts else v for k, v in r.items()},
                end_reasons=reasons[pid],
            )
            for pid, r in rows.items()
        }

    def head_to_head(self, tournament_id: int | None = None) -> list[HeadToHead]:
        """Every pair of players that met, from each side (so both (a, b) and (b, a) appear):
        games, wins, losses, draws, by player then opponent id."""
        scope = "" if tournament_id is None else "WHERE tournament_id = ?"
        cur = self._conn.execute(
            "SELECT player_id, opponent_id, COUNT(*), TOTAL(score = 1.0), TOTAL(score = 0.0), "
            f"TOTAL(score = 0.5) FROM fighter_games {scope} "
            "GROUP BY player_id, opponent_id ORDER BY player_id, opponent_id",
            () if tournament_id is None else (tournament_id,),
        )
        return [HeadToHead(a, b, n, int(w), int(lo), int(d)) for a, b, n, w, lo, d in cur]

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
