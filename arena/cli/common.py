"""What every command shares: the rich console, progress bars, and the one place domain errors
become exits."""

from __future__ import annotations

import contextlib
import functools
import signal
import threading
import time
import typing
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TaskID,
    TextColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text
from typer.core import TyperArgument, TyperCommand, TyperGroup

from agents.errors import ArenaError
from leaderboard.errors import LeaderboardError

console = Console()

#: seconds between a task's plain progress lines when output is not a terminal
PLAIN_EVERY_S = 30.0


class ProgressBar(Progress):
    """rich's progress bar on a terminal. Where output is not a terminal (CI logs, ``nohup``)
    rich would draw the bar once, at the end, cut at 80 columns: there each task prints a plain
    line instead (its text columns, full width) when it starts (once its total is known), every
    `PLAIN_EVERY_S` seconds and once more at the end."""

    def __init__(self, *columns: str | ProgressColumn, every: float | None = None, **kwargs: Any):
        kwargs.setdefault("console", console)
        out = kwargs["console"]
        self.plain = not (out.is_interactive or out.is_jupyter)
        super().__init__(*columns, transient=False, disable=self.plain, **kwargs)
        self.every = PLAIN_EVERY_S if every is None else every
        self._last_line: dict[TaskID, float] = {}  # when each task last printed a line
        self._changed: set[TaskID] = set()  # tasks updated since their last line

    def add_task(self, *args: Any, **kwargs: Any) -> TaskID:
        task = super().add_task(*args, **kwargs)
        if self.plain and self._tasks[task].total is not None:
            self._line(task)
        return task

    def update(self, task_id: TaskID, **kwargs: Any) -> None:  # type: ignore[override]
        super().update(task_id, **kwargs)
        if self.plain:
            self._changed.add(task_id)
            if time.monotonic() - self._last_line.get(task_id, -float("inf")) >= self.every:
                self._line(task_id)

    def stop(self) -> None:
        super().stop()
        if self.plain:
            for task in [t for t in self._last_line if t in self._changed]:
                self._line(task)

    def plain_line(self, task_id: TaskID) -> Text:
        """The task's text columns (not the bar) on one line."""
        task = self._tasks[task_id]
        parts = [column(task) for column in self.columns]
        texts = [t for t in parts if isinstance(t, Text) and t.plain.strip()]
        return Text(" ").join(texts)

    def _line(self, task_id: TaskID) -> None:
        self.console.print(self.plain_line(task_id), soft_wrap=True)  # soft wrap: never cut
        self._last_line[task_id] = time.monotonic()
        self._changed.discard(task_id)


def print_table(table: Table) -> None:
    """Print `table` whole: on a terminal rich fits it to the screen; elsewhere (a log, a pipe)
    at its own width, where rich would squeeze it into 80 columns and cut the names short."""
    if console.is_terminal:
        console.print(table)
    else:
        Console(file=console.file, width=10_000).print(table)


def games_bar() -> ProgressBar:
    """The progress bar of commands that play games (`arena tournament`, `arena eval`): games
    done of all, the time left, and a word on the last game (the task's description)."""
    return ProgressBar(
        TextColumn("[bold]games"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        TextColumn("{task.description}"),
    )


#: how typer has long named an option's value in help (``--steps INTEGER``); this typer writes
#: ``<int>``, ``[algo]``, and ``<bool>`` even for flags, which take no value
_VALUE_NAMES = {int: "INTEGER", float: "FLOAT", str: "TEXT", Path: "PATH", bool: "BOOLEAN"}


class _Argument(TyperArgument):
    """An argument in typer's usual help style: ``CHECKPOINT TEXT`` in its panel, ``CHECKPOINT``
    in the usage line when required, ``[ALGO]`` when not (this typer writes ``{CHECKPOINT}``)."""

    value_name = "TEXT"

    def display_type_rich(self, ctx: Any) -> str:
        return self.value_name

    def _usage_display_name(self) -> str:
        name = self.display_name_raw + ("..." if self.nargs != 1 else "")
        return name if self.required else f"[{name}]"


def _usual_help(params: list[Any]) -> list[Any]:
    """Give `params` typer's usual help style: ``--steps INTEGER``, ``--out TEXT``, flags with
    no value name, arguments named in capitals (`_Argument`). This typer has no setting for it:
    options take a ``metavar``, arguments become `_Argument` s."""
    for p in params:
        if getattr(p, "_usual_help", False):
            continue
        p._usual_help = True
        annotation = p.type_descriptor.annotation
        if typing.get_origin(annotation) is list:  # a repeatable option names one value
            annotation = typing.get_args(annotation)[0]
        value = _VALUE_NAMES.get(annotation, "TEXT")
        if isinstance(p, TyperArgument):
            p.__class__ = _Argument
            p.value_name = value
            p.metavar = p.metavar or p.name.upper()
        elif p.metavar is None:
            p.metavar = "" if p.is_flag or p.count else value
    return params


class Command(TyperCommand):
    """A command whose help is in typer's usual style (`_usual_help`)."""

    def get_params(self, ctx: Any) -> list[Any]:
        return _usual_help(super().get_params(ctx))


class Group(TyperGroup):
    """The `arena` group, its help in typer's usual style (`_usual_help`)."""

    def get_params(self, ctx: Any) -> list[Any]:
        return _usual_help(super().get_params(ctx))


@contextlib.contextmanager
def ray_runner(
    address: str, workers: int | None = None, *, local_cpus: int | None = None
) -> Iterator[Any]:
    """A `matches.tournament.MatchRunner` over Ray tasks at `address` (see
    `matches.distributed.ray_session`), for the block: recordings come back to this process as
    bytes, and `workers` games (default: the cluster's CPUs) are in flight at once. A local Ray
    gets `local_cpus` CPUs (default: `workers`, else all cores)."""
    from matches.distributed import RayExecutor, cluster_cpus, ray_session
    from matches.tournament import MatchRunner

    cpus = (local_cpus or workers) if address == "local" else None
    with ray_session(address, num_cpus=cpus):
        executor = RayExecutor()
        try:
            yield MatchRunner(workers or cluster_cpus(), executor=executor, ship_recordings=True)
        finally:
            executor.shutdown(wait=False, cancel_futures=True)


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def sigterm_as_ctrl_c() -> Iterator[None]:
    """Within the block, `kill PID` (SIGTERM) stops the command as Ctrl-C does: a
    KeyboardInterrupt, so that it saves what it has and cleans up (a checkpoint, a tournament
    marked aborted, its worker pool shut down). Only the main thread can set a handler; elsewhere
    this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def user_errors(command: Callable[..., Any]) -> Callable[..., Any]:
    """Run `command`, turning a domain error (`ArenaError`, `LeaderboardError`) into its message
    on one line and exit code 2; any other exception is a bug and keeps its traceback."""

    @functools.wraps(command)
    def run(*args: Any, **kwargs: Any) -> Any:
        try:
            return command(*args, **kwargs)
        except (ArenaError, LeaderboardError) as exc:
            console.print(f"[red]error:[/red] {escape(str(exc))}", soft_wrap=True)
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
