"""Tournaments: brackets of match jobs, played in worker processes, applied in schedule order.

A tournament is a `TournamentConfig` (entrants, env, format, games per pairing, seed, paths).
`run_tournament` validates everything before the first match (entrants, checkpoints against the
env's spaces, duplicate names, the database and the recording folder: one error listing every
problem), then walks the bracket round by round:

1. the bracket (`leaderboard.brackets`) gives the round's pairings from the results so far;
2. each pairing becomes ``games`` `MatchJob`s (colours alternate, each game on its own seed,
   `matches.series`) with schedule indices that depend only on the bracket, never on timing;
3. a `MatchRunner` plays them in worker processes and hands results back in schedule order;
4. each result is written to the store (`leaderboard.store`), with both fighters' hits, blocks
   and falls, in one transaction together with its Elo update, so a tournament killed at any
   point holds a prefix of whole matches.

Resume (``resume=True``) replays the bracket from the stored results and skips every schedule
index already in the store, so no match is lost or counted twice; the Elo ratings continue from
the stored ones.

Recording: ``record="all"`` writes every game's .rrd to ``record_dir``/<tournament>; ``"finals"``
only the games of a bracket's final round. A game is written as
``pending-<schedule index>_<red>_vs_<blue>.rrd`` and, once stored, renamed
``match-<id>_<red>_vs_<blue>.rrd`` after its match id, the id ``arena replay`` takes; the match
row keeps that path (relative to the database's folder, see `leaderboard.store`). A recording
that cannot be written (too little free space, checked before each one, or a write error) fails
alone: a warning names the game and why, and the game is stored and rated without a recording,
since its result stands without a replay and stopping would throw the rest of the tournament
away. A disk too full for the store itself stops the tournament with the store's error.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import multiprocessing as mp
import os
import select
import signal
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.errors import ArenaError
from leaderboard.brackets import Bracket, DoubleElimination, RoundRobin, SingleElimination, Swiss
from leaderboard.errors import ConflictError
from matches.match import (
    Entrant,
    EnvSpec,
    MatchJob,
    MatchResult,
    load_policy,
    pairing_jobs,
    run_job,
)
from matches.series import game_seed, one_torch_thread

log = logging.getLogger(__name__)


def _worker_init(owner_pid: int | None = None) -> None:
    # One thread per worker: workers are the parallelism, and torch's default of one thread per
    # core would oversubscribe (N workers x N threads). Ctrl-C is handled by the parent, which
    # shuts the pool down; a worker dying of KeyboardInterrupt would only add tracebacks.
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if owner_pid is not None:
        watch = threading.Thread(
            target=_exit_with, args=(owner_pid,), name="arena-owner-watch", daemon=True
        )
        watch.start()
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _exit_with(pid: int) -> None:
    """Exit this worker as soon as process `pid` (the one that owns the pool) is gone.

    A SIGKILLed tournament cannot shut its pool down, and its workers would wait for jobs
    forever (holding the fork server and the resource tracker alive with them). The watch is
    here, not ``PR_SET_PDEATHSIG``: a worker's parent is the fork server, not the tournament.
    A pidfd becomes readable when the process exits; without one, poll."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:  # gone already
        os._exit(1)
    except (AttributeError, OSError):  # no pidfd here (not Linux, old kernel): poll
        fd = None
    if fd is not None:
        select.select([fd], [], [])
    else:
        while _alive(pid):
            time.sleep(0.5)
    os._exit(1)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process under that pid: ours is gone
        return False
    return True


def run_job_shipped(job: MatchJob) -> tuple[MatchResult, bytes | None]:
    """`run_job` for a worker that may be on another machine: the game's recording is written
    to a temp file there and comes back as bytes with the result (`land_recording` writes them
    at the job's ``record_path`` on the driver), so the driver's record dir need not be shared
    with the workers. Trajectories (``keep_episodes``) come back in the result as always."""
    if job.record_path is None:
        return run_job(job), None
    with tempfile.TemporaryDirectory(prefix="arena-recording-") as tmp:
        local = dataclasses.replace(job, record_path=str(Path(tmp) / Path(job.record_path).name))
        result = run_job(local)
        data = Path(result.recording).read_bytes() if result.recording else None
    return dataclasses.replace(result, recording=None), data


