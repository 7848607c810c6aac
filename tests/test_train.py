"""Self-play training: `arena train` end to end per algorithm, resume, pool, curriculum, faults."""

from __future__ import annotations

import errno
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from typer.testing import CliRunner

import agents
from agents.checkpoint import load, read
from agents.codec import parse_overrides
from agents.datasets import TrajectoryDataset, TrajectoryWriter
from agents.errors import ConfigError
from agents.policy import policy_teacher
from agents.toy import ReachEnv
from arena import zoo
from arena.cli import app
from arena.env.core import SwordfightConfig, proprio_names
from arena.env.rewards import RewardConfig
from arena.env.swordfight_v0 import observation_space
from arena.training.config import TrainConfig, load_config, resume_config
from arena.training.evaluation import evaluate_checkpoint
from arena.training.rundir import TrainError
from arena.training.selfplay import (
    LATEST,
    CheckpointFollower,
    CurriculumConfig,
    OpponentPool,
    PoolConfig,
    SelfPlayEnv,
    batch_stats,
)
from arena.training.trainer import Trainer, blade_within

runner = CliRunner()

TINY = [
    "--num-envs",
    "2",
    "--set",
    "frames_per_batch=64",
    "--set",
    "env.max_steps=40",
    "--set",
    "eval.every=64",
    "--set",
    "eval.max_steps=30",
    "--set",
    "eval.games=1",
    "--set",
    "pool.snapshot_every=64",
    "--set",
    "checkpoint_every=64",
]


def _sets(*pairs: str) -> list[str]:
    return [arg for pair in pairs for arg in ("--set", pair)]


_OFF_POLICY_TINY = _sets(
    "agent.warmup_steps=32",
    "agent.batch_size=16",
    "agent.buffer_size=512",
    "agent.hidden=[32]",
    "agent.encoder_dim=32",
)
AGENT_TINY = {
    "ppo": _sets("agent.epochs=1", "agent.minibatch_size=32"),
    "sac": _OFF_POLICY_TINY,
    "ddpg": _OFF_POLICY_TINY,
}


def _text(result) -> str:
    """CLI output with rich's line wrapping undone."""
    return " ".join(result.output.split())


def _train(algo: str, out: Path, steps: int = 128, extra: list[str] | None = None):
    args = [
        "train",
        algo,
        "--steps",
        str(steps),
        "--out",
        str(out),
        *TINY,
        *AGENT_TINY.get(algo, []),
    ]
    return runner.invoke(app, args + (extra or []))


@pytest.mark.parametrize("algo", ["ppo", "sac", "ddpg"])
def test_train_end_to_end_writes_a_checkpoint_tournaments_accept(algo, tmp_path):
    out = tmp_path / algo
    result = _train(algo, out)
    assert result.exit_code == 0, result.output
    ckpt = out / "checkpoints" / "latest.pt"
    agent = load(ckpt)
    assert agent.name == algo and agent.steps == 128
    assert len(list((out / "pool").glob("snap_*.pt"))) >= 1
    metrics = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert metrics[-1]["steps"] == 128 and "selfplay/standing" in metrics[-1]
    elo = json.loads((out / "elo.json").read_text())
    assert elo["games"], "evaluation games were played and rated"
    # eval.every=64: evaluated at 64 and 128, not once more at the end (1 game x 4 opponents)
    assert [g["step"] for g in elo["games"]].count(128) <= 4
    assert list((out / "recordings").glob("*.rrd"))
    t = runner.invoke(
        app,
        [
            "tournament",
            "--entrant",
            str(ckpt),
            "--entrant",
            "random",
            "--games",
            "1",
            "--max-steps",
            "20",
            "--workers",
            "1",
            "--db",
            str(tmp_path / "t.db"),
        ],
    )
    assert t.exit_code == 0, t.output


def test_resume_continues_counters_pool_and_elo(tmp_path):
    out = tmp_path / "run"
    assert _train("ppo", out, steps=128).exit_code == 0
    first = load(out / "checkpoints" / "latest.pt")
    games_before = len(json.loads((out / "elo.json").read_text())["games"])
    result = runner.invoke(
        app, ["train", "--resume", str(out), "--steps", "256", "--set", "eval.keep_recordings=1"]
    )
    assert result.exit_code == 0, result.output
    assert len(list((out / "recordings").glob("eval_*.rrd"))) == 1  # old recordings pruned
    second = load(out / "checkpoints" / "latest.pt")
    assert first.steps == 128 and second.steps == 256
    assert len(json.loads((out / "elo.json").read_text())["games"]) > games_before
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["steps"] for x in lines][-1] == 256
    elapsed = [json.loads(x)["time/elapsed"] for x in lines]  # the run's clock goes on
    assert elapsed == sorted(elapsed) and elapsed[0] > 0
    # starting over an existing run without --resume is refused
    again = _train("ppo", out)
    assert again.exit_code != 0 and "--resume" in _text(again)


