"""`arena train`: any registered agent trained by self-play (or on a Gymnasium task), resumably.

A run directory holds everything::

    RUN_DIR/config.toml          the full config used (re-read by --resume)
    RUN_DIR/checkpoints/latest.pt  agent weights, optimiser state, counters, trainer state
    RUN_DIR/pool/snap_*.pt       the opponent pool (the last `window` snapshots)
    RUN_DIR/metrics.jsonl        one JSON line of metrics per collected batch
    RUN_DIR/metrics.rrd          the same metrics (and Elo) as Rerun time series
    RUN_DIR/elo.json             the learner's Elo and its evaluation games (survives resume)
    RUN_DIR/recordings/          evaluation matches now and then (.rrd)
    RUN_DIR/online/              offline agents fine-tuned by self-play: the games they played
                                 (an `agents.datasets` trajectory dataset)

Checkpoints are written to a temp file and renamed (`agents.checkpoint.save`), so a crash, a full
disk or Ctrl-C never leaves a broken ``latest.pt``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import shutil
import tempfile
import time
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

import agents
from agents.checkpoint import CheckpointError, load, save
from arena.env.core import SwordfightConfig
from arena.training.selfplay import (
    LATEST,
    CurriculumConfig,
    OpponentPool,
    PoolConfig,
    SelfPlayEnv,
    batch_stats,
)

log = logging.getLogger(__name__)

MIN_FREE_BYTES = 64 * 2**20  #: refuse to start a run with less free disk than this
SWORDFIGHT_ENTRY = "arena.swordfight_v0"


class TrainError(RuntimeError):
    """A run cannot start or continue (bad config, unwritable directory, full disk, ...)."""


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation games against pool snapshots and the baselines, rated with Elo."""

    every: int = 50_000  #: env steps between evaluations (0: never)
    games: int = 2  #: games per opponent (colours alternate)
    max_steps: int = 400  #: env steps per evaluation game
    snapshots: int = 2  #: the most recent snapshots played at each evaluation
    baselines: tuple[str, ...] = ("random", "still")
    record: bool = True  #: record the first evaluation game of each evaluation to .rrd
    keep_recordings: int = 10  #: evaluation recordings kept (older ones are deleted)
    k: float = 32.0  #: Elo K factor


