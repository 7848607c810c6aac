"""matches.tournament and the league CLI: end to end, resume, concurrency, validation."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from leaderboard.store import Store
from matches.match import EnvSpec
from matches.tournament import TournamentConfig, TournamentError, run_tournament

TESTS = Path(__file__).parent
TOY = EnvSpec("toy_tag", {"max_steps": 30})


def config(tmp_path, **kw) -> TournamentConfig:
    base = dict(
        entrants=("random", "still", "random2=random"),
        env=TOY,
        games=2,
        db=str(tmp_path / "league.db"),
        name="t",
        record_dir=str(tmp_path / "rec"),
    )
    return TournamentConfig(**{**base, **kw})


def stored(db, name="t") -> list:
    with Store(db) as store:
        return store.matches(store.get_tournament(name).id)


def assert_elo_chains_consistent(db) -> None:
    """Every match has two rating rows and each player's ratings form one unbroken chain."""
    with Store(db) as store:
        for p in store.players():
            hist = store.elo_history(p.id)
            for prev, nxt in zip(hist, hist[1:], strict=False):
                assert nxt.elo_before == pytest.approx(prev.elo_after)
        ratings = store.elo_ratings()
        assert sum(ratings.values()) == pytest.approx(1200.0 * len(ratings))  # zero-sum


def test_round_robin_end_to_end_records_every_game_once_with_recordings(tmp_path):
    cfg = config(tmp_path, record="all")
    seen = []
    summary = run_tournament(cfg, progress=lambda d, t, r: seen.append((d, t)))
    rows = stored(cfg.db)
    assert [m.schedule_index for m in rows] == list(range(6)) == list(range(summary.played))
    assert seen[0] == (0, 6) and seen[-1] == (6, 6)
    with Store(cfg.db) as store:
        assert all(store.recording_file(m).exists() for m in rows)
    first = (rows[0].red_id, rows[0].blue_id)
    assert [(m.red_id, m.blue_id) for m in rows[:2]] == [first, first[::-1]]  # colours swapped
    assert {s.player for s in summary.placements} == {"random", "still", "random2"}
    assert sum(r.games for r in summary.standings) == 2 * 6
    assert_elo_chains_consistent(cfg.db)


def test_recordings_are_named_by_match_id_and_found_from_any_directory(tmp_path, monkeypatch):
    """Issue 13: a second tournament's recorded games had ids 7 and 8 but files named 00004_
    and 00005_ after their schedule index, stored relative to where the tournament ran."""
    run = tmp_path / "run"
    run.mkdir()
    monkeypatch.chdir(run)
    relative = dict(db="league.db", record_dir="rec")  # as the CLI passes them
    run_tournament(config(tmp_path, **relative, name="first"))  # ids 1-6, nothing recorded
    run_tournament(config(tmp_path, **relative, name="second", record="all"))
    monkeypatch.chdir(tmp_path)  # replay from elsewhere
    with Store(run / "league.db") as store:
        rows = store.matches(store.get_tournament("second").id)
        assert [m.id for m in rows] == list(range(7, 13))
        names = {p.id: p.name for p in store.players()}
        for m in rows:
            file = store.recording_file(m)
            assert file.is_file() and file.parent.parent == run / "rec"
            assert file.name == f"match-{m.id}_{names[m.red_id]}_vs_{names[m.blue_id]}.rrd"
    assert not list((run / "rec").rglob("pending-*"))


@pytest.mark.parametrize("fmt", ["single-elim", "double-elim", "swiss"])
def test_other_formats_run_to_a_champion(tmp_path, fmt):
    entrants = ("random", "still", "r2=random", "s2=still")
    summary = run_tournament(config(tmp_path, format=fmt, entrants=entrants, record="finals"))
    cfg = config(tmp_path)
    rows = stored(cfg.db)
    assert [m.schedule_index for m in rows] == list(range(len(rows))) and len(rows) >= 4
    assert summary.placements[0].place == 1
    recorded = [m for m in rows if m.recording_path]
    # finals only: the last games (double elimination: grand final and its possible reset)
    assert 0 < len(recorded) < len(rows) and recorded == rows[-len(recorded) :]


def test_two_workers_give_the_same_results_as_one(tmp_path):
    one = run_tournament(config(tmp_path / "a"))
    two = run_tournament(config(tmp_path / "b", workers=2))
    key = lambda db: [(m.schedule_index, m.result, m.score_red, m.steps) for m in stored(db)]  # noqa: E731
    assert key(config(tmp_path / "a").db) == key(config(tmp_path / "b").db)
    assert [r.elo for r in one.standings] == [r.elo for r in two.standings]


