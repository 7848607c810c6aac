"""Issue 16, reliability: no hang on a full disk, no rated forfeit from a broken checkpoint, no
orphan workers, no raw traceback from any input tried. One section per item of the issue (the
store's items, concurrent opens and foreign files, are in test_leaderboard_store.py); the CLI
table at the end runs every bad input and wants one line, a non-zero exit and no traceback."""

from __future__ import annotations

import dataclasses
import errno
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import agents
from agents.errors import CheckpointError
from matches.match import EnvSpec
from matches.tournament import TournamentConfig, TournamentError, run_tournament

TESTS = Path(__file__).parent
TOY = EnvSpec("toy_tag", {"max_steps": 20})


def toy_spaces():
    import toy_tag

    env = toy_tag.parallel_env()
    return env.observation_space("red"), env.action_space("red")


@pytest.fixture(scope="module")
def ppo_file(tmp_path_factory) -> Path:
    """An untrained PPO checkpoint for the toy env's spaces."""
    path = tmp_path_factory.mktemp("ckpt") / "ppo.pt"
    agents.save(agents.make("ppo", *toy_spaces(), seed=0), path)
    return path


def _variant(src: Path, dst: Path, change) -> Path:
    payload = torch.load(src, weights_only=True)
    change(payload)
    torch.save(payload, dst)
    return dst


def _grow_a_tensor(p: dict) -> None:
    actor = p["state_dict"]["actor"]
    key = next(k for k, v in actor.items() if v.ndim >= 1)
    actor[key] = torch.zeros(actor[key].shape[0] + 1, *actor[key].shape[1:])


def _drop_a_tensor(p: dict) -> None:
    actor = p["state_dict"]["actor"]
    del actor[next(iter(actor))]


def _claims(algorithm: str, config: bool = True):
    def change(p: dict) -> None:
        p["algorithm"] = algorithm
        if not config:
            p["config"] = None

    return change


#: checkpoints that unpickle but are broken: (what is wrong, how, what the error says)
BROKEN = [
    ("shape", _grow_a_tensor, "size mismatch"),
    ("missing-tensor", _drop_a_tensor, "Missing key"),
    ("missing-part", lambda p: p["state_dict"].pop("actor"), "missing ['actor']"),
    ("config-key", lambda p: p["config"].__setitem__("bogus", 1), "bogus"),
    ("claims-sac", _claims("sac"), "sac config does not fit"),
    ("claims-ddpg", _claims("ddpg", config=False), "do not fit a 'ddpg' agent"),
    ("claims-i2a-ppo", _claims("i2a-ppo"), "do not fit a 'i2a-ppo' agent"),
    ("claims-random", _claims("random", config=False), "do not fit a 'random' agent"),
]


@pytest.mark.parametrize("what, change, says", BROKEN, ids=[b[0] for b in BROKEN])
def test_a_checkpoint_that_unpickles_but_is_broken_is_a_checkpoint_error(
    ppo_file, tmp_path, what, change, says
):
    path = _variant(ppo_file, tmp_path / f"{what}.pt", change)
    with pytest.raises(CheckpointError) as info:
        agents.load(path, device="cpu")
    assert str(path) in str(info.value) and says in str(info.value)
    assert "\n" not in str(info.value)


def test_a_malicious_pickle_s_message_names_torch_s_reason(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, ("echo never",))

    path = tmp_path / "evil.pt"
    torch.save({"format": "arena-checkpoint", "x": Evil()}, path)
    with pytest.raises(CheckpointError) as info:
        agents.load(path)
    text = str(info.value)
    assert "unsupported GLOBAL posix.system" in text and str(path) in text
    assert "weights_only` set to `False`" not in text  # not torch's hint to run the code


