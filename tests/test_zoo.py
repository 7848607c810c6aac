"""The champion zoo: `zoo:NAME` wherever an entrant or opponent is accepted, the default
tournament, `arena zoo` / `arena agents`, the build script, and the champions actually shipped."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import re
import shutil
import sys
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

import agents
from agents.checkpoint import read, save
from agents.datasets import TrajectoryDataset
from arena import zoo
from arena.cli import app
from arena.cli.league import DEFAULT_ENTRANTS, default_entrants
from arena.env import ENTRY_POINT
from arena.training.evaluation import evaluate_checkpoint
from arena.training.selfplay import OpponentPool
from leaderboard.store import Store
from matches.match import Entrant, EnvSpec, load_policy, play_match

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]


def _text(result) -> str:
    """CLI output with rich's line wrapping undone."""
    return " ".join(result.output.split())


def _spaces(env_config: dict | None = None):
    """(observation, action) spaces of one fighter in the swordfight env with these options."""
    env = EnvSpec(ENTRY_POINT, dict(env_config or {})).make()
    try:
        return env.observation_space("red"), env.action_space("red")
    finally:
        env.close()


@pytest.fixture
def tiny_zoo(tmp_path, monkeypatch) -> Path:
    """A zoo of one untrained PPO champion, ``zoo:tiny``, in a temporary folder."""
    where = tmp_path / "zoo"
    agent = agents.make("ppo", *_spaces())
    save(agent, where / "tiny.pt", role="champion")
    champion = zoo.Champion(
        name="tiny",
        algorithm="ppo",
        file="tiny.pt",
        figures={"random": {"win_rate": 0.5}, "still": {"win_rate": 0.25}},
    )
    zoo.write_entry(champion, where)
    monkeypatch.setenv(zoo.ZOO_DIR_ENV, str(where))
    return where


# ---------------------------------------------------------------------- the module
def test_resolve_and_entrant_name_champions_and_pass_everything_else(tiny_zoo):
    path = str(tiny_zoo / "tiny.pt")
    assert zoo.resolve("zoo:tiny") == path
    for ref in ("random", "runs/x/latest.pt", "champ=runs/x.pt"):
        assert zoo.resolve(ref) == ref and zoo.entrant(ref) == ref
    assert zoo.entrant("zoo:tiny") == f"zoo:tiny={path}"
    assert zoo.entrant("mine=zoo:tiny") == f"mine={path}"
    e = Entrant.parse(zoo.entrant("zoo:tiny"))  # what `matches` gets: a checkpoint, our name
    assert (e.name, e.ref, e.kind) == ("zoo:tiny", path, "checkpoint")
    assert zoo.load("zoo:tiny").name == "ppo"
    [c] = zoo.champions()
    assert c.ref == "zoo:tiny" and c.headline() == "win 0.50 vs random, 0.25 vs still"


def test_unknown_champion_is_an_arena_error_naming_the_available_ones(tiny_zoo, tmp_path):
    with pytest.raises(zoo.ZooError, match=r"unknown champion zoo:nope \(available: zoo:tiny\)"):
        zoo.resolve("zoo:nope")
    with pytest.raises(zoo.ZooError, match="the zoo is empty"):
        zoo.resolve("zoo:tiny", tmp_path / "nothing")
    assert issubclass(zoo.ZooError, agents.ArenaError)


def test_write_entry_replaces_a_champion_in_place(tmp_path):
    for name in ("a", "b"):
        zoo.write_entry(zoo.Champion(name, "ppo", f"{name}.pt"), tmp_path)
    zoo.write_entry(zoo.Champion("a", "sac", "a.pt", env_steps=7), tmp_path)
    assert [(c.name, c.algorithm) for c in zoo.champions(tmp_path)] == [("a", "sac"), ("b", "ppo")]
    data = json.loads((tmp_path / zoo.MANIFEST).read_text())
    assert data["version"] == zoo.VERSION and "folder" not in data["champions"][0]


def test_opponent_pool_plays_a_champion(tiny_zoo):
    obs_space, act_space = _spaces()
    pool = OpponentPool(tiny_zoo / "pool", fixed="zoo:tiny")
    policy = pool.policy("zoo:tiny", latest=None, obs_space=obs_space, act_space=act_space)
    assert policy is pool.policy("zoo:tiny", None, obs_space, act_space)  # cached
    assert pool.name_of("zoo:tiny") == "zoo:tiny"


