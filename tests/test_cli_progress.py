"""Progress a user sees: rich's bar on a terminal, plain full-width lines now and then where
output is not a terminal (CI logs, nohup), and `arena eval`'s games."""

from __future__ import annotations

import io

from rich.console import Console
from rich.progress import BarColumn, TextColumn
from typer.testing import CliRunner

import agents
from arena.cli import app
from arena.cli.common import ProgressBar
from arena.env import swordfight_v0

STATS = " ".join(["return 0.25"] * 10)  # 119 characters: longer than an 80-column line


def _bar(out: Console, every: float) -> ProgressBar:
    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[stats]}"))
    return ProgressBar(*columns, console=out, every=every)


def test_without_a_terminal_progress_is_plain_full_width_lines_now_and_then():
    text = io.StringIO()
    out = Console(file=text, width=80)  # not a terminal: what CI logs and nohup get
    with _bar(out, every=0) as bar:
        task = bar.add_task("train", total=3, stats="")
        for k in range(3):
            bar.update(task, completed=k + 1, stats=f"{k} {STATS}")
    lines = text.getvalue().splitlines()
    assert lines[0] == "train"  # the start
    assert lines[1:] == [f"train {k} {STATS}" for k in range(3)]  # never cut at 80

    text = io.StringIO()
    with _bar(Console(file=text, width=80), every=3600) as bar:
        task = bar.add_task("train", total=3, stats="")
        for k in range(3):
            bar.update(task, completed=k + 1, stats=f"{k} {STATS}")
    assert text.getvalue().splitlines() == ["train", f"train 2 {STATS}"]  # start, end


def test_on_a_terminal_the_bar_is_rich_s():
    out = Console(file=io.StringIO(), width=80, force_terminal=True)
    bar = _bar(out, every=0)
    assert not bar.plain and not bar.disable


def test_eval_shows_its_games(tmp_path):
    env = swordfight_v0.parallel_env()
    agent = agents.make("still", env.observation_space("red"), env.action_space("red"))
    path = agents.save(agent, tmp_path / "still.pt")
    args = ["eval", str(path), "--opponent", "still", "--episodes", "2", "--max-steps", "10"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "games 0/2" in result.output and "games 2/2" in result.output
    assert "won 0, drawn 2, lost 0" in result.output
