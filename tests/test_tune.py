"""`arena tune` and `arena plot`: search spaces, a tiny study on a toy task with re-evaluation, a
killed study resumed, two workers on one SQLite study, curves and their smoothing."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import agents
from agents.errors import ConfigError
from agents.search import Choice, Float, Int, check_space
from arena.cli import app
from arena.training import curves
from arena.training.config import load_config
from arena.tuning.objective import TuneError, objective_metric, scored
from arena.tuning.reevaluation import Stats
from arena.tuning.space import SearchSpace
from arena.tuning.study import pruner, tally

runner = CliRunner()
TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
TOY = "gym:toy_gym:Match-v0"  # tests/toy_gym.py: learnt in ~800 steps with a sane lr

#: A study of PPO's learning rate alone, from a control whose lr (1e-6) learns nothing.
LR_ONLY = """
inherit = false
[agent.lr]
low = 1e-4
high = 3e-2
log = true
"""
TINY_PPO = [
    "--steps", "800",
    "--eval-episodes", "10",
    "--set", "agent.lr=1e-6",
    "--set", "num_envs=4",
    "--set", "frames_per_batch=200",
    "--set", "agent.minibatch_size=100",
    "--set", "agent.epochs=5",
    "--set", "checkpoint_every=100000",
]  # fmt: skip


def _space(tmp_path: Path) -> str:
    path = tmp_path / "space.toml"
    path.write_text(LR_ONLY)
    return str(path)


def _text(result) -> str:
    return " ".join(result.output.split())


def _study(out: Path, name: str):
    import optuna

    return optuna.load_study(study_name=name, storage=f"sqlite:///{out / 'tune.db'}")


# ------------------------------------------------------------------------------- spaces
def test_every_tunable_builtin_declares_ranges_over_its_config_fields():
    for name in ("ppo", "i2a-ppo", "sac", "ddpg"):
        cls = agents.registry.factory(name)
        assert cls.search_space, name
        check_space(cls.search_space, cls.config_class)  # raises on a bad field or type
    with pytest.raises(ConfigError, match="not a config field"):
        check_space({"nope": Float(0.1, 1.0)}, agents.registry.factory("ppo").config_class)
    with pytest.raises(ConfigError, match="Float range for a field of type"):
        check_space({"epochs": Float(1.0, 2.0)}, agents.registry.factory("ppo").config_class)
    with pytest.raises(ConfigError, match="log range"):
        Float(0.0, 1.0, log=True)


def test_a_space_file_narrows_adds_and_replaces_ranges(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(
        "[agent.lr]\nhigh = 1e-3\n"  # narrowed: low and log stay PPO's
        "[agent.epochs]\nchoices = [4]\n"  # held at one value
        "[frames_per_batch]\nlow = 256\nhigh = 2048\nstep = 256\n"  # a train-config key
    )
    space = SearchSpace.for_agent("ppo", str(path))
    assert space.ranges["agent.lr"] == Float(1e-5, 1e-3, log=True)
    assert space.ranges["agent.epochs"] == Choice((4,))
    assert space.ranges["frames_per_batch"] == Int(256, 2048, step=256)
    assert "agent.gamma" in space.ranges  # inherited
    space.check(load_config("ppo", None, [], gym_env="Pendulum-v1"))
    path.write_text("inherit = false\n[agent.hidden]\nchoices = [[32], [64, 64]]\n")
    only = SearchSpace.for_agent("ppo", str(path))
    assert list(only.ranges) == ["agent.hidden"]
    assert only.decode({"agent.hidden": "[64, 64]"}) == {"agent.hidden": (64, 64)}
    for bad, match in (
        ("[agent.nope]\nlow = 1\nhigh = 2\n", "not a config field"),
        ("[agent.lr]\nlow = 1e-3\nhigh = 1e-2\nstep = 1\n", "step is for integer"),
        ("[agent.epochs]\nlow = 1.5\nhigh = 4\n", "integer low and high"),
        ("agent.lr = 0.1\n", "is not a range"),
    ):
        path.write_text(bad)
        with pytest.raises(ConfigError, match=match):
            SearchSpace.for_agent("ppo", str(path))


def test_bad_tune_options_are_one_line_errors(tmp_path):
    for args, says in (
        (["ppo", "--env", "gym:Nope-v0"], "gym:Nope-v0"),
        (["ppo", "--env", "gym:Pendulum-v1", "--trials", "0"], "trials must be >= 1"),
        (["ppo", "--env", "gym:Pendulum-v1", "--pruner", "nope"], "median, halving or none"),
        (["still"], "arena tune trains online agents only"),
        (["ppo", "--panel", "zoo:nobody"], "nobody"),
    ):
        result = runner.invoke(app, ["tune", *args, "--out", str(tmp_path / "t")])
        assert result.exit_code == 2 and says in _text(result), result.output
        assert "Traceback" not in result.output


def test_stats_give_a_student_t_interval():
    s = Stats.of([1.0, 2.0, 3.0])
    assert (s.n, s.mean, s.std) == (3, 2.0, 1.0)
    assert s.high - s.mean == pytest.approx(4.303 / math.sqrt(3))
    assert Stats.of([5.0]).low == Stats.of([5.0]).high == 5.0


# ------------------------------------------------------------------------------- studies
def test_a_swordfight_trial_is_scored_against_the_fixed_panel():
    base = load_config("ppo", None, [], steps=1000)
    cfg = scored(base, eval_every=200, panel=("still", "random", "zoo:ppo"), panel_games=3)
    ev = cfg.eval
    assert (ev.every, ev.baselines, ev.games, ev.snapshots, ev.record) == (
        200, ("still", "random", "zoo:ppo"), 3, 0, False
    )  # fmt: skip
    assert objective_metric(cfg) == "eval/score_vs_baselines"
    gym = scored(load_config("sac", None, [], gym_env="Pendulum-v1"), eval_every=5, episodes=7)
    assert (gym.eval.every, gym.eval.episodes, objective_metric(gym)) == (5, 7, "eval/return")
    assert scored(base, eval_every=1, collectors=0).workers == 0  # K trials at once: no collectors


def test_a_panel_evaluation_plays_the_panel_alone(tmp_path):
    from arena.training.trainer import Trainer

    base = load_config("ppo", None, ["env.max_steps=10", "workers=0", "num_envs=2"], steps=64)
    cfg = scored(base, eval_every=64, panel=("still", "random"), panel_games=1)
    trainer = Trainer(replace(cfg, eval=replace(cfg.eval, max_steps=5)), tmp_path / "run")
    trainer.pool.add(trainer.agent)  # a snapshot in the pool: snapshots=0 plays none of it
    m = trainer.evaluate()
    assert {g["opponent"] for g in trainer.elo.games} == {"still", "random"}
    assert (
        m["eval/score_vs_baselines"] == (m["eval/score_vs_still"] + m["eval/score_vs_random"]) / 2
    )


def test_the_tally_counts_errors_as_finished_and_killed_trials_not():
    import optuna
    from optuna.distributions import FloatDistribution
    from optuna.trial import TrialState, create_trial

    study = optuna.create_study(direction="maximize")
    d = {"x": FloatDistribution(0, 1)}

    def add(state, value=None, **attrs):
        study.add_trial(
            create_trial(state=state, value=value, params={"x": 0.5}, distributions=d,
                         user_attrs=attrs)
        )  # fmt: skip

    add(TrialState.COMPLETE, 1.0)
    add(TrialState.COMPLETE, 3.0)
    add(TrialState.PRUNED, 0.5)
    add(TrialState.FAIL, error="ValueError: diverged")  # its own failure: finished
    add(TrialState.FAIL)  # killed (queued again): not finished
    t = tally(study)
    assert (t.complete, t.pruned, t.failed, t.finished, t.best, t.best_trial) == (
        2, 1, 1, 4, 3.0, 1
    )  # fmt: skip
    with pytest.raises(TuneError, match="median, halving or none"):
        pruner("nope", 100, 10)


def test_a_tiny_study_beats_a_bad_default_and_reevaluates(tmp_path):
    out = tmp_path / "tune"
    args = ["tune", "ppo", "--env", TOY, "--trials", "3", "--study", "lr"]
    args += ["--space", _space(tmp_path), "--out", str(out), "--reevaluate", "1", "--seeds", "2"]
    result = runner.invoke(app, args + TINY_PPO)
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert sum(summary["counts"][s] for s in ("COMPLETE", "PRUNED")) == 3
    assert summary["counts"]["COMPLETE"] >= 2  # the median rule waits for two
    rows = {r["label"]: r for r in summary["reevaluation"]}
    assert len(rows) == 2 and "default" in rows  # the control and the top trial
    for r in rows.values():
        assert r["seeds"] == [1, 2] and len(r["values"]) == 2 and r["stats"]["n"] == 2
    assert sorted(r["rank"] for r in rows.values()) == [1, 2]
    default = rows["default"]["stats"]["mean"]
    best = summary["best"]
    assert default < -3.0  # lr 1e-6 learns nothing (greedy action 0: about -4)
    assert best["label"] != "default" and best["value"] > default + 1.0, (best, default)
    # best.toml is a train config; its lr is the chosen trial's, searched in range.
    cfg = load_config(None, str(out / "best.toml"), [])
    assert cfg.algo == "ppo" and cfg.gym_env == "toy_gym:Match-v0"
    assert 1e-4 <= cfg.agent["lr"] <= 3e-2 and cfg.agent["lr"] == best["params"]["agent.lr"]
    for png in ("optimization_history", "param_importances", "curves"):
        assert (out / f"{png}.png").stat().st_size > 1000
    # The trials' own evaluations are the objective: eval/return at every fifth and the end.
    rows = curves.read_metrics(out / "trials" / "0000")
    assert [int(m["steps"]) for m in rows if "eval/return" in m] == [200, 400, 600, 800]


def _tune_argv(out: Path, space: str, trials: int) -> list[str]:
    # Trials of 2,000 steps (TINY_PPO's 800 with its --steps replaced): the killed trial has
    # nine batches left after its first evaluation, so it does not finish between the poll that
    # sees that evaluation and the kill (with 800 steps it did once, in a loaded full run).
    tiny = [*TINY_PPO]
    tiny[tiny.index("--steps") + 1] = "2000"
    return [
        "tune", "ppo", "--env", TOY, "--trials", str(trials), "--study", "resume",
        "--space", space, "--out", str(out), "--heartbeat", "1", "--pruner", "none",
    ] + tiny  # fmt: skip


def test_a_killed_study_continues_where_it_stopped_in_two_workers(tmp_path):
    from optuna.trial import TrialState

    out, space = tmp_path / "tune", _space(tmp_path)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(TESTS)])}
    code = "import sys; from arena.cli import app; sys.argv[0] = 'arena'; app()"
    proc = subprocess.Popen(
        [sys.executable, "-c", code, *_tune_argv(out, space, 3)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:  # kill it in the middle of its second trial (after an evaluation of it)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            if not (out / "tune.db").exists():
                continue
            try:
                trials = _study(out, "resume").get_trials()
            except Exception:  # the study is not created yet
                continue
            if len(trials) > 1 and trials[1].intermediate_values:
                break
        else:
            pytest.fail(f"no second trial to kill: {proc.stderr.read() if proc.poll() else ''}")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    before = _study(out, "resume").get_trials()
    assert before[0].state == TrialState.COMPLETE and before[1].state == TrialState.RUNNING
    # Started again, in two worker processes on the one SQLite file: no locking error.
    result = runner.invoke(app, _tune_argv(out, space, 3) + ["--workers", "2"])
    assert result.exit_code == 0, result.output
    assert "locked" not in result.output
    after = _study(out, "resume").get_trials()
    finished = [t for t in after if t.state == TrialState.COMPLETE]
    assert len(finished) == 3  # the count adds up: 3 in all, not 3 more
    assert after[0].datetime_complete == before[0].datetime_complete  # not run again
    killed = after[1]
    assert killed.state == TrialState.FAIL  # found stale by its heartbeat ...
    retry = [t for t in after if t.system_attrs.get("failed_trial") == 1]
    assert len(retry) == 1 and retry[0].state == TrialState.COMPLETE  # ... and run once more
    assert retry[0].params == killed.params
    assert len(after) == 4  # 0, the killed 1, a new 2, 1's retry: no worker overshot


# ------------------------------------------------------------------------------- curves
def test_smoothing_on_a_known_series():
    y = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    assert curves.rolling_mean(y, 2).tolist() == [1.0, 1.5, 2.5, 3.5, 4.5]
    assert curves.rolling_mean(y, 1).tolist() == y.tolist()
    assert curves.ema(np.array([0.0, 1.0, 1.0]), 3).tolist() == [0.0, 0.5, 0.75]  # a = 2/(3+1)
    gap = curves.rolling_mean(np.array([1.0, np.nan, 3.0]), 2)
    assert gap.tolist() == [1.0, 1.0, 3.0]  # NaN skipped, not a zero
    assert curves.ema(np.array([2.0, np.nan, 4.0]), 1).tolist() == [2.0, 2.0, 4.0]
    g = curves.aggregate(
        [(np.array([0.0, 10.0, 20.0]), np.array([0.0, 2.0, 4.0])),
         (np.array([0.0, 10.0]), np.array([2.0, 4.0]))],
        "g",
    )  # fmt: skip
    assert g.x.tolist() == [0.0, 10.0] and g.mean.tolist() == [1.0, 3.0]  # the common range
    assert g.high.tolist() == pytest.approx([2.0, 4.0])  # se of (0, 2) is 1


def _fake_run(path: Path, seed: int, returns: list[float], lr: float = 1e-3) -> Path:
    path.mkdir(parents=True)
    (path / "config.toml").write_text(f'algo = "ppo"\nseed = {seed}\n[agent]\nlr = {lr}\n')
    rows = [
        {"steps": 100 * (i + 1), "train/episode_return": r, "time/elapsed": 2.0 * (i + 1)}
        for i, r in enumerate(returns)
    ]
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def test_plot_draws_two_runs_grouped_by_configuration(tmp_path):
    a = _fake_run(tmp_path / "runs" / "a", 0, [0.0, 1.0, 2.0, 3.0])
    b = _fake_run(tmp_path / "runs" / "b", 1, [2.0, 3.0, 4.0, 5.0])
    other = _fake_run(tmp_path / "other", 0, [9.0, 9.0, 9.0, 9.0], lr=1e-2)
    assert list(curves.group_runs([a, b, other]).values()) == [[a, b], [other]]
    to = tmp_path / "c.png"
    result = runner.invoke(
        app, ["plot", str(a), str(b), "--smooth", "2", "--to", str(to), "--band", "minmax"]
    )
    assert result.exit_code == 0, result.output
    assert to.stat().st_size > 1000
    # one group of 2 runs; last point: mean of rolling-2 means (2.5 and 4.5)
    assert re.search(r"│\s*2\s*│\s*400\s*│\s*3\.5\s*│", result.output), result.output
    timed = tmp_path / "t.png"
    result = runner.invoke(app, ["plot", str(a), "--x", "time", "--no-group", "--to", str(timed)])
    assert result.exit_code == 0 and timed.exists(), result.output
    result = runner.invoke(app, ["plot", str(a), "--metric", "nope", "--to", str(timed)])
    assert result.exit_code != 0 and "no 'nope'" in _text(result)
