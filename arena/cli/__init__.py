"""The `arena` command line: thin typer commands over library functions (`arena.cli.app`)."""

from arena.cli.app import app

__all__ = ["app"]
