"""The example plugin (examples/plugin): found through its entry point, meets the contract, and
`arena train` / `arena tournament` run it like a built-in."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import agents
from agents import registry
from agents.testing import check_agent

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "examples" / "plugin"


@pytest.fixture
def installed(tmp_path, monkeypatch) -> list[Path]:
    """The plugin as pip would leave it, without pip: a ``.dist-info`` folder naming its entry
    point, and its module, both on sys.path. Yields the folders to put on PYTHONPATH."""
    site = tmp_path / "site"
    info = site / "arena_reinforce-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: arena-reinforce\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text(
        "[arena.agents]\nreinforce = arena_reinforce:ReinforceAgent\n"
    )
    paths = [site, PLUGIN]
    for path in paths:
        monkeypatch.syspath_prepend(str(path))
    registry.reload()  # entry points are read once per process
    yield paths
    monkeypatch.undo()
    registry.reload()


def test_plugin_is_discovered_and_meets_the_contract(installed):
    assert "reinforce" in agents.available()
    assert agents.describe()["reinforce"].startswith("REINFORCE")
    assert "update" in check_agent("reinforce")


def _arena(args: list[str], paths: list[Path], cwd: Path) -> subprocess.CompletedProcess:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(map(str, [*paths, ROOT])),
        "MUJOCO_GL": "egl",
        "COLUMNS": "200",
    }
    code = "import torch; torch.set_num_threads(1); from arena.cli import app; app()"
    return subprocess.run(
        [sys.executable, "-c", code, *args],
        env=env,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=240,
    )


def test_arena_trains_the_plugin_and_plays_it_in_a_tournament(installed, tmp_path):
    out = tmp_path / "run"
    train = [
        *("train", "reinforce", "--steps", "128", "--out", str(out), "--num-envs", "2"),
        *("--workers", "0", "--set", "frames_per_batch=64", "--set", "env.max_steps=40"),
        *("--set", "eval.every=0", "--set", "pool.snapshot_every=64"),
    ]
    result = _arena(train, installed, tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    latest = out / "checkpoints" / "latest.pt"
    meta = agents.checkpoint.metadata_of(latest)
    assert meta["algorithm"] == "reinforce" and meta["steps"] == 128
    # The trainer applies the plugin's own self-play defaults, as for a built-in.
    assert meta["config"]["init_log_std"] == -3.0
    tournament = [
        *("tournament", "-e", str(latest), "-e", "random", "--games", "2"),
        *("--max-steps", "50", "--workers", "1", "--db", str(tmp_path / "x.db")),
    ]
    result = _arena(tournament, installed, tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "run-reinforce@128" in result.stdout and "random" in result.stdout  # run, algo, steps
