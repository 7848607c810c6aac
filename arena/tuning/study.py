"""The search: an Optuna study in an RDB storage, and the worker loop that runs its trials.

- **Storage.** SQLite by default (``sqlite:///OUT/tune.db``, in WAL mode, with a 60 s busy
  timeout: several worker processes write to one file), any SQLAlchemy URL otherwise. The study
  is kept there, so a search that was stopped starts again where it was by running the same
  command (same ``--study``).
- **Trial count.** ``trials`` is the number of *finished* trials the study should hold: complete,
  pruned, or failed by an error of their own (a configuration that diverged). A worker starts a
  trial only while finished plus running trials fall short of it, and does so holding a file
  lock beside the SQLite file, so workers never overshoot; when only running trials are
  missing, it waits for them.
- **Killed trials.** Each running trial beats a heartbeat into the storage; one whose heartbeat
  stops for ``2 * heartbeat`` seconds (its process was killed) is failed and queued again with
  the same parameters (Optuna's `RetryHeartbeatStaleTrialCallback`), so it is neither lost nor
  counted twice. A trial stopped by Ctrl-C or SIGTERM is queued again at once.
- **Sampler.** TPE, seeded per trial by ``(seed, trial number)``: which worker asks, and whether
  the search was restarted in between, does not change the sequence of seeds; with the same
  history, the same suggestion. ``constant_liar`` keeps parallel workers from sampling the
  same point.
- **Pruner.** ``median`` (stop a trial whose evaluation is below the median of the complete
  trials' at the same step; not at its first evaluation, nor before 2 to 5 trials completed) or
  ``halving`` (successive halving, rungs at 1, 3, 9 ... evaluations), over the evaluations a
  trial's training makes anyway.
"""

from __future__ import annotations

import contextlib
import logging
import math
import sqlite3
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from arena.training.config import TrainConfig
from arena.tuning.objective import RunResult, TuneError, objective_metric, run_scored
from arena.tuning.space import SearchSpace, apply
from matches.series import game_seed

log = logging.getLogger(__name__)

Pruner = Literal["median", "halving", "none"]
#: A failed trial that counts as finished carries this user attribute (its error).
ERROR_ATTR = "error"
#: Trials that all failed by error before any finished otherwise: the setup is broken.
MAX_FIRST_ERRORS = 3


@dataclass(frozen=True)
class StudySpec:
    """Everything a worker process needs to run trials of one study (picklable)."""

    name: str
    storage: str
    base: TrainConfig  #: the control: the config every trial starts from (``steps`` per trial)
    space: SearchSpace
    trials: int  #: finished trials the study should hold
    out: str  #: trials run in OUT/trials/NNNN
    eval_every: int
    eval_episodes: int = 10
    panel: tuple[str, ...] = ()
    panel_games: int = 4
    pruner: Pruner = "median"
    seed: int = 0
    heartbeat: int = 10  #: seconds between a running trial's heartbeats
    collectors: int | None = None  #: collector processes per trial where the config says auto

    def trial_config(self, params: dict[str, Any], seed: int | None = None) -> TrainConfig:
        """The scored config of a trial (or, with `seed`, of a re-evaluation run)."""
        from arena.tuning.objective import scored

        cfg = apply(self.base, params)
        if seed is not None:
            cfg = apply(cfg, {"seed": seed})
        return scored(
            cfg,
            eval_every=self.eval_every,
            episodes=self.eval_episodes,
            panel=self.panel,
            panel_games=self.panel_games,
            collectors=self.collectors,
        )


# ---------------------------------------------------------------------------------- storage
def storage(url: str, heartbeat: int = 10) -> Any:
    """An Optuna `RDBStorage` with heartbeats and the retry of killed trials; SQLite files get
    WAL mode and a busy timeout."""
    import optuna

    engine: dict[str, Any] = {}
    path = sqlite_path(url)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.closing(sqlite3.connect(path, timeout=60)) as db:
            db.execute("PRAGMA journal_mode=WAL")  # readers do not block the writer
        engine = {"connect_args": {"timeout": 60}}
    with warnings.catch_warnings():  # heartbeats are "experimental" in Optuna
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.storages.RDBStorage(
            url,
            engine_kwargs=engine,
            heartbeat_interval=heartbeat,
            grace_period=2 * heartbeat,
            heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(
                max_retry=3
            ),
        )


