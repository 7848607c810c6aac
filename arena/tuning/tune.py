"""`arena tune`: search, re-evaluate, report (what the command runs, as library functions).

    spec = make_spec(base, TuneOptions(study="sac-pendulum", trials=20, reevaluate=3))
    search(spec, workers=2)        # the study's trials, in 2 worker processes
    result = finish(spec, reevaluate=3, seeds=5)   # re-evaluation, best.toml, summary, PNGs

`base` is the train config every trial starts from (``steps`` is the budget of one trial) and
the control the re-evaluation compares against: the agent's defaults with whatever the user set.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.errors import ConfigError
from agents.registry import factory
from arena.training.config import TrainConfig
from arena.tuning import report
from arena.tuning.objective import DEFAULT_PANEL, TuneError, default_eval_every
from arena.tuning.reevaluation import Row, candidates, reevaluate
from arena.tuning.space import SearchSpace
from arena.tuning.study import (
    Pruner,
    StudySpec,
    Tally,
    open_study,
    pruner,
    run_worker,
    tally,
    worker_main,
)


@dataclass(frozen=True)
class TuneOptions:
    """The options of `arena tune` (the trials' train config is the separate ``base``)."""

    study: str = "study"  #: the study's name in its storage
    trials: int = 20  #: finished trials the study should hold (all workers and restarts)
    storage: str | None = None  #: Optuna RDB URL (default: sqlite:///OUT/tune.db)
    out: str | None = None  #: output folder (default: tune/STUDY)
    workers: int = 1  #: worker processes sharing the study (1: in this process)
    pruner: Pruner = "median"  #: median, halving (successive halving) or none
    eval_every: int = 0  #: env steps between a trial's evaluations (0: a fifth of its steps)
    eval_episodes: int = 10  #: Gymnasium tasks: greedy episodes per evaluation
    #: swordfight: the fixed opponents a trial is scored against
    panel: tuple[str, ...] = DEFAULT_PANEL
    panel_games: int = 4  #: swordfight: games per panel opponent and evaluation
    reevaluate: int = 0  #: the top K trials re-evaluated (0: none)
    seeds: int = 5  #: fresh seeds per re-evaluated configuration
    seed: int = 0  #: the trials' training seed and the sampler's
    heartbeat: int = 10  #: seconds between a running trial's heartbeats
    space: str | None = None  #: a TOML file of ranges over the agent's (see arena.tuning.space)


def make_spec(base: TrainConfig, opts: TuneOptions) -> StudySpec:
    """Check the options against the agent and the task; `ConfigError` / `TuneError` say why."""
    cls = factory(base.algo)
    if cls.kind not in ("on-policy", "off-policy"):
        raise ConfigError(
            f"agent {base.algo!r} is {cls.kind!r}: arena tune trains online agents only"
        )
    if base.dataset:
        raise ConfigError("arena tune trains online: no --dataset")
    for name, value, least in (
        ("trials", opts.trials, 1),
        ("workers", opts.workers, 1),
        ("seeds", opts.seeds, 1),
        ("heartbeat", opts.heartbeat, 1),
        ("reevaluate", opts.reevaluate, 0),
        ("eval_every", opts.eval_every, 0),
        ("eval_episodes", opts.eval_episodes, 1),
        ("panel_games", opts.panel_games, 1),
    ):
        if value < least:
            raise ConfigError(f"{name.replace('_', '-')} must be >= {least}, got {value}")
    if base.gym_env:  # an unknown id fails here, not in every trial
        from agents.training import make_gym_env

        try:
            make_gym_env(base.gym_env, num_envs=1).close()
        except Exception as exc:
            raise ConfigError(f"--env gym:{base.gym_env}: {exc}") from None
    else:
        if not opts.panel:
            raise ConfigError("the swordfight objective needs a panel of opponents")
        from arena.zoo import resolve

        for ref in opts.panel:  # an unknown zoo:NAME fails here, not in a trial
            resolve(ref)
    pruner(opts.pruner, 1, opts.trials)  # an unknown kind fails here
    space = SearchSpace.for_agent(base.algo, opts.space)
    space.check(base)
    out = opts.out or f"tune/{opts.study}"
    return StudySpec(
        name=opts.study,
        storage=opts.storage or f"sqlite:///{Path(out) / 'tune.db'}",
        base=base,
        space=space,
        trials=opts.trials,
        out=out,
        eval_every=opts.eval_every or default_eval_every(base.steps),
        eval_episodes=opts.eval_episodes,
        panel=tuple(opts.panel) if not base.gym_env else (),
        panel_games=opts.panel_games,
        pruner=opts.pruner,
        seed=opts.seed,
        heartbeat=opts.heartbeat,
        # K trials at once: no collector processes of their own (one core each)
        collectors=0 if opts.workers > 1 else None,
    )


def search(
    spec: StudySpec,
    *,
    workers: int = 1,
    on_tally: Callable[[Tally], None] | None = None,
    progress: Callable[[int, dict[str, float]], None] | None = None,
    poll_s: float = 1.0,
    ray: bool = False,
) -> Tally:
    """Run the study's trials until it holds ``spec.trials`` finished ones: in this process
    (``workers == 1``; the caller sets its torch threads) or in `workers` spawned processes of
    one torch thread each. ``on_tally`` hears where the study stands after each trial (or every
    `poll_s` seconds with workers); ``progress(trial, metrics)`` of each batch (in-process only).
    Ctrl-C or SIGTERM stops every worker; their running trials are queued again.

    ``ray``: the `workers` are Ray tasks (`matches.distributed.RayExecutor`, on the cluster this
    process is connected to), each taking trials from the study's storage until it is full, as
    a worker process does; a task whose worker dies is run again by Ray, and the study queues
    its trial again once its heartbeat stops. On several nodes the storage must reach them all
    (an RDB URL, or a SQLite file on a shared filesystem) and so must ``spec.out``."""
    study, _ = open_study(spec, create=True)
    Path(spec.out).mkdir(parents=True, exist_ok=True)
    if on_tally:
        on_tally(tally(study))
    if ray:
        return _search_on_ray(spec, study, workers, on_tally, poll_s)
    if workers <= 1:

        def finished(number: int) -> None:
            if on_tally:
                on_tally(tally(study))

        run_worker(spec, on_trial=finished, progress=progress)
        return tally(study)
    ctx = multiprocessing.get_context("spawn")  # no fork of a process holding torch threads
    procs = [
        ctx.Process(target=worker_main, args=(spec,), name=f"tune-{i}") for i in range(workers)
    ]
    for p in procs:
        p.start()
    try:
        while any(p.is_alive() for p in procs):
            time.sleep(poll_s)
            if on_tally:
                on_tally(tally(study))
    except BaseException:  # Ctrl-C: a terminal sends SIGINT to the workers too; SIGTERM here
        for p in procs:
            if p.is_alive():
                p.terminate()  # SIGTERM: the worker stops like Ctrl-C
        for p in procs:
            p.join()
        raise
    failed = [p for p in procs if p.exitcode != 0]
    if failed:
        raise TuneError(
            f"{len(failed)} of {workers} tune workers failed (exit codes "
            f"{[p.exitcode for p in failed]}); their errors are above"
        )
    now = tally(study)
    if on_tally:
        on_tally(now)
    return now


def _search_on_ray(spec, study, workers, on_tally, poll_s) -> Tally:
    from concurrent.futures import wait

    from matches.distributed import RayExecutor

    # A task's working folder is not this one: paths absolute. One CPU a trial: no collector
    # processes of its own inside a task.
    storage = spec.storage
    if storage.startswith("sqlite:///") and not storage.startswith("sqlite:////"):
        storage = f"sqlite:///{Path(storage.removeprefix('sqlite:///')).resolve()}"
    spec = dataclasses.replace(
        spec, storage=storage, out=str(Path(spec.out).resolve()), collectors=0
    )
    executor = RayExecutor()
    futures = [executor.submit(ray_worker_main, spec) for _ in range(max(1, workers))]
    try:
        while not all(f.done() for f in futures):
            wait(futures, timeout=poll_s)
            if on_tally:
                on_tally(tally(study))
    except BaseException:  # Ctrl-C: cancelling a task interrupts it; its trial is queued again
        executor.shutdown(wait=True, cancel_futures=True)
        raise
    errors = [f.exception() for f in futures if f.exception() is not None]
    if errors:
        raise TuneError(
            f"{len(errors)} of {len(futures)} tune tasks on Ray failed: {errors[0]}"
        ) from errors[0]
    now = tally(study)
    if on_tally:
        on_tally(now)
    return now


def ray_worker_main(spec: StudySpec) -> int:
    """What a Ray task of `search` runs: quiet Optuna, then `run_worker` (the task runs with
    one torch thread; Ray's worker keeps its own signal handlers)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return run_worker(spec)


@dataclass(frozen=True)
class TuneResult:
    """What `finish` wrote and found."""

    tally: Tally
    rows: list[Row]
    chosen: dict[str, Any]
    files: dict[str, str] = field(default_factory=dict)


def finish(
    spec: StudySpec,
    *,
    reevaluate_top: int = 0,
    seeds: int = 5,
    workers: int = 1,
    on_run: Callable[[str, int, float], None] | None = None,
) -> TuneResult:
    """Re-evaluate the control and the `reevaluate_top` best trials over `seeds` fresh seeds
    (if asked), then write best.toml, summary.json and the PNGs (`arena.tuning.report`)."""
    study, _ = open_study(spec)
    now = tally(study)
    if now.complete == 0:
        raise TuneError(f"study {spec.name!r} has no complete trial (all pruned or failed)")
    rows: list[Row] = []
    if reevaluate_top:
        cands = candidates(study, spec.space, reevaluate_top)
        rows = reevaluate(spec, cands, seeds, workers=workers, on_run=on_run)
    out = Path(spec.out)
    chosen = report.choose(study, spec, rows)
    files = {
        "best": str(report.write_best(spec, chosen, out)),
        "summary": str(report.write_summary(study, spec, rows, chosen, out)),
    }
    for path in report.write_plots(study, spec, rows, out):
        files[path.stem] = str(path)
    return TuneResult(now, rows, chosen, files)
