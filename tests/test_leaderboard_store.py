"""SQLite store: round trips, one transaction per match, concurrent writers, resume, errors."""

from __future__ import annotations

import multiprocessing as mp
import os
import sqlite3
import threading
from pathlib import Path

import pytest

from leaderboard.elo import update
from leaderboard.store import APPLICATION_ID, DuplicateMatchError, Store, StoreError


@pytest.fixture
def store(tmp_path: Path):
    with Store(tmp_path / "league.db") as s:
        yield s


def two_players(store: Store) -> tuple[int, int]:
    a = store.add_player(
        "alice", algorithm="sac", checkpoint_path="ck/a.pt", checkpoint_sha256="aa"
    )
    b = store.add_player("bob", algorithm="ppo", checkpoint_path="ck/b.pt", checkpoint_sha256="bb")
    return a.id, b.id


def test_pragmas(store: Store) -> None:
    c = store._conn
    assert c.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert c.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    assert c.execute("PRAGMA busy_timeout").fetchone()[0] == 30_000


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "league.db"
    with Store(path) as s:
        a, b = two_players(s)
        t = s.create_tournament("spring", "swiss", 7, {"rounds": 3, "seeding": ["alice", "bob"]})
        rec = s.record_match(
            tournament_id=t.id,
            round=1,
            schedule_index=0,
            red_id=a,
            blue_id=b,
            seed=123,
            result="red",
            score_red=5.0,
            score_blue=2.5,
            steps=900,
            end_reason="knockout",
            recording_path=tmp_path / "rec/0.rrd",
        )
        s.record_match(
            tournament_id=t.id,
            round=1,
            schedule_index=1,
            red_id=b,
            blue_id=a,
            result="draw",
            forfeit_reason=None,
        )
    with Store(path) as s:  # survives reopening
        p = s.get_player("alice")
        assert (p.id, p.algorithm, p.checkpoint_path, p.checkpoint_sha256) == (
            a,
            "sac",
            "ck/a.pt",
            "aa",
        )
        assert s.get_player(b).name == "bob"
        t2 = s.get_tournament("spring")
        assert t2.config == {"rounds": 3, "seeding": ["alice", "bob"]}
        assert (t2.format, t2.seed, t2.status) == ("swiss", 7, "running")
        m0, m1 = s.matches(t2.id)
        assert (m0.id, m0.seed, m0.score_red, m0.steps, m0.end_reason) == (
            rec.match_id,
            123,
            5.0,
            900,
            "knockout",
        )
        assert m0.recording_path == "rec/0.rrd" and m0.winner_id == a and m0.score == 1.0
        assert m1.result == "draw" and m1.winner_id is None
        assert s.played_indices(t2.id) == {0, 1}
        assert s.games(t2.id) == [(a, b, 1.0), (b, a, 0.5)]
        ra, rb = update(1200, 1200, 1.0)
        rb, ra = update(rb, ra, 0.5)
        assert s.elo(a) == pytest.approx(ra) and s.elo(b) == pytest.approx(rb)
        assert s.elo_ratings() == {a: pytest.approx(ra), b: pytest.approx(rb)}
        history = s.elo_history("alice")
        assert [h.match_id for h in history] == [m0.id, m1.id]
        assert history[0].elo_before == 1200 and history[1].elo_before == history[0].elo_after
        s.set_tournament_status(t2.id, "finished")
        assert s.get_tournament(t2.id).status == "finished"