@dataclass(frozen=True)
class TrainConfig:
    """Everything a run needs; saved to RUN_DIR/config.toml."""

    algo: str = "ppo"
    steps: int = 100_000  #: total env steps to train for (offline agents: gradient updates)
    num_envs: int = 8  #: matches stepped together
    #: collector processes stepping the matches while the learner updates (0: step them in the
    #: learner's process; -1: one on a machine with 2 or more cores, else 0)
    workers: int = -1
    frames_per_batch: int = 1024  #: env steps collected between updates
    seed: int = 0
    device: str = "auto"
    checkpoint_every: int = 20_000  #: env steps between checkpoints
    opponent: str | None = None  #: a fixed opponent (agent name or checkpoint) instead of the pool
    gym_env: str | None = None  #: train on this Gymnasium task instead (e.g. "Pendulum-v1")
    dataset: str | None = None  #: offline agents (dt): the trajectory dataset to fit
    batch_size: int = 64  #: offline agents: dataset batch size
    slice_len: int | None = None  #: offline agents: context length (default: the agent's)
    #: offline agents: env steps of self-play fine-tuning after the offline updates (0: none);
    #: games are played `num_envs` at a time, then the agent trains on offline + online windows
    online_steps: int = 0
    online_utd: float = 0.25  #: offline agents: gradient updates per env step played online
    env: dict[str, Any] = field(default_factory=dict)  #: SwordfightConfig fields
    agent: dict[str, Any] = field(default_factory=dict)  #: the agent's config fields
    pool: PoolConfig = field(default_factory=PoolConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrainConfig:
        """Build from nested plain data (TOML), rejecting unknown keys by name."""
        d = dict(d)
        subs = {"pool": PoolConfig, "curriculum": CurriculumConfig, "eval": EvalConfig}
        _reject_unknown(cls, d, "")
        for key, sub in subs.items():
            if key in d:
                _reject_unknown(sub, d[key], f"{key}.")
                d[key] = sub(**_as_field_types(sub, d[key]))
        return cls(**d)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _reject_unknown(cls: type, d: Mapping[str, Any], prefix: str) -> None:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise TrainError(
            f"unknown config key(s) {[prefix + k for k in unknown]}; valid: {sorted(names)}"
        )


def _as_field_types(cls: type, values: Mapping[str, Any]) -> dict[str, Any]:
    """TOML and ``--set`` write ``-3`` for a float field: give float fields floats, tuple fields
    tuples."""
    types = {f.name: str(f.type) for f in dataclasses.fields(cls)}
    out = dict(values)
    for key, value in values.items():
        kind = types.get(key, "")
        if kind == "float" and isinstance(value, int) and not isinstance(value, bool):
            out[key] = float(value)
        elif kind.startswith("tuple") and isinstance(value, list):
            out[key] = tuple(value)
    return out


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``["pool.window=5", "agent.lr=1e-4", "algo=sac"]`` -> nested dict (values parsed as TOML,
    else kept as strings)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key.strip():
            raise TrainError(f"--set expects key=value, got {pair!r}")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        node = out
        *parents, leaf = key.strip().split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Recursive dict merge (`over` wins)."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), dict) else v
    return out


def to_toml(d: Mapping[str, Any]) -> str:
    """A small TOML writer for nested dicts of primitives and lists (None values are left out)."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(float(v)) if isinstance(v, float) and not math.isfinite(v) else repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list | tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    lines: list[str] = []
    tables: list[tuple[str, Mapping]] = []
    for k, v in d.items():
        if isinstance(v, Mapping):
            tables.append((k, v))
        elif v is not None:
            lines.append(f"{k} = {value(v)}")
    for name, table in tables:
        lines.append(f"\n[{name}]")
        for k, v in table.items():
            if isinstance(v, Mapping):
                raise TypeError("config tables nest one level deep")
            if v is not None:
                lines.append(f"{k} = {value(v)}")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- run directory
class RunDir:
    """Paths and small JSON state of a run directory."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.checkpoints = self.root / "checkpoints"
        self.latest = self.checkpoints / "latest.pt"
        self.pool = self.root / "pool"
        self.metrics = self.root / "metrics.jsonl"
        self.elo = self.root / "elo.json"
        self.config = self.root / "config.toml"
        self.recordings = self.root / "recordings"
        self.online = self.root / "online"

    def prepare(self) -> None:
        """Create the folders; a clear `TrainError` if they can't be written or the disk is full."""
        try:
            for folder in (self.root, self.checkpoints, self.pool, self.recordings):
                folder.mkdir(parents=True, exist_ok=True)
            fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=self.root)  # unique name
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            raise TrainError(f"run directory {self.root} is not writable: {exc}") from None
        free = shutil.disk_usage(self.root).free
        if free < MIN_FREE_BYTES:
            raise TrainError(
                f"only {free / 2**20:.0f} MiB free under {self.root}; "
                f"need {MIN_FREE_BYTES // 2**20} MiB"
            )

    def write_json(self, path: Path, data: Any) -> None:
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(data, indent=1))
        os.replace(tmp, path)


# ---------------------------------------------------------------------- Elo during training
class TrainingElo:
    """The learner's Elo against pool snapshots and baselines, kept in RUN_DIR/elo.json."""

    LEARNER = "learner"

    def __init__(self, path: Path, k: float):
        from leaderboard.elo import EloTable

        self.path, self.table = path, EloTable(k=k)
        self.games: list[dict[str, Any]] = []
        if path.exists():
            state = json.loads(path.read_text())
            self.table.ratings.update(state["ratings"])
            self.games = state["games"]

    @property
    def rating(self) -> float:
        return self.table.rating(self.LEARNER)

    def record(self, opponent: str, score: float, step: int) -> None:
        from leaderboard.elo import Game

        self.table.apply(Game(self.LEARNER, opponent, score))
        self.games.append({"step": step, "opponent": opponent, "score": score, "elo": self.rating})

    def state(self) -> dict[str, Any]:
        return {"ratings": dict(self.table.ratings), "games": self.games}


