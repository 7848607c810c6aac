"""League commands on the `arena` CLI: ``tournament``, ``leaderboard``, ``replay``.

Thin typer commands; the work is in `matches.tournament`, `leaderboard.store` and the Rerun
viewer. `arena.cli.app` registers them.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

import arena.zoo as zoo
from arena.cli.common import (
    console,
    decode_options,
    games_bar,
    print_table,
    ray_runner,
    sigterm_as_ctrl_c,
)
from arena.env import ENTRY_POINT

#: what `arena tournament` plays with no --entrant: the zoo's champions and these; with an empty
#: zoo, these plus any other registered agent that does not learn (kind "none": cheap baselines)
DEFAULT_ENTRANTS = ("random", "still")


def default_entrants() -> tuple[str, ...]:
    """The entrants of `arena tournament` without --entrant (see `DEFAULT_ENTRANTS`)."""
    import agents
    from agents.registry import factory

    champions = tuple(c.ref for c in zoo.champions())
    if champions:
        return (*champions, *DEFAULT_ENTRANTS)
    extra = [
        n
        for n in agents.available()
        if n not in DEFAULT_ENTRANTS and getattr(factory(n), "kind", None) == "none"
    ]
    return (*DEFAULT_ENTRANTS, *extra)


def named_entrant(text: str) -> str:
    """An entrant as `matches` takes it: ``zoo:NAME`` becomes ``zoo:NAME=PATH`` (`zoo.entrant`:
    `matches` sees a checkpoint), and a checkpoint given without a name is named from its run
    (``ppo@20480=runs/ppo/checkpoints/latest.pt``, see `checkpoint_name`), so that two runs'
    ``latest.pt`` do not both play as "latest"."""
    from arena.training.rundir import checkpoint_name
    from matches.match import Entrant

    text = zoo.entrant(text)
    entrant = Entrant.parse(text)
    if "=" in text or entrant.kind != "checkpoint":
        return text
    name = checkpoint_name(entrant.ref)
    return text if name is None else f"{name}={text}"


def tournament_cmd(
    entrant: Annotated[
        list[str] | None,
        typer.Option(
            "--entrant",
            "-e",
            help="Agent name, checkpoint path or zoo:NAME; repeat. A checkpoint plays as "
            "RUN@STEPS (e.g. ppo@20480), or as NAME with NAME=REF. "
            f"Default: the zoo's champions, {', '.join(DEFAULT_ENTRANTS)}.",
        ),
    ] = None,
    format: Annotated[
        str | None,
        typer.Option(
            "--format",
            "-f",
            help="round-robin | single-elim | double-elim | swiss (default: round-robin)",
        ),
    ] = None,
    games: Annotated[
        int | None, typer.Option("--games", "-g", help="Games per pairing (default: 2).")
    ] = None,
    db: Annotated[
        Path | None, typer.Option("--db", help="League database (SQLite; default: arena.db).")
    ] = None,
    name: Annotated[
        str | None, typer.Option("--name", help="Tournament name (default: format and time).")
    ] = None,
    record: Annotated[
        str | None,
        typer.Option(
            "--record",
            help="none | finals | all (default: none; finals for the default zoo tournament)",
        ),
    ] = None,
    record_dir: Annotated[
        Path | None,
        typer.Option("--record-dir", help="Where .rrd recordings go (default: recordings)."),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            "-w",
            help="Worker processes (default: all cores); with --ray, games in flight at once "
            "(default: the cluster's CPUs).",
        ),
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Seeds the bracket and every game (default: 0).")
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue an interrupted tournament.")
    ] = False,
    ray: Annotated[
        str | None,
        typer.Option(
            "--ray",
            metavar="ADDRESS",
            help="Play the games as Ray tasks: local (a Ray started here), auto (the cluster "
            "this machine is part of) or HOST:PORT. Needs pip install -e '.[ray]'.",
        ),
    ] = None,
    max_steps: Annotated[
        int | None,
        typer.Option(
            "--max-steps",
            help="Env steps per game, 40 to a second (default: the env's own, 1000: a full bout).",
        ),
    ] = None,
    hits_to_win: Annotated[
        int | None, typer.Option("--hits-to-win", help="Hits that win a game (default: 3).")
    ] = None,
    rounds: Annotated[int | None, typer.Option("--rounds", help="Swiss rounds.")] = None,
    archive: Annotated[
        Path | None, typer.Option("--archive", help="Also save trajectories to this dataset.")
    ] = None,
    config_file: Annotated[
        str | None,
        typer.Option(
            "--config", help="TOML file of tournament options; swordfight options in its env table."
        ),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override an option: key=value, e.g. env.start_distance=2.5."),
    ] = None,
) -> None:
    """Run an Elo-rated tournament between agents on the swordfight env; print its standings
    with each entrant's fight statistics (as `arena leaderboard` does, over its games).

    With no options: a round robin between the zoo's champions and the baselines, the finals
    recorded (with an empty zoo, between the baselines alone, to see it work).
    """
    from matches.tournament import TournamentConfig, TournamentError, run_tournament

    flags = {
        "entrants": tuple(entrant) if entrant else None,
        "format": format,
        "games": games,
        "seed": seed,
        "db": db and str(db),
        "name": name,
        "record": record,
        "record_dir": record_dir and str(record_dir),
        "workers": workers,
        "rounds": rounds,
        "archive": archive and str(archive),
        "env": {"max_steps": max_steps, "hits_to_win": hits_to_win},
    }
    defaults = {
        "entrants": default_entrants(),
        "workers": os.cpu_count() or 1,
        "env": {"hits_to_win": 3},
    }
    if not entrant and any(e.startswith(zoo.PREFIX) for e in defaults["entrants"]):
        defaults["record"] = "finals"  # the champions' final games, to watch

    def env_spec(data: dict) -> dict:  # the [env] table holds swordfight options
        entrants = data.get("entrants")
        if isinstance(entrants, list | tuple):
            data = {**data, "entrants": [named_entrant(str(e)) for e in entrants]}
        return {**data, "env": {"entry": ENTRY_POINT, "config": data.get("env", {})}}

    config = decode_options(TournamentConfig, defaults, config_file, set_, flags, finish=env_spec)
    with games_bar() as bar:
        task = bar.add_task("", total=None)

        def progress(done: int, total: int, result) -> None:
            text = ""
            if result is not None:
                outcome = f"{result.winner} wins" if result.winner else "draw"
                text = f"{result.a} vs {result.b}: {outcome}"
            bar.update(task, completed=done, total=total, description=text)

        try:
            with contextlib.ExitStack() as stack:
                runner = None
                if ray is not None:  # Ray first: its init sets a SIGTERM handler of its own
                    runner = stack.enter_context(ray_runner(ray, workers))
                with sigterm_as_ctrl_c():  # `kill PID` stops it as Ctrl-C does: marked aborted
                    summary = run_tournament(
                        config, resume=resume, progress=progress, runner=runner
                    )
        except TournamentError as exc:
            bar.stop()
            console.print(f"[red]{escape(str(exc))}", soft_wrap=True)  # paths whole
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            bar.stop()
            console.print("[yellow]interrupted; finished games are saved. Resume with --resume.")
            raise typer.Exit(130) from None
    verb = "resumed" if summary.resumed else "played"
    console.print(
        f"tournament [bold]{summary.name}[/] {verb}: {summary.played} games played"
        + (f", {summary.skipped} already in {config.db}" if summary.skipped else "")
    )
    from leaderboard.store import Store

    with Store(config.db, readonly=True) as store:
        stats = store.fight_stats(summary.tournament_id)
    records = {r["player"]: r for r in _standings_records(summary.standings, stats)}
    head = ["place", STANDINGS_HEAD[0], "pairing points", *STANDINGS_HEAD[1:]]
    lines = []
    for s in summary.placements:
        player, *cells = _standings_cells(records.get(s.player), str(s.player))
        lines.append([str(s.place), player, f"{s.points:g}", *cells])
    print_table(_standings_table(head, lines, "standings", TOURNAMENT_KEY))
    best = _best_recorded(config.db, summary)
    if best is not None:
        command = escape(f"arena replay {best}{_db_flag(Path(config.db))}")
        console.print(f"watch the best recorded game: [bold]{command}[/]", soft_wrap=True)


def _best_recorded(db: str, summary) -> int | None:
    """The id of the tournament's recorded game most worth watching, None if none was recorded:
    one the winner played, decisive rather than drawn, with the most hits, the latest first."""
    from leaderboard.store import Store

    with Store(db, readonly=True) as store:
        names = {p.id: p.name for p in store.players()}
        recorded = [m for m in store.matches(summary.tournament_id) if m.recording_path]
    if not recorded:
        return None
    top = summary.placements[0].player if summary.placements else None

    def worth(m) -> tuple:
        hits = (m.score_red or 0.0) + (m.score_blue or 0.0)
        return (top in (names[m.red_id], names[m.blue_id]), m.result != "draw", hits, m.id)

    return max(recorded, key=worth).id


#: the columns of a player's standings line, in `arena leaderboard` and `arena tournament`
STANDINGS_HEAD = (
    *("player", "Elo", "BT", "BT 95%", "W/L/D games"),
    *("hits", "taken", "blocks", "fell", "len"),
)
#: what the standings' columns mean (the table's caption, the markdown's first line)
LEADERBOARD_KEY = (
    "W/L/D count games. Per game: hits landed, hits taken, blocks made (over the games that "
    "recorded them); fell: share of games lost by falling; len: mean game length in env steps."
)
TOURNAMENT_KEY = (
    "Place and pairing points from the bracket (a pairing won: 1, drawn: 1/2); Elo: the "
    "league's rating; the rest: this tournament's games. " + LEADERBOARD_KEY
)


def _round(x: float | None, digits: int) -> float | None:
    return None if x is None else round(x, digits)


def _standings_records(rows: list, stats: dict) -> list[dict]:
    """One dict per `StandingRow` of `rows` (in their order): ratings, W/L/D (games), and the
    fight statistics of ``stats`` (`Store.fight_stats`, of the same scope)."""
    records = []
    for r in rows:
        f = stats[r.player_id]
        records.append(
            {
                "player": r.name,
                "elo": round(r.elo, 1),
                "bt": round(r.bt, 1),
                "bt_lower": _round(r.bt_lower, 1),
                "bt_upper": _round(r.bt_upper, 1),
                "wins": r.wins,
                "losses": r.losses,
                "draws": r.draws,
                "games": r.games,
                "fight_games": f.fight_games,  # games with hits and blocks recorded
                "hits_per_game": _round(f.hits_per_game, 2),
                "hits_taken_per_game": _round(f.hits_taken_per_game, 2),
                "blocks_per_game": _round(f.blocks_per_game, 2),
                "lost_by_fall": _round(f.fall_loss_rate, 3),  # share of games
                "mean_steps": _round(f.mean_steps, 1),
                "end_reasons": f.end_reasons,  # {reason: games}; JSON only
            }
        )
    return records


def _cell(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def _standings_cells(r: dict | None, player: str = "") -> list[str]:
    """A record's cells under `STANDINGS_HEAD` (a player without games: dashes)."""
    if r is None:
        return [player, *["-"] * (len(STANDINGS_HEAD) - 1)]
    return [
        r["player"],
        f"{r['elo']:.0f}",
        f"{r['bt']:.0f}",
        "" if r["bt_lower"] is None else f"{r['bt_lower']:.0f}..{r['bt_upper']:.0f}",
        f"{r['wins']}/{r['losses']}/{r['draws']}",
        _cell(r["hits_per_game"], ".2f"),
        _cell(r["hits_taken_per_game"], ".2f"),
        _cell(r["blocks_per_game"], ".2f"),
        _cell(r["lost_by_fall"], ".0%"),
        _cell(r["mean_steps"], ".0f"),
    ]


