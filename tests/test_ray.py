"""`--ray`: tournaments as Ray tasks, a worker killed mid-tournament, self-play on remote
collectors, tuning trials as tasks.

One local Ray (127.0.0.1, 2 CPUs, its session files in a temp folder of its own) is started for
the whole module and stopped by its own handle (`ray.shutdown`, never `ray stop`, which would
stop every Ray on the machine): starting one costs about 10 s.
"""

from __future__ import annotations

import os
import shutil
import signal
import tempfile
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from leaderboard.store import Store
from matches.match import EnvSpec
from matches.tournament import MatchRunner, TournamentConfig, run_tournament

pytest.importorskip("ray", reason="the ray extra is not installed: pip install -e '.[ray]'")

TESTS = Path(__file__).parent
TOY = EnvSpec("toy_tag", {"max_steps": 30})
pytestmark = pytest.mark.timeout(180)


@pytest.fixture(scope="module")
def ray_local():
    """A local Ray with 2 CPUs for the module. Its workers find the tests' modules (`toy_tag`)
    through PYTHONPATH, which they inherit from this process as Ray starts."""
    from matches.distributed import ray_session

    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(TESTS), old) if p)
    # A short folder: Ray's socket paths inside it must stay under the 107-character limit.
    temp_dir = tempfile.mkdtemp(prefix="arena-ray-")
    try:
        with ray_session("local", num_cpus=2, temp_dir=temp_dir) as ray:
            yield ray
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old
        shutil.rmtree(temp_dir, ignore_errors=True)


def _rows(db: str, name: str = "t") -> list[tuple]:
    """A tournament's stored games, everything but the ids, times and recording paths."""
    with Store(db) as store:
        names = {p.id: p.name for p in store.players()}
        return [
            (
                m.schedule_index,
                names[m.red_id],
                names[m.blue_id],
                m.result,
                m.seed,
                m.score_red,
                m.score_blue,
                m.steps,
                m.end_reason,
            )
            for m in store.matches(store.get_tournament(name).id)
        ]


def _standings(db: str, name: str = "t") -> list[tuple]:
    with Store(db) as store:
        rows = store.standings(store.get_tournament(name).id)
    return [(r.name, r.elo, r.wins, r.losses, r.draws) for r in rows]


def _ray_runner(workers: int = 2) -> MatchRunner:
    from matches.distributed import RayExecutor

    return MatchRunner(workers, executor=RayExecutor(), ship_recordings=True)


def _config(tmp_path: Path, tag: str, **kw) -> TournamentConfig:
    base = dict(
        entrants=("random", "still", "random2=random"),
        env=TOY,
        games=2,
        seed=7,
        db=str(tmp_path / f"{tag}.db"),
        name="t",
        record_dir=str(tmp_path / f"rec_{tag}"),
    )
    return TournamentConfig(**{**base, **kw})


def test_cli_tournament_on_ray_matches_the_process_pool_bit_for_bit(ray_local, tmp_path):
    from arena.cli import app

    cli = CliRunner()
    common = ["-e", "random", "-e", "still", "--games", "2", "--max-steps", "40", "--seed", "3"]
    pool_db, ray_db = str(tmp_path / "pool.db"), str(tmp_path / "ray.db")
    res = cli.invoke(app, ["tournament", *common, "--workers", "2", "--db", pool_db, "--name", "t"])
    assert res.exit_code == 0, res.output
    res = cli.invoke(
        app,
        ["tournament", *common, "--ray", "local", "--db", ray_db, "--name", "t"]
        + ["--record", "all", "--record-dir", str(tmp_path / "rec")],
    )
    assert res.exit_code == 0, res.output
    assert _rows(ray_db) == _rows(pool_db) and len(_rows(ray_db)) == 2
    assert _standings(ray_db) == _standings(pool_db)  # the same floats, not approximately
    # The workers' recordings came back as bytes, were written here and named by match id.
    with Store(ray_db) as store:
        paths = [store.recording_file(m) for m in store.matches()]
    assert len(paths) == 2
    assert all(p.name.startswith("match-") and p.stat().st_size > 0 for p in paths)