def test_a_resume_trains_with_the_agent_options_its_overrides_change(tmp_path):
    out = tmp_path / "run"
    assert _train("ppo", out, steps=128).exit_code == 0
    sets = _sets("agent.lr=1e-3", "agent.teacher_coef=3", "agent.epochs=2")
    result = runner.invoke(app, ["train", "--resume", str(out), "--steps", "192", *sets])
    assert result.exit_code == 0, result.output
    agent, saved = load(out / "checkpoints" / "latest.pt"), read(out / "checkpoints" / "latest.pt")
    assert agent.steps == 192 and (agent.config.teacher_coef, agent.config.epochs) == (3.0, 2)
    # the learning rate too, which the saved optimiser state would have put back
    assert [g["lr"] for g in saved["state_dict"]["optimizer"]["param_groups"]] == [1e-3]
    # an option that changes the network cannot take the saved weights: one line saying why
    bad = runner.invoke(
        app, ["train", "--resume", str(out), "--steps", "256"] + _sets("agent.hidden=[16]")
    )
    assert bad.exit_code != 0 and "Traceback" not in bad.output
    assert "cannot resume" in _text(bad) and "latest.pt" in _text(bad)


def test_a_short_run_ends_with_one_evaluation_and_a_recording(tmp_path):
    out = tmp_path / "run"
    result = _train("ppo", out, steps=128, extra=["--set", "eval.every=1000000"])
    assert result.exit_code == 0, result.output
    # the last plain progress line, with the final evaluation's Elo
    assert any(x.startswith("train ppo 128/128 steps elo") for x in result.output.splitlines())
    games = json.loads((out / "elo.json").read_text())["games"]
    assert games and {g["step"] for g in games} == {128}
    assert [p.name for p in (out / "recordings").glob("eval_*.rrd")] == ["eval_0000000128.rrd"]
    last = json.loads((out / "metrics.jsonl").read_text().splitlines()[-1])
    assert last["steps"] == 128 and "eval/score_vs_random" in last
    baselines = [last[f"eval/score_vs_{b}"] for b in ("random", "still")]
    assert last["eval/score_vs_baselines"] == pytest.approx(sum(baselines) / 2)
    # Resuming a run that is complete plays no more games.
    again = runner.invoke(app, ["train", "--resume", str(out)])
    assert again.exit_code == 0, again.output
    assert json.loads((out / "elo.json").read_text())["games"] == games


def test_ctrl_c_leaves_a_loadable_checkpoint(tmp_path):
    cfg = load_config(
        "ppo",
        None,
        ["frames_per_batch=64", "env.max_steps=40", "eval.every=1000000", "agent.epochs=1"],
        steps=10_000,
        num_envs=2,
    )
    trainer = Trainer(cfg, tmp_path / "run")
    calls = []

    def progress(m):
        calls.append(m)
        if len(calls) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        trainer.fit(progress)
    agent = load(tmp_path / "run" / "checkpoints" / "latest.pt")
    assert agent.steps == 128

    def cleanup_fails(m):  # Ctrl-C inside a context manager whose exit then raises
        try:
            raise KeyboardInterrupt
        finally:
            raise RuntimeError("Converting a tensordict to boolean value is not permitted")

    resumed = Trainer(replace(cfg, steps=10_000), tmp_path / "run", resume=True)
    with pytest.raises(KeyboardInterrupt):
        resumed.fit(cleanup_fails)
    assert load(tmp_path / "run" / "checkpoints" / "latest.pt").steps == 192
    # short of its target: no final evaluation
    assert json.loads((tmp_path / "run" / "elo.json").read_text())["games"] == []


def test_sigterm_stops_arena_train_with_a_checkpoint(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    args = [*("train", "ppo", "--steps", "1000000", "--num-envs", "2", "--workers", "0")]
    args += ["--out", str(out), "--set", "frames_per_batch=64", "--set", "eval.every=0"]
    args += ["--set", "checkpoint_every=64", "--set", "env.max_steps=40"]
    code = "from arena.cli import app; app()"
    proc = subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE, text=True)
    latest = out / "checkpoints" / "latest.pt"
    deadline = time.monotonic() + 120
    while not latest.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert latest.exists(), "no checkpoint appeared"
    proc.send_signal(signal.SIGTERM)
    stdout, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "checkpoint saved" in stdout, stdout
    assert load(latest).steps >= 64


def test_full_disk_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    cfg = load_config(
        "ppo",
        None,
        [
            "frames_per_batch=64",
            "env.max_steps=40",
            "eval.every=0",
            "agent.epochs=1",
            "checkpoint_every=1000000",
        ],
        steps=64,
        num_envs=2,
    )
    trainer = Trainer(cfg, tmp_path / "run")
    trainer.fit()
    before = (tmp_path / "run" / "checkpoints" / "latest.pt").read_bytes()

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("arena.training.trainer.save", full)
    with pytest.raises(TrainError, match="previous checkpoint is intact"):
        trainer.save_checkpoint()
    assert (tmp_path / "run" / "checkpoints" / "latest.pt").read_bytes() == before


