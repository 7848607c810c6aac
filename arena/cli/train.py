"""`arena agents`, `arena zoo`, `arena train`, `arena eval`: thin typer commands over
`arena.training` and `arena.zoo`."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

import arena.zoo as zoo
from arena.cli.common import (
    ProgressBar,
    console,
    decode_options,
    games_bar,
    print_table,
    ray_runner,
    sigterm_as_ctrl_c,
)


def agents_cmd() -> None:
    """List the registered agents (built-in and plugins) with a one-line description each, and
    the zoo's champions (play them as zoo:NAME)."""
    import agents

    table = Table("name", "description")
    for name, description in agents.describe().items():
        table.add_row(name, description)
    for c in zoo.champions():  # trained champions shipped with arena (`arena zoo`)
        table.add_row(c.ref, f"{c.algorithm} champion from the zoo; {c.headline()}")
    print_table(table)


def zoo_cmd(
    json_: Annotated[
        bool, typer.Option("--json", help="Print the manifest's entries as JSON.")
    ] = False,
) -> None:
    """List the zoo's champions: trained agents shipped with arena, played as zoo:NAME."""
    champions = zoo.champions()
    if json_:
        typer.echo(json.dumps([c.to_dict() for c in champions], indent=1))
        return
    if not champions:
        console.print(f"the zoo ({zoo.folder()}) is empty; benchmarks/build_zoo.py builds it")
        return
    table = Table(
        "name",
        "algorithm",
        "env steps",
        "CPU h",
        "figures",
        "commit",
        title=f"zoo ({zoo.folder()})",
    )
    for c in champions:
        table.add_row(
            c.ref,
            c.algorithm,
            f"{c.env_steps:,}",
            f"{c.cpu_seconds / 3600:.1f}",
            c.headline(),
            c.commit[:10],
        )
    print_table(table)


def train_cmd(
    algo: Annotated[
        str | None,
        typer.Argument(
            help="Agent to train (see `arena agents`); needed to start a run, not with --resume "
            "(nor with a --config that names one).",
        ),
    ] = None,
    steps: Annotated[int | None, typer.Option(help="Total env steps to train for.")] = None,
    num_envs: Annotated[int | None, typer.Option(help="Matches stepped together.")] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            help="Collector processes stepping the matches while the learner updates "
            "(0: in the learner's process; default: 1 on 2+ cores)."
        ),
    ] = None,
    out: Annotated[str | None, typer.Option(help="Run directory (default runs/ALGO).")] = None,
    seed: Annotated[int | None, typer.Option(help="Random seed.")] = None,
    config: Annotated[str | None, typer.Option(help="TOML config file.")] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override a config key: key=value (repeatable)."),
    ] = None,
    opponent: Annotated[
        str | None,
        typer.Option(
            help="Fixed opponent (agent name, checkpoint or zoo:NAME) instead of the pool."
        ),
    ] = None,
    device: Annotated[str | None, typer.Option(help="auto, cpu or cuda.")] = None,
    resume: Annotated[str | None, typer.Option(help="Continue the run in this directory.")] = None,
    env: Annotated[
        str | None, typer.Option(help="gym:ENV_ID trains on a single-agent Gymnasium task instead.")
    ] = None,
    dataset: Annotated[
        str | None, typer.Option(help="Trajectory dataset (offline agents: dt).")
    ] = None,
    ray: Annotated[
        str | None,
        typer.Option(
            "--ray",
            metavar="ADDRESS",
            help="Collect with --workers Ray actors and play evaluation games as Ray tasks: "
            "local (a Ray started here), auto or HOST:PORT; the learner stays here. On several "
            "nodes the run directory must be on a filesystem they all share.",
        ),
    ] = None,
) -> None:
    """Train an agent by self-play on the swordfight env (or on a Gymnasium task with --env).

    `arena train ALGO` starts a run in runs/ALGO (or --out); `arena train --resume RUN_DIR`
    continues one. A run is evaluated every eval.every env steps and once at its end.
    """
    from agents.errors import ArenaError
    from arena.training.config import load_config, resume_config
    from arena.training.rundir import TrainError
    from arena.training.trainer import Trainer

    overrides = list(set_ or [])
    try:
        if resume:
            for key, value in (("steps", steps), ("device", device)):
                if value is not None:
                    overrides.append(
                        f"{key}={value!r}" if isinstance(value, str) else f"{key}={value}"
                    )
            cfg = resume_config(resume, overrides)
            run_dir = resume
        else:
            if algo is None and config is None:
                raise TrainError(
                    "name an agent to train, e.g. `arena train ppo` (see `arena agents`)"
                )
            gym_env = None
            if env is not None:
                if not env.startswith("gym:"):
                    raise TrainError(f"--env expects gym:ENV_ID, got {env!r}")
                gym_env = env[4:]
            cfg = load_config(
                algo,
                config,
                overrides,
                steps=steps,
                num_envs=num_envs,
                workers=workers,
                seed=seed,
                device=device,
                opponent=opponent,
                gym_env=gym_env,
                dataset=dataset,
            )
            run_dir = out or f"runs/{cfg.algo}"
        # an unknown zoo:NAME fails here
        for ref in (cfg.opponent, *cfg.pool.league, *cfg.eval.baselines):
            if ref:
                zoo.resolve(ref)
        with contextlib.ExitStack() as stack:
            resources = runner = None
            if ray is not None:
                resources, runner = stack.enter_context(_ray_for_training(ray, cfg.workers))
            trainer = Trainer(cfg, run_dir, resume=bool(resume), ray=resources, runner=runner)
            _fit(trainer, cfg)
    except ArenaError as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}", soft_wrap=True)
        raise typer.Exit(2) from None


