"""`arena tune` and `arena plot`: thin typer commands over `arena.tuning` and
`arena.training.curves`."""

from __future__ import annotations

import math
import re
import signal
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from arena.cli.common import ProgressBar, console, print_table


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _num(v: float | None, digits: int = 4) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}g}"


def tune_cmd(
    algo: Annotated[str, typer.Argument(help="Agent to tune (see `arena agents`).")],
    env: Annotated[
        str | None,
        typer.Option(help="gym:ENV_ID tunes on a Gymnasium task (default: the swordfight env)."),
    ] = None,
    trials: Annotated[
        int, typer.Option(help="Finished trials the study should hold (restarts included).")
    ] = 20,
    steps: Annotated[
        int, typer.Option(help="Env steps per trial (and re-evaluation run).")
    ] = 20_000,
    study: Annotated[
        str | None, typer.Option(help="Study name; the same name resumes it (default ALGO-TASK).")
    ] = None,
    storage: Annotated[
        str | None, typer.Option(help="Optuna storage URL (default sqlite:///OUT/tune.db).")
    ] = None,
    workers: Annotated[
        int, typer.Option(help="Worker processes (with --ray: Ray tasks) sharing the study.")
    ] = 1,
    ray: Annotated[
        str | None,
        typer.Option(
            "--ray",
            metavar="ADDRESS",
            help="Run the --workers as Ray tasks: local (a Ray started here), auto or "
            "HOST:PORT. On several nodes the storage and --out must reach them all.",
        ),
    ] = None,
    reevaluate: Annotated[
        int, typer.Option(help="Re-evaluate the top K trials and the defaults (0: none).")
    ] = 0,
    seeds: Annotated[int, typer.Option(help="Fresh seeds per re-evaluated configuration.")] = 5,
    out: Annotated[str | None, typer.Option(help="Output folder (default tune/STUDY).")] = None,
    pruner: Annotated[str, typer.Option(help="median, halving or none.")] = "median",
    eval_every: Annotated[
        int | None, typer.Option(help="Env steps between a trial's evaluations (default steps/5).")
    ] = None,
    eval_episodes: Annotated[
        int, typer.Option(help="Gymnasium: greedy episodes per evaluation.")
    ] = 10,
    panel: Annotated[
        list[str] | None,
        typer.Option(
            help="Swordfight: an opponent of the fixed panel (repeat; default still, random, "
            "zoo:ppo): an agent name, zoo:NAME or a checkpoint."
        ),
    ] = None,
    panel_games: Annotated[
        int, typer.Option(help="Swordfight: games per panel opponent and evaluation.")
    ] = 4,
    space: Annotated[
        str | None, typer.Option(help="TOML file of ranges over the agent's own.")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the trials' training and sampler.")] = 0,
    num_envs: Annotated[int | None, typer.Option(help="Envs stepped together per run.")] = None,
    config: Annotated[
        str | None, typer.Option(help="TOML train config the trials start from (the control).")
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override a train config key: key=value (repeatable)."),
    ] = None,
    heartbeat: Annotated[
        int, typer.Option(help="Seconds between a running trial's heartbeats.")
    ] = 10,
) -> None:
    """Search an agent's hyper-parameters with Optuna, then re-evaluate the best over fresh seeds.

    Trials train for --steps env steps each and are scored by their final evaluation: the greedy
    return on a Gymnasium task, the score against a fixed panel on the swordfight env; hopeless
    ones are pruned at their intermediate evaluations. The study lives in its storage: run the
    same command again to continue it. OUT gets best.toml (arena train --config OUT/best.toml),
    summary.json and PNGs.
    """
    import optuna
    import torch
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

    from arena.training.config import load_config
    from arena.tuning.objective import DEFAULT_PANEL
    from arena.tuning.tune import TuneOptions, finish, make_spec, search

    gym_env = None
    if env is not None:
        if not env.startswith("gym:"):
            raise typer.BadParameter(f"--env expects gym:ENV_ID, got {env!r}")
        gym_env = env[4:]
    base = load_config(
        algo, config, list(set_ or []), steps=steps, gym_env=gym_env, num_envs=num_envs, seed=seed
    )
    task = gym_env or "swordfight"
    opts = TuneOptions(
        study=study or re.sub(r"[^A-Za-z0-9._-]+", "-", f"{algo}-{task}"),
        trials=trials,
        storage=storage,
        out=out,
        workers=workers,
        pruner=pruner,  # type: ignore[arg-type]  (checked by the pruner's factory)
        eval_every=eval_every or 0,
        eval_episodes=eval_episodes,
        panel=tuple(panel) if panel else DEFAULT_PANEL,
        panel_games=panel_games,
        reevaluate=reevaluate,
        seeds=seeds,
        seed=seed,
        heartbeat=heartbeat,
        space=space,
    )
    spec = make_spec(base, opts)
    # Deliberate thread counts: a trial in this process runs on one torch thread, as each
    # worker process does (--workers K: K trials at once, a core each).
    torch.set_num_threads(1)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    console.print(
        f"study [bold]{escape(spec.name)}[/bold] in {escape(spec.storage)}: {trials} trials of "
        f"{steps:,} env steps, {len(spec.space.ranges)} parameters, pruner {pruner}",
        soft_wrap=True,
    )
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        with ProgressBar(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("trials  {task.fields[stats]}"),
            TimeElapsedColumn(),
        ) as bar:
            task_id = bar.add_task(f"tune {algo}", total=trials, stats="")
            state: dict[str, Any] = {"trial": ""}

            def show(t) -> None:
                state["trial"] = ""
                stats = f"best {_num(t.best)}  pruned {t.pruned}"
                if t.failed:
                    stats += f"  failed {t.failed}"
                if t.running:
                    stats += f"  running {t.running}"
                state["stats"] = stats
                bar.update(task_id, completed=t.finished, stats=stats + state["trial"])

            def batch(number: int, m: dict[str, float]) -> None:
                state["trial"] = f"  (trial {number}: {int(m.get('steps', 0)):,} steps)"
                bar.update(task_id, stats=state.get("stats", "") + state["trial"])

            if ray is not None:
                from matches.distributed import ray_session

                with ray_session(ray, num_cpus=workers if ray == "local" else None):
                    search(spec, workers=workers, on_tally=show, ray=True)
            else:
                search(spec, workers=workers, on_tally=show, progress=batch)
            state["trial"] = ""
        if reevaluate:
            total = (reevaluate + 1) * seeds
            with ProgressBar(
                TextColumn("[bold]re-evaluate"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("runs  {task.fields[last]}"),
                TimeElapsedColumn(),
            ) as bar:
                task_id = bar.add_task("", total=total, last="")

                def ran(label: str, s: int, value: float) -> None:
                    bar.update(task_id, advance=1, last=f"{label} seed {s}: {_num(value)}")

                result = finish(
                    spec, reevaluate_top=reevaluate, seeds=seeds, workers=workers, on_run=ran
                )
        else:
            result = finish(spec)
    except KeyboardInterrupt:
        console.print(
            f"\ninterrupted: the study is kept in {spec.storage}; the same command continues it",
            soft_wrap=True,
        )
        raise typer.Exit(130) from None
    finally:
        signal.signal(signal.SIGTERM, previous)
    t = result.tally
    console.print(
        f"{t.finished} trials: {t.complete} complete, {t.pruned} pruned, {t.failed} failed; "
        f"best in the search: trial {t.best_trial} with {_num(t.best)}",
        soft_wrap=True,
    )
    if result.rows:
        table = Table(
            "configuration",
            "search value",
            "search rank",
            "mean",
            "std",
            "95% interval",
            "rank",
            "seeds",
            title=f"re-evaluation over {seeds} fresh seeds ({steps:,} env steps each)",
        )
        for r in result.rows:
            table.add_row(
                r.label,
                _num(r.search_value),
                "-" if r.search_rank is None else str(r.search_rank),
                _num(r.stats.mean),
                _num(r.stats.std, 3),
                f"[{_num(r.stats.low)}, {_num(r.stats.high)}]",
                str(r.rank),
                str(r.stats.n),
            )
        print_table(table)
    c = result.chosen
    console.print(f"best.toml: {c['label']} ({c['source']})", soft_wrap=True)
    for name, path in result.files.items():
        console.print(f"  {name}: {path}", soft_wrap=True)


def plot_cmd(
    runs: Annotated[list[str], typer.Argument(help="Run directories (each with metrics.jsonl).")],
    metric: Annotated[
        list[str] | None,
        typer.Option(
            help="Metric to draw (repeat for more panels; default eval/return, else "
            "eval/score_vs_baselines, else train/episode_return)."
        ),
    ] = None,
    smooth: Annotated[int, typer.Option(help="Smoothing window in points (1: none).")] = 1,
    smoother: Annotated[str, typer.Option(help="rolling (mean) or ema.")] = "rolling",
    band: Annotated[
        str, typer.Option(help="Band across a group's runs: se (standard error), minmax, none.")
    ] = "se",
    x: Annotated[str, typer.Option(help="steps (env steps) or time (wall seconds).")] = "steps",
    group: Annotated[
        bool, typer.Option(help="Group runs of one configuration (config.toml but the seed).")
    ] = True,
    to: Annotated[str, typer.Option(help="PNG file to write.")] = "curves.png",
) -> None:
    """Draw learning curves of runs: smoothed, runs of one configuration as a mean with a band."""
    from arena.training import curves

    if smoother not in ("rolling", "ema"):
        raise typer.BadParameter(f"--smoother is rolling or ema, got {smoother!r}")
    if band not in ("se", "minmax", "none"):
        raise typer.BadParameter(f"--band is se, minmax or none, got {band!r}")
    if x not in ("steps", "time"):
        raise typer.BadParameter(f"--x is steps or time, got {x!r}")
    groups = curves.group_runs(runs) if group else {r: [r] for r in runs}
    metrics = metric or [curves.default_metric(runs)]
    drawn = curves.plot(
        groups,
        metrics,
        to,
        window=smooth,
        method=smoother,  # type: ignore[arg-type]
        band=band,  # type: ignore[arg-type]
        x=x,  # type: ignore[arg-type]
    )
    table = Table("metric", "group", "runs", "last x", "last mean", title=f"curves in {to}")
    for m, cs in drawn.items():
        for c in cs:
            table.add_row(m, c.label, str(c.runs), f"{c.x[-1]:,.0f}", _num(float(c.mean[-1])))
    print_table(table)