# ---------------------------------------------------------------------- zoo:NAME on the CLI
def test_tournament_plays_a_champion_by_name(tiny_zoo, tmp_path):
    db = tmp_path / "t.db"
    args = ["tournament", "-e", "zoo:tiny", "-e", "random", "--games", "2", "--max-steps", "30"]
    result = runner.invoke(app, [*args, "--workers", "1", "--db", str(db)])
    assert result.exit_code == 0, result.output
    with Store(db) as store:
        players = {p.name: p for p in store.players()}
        assert len(store.matches()) == 2
    assert players["zoo:tiny"].checkpoint_path == str((tiny_zoo / "tiny.pt").resolve())
    assert "replay" not in result.output  # nothing recorded (-e given: --record none)


def test_eval_takes_a_champion_as_the_agent_and_as_the_opponent(tiny_zoo):
    for args in (["zoo:tiny"], ["zoo:tiny", "--opponent", "zoo:tiny"]):
        ev = runner.invoke(app, ["eval", *args, "--episodes", "2", "--max-steps", "20", "--json"])
        assert ev.exit_code == 0, ev.output
        report = json.loads(ev.output.strip().splitlines()[-1])
        assert report["games"] == 2 and report["steps_per_game"] == 20
    assert report["opponent"] == "zoo:tiny"
    kw = {"opponent": "zoo:tiny", "episodes": 2, "max_steps": 20}
    assert evaluate_checkpoint(str(tiny_zoo / "tiny.pt"), **kw) == evaluate_checkpoint(
        "zoo:tiny", **kw
    )


def test_train_against_a_champion(tiny_zoo, tmp_path):
    out = tmp_path / "run"
    args = ["train", "ppo", "--steps", "64", "--out", str(out), "--opponent", "zoo:tiny"]
    tiny = ["--workers", "0", "--num-envs", "2", "--set", "frames_per_batch=64"]
    tiny += ["--set", "eval.every=0", "--set", "env.max_steps=40", "--set", "agent.epochs=1"]
    tiny += ["--set", "curriculum.stand_steps=0"]  # the pool's (fixed) opponent from the start
    result = runner.invoke(app, [*args, *tiny])
    assert result.exit_code == 0, result.output
    assert read(out / "checkpoints" / "latest.pt")["steps"] == 64
    assert 'opponent = "zoo:tiny"' in (out / "config.toml").read_text()
    # the champion as a league member beside the snapshots, drawn by PFSP
    league = ["train", "ppo", "--steps", "64", "--out", str(tmp_path / "league"), *tiny]
    league += ["--set", 'pool.league=["zoo:tiny"]', "--set", "pool.pfsp=2"]
    result = runner.invoke(app, [*league, "--set", "pool.latest_prob=0"])
    assert result.exit_code == 0, result.output
    assert 'league = ["zoo:tiny"]' in (tmp_path / "league" / "config.toml").read_text()


def test_unknown_champion_is_a_one_line_error_everywhere(tiny_zoo, tmp_path):
    runs = [
        ["tournament", "-e", "zoo:nope", "-e", "random", "--db", str(tmp_path / "t.db")],
        ["eval", "zoo:nope"],
        ["eval", str(tiny_zoo / "tiny.pt"), "--opponent", "zoo:nope"],
        ["train", "ppo", "--opponent", "zoo:nope", "--out", str(tmp_path / "r")],
        ["train", "ppo", "--set", 'pool.league=["zoo:nope"]', "--out", str(tmp_path / "r")],
    ]
    for args in runs:
        result = runner.invoke(app, args)
        assert result.exit_code == 2, (args, result.output)
        assert "unknown champion zoo:nope (available: zoo:tiny)" in _text(result), args
        assert "Traceback" not in result.output
    assert not (tmp_path / "r").exists()


def test_default_tournament_plays_the_zoo_records_the_final_and_says_how_to_replay_it(
    tiny_zoo, tmp_path
):
    assert default_entrants() == ("zoo:tiny", *DEFAULT_ENTRANTS)
    db, rec = tmp_path / "t.db", tmp_path / "rec"
    base = ["tournament", "--games", "1", "--max-steps", "20", "--workers", "1"]
    result = runner.invoke(app, [*base, "--db", str(db), "--record-dir", str(rec)])
    assert result.exit_code == 0, result.output
    with Store(db) as store:
        assert {p.name for p in store.players()} == {"zoo:tiny", "random", "still"}
        rows = store.matches()
        recorded = [m for m in rows if m.recording_path]
        assert 0 < len(recorded) < len(rows)
        assert all(store.recording_file(m).exists() for m in recorded)
    match = re.search(r"arena replay (\d+) --db (\S+)", _text(result))
    assert match, result.output
    assert int(match[1]) in {m.id for m in recorded} and match[2] == str(db)
    # --record none still wins, and then there is nothing to replay
    result = runner.invoke(app, [*base, "--db", str(tmp_path / "n.db"), "--record", "none"])
    assert result.exit_code == 0, result.output
    assert "arena replay" not in result.output


