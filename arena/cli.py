"""The `arena` command line: thin typer commands over library functions."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(
    name="arena",
    help="Self-play sword fighting: train agents, run Elo-rated tournaments, replay matches.",
    no_args_is_help=True,
    add_completion=False,
)
console = Console()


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


@app.command("agents")
def agents_cmd() -> None:
    """List the registered agents (built-in and plugins) with a one-line description each."""
    import agents

    table = Table("name", "description")
    for name, description in agents.describe().items():
        table.add_row(name, description)
    console.print(table)


from arena import cli_league  # noqa: E402, F401  (registers tournament, leaderboard, replay)