@contextlib.contextmanager
def _ray_for_training(address: str, workers: int) -> Iterator[tuple[dict[str, Any], Any]]:
    """Connect to Ray for `arena train --ray`; yield the Ray resources of each remote collector
    and the evaluation games' runner. A collector holds its CPU for the whole run, and the
    evaluation games need one too: on a cluster with fewer than ``workers + 1`` CPUs (a local
    Ray on a small machine) each collector reserves a share of one, ``(CPUs - 1) / workers``
    (the collectors mostly wait while the learner updates; the cores are shared either way)."""
    from agents.errors import ConfigError
    from agents.training import RAY_COLLECTOR_RESOURCES
    from matches.distributed import cluster_cpus

    if workers < 1:
        raise ConfigError("--ray collects with remote workers: pass --workers 1 or more")
    with ray_runner(address) as runner:
        cpus = cluster_cpus()
        if cpus < 2:
            raise ConfigError(f"the Ray cluster at {address} has 1 CPU; --ray training needs 2")
        share = min(1.0, (cpus - 1) / workers)
        runner.workers = max(1, round(cpus - share * workers))  # evaluation games at once
        yield {**RAY_COLLECTOR_RESOURCES, "num_cpus": share}, runner


def _fit(trainer: Any, cfg: Any) -> None:
    """`Trainer.fit` under a progress bar; Ctrl-C or `kill PID` saves a checkpoint first."""
    from rich.progress import BarColumn, TextColumn, TimeRemainingColumn

    from agents.errors import ArenaError

    columns = [
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
        TextColumn("{task.fields[stats]}"),
        TimeRemainingColumn(),
    ]
    with ProgressBar(*columns) as bar:
        task = bar.add_task(
            f"train {cfg.algo}", total=cfg.steps, completed=trainer.progress_steps, stats=""
        )
        online: list[Any] = [None]  # the fine-tuning task, once it starts

        def progress(m: dict[str, float]) -> None:
            parts = [f"{m['time/fps']:.0f} steps/s"] if "time/fps" in m else []  # (not evals)
            for key, label in (
                ("train/episode_return", "return"),
                ("selfplay/win_rate", "win"),
                ("elo/learner", "elo"),
                ("loss/action", "loss"),
            ):
                v = m.get(key)
                if v is not None and v == v:
                    parts.append(f"{label} {v:.2f}" if label != "elo" else f"elo {v:.0f}")
            if "online/steps" in m:  # an offline agent's self-play fine-tuning
                if online[0] is None:
                    bar.update(task, completed=cfg.steps)
                    online[0] = bar.add_task(
                        f"fine-tune {cfg.algo} by self-play", total=cfg.online_steps, stats=""
                    )
                bar.update(online[0], completed=m["online/steps"], stats="  ".join(parts))
            else:
                bar.update(task, completed=m.get("steps", 0), stats="  ".join(parts))

        # `kill PID` (SIGTERM) stops a run like Ctrl-C: a checkpoint first, then exit 130.
        try:
            with sigterm_as_ctrl_c():
                summary = trainer.fit(progress)
        except KeyboardInterrupt:
            console.print(
                f"\ninterrupted: checkpoint saved to {trainer.run.latest}", soft_wrap=True
            )
            raise typer.Exit(130) from None
        except ArenaError as exc:
            console.print(f"[red]error:[/red] {escape(str(exc))}", soft_wrap=True)
            raise typer.Exit(1) from None
    done = f"{summary['steps']:,} steps"
    if trainer.agent.kind == "offline":
        done = f"{trainer.progress_steps:,} updates"
        if trainer.trainer_state.get("online_steps"):
            done += f" and {trainer.trainer_state['online_steps']:,} env steps of self-play"
    console.print(
        f"trained {summary['algo']} for {done}; checkpoint {summary['checkpoint']}",
        soft_wrap=True,  # a path to copy, whole
    )