def test_resume_after_an_exception_plays_every_index_exactly_once(tmp_path):
    reference = run_tournament(config(tmp_path / "ref"))
    cfg = config(tmp_path)

    def stop_after_3(done, total, result):
        if done == 3 and result is not None:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_tournament(cfg, progress=stop_after_3)
    assert [m.schedule_index for m in stored(cfg.db)] == [0, 1, 2]
    with Store(cfg.db) as store:
        assert store.get_tournament("t").status == "aborted"
    with pytest.raises(TournamentError, match="--resume"):
        run_tournament(cfg)
    summary = run_tournament(cfg, resume=True)
    assert summary.resumed and (summary.played, summary.skipped) == (3, 3)
    assert [m.schedule_index for m in stored(cfg.db)] == list(range(6))
    assert [r.elo for r in summary.standings] == pytest.approx([r.elo for r in reference.standings])
    again = run_tournament(cfg, resume=True)  # finished: nothing more to play
    assert again.played == 0 and len(stored(cfg.db)) == 6


def test_every_game_has_its_own_seed_and_an_older_tournament_resumes_on_its_pairs(tmp_path):
    cfg = config(tmp_path)
    run_tournament(cfg)
    assert len({m.seed for m in stored(cfg.db)}) == 6
    # A tournament stored before (its config without "seeds") played each colour-swapped pair
    # on one seed, and resumes on that rule: the games it started with.
    old = config(tmp_path / "old")

    def stop_after_3(done, total, result):
        if done == 3 and result is not None:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_tournament(old, progress=stop_after_3)
    con = sqlite3.connect(old.db)
    with con:
        (text,) = con.execute("SELECT config FROM tournaments").fetchone()
        stored_config = json.loads(text)
        del stored_config["seeds"]
        con.execute("UPDATE tournaments SET config = ?", (json.dumps(stored_config),))
    con.close()
    assert run_tournament(old, resume=True).played == 3
    seeds = [m.seed for m in stored(old.db)]
    assert seeds[:3] == [m.seed for m in stored(cfg.db)][:3]
    assert seeds[3] == seeds[2] and seeds[5] == seeds[4]  # pairs 1 and 2 on one seed each


def test_resume_after_sigkill(tmp_path):
    cfg = config(tmp_path, env=EnvSpec("toy_tag", {"max_steps": 30, "step_delay": 0.01}))
    script = (
        "import dataclasses, json, sys\n"
        "from matches.match import EnvSpec\n"
        "from matches.tournament import TournamentConfig, run_tournament\n"
        "d = json.loads(sys.argv[1]); d['env'] = EnvSpec(**d['env'])\n"
        "d['entrants'] = tuple(d['entrants'])\n"
        "run_tournament(TournamentConfig(**d))\n"
    )
    arg = json.dumps(dataclasses.asdict(cfg))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), str(TESTS.parent)])}
    proc = subprocess.Popen([sys.executable, "-c", script, arg], env=env)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
            if Path(cfg.db).exists():
                try:
                    with sqlite3.connect(cfg.db, timeout=5) as c:
                        if c.execute("SELECT COUNT(*) FROM matches").fetchone()[0] >= 2:
                            break
                except sqlite3.OperationalError:
                    pass  # tables not created yet
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    before = [m.schedule_index for m in stored(cfg.db)]
    assert 2 <= len(before) < 6 and before == list(range(len(before)))
    run_tournament(cfg, resume=True)
    assert [m.schedule_index for m in stored(cfg.db)] == list(range(6))
    assert_elo_chains_consistent(cfg.db)


def test_concurrent_tournaments_share_one_store(tmp_path):
    errors = []

    def play(name):
        try:
            run_tournament(config(tmp_path, name=name))
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=play, args=(n,)) for n in ("a", "b", "c")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    for name in ("a", "b", "c"):
        assert [m.schedule_index for m in stored(config(tmp_path).db, name)] == list(range(6))
    assert_elo_chains_consistent(config(tmp_path).db)