def test_library_tournament_on_ray_records_archives_and_matches_the_pool(ray_local, tmp_path):
    pool = _config(tmp_path, "pool", workers=2, archive=str(tmp_path / "pool_archive"))
    cfg = _config(tmp_path, "ray", record="all", archive=str(tmp_path / "ray_archive"))
    run_tournament(pool)
    with _ray_runner() as runner:
        summary = run_tournament(cfg, runner=runner)
    assert summary.played == 6 and _rows(cfg.db) == _rows(pool.db)
    assert _standings(cfg.db) == _standings(pool.db)
    assert len(list(Path(cfg.record_dir).rglob("match-*.rrd"))) == 6
    from agents.datasets import TrajectoryDataset

    ours, theirs = TrajectoryDataset(cfg.archive), TrajectoryDataset(pool.archive)
    assert ours.num_episodes == theirs.num_episodes == 12  # both fighters of every game
    metas = [ours.episode_info(i)["meta"] for i in range(12)]
    assert metas == [theirs.episode_info(i)["meta"] for i in range(12)]
    assert [m["match"] for m in metas] == [i // 2 for i in range(12)]  # in schedule order


def _our_task_processes(title: str = "ray::_call") -> list[int]:
    """Pids of the Ray worker processes of this test's Ray (children of its raylet, itself a
    child of this process) that are running a task now (Ray titles them ``ray::<function>``)."""
    procs = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        procs[int(d.name)] = (ppid, cmd)
    raylets = {p for p, (pp, cmd) in procs.items() if pp == os.getpid() and "raylet" in cmd}
    return [p for p, (pp, cmd) in procs.items() if pp in raylets and cmd.startswith(title)]


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds Ray's workers through /proc")
def test_a_worker_killed_mid_tournament_is_retried_and_every_game_recorded_once(
    ray_local, tmp_path
):
    env = EnvSpec("toy_tag", {"max_steps": 200})
    cfg = _config(tmp_path, "kill", env=env, games=4)
    reference = _config(tmp_path, "reference", env=env, games=4, workers=1)
    killed: list[int] = []

    def progress(done, total, result) -> None:
        if result is None or killed:
            return
        deadline = time.monotonic() + 10
        while not killed and time.monotonic() < deadline:  # a worker between two games: wait
            busy = _our_task_processes()
            if busy:
                os.kill(busy[0], signal.SIGKILL)
                killed.append(busy[0])
            else:
                time.sleep(0.005)

    with _ray_runner() as runner:
        summary = run_tournament(cfg, runner=runner, progress=progress)
    assert killed, "no worker was running a game to kill"
    rows = _rows(cfg.db)
    assert [r[0] for r in rows] == list(range(12)) and summary.played == 12  # each index once
    run_tournament(reference)
    assert rows == _rows(reference.db)  # the retried game's result is the one it always gives


def test_cli_train_on_ray_collects_with_two_remote_collectors_and_resumes(
    ray_local, tmp_path, monkeypatch
):
    import json

    import agents.training
    from agents.checkpoint import load
    from arena.cli import app

    made = []  # the remote collectors of each run: torchrl's RayCollector, two actors
    real = agents.training._ray_collector

    def spy(*args, **kwargs):
        collector = real(*args, **kwargs)
        made.append((type(collector).__name__, len(collector.remote_collectors)))
        return collector

    monkeypatch.setattr(agents.training, "_ray_collector", spy)

    out = tmp_path / "run"
    tiny = ["--num-envs", "2", "--out", str(out), "--ray", "local", "--workers", "2"]
    for key in ("frames_per_batch=64", "env.max_steps=40", "eval.every=64", "eval.max_steps=30"):
        tiny += ["--set", key]
    tiny += ["--set", "eval.games=1", "--set", "pool.snapshot_every=64", "--set", "agent.epochs=1"]
    cli = CliRunner()
    res = cli.invoke(app, ["train", "ppo", "--steps", "128", *tiny])
    assert res.exit_code == 0, res.output
    assert load(out / "checkpoints" / "latest.pt").steps == 128
    assert load(out / "pool" / "latest.pt").steps == 128  # what the collectors followed
    assert list((out / "pool").glob("snap_*.pt"))
    games = json.loads((out / "elo.json").read_text())["games"]
    assert games and {g["step"] for g in games} == {64, 128}  # evaluated on Ray tasks
    assert list((out / "recordings").glob("eval_*.rrd"))  # shipped back from a worker
    res = cli.invoke(
        app, ["train", "--resume", str(out), "--steps", "256", "--ray", "local", "--workers", "2"]
    )
    assert res.exit_code == 0, res.output
    assert made == [("RayCollector", 2)] * 2
    assert load(out / "checkpoints" / "latest.pt").steps == 256
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["steps"] for r in rows if "time/fps" in r] == [64, 128, 192, 256]
    assert all(r["selfplay/episodes"] >= 0 for r in rows if "time/fps" in r)
    assert len(json.loads((out / "elo.json").read_text())["games"]) > len(games)


def test_cli_tune_on_ray_runs_the_trials_as_tasks_sharing_the_study(ray_local, tmp_path):
    import optuna
    from optuna.trial import TrialState

    from arena.cli import app

    out = tmp_path / "tune"
    space = tmp_path / "space.toml"
    space.write_text("inherit = false\n[agent.lr]\nlow = 1e-4\nhigh = 3e-2\nlog = true\n")
    args = ["tune", "ppo", "--env", "gym:toy_gym:Match-v0", "--trials", "2", "--study", "s"]
    args += ["--space", str(space), "--out", str(out), "--pruner", "none", "--steps", "200"]
    for key in ("num_envs=4", "frames_per_batch=200", "agent.minibatch_size=100"):
        args += ["--set", key]
    res = CliRunner().invoke(
        app, [*args, "--eval-episodes", "2", "--workers", "2", "--ray", "local"]
    )
    assert res.exit_code == 0, res.output
    trials = optuna.load_study(study_name="s", storage=f"sqlite:///{out / 'tune.db'}").trials
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 2
    assert len({t.params["agent.lr"] for t in trials}) == 2  # two draws, not one trial twice
    assert (out / "best.toml").exists()