def land_recording(job: MatchJob, result: MatchResult, data: bytes | None) -> MatchResult:
    """Write a shipped recording (`run_job_shipped`) at ``job.record_path``, as the recorder
    would (room checked first, whole or not at all); a write that fails leaves the game without
    its recording, with the reason in ``recording_error``, as a worker's failed write does."""
    if data is None:
        return result
    from matches.recorder import _write_file

    try:
        _write_file(Path(job.record_path), data)
    except OSError as exc:
        failed = f"{exc.filename or job.record_path}: {exc.strerror or exc}"
        log.warning("game %d (%s vs %s) not recorded: %s", job.index, result.a, result.b, failed)
        return dataclasses.replace(result, recording_error=failed)
    return dataclasses.replace(result, recording=job.record_path)


class MatchRunner:
    """Runs `MatchJob`s and hands back their results in schedule order.

    ``workers`` > 1 (or ``in_process=False``) uses a `ProcessPoolExecutor` with the forkserver
    start method (spawn where there is none): jobs are pure and picklable, so any executor with
    ``submit`` works, e.g. Ray tasks (`matches.distributed.RayExecutor`; ``workers`` is then the
    look-ahead, the cluster's CPUs). ``workers=1`` plays in this process, with one torch thread
    as a worker would (`one_torch_thread`). ``ship_recordings``: the executor's workers may be
    on other machines, so recordings come back as bytes and are written here
    (`run_job_shipped`).
    """

    def __init__(
        self, workers: int = 1, *, executor: Executor | None = None, ship_recordings: bool = False
    ):
        self.workers = max(1, int(workers))
        self.ship_recordings = ship_recordings
        self._own = executor is None and self.workers > 1
        if executor is None and self.workers > 1:
            method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
            ctx = mp.get_context(method)
            if method == "forkserver":
                # Import the heavy modules once in the fork server, not in every worker.
                ctx.set_forkserver_preload(["matches.match", "agents"])
            executor = ProcessPoolExecutor(
                self.workers, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),)
            )
        self.executor = executor

    def run(self, jobs: Iterable[MatchJob]) -> Iterator[MatchResult]:
        """Yield each job's result in the order of `jobs`, as soon as all before it are done."""
        jobs = list(jobs)
        if self.executor is None:
            for job in jobs:
                with one_torch_thread():
                    result = run_job(job)
                yield result
            return
        window = 4 * self.workers  # bounded look-ahead keeps memory flat on long schedules
        pending: dict[int, Future] = {}
        done: dict[int, MatchResult] = {}
        nxt = submitted = 0
        try:
            while nxt < len(jobs):
                while submitted < len(jobs) and submitted - nxt < window:
                    fn = run_job_shipped if self.ship_recordings else run_job
                    pending[submitted] = self.executor.submit(fn, jobs[submitted])
                    submitted += 1
                if nxt not in done:
                    wait(list(pending.values()), return_when=FIRST_COMPLETED)
                for i in [i for i, f in pending.items() if f.done()]:
                    result = pending.pop(i).result()
                    if self.ship_recordings:
                        result = land_recording(jobs[i], *result)
                    done[i] = result
                while nxt in done:
                    yield done.pop(nxt)
                    nxt += 1
        finally:
            for f in pending.values():
                f.cancel()

    def close(self) -> None:
        """Shut the pool down, letting running jobs finish."""
        if self._own and self.executor is not None:
            self.executor.shutdown(wait=True, cancel_futures=True)
            self.executor = None

    def abort(self) -> None:
        """Stop now (Ctrl-C, SIGTERM): drop queued jobs and terminate the workers, whose running
        games are lost (none of them was stored) rather than waited for."""
        if self._own and self.executor is not None:
            workers = list((getattr(self.executor, "_processes", None) or {}).values())
            manager = getattr(self.executor, "_executor_manager_thread", None)
            self.executor.shutdown(wait=False, cancel_futures=True)
            for p in workers:
                p.terminate()
            for p in workers:
                p.join(timeout=10)
            # The pool's manager thread closes its wake-up pipe once it sees the workers gone.
            # Wait for that here: at interpreter exit, concurrent.futures' own exit hook writes
            # to that pipe, and if the thread closed it in between, Python 3.11 prints an
            # `OSError: Bad file descriptor` traceback after our "interrupted" line.
            if manager is not None:
                manager.join(timeout=10)
            self.executor = None

    def __enter__(self) -> MatchRunner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