def test_recording_paths_resolve_from_any_working_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A tournament run in one folder, its recordings replayed from another (issue 13)."""
    run, elsewhere = tmp_path / "run", tmp_path / "elsewhere"
    (run / "recordings").mkdir(parents=True)
    elsewhere.mkdir()
    outside = tmp_path / "outside.rrd"
    for f in (run / "recordings/a.rrd", outside):
        f.write_bytes(b"rrd")
    monkeypatch.chdir(run)
    with Store("league.db") as s:  # paths as a tournament passes them: from its folder
        a, b = two_players(s)
        inside = s.record_match(
            red_id=a, blue_id=b, result="red", recording_path="recordings/a.rrd"
        )
        beyond = s.record_match(red_id=a, blue_id=b, result="red", recording_path="../outside.rrd")
        bare = s.record_match(red_id=a, blue_id=b, result="draw")
    monkeypatch.chdir(elsewhere)
    with Store(run / "league.db") as s:
        m_in, m_out, m_bare = (s.get_match(r.match_id) for r in (inside, beyond, bare))
        assert m_in.recording_path == "recordings/a.rrd"  # beside the db: relative to it
        assert m_out.recording_path == str(outside)  # outside its folder: absolute
        assert s.recording_file(m_in).resolve() == (run / "recordings/a.rrd").resolve()
        assert s.recording_file(m_out) == outside and s.recording_file(m_bare) is None
        s.set_recording_path(inside.match_id, run / "recordings/b.rrd")
        assert s.get_match(inside.match_id).recording_path == "recordings/b.rrd"
        with pytest.raises(KeyError):
            s.get_match(99)
        with pytest.raises(KeyError):
            s.set_recording_path(99, None)


def test_a_row_stored_relative_to_the_old_working_directory_still_resolves_there(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Rows written before paths were kept relative to the database: relative to where their
    tournament ran, which `recording_file` tries when the file is not beside the database."""
    db = tmp_path / "dbs" / "league.db"
    with Store(db) as s:
        a, b = two_players(s)
        m = s.record_match(red_id=a, blue_id=b, result="red").match_id
        s._conn.execute("UPDATE matches SET recording_path = 'rec/old.rrd' WHERE id = ?", (m,))
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec/old.rrd").write_bytes(b"rrd")
    monkeypatch.chdir(tmp_path)
    with Store(db) as s:
        assert s.recording_file(s.get_match(m)) == Path("rec/old.rrd")


def test_standings(store: Store) -> None:
    a, b = two_players(store)
    c = store.add_player("carol").id
    store.add_player("idle")
    for i in range(6):
        store.record_match(red_id=a, blue_id=b, result="red" if i < 5 else "draw")
        store.record_match(red_id=c, blue_id=b, result="blue" if i < 3 else "red")
    rows = store.standings(n_bootstrap=50, seed=1)
    assert [r.name for r in rows][0] == "alice"
    by_name = {r.name: r for r in rows}
    assert (by_name["alice"].wins, by_name["alice"].draws, by_name["alice"].games) == (5, 1, 6)
    assert by_name["bob"].games == 12 and by_name["idle"].games == 0
    for r in rows:
        assert r.bt_lower <= r.bt <= r.bt_upper
        assert r.elo == pytest.approx(store.elo(r.player_id))
    t = store.create_tournament("t", "round_robin", 0)
    store.record_match(tournament_id=t.id, schedule_index=0, red_id=a, blue_id=c, result="blue")
    scoped = store.standings(t.id, n_bootstrap=0)
    assert {r.name for r in scoped} == {"alice", "carol"}
    assert scoped[0].name == "carol" and scoped[0].bt_lower is None


def test_record_match_is_one_transaction(store: Store, monkeypatch: pytest.MonkeyPatch) -> None:
    a, b = two_players(store)
    store.record_match(red_id=a, blue_id=b, result="red")

    def fail(*args: object, **kwargs: object) -> None:
        raise RuntimeError("crash between the match row and its rating rows")

    monkeypatch.setattr(store, "_insert_ratings", fail)
    with pytest.raises(RuntimeError):
        store.record_match(red_id=a, blue_id=b, result="blue", schedule_index=5)
    assert len(store.matches()) == 1
    assert len(store.elo_history("alice")) == 1
    monkeypatch.undo()
    store.record_match(red_id=a, blue_id=b, result="blue")  # the connection is still usable
    assert len(store.matches()) == 2
    assert store.elo(a) + store.elo(b) == pytest.approx(2400)