def _standings_table(head: list[str], lines: list[list[str]], title: str, key: str) -> Table:
    """The standings as a rich table, `key` (what the columns count) as its caption; names
    are never cut (a narrow terminal wraps the other columns first)."""
    table = Table(title=title, caption=key)
    for column in head:
        table.add_column(column, no_wrap=column == "player")
    for line in lines:
        table.add_row(*line)
    return table


def leaderboard_cmd(
    db: Annotated[Path, typer.Option("--db", help="League database (SQLite).")] = Path("arena.db"),
    format: Annotated[
        str, typer.Option("--format", "-f", help="table | json | csv | markdown")
    ] = "table",
    plot: Annotated[
        Path | None,
        typer.Option("--plot", help="Write a PNG: Elo over matches and head-to-head scores."),
    ] = None,
    rrd: Annotated[
        Path | None, typer.Option("--rrd", help="Write the Elo timeline to a Rerun recording.")
    ] = None,
) -> None:
    """Show the ratings and fight statistics.

    Per player: Elo, Bradley-Terry with a 95% interval, games won, lost and drawn, hits landed
    and taken and blocks per game, the share of games lost by falling and the mean game length
    (the table `arena tournament` ends with, over all games). ``--plot`` draws Elo over matches
    and the head-to-head scores.
    """
    if not db.exists():
        console.print(f"[red]no league database at {db}; run `arena tournament` first")
        raise typer.Exit(2)
    from leaderboard.store import Store

    for path in (plot, rrd):  # before any output: a bad path is the whole answer
        if path is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise _fail(f"cannot write {path}: {exc.strerror or exc}") from None
            if path.is_dir():
                raise _fail(f"cannot write {path}: it is a directory")
    with Store(db, readonly=True) as store:
        records = _standings_records(store.standings(), store.fight_stats())
    if format == "json":
        typer.echo(json.dumps(records, indent=1))
    elif format == "csv":
        out = io.StringIO()
        fields = [k for k in records[0] if k != "end_reasons"] if records else ["player"]
        writer = csv.DictWriter(out, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(records)
        typer.echo(out.getvalue().rstrip("\n"))
    elif format in ("table", "markdown"):
        head = ["#", *STANDINGS_HEAD]
        lines = [[str(i + 1), *_standings_cells(r)] for i, r in enumerate(records)]
        if format == "markdown":
            typer.echo(LEADERBOARD_KEY + "\n")
            typer.echo("| " + " | ".join(head) + " |")
            typer.echo("|" + "---|" * len(head))
            for line in lines:
                typer.echo("| " + " | ".join(line) + " |")
        else:
            print_table(_standings_table(head, lines, f"leaderboard ({db})", LEADERBOARD_KEY))
    else:
        console.print(f"[red]unknown format {format!r}; choose table, json, csv or markdown")
        raise typer.Exit(2)
    for path, write in ((plot, _plot), (rrd, _elo_rrd)):
        if path is None:
            continue
        try:
            write(db, path)
        except OSError as exc:
            raise _fail(f"cannot write {path}: {exc.strerror or exc}") from None
        console.print(f"wrote {path}", style="dim") if format == "table" else None


def _elo_series(store) -> dict[str, list[tuple[int, float]]]:
    """{player: [(match number, Elo after it)]}, match numbers in recording order (1-based)."""
    order = {m.id: k + 1 for k, m in enumerate(store.matches())}
    return {
        p.name: [(order[pt.match_id], pt.elo_after) for pt in store.elo_history(p.id)]
        for p in store.players()
    }


def _plot(db: Path, path: Path) -> None:
    """Elo over matches beside the head-to-head matrix: each cell the row player's score
    against the column player (1 a win, 0.5 a draw) and the games they played; players best
    first, as in the standings."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from leaderboard.store import Store

    with Store(db, readonly=True) as store:
        series = _elo_series(store)
        order = [(r.player_id, r.name) for r in store.standings(n_bootstrap=0)]
        h2h = store.head_to_head()
        start = store.initial_rating
    idx = {pid: i for i, (pid, _) in enumerate(order)}
    players = [name for _, name in order]
    score = np.full((len(players), len(players)), np.nan)
    games = np.zeros_like(score, dtype=int)
    for h in h2h:
        score[idx[h.player_id], idx[h.opponent_id]] = h.score
        games[idx[h.player_id], idx[h.opponent_id]] = h.games

    size = max(5.0, 0.6 * len(players) + 2.5)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(8 + size, size))
    for name in players:
        pts = [(0, start)] + series[name]
        ax1.plot([x for x, _ in pts], [y for _, y in pts], marker=".", label=name)
    ax1.set(xlabel="match", ylabel="Elo", title="Elo over matches")
    ax1.xaxis.get_major_locator().set_params(integer=True)
    ax1.legend(fontsize="small")
    ax1.grid(alpha=0.3)
    im = ax2.imshow(score, vmin=0, vmax=1, cmap="RdBu")
    ax2.set_xticks(range(len(players)), players, rotation=45, ha="right")
    ax2.set_yticks(range(len(players)), players)
    for i, j in zip(*np.nonzero(games), strict=True):
        colour = "white" if abs(score[i, j] - 0.5) > 0.3 else "black"  # legible on dark cells
        text = f"{score[i, j]:.2f}\n{games[i, j]} games"
        ax2.text(j, i, text, ha="center", va="center", fontsize=8, color=colour)
    ax2.set(
        xlabel="opponent",
        ylabel="player",
        title="head to head: score of row vs column (draws half)",
    )
    fig.colorbar(im, ax=ax2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _elo_rrd(db: Path, path: Path) -> None:
    import numpy as np
    import rerun as rr

    from leaderboard.store import Store

    with Store(db, readonly=True) as store:
        series = _elo_series(store)
    rec = rr.RecordingStream("arena-leaderboard")
    path.parent.mkdir(parents=True, exist_ok=True)
    rec.save(path)
    for name, pts in series.items():
        if not pts:
            continue
        rec.send_columns(
            f"/elo/{name}",
            indexes=[rr.TimeColumn("match", sequence=np.array([x for x, _ in pts]))],
            columns=rr.Scalars.columns(scalars=np.array([y for _, y in pts])),
        )
    rec.flush()
    rec.disconnect()


def _rerun_binary() -> str:
    here = Path(sys.executable).parent / "rerun"
    return str(here) if here.exists() else (shutil.which("rerun") or "rerun")


#: binds a browser on this machine reaches as "localhost" (the wildcard ones included); only
#: 127.0.0.1 is the default, the others serve when `--bind` asks
_LOCAL_BINDS = ("127.0.0.1", "localhost", "::1", "0.0.0.0", "::")


def web_viewer_url(bind: str, port: int, grpc_port: int) -> str:
    """The link that opens a served recording in Rerun's web viewer: the viewer's page with, in
    ``?url=``, the gRPC proxy that streams the recording (the bare page shows Rerun's welcome
    screen, issue 13)."""
    from urllib.parse import quote

    host = "localhost" if bind in _LOCAL_BINDS else bind
    host = f"[{host}]" if ":" in host else host  # an IPv6 literal
    proxy = f"rerun+http://{host}:{grpc_port}/proxy"
    return f"http://{host}:{port}/?url={quote(proxy, safe='')}"


def _hits(m) -> str:
    red, blue = (m.hits_red, m.hits_blue) if m.hits_red is not None else (m.score_red, m.score_blue)
    return "-" if red is None else f"{red:g}-{blue:g}"


def _list_recorded(db: Path) -> None:
    """The recorded games of `db` as a table, oldest first."""
    from leaderboard.store import Store

    with Store(db, readonly=True) as store:
        names = {p.id: p.name for p in store.players()}
        rows = [(m, store.recording_file(m)) for m in store.matches() if m.recording_path]
    if not rows:
        console.print(escape(f"no recorded games in {db}; run `arena tournament --record all`"))
        return
    table = Table("id", "red", "blue", "result", "hits", title=f"recorded games ({db})")
    table.add_column("file", overflow="fold")  # the whole path, wrapped, never cut
    for m, file in rows:
        red, blue = names[m.red_id], names[m.blue_id]
        result = "draw" if m.result == "draw" else f"{red if m.result == 'red' else blue} wins"
        result += f" ({m.end_reason})" if m.end_reason else ""
        shown = str(file) if file.exists() else f"{file} (missing)"
        table.add_row(str(m.id), *map(escape, (red, blue, result, _hits(m), shown)))
    console.print(table)
    console.print("replay one with: arena replay ID" + _db_flag(db), style="dim")


def _db_flag(db: Path) -> str:
    return "" if db == Path("arena.db") else f" --db {shlex.quote(str(db))}"


def _fail(text: str) -> typer.Exit:
    """Print `text` as an error (plain text, not markup) and give the exit to raise."""
    console.print(escape(text), style="red", soft_wrap=True)
    return typer.Exit(2)


def _recording_of(match: str | None, db: Path) -> tuple[Path, str, bool]:
    """(the .rrd to open, how to name it in messages, whether it came from `db`) for a match
    id, an .rrd path or, with None, the latest recorded game of `db`; exits with a message if
    there is none."""
    if match is not None:
        path = Path(match)
        if path.suffix == ".rrd" or path.exists():
            return path, str(path), False
        if not match.isdigit():
            raise _fail(f"{match!r} is neither an .rrd file nor a match id")
    from leaderboard.store import Store

    if not db.exists():
        raise _fail(f"no league database at {db}; run `arena tournament` first")
    with Store(db, readonly=True) as store:
        recorded = [m for m in store.matches() if m.recording_path]
        if match is None:
            if not recorded:
                raise _fail(f"no recorded games in {db}; run `arena tournament --record all`")
            row = recorded[-1]
        else:
            try:
                row = store.get_match(int(match))
            except KeyError:
                raise _fail(f"no match {match} in {db}" + _recorded_hint(recorded, db)) from None
            if not row.recording_path:
                raise _fail(f"match {match} was not recorded" + _recorded_hint(recorded, db))
        names = {p.id: p.name for p in store.players()}
        what = f"match {row.id} ({names[row.red_id]} vs {names[row.blue_id]})"
        return store.recording_file(row), what, True


#: how every Rerun .rrd file begins ("RRF" and the encoding's version, e.g. RRF2)
RRD_MAGIC = b"RRF"


def _not_a_recording(path: Path) -> str | None:
    """Why `path` is not a Rerun recording to open (None: it is one), from its first bytes."""
    try:
        with path.open("rb") as f:
            head = f.read(len(RRD_MAGIC))
    except IsADirectoryError:
        return "is a directory, not a Rerun recording (.rrd)"
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    return None if head == RRD_MAGIC else "is not a Rerun recording (.rrd)"


def _recorded_hint(recorded: list, db: Path) -> str:
    if not recorded:
        return "; no game in it was recorded: run tournaments with --record all (or finals)"
    ids = ("..., " if len(recorded) > 10 else "") + ", ".join(str(m.id) for m in recorded[-10:])
    return f"; recorded: {ids} (arena replay --list{_db_flag(db)})"


def replay_cmd(
    match: Annotated[
        str | None,
        typer.Argument(
            help="A match id from the league database (see --list) or an .rrd file "
            "(default: the latest recorded game)."
        ),
    ] = None,
    db: Annotated[Path, typer.Option("--db", help="League database (SQLite).")] = Path("arena.db"),
    list_: Annotated[
        bool, typer.Option("--list", "-l", help="List the recorded games and exit.")
    ] = False,
    web: Annotated[
        bool, typer.Option("--web", help="Serve the web viewer instead of opening a window.")
    ] = False,
    port: Annotated[int, typer.Option("--port", help="Web viewer port (with --web).")] = 9090,
    grpc_port: Annotated[
        int, typer.Option("--grpc-port", help="Port the recording streams from (with --web).")
    ] = 9876,
    bind: Annotated[
        str,
        typer.Option("--bind", help="Address to serve on (with --web); 0.0.0.0: every interface."),
    ] = "127.0.0.1",
) -> None:
    """Replay a recorded match in the Rerun viewer: the latest recorded game, a match id or an
    .rrd file. ``--list`` shows the recorded games (id, fighters, result, hits, file)."""
    if list_:
        if not db.exists():
            raise _fail(f"no league database at {db}; run `arena tournament` first")
        _list_recorded(db)
        return
    path, what, from_db = _recording_of(match, db)
    if not path.exists():
        text = f"the recording of {what}, {path}," if from_db else f"recording {path}"
        raise _fail(f"{text} does not exist")
    problem = _not_a_recording(path)
    if problem:
        raise _fail(f"{path} {problem}")
    binary = _rerun_binary()
    if web:
        cmd = [binary, str(path), "--serve-web", "--web-viewer-port", str(port)]
        cmd += ["--port", str(grpc_port), "--bind", bind]
        url = web_viewer_url(bind, port, grpc_port)
        console.print(
            f"serving {escape(what)} (Ctrl-C to stop); open [bold]{escape(url)}[/]", soft_wrap=True
        )
        if bind in ("0.0.0.0", "::"):
            console.print("from another machine: its address in place of localhost", style="dim")
        raise typer.Exit(subprocess.call(cmd))
    cmd = [binary, str(path)]
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        console.print("no display here (DISPLAY / WAYLAND_DISPLAY unset). On a machine with one:")
        console.print(escape(f"  {shlex.join(['rerun', str(path.resolve())])}"), soft_wrap=True)
        again = shlex.join(["arena", "replay", *([match] if match else []), "--web"])
        again += _db_flag(db) if from_db else ""
        console.print(escape(f"or serve the web viewer from here: {again}"), soft_wrap=True)
        raise typer.Exit(1)
    subprocess.Popen(cmd, start_new_session=True)  # the viewer outlives this command
    console.print(escape(f"opened {what} in the Rerun viewer"))
