"""`arena tune`: search, re-evaluate, report (what the command runs, as library functions).

    spec = make_spec(base, TuneOptions(study="sac-pendulum", trials=20, reevaluate=3))
    search(spec, workers=2)        # the study's trials, in 2 worker processes
    result = finish(spec, reevaluate=3, seeds=5)   # re-evaluation, best.toml, summary, PNGs

`base` is the train config every trial starts from (``steps`` is the budget of one trial) and
the control the re-evaluation compares against: the agent's defaults with whatever the user set.
"""

from __future__ import annotations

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
) -> Tally:
    """Run the study's trials until it holds ``spec.trials`` finished ones: in this process
    (``workers == 1``; the caller sets its torch threads) or in `workers` spawned processes of
    one torch thread each. ``on_tally`` hears where the study stands after each trial (or every
    `poll_s` seconds with workers); ``progress(trial, metrics)`` of each batch (in-process only).
    Ctrl-C or SIGTERM stops every worker; their running trials are queued again."""
    study, _ = open_study(spec, create=True)
    Path(spec.out).mkdir(parents=True, exist_ok=True)
    if on_tally:
        on_tally(tally(study))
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