def test_an_empty_zoo_leaves_the_default_tournament_as_it_was(tmp_path, monkeypatch):
    monkeypatch.setenv(zoo.ZOO_DIR_ENV, str(tmp_path))
    assert zoo.champions() == [] and default_entrants()[:2] == DEFAULT_ENTRANTS
    assert not any(e.startswith(zoo.PREFIX) for e in default_entrants())


def test_agents_and_zoo_commands_list_the_champions(tiny_zoo):
    result = runner.invoke(app, ["agents"])
    assert result.exit_code == 0 and "zoo:tiny" in result.output
    assert "win 0.50 vs random" in _text(result)
    result = runner.invoke(app, ["zoo"])
    assert result.exit_code == 0 and "zoo:tiny" in result.output
    result = runner.invoke(app, ["zoo", "--json"])
    [entry] = json.loads(result.output)
    assert entry["name"] == "tiny" and entry["algorithm"] == "ppo" and entry["file"] == "tiny.pt"


# ---------------------------------------------------------------------- the build script
def _build_zoo_module(monkeypatch):
    spec = importlib.util.spec_from_file_location("build_zoo", ROOT / "benchmarks" / "build_zoo.py")
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "build_zoo", module)  # its dataclasses look themselves up
    spec.loader.exec_module(module)
    return module


def test_build_zoo_trains_evaluates_ships_and_resumes(tmp_path, monkeypatch):
    build_zoo = _build_zoo_module(monkeypatch)
    assert [r.name for r in build_zoo.RECIPES].count("ppo") == 1
    sets = ["num_envs=2", "workers=0", "frames_per_batch=64", "eval.every=0"]
    sets += ["agent.epochs=1", "agent.minibatch_size=32", "env.max_steps=40"]
    args = ["--only", "ppo", "--steps", "64", "--games", "2", "--max-steps", "20"]
    args += ["--runs", str(tmp_path / "runs"), "--zoo", str(tmp_path / "zoo")]
    args += [a for s in sets for a in ("--set", s)]
    build_zoo.main(args)
    [c] = zoo.champions(tmp_path / "zoo")
    assert (c.name, c.algorithm, c.env_steps, c.file) == ("ppo", "ppo", 64, "ppo.pt")
    assert read(c.path)["steps"] == 64 and c.config["num_envs"] == 2
    assert c.env_config["max_steps"] == 40 and c.cpu_seconds > 0 and c.commit
    assert c.figures["random"]["games"] == 2 and c.figures["still"]["steps_per_game"] == 20
    with pytest.raises(SystemExit, match="--resume"):
        build_zoo.main(args)
    build_zoo.main([*args, "--resume", "--steps", "128"])
    [c2] = zoo.champions(tmp_path / "zoo")
    assert c2.env_steps == 128 and read(c2.path)["steps"] == 128
    assert c2.cpu_seconds > c.cpu_seconds
    # --reevaluate plays the shipped weights again and rewrites the figures, nothing else
    build_zoo.main(
        ["--reevaluate", "--games", "4", "--max-steps", "20", "--zoo", str(tmp_path / "zoo")]
    )
    [c3] = zoo.champions(tmp_path / "zoo")
    assert c3.figures["random"]["games"] == 4 and c3.figures["eval"]["seeds"] == "per-game"
    assert dataclasses.replace(c3, figures=c2.figures) == c2
    # The zoo holds a play-only copy; the run keeps the full checkpoint --resume went on from.
    latest = tmp_path / "runs" / "ppo" / "checkpoints" / "latest.pt"
    shipped, full = read(c2.path), read(latest)
    assert shipped["play_only"] and shipped["left_out"] == ["optimizer"]
    assert not full["play_only"] and "optimizer" in full["state_dict"]
    assert c2.path.stat().st_size < latest.stat().st_size
    # ... from which training cannot resume: one line that says why
    shutil.copyfile(c2.path, latest)
    result = runner.invoke(app, ["train", "--resume", str(tmp_path / "runs" / "ppo")])
    assert result.exit_code != 0 and "Traceback" not in result.output
    assert "is a play-only export" in _text(result) and "cannot resume" in _text(result)