def test_archive_holds_two_episodes_per_game_in_schedule_order(tmp_path):
    from agents.datasets import TrajectoryDataset

    cfg = config(tmp_path, archive=str(tmp_path / "ds"), entrants=("random", "still"), games=4)
    run_tournament(cfg)
    ds = TrajectoryDataset(tmp_path / "ds")
    metas = [ds.episode_info(i)["meta"] for i in range(ds.num_episodes)]
    assert [m["match"] for m in metas] == [0, 0, 1, 1, 2, 2, 3, 3]
    assert {m["entrant"] for m in metas} == {"random", "still"}


def test_validation_lists_every_bad_entrant_before_any_match(tmp_path):
    import toy_tag

    import agents

    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"garbage")
    env = toy_tag.parallel_env()
    from gymnasium import spaces

    wrong = agents.make("random", env.observation_space("red"), spaces.Box(-1, 1, (7,)))
    mismatched = agents.save(wrong, tmp_path / "wrong.pt")
    cfg = config(
        tmp_path,
        entrants=(
            *("random", "nosuchagent", str(tmp_path / "missing.pt")),
            *(str(corrupt), str(mismatched), "random"),
        ),
    )
    with pytest.raises(TournamentError) as info:
        run_tournament(cfg)
    text = str(info.value)
    assert len(info.value.problems) == 5, text
    assert "nosuchagent: unknown agent" in text and "missing: checkpoint" in text
    assert "corrupt: checkpoint" in text and "unreadable" in text
    assert "wrong: checkpoint" in text and "action space" in text
    assert "random: entrants 1 and 6 have the same name" in text
    assert "name them apart as NAME=REF, e.g. random_6=random" in text
    assert not Path(cfg.db).exists()
    from agents.errors import ArenaError

    assert isinstance(info.value, ArenaError) and isinstance(info.value, ValueError)