RECORD_MODES = ("none", "finals", "all")


class TournamentError(ArenaError, ValueError):
    """The tournament cannot start; ``problems`` lists every reason (one line each)."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__(
            "cannot start the tournament:\n" + "\n".join(f"  - {p}" for p in self.problems)
        )


def _spaces(env: EnvSpec) -> tuple[Any, Any]:
    e = env.make()
    try:
        first = e.possible_agents[0]
        return e.observation_space(first), e.action_space(first)
    finally:
        e.close()


def validate_entrants(entrants: Sequence[str | Entrant], env: EnvSpec) -> list[Entrant]:
    """Parse and check every entrant against `env`; raise one `TournamentError` listing each bad
    entrant and why (unknown agent, missing / corrupt / mismatched checkpoint, duplicate name).

    Each entrant is built as a game would build it (`load_policy`: a checkpoint's weights loaded
    strictly), so a checkpoint that reads but does not load (a changed tensor shape, a missing
    tensor, metadata naming another algorithm) stops the tournament here, naming the file, and is
    never played as a forfeit that moves the ratings."""
    parsed = [e if isinstance(e, Entrant) else Entrant.parse(e) for e in entrants]
    problems: list[str] = []
    if len(parsed) < 2:
        problems.append(f"a tournament needs at least 2 entrants, got {len(parsed)}")
    seen: dict[str, int] = {}
    for i, e in enumerate(parsed):
        if e.name in seen:
            problems.append(
                f"{e.name}: entrants {seen[e.name] + 1} and {i + 1} have the same name; "
                f"name them apart as NAME=REF, e.g. {e.name}_{i + 1}={e.ref}"
            )
        seen.setdefault(e.name, i)
    try:
        obs_space, act_space = _spaces(env)
    except Exception as exc:
        raise TournamentError(problems + [f"env {env.entry!r} failed to build: {exc}"]) from exc
    available = None
    for e in parsed:
        if e.kind == "agent":
            if available is None:
                import agents

                available = agents.available()
            if e.ref not in available:
                problems.append(
                    f"{e.name}: unknown agent {e.ref!r} (available: {', '.join(available)}; "
                    "a checkpoint must be a path)"
                )
            else:
                problems += _build_problems(e, obs_space, act_space)
            continue
        path = Path(e.ref)
        if not path.is_file():
            problems.append(f"{e.name}: checkpoint {e.ref} does not exist")
            continue
        try:
            from agents.checkpoint import metadata_of

            meta = metadata_of(path)
        except Exception as exc:
            problems.append(f"{e.name}: checkpoint {e.ref} is unreadable ({exc})")
            continue
        for what, stored, want in (
            ("observation", meta["observation_space"], obs_space),
            ("action", meta["action_space"], act_space),
        ):
            if stored != want:
                problems.append(
                    f"{e.name}: checkpoint {e.ref} was saved for {what} space {stored}, "
                    f"but this env has {want}"
                )
                break
        else:
            problems += _build_problems(e, obs_space, act_space)
    if problems:
        raise TournamentError(problems)
    return parsed


def _build_problems(e: Entrant, obs_space: Any, act_space: Any) -> list[str]:
    """What stops `e` from being built for a game (`load_policy`), as problem lines (none: it
    builds)."""
    try:
        load_policy(e, obs_space, act_space, seed=0)
    except Exception as exc:
        reason = str(exc).removeprefix(f"{e.ref}: ").removeprefix(f"{Path(e.ref)}: ")
        what = f"checkpoint {e.ref} does not load" if e.kind == "checkpoint" else "cannot build"
        return [f"{e.name}: {what}: {' '.join(reason.split())}"]
    return []


def _check_writable_dir(folder: Path, what: str) -> str | None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        # A unique name: tournaments in threads of one process check the same folder at once.
        fd, probe = tempfile.mkstemp(prefix=".arena-write-test-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        return f"{what} {folder} is not writable ({exc.strerror or exc})"
    return None


# -- configuration ------------------------------------------------------------------------------
#: CLI format names -> `leaderboard.brackets` formats (the store keeps the class's ``format``)
BRACKET_FORMATS: dict[str, type[Bracket]] = {
    "round-robin": RoundRobin,
    "single-elim": SingleElimination,
    "double-elim": DoubleElimination,
    "swiss": Swiss,
}


@dataclass(frozen=True)
class TournamentConfig:
    """One tournament; the fields that define its schedule are stored with it for resume."""

    entrants: tuple[str, ...]  #: agent names or checkpoint paths, optionally "NAME=REF"
    env: EnvSpec  #: the env every game is played in
    format: str = "round-robin"  #: round-robin | single-elim | double-elim | swiss
    games: int = 2  #: games per pairing; colours alternate, each game on its own seed
    seed: int = 0  #: seeds the bracket and, through it, every game
    db: str = "arena.db"  #: SQLite league store
    name: str | None = None  #: tournament name in the store (None: a new dated one)
    record: str = "none"  #: none | finals | all
    record_dir: str = "recordings"  #: where .rrd files go
    workers: int = 1  #: worker processes (1: play in this process)
    max_steps: int | None = None  #: runner-side cap on env steps per game
    rounds: int | None = None  #: Swiss rounds (None: ceil(log2(players)))
    archive: str | None = None  #: also append every game's trajectories to this dataset

    def schedule_key(self, entrants: Sequence[Entrant], seeding: Sequence[str]) -> dict:
        """What a resumed run must share with the original (stored as the tournament config)."""
        return {
            "entrants": [dataclasses.asdict(e) for e in entrants],
            "seeding": list(seeding),
            "games": self.games,
            "env": {"entry": self.env.entry, "config": dict(self.env.config)},
            "max_steps": self.max_steps,
            "rounds": self.rounds,
            # A stored config without this key was played by the older rule (each
            # colour-swapped pair on one seed) and resumes on it (`_paired_seeds`).
            "seeds": "per-game",
        }


@dataclass(frozen=True)
class TournamentSummary:
    """The outcome: the store's tournament row, bracket placements and rating standings."""

    tournament_id: int
    name: str
    resumed: bool  #: an existing tournament was continued
    played: int  #: games played by this run
    skipped: int  #: games found in the store (resume)
    placements: list[Any]  #: `leaderboard.brackets.Standing` lines, best first
    standings: list[Any]  #: `leaderboard.store.StandingRow` lines (Elo, Bradley-Terry, W/L/D)