def test_build_zoo_names_the_champions_it_builds_by_path(tiny_zoo, monkeypatch):
    build_zoo = _build_zoo_module(monkeypatch)
    path = str(tiny_zoo / "tiny.pt")
    paths = build_zoo._champion_paths
    assert paths("teacher=zoo:tiny", tiny_zoo) == f"teacher={path}"
    assert paths('opponent="zoo:tiny"', tiny_zoo) == f'opponent="{path}"'
    league = paths('pool.league=["still", "zoo:tiny"]', tiny_zoo)
    assert league == f'pool.league=["still", "{path}"]'
    assert paths("agent.lr=1e-4", tiny_zoo) == "agent.lr=1e-4"
    # ... and the manifest names them again
    config = {"teacher": path, "pool": {"league": ("still", path)}, "dataset": "/x/a.pt"}
    named = {"teacher": "zoo:tiny", "pool": {"league": ["still", "zoo:tiny"]}, "dataset": "/x/a.pt"}
    assert build_zoo._portable(config, tiny_zoo) == named


def test_build_zoo_runs_a_recipes_later_legs_on_the_same_run(tmp_path, monkeypatch):
    build_zoo = _build_zoo_module(monkeypatch)
    sets = ["num_envs=2", "workers=0", "frames_per_batch=64", "eval.every=0"]
    sets += ["agent.epochs=1", "agent.minibatch_size=32", "env.max_steps=40"]
    leg = build_zoo.Stage(128, ('opponent="still"', "agent.lr=1e-4"))
    recipe = build_zoo.Recipe("ppo", "ppo", overrides=tuple(sets), steps=64, then=(leg,))
    monkeypatch.setattr(build_zoo, "RECIPES", (recipe,))
    args = ["--games", "2", "--max-steps", "20"]
    args += ["--runs", str(tmp_path / "runs"), "--zoo", str(tmp_path / "zoo")]
    build_zoo.main(args)
    [c] = zoo.champions(tmp_path / "zoo")
    assert c.env_steps == 128 and read(c.path)["steps"] == 128
    assert c.config["opponent"] == "still" and c.config["agent"]["lr"] == 1e-4
    leg_start = read(tmp_path / "runs" / "ppo" / "legs" / "2.pt")  # the fighter the leg began as
    assert leg_start["play_only"] and leg_start["steps"] == 64
    build_zoo.main([*args, "--resume"])  # done: nothing more to train, the same entry
    [c2] = zoo.champions(tmp_path / "zoo")
    assert c2.env_steps == 128 and c2.config == c.config


def test_a_trial_of_a_leg_goes_on_from_the_run_as_that_leg_found_it(tmp_path, monkeypatch):
    build_zoo = _build_zoo_module(monkeypatch)
    sets = ["num_envs=2", "workers=0", "frames_per_batch=64", "eval.every=0"]
    sets += ["agent.epochs=1", "agent.minibatch_size=32", "env.max_steps=40"]

    def recipe(lr: str):
        leg = build_zoo.Stage(128, ('opponent="still"', f"agent.lr={lr}"))
        return build_zoo.Recipe("ppo", "ppo", overrides=tuple(sets), steps=64, then=(leg,))

    monkeypatch.setattr(build_zoo, "RECIPES", (recipe("1e-4"),))
    args = ["--games", "2", "--max-steps", "20"]
    build_zoo.main([*args, "--runs", str(tmp_path / "runs"), "--zoo", str(tmp_path / "zoo")])
    state = tmp_path / "runs" / "ppo" / "legs" / "2.run"
    assert read(state / "checkpoints" / "latest.pt")["steps"] == 64  # the run as leg 2 found it
    assert all(read(p)["steps"] <= 64 for p in (state / "pool").glob("*.pt"))
    before = tomllib.loads((state / "config.toml").read_text())  # before leg 2's overrides
    assert before.get("opponent") is None and before["steps"] == 64
    spent = json.loads((state / build_zoo.BUDGET_FILE).read_text())
    assert 0 < spent["cpu_seconds"] and not list(state.parent.glob("*.tmp"))
    assert read(state / "legs" / "2.pt")["play_only"]  # the leg's fighter, in its state too

    trial = tmp_path / "trial"
    shutil.copytree(state, trial / "ppo")  # the trial: leg 2 with another learning rate
    monkeypatch.setattr(build_zoo, "RECIPES", (recipe("5e-5"),))
    build_zoo.main([*args, "--runs", str(trial), "--zoo", str(tmp_path / "zoo-trial"), "--resume"])
    [c] = zoo.champions(tmp_path / "zoo-trial")
    assert not (trial / "ppo" / "legs" / "2.run").exists()  # the state it came from, not again
    assert c.env_steps == 128 and c.config["agent"]["lr"] == 5e-5
    assert c.config["opponent"] == "still" and c.cpu_seconds > spent["cpu_seconds"]
    rows = [json.loads(line) for line in (trial / "ppo" / "metrics.jsonl").read_text().splitlines()]
    first = [json.loads(line) for line in (state / "metrics.jsonl").read_text().splitlines()]
    assert rows[: len(first)] == first and rows[-1]["steps"] == 128  # leg 1's rows, then its own