def test_unwritable_db_and_record_dir_fail_before_any_match(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    cfg = config(tmp_path, db=str(blocker / "x.db"), record="all", record_dir=str(blocker / "r"))
    with pytest.raises(TournamentError) as info:
        run_tournament(cfg)
    assert len(info.value.problems) == 2
    assert "database folder" in str(info.value) and "record dir" in str(info.value)


# -- CLI on the swordfight env -----------------------------------------------------------------
def _table_rows(output: str) -> list[list[str]]:
    """The cells of the rich table in `output`: its header, then its rows."""
    return [
        [cell.strip() for cell in line.strip("┃│").split(sep)]
        for line in output.splitlines()
        for sep in ("┃" if line.startswith("┃") else "│",)
        if line.startswith(("┃", "│"))
    ]


def test_cli_tournament_leaderboard_and_replay(tmp_path, monkeypatch):
    from arena.cli import app

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    runner = CliRunner()
    res = runner.invoke(
        app, ["tournament", "--max-steps", "15", "--workers", "1", "--record", "all"]
    )
    assert res.exit_code == 0, res.output
    assert "standings" in res.output and "random" in res.output and "still" in res.output
    assert Path("arena.db").exists() and list(Path("recordings").rglob("*.rrd"))
    standings = _table_rows(res.output)
    assert standings[0][:3] == ["place", "player", "pairing points"]

    # The tournament's standings are the leaderboard's lines (one tournament: the same games),
    # with the bracket's place and pairing points in front: one rendering, W/L/D in games.
    res = runner.invoke(app, ["leaderboard"])
    assert res.exit_code == 0, res.output
    board = _table_rows(res.output)
    assert board[0][1:] == [standings[0][1], *standings[0][3:]]
    assert "W/L/D games" in board[0] and "hits" in board[0]
    by_player = {row[1]: row[1:] for row in board[1:]}
    assert {row[1]: [row[1], *row[3:]] for row in standings[1:]} == by_player

    res = runner.invoke(
        app, ["leaderboard", "--format", "json", "--plot", "p.png", "--rrd", "e.rrd"]
    )
    assert res.exit_code == 0, res.output
    board = json.loads(res.output)
    assert {r["player"] for r in board} >= {"random", "still"}
    assert all(r["games"] == 2 * (len(board) - 1) for r in board)  # 2 games per pairing
    assert all(r["fight_games"] == r["games"] and r["mean_steps"] > 0 for r in board)
    assert Path("p.png").stat().st_size > 0 and Path("e.rrd").stat().st_size > 0
    for fmt, column in (("csv", "hits_per_game"), ("markdown", "| hits |"), ("table", "blocks")):
        res = runner.invoke(app, ["leaderboard", "--format", fmt])
        assert res.exit_code == 0 and column in res.output, res.output
        assert fmt == "csv" or "W/L/D count games" in res.output

    res = runner.invoke(app, ["replay"])  # as in the README's session: the latest recording
    assert res.exit_code == 1 and "no display" in res.output and "rerun " in res.output

    res = runner.invoke(app, ["tournament", "--entrant", "random", "--entrant", "bogus"])
    assert res.exit_code == 2 and "bogus: unknown agent" in res.output


# -- arena replay ------------------------------------------------------------------------------
@pytest.fixture
def two_tournaments(tmp_path, monkeypatch):
    """The README's session in miniature: a tournament with nothing recorded (ids 1-6), then one
    with every game recorded (ids 7-12), run in ``run/``; the test then works from elsewhere."""
    run = tmp_path / "run"
    run.mkdir()
    monkeypatch.chdir(run)
    relative = dict(db="league.db", record_dir="rec")
    run_tournament(config(tmp_path, **relative, name="first"))
    run_tournament(config(tmp_path, **relative, name="second", record="all"))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    monkeypatch.setenv("COLUMNS", "250")  # no wrapping in rich's output
    return run / "league.db"


def test_cli_replay_opens_the_latest_recording_lists_them_and_finds_them_from_elsewhere(
    two_tournaments, monkeypatch
):
    import arena.cli.league as league
    from arena.cli import app

    opened = []
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setattr(league.subprocess, "Popen", lambda cmd, **kw: opened.append(cmd))
    runner, db = CliRunner(), str(two_tournaments)
    res = runner.invoke(app, ["replay", "--db", db])  # no id: the latest recording
    assert res.exit_code == 0, res.output
    assert "match 12" in res.output and Path(opened[-1][1]).name.startswith("match-12_")
    res = runner.invoke(app, ["replay", "7", "--db", db])
    assert res.exit_code == 0, res.output
    assert Path(opened[-1][1]).is_file() and Path(opened[-1][1]).name.startswith("match-7_")

    res = runner.invoke(app, ["replay", "1", "--db", db])
    assert res.exit_code == 2 and "match 1 was not recorded" in res.output
    assert "recorded: 7, 8, 9, 10, 11, 12 (arena replay --list --db" in res.output
    res = runner.invoke(app, ["replay", "99", "--db", db])
    assert res.exit_code == 2 and "no match 99" in res.output

    res = runner.invoke(app, ["replay", "--list", "--db", db])
    assert res.exit_code == 0, res.output
    lines = [line for line in res.output.splitlines() if "match-" in line]
    assert len(lines) == 6
    for m, line in zip(stored(db, "second"), lines, strict=True):
        cells = line.split()
        assert cells[1] == str(m.id) and f"match-{m.id}_" in line and "missing" not in line
        assert ("draw" in line) == (m.result == "draw") and f"{m.hits_red}-{m.hits_blue}" in line


def test_cli_replay_web_prints_the_link_that_opens_the_recording_bound_to_localhost(
    two_tournaments, monkeypatch
):
    import arena.cli.league as league
    from arena.cli import app

    served = []
    monkeypatch.setattr(league.subprocess, "call", lambda cmd: served.append(cmd) or 0)
    runner, db = CliRunner(), str(two_tournaments)
    res = runner.invoke(app, ["replay", "7", "--db", db, "--web"])
    assert res.exit_code == 0, res.output
    # the page alone is Rerun's welcome screen: the link must name the stream (?url=)
    link = "http://localhost:9090/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A9876%2Fproxy"
    assert link in res.output
    cmd = served[-1]
    assert Path(cmd[1]).name.startswith("match-7_") and "--serve-web" in cmd
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1" and cmd[cmd.index("--port") + 1] == "9876"
    res = runner.invoke(app, ["replay", "--db", db, "--web", "--bind", "0.0.0.0", "--port", "8000"])
    assert res.exit_code == 0, res.output
    assert served[-1][served[-1].index("--bind") + 1] == "0.0.0.0"
    assert "http://localhost:8000/?url=" in res.output


def test_web_viewer_url_names_the_bound_host():
    from arena.cli.league import web_viewer_url

    assert web_viewer_url("10.0.0.5", 9090, 9876) == (
        "http://10.0.0.5:9090/?url=rerun%2Bhttp%3A%2F%2F10.0.0.5%3A9876%2Fproxy"
    )
    assert web_viewer_url("::", 1, 2).startswith("http://localhost:1/?url=")