ProgressFn = Callable[[int, int, MatchResult | None], None]


# -- pre-flight ---------------------------------------------------------------------------------
def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _player_identity(e: Entrant) -> tuple[str, str | None, str | None]:
    """(algorithm, checkpoint path, sha256) as the store keeps them."""
    if e.kind == "agent":
        return e.ref, None, None
    from agents.checkpoint import metadata_of

    return str(metadata_of(e.ref)["algorithm"]), str(Path(e.ref).resolve()), _sha256(e.ref)


def preflight(config: TournamentConfig) -> list[Entrant]:
    """Every check that can fail, before any match: options, entrants, db and record dir.

    Raises one `TournamentError` listing all problems.
    """
    problems = []
    if config.format not in BRACKET_FORMATS:
        problems.append(
            f"unknown format {config.format!r}; choose from {', '.join(BRACKET_FORMATS)}"
        )
    if config.record not in RECORD_MODES:
        problems.append(f"unknown record mode {config.record!r}; choose from none, finals, all")
    if config.games < 1:
        problems.append(f"games per pairing must be >= 1, got {config.games}")
    if config.workers < 1:
        problems.append(f"workers must be >= 1, got {config.workers}")
    try:
        entrants = validate_entrants(config.entrants, config.env)
    except TournamentError as exc:
        problems += exc.problems
        entrants = []
    if entrants and config.format in BRACKET_FORMATS:
        try:  # the bracket's own checks (e.g. Swiss rounds >= 1)
            _bracket(config, [e.name for e in entrants])
        except (ValueError, TypeError) as exc:
            problems.append(f"{config.format}: {exc}")
    db = Path(config.db)
    if db.exists() and not os.access(db, os.W_OK):
        problems.append(f"database {db} is not writable")
    elif not db.exists():
        problem = _check_writable_dir(db.parent, "database folder")
        if problem:
            problems.append(problem)
    if config.record != "none":
        problem = _check_writable_dir(Path(config.record_dir), "record dir")
        if problem:
            problems.append(problem)
    if config.archive is not None:
        problem = _check_writable_dir(Path(config.archive).parent, "archive folder")
        if problem:
            problems.append(problem)
    if problems:
        raise TournamentError(problems)
    return entrants