def test_a_leg_can_be_taught_by_the_learner_as_the_leg_found_it(tmp_path, monkeypatch):
    build_zoo = _build_zoo_module(monkeypatch)
    sets = ["num_envs=2", "workers=0", "frames_per_batch=64", "eval.every=0"]
    sets += ["agent.epochs=1", "agent.minibatch_size=32", "env.max_steps=40"]
    start = build_zoo.LEG_START
    leg = build_zoo.Stage(128, (f"teacher={start}", f'pool.league=["still", "{start}"]'))
    recipe = build_zoo.Recipe("ppo", "ppo", overrides=tuple(sets), steps=64, then=(leg,))
    monkeypatch.setattr(build_zoo, "RECIPES", (recipe,))
    args = ["--games", "2", "--max-steps", "20"]
    args += ["--runs", str(tmp_path / "runs"), "--zoo", str(tmp_path / "zoo")]
    build_zoo.main(args)
    copy = tmp_path / "runs" / "ppo" / "legs" / "2.pt"
    assert read(copy)["play_only"] and read(copy)["steps"] == 64  # the first leg's learner
    toml = (tmp_path / "runs" / "ppo" / "config.toml").read_text()
    assert f'teacher = "{copy}"' in toml and f'league = ["still", "{copy}"]' in toml
    [c] = zoo.champions(tmp_path / "zoo")
    assert c.env_steps == 128
    assert c.config["teacher"] == "RUN_DIR/legs/2.pt"  # the manifest names no folder here
    assert c.config["pool"]["league"] == ["still", "RUN_DIR/legs/2.pt"]


def test_an_interrupted_build_keeps_its_checkpoint_and_budget(tmp_path, monkeypatch):
    build_zoo = _build_zoo_module(monkeypatch)
    sets = ["num_envs=2", "workers=0", "frames_per_batch=64", "eval.every=0", "checkpoint_every=64"]
    sets += ["agent.epochs=1", "agent.minibatch_size=32", "env.max_steps=40"]
    args = ["--only", "ppo", "--steps", "256", "--games", "2", "--max-steps", "20"]
    args += ["--runs", str(tmp_path / "runs"), "--zoo", str(tmp_path / "zoo")]
    args += [a for s in sets for a in ("--set", s)]
    fit = build_zoo.Trainer.fit

    def stopped_after_two_batches(self, progress):  # Ctrl-C (or SIGTERM) in the third batch
        calls = []

        def on_batch(m):
            calls.append(m)
            if len(calls) == 2:
                raise KeyboardInterrupt
            return progress(m)

        return fit(self, on_batch)

    monkeypatch.setattr(build_zoo.Trainer, "fit", stopped_after_two_batches)
    with pytest.raises(SystemExit, match="interrupted: ppo saved; --resume"):
        build_zoo.main(args)
    run = tmp_path / "runs" / "ppo"
    assert json.loads((run / build_zoo.BUDGET_FILE).read_text())["cpu_seconds"] > 0
    assert read(run / "checkpoints" / "latest.pt")["steps"] >= 64
    assert not (tmp_path / "zoo").exists()  # nothing shipped from a build cut short


# ---------------------------------------------------------------------- the shipped champions
SHIPPED = zoo.champions(zoo.PACKAGE_DIR)