def test_unwritable_run_dir_and_bad_config_are_clear_errors(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    result = _train("ppo", blocker / "run")
    assert result.exit_code != 0 and "not writable" in _text(result)
    result = runner.invoke(
        app, ["train", "ppo", "--out", str(tmp_path / "r"), "--set", "agent.lrr=1"]
    )
    assert result.exit_code != 0 and "lrr" in _text(result)
    result = runner.invoke(app, ["train", "nosuchagent", "--out", str(tmp_path / "r2")])
    assert result.exit_code != 0 and "nosuchagent" in _text(result)
    result = runner.invoke(app, ["train", "--resume", str(tmp_path / "nothing")])
    assert result.exit_code != 0 and "nothing to resume" in _text(result)


def test_train_on_a_gym_task(tmp_path):
    result = runner.invoke(
        app,
        [
            "train",
            "ppo",
            "--env",
            "gym:Pendulum-v1",
            "--steps",
            "400",
            "--num-envs",
            "2",
            "--out",
            str(tmp_path / "g"),
            "--set",
            "frames_per_batch=200",
            "--set",
            "agent.epochs=1",
        ],
    )
    assert result.exit_code == 0, result.output
    last = json.loads((tmp_path / "g" / "metrics.jsonl").read_text().splitlines()[-1])
    assert last["steps"] == 400 and last["eval/return"] < 0  # the final evaluation
    ev = runner.invoke(
        app,
        [
            "eval",
            str(tmp_path / "g" / "checkpoints" / "latest.pt"),
            "--env",
            "gym:Pendulum-v1",
            "--episodes",
            "1",
            "--json",
        ],
    )
    assert ev.exit_code == 0, ev.output
    assert json.loads(ev.output.strip().splitlines()[-1])["mean_return"] < 0


def test_eval_against_an_opponent(tmp_path):
    out = tmp_path / "run"
    assert _train("ppo", out, steps=64).exit_code == 0
    ev = runner.invoke(
        app,
        [
            "eval",
            str(out / "checkpoints" / "latest.pt"),
            "--opponent",
            "still",
            "--episodes",
            "2",
            "--max-steps",
            "20",
            "--json",
        ],
    )
    assert ev.exit_code == 0, ev.output
    report = json.loads(ev.output.strip().splitlines()[-1])
    assert report["games"] == 2 and report["wins"] + report["draws"] + report["losses"] == 2
    assert report["steps_per_game"] == 20 and report["end_reasons"] == {"time_limit": 2}
    # Sampled actions (--explore) differ from the greedy ones: the returns differ.
    ckpt = str(out / "checkpoints" / "latest.pt")
    greedy = evaluate_checkpoint(ckpt, opponent="still", episodes=1, max_steps=20)
    sampled = evaluate_checkpoint(ckpt, opponent="still", episodes=1, max_steps=20, explore=True)
    assert sampled["mean_return"] != greedy["mean_return"]
    # Games in the env a run trained in: its options reach the game (here a farther start).
    far = evaluate_checkpoint(
        ckpt, opponent="still", episodes=1, max_steps=20, env_config={"start_distance": 4.0}
    )
    assert far["mean_return"] != greedy["mean_return"]


def test_off_policy_runs_replay_a_tournament_archive_as_demonstrations(tmp_path):
    archive = tmp_path / "archive"
    args = ["tournament", "-e", "random", "-e", "still", "--games", "2", "--max-steps", "30"]
    args += ["--workers", "1", "--db", str(tmp_path / "t.db"), "--archive", str(archive)]
    t = runner.invoke(app, args)
    assert t.exit_code == 0, t.output
    env = ReachEnv(num_envs=1)  # a dataset of another env's spaces
    writer = TrajectoryWriter(tmp_path / "reach", env.observation_space, env.action_space)
    writer.add_episode(
        np.zeros((2, 4)), np.zeros((2, 2)), np.zeros(2), terminated=True, truncated=False
    )
    writer.close()
    demos = ["--set", f"demos={archive}"]
    result = _train("sac", tmp_path / "sac", extra=demos)
    assert result.exit_code == 0, result.output
    assert f'demos = "{archive}"' in (tmp_path / "sac" / "config.toml").read_text()
    resumed = runner.invoke(app, ["train", "--resume", str(tmp_path / "sac"), "--steps", "192"])
    assert resumed.exit_code == 0, resumed.output  # the demonstrations are added again
    assert load(tmp_path / "sac" / "checkpoints" / "latest.pt").steps == 192
    for algo, bad, message in [
        ("ppo", str(archive), "only off-policy agents"),
        ("sac", str(tmp_path / "nowhere"), "no trajectory dataset"),
        ("sac", str(tmp_path / "reach"), "recorded in another env"),
    ]:
        result = _train(algo, tmp_path / f"bad-{algo}", extra=["--set", f"demos={bad}"])
        assert result.exit_code == 2 and message in _text(result), result.output


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_a_champion_teaches_a_learner_through_a_resume(algo, tmp_path, monkeypatch):
    monkeypatch.setenv(zoo.ZOO_DIR_ENV, str(Path(zoo.__file__).parent))  # the shipped zoo:ppo
    out = tmp_path / algo
    own = ["agent.action_l2=1"] if algo == "sac" else ["teacher_hold={20 = -0.2}"]
    result = _train(algo, out, extra=_sets("teacher=zoo:ppo", *own))
    assert result.exit_code == 0, result.output
    assert 'teacher = "zoo:ppo"' in (out / "config.toml").read_text()
    assert resume_config(out, []).teacher_hold == ({} if algo == "sac" else {"20": -0.2})
    resumed = runner.invoke(app, ["train", "--resume", str(out), "--steps", "192"])
    assert resumed.exit_code == 0, resumed.output  # the teacher is built again
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    if algo == "ppo":  # its own term; SAC's is inside loss/actor
        assert rows[-1]["steps"] == 192 and rows[-1]["loss/teacher"] > 0


def test_a_teacher_that_cannot_teach_is_a_clear_error(tmp_path):
    for algo, teacher, extra, message in [
        ("ppo", "nobody", [], "teacher 'nobody' is neither a registered agent"),
        ("ppo", "latest", [], "'latest' is the learner itself"),
        ("ppo", "dt", [], "teacher 'dt': no target return"),  # untrained: it cannot act
        ("ppo", "random", ["agent.teacher_coef=0"], "teacher_coef must be > 0"),
        ("sac", "random", [], "set action_l2 > 0"),
        ("ppo", "random", ["teacher_hold={21 = 0.5}"], "action index 21 is out of range"),
        ("ppo", "random", ["teacher_hold={18 = 2.0}"], "teacher_hold maps action indices"),
        ("ppo", "random", ['teacher_hold={18 = "up"}'], "teacher_hold maps action indices"),
        ("ppo", "", ["teacher_hold={18 = 0.5}"], "teacher_hold needs a teacher"),
        ("ppo", "random", ["teacher_hold_within=0.5"], "teacher_hold_within needs a teacher_hold"),
        ("ppo", "random", ["teacher_hold={18 = 0.5}", "teacher_hold_within=0"], "must be > 0"),
        (
            "ppo",
            "random",
            ["teacher_hold={18 = 0.5}", "teacher_hold_within=0.5", "env.opponent_state=false"],
            "reads the opponent's sword tip",
        ),
    ]:
        out = tmp_path / f"{teacher}-{len(extra)}-{message[:8]}"
        result = _train(algo, out, extra=_sets(f"teacher={teacher}", *extra))
        assert result.exit_code == 2 and message in _text(result), (teacher, result.output)

    class Recurrent(agents.Policy):
        def initial_state(self, batch_size):
            return torch.zeros(batch_size)

        def act(self, obs, state=None, *, reward=None, explore=False):
            return np.zeros((len(obs), 21), np.float32), state

    with pytest.raises(ConfigError, match="keeps a state from step to step"):
        policy_teacher(Recurrent(), "recurrent")
    still = agents.make("still", observation_space(SwordfightConfig()), SelfPlayEnv.ACTION_SPACE)
    with pytest.raises(ConfigError, match="agent 'still' does not learn from a teacher"):
        still.set_teacher(policy_teacher(still.policy(), "still"))


def test_a_teacher_can_hold_action_dimensions_at_a_pose():
    space = observation_space(SwordfightConfig())
    still = agents.make("still", space, SelfPlayEnv.ACTION_SPACE)
    sample = {k: torch.as_tensor(np.stack([v.sample()] * 3)) for k, v in space.items()}
    obs = TensorDict(sample, batch_size=[3])
    plain = policy_teacher(still.policy(), "still")(obs)
    held = policy_teacher(still.policy(), "still", hold={18: 0.4, 19: -0.7})(obs)
    assert plain.shape == held.shape == (3, 21) and not plain.any()  # still: the zero action
    assert (held[:, 18] == 0.4).all() and (held[:, 19] == pytest.approx(-0.7))
    assert not held[:, :18].any() and not held[:, 20].any()
    near = np.array([True, False, True])
    guard = policy_teacher(still.policy(), "still", hold={18: 0.4}, where=lambda x: near)(obs)
    assert (guard[near, 18] == 0.4).all() and not guard[~near].any()  # held where it says only


def test_dt_trains_offline_from_a_tournament_archive(tmp_path):
    archive = tmp_path / "archive"
    t = runner.invoke(
        app,
        [
            "tournament",
            "--games",
            "1",
            "--max-steps",
            "30",
            "--workers",
            "1",
            "--db",
            str(tmp_path / "t.db"),
            "--archive",
            str(archive),
        ],
    )
    assert t.exit_code == 0, t.output
    result = runner.invoke(
        app,
        [
            "train",
            "dt",
            "--dataset",
            str(archive),
            "--steps",
            "20",
            "--out",
            str(tmp_path / "dt"),
            "--set",
            "batch_size=4",
            "--set",
            "slice_len=5",
            "--set",
            "agent.context_len=5",
            "--set",
            "num_envs=2",
            "--set",
            "env.max_steps=30",
            "--set",
            "eval.every=0",
        ],
    )
    assert result.exit_code == 0, result.output
    agent = load(tmp_path / "dt" / "checkpoints" / "latest.pt")
    assert agent.name == "dt" and agent.updates == 20
    result = runner.invoke(app, ["train", "dt", "--steps", "5", "--out", str(tmp_path / "dt2")])
    assert result.exit_code != 0 and "--dataset" in _text(result)

    # Online fine-tuning by self-play, then --resume with a larger budget continues it.
    run = tmp_path / "dt"
    evals = _sets("eval.every=1000000", "eval.max_steps=30", "eval.games=1")  # kept on resume
    for online_steps in (60, 120):
        args = ["train", "--resume", str(run), "--set", f"online_steps={online_steps}"]
        result = runner.invoke(app, args + (evals if online_steps == 60 else []))
        assert result.exit_code == 0, result.output
        trainer = read(run / "checkpoints" / "latest.pt")["extra"]["trainer"]
        assert online_steps <= trainer["online_steps"] < online_steps + 2 * 30
        online = TrajectoryDataset(run / "online")
        metas = [online.episode_info(i)["meta"] for i in range(online.num_episodes)]
        # The learner's side of every game, and both sides where it met itself ("latest").
        assert {m["entrant"] for m in metas} == {"learner", "latest"}
        learner_games = [m["seed"] for m in metas if m["entrant"] == "learner"]
        assert len(set(learner_games)) == len(learner_games) == trainer["online_games"]
        assert len(online) >= trainer["online_steps"]
    agent = load(run / "checkpoints" / "latest.pt")
    assert agent.updates > 20 + 0.25 * 60  # online_utd updates per env step played
    lines = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert any("online/episode_return" in m for m in lines)
    # Each fine-tuning that reached its online_steps ended with an evaluation: 2 baselines x 1.
    games = json.loads((run / "elo.json").read_text())["games"]
    assert len(games) == 4 and len({g["step"] for g in games}) == 2
    args = ["train", "ppo", "--steps", "5", "--out", str(tmp_path / "p"), "--set", "online_steps=9"]
    result = runner.invoke(app, args)
    assert result.exit_code != 0 and "online_steps" in _text(result)


# ---------------------------------------------------------------------- pool and curriculum


class _Steps:
    def __init__(self, steps):
        self.steps = steps


def test_pool_sampling_follows_its_probabilities(tmp_path):
    pool = OpponentPool(tmp_path, PoolConfig(window=4, latest_prob=0.3, recent_fraction=0.5))
    assert pool.sample(np.random.default_rng(0)) == LATEST  # empty pool: the latest learner
    for s in (10, 20, 30, 40, 50, 60):  # six snapshot files; the window keeps the last four
        (tmp_path / f"snap_{s:010d}.pt").write_bytes(b"")
    pool_files = pool.snapshots()[-4:]
    assert [Path(p).name for p in pool.candidates()] == [p.name for p in pool_files[2:]]
    rng = np.random.default_rng(123)
    draws = [pool.sample(rng) for _ in range(20_000)]
    latest = np.mean([d == LATEST for d in draws])
    assert abs(latest - 0.3) < 0.015  # 5 sigma is 0.016
    names = [Path(d).name for d in draws if d != LATEST]
    assert set(names) == {p.name for p in pool_files[2:]}
    share = np.mean([n == pool_files[2].name for n in names])
    assert abs(share - 0.5) < 0.02
    fixed = OpponentPool(tmp_path, fixed="random")
    assert {fixed.sample(rng) for _ in range(50)} == {"random"}


def test_pfsp_draws_the_league_members_the_learner_loses_to(tmp_path):
    cfg = PoolConfig(latest_prob=0.0, league=("still", "random"), pfsp=2.0, pfsp_games=20)
    pool = OpponentPool(tmp_path, cfg)
    assert pool.candidates() == ["still", "random"] and pool.score("still") == 0.5
    for _ in range(30):  # the window keeps the last 20 games with each
        pool.record("random", +1)
        pool.record("still", -1)
    pool.record(LATEST, -1)  # games against the latest learner are not kept
    assert set(pool.results) == {"random", "still"} and len(pool.results["still"]) == 20
    assert pool.score("random") == 21 / 22 and pool.score("still") == 1 / 22
    rng = np.random.default_rng(0)
    draws = [pool.sample(rng) for _ in range(4000)]
    # weights (1 - 21/22)^2 : (1 - 1/22)^2 = 1 : 441
    share = np.mean([d == "random" for d in draws])
    assert 0 < share < 0.006
    uniform = OpponentPool(tmp_path, replace(cfg, pfsp=0.0))
    for _ in range(30):
        uniform.record("random", +1)
    assert abs(np.mean([uniform.sample(rng) == "random" for _ in range(4000)]) - 0.5) < 0.04
    with pytest.raises(ValueError, match="league members"):
        PoolConfig(league=("latest",))
    with pytest.raises(ValueError, match="pfsp must be >= 0"):
        PoolConfig(pfsp=-1.0)


def test_selfplay_env_keeps_the_results_of_the_pools_draws(tmp_path):
    pool = OpponentPool(tmp_path, PoolConfig(latest_prob=0.0, league=("still",), pfsp=1.0))
    env = SelfPlayEnv(2, pool, latest=lambda: None, config=SwordfightConfig(max_steps=3))
    td = env.reset()
    for _ in range(3):  # zero actions against still: both games are drawn on the time limit
        td = env.step(td.set("action", torch.zeros(2, 21)))["next"]
    assert list(pool.results["still"]) == [0.5, 0.5]
    # a curriculum stage's own opponent is no draw of the pool's: its games are not kept
    staged = OpponentPool(tmp_path, PoolConfig(latest_prob=0.0, league=("still",)))
    env = SelfPlayEnv(
        2,
        staged,
        latest=lambda: None,
        config=SwordfightConfig(max_steps=3),
        curriculum=CurriculumConfig(stand_steps=10, stand_opponent="random"),
        learner_steps=lambda: 0,
    )
    td = env.reset()
    for _ in range(3):
        td = env.step(td.set("action", torch.zeros(2, 21)))["next"]
    assert env.opponents == ["random", "random"] and staged.results == {}


def test_pool_window_deletes_old_snapshots(tmp_path):
    from agents.baselines import RandomAgent

    pool = OpponentPool(tmp_path, PoolConfig(window=2))
    env = SelfPlayEnv(2, pool, latest=lambda: None, config=SwordfightConfig(max_steps=5))
    agent = agents.make("ppo", env.observation_space, env.action_space)
    for s in (1, 2, 3):
        agent.steps = s
        pool.add(agent)
    assert [p.name for p in pool.snapshots()] == ["snap_0000000002.pt", "snap_0000000003.pt"]
    assert isinstance(RandomAgent(env.observation_space, env.action_space).policy(), agents.Policy)


def test_curriculum_schedule_values():
    base = RewardConfig()
    cur = CurriculumConfig(stand_steps=100, shaping_start=1.0, shaping_end=0.2, anneal_steps=1000)
    assert cur.rewards(0, base).hit == 0.0 and cur.rewards(99, base).shaping == 1.0
    assert cur.rewards(100, base).hit == base.hit and cur.rewards(100, base).shaping == 1.0
    assert cur.rewards(600, base).shaping == pytest.approx(0.6)
    assert cur.rewards(1100, base).shaping == pytest.approx(0.2)
    assert cur.rewards(10**9, base).shaping == pytest.approx(0.2)


def test_learner_plays_both_colours_and_stats_come_from_the_batch():
    pool = OpponentPool("/nonexistent-pool", fixed="still")
    env = SelfPlayEnv(2, pool, latest=lambda: None, config=SwordfightConfig(max_steps=3))
    sides = []
    td = env.reset()
    steps = []
    for _ in range(12):  # four episodes per match
        sides.append(env.side.copy())
        td["action"] = env.action_spec.rand()
        td, nxt = env.step_and_maybe_reset(td)
        steps.append(td)
        td = nxt
    assert {int(s) for s in np.concatenate(sides)} == {0, 1}
    assert not all((a == sides[0]).all() for a in sides)
    batch = torch.stack(steps, dim=1)  # (N, T) like a collector's batch
    stats = batch_stats(batch)
    assert stats["selfplay/episodes"] == 8 and 0.0 <= stats["selfplay/standing"] <= 1.0
    assert 0.0 <= stats["selfplay/win_rate"] <= 1.0
    assert set(stats) >= {"reward/hit", "reward/upright", "reward/approach", "reward/control"}


def test_curriculum_reaches_the_env_through_the_learner_step_count():
    pool = OpponentPool("/nonexistent-pool", fixed="still")
    steps = {"n": 0}
    cur = CurriculumConfig(stand_steps=10, shaping_start=1.0, shaping_end=0.0, anneal_steps=10)
    env = SelfPlayEnv(
        1, pool, latest=lambda: None, curriculum=cur, learner_steps=lambda: steps["n"]
    )
    td = env.reset()
    td["action"] = env.action_spec.zero()
    env.step(td)
    w = env.core.reward_weights
    assert w[0] == 0.0 and w[1] == 3.0  # standing stage: hits do not count yet; falling does
    steps["n"] = 20
    env.step(td)
    w = env.core.reward_weights  # hit, knockdown, then the shaping terms, annealed to 0
    assert w[0] == 1.0 and w[1] == 3.0 and (w[2:] == 0).all()


def test_start_distance_curriculum_moves_the_start_out_to_the_env_default():
    cur = CurriculumConfig(stand_steps=10, start_distance_from=1.5, distance_steps=100)
    assert cur.start_distance(0, 2.5) == 1.5 and cur.start_distance(10, 2.5) == 1.5
    assert cur.start_distance(60, 2.5) == pytest.approx(2.0)
    assert cur.start_distance(10**6, 2.5) == 2.5
    assert CurriculumConfig().start_distance(0, 2.5) == 2.5  # off by default
    pool = OpponentPool("/nonexistent-pool", fixed="still")
    steps = {"n": 0}
    env = SelfPlayEnv(
        1, pool, latest=lambda: None, curriculum=cur, learner_steps=lambda: steps["n"]
    )

    def gap() -> float:
        torso = env.core.datas[0].xpos[env.core.layout.torso]
        return float(np.linalg.norm(torso[0, :2] - torso[1, :2]))

    env.reset()
    assert gap() == pytest.approx(1.5, abs=0.2)
    steps["n"] = 10**6
    env.reset()
    assert gap() == pytest.approx(2.5, abs=0.2)


@pytest.mark.parametrize(("promote_at", "moved"), [(0.0, 0.3), (1.01, 0.0)])
def test_wins_rule_moves_the_start_out_on_probes_only(tmp_path, promote_at, moved):
    overrides = [
        *("frames_per_batch=64", "env.max_steps=20", "eval.every=0", "agent.epochs=1"),
        *("curriculum.stand_steps=0", "curriculum.start_distance_from=1.5"),
        *("curriculum.distance_rule=wins", "curriculum.probe_every=64", "eval.max_steps=20"),
        f"curriculum.promote_at={promote_at}",
        "curriculum.probe_games=2",
    ]
    cfg = load_config("ppo", None, overrides, steps=192, num_envs=2, workers=0)
    trainer = Trainer(cfg, tmp_path / "run")
    seen = []
    trainer.fit(lambda m: seen.append(m))
    assert trainer.trainer_state["start_distance"] == pytest.approx(1.5 + moved)
    assert [m["curriculum/probe_score"] for m in seen if "curriculum/probe_score" in m]
    assert trainer.env.distance() == pytest.approx(1.5 + moved)  # the env follows the trainer
    # The distance is trainer state (kept through resumes); collector processes read latest.pt.
    trainer.save_latest()
    follower = CheckpointFollower(trainer.latest_path)
    assert follower.distance() == pytest.approx(1.5 + moved)


def test_standing_stage_plays_its_own_opponent_then_the_pool(tmp_path):
    pool = OpponentPool(tmp_path)  # empty: the pool's draw is the latest learner
    steps = {"n": 0}
    cur = CurriculumConfig(stand_steps=10)
    learner = agents.make("random", observation_space(SwordfightConfig()), SelfPlayEnv.ACTION_SPACE)
    learner = learner.policy()
    latest = lambda: learner  # noqa: E731
    env = SelfPlayEnv(4, pool, latest=latest, curriculum=cur, learner_steps=lambda: steps["n"])
    env.reset()
    assert env.opponents == ["still"] * 4
    steps["n"] = 10
    env.reset()
    assert env.opponents == [LATEST] * 4
    keep_pool = replace(cur, stand_opponent="")
    env = SelfPlayEnv(1, pool, latest=latest, curriculum=keep_pool, learner_steps=lambda: 0)
    env.reset()
    assert env.opponents == [LATEST]


def test_drill_opponent_while_the_start_is_closer_than_the_envs(tmp_path):
    cur = CurriculumConfig(stand_steps=10, drill_opponent="still")
    assert cur.opponent(0, 1.5, 2.5) == "still"  # the standing stage comes first
    assert cur.opponent(10, 1.5, 2.5) == "still" and cur.opponent(10, 2.5, 2.5) is None
    assert CurriculumConfig(stand_steps=0).opponent(10, 1.5, 2.5) is None  # off by default
    pool = OpponentPool(tmp_path)  # empty: the pool's draw is the latest learner
    learner = agents.make("random", observation_space(SwordfightConfig()), SelfPlayEnv.ACTION_SPACE)
    policy = learner.policy()
    where = {"d": 1.5}
    env = SelfPlayEnv(
        2,
        pool,
        latest=lambda: policy,
        curriculum=cur,
        learner_steps=lambda: 20,
        distance=lambda: where["d"],
    )
    env.reset()
    assert env.opponents == ["still"] * 2
    where["d"] = SwordfightConfig().start_distance  # the start has reached the env's own
    env.reset()
    assert env.opponents == [LATEST] * 2


def test_selfplay_presets_reach_the_config_and_yield_to_overrides():
    assert load_config("ppo", None, []).agent == {"init_log_std": -3.0}
    assert load_config("ppo", None, ["agent.init_log_std=-1"]).agent["init_log_std"] == -1
    assert load_config("ppo", None, [], gym_env="Pendulum-v1").agent == {}
    assert load_config("sac", None, []).agent == {}


def test_env_worker_processes_train_end_to_end(tmp_path):
    out = tmp_path / "w"
    result = _train("ppo", out, steps=128, extra=["--workers", "2"])
    assert result.exit_code == 0, result.output
    assert load(out / "checkpoints" / "latest.pt").steps == 128
    assert load(out / "pool" / "latest.pt").steps == 128  # what the workers followed
    last = json.loads((out / "metrics.jsonl").read_text().splitlines()[-1])
    assert last["selfplay/episodes"] > 0


def test_overrides_parse_as_toml():
    assert parse_overrides(["pool.window=5", "agent.lr=1e-4", "algo=sac", "opponent=random"]) == {
        "pool": {"window": 5},
        "agent": {"lr": 1e-4},
        "algo": "sac",
        "opponent": "random",
    }
    with pytest.raises(ConfigError, match="pool.windw"):
        TrainConfig.from_dict({"pool": {"windw": 3}})


def test_an_empty_override_clears_an_optional_key_on_resume(tmp_path):
    (tmp_path / "config.toml").write_text(
        load_config("ppo", None, ["opponent=still"], workers=0).to_toml()
    )
    assert resume_config(tmp_path, []).opponent == "still"
    assert resume_config(tmp_path, ["opponent="]).opponent is None  # back to the pool
    with pytest.raises(ConfigError, match="steps: expected int, got None"):
        resume_config(tmp_path, ["steps="])


def test_an_integer_written_for_a_float_agent_option_is_a_float(tmp_path):
    cfg = load_config("ppo", None, ["agent.init_log_std=-3", "agent.hidden=[32,32]"], workers=0)
    agent = Trainer(cfg, tmp_path / "r").agent
    assert agent.config.init_log_std == -3.0 and isinstance(agent.config.init_log_std, float)
    assert agent.config.hidden == (32, 32)
    sub = load_config("ppo", None, ['eval.baselines=["random"]', "pool.latest_prob=1"])
    assert sub.eval.baselines == ("random",) and isinstance(sub.pool.latest_prob, float)


def test_snapshot_deleted_mid_episode_or_missing_does_not_stop_training(tmp_path):
    pool = OpponentPool(tmp_path, PoolConfig(window=1, latest_prob=0.0))
    env = SelfPlayEnv(2, pool, latest=lambda: learner, config=SwordfightConfig(max_steps=5))
    agent = agents.make("ppo", env.observation_space, env.action_space)
    learner = agent.policy()
    agent.steps = 1
    pool.add(agent)
    td = env.reset()
    assert all(ref.endswith("snap_0000000001.pt") for ref in env.opponents)
    agent.steps = 2
    pool.add(agent)  # the window of 1 deletes the snapshot both matches are playing against
    for _ in range(8):
        td["action"] = env.action_spec.zero()
        td = env.step_and_maybe_reset(td)[1]
    (tmp_path / "snap_0000000002.pt").write_bytes(b"not a checkpoint")
    pool._cache.clear()
    env.reset()  # an unreadable snapshot: the episode is played against the latest learner
    assert env.opponents == [LATEST, LATEST]


def test_an_evaluation_cut_short_leaves_no_games_in_the_elo(tmp_path, monkeypatch):
    cfg = load_config("ppo", None, ["eval.every=64"], steps=64, num_envs=2, workers=0)
    trainer = Trainer(cfg, tmp_path / "run")

    def interrupted(learner, opponents, elo, **kwargs):
        elo.record("random", 1.0, 0)  # one game rated, then Ctrl-C
        raise KeyboardInterrupt

    monkeypatch.setattr("arena.training.trainer.evaluate_learner", interrupted)
    with pytest.raises(KeyboardInterrupt):
        trainer.evaluate()
    assert trainer.elo.games == [] and trainer.elo.rating == trainer.elo.table.initial


def test_the_guard_is_held_where_the_opponents_blade_is_near():
    names = proprio_names()
    proprio = np.zeros((3, len(names)), np.float32)
    tip = names.index("opp_sword_tip/x")
    proprio[:, tip : tip + 3] = [
        [0.3, 0.0, 0.0],
        [0.0, 0.4, 0.3],
        [1.0, 0.2, 0.1],
    ]  # 0.3, 0.5, 1.0 m
    proprio[:, names.index("opp_pos/x")] = 0.1  # the opponent's body does not count
    near = blade_within(SwordfightConfig(), 0.6)({"proprio": proprio})
    assert near.tolist() == [True, True, False]
    assert blade_within(SwordfightConfig(), 0.45)({"proprio": proprio}).tolist() == [
        True,
        False,
        False,
    ]