# -- running ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Game:
    """One played game as both a fresh `MatchResult` and a stored row reduce to."""

    red: str
    blue: str
    winner: str | None
    score_red: float
    score_blue: float


def _red_blue(a: Any, b: Any, a_colour: str) -> tuple[Any, Any]:
    """``(red, blue)`` of a game in which `a` played ``a_colour``."""
    return (a, b) if a_colour == "red" else (b, a)


def _game_of_result(r: MatchResult) -> _Game:
    red, blue = _red_blue(r.a, r.b, r.a_colour)
    return _Game(red, blue, r.winner, float(r.score["red"]), float(r.score["blue"]))


def _pairing_winner(bracket: Bracket, pairing: Any, games: list[_Game]) -> str | None:
    """The pairing's winner over its games (`Bracket.decide`: game points, then, where the
    format needs a winner, total score (hits), then seed)."""
    points = {pairing.red: 0.0, pairing.blue: 0.0}
    hits = {pairing.red: 0.0, pairing.blue: 0.0}
    for g in games:
        if g.winner is None:
            points[g.red] += 0.5
            points[g.blue] += 0.5
        else:
            points[g.winner] += 1.0
        hits[g.red] += g.score_red
        hits[g.blue] += g.score_blue
    return bracket.decide(
        pairing, points[pairing.red], points[pairing.blue], hits[pairing.red], hits[pairing.blue]
    )


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text).strip("_") or "t"


def run_tournament(
    config: TournamentConfig,
    *,
    resume: bool = False,
    progress: ProgressFn | None = None,
    runner: MatchRunner | None = None,
) -> TournamentSummary:
    """Validate, then play the tournament (or the rest of it, with ``resume``); see the module
    docstring. ``progress(done, total, result)`` is called once at the start (result None) and
    after every recorded game."""
    from leaderboard.store import Store, StoreError

    entrants = preflight(config)
    try:
        store = Store(config.db)
    except StoreError as exc:
        raise TournamentError([str(exc)]) from exc
    try:
        return _run(config, entrants, store, resume, progress, runner)
    finally:
        store.close()


def _open_tournament(config, entrants, store, resume) -> tuple[Any, list[str], bool]:
    """(tournament row, seeding, resumed): the one to resume, or a new one."""
    bracket_format = BRACKET_FORMATS[config.format].format

    def same_settings(t) -> bool:
        seeding = t.config.get("seeding", [])
        key = json.loads(json.dumps(config.schedule_key(entrants, seeding), sort_keys=True))
        if _paired_seeds(t):
            del key["seeds"]
        return (t.format, t.seed, t.config) == (bracket_format, config.seed, key)

    existing = {t.name: t for t in store.tournaments()}
    if config.name is not None and config.name in existing:
        t = existing[config.name]
        if not resume:
            raise TournamentError(
                [
                    f"tournament {t.name!r} already exists in {config.db}; pass --resume to "
                    "continue it, or choose another name"
                ]
            )
        if not same_settings(t):
            raise TournamentError(
                [
                    f"tournament {t.name!r} in {config.db} was started with other settings "
                    f"(format {t.format}, seed {t.seed}, config {t.config}); cannot resume it"
                ]
            )
        return t, list(t.config["seeding"]), True
    if resume and config.name is None:
        for t in reversed(list(existing.values())):
            if t.status != "finished" and same_settings(t):
                return t, list(t.config["seeding"]), True
        # Starting a new one here would play every game again and count them twice in the Elo.
        finished = [t.name for t in existing.values() if t.status == "finished"]
        raise TournamentError(
            [
                f"nothing to resume in {config.db}: no unfinished tournament with these settings"
                + (f" (the last, {finished[-1]!r}, finished)" if finished else "")
                + "; drop --resume to play a new one, or name one with --name"
            ]
        )
    ratings = None
    if BRACKET_FORMATS[config.format].rated_seeding:  # knockouts and Swiss: by current Elo
        known = {p.name: p.id for p in store.players()}
        elo = store.elo_ratings()
        ratings = {e.name: elo.get(known.get(e.name), store.initial_rating) for e in entrants}
    seeding = list(_bracket(config, [e.name for e in entrants], ratings).seeding)
    name = config.name
    if name is None:
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        name = next(
            n
            for n in (f"{config.format} {stamp}" + (f" #{k}" if k else "") for k in range(999))
            if n not in existing
        )
    t = store.create_tournament(
        name, bracket_format, config.seed, config.schedule_key(entrants, seeding)
    )
    return t, seeding, False


