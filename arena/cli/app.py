"""The `arena` typer app; each command is registered here, explicitly, behind `user_errors`."""

from __future__ import annotations

from typing import Annotated

import typer

from arena.cli import league, train, tune
from arena.cli.common import Command, Group, console, user_errors

app = typer.Typer(
    name="arena",
    help="Self-play sword fighting: train agents, run Elo-rated tournaments, replay matches.",
    no_args_is_help=True,
    add_completion=False,
    cls=Group,
)


def _version_callback(value: bool) -> None:
    if value:
        from importlib.metadata import version

        console.print(f"arena {version('swordfight-arena')}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version_callback, is_eager=True, help="Show version."),
    ] = False,
) -> None:
    """Self-play sword fighting: train agents, run Elo-rated tournaments, replay matches."""


app.command("agents", cls=Command)(user_errors(train.agents_cmd))
app.command("zoo", cls=Command)(user_errors(train.zoo_cmd))
app.command("train", cls=Command)(user_errors(train.train_cmd))
app.command("eval", cls=Command)(user_errors(train.eval_cmd))
app.command("tune", cls=Command)(user_errors(tune.tune_cmd))
app.command("plot", cls=Command)(user_errors(tune.plot_cmd))
app.command("tournament", cls=Command)(user_errors(league.tournament_cmd))
app.command("leaderboard", cls=Command)(user_errors(league.leaderboard_cmd))
app.command("replay", cls=Command)(user_errors(league.replay_cmd))