def test_tournament_preflight_refuses_a_broken_checkpoint_and_stores_nothing(ppo_file, tmp_path):
    broken = _variant(ppo_file, tmp_path / "claims.pt", _claims("random", config=False))
    shape = _variant(ppo_file, tmp_path / "shape.pt", _grow_a_tensor)
    cfg = TournamentConfig(
        entrants=("random", f"x={broken}", f"y={shape}", f"ok={ppo_file}"),
        env=TOY,
        db=str(tmp_path / "league.db"),
    )
    with pytest.raises(TournamentError) as info:
        run_tournament(cfg)
    problems = info.value.problems
    assert len(problems) == 2, problems
    assert problems[0].startswith(f"x: checkpoint {broken} does not load")
    assert "'random' agent" in problems[0]
    assert problems[1].startswith(f"y: checkpoint {shape} does not load")
    assert "size mismatch" in problems[1]
    assert not Path(cfg.db).exists()  # no game stored, no rating moved


# -- 1. a recording that cannot be written fails alone, at once ---------------------------------
def _recorded_tournament(tmp_path) -> TournamentConfig:
    return TournamentConfig(
        entrants=("random", "still"),
        env=TOY,
        db=str(tmp_path / "league.db"),
        name="t",
        record="all",
        record_dir=str(tmp_path / "rec"),
    )


def _assert_stored_without_recordings(cfg: TournamentConfig, caplog) -> None:
    from leaderboard.store import Store

    with Store(cfg.db, readonly=True) as store:
        rows = store.matches(store.get_tournament("t").id)
        assert [m.schedule_index for m in rows] == [0, 1]  # both games stored and rated
        assert all(m.recording_path is None for m in rows)
        assert len(store.elo_history("random")) == 2
    assert not list(Path(cfg.record_dir).rglob("*.rrd*"))  # no truncated or temp file left
    warned = [r.getMessage() for r in caplog.records if "not recorded" in r.getMessage()]
    assert len(warned) == 2, warned


def test_a_full_disk_fails_each_recording_and_the_tournament_goes_on(tmp_path, monkeypatch, caplog):
    """The writer failing with ENOSPC (Rerun's own file sink hung in flush here)."""

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("matches.recorder.open", full, raising=False)
    cfg = _recorded_tournament(tmp_path)
    summary = run_tournament(cfg)
    assert summary.played == 2
    _assert_stored_without_recordings(cfg, caplog)
    assert "No space left on device" in caplog.text


def test_free_space_is_checked_before_each_recording(tmp_path, monkeypatch, caplog):
    import collections
    import shutil

    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(2**30, 2**30 - 2**20, 2**20))
    cfg = _recorded_tournament(tmp_path)
    run_tournament(cfg)
    _assert_stored_without_recordings(cfg, caplog)
    assert "does not fit: 1.0 MiB free" in caplog.text


