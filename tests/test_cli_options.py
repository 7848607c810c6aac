"""`--config/--set` on `tournament` and `eval` (one codec for every command), and domain errors
as one line and exit code 2."""

from __future__ import annotations

import json
import re

import pytest
from typer.testing import CliRunner

import agents
from arena.cli import app
from arena.env import swordfight_v0

runner = CliRunner()


def test_tournament_takes_a_config_file_and_overrides(tmp_path):
    cfg = tmp_path / "t.toml"
    text = 'entrants = ["random", "still"]\ngames = 4\nworkers = 1\n[env]\nmax_steps = 20\n'
    cfg.write_text(text)
    db = tmp_path / "x.db"
    args = ["tournament", "--config", str(cfg), "--set", "games=1", "--db", str(db)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "1 games played" in result.output  # --set beats the file


def test_unknown_or_mistyped_options_are_one_line_errors(tmp_path):
    for bad, named in (["--set", "gmes=1"], "gmes"), (["--set", "games=x"], "games: expected int"):
        result = runner.invoke(app, ["tournament", "--db", str(tmp_path / "y.db"), *bad])
        assert result.exit_code == 2 and named in result.output, result.output
        assert "Traceback" not in result.output
    result = runner.invoke(app, ["eval", "missing.pt", "--set", "episodes=2"])
    assert result.exit_code == 2 and "missing.pt" in result.output


def test_eval_takes_overrides(tmp_path):
    env = swordfight_v0.parallel_env()
    agent = agents.make("still", env.observation_space("red"), env.action_space("red"))
    path = agents.save(agent, tmp_path / "still.pt")
    args = ["eval", str(path), "--opponent", "still", "--json"]
    result = runner.invoke(app, [*args, "--set", "episodes=2", "--set", "max_steps=15"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["games"] == 2 and report["steps_per_game"] == 15


COMMANDS = [[], ["agents"], ["zoo"], ["train"], ["eval"], ["tournament"], ["leaderboard"]]
COMMANDS += [["replay"]]


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c) or "arena")
def test_help_is_in_typer_s_usual_style(command):
    result = runner.invoke(app, [*command, "--help"])
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    # values named as typer has long named them; flags (--help, --json, ...) name none
    assert not re.search(r"<\w+(\[\w+\])?>", text), text
    assert re.search(r"--help [│|]? ?Show this message", text), text
    usage = next(line for line in result.output.splitlines() if "Usage:" in line)
    assert "{" not in usage and not re.search(r"\[[a-z]+\]", usage), usage  # ALGO, not [algo]


def _help(command: str) -> str:
    """`command`'s help as words: rich's panels and line wrapping undone."""
    out = runner.invoke(app, [command, "--help"]).output
    return " ".join(re.sub("[│╭╮╰╯─]", " ", out).split())


def test_help_says_what_each_command_needs():
    text = _help("train")
    assert "Usage: arena train [OPTIONS] [ALGO]" in text
    assert "needed to start a run, not with --resume" in text and "--steps INTEGER" in text
    text = _help("eval")
    assert "Usage: arena eval [OPTIONS] CHECKPOINT" in text and "CHECKPOINT TEXT" in text
    assert "(default: random)" in text  # defaults in help are not eaten as rich markup
    text = _help("tournament")
    assert "(default: round-robin)" in text and "(SQLite; default: arena.db)" in text