def _paired_seeds(t) -> bool:
    """Whether stored tournament `t` plays each colour-swapped pair on one seed: the rule of
    the tournaments stored before every game had its own (`matches.series.series_seeds`)."""
    return "seeds" not in t.config


def _bracket(config: TournamentConfig, players: Sequence[str], ratings=None) -> Bracket:
    cls = BRACKET_FORMATS[config.format]
    options = {k: v for k, v in {"rounds": config.rounds}.items() if k in cls.options}
    return cls(players, seed=config.seed, ratings=ratings, **options)


def _register_players(store: Any, entrants: Sequence[Entrant]) -> dict[str, int]:
    """``{entrant name: player id}``, adding new players to the store."""
    ids = {}
    for e in entrants:
        algorithm, path, sha = _player_identity(e)
        try:
            row = store.add_player(
                e.name,
                algorithm=algorithm,
                checkpoint_path=path,
                checkpoint_sha256=sha,
                exist_ok=True,
            )
        except ConflictError as exc:  # the name is taken by another agent or checkpoint
            raise TournamentError([f"{exc}: enter this one as NAME={e.ref}"]) from exc
        ids[e.name] = row.id
    return ids


def _round_jobs(config, bracket, pairings, by_name, done_rows, record_dir, archive, paired):
    """The round's jobs still to play, and the games already stored per pairing."""
    jobs, stored = [], {p.index: [] for p in pairings}
    for p in pairings:
        for job in pairing_jobs(
            by_name[p.red],
            by_name[p.blue],
            seed=game_seed(config.seed, p.index),
            env=config.env,
            games=config.games,
            first_index=p.index * config.games,
            max_steps=config.max_steps,
            meta={"pairing": p.index, "round": p.round, "stage": p.stage},
            paired=paired,
        ):
            if job.index in done_rows:
                stored[p.index].append(done_rows[job.index])
                continue
            if config.record == "all" or (config.record == "finals" and bracket.is_final(p)):
                red, blue = _red_blue(job.a, job.b, job.a_colour)
                name = f"pending-{job.index:05d}_{_slug(red.name)}_vs_{_slug(blue.name)}.rrd"
                job = dataclasses.replace(job, record_path=str(record_dir / name))
            if archive is not None:
                job = dataclasses.replace(job, keep_episodes=True)
            jobs.append((p, job))
    return jobs, stored


def recording_name(match_id: int, red: str, blue: str) -> str:
    """The file name of a stored game's recording: it starts with the id ``arena replay`` takes."""
    return f"match-{match_id}_{_slug(red)}_vs_{_slug(blue)}.rrd"