# -- 3. killing a tournament leaves no worker behind, and SIGTERM is Ctrl-C --------------------
def _descendants(pid: int) -> set[int]:
    """Every live process below `pid` (children, theirs, ...), from /proc."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            children.setdefault(int(stat.rsplit(")", 1)[1].split()[1]), []).append(int(entry))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def _running(pids: set[int]) -> set[int]:
    """Those of `pids` still running (a zombie has exited: it only waits to be reaped)."""
    alive = set()
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            alive.add(pid)
    return alive


def _wait_for(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def _pool_started(proc: subprocess.Popen, workers: int) -> set[int]:
    """Wait until `proc` runs its pool (resource tracker, fork server and the workers below it);
    return those processes."""
    pool: set[int] = set()

    def started() -> bool:
        assert proc.poll() is None, "the tournament ended before its pool started"
        pool.update(_descendants(proc.pid))
        return len(_running(pool)) >= 2 + workers

    _wait_for(started, 120, "the worker pool")
    return pool


def _status(db: Path) -> str | None:
    try:
        with sqlite3.connect(db, timeout=5) as c:
            row = c.execute("SELECT status FROM tournaments WHERE name = 't'").fetchone()
    except sqlite3.Error:
        return None
    return row and row[0]


def _subprocess_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), str(TESTS.parent)])}


def test_sigkilled_tournament_leaves_no_worker_process_behind(tmp_path):
    script = (
        "import sys\n"
        "from matches.match import EnvSpec\n"
        "from matches.tournament import TournamentConfig, run_tournament\n"
        "env = EnvSpec('toy_tag', {'max_steps': 10**6, 'step_delay': 0.001})\n"
        "run_tournament(TournamentConfig(entrants=('random', 'still'), env=env, games=4,\n"
        "               db=sys.argv[1], name='t', workers=2))\n"
    )
    db = tmp_path / "league.db"
    proc = subprocess.Popen([sys.executable, "-c", script, str(db)], env=_subprocess_env())
    pool: set[int] = set()
    try:
        pool = _pool_started(proc, workers=2)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        _wait_for(lambda: not _running(pool), 10, f"workers {_running(pool)} to exit")
    finally:
        for pid in _running(pool | {proc.pid}):  # only what this test started
            os.kill(pid, signal.SIGKILL)
        proc.wait(timeout=30)


def test_sigterm_stops_arena_tournament_like_ctrl_c(tmp_path):
    db = tmp_path / "league.db"
    args = ["tournament", "-e", "still", "-e", "still2=still", "--max-steps", "1000000"]
    args += ["--hits-to-win", "1000", "--workers", "2", "--db", str(db), "--name", "t"]
    code = "from arena.cli import app; app()"
    proc = subprocess.Popen(
        [sys.executable, "-c", code, *args],
        env=_subprocess_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    pool: set[int] = set()
    try:
        pool = _pool_started(proc, workers=2)
        _wait_for(lambda: _status(db) == "running", 60, "the tournament to start")
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 130 and "interrupted" in out, out
        assert "Traceback" not in out, out
        assert _status(db) == "aborted"
        _wait_for(lambda: not _running(pool), 10, f"workers {_running(pool)} to exit")
    finally:
        for pid in _running(pool | {proc.pid}):
            os.kill(pid, signal.SIGKILL)
        proc.wait(timeout=30)


# -- 4. a run whose directory stops taking writes ends with a clear error -------------------------
TINY_RUN = ["frames_per_batch=64", "env.max_steps=40", "eval.every=0", "agent.epochs=1"]
TINY_RUN += ["checkpoint_every=64"]


def _full_after(calls: int, real, under: Path):
    """`agents.checkpoint.save` that fails with ENOSPC under `under` after `calls` saves there."""
    seen = []

    def save(agent, path, **extra):
        if Path(path).is_relative_to(under):
            seen.append(path)
            if len(seen) > calls:
                raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(agent, path, **extra)

    return save


@pytest.mark.parametrize("rescue", [False, True], ids=["no-rescue", "rescue-dir"])
def test_a_full_disk_in_training_keeps_the_last_checkpoint_and_says_so(
    tmp_path, monkeypatch, rescue
):
    from agents.checkpoint import load, save
    from arena.training.config import load_config
    from arena.training.rundir import TrainError
    from arena.training.trainer import Trainer

    run, elsewhere = tmp_path / "run", tmp_path / "rescue"
    sets = TINY_RUN + ([f"rescue_dir='{elsewhere}'"] if rescue else [])
    cfg = load_config("ppo", None, sets, steps=192, num_envs=2, workers=0)
    trainer = Trainer(cfg, run)
    monkeypatch.setattr("arena.training.trainer.save", _full_after(1, save, run))
    with pytest.raises(TrainError) as info:
        trainer.fit()
    text = str(info.value)
    assert "No space left on device" in text and "previous checkpoint is intact" in text, text
    assert load(run / "checkpoints" / "latest.pt").steps == 64  # the last good one
    if rescue:
        assert f"saved the current state (step 128) to {elsewhere / 'latest.pt'}" in text
        assert load(elsewhere / "latest.pt").steps == 128  # the work since it, kept
    else:
        assert not elsewhere.exists() and "rescue" not in text


def test_an_unwritable_run_directory_in_training_is_one_line_not_a_traceback(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from arena.cli import app

    def denied(self, metrics):
        raise PermissionError(errno.EACCES, "Permission denied", str(self.jsonl))

    monkeypatch.setattr("arena.training.metrics.MetricsLog.write", denied)
    args = ["train", "ppo", "--steps", "64", "--num-envs", "2", "--workers", "0"]
    args += ["--out", str(tmp_path / "run")]
    for pair in TINY_RUN:
        args += ["--set", pair]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 1, result.output
    assert "Permission denied" in result.output and "metrics.jsonl" in result.output
    assert "Traceback" not in result.output and not isinstance(result.exception, OSError)


# -- 5. config.toml: refused when empty, written atomically once validated ---------------------
@pytest.mark.parametrize("text", ["", "# nothing\n", "steps = 2048\n", "algo = [\n"])
def test_resume_refuses_an_empty_or_unreadable_config(tmp_path, text):
    from typer.testing import CliRunner

    from arena.cli import app

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.toml").write_text(text)
    result = CliRunner().invoke(app, ["train", "--resume", str(run)])
    assert result.exit_code == 2, result.output
    assert "config.toml" in result.output and len(result.output.strip().splitlines()) == 1
    assert (run / "config.toml").read_text() == text  # not overwritten with the defaults


def test_config_is_written_only_once_the_options_are_valid(tmp_path):
    from agents.errors import ConfigError
    from arena.training.config import load_config
    from arena.training.trainer import Trainer

    cfg = load_config("ppo", None, TINY_RUN, steps=64, num_envs=3, workers=2)
    with pytest.raises(ConfigError, match="multiple of workers"):
        Trainer(cfg, tmp_path / "run")
    assert not (tmp_path / "run" / "config.toml").exists()


# -- 9. a resume drops the metrics rows of the work it rolled back ------------------------------
def test_resume_truncates_metrics_to_the_checkpoint_step(tmp_path):
    import json

    from arena.training.config import load_config, resume_config
    from arena.training.trainer import Trainer

    run = tmp_path / "run"
    Trainer(load_config("ppo", None, TINY_RUN, steps=128, num_envs=2, workers=0), run).fit()
    config_text = (run / "config.toml").read_text()
    metrics = run / "metrics.jsonl"
    assert [json.loads(x)["steps"] for x in metrics.read_text().splitlines()] == [64, 128]
    # A run killed after its checkpoint at 128 had logged two more batches, the last cut short.
    with metrics.open("a") as f:
        f.write(json.dumps({"steps": 192}) + "\n" + json.dumps({"steps": 256}) + '\n{"ste')
    Trainer(resume_config(run, []), run, resume=True)  # nothing changed: config.toml kept
    assert (run / "config.toml").read_text() == config_text
    Trainer(resume_config(run, ["steps=192"]), run, resume=True).fit()
    steps = [json.loads(x)["steps"] for x in metrics.read_text().splitlines()]
    assert steps == [64, 128, 192]
    assert "steps = 192" in (run / "config.toml").read_text()


# -- 7, 8. every bad input: one line, a non-zero exit, no traceback -----------------------------
@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory) -> dict[str, str]:
    """The files the CLI table feeds the commands: {name: path}."""
    from agents.checkpoint import save
    from arena.env import swordfight_v0
    from leaderboard.store import Store

    d = tmp_path_factory.mktemp("inputs")
    (d / "junk.db").write_bytes(os.urandom(4096))
    (d / "empty.db").write_bytes(b"")
    (d / "folder.db").mkdir()
    (d / "blocker").write_text("a file where a folder should be")
    (d / "notes.txt").write_text("not a recording")
    (d / "many.toml").write_text("algo = 'ppo'\nsteps = 'many'\n")
    for name, sql in (
        ("foreign", "CREATE TABLE notes (x)"),
        ("conflict", "CREATE TABLE players (x)"),
    ):
        c = sqlite3.connect(d / f"{name}.db")
        c.execute(sql)
        c.commit()
        c.close()
    with Store(d / "league.db") as s:  # a finished tournament between the CLI's defaults
        s.add_player("random", algorithm="random")
        s.add_player("still", algorithm="still")
        s.record_match(red_id=1, blue_id=2, result="red")
    env = swordfight_v0.parallel_env()
    still = agents.make("still", env.observation_space("red"), env.action_space("red"))
    save(still, d / "still.pt")
    _variant(d / "still.pt", d / "broken.pt", lambda p: p["state_dict"].update(actor={}))
    torch.save({"format": "arena-checkpoint", "x": _Evil()}, d / "evil.pt")
    (d / "run").mkdir()
    (d / "run" / "config.toml").write_text("")
    return {p.name.split(".")[0]: str(p) for p in d.iterdir()} | {"dir": str(d)}


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo never",))


#: (id, command line with {file} placeholders, what the one line must say)
BAD_INPUTS = [
    ("leaderboard-random-bytes", "leaderboard --db {junk}", "not a usable arena database"),
    ("leaderboard-foreign", "leaderboard --db {foreign}", "not an arena store"),
    ("leaderboard-conflict", "leaderboard --db {conflict}", "not an arena store"),
    ("leaderboard-directory", "leaderboard --db {folder}", "is a directory"),
    ("leaderboard-empty", "leaderboard --db {empty}", "is empty"),
    (
        "leaderboard-plot-unwritable",
        "leaderboard --db {league} --plot {blocker}/x.png",
        "cannot write",
    ),
    (
        "tournament-swiss-0-rounds",
        "tournament -f swiss --rounds 0 --db {dir}/t.db",
        "rounds must be >= 1",
    ),
    ("tournament-0-workers", "tournament --workers 0 --db {dir}/t.db", "workers must be >= 1"),
    (
        "tournament-negative-workers",
        "tournament --workers -3 --db {dir}/t.db",
        "workers must be >= 1",
    ),
    ("tournament-foreign-db", "tournament --db {foreign} --max-steps 5", "not an arena store"),
    (
        "tournament-broken-checkpoint",
        "tournament -e random -e {broken} --db {dir}/t.db",
        "does not load",
    ),
    ("train-steps-abc", "train ppo --set steps=abc --out {dir}/r", "steps: expected int"),
    ("train-steps-table", "train ppo --set steps.x=3 --out {dir}/r", "steps: expected int"),
    ("train-config-steps-many", "train --config {many} --out {dir}/r", "steps: expected int"),
    ("train-0-envs", "train ppo --num-envs 0 --out {dir}/r", "num_envs must be >= 1"),
    ("train-no-such-gym-env", "train ppo --env gym:NoSuchEnv-v0 --out {dir}/r", "NoSuchEnv"),
    ("train-device-tpu", "train ppo --device tpu --out {dir}/r", "device: expected auto"),
    ("train-dt-missing-dataset", "train dt --dataset /missing --out {dir}/r", "/missing"),
    ("train-lr-fast", "train ppo --set agent.lr=fast --out {dir}/r", "agent.lr: expected float"),
    ("train-pool-3", "train ppo --set pool=3 --out {dir}/r", "pool: expected a table"),
    ("train-no-such-opponent", "train ppo --opponent nosuchagent --out {dir}/r", "nosuchagent"),
    ("train-unreadable-opponent", "train ppo --opponent {junk} --out {dir}/r", "junk.db"),
    ("train-negative-steps", "train ppo --steps -5 --out {dir}/r", "steps must be >= 0"),
    ("train-resume-empty-config", "train --resume {run}", "is empty"),
    ("eval-0-max-steps", "eval {still} --max-steps 0", "max_steps must be >= 1"),
    ("eval-broken-opponent", "eval {still} --opponent {broken}", "do not fit a 'still' agent"),
    ("eval-no-such-gym-env", "eval {still} --env gym:NoSuchEnv-v0", "NoSuchEnv"),
    ("eval-broken-checkpoint", "eval {broken}", "do not fit a 'still' agent"),
    ("eval-malicious-pickle", "eval {evil}", "unsupported GLOBAL posix.system"),
    ("replay-not-a-recording", "replay {notes}", "is not a Rerun recording"),
    ("replay-foreign-db", "replay 1 --db {foreign}", "not an arena store"),
]


@pytest.mark.parametrize("args, says", [b[1:] for b in BAD_INPUTS], ids=[b[0] for b in BAD_INPUTS])
def test_a_bad_input_is_one_line_and_a_non_zero_exit(bad_inputs, args, says):
    from typer.testing import CliRunner

    from arena.cli import app

    result = CliRunner().invoke(app, [a.format(**bad_inputs) for a in args.split()])
    out = result.output
    lines = [line for line in out.splitlines() if line.strip()]
    assert result.exit_code != 0 and isinstance(result.exception, SystemExit), out
    assert "Traceback" not in out, out
    if lines and lines[0].startswith("cannot start the tournament"):
        lines = lines[1:]  # a tournament lists its problems, one line each
    assert len(lines) == 1 and says in lines[0], out


def test_resume_without_a_name_after_the_last_tournament_finished_is_refused(tmp_path):
    cfg = TournamentConfig(entrants=("random", "still"), env=TOY, db=str(tmp_path / "l.db"))
    run_tournament(cfg)
    with pytest.raises(TournamentError, match="nothing to resume") as info:
        run_tournament(cfg, resume=True)
    assert "finished" in str(info.value)
    from leaderboard.store import Store

    with Store(cfg.db, readonly=True) as store:
        assert len(store.tournaments()) == 1 and len(store.matches()) == 2  # nothing counted twice


def test_workers_are_capped_at_the_cores(tmp_path, caplog, monkeypatch):
    import matches.tournament as tournament

    made, real = [], tournament.MatchRunner

    def runner(workers):  # the pool size asked for; games played in this process all the same
        made.append(workers)
        return real(1)

    monkeypatch.setattr(tournament, "MatchRunner", runner)
    cfg = TournamentConfig(entrants=("random", "still"), env=TOY, db=str(tmp_path / "l.db"))
    run_tournament(dataclasses.replace(cfg, workers=1000))
    assert made == [os.cpu_count()] and "1000 workers asked for" in caplog.text


# -- 8. env faces name the bad step -------------------------------------------------------------
def test_pettingzoo_step_refuses_an_extra_agent_and_complex_actions():
    import numpy as np

    from arena.env import swordfight_v0

    env = swordfight_v0.parallel_env()
    env.reset(seed=0)
    zero = np.zeros(env.action_space("red").shape)
    with pytest.raises(ValueError, match="unknown agent.*green"):
        env.step({"red": zero, "blue": zero, "green": zero})
    with pytest.raises(ValueError, match="fighter 'blue' must be real"):
        env.step({"red": zero, "blue": zero + 1j})
    with pytest.raises(ValueError, match="fighter 'red' is not numbers"):
        env.step({"red": ["x"] * len(zero), "blue": zero})
    env.step({"red": zero, "blue": zero})  # the refusals left the game as it was


def test_torchrl_step_names_the_fighter_whose_action_is_missing():
    from arena.env.torchrl_env import SwordfightTorchEnv

    env = SwordfightTorchEnv(2)
    td = env.reset()
    td["red", "action"] = torch.zeros(2, 21)
    with pytest.raises(ValueError, match=r"no action for fighter\(s\) \['blue'\]"):
        env.step(td)