def test_the_shipped_manifest_is_consistent():
    names = [c.name for c in SHIPPED]
    assert len(names) == len(set(names)), "champion names are unique"
    for c in SHIPPED:
        assert c.path.is_file(), f"{c.ref}: {c.file} is not in arena/zoo/"
        assert c.algorithm in agents.available(), c.algorithm
        assert c.commit and c.env_steps > 0 and c.figures, f"{c.ref}: the build wrote no figures"
    shipped_files = {p.name for p in zoo.PACKAGE_DIR.glob("*.pt")}
    assert shipped_files == {c.file for c in SHIPPED}, "every .pt in arena/zoo/ is in the manifest"


def test_every_shipped_champion_loads_plays_and_beats_random():
    """Passes trivially for an empty zoo; once champions ship, each must load with weights_only,
    match its manifest, play a game, and beat `random` over seeded short games."""
    for c in SHIPPED:
        meta = read(c.path)  # torch.load(weights_only=True)
        assert meta["algorithm"] == c.algorithm and meta["steps"] == c.env_steps, c.ref
        assert meta["play_only"], f"{c.ref}: ship a play-only copy (export_play_only)"
        obs_space, act_space = _spaces(c.env_config)
        agent = zoo.load(c.ref, zoo.PACKAGE_DIR, observation_space=obs_space, device="cpu")
        spec = EnvSpec(ENTRY_POINT, {**c.env_config, "max_steps": 50})
        rnd = load_policy(Entrant.parse("random"), obs_space, act_space, seed=0)
        result = play_match(spec, agent.policy(), rnd, seed=0)
        assert result.steps > 0 and result.forfeit is None, c.ref
        report = evaluate_checkpoint(
            str(c.path), opponent="random", episodes=6, max_steps=200, env_config=c.env_config
        )
        assert report["win_rate"] > 0.5, f"{c.ref} does not beat random: {report}"


def test_build_zoo_dt_recipe_plays_its_archive_from_the_zoo_built_and_learns_from_it(
    tmp_path, monkeypatch
):
    """The offline recipe: its archive is played by the champion the build made before it (here
    a tiny PPO), DT trains on that dataset and asks for the return of those games' wins; the
    archive's summary and CPU time reach the manifest, and a resumed build reuses the archive."""
    build_zoo = _build_zoo_module(monkeypatch)
    [dt] = [r for r in build_zoo.RECIPES if r.name == "dt"]
    archive = build_zoo.Archive((("zoo:ppo", "random", 2),), seed=3, target_opponent="random")
    ppo_sets = ("num_envs=2", "frames_per_batch=64", "agent.epochs=1", "agent.minibatch_size=32")
    ppo = build_zoo.Recipe("ppo", "ppo", ppo_sets)
    monkeypatch.setattr(build_zoo, "RECIPES", (ppo, dataclasses.replace(dt, archive=archive)))
    sets = ["env.max_steps=40", "workers=0", "eval.every=0", "batch_size=4"]
    args = ["--steps", "64", "--games", "2", "--max-steps", "20"]
    args += ["--runs", str(tmp_path / "runs"), "--zoo", str(tmp_path / "zoo")]
    args += [a for s in sets for a in ("--set", s)]
    build_zoo.main(args)
    ppo, c = zoo.champions(tmp_path / "zoo")
    assert (c.name, c.algorithm, c.file) == ("dt", "dt", "dt.pt")
    [played] = c.dataset["matchups"]
    assert played["checkpoints"]["zoo:ppo"]["path"] == str(ppo.path)  # the zoo being built's
    assert (c.dataset["games"], c.dataset["episodes"]) == (2, 4)
    ds = TrajectoryDataset(c.dataset["path"])
    assert len(ds) == c.dataset["steps"] and ds.num_episodes == 4
    entrants = {ds.episode_info(i)["meta"]["entrant"] for i in range(4)}
    assert entrants == {"zoo:ppo", "random"}
    assert c.config["dataset"] == c.dataset["path"] and c.config["steps"] == 64
    assert c.config["agent"]["target_return"] == c.dataset["target_return"]
    assert c.dataset["target_games_won"] >= 1 and c.cpu_seconds > c.dataset["cpu_seconds"] > 0
    meta = read(c.path)
    assert meta["algorithm"] == "dt" and meta["steps"] == c.env_steps > 0
    assert c.figures["still"]["games"] == 2
    build_zoo.main([*args, "--only", "dt", "--resume", "--steps", "96"])
    [_, c2] = zoo.champions(tmp_path / "zoo")
    assert c2.dataset == c.dataset and c2.config["steps"] == 96  # the archive was not replayed