def sqlite_path(url: str) -> Path | None:
    """The file of a ``sqlite:///PATH`` URL (None for other databases or in-memory SQLite)."""
    prefix = "sqlite:///"
    if not url.startswith(prefix) or url[len(prefix) :] in ("", ":memory:"):
        return None
    return Path(url[len(prefix) :])


@contextlib.contextmanager
def study_lock(url: str) -> Iterator[None]:
    """An exclusive lock across processes around counting and starting a trial (a file lock
    beside a SQLite file; other databases: none, and workers may overshoot by one each)."""
    path = sqlite_path(url)
    if path is None:
        yield
        return
    import fcntl

    with open(path.with_name(path.name + ".lock"), "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def open_study(spec: StudySpec, *, create: bool = False) -> tuple[Any, Any]:
    """``(study, storage)`` of the study `spec` names (created when `create`); `TuneError` if
    it exists for another agent, task or budget: trials compare only under the same ones."""
    import optuna

    store = storage(spec.storage, spec.heartbeat)
    made_for = {
        "algo": spec.base.algo,
        "gym_env": spec.base.gym_env,
        "steps": spec.base.steps,
        "objective": objective_metric(spec.base),
    }
    if create:
        study = optuna.create_study(
            study_name=spec.name, storage=store, direction="maximize", load_if_exists=True
        )
        held = study.user_attrs.get("made_for")
        if held is None:
            study.set_user_attr("made_for", made_for)
        elif held != made_for:
            raise TuneError(
                f"study {spec.name!r} in {spec.storage} was made for {held}, not {made_for}; "
                f"name another --study"
            )
        return study, store
    try:
        study = optuna.load_study(
            study_name=spec.name,
            storage=store,
            pruner=pruner(spec.pruner, spec.eval_every, spec.trials, spec.base.frames_per_batch),
        )
    except KeyError:
        raise TuneError(f"no study {spec.name!r} in {spec.storage}") from None
    return study, store


# ---------------------------------------------------------------------------------- counting
@dataclass(frozen=True)
class Tally:
    """Where a study stands."""

    complete: int
    pruned: int
    failed: int  #: failed by an error of their own (counted as finished)
    running: int
    best: float | None  #: best complete value so far
    best_trial: int | None

    @property
    def finished(self) -> int:
        return self.complete + self.pruned + self.failed


def tally(study: Any) -> Tally:
    """Count a study's trials (see the module docstring for what counts as finished)."""
    from optuna.trial import TrialState

    complete = pruned = failed = running = 0
    best, best_trial = None, None
    for t in study.get_trials(deepcopy=False):
        if t.state == TrialState.COMPLETE:
            complete += 1
            if t.value is not None and (best is None or t.value > best):
                best, best_trial = t.value, t.number
        elif t.state == TrialState.PRUNED:
            pruned += 1
        elif t.state == TrialState.FAIL and ERROR_ATTR in t.user_attrs:
            failed += 1
        elif t.state == TrialState.RUNNING:
            running += 1
    return Tally(complete, pruned, failed, running, best, best_trial)


def sampler(seed: int, number: int, trials: int) -> Any:
    """The TPE sampler for trial `number`: seeded by (seed, number); the first third of the
    trials (2 to 10) sample at random."""
    import optuna

    return optuna.samplers.TPESampler(
        seed=game_seed(seed, number),
        n_startup_trials=max(2, min(10, trials // 3)),
        constant_liar=True,
    )


def pruner(kind: Pruner, eval_every: int, trials: int, batch: int = 1) -> Any:
    """The pruner `kind` over evaluations every `eval_every` env steps of batches of `batch`:
    the median rule waits for 2 to 5 complete trials and never prunes at a first evaluation
    (which falls before ``2 * max(eval_every, batch)``)."""
    import optuna

    if kind == "median":
        return optuna.pruners.MedianPruner(
            n_startup_trials=min(5, max(2, trials // 4)),
            n_warmup_steps=2 * max(eval_every, batch),
        )
    if kind == "halving":
        return optuna.pruners.SuccessiveHalvingPruner(min_resource=eval_every, reduction_factor=3)
    if kind == "none":
        return optuna.pruners.NopPruner()
    raise TuneError(f"pruner is median, halving or none, got {kind!r}")


# ---------------------------------------------------------------------------------- workers
class _Heartbeat:
    """Records a running trial's heartbeat every `interval` seconds from a thread."""

    def __init__(self, store: Any, trial_id: int, interval: int):
        self.store, self.trial_id, self.interval = store, trial_id, interval
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._beat, daemon=True, name="trial-heartbeat")

    def _beat(self) -> None:
        while True:
            try:
                self.store.record_heartbeat(self.trial_id)
            except Exception as exc:  # a busy database: the next beat tries again
                log.warning("heartbeat of trial %d not recorded: %s", self.trial_id, exc)
            if self.stop.wait(self.interval):
                return

    def __enter__(self) -> _Heartbeat:
        self.thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop.set()
        self.thread.join()


def run_worker(
    spec: StudySpec,
    *,
    on_trial: Callable[[int], None] | None = None,
    progress: Callable[[int, dict[str, float]], None] | None = None,
) -> int:
    """Run trials of the study until it holds ``spec.trials`` finished ones; return how many
    this worker ran. ``on_trial(number)`` hears of each trial this worker finishes,
    ``progress(number, metrics)`` of each batch it trains."""
    import optuna

    study, store = open_study(spec)
    study_id = store.get_study_id_from_name(spec.name)
    ran = 0
    while True:
        with study_lock(spec.storage):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                optuna.storages.fail_stale_trials(study)  # killed ones: failed, queued again
            now = tally(study)
            if now.finished >= spec.trials:
                return ran
            if now.failed >= MAX_FIRST_ERRORS and not (now.complete or now.pruned):
                raise TuneError(
                    f"the first {now.failed} trials of study {spec.name!r} all failed; "
                    f"the last: {_last_error(study)}"
                )
            trial = None
            if now.finished + now.running < spec.trials:
                number = len(study.get_trials(deepcopy=False))
                study.sampler = sampler(spec.seed, number, spec.trials)
                with warnings.catch_warnings():  # ("heartbeats are for Study.optimize": the
                    warnings.simplefilter("ignore", UserWarning)  # loop beats them itself)
                    trial = study.ask()
                # A first heartbeat at once: a running trial without one is never found stale.
                trial_id = store.get_trial_id_from_study_id_trial_number(study_id, trial.number)
                store.record_heartbeat(trial_id)
        if trial is None:  # the missing trials are running (or their process is dead)
            time.sleep(min(spec.heartbeat, 5))
            continue
        with _Heartbeat(store, trial_id, spec.heartbeat):
            _run_trial(spec, study, trial, progress)
        ran += 1
        if on_trial:
            on_trial(trial.number)


def _run_trial(spec: StudySpec, study: Any, trial: Any, progress: Callable | None) -> None:
    import optuna
    from optuna.trial import TrialState

    run_dir = Path(spec.out) / "trials" / f"{trial.number:04d}"
    trial.set_user_attr("run_dir", str(run_dir))

    def report(steps: int, value: float) -> bool:
        trial.report(value, steps)
        return trial.should_prune()

    try:
        params = spec.space.suggest(trial)
        cfg = spec.trial_config(params)
        result: RunResult = run_scored(
            cfg, run_dir, report, (lambda m: progress(trial.number, m)) if progress else None
        )
    except KeyboardInterrupt:  # stopped, not bad: queue it again for the next start
        frozen = study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
        optuna.storages.RetryHeartbeatStaleTrialCallback()(study, frozen)
        raise
    except Exception as exc:  # this configuration's own failure (diverged, invalid, ...)
        log.warning("trial %d failed: %s", trial.number, exc, exc_info=True)
        trial.set_user_attr(ERROR_ATTR, f"{type(exc).__name__}: {exc}")
        study.tell(trial, state=TrialState.FAIL)
        return
    trial.set_user_attr("steps", result.steps)
    if result.pruned:
        study.tell(trial, state=TrialState.PRUNED)
    elif math.isfinite(result.value):
        study.tell(trial, result.value)
    else:
        trial.set_user_attr(ERROR_ATTR, f"score {result.value}")
        study.tell(trial, state=TrialState.FAIL)


def _last_error(study: Any) -> str:
    errors = [t.user_attrs[ERROR_ATTR] for t in study.get_trials() if ERROR_ATTR in t.user_attrs]
    return errors[-1] if errors else "?"


def worker_main(spec: StudySpec) -> int:
    """The entry point of a worker process: one torch thread, quiet Optuna, then `run_worker`."""
    import signal

    import optuna
    import torch

    torch.set_num_threads(1)  # K workers on K cores: a thread each
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    signal.signal(signal.SIGTERM, _interrupt)  # stop like Ctrl-C: the trial is queued again
    try:
        return run_worker(spec)
    except KeyboardInterrupt:
        return 0


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt
