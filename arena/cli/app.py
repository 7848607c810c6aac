"""The `arena` typer app; each command is registered here, explicitly."""

from __future__ import annotations

from typing import Annotated

import typer

from arena.cli import league, train
from arena.cli.common import console

app = typer.Typer(
    name="arena",
    help="Self-play sword fighting: train agents, run Elo-rated tournaments, replay matches.",
    no_args_is_help=True,
    add_completion=False,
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


app.command("agents")(train.agents_cmd)
app.command("train")(train.train_cmd)
app.command("eval")(train.eval_cmd)
app.command("tournament")(league.tournament_cmd)
app.command("leaderboard")(league.leaderboard_cmd)
app.command("replay")(league.replay_cmd)
