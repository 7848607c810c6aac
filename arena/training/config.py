"""The train config: every option of a run, read from defaults <- TOML <- flags <- ``--set``.

Saved to RUN_DIR/config.toml (and inside every checkpoint); `resume_config` reads it back. All
parsing, type coercion and unknown-key errors go through `agents.codec`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents import codec
from agents.errors import ConfigError
from agents.registry import factory
from arena.env.core import SwordfightConfig
from arena.training.selfplay import CurriculumConfig, PoolConfig

CONFIG_FILE = "config.toml"


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation games against pool snapshots and the baselines, rated with Elo; on a
    Gymnasium task, the greedy return over fixed episodes instead."""

    #: env steps between evaluations (0: never); a run that reaches its ``steps`` also ends
    #: with one, unless the last periodic one fell on that step
    every: int = 50_000
    episodes: int = 10  #: Gymnasium tasks: greedy episodes per evaluation (``eval/return``)
    #: Gymnasium tasks: the evaluation episodes' seed, the same at every evaluation and for
    #: every training seed, so runs are compared on the same start states
    seed: int = 12_345
    games: int = 2  #: games per opponent (colours alternate)
    max_steps: int = 400  #: env steps per evaluation game
    snapshots: int = 2  #: the most recent snapshots played at each evaluation
    baselines: tuple[str, ...] = ("random", "still")
    record: bool = True  #: record the first evaluation game of each evaluation to .rrd
    keep_recordings: int = 10  #: evaluation recordings kept (older ones are deleted)
    k: float = 32.0  #: Elo K factor

    def __post_init__(self) -> None:
        _at_least(self, every=0, episodes=1, games=1, max_steps=1, snapshots=0, keep_recordings=0)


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
    #: where to save the current state if the run directory stops taking writes (a full disk):
    #: RESCUE_DIR/latest.pt (None: nowhere; the last checkpoint in the run directory stands)
    rescue_dir: str | None = None
    opponent: str | None = None  #: a fixed opponent (agent name or checkpoint) instead of the pool
    gym_env: str | None = None  #: train on this Gymnasium task instead (e.g. "Pendulum-v1")
    dataset: str | None = None  #: offline agents (dt): the trajectory dataset to fit
    #: off-policy agents (ddpg, sac): a trajectory dataset (a match archive, say) whose
    #: transitions are replayed beside the learner's own, ``agent.demo_ratio`` of every sample
    demos: str | None = None
    #: kickstarting: an entrant (agent name, checkpoint or ``zoo:NAME``) whose greedy actions on
    #: the learner's states its policy is pulled towards (PPO family: ``agent.teacher_coef``
    #: times a distillation term; ddpg, sac: ``agent.action_l2`` towards them on its own rows)
    teacher: str | None = None
    #: action dimensions the teacher's actions hold at a fixed value, ``{index: value}`` (TOML
    #: ``{18 = 0.4}``): a posture taught beside the teacher's skill, such as a shield-arm guard
    #: `benchmarks/guard_pose.py` found (docs/benchmarks.md, "Defence: blocks").
    teacher_hold: dict[str, float] = field(default_factory=dict)
    #: swordfight: hold `teacher_hold` only on states where the opponent's sword tip is within
    #: this many metres of the fighter's torso (a guard raised as the blade comes; None: always)
    teacher_hold_within: float | None = None
    batch_size: int = 64  #: offline agents: dataset batch size
    slice_len: int | None = None  #: offline agents: context length (default: the agent's)
    #: offline agents: env steps of self-play fine-tuning after the offline updates (0: none);
    #: games are played `num_envs` at a time, then the agent trains on offline + online windows
    online_steps: int = 0
    online_utd: float = 0.25  #: offline agents: gradient updates per env step played online
    #: SwordfightConfig fields; `load_config` writes all of them, so a run keeps its env when a
    #: default changes later
    env: dict[str, Any] = field(default_factory=dict)
    agent: dict[str, Any] = field(default_factory=dict)  #: the agent's config fields
    pool: PoolConfig = field(default_factory=PoolConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        _at_least(self, steps=0, num_envs=1, workers=-1, frames_per_batch=1, checkpoint_every=1)
        _at_least(self, batch_size=1, online_steps=0)
        if self.slice_len is not None:
            _at_least(self, slice_len=1)
        if not self.online_utd > 0:
            raise ValueError(f"online_utd must be > 0, got {self.online_utd}")
        for key, value in self.teacher_hold.items():
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if not str(key).isdigit() or not (number and -1.0 <= value <= 1.0):
                raise ValueError(
                    f"teacher_hold maps action indices to values in [-1, 1], got {key!r} = "
                    f"{value!r}"
                )
        if self.teacher_hold and not self.teacher:
            raise ValueError("teacher_hold needs a teacher")
        if self.teacher_hold_within is not None:
            if not self.teacher_hold:
                raise ValueError("teacher_hold_within needs a teacher_hold")
            if not self.teacher_hold_within > 0:
                raise ValueError(
                    f"teacher_hold_within must be > 0 metres, got {self.teacher_hold_within}"
                )

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """Build from nested plain data (TOML); `ConfigError` names unknown keys and bad values."""
        return codec.from_dict(cls, d)

    def to_dict(self) -> dict[str, Any]:
        return codec.to_dict(self)

    def to_toml(self) -> str:
        return codec.to_toml(self.to_dict())


def _at_least(config: Any, **bounds: int) -> None:
    """Raise `ValueError` (a `ConfigError` through `agents.codec`) naming the first field of
    `config` below its bound."""
    for name, bound in bounds.items():
        value = getattr(config, name)
        if value < bound:
            raise ValueError(f"{name} must be >= {bound}, got {value}")


def load_config(
    algo: str | None, config_file: str | None, overrides: list[str], **options: Any
) -> TrainConfig:
    """Config from defaults <- TOML file <- command-line options <- ``--set`` overrides.

    On the swordfight env the agent's `selfplay_defaults` come first in its ``agent`` table."""
    data: dict[str, Any] = codec.read_toml(config_file) if config_file else {}
    if algo:
        data["algo"] = algo
    data = codec.merge(data, {k: v for k, v in options.items() if v is not None})
    data = codec.merge(data, codec.parse_overrides(overrides))
    if not (data.get("gym_env") or data.get("dataset")):
        name = data.get("algo", TrainConfig.algo)
        try:
            preset = dict(factory(name).selfplay_defaults)
        except KeyError as exc:
            raise ConfigError(str(exc.args[0] if exc.args else exc)) from None
        agent = data.get("agent", {})
        data["agent"] = {**preset, **agent} if isinstance(agent, dict) else agent
    if isinstance(data.get("env", {}), dict):
        try:
            data["env"] = codec.to_dict(SwordfightConfig.from_kwargs(**data.get("env", {})))
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"env: {exc}") from None
    return TrainConfig.from_dict(data)


def resume_config(run_dir: str | Path, overrides: list[str]) -> TrainConfig:
    """The config a run was started with (RUN_DIR/config.toml), with ``--set`` overrides.

    An empty or unreadable file is refused (`ConfigError`), never taken for the defaults: a run
    resumed with them would train another run's length and overwrite the file with them."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.exists():
        raise ConfigError(f"nothing to resume: {path} does not exist")
    data = codec.read_toml(path)  # unreadable or not TOML: a ConfigError naming the file
    if "algo" not in data:
        what = "is empty" if not data else "names no algo"
        raise ConfigError(
            f"cannot resume: {path} {what}, so it is not the config this run was started with "
            f"(the run's checkpoint keeps a copy of that)"
        )
    return TrainConfig.from_dict(codec.merge(data, codec.parse_overrides(overrides)))
