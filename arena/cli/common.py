"""What every command shares: the rich console, and the one place domain errors become exits."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import typer
from rich.console import Console

from agents.errors import ArenaError
from leaderboard.errors import LeaderboardError

console = Console()


def user_errors(command: Callable[..., Any]) -> Callable[..., Any]:
    """Run `command`, turning a domain error (`ArenaError`, `LeaderboardError`) into its message
    on one line and exit code 2; any other exception is a bug and keeps its traceback."""

    @functools.wraps(command)
    def run(*args: Any, **kwargs: Any) -> Any:
        try:
            return command(*args, **kwargs)
        except (ArenaError, LeaderboardError) as exc:
            console.print(f"[red]error:[/red] {exc}", soft_wrap=True)
            raise typer.Exit(2) from None

    return run


def decode_options(
    cls: type,
    defaults: dict[str, Any],
    config_file: str | None,
    overrides: list[str] | None,
    flags: dict[str, Any],
    *,
    finish: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
) -> Any:
    """A command's options as the dataclass `cls`: `defaults` <- ``--config FILE`` (TOML) <- the
    flags given (None: not given; nested dicts for tables) <- ``--set key=value``, decoded once
    by `agents.codec` (unknown keys and bad values named). ``finish`` maps the merged plain data
    before decoding (e.g. an ``env`` table of options into an env spec)."""
    from agents import codec

    data = codec.merge(defaults, codec.read_toml(config_file) if config_file else {})
    data = codec.merge(data, _given(flags))
    data = codec.merge(data, codec.parse_overrides(overrides or []))
    return codec.from_dict(cls, finish(data) if finish else data)


def _given(flags: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in flags.items():
        if isinstance(v, dict):
            v = _given(v)
        if v is not None and v != {}:
            out[k] = v
    return out