def test_duplicate_schedule_index_rejected(store: Store) -> None:
    a, b = two_players(store)
    t = store.create_tournament("t", "swiss", 0)
    store.record_match(tournament_id=t.id, schedule_index=3, red_id=a, blue_id=b, result="red")
    before = store.elo_ratings()
    with pytest.raises(DuplicateMatchError, match="schedule index 3"):
        store.record_match(tournament_id=t.id, schedule_index=3, red_id=b, blue_id=a, result="red")
    assert len(store.matches(t.id)) == 1
    assert store.elo_ratings() == before
    # Another tournament may use the same index.
    t2 = store.create_tournament("t2", "swiss", 0)
    store.record_match(tournament_id=t2.id, schedule_index=3, red_id=a, blue_id=b, result="red")


def test_bad_inputs(store: Store) -> None:
    a, b = two_players(store)
    with pytest.raises(ValueError):
        store.record_match(red_id=a, blue_id=a, result="red")
    with pytest.raises(ValueError):
        store.record_match(red_id=a, blue_id=b, result="win")
    with pytest.raises(KeyError):
        store.record_match(red_id=a, blue_id=999, result="red")
    with pytest.raises(KeyError):
        store.get_player("nobody")
    with pytest.raises(ValueError):
        store.add_player("alice")
    assert store.add_player("alice", algorithm="sac", checkpoint_sha256="aa", exist_ok=True).id == a
    with pytest.raises(ValueError):
        store.add_player("alice", algorithm="ddpg", exist_ok=True)
    assert store.matches() == []


def test_resume_tournament(store: Store) -> None:
    t, resumed = store.resume_tournament("cup", "single_elimination", 3, {"seeding": ["x", "y"]})
    assert not resumed
    t2, resumed = store.resume_tournament("cup", "single_elimination", 3, {"seeding": ["x", "y"]})
    assert resumed and t2.id == t.id
    with pytest.raises(ValueError):
        store.resume_tournament("cup", "single_elimination", 4, {"seeding": ["x", "y"]})
    with pytest.raises(ValueError):
        store.create_tournament("cup", "swiss", 0)


def _writer(path: str, first_index: int, n: int, barrier) -> None:
    with Store(path) as s:
        a, b = s.get_player("alice").id, s.get_player("bob").id
        t = s.get_tournament("shared").id
        barrier.wait(timeout=60)  # start writing together, so the writers really contend
        for i in range(n):
            result = ("red", "blue", "draw")[(first_index + i) % 3]
            s.record_match(
                tournament_id=t,
                schedule_index=first_index + i,
                red_id=a if i % 2 else b,
                blue_id=b if i % 2 else a,
                result=result,
            )


def test_concurrent_writers(tmp_path: Path) -> None:
    path = tmp_path / "league.db"
    with Store(path) as s:
        two_players(s)
        s.create_tournament("shared", "round_robin", 0)
    ctx = mp.get_context("spawn")  # no fork: the test process has torch loaded
    barrier = ctx.Barrier(2)
    procs = [ctx.Process(target=_writer, args=(str(path), k * 50, 50, barrier)) for k in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=120)
        assert p.exitcode == 0
    with Store(path) as s:
        t = s.get_tournament("shared").id
        assert s.played_indices(t) == set(range(100))
        assert len(s.matches(t)) == 100
        for name in ("alice", "bob"):
            h = s.elo_history(name)
            assert len(h) == 100
            # No lost update: each match starts from the rating the previous one left.
            assert h[0].elo_before == 1200
            for prev, cur in zip(h, h[1:], strict=False):
                assert cur.elo_before == prev.elo_after
        assert sum(s.elo_ratings().values()) == pytest.approx(2400)


def test_unwritable_path_is_a_clear_error(tmp_path: Path) -> None:
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("x")
    with pytest.raises(StoreError) as e:
        Store(blocker / "league.db")
    assert str(blocker / "league.db") in str(e.value)
    assert e.value.path == str(blocker / "league.db")


def test_corrupt_file_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "corrupt.db"
    path.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(StoreError, match="corrupt.db"):
        Store(path)


def test_newer_schema_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "future.db"
    Store(path).close()
    with sqlite3.connect(path) as c:
        c.execute("PRAGMA user_version = 99")
    with pytest.raises(StoreError, match="newer"):
        Store(path)


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write into read-only folders")
def test_read_only_folder_is_a_clear_error(tmp_path: Path) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(StoreError, match="ro"):
            Store(folder / "league.db")
    finally:
        folder.chmod(0o755)