def _record(store, t, players, p, job, result) -> None:
    """One game into the store: the match row and both Elo updates, one transaction; then its
    recording renamed after the match id."""
    from leaderboard.store import DuplicateMatchError

    red, blue = _red_blue(result.a, result.b, result.a_colour)
    side = {result.a: result.a_colour, result.b: result.b_colour}
    try:
        stored = store.record_match(
            red_id=players[red],
            blue_id=players[blue],
            result="draw" if result.winner is None else side[result.winner],
            tournament_id=t.id,
            round=p.round,
            schedule_index=job.index,
            seed=job.seed,
            score_red=result.score["red"],
            score_blue=result.score["blue"],
            steps=result.steps,
            end_reason=result.end_reason,
            forfeit_reason=result.forfeit,
            recording_path=result.recording,
            hits_red=result.hits.get("red"),
            hits_blue=result.hits.get("blue"),
            blocks_red=result.blocks.get("red"),
            blocks_blue=result.blocks.get("blue"),
            fell_red=result.fell.get("red"),
            fell_blue=result.fell.get("blue"),
        )
    except DuplicateMatchError:  # another process resumed the same tournament: keep its row
        log.warning("game %d of %s was already recorded; kept that one", job.index, t.name)
        return
    if result.recording is None:
        return
    # The match id exists only once the row is written, hence the rename after it; should the
    # path update fail, the file gets back the first name, which the row still holds.
    pending = Path(result.recording)
    final = pending.with_name(recording_name(stored.match_id, red, blue))
    try:
        os.replace(pending, final)
    except OSError as exc:
        log.warning("kept %s under its first name (%s)", pending, exc)
        return
    try:
        store.set_recording_path(stored.match_id, final)
    except BaseException:
        os.replace(final, pending)
        raise


def _run(config, entrants, store, resume, progress, runner) -> TournamentSummary:
    by_name = {e.name: e for e in entrants}
    players = _register_players(store, entrants)
    names_of = {pid: name for name, pid in players.items()}
    t, seeding, resumed = _open_tournament(config, entrants, store, resume)
    paired = _paired_seeds(t)
    done_rows = {m.schedule_index: m for m in store.matches(t.id)}
    bracket = _bracket(config, seeding)
    total = max(bracket.expected_games() * config.games, len(done_rows))
    record_dir = Path(config.record_dir) / _slug(t.name)
    archive = None
    if config.archive is not None:
        from matches.archive import MatchArchive

        archive = MatchArchive(config.archive, *_spaces(config.env))
    own_runner = runner is None
    if runner is None:
        cores = os.cpu_count() or 1
        if config.workers > cores:  # more would only share the cores, at a process's memory each
            log.warning("%d workers asked for; using %d, the cores here", config.workers, cores)
        runner = MatchRunner(min(config.workers, cores))
    played, done = 0, len(done_rows)
    if progress:
        progress(done, total, None)
    store.set_tournament_status(t.id, "running")
    try:
        while (pairings := bracket.next_round()) is not None:
            jobs, stored = _round_jobs(
                config, bracket, pairings, by_name, done_rows, record_dir, archive, paired
            )
            games = {
                i: [
                    _Game(
                        names_of[r.red_id],
                        names_of[r.blue_id],
                        names_of.get(r.winner_id),
                        float(r.score_red or 0.0),
                        float(r.score_blue or 0.0),
                    )
                    for r in rows
                ]
                for i, rows in stored.items()
            }
            # Results come back in schedule order, whatever order the workers finish in.
            for (p, job), result in zip(jobs, runner.run(j for _, j in jobs), strict=True):
                _record(store, t, players, p, job, result)
                if archive is not None and result.episodes:
                    archive.add(list(result.episodes))
                games[p.index].append(_game_of_result(result))
                played, done = played + 1, done + 1
                if progress:
                    progress(done, max(total, done), result)
            for p in pairings:
                bracket.report(p, _pairing_winner(bracket, p, games[p.index]))
    except BaseException as exc:
        store.set_tournament_status(t.id, "aborted")
        if own_runner and isinstance(exc, KeyboardInterrupt):
            runner.abort()
        raise
    finally:
        if own_runner:
            runner.close()
        if archive is not None:
            archive.close()
    store.set_tournament_status(t.id, "finished")
    return TournamentSummary(
        tournament_id=t.id,
        name=t.name,
        resumed=resumed,
        played=played,
        skipped=len(done_rows),
        placements=bracket.standings(),
        standings=store.standings(t.id),
    )