# ---------------------------------------------------------------------- the trainer
class Trainer:
    """One run: builds env, agent, pool; trains; checkpoints; evaluates; resumes."""

    def __init__(self, config: TrainConfig, run_dir: str | Path, *, resume: bool = False):
        self.config, self.run = config, RunDir(run_dir)
        if config.algo not in agents.available():
            raise TrainError(
                f"unknown agent {config.algo!r}; available: {', '.join(agents.available())}"
            )
        offline = agents.base.factory(config.algo).kind == "offline"
        if offline and not config.dataset:
            raise TrainError(f"agent {config.algo!r} learns offline: pass --dataset PATH")
        if config.online_steps and not offline:
            raise TrainError("online_steps is for offline agents (dt); online agents train online")
        self.run.prepare()
        self.trainer_state: dict[str, Any] = {
            "resumes": 0,
            "last_snapshot": 0,
            "last_eval": 0,
            "last_checkpoint": 0,
            "batches": 0,
        }
        if resume:
            if not self.run.latest.exists():
                raise TrainError(f"nothing to resume: {self.run.latest} does not exist")
        elif self.run.latest.exists():
            raise TrainError(f"{self.run.root} already holds a run; pass --resume or another --out")
        self.run.config.write_text(to_toml(config.to_dict()))
        self.env_config = SwordfightConfig.from_kwargs(**config.env)
        self.pool = OpponentPool(self.run.pool, config.pool, fixed=config.opponent)
        self.selfplay = not (config.gym_env or config.dataset)
        if config.workers < -1:
            raise TrainError(f"workers must be -1 (auto), 0 or more, got {config.workers}")
        auto = 1 if (os.cpu_count() or 1) >= 2 else 0
        self.workers = (auto if config.workers == -1 else config.workers) if self.selfplay else 0
        self._rng_state_to_restore: Mapping[str, Any] | None = None
        self.env: Any = None
        if config.gym_env:
            from agents.training import make_gym_env

            self.env = make_gym_env(config.gym_env, num_envs=config.num_envs, seed=config.seed)
        self.agent = self._make_agent(resume)
        if self.selfplay:
            self.env = self._make_selfplay_env()
        self._restore_rng(self._rng_state_to_restore)
        self.elo = TrainingElo(self.run.elo, config.eval.k)
        self._rerun = None

    @property
    def progress_steps(self) -> int:
        """What `config.steps` counts so far: env steps, or an offline agent's updates."""
        if self.agent.kind == "offline":
            return int(self.trainer_state.get("updates", 0))
        return int(self.agent.steps)

    # -- construction
    @property
    def latest_path(self) -> Path:
        """The learner's weights for env worker processes, rewritten after every update."""
        return self.run.pool / "latest.pt"

    def _make_selfplay_env(self):
        cfg = self.config
        if self.workers == 0:  # in this process: the opponent "latest" shares the agent's weights
            return SelfPlayEnv(
                cfg.num_envs,
                self.pool,
                latest=lambda: self._latest_policy,
                seed=cfg.seed,
                config=self.env_config,
                curriculum=cfg.curriculum,
                learner_steps=lambda: self.agent.steps,
            )
        from functools import partial

        from arena.training.selfplay import make_worker_env

        if cfg.num_envs % self.workers:
            raise TrainError(
                f"num_envs ({cfg.num_envs}) must be a multiple of workers ({self.workers})"
            )
        save(self.agent, self.latest_path, role="latest")
        seed = cfg.seed + 7919 * self.trainer_state["resumes"]
        # One factory per collector process (see agents.training.train): each steps its share of
        # the matches with its own copy of the policy while this process learns.
        return [
            partial(
                make_worker_env,
                cfg.num_envs // self.workers,
                str(self.run.pool),
                cfg.pool,
                cfg.opponent,
                str(self.latest_path),
                seed + 104729 * w,
                self.env_config,
                cfg.curriculum,
            )
            for w in range(self.workers)
        ]

    def _spaces(self):
        if self.config.gym_env:
            return self.env.observation_space, self.env.action_space
        if self.config.dataset:
            from agents.datasets import TrajectoryDataset

            ds = TrajectoryDataset(self.config.dataset)
            return ds.observation_space, ds.action_space
        from arena.env.swordfight_v0 import observation_space

        return observation_space(self.env_config), SelfPlayEnv.ACTION_SPACE

    def _make_agent(self, resume: bool) -> agents.Agent:
        obs_space, act_space = self._spaces()
        if resume:
            try:
                agent = load(
                    self.run.latest,
                    observation_space=obs_space,
                    action_space=act_space,
                    device=self.config.device,
                )
            except CheckpointError as exc:
                raise TrainError(f"cannot resume: {exc}") from None
            from agents.checkpoint import read

            extra = read(self.run.latest).get("extra", {})
            self.trainer_state.update(extra.get("trainer", {}))
            self.trainer_state["resumes"] += 1
            self._rng_state_to_restore = extra.get("rng")
        else:
            torch.manual_seed(self.config.seed)
            cls = agents.base.factory(self.config.algo)
            kwargs: dict[str, Any] = {"device": self.config.device, "seed": self.config.seed}
            config_class = getattr(cls, "config_class", None)
            if config_class is not None:
                names = {f.name for f in dataclasses.fields(config_class)}
                unknown = sorted(set(self.config.agent) - names)
                if unknown:
                    raise TrainError(
                        f"unknown {self.config.algo} option(s) {unknown}; valid: {sorted(names)}"
                    )
                kwargs["config"] = config_class(**_as_field_types(config_class, self.config.agent))
            elif self.config.agent:
                raise TrainError(f"agent {self.config.algo!r} takes no options")
            agent = agents.make(self.config.algo, obs_space, act_space, **kwargs)
        if agent.kind == "none":
            raise TrainError(f"agent {self.config.algo!r} does not learn")
        if self.selfplay:  # the pool's "latest" opponent shares the weights (in this process)
            self._latest_policy = agent.policy()
        return agent

    # -- state
    def _rng_state(self) -> dict[str, Any]:
        state = {"torch": torch.get_rng_state()}
        if isinstance(self.env, SelfPlayEnv):  # (worker processes reseed on resume instead)
            state["env"] = json.dumps(self.env.rng.bit_generator.state)
        return state

    def _restore_rng(self, state: Mapping[str, Any] | None) -> None:
        if not state:
            return
        torch.set_rng_state(state["torch"])
        if "env" in state and isinstance(self.env, SelfPlayEnv):
            self.env.rng.bit_generator.state = json.loads(state["env"])

    def save_checkpoint(self) -> Path:
        """Write RUN_DIR/checkpoints/latest.pt atomically; a full disk raises `TrainError` and
        leaves the previous checkpoint intact."""
        try:
            path = save(
                self.agent,
                self.run.latest,
                trainer=dict(self.trainer_state),
                rng=self._rng_state(),
                config=to_toml(self.config.to_dict()),
            )
            self.run.write_json(self.run.elo, self.elo.state())
        except OSError as exc:
            raise TrainError(
                f"could not write a checkpoint under {self.run.checkpoints} ({exc}); "
                f"the previous checkpoint is intact"
            ) from None
        self.trainer_state["last_checkpoint"] = self.agent.steps
        return path

    # -- metrics
    def _log(self, metrics: dict[str, float]) -> None:
        line = {
            k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in metrics.items()
        }
        with self.run.metrics.open("a") as f:
            f.write(json.dumps(line) + "\n")
        stream = self._rerun_stream()
        if stream is not None:
            import rerun as rr

            stream.set_time("step", sequence=int(metrics.get("steps", 0)))
            for k, v in metrics.items():
                if isinstance(v, int | float) and math.isfinite(v) and k not in ("steps", "frames"):
                    stream.log(k, rr.Scalars(float(v)))

    def _rerun_stream(self):
        if self._rerun is None:
            try:
                import rerun as rr

                path = self.run.root / "metrics.rrd"
                if self.trainer_state["resumes"]:
                    path = self.run.root / f"metrics.{self.trainer_state['resumes']}.rrd"
                self._rerun = rr.RecordingStream("arena-train", recording_id=str(self.run.root))
                self._rerun.save(str(path))
            except Exception as exc:  # metrics still go to metrics.jsonl
                log.warning("no Rerun metrics: %s", exc)
                self._rerun = False
        return self._rerun or None

    # -- evaluation
    def evaluate(self) -> dict[str, float]:
        """Play the learner against recent snapshots and the baselines; update its Elo."""
        from matches.match import EnvSpec, play_match

        ecfg, step = self.config.eval, self.agent.steps
        spec = EnvSpec(SWORDFIGHT_ENTRY, {**self.config.env, "max_steps": ecfg.max_steps})
        obs_space, act_space = self._spaces()
        opponents = list(ecfg.baselines)
        opponents += [str(p) for p in self.pool.snapshots()[-ecfg.snapshots :]]
        scores: dict[str, list[float]] = {}
        learner = self.agent.policy()
        recorded = False
        for o_i, ref in enumerate(opponents):
            name = Path(ref).stem if ref.endswith(".pt") else ref
            opp = self.pool.policy(ref, learner, obs_space, act_space)
            for g in range(ecfg.games):
                record = None
                if ecfg.record and not recorded:
                    record = str(self.run.recordings / f"eval_{step:010d}.rrd")
                    recorded = True
                result = play_match(
                    spec,
                    learner,
                    opp,
                    seed=self.config.seed * 7919 + step + 31 * o_i + g,
                    a_colour=("red", "blue")[g % 2],
                    recorder=record,
                    names=("learner", name),
                )
                self.elo.record(name, result.score_a, step)
                scores.setdefault(name, []).append(result.score_a)
        self.trainer_state["last_eval"] = step
        for old in sorted(self.run.recordings.glob("eval_*.rrd"))[: -ecfg.keep_recordings or None]:
            old.unlink(missing_ok=True)  # recordings must not grow without bound
        self.run.write_json(self.run.elo, self.elo.state())
        out = {"elo/learner": self.elo.rating}
        for name, s in scores.items():
            if name in ecfg.baselines:
                out[f"eval/score_vs_{name}"] = float(np.mean(s))
        return out

    # -- the loop
    def fit(
        self, progress: Callable[[dict[str, float]], bool | None] | None = None
    ) -> dict[str, Any]:
        """Train until `config.steps`; return a summary. Ctrl-C saves a checkpoint first.

        ``progress(metrics)`` is called after every batch; returning True stops training early
        (a checkpoint is still written)."""
        cfg = self.config
        try:
            if self.agent.kind == "offline":
                self._fit_offline(progress)
            else:
                self._fit_online(progress)
        except KeyboardInterrupt:
            self.save_checkpoint()
            raise
        self.save_checkpoint()
        return {
            "steps": self.agent.steps,
            "checkpoint": str(self.run.latest),
            "elo": self.elo.rating,
            "run_dir": str(self.run.root),
            "algo": cfg.algo,
        }

    def _fit_offline(self, progress) -> None:
        from agents.datasets import TrajectoryDataset

        cfg = self.config
        ds = TrajectoryDataset(cfg.dataset)
        self.agent.prepare(ds)
        slice_len = cfg.slice_len or getattr(self.agent.config, "context_len", None) or 20
        gen = torch.Generator().manual_seed(cfg.seed + self.trainer_state["resumes"])
        st = self.trainer_state  # for offline agents `steps` counts gradient updates
        st.setdefault("updates", 0)
        while st["updates"] < cfg.steps:
            metrics = self.agent.update(ds.sample(cfg.batch_size, slice_len, generator=gen))
            st["updates"] += 1
            if st["updates"] % 50 == 0 or st["updates"] == cfg.steps:
                m = {"steps": float(st["updates"]), **{k: float(v) for k, v in metrics.items()}}
                self._log(m)
                if progress and progress(m):
                    break
            if st["updates"] - st["last_checkpoint"] >= cfg.checkpoint_every:
                self.save_checkpoint()
                st["last_checkpoint"] = st["updates"]
        if cfg.online_steps and st["updates"] >= cfg.steps:
            self._fit_offline_by_selfplay(ds, progress)

    def _fit_offline_by_selfplay(self, ds, progress) -> None:
        """Online fine-tuning of an offline agent (`agents.decision_transformer.online_round`):
        rounds of `num_envs` self-play games against the pool, played with exploration; the
        learner's episodes go to RUN_DIR/online, then ``online_utd`` updates per step played."""
        from agents.datasets import TrajectoryWriter
        from agents.decision_transformer import online_round
        from arena.env.swordfight_v0 import observation_space
        from matches.match import EnvSpec, play_match

        cfg, st = self.config, self.trainer_state
        if not hasattr(self.agent, "observe_returns"):
            raise TrainError(f"agent {cfg.algo!r} has no online fine-tuning")
        obs_space, act_space = ds.observation_space, ds.action_space
        if obs_space != observation_space(self.env_config) or act_space != SelfPlayEnv.ACTION_SPACE:
            raise TrainError(
                f"the dataset {cfg.dataset} is not from this swordfight env "
                f"(observation space {obs_space}); online fine-tuning plays the swordfight env"
            )
        for key in ("online_steps", "online_games", "last_online_snapshot", "last_online_eval"):
            st.setdefault(key, 0)
        st.setdefault("last_online_checkpoint", 0)
        spec = EnvSpec(SWORDFIGHT_ENTRY, cfg.env)
        rng = np.random.default_rng([cfg.seed, 17, st["resumes"]])
        capacity = max(1_000_000, 2 * (cfg.online_steps + cfg.num_envs * self.env_config.max_steps))
        try:
            writer = TrajectoryWriter(self.run.online, obs_space, act_space, max_steps=capacity)
        except (OSError, RuntimeError, ValueError) as exc:
            raise TrainError(f"cannot open the online dataset {self.run.online}: {exc}") from None
        try:
            while st["online_steps"] < cfg.online_steps:
                t0 = time.perf_counter()
                learner = self.agent.policy()
                episodes, scores, played = [], [], 0
                for _ in range(cfg.num_envs):
                    ref = self.pool.sample(rng)
                    try:
                        opponent = self.pool.policy(ref, learner, obs_space, act_space)
                    except (OSError, ValueError) as exc:  # a snapshot deleted or unreadable
                        log.warning("opponent %s unavailable (%s); playing the learner", ref, exc)
                        ref, opponent = LATEST, learner
                    name = Path(ref).stem if ref.endswith(".pt") else ref
                    game = st["online_games"]
                    result = play_match(
                        spec,
                        learner,
                        opponent,
                        seed=cfg.seed * 7919 + 104729 * (st["resumes"] + 1) + game,
                        a_colour=("red", "blue")[game % 2],
                        keep_episodes=True,
                        names=("learner", name),
                        explore=True,
                    )
                    st["online_games"] += 1
                    played += result.steps
                    scores.append(result.score_a)
                    # The learner's side; both sides when it met itself.
                    mine = {"learner", LATEST} if ref == LATEST else {"learner"}
                    episodes += [e for e in result.episodes if e.meta["entrant"] in mine]
                updates = max(1, round(cfg.online_utd * played))
                try:
                    m = online_round(self.agent, episodes, writer, ds, updates, cfg.batch_size)
                except OSError as exc:
                    raise TrainError(f"could not write the online dataset: {exc}") from None
                st["online_steps"] += played
                steps = st["online_steps"]
                m["online/steps"] = float(steps)
                m["selfplay/win_rate"] = float(np.mean(scores))
                m["time/fps"] = played / (time.perf_counter() - t0)
                if cfg.opponent is None and (
                    steps - st["last_online_snapshot"] >= cfg.pool.snapshot_every
                ):
                    self.pool.add(self.agent)
                    st["last_online_snapshot"] = steps
                if cfg.eval.every and steps - st["last_online_eval"] >= cfg.eval.every:
                    m.update(self.evaluate())
                    st["last_online_eval"] = steps
                m["elo/learner"] = self.elo.rating
                self._log({"steps": float(self.agent.updates), **m})  # gradient updates in all
                if steps - st["last_online_checkpoint"] >= cfg.checkpoint_every:
                    self.save_checkpoint()
                    st["last_online_checkpoint"] = steps
                if progress and progress(m):
                    break
        finally:
            writer.close()

    def _fit_online(self, progress) -> None:
        from agents.training import train

        cfg, st = self.config, self.trainer_state
        remaining = cfg.steps - self.agent.steps
        if remaining <= 0:
            return
        selfplay = self.selfplay
        base_rewards = self.env_config.rewards

        def callback(m: dict[str, float]) -> bool:
            steps = self.agent.steps
            st["batches"] += 1
            if selfplay:
                if self.workers:  # the workers follow this file (policy and step count)
                    save(self.agent, self.latest_path, role="latest")
                rewards = cfg.curriculum.rewards(steps, base_rewards)
                m["curriculum/shaping"] = rewards.shaping
                m["curriculum/hit"] = rewards.hit
                if cfg.opponent is None and steps - st["last_snapshot"] >= cfg.pool.snapshot_every:
                    self.pool.add(self.agent)
                    st["last_snapshot"] = steps
                if cfg.eval.every and steps - st["last_eval"] >= cfg.eval.every:
                    m.update(self.evaluate())
                m["elo/learner"] = self.elo.rating
            if steps - st["last_checkpoint"] >= cfg.checkpoint_every:
                self.save_checkpoint()
            self._log(m)
            return bool(progress(m)) if progress else False

        frames = max(cfg.frames_per_batch // cfg.num_envs, 1) * cfg.num_envs
        total = math.ceil(remaining / frames) * frames
        threads = torch.get_num_threads()
        if self.workers:  # leave the collector processes their cores
            torch.set_num_threads(max(1, min(threads, (os.cpu_count() or 1) - self.workers)))
        try:
            train(
                self.agent,
                self.env,
                total_frames=total,
                frames_per_batch=frames,
                seed=cfg.seed + 1000 * st["resumes"],
                callback=callback,
                batch_metrics=batch_stats if selfplay else None,
            )
        finally:
            torch.set_num_threads(threads)


#: Agent settings for self-play that differ from the agents' own defaults (written into the run's
#: config.toml; ``--set agent.KEY=...`` overrides them). Exploration noise on position servos
#: knocks a fighter over: with per-step Gaussian noise of std 0.2 on its targets it falls within
#: about 30 steps, with 0.05 within about 95; with PPO's default initial std (0.6), about 25.
SELFPLAY_AGENT_DEFAULTS: dict[str, dict[str, Any]] = {
    "ppo": {"init_log_std": -3.0},
    "i2a-ppo": {"init_log_std": -3.0},
}


def load_config(
    algo: str | None, config_file: str | None, overrides: list[str], **options: Any
) -> TrainConfig:
    """Config from defaults <- TOML file <- command-line options <- ``--set`` overrides."""
    data: dict[str, Any] = {}
    if config_file:
        try:
            data = tomllib.loads(Path(config_file).read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise TrainError(f"cannot read config file {config_file}: {exc}") from None
    if algo:
        data["algo"] = algo
    data = merge(data, {k: v for k, v in options.items() if v is not None})
    data = merge(data, parse_overrides(overrides))
    if not (data.get("gym_env") or data.get("dataset")):
        preset = SELFPLAY_AGENT_DEFAULTS.get(data.get("algo", TrainConfig.algo), {})
        data["agent"] = {**preset, **data.get("agent", {})}
    return TrainConfig.from_dict(data)


def resume_config(run_dir: str | Path, overrides: list[str]) -> TrainConfig:
    """The config a run was started with (RUN_DIR/config.toml), with ``--set`` overrides."""
    path = RunDir(run_dir).config
    if not path.exists():
        raise TrainError(f"nothing to resume: {path} does not exist")
    data = merge(tomllib.loads(path.read_text()), parse_overrides(overrides))
    return TrainConfig.from_dict(data)