def _open_together(paths: list[Path], threads: int) -> list[Exception]:
    """Open each new file from `threads` threads released at once; the errors they met."""
    errors: list[Exception] = []

    def open_one(path: Path, barrier: threading.Barrier) -> None:
        barrier.wait(timeout=30)
        try:
            Store(path).close()
        except Exception as exc:  # reported by the caller
            errors.append(exc)

    for path in paths:
        barrier = threading.Barrier(threads)
        pool = [threading.Thread(target=open_one, args=(path, barrier)) for _ in range(threads)]
        for t in pool:
            t.start()
        for t in pool:
            t.join()
    return errors


def _open_in_lockstep(folder: str, n: int, barrier) -> None:
    for i in range(n):
        barrier.wait(timeout=60)
        Store(Path(folder) / f"p{i}.db").close()


def test_many_connections_opening_a_new_file_at_once_all_succeed(tmp_path: Path) -> None:
    """A flaky race: several tournaments opening a *new* database together could fail with
    "database is locked" at the switch to WAL (which SQLite does not retry on its own)."""
    errors = _open_together([tmp_path / f"t{i}.db" for i in range(60)], threads=8)
    assert not errors, f"{len(errors)} of 480 opens failed, e.g. {errors[0]}"
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(3)
    args = (str(tmp_path), 20, barrier)
    procs = [ctx.Process(target=_open_in_lockstep, args=args) for _ in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=120)
    assert [p.exitcode for p in procs] == [0, 0, 0]
    for i in (0, 19):
        with Store(tmp_path / f"p{i}.db", readonly=True) as s:
            assert s.players() == []
            assert s._conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def _foreign(path: Path, sql: str) -> bytes:
    c = sqlite3.connect(path)
    c.executescript(sql)
    c.close()
    return path.read_bytes()


@pytest.mark.parametrize(
    "sql",
    [
        "CREATE TABLE notes (id INTEGER PRIMARY KEY, t TEXT); INSERT INTO notes VALUES (1, 'x');",
        "CREATE TABLE players (id INTEGER PRIMARY KEY, nick TEXT);",  # a conflicting schema
        "PRAGMA user_version = 7;",  # no tables, but someone's version mark
        "PRAGMA application_id = 1234; CREATE TABLE t (x);",
    ],
    ids=["foreign", "conflicting", "versioned", "other-app"],
)
def test_a_database_that_is_not_arena_s_is_refused_and_left_untouched(tmp_path, sql) -> None:
    path = tmp_path / "theirs.db"
    before = _foreign(path, sql)
    for readonly in (False, True):
        with pytest.raises(StoreError, match="not an arena store"):
            Store(path, readonly=readonly)
    assert path.read_bytes() == before  # no schema added, not switched to WAL
    assert not Path(f"{path}-wal").exists()


def test_an_empty_file_becomes_a_store_and_arena_stores_are_marked(tmp_path: Path) -> None:
    path = tmp_path / "empty.db"
    path.write_bytes(b"")
    with pytest.raises(StoreError, match="empty"):  # reading creates nothing
        Store(path, readonly=True)
    assert path.read_bytes() == b""
    with Store(path) as s:
        assert s._conn.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
        s.add_player("a")
    with Store(path, readonly=True) as s:
        assert [p.name for p in s.players()] == ["a"]


def test_a_read_only_store_writes_nothing(tmp_path: Path) -> None:
    path = tmp_path / "league.db"
    with Store(path) as s:
        a, b = two_players(s)
        s.record_match(red_id=a, blue_id=b, result="red")
    before = path.read_bytes()
    with Store(path, readonly=True) as s:
        assert len(s.matches()) == 1 and s.standings(n_bootstrap=0)[0].name == "alice"
        with pytest.raises(StoreError, match="readonly"):
            s.add_player("carol")
    assert path.read_bytes() == before
    with pytest.raises(StoreError, match="directory"):
        Store(tmp_path, readonly=True)
    with pytest.raises(StoreError, match="does not exist"):
        Store(tmp_path / "missing.db", readonly=True)
    assert not (tmp_path / "missing.db").exists()