def eval_cmd(
    checkpoint: Annotated[str, typer.Argument(help="Checkpoint (or zoo:NAME) to evaluate.")],
    env: Annotated[
        str | None, typer.Option(help="gym:ENV_ID: mean return on a Gymnasium task.")
    ] = None,
    opponent: Annotated[
        str | None,
        typer.Option(
            help="Swordfight opponent: agent name, checkpoint or zoo:NAME (default: random)."
        ),
    ] = None,
    episodes: Annotated[
        int | None, typer.Option(help="Episodes (games) to play (default: 10).")
    ] = None,
    max_steps: Annotated[
        int | None, typer.Option(help="Swordfight: env steps per game (default: 1000).")
    ] = None,
    seed: Annotated[int | None, typer.Option(help="Random seed (default: 0).")] = None,
    explore: Annotated[
        bool | None,
        typer.Option(help="Swordfight: sample actions as in training (default: greedy)."),
    ] = None,
    config_file: Annotated[
        str | None,
        typer.Option(
            "--config", help="TOML file of eval options; swordfight ones in its env_config table."
        ),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override: key=value, e.g. env_config.start_distance=2.5."),
    ] = None,
    json_: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Evaluate a checkpoint: mean return on a Gymnasium task, or games against an opponent."""
    import dataclasses
    import json

    from arena.training.evaluation import EvalOptions, evaluate_checkpoint
    from matches.series import one_torch_thread

    flags = {
        "env": env,
        "opponent": opponent,
        "episodes": episodes,
        "max_steps": max_steps,
        "seed": seed,
        "explore": explore,
    }
    options = decode_options(EvalOptions, {}, config_file, set_, flags)
    # One game at a time, one observation per call: torch's default of a thread per core makes
    # each small policy call several times slower (9.7 ms against 1.5 ms per act here).
    with one_torch_thread():
        if json_:  # JSON alone on stdout
            report = evaluate_checkpoint(checkpoint, **dataclasses.asdict(options))
        else:
            with games_bar() as bar:
                task = bar.add_task("", total=None)
                tally = {"won": 0, "drawn": 0, "lost": 0}

                def progress(done: int, total: int, result) -> None:
                    if result is not None:
                        key = {None: "drawn", "learner": "won"}.get(result.winner, "lost")
                        tally[key] += 1
                    # (a Gymnasium task plays episodes, not games: no tally)
                    text = ", ".join(f"{k} {v}" for k, v in tally.items()) if done else ""
                    bar.update(task, completed=done, total=total, description=text)

                report = evaluate_checkpoint(
                    checkpoint, **dataclasses.asdict(options), progress=progress
                )
    if json_:
        print(json.dumps(report))
        return
    table = Table("metric", "value", title=f"eval {checkpoint}")
    for k, v in report.items():
        table.add_row(k, f"{v:.3f}" if isinstance(v, float) else str(v))
    print_table(table)
