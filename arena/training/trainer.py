"""`arena train`: any registered agent trained by self-play (or on a Gymnasium task), resumably.

`Trainer` builds a run from a `TrainConfig` and a run directory (`arena.training.rundir`): the
agent (through the registry, or from the run's checkpoint on resume), the opponent pool and the
self-play env, the learner's Elo. `fit` then runs the loop the agent's kind calls for
(`arena.training.loops`): online agents learn from collected batches; offline agents from a
trajectory dataset, then, if they are `FineTunable` and ``online_steps`` is set, from their own
self-play games. The trainer never names an algorithm.

Checkpoints are written to a temp file and renamed (`agents.checkpoint.save`), so a crash, a full
disk or Ctrl-C never leaves a broken ``latest.pt``. A run whose directory stops taking writes
(a full disk, a folder made read-only) ends with a `TrainError` that says what failed and which
checkpoint is intact; with ``rescue_dir`` set, the current state is saved there first.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch

import agents
from agents import codec
from agents.base import OfflineAgent
from agents.checkpoint import load, read, save
from agents.errors import CheckpointError, ConfigError
from agents.registry import factory
from arena.env import ENTRY_POINT
from arena.env.core import SwordfightConfig, proprio_names
from arena.env.swordfight_v0 import observation_space as swordfight_observation_space
from arena.training import loops
from arena.training.config import TrainConfig
from arena.training.evaluation import TrainingElo, evaluate_learner, evaluate_learner_on
from arena.training.metrics import MetricsLog
from arena.training.rundir import RunDir, TrainError
from arena.training.selfplay import LATEST, OpponentPool, SelfPlayEnv, make_worker_env
from matches.series import game_seed

Progress = Callable[[dict[str, float]], bool | None]


def _check_device(device: str) -> None:
    """`ConfigError` unless `device` is "auto" or a torch device this machine has."""
    if device == "auto":
        return
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise ConfigError(f"device: expected auto, cpu, cuda or cuda:N, got {device!r}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device: {device!r} asked for, but CUDA is not available here")


def blade_within(env: SwordfightConfig, metres: float) -> Callable[[Any], np.ndarray]:
    """A mask of the swordfight observation rows where the opponent's sword tip is within
    `metres` of the fighter's torso (`TrainConfig.teacher_hold_within`)."""
    names = proprio_names(env.opponent_state)
    if "opp_sword_tip/x" not in names:
        raise ConfigError(
            "teacher_hold_within reads the opponent's sword tip from the swordfight observation "
            "(env.opponent_state = true)"
        )
    tip = slice(names.index("opp_sword_tip/x"), names.index("opp_sword_tip/z") + 1)
    return lambda obs: np.linalg.norm(obs["proprio"][:, tip], axis=1) < metres


class Trainer:
    """One run: builds env, agent, pool; trains; checkpoints; evaluates; resumes."""

    def __init__(
        self,
        config: TrainConfig,
        run_dir: str | Path,
        *,
        resume: bool = False,
        ray: Mapping[str, Any] | None = None,
        runner: Any = None,
    ):
        """``ray``: the collector processes are Ray actors on the cluster this process is
        connected to (`matches.distributed.ray_session`), each reserving these Ray resources
        (see `agents.training.train`); ``runner``: a `matches.tournament.MatchRunner` the
        evaluation games are played on (None: in this process)."""
        self.config, self.run = config, RunDir(run_dir)
        self.ray, self.runner = ray, runner
        cls = factory(config.algo)  # an unknown name raises, listing the available ones
        offline = issubclass(cls, OfflineAgent)
        if offline and not config.dataset:
            raise ConfigError(f"agent {config.algo!r} learns offline: pass --dataset PATH")
        if config.online_steps and not offline:
            raise ConfigError("online_steps is for offline agents; online agents train online")
        if cls.kind == "none":
            raise ConfigError(f"agent {config.algo!r} does not learn")
        if config.workers < -1:
            raise ConfigError(f"workers must be -1 (auto), 0 or more, got {config.workers}")
        try:
            self.env_config = SwordfightConfig.from_kwargs(**config.env)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"env: {exc}") from None
        _check_device(config.device)
        self.run.prepare()
        if resume and not self.run.latest.exists():
            raise TrainError(f"nothing to resume: {self.run.latest} does not exist")
        if not resume and self.run.latest.exists():
            raise TrainError(f"{self.run.root} already holds a run; pass --resume or another --out")
        self.trainer_state: dict[str, Any] = {
            "resumes": 0,
            "last_snapshot": 0,
            "last_eval": 0,
            "last_checkpoint": 0,
            "batches": 0,
        }
        self.pool = OpponentPool(self.run.pool, config.pool, fixed=config.opponent)
        self.selfplay = not (config.gym_env or config.dataset)
        auto = 1 if (os.cpu_count() or 1) >= 2 else 0
        self.workers = (auto if config.workers == -1 else config.workers) if self.selfplay else 0
        if ray is not None and self.workers < 1:
            raise ConfigError("--ray collects with remote workers: pass --workers 1 or more")
        self.env: Any = None
        self._eval_env: Any = None  # a Gymnasium task's evaluation env, built at its first use
        if config.gym_env:
            import gymnasium

            from agents.training import make_gym_env

            try:
                self.env = make_gym_env(config.gym_env, num_envs=config.num_envs, seed=config.seed)
            except gymnasium.error.Error as exc:
                raise ConfigError(f"--env gym:{config.gym_env}: {exc}") from None
        rng_state = self._make_agent(resume)
        if config.demos:
            self._add_demonstrations(config.demos)
        if config.teacher:
            self._set_teacher(config.teacher)
        if self.selfplay:
            for ref in (config.opponent, *config.pool.league):
                if ref:
                    self._entrant("opponent", ref)
        cur = config.curriculum  # the "wins" rule's start distance, kept through resumes
        self.trainer_state.setdefault(
            "start_distance", cur.start_distance(0, self.env_config.start_distance)
        )
        if self.selfplay:
            self.env = self._make_selfplay_env()
        self._restore_rng(rng_state)
        self.elo = TrainingElo(self.run.elo, config.eval.k)
        self.metrics = MetricsLog(self.run.root, resumes=self.trainer_state["resumes"])
        try:
            if resume:  # rows of work after the checkpoint were rolled back with it
                self.metrics.truncate(self._checkpoint_step())
            self._write_config()
        except OSError as exc:
            raise self.write_failure(exc) from None

    def _checkpoint_step(self) -> int:
        """The ``steps`` value of the metrics rows the checkpoint has seen up to (env steps;
        an offline agent's rows count gradient updates)."""
        if isinstance(self.agent, OfflineAgent):
            return int(self.agent.updates)
        return int(self.agent.steps)

    def _write_config(self) -> None:
        """RUN_DIR/config.toml, atomically, once everything accepted the options: on a new run,
        and on a resume only if its overrides changed them."""
        text = self.config.to_toml()
        path = self.run.config
        if not (path.exists() and path.read_text() == text):
            self.run.write_text(path, text)

    @property
    def progress_steps(self) -> int:
        """What `config.steps` counts so far: env steps, or an offline agent's updates."""
        if isinstance(self.agent, OfflineAgent):
            return int(self.trainer_state.get("updates", 0))
        return int(self.agent.steps)

    # -- construction
    @property
    def latest_path(self) -> Path:
        """The learner's weights for env worker processes, rewritten after every update."""
        return self.run.pool / "latest.pt"

    def spaces(self) -> tuple[Any, Any]:
        """The (observation, action) spaces of one env the learner plays."""
        if self.config.gym_env:
            return self.env.observation_space, self.env.action_space
        if self.config.dataset:
            from agents.datasets import TrajectoryDataset

            try:
                ds = TrajectoryDataset(self.config.dataset)
            except (OSError, ValueError) as exc:
                raise ConfigError(f"--dataset {self.config.dataset}: {exc}") from None
            return ds.observation_space, ds.action_space
        return swordfight_observation_space(self.env_config), SelfPlayEnv.ACTION_SPACE

    def _add_demonstrations(self, path: str) -> None:
        """Give the off-policy agent a dataset's transitions to replay (`TrainConfig.demos`);
        every start and resume adds them, as checkpoints do not hold replay contents."""
        from agents.datasets import TrajectoryDataset
        from agents.off_policy import OffPolicyAgent, demonstrations

        if not isinstance(self.agent, OffPolicyAgent):
            raise ConfigError(
                f"demos: {self.config.algo!r} has no replay buffer; only off-policy agents "
                f"(ddpg, sac) replay demonstrations"
            )
        try:
            dataset = TrajectoryDataset(path)
            if (dataset.observation_space, dataset.action_space) != self.spaces():
                raise ValueError(
                    f"recorded in another env (observation space "
                    f"{dataset.observation_space}, action space {dataset.action_space}) than "
                    f"this run's ({', '.join(map(str, self.spaces()))})"
                )
            self.agent.add_demonstrations(demonstrations(dataset))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"demos {path}: {exc}") from None

    def _set_teacher(self, ref: str) -> None:
        """Build the teacher (`TrainConfig.teacher`) and hand it to the agent; every start and
        resume does, as checkpoints do not hold it."""
        from agents.policy import policy_teacher

        if ref == LATEST:
            raise ConfigError("teacher: 'latest' is the learner itself; name another entrant")
        hold = {int(k): float(v) for k, v in self.config.teacher_hold.items()}
        dims = self.agent.action_space.shape[0]
        if any(i >= dims for i in hold):
            raise ConfigError(
                f"teacher_hold: action index {max(hold)} is out of range for the {dims} "
                "action dimensions"
            )
        where = None
        if self.config.teacher_hold_within is not None:
            if self.config.gym_env:
                raise ConfigError("teacher_hold_within is for the swordfight env")
            where = blade_within(self.env_config, self.config.teacher_hold_within)
        self.agent.set_teacher(
            policy_teacher(self._entrant("teacher", ref), ref, hold=hold, where=where)
        )

    def _make_selfplay_env(self):
        cfg = self.config
        if self.workers == 0:  # in this process: the opponent "latest" shares the agent's weights
            return SelfPlayEnv(
                cfg.num_envs,
                self.pool,
                latest=lambda: self.latest_policy,
                seed=cfg.seed,
                config=self.env_config,
                curriculum=cfg.curriculum,
                learner_steps=lambda: self.agent.steps,
                distance=self._distance if cfg.curriculum.distance_rule == "wins" else None,
            )
        if cfg.num_envs % self.workers:
            raise ConfigError(
                f"num_envs ({cfg.num_envs}) must be a multiple of workers ({self.workers})"
            )
        self.save_latest()
        resumes = self.trainer_state["resumes"]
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
                game_seed(cfg.seed, resumes, w),  # a fresh stream per worker and resume
                self.env_config,
                cfg.curriculum,
            )
            for w in range(self.workers)
        ]

    def _entrant(self, role: str, ref: str) -> agents.Policy:
        """The policy `ref` names, for a fixed opponent, a league member or the teacher: a name
        that is no agent, or a checkpoint that does not load, must stop the run before it
        starts, not fall back to self-play."""
        try:
            return self.pool.policy(ref, getattr(self, "latest_policy", None), *self.spaces())
        except (agents.ArenaError, OSError, ValueError) as exc:
            if ref in agents.available():  # an agent that cannot act untrained (dt)
                raise ConfigError(f"{role} {ref!r}: {exc}") from None
            raise ConfigError(
                f"{role} {ref!r} is neither a registered agent "
                f"({', '.join(agents.available())}) nor a checkpoint that loads: {exc}"
            ) from None

    def _distance(self) -> float:
        return float(self.trainer_state["start_distance"])

    def save_latest(self) -> None:
        """The learner's weights (and the curriculum's start distance) for the collectors."""
        save(self.agent, self.latest_path, role="latest", start_distance=self._distance())

    def _make_agent(self, resume: bool) -> Mapping[str, Any] | None:
        """Build (or, resuming, load) the agent; return the RNG state to restore, if any."""
        obs_space, act_space = self.spaces()
        rng_state = None
        if resume:
            try:
                agent = load(
                    self.run.latest,
                    observation_space=obs_space,
                    action_space=act_space,
                    device=self.config.device,
                    resume=True,  # a play-only export has no optimiser states to go on with
                    config=self.config.agent,  # a later leg's `--set agent.KEY=...` applies
                )
            except CheckpointError as exc:
                raise TrainError(f"cannot resume: {exc}") from None
            extra = read(self.run.latest).get("extra", {})
            self.trainer_state.update(extra.get("trainer", {}))
            self.trainer_state["resumes"] += 1
            rng_state = extra.get("rng")
        else:
            torch.manual_seed(self.config.seed)
            cls = factory(self.config.algo)
            kwargs: dict[str, Any] = {"device": self.config.device, "seed": self.config.seed}
            if cls.config_class is not None:
                kwargs["config"] = codec.from_dict(
                    cls.config_class, self.config.agent, where="agent."
                )
            elif self.config.agent:
                raise ConfigError(f"agent {self.config.algo!r} takes no options")
            agent = agents.make(self.config.algo, obs_space, act_space, **kwargs)
        self.agent = agent
        if self.selfplay:  # the pool's "latest" opponent shares the weights (in this process)
            self.latest_policy = agent.policy()
        return rng_state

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
        """Write RUN_DIR/checkpoints/latest.pt atomically; a full disk or an unwritable folder
        raises `TrainError` (`write_failure`) and leaves the previous checkpoint intact."""
        try:
            path = self._save_state(self.run.latest)
            self.run.write_json(self.run.elo, self.elo.state())
        except OSError as exc:
            raise self.write_failure(exc) from None
        self.trainer_state["last_checkpoint"] = self.agent.steps
        return path

    def _save_state(self, path: Path) -> Path:
        return save(
            self.agent,
            path,
            trainer=dict(self.trainer_state),
            rng=self._rng_state(),
            config=self.config.to_toml(),
        )

    def write_failure(self, exc: OSError) -> TrainError:
        """The error that ends a run which can no longer write its directory (a full disk, a
        folder made read-only): what failed, which checkpoint is intact, and, if the config's
        ``rescue_dir`` asks for it, where the current state was saved instead."""
        st = self.trainer_state
        where = exc.filename or self.run.root
        text = f"training stopped: cannot write {where} ({exc.strerror or exc})"
        if self.run.latest.exists():
            step = f", step {st['last_checkpoint']}" if st["last_checkpoint"] else ""
            text += f"; the previous checkpoint is intact ({self.run.latest}{step})"
        else:
            text += "; no checkpoint was written yet"
        rescue = self.config.rescue_dir
        if rescue:
            try:
                path = self._save_state(Path(rescue) / "latest.pt")
            except OSError as again:
                text += f"; the rescue save to {rescue} failed too ({again.strerror or again})"
            else:
                text += (
                    f"; saved the current state (step {self.progress_steps}) to {path}: "
                    f"copy it to {self.run.latest} to resume from it"
                )
        return TrainError(text)

    # -- evaluation
    def evaluate(self) -> dict[str, float]:
        """Play the learner against recent snapshots and the baselines; update its Elo. On a
        Gymnasium task: ``eval/return``, the greedy return over ``eval.episodes`` episodes
        seeded with ``eval.seed`` (the same episodes at every evaluation)."""
        if self.config.gym_env:
            return self._evaluate_gym()
        ecfg, step = self.config.eval, self.agent.steps
        obs_space, act_space = self.spaces()
        learner = self.agent.policy()
        recent = self.pool.snapshots()[-ecfg.snapshots :] if ecfg.snapshots else []  # ([-0:]: all)
        refs = [*ecfg.baselines, *(str(p) for p in recent)]
        pool = self.pool
        before = self.elo.state()
        options = dict(
            env_config=self.config.env,
            games=ecfg.games,
            max_steps=ecfg.max_steps,
            seed=self.config.seed,
            step=step,
            record=str(self.run.recordings / f"eval_{step:010d}.rrd") if ecfg.record else None,
        )
        try:
            if self.runner is not None:  # as match jobs: the learner from its latest.pt
                self.save_latest()
                named = [(pool.name_of(r), r) for r in refs]
                scores = evaluate_learner_on(
                    self.runner, str(self.latest_path), named, self.elo, **options
                )
            else:
                opponents = [
                    (pool.name_of(r), pool.policy(r, learner, obs_space, act_space)) for r in refs
                ]
                scores = evaluate_learner(learner, opponents, self.elo, **options)
        except BaseException:  # Ctrl-C: the checkpoint saved next must not hold half of it
            self.elo.restore(before)
            raise
        self.trainer_state["last_eval"] = step
        for old in sorted(self.run.recordings.glob("eval_*.rrd"))[: -ecfg.keep_recordings or None]:
            old.unlink(missing_ok=True)  # recordings must not grow without bound
        self.run.write_json(self.run.elo, self.elo.state())
        out = {"elo/learner": self.elo.rating}
        baselines = [pool.name_of(ref) for ref in ecfg.baselines]  # (a checkpoint: its stem)
        for name in baselines:
            out[f"eval/score_vs_{name}"] = sum(scores[name]) / len(scores[name])
        if baselines:  # what `arena tune` scores a swordfight trial by
            out["eval/score_vs_baselines"] = sum(
                out[f"eval/score_vs_{n}"] for n in baselines
            ) / len(baselines)
        return out

    def _evaluate_gym(self) -> dict[str, float]:
        from agents.training import evaluate, make_gym_env

        ecfg = self.config.eval
        if self._eval_env is None:
            self._eval_env = make_gym_env(self.config.gym_env, num_envs=1, seed=ecfg.seed)
        mean_return = evaluate(self.agent, self._eval_env, ecfg.episodes, seed=ecfg.seed)
        self.trainer_state["last_eval"] = self.agent.steps
        return {"eval/return": mean_return}

    def probe_start(self) -> dict[str, float]:
        """The "wins" curriculum: greedy games against `still` from the current start; a score
        of at least ``promote_at`` moves the start out by ``distance_increment``."""
        from matches.match import EnvSpec
        from matches.series import SeriesSummary, game_seed, play_series

        cur, st, step = self.config.curriculum, self.trainer_state, self.agent.steps
        st["last_probe"] = step
        distance, target = self._distance(), self.env_config.start_distance
        env = {
            **self.config.env,
            "start_distance": distance,
            "max_steps": self.config.eval.max_steps,
        }
        obs_space, act_space = self.spaces()
        still = self.pool.policy("still", self.latest_policy, obs_space, act_space)
        results = play_series(
            EnvSpec(ENTRY_POINT, env),
            self.agent.policy(),
            still,
            cur.probe_games,
            seed=game_seed(self.config.seed, step, 1),
            names=("learner", "still"),
        )
        score = SeriesSummary.of(results).score
        if score >= cur.promote_at and distance < target:
            st["start_distance"] = min(target, distance + cur.distance_increment)
        return {"curriculum/probe_score": score}

    def final_evaluation_due(self) -> bool:
        """Whether the run reached its step target and was not evaluated at its last step.

        Every run that reaches its target ends with an evaluation (unless ``eval.every`` is 0),
        so a run shorter than ``eval.every`` still gets its Elo and a recording; a run whose
        last periodic evaluation fell on that step, or a resumed run that already has its final
        one, is not evaluated again. Offline agents are evaluated in their self-play
        fine-tuning only (their dataset may come from another env)."""
        cfg, st = self.config, self.trainer_state
        if not cfg.eval.every:
            return False
        if isinstance(self.agent, OfflineAgent):
            online = st.get("online_steps", 0)
            return 0 < cfg.online_steps <= online and st.get("last_online_eval") != online
        steps = self.agent.steps
        return steps >= cfg.steps and st["last_eval"] != steps

    def _final_evaluation(self, progress: Progress | None) -> None:
        m = self.evaluate()
        if isinstance(self.agent, OfflineAgent):  # steps as in its fine-tuning's metrics
            st = self.trainer_state
            st["last_online_eval"] = st["online_steps"]
            m = {"steps": float(self.agent.updates), "online/steps": float(st["online_steps"]), **m}
        else:
            m = {"steps": float(self.agent.steps), **m}
        self.metrics.write(m)
        if progress:
            progress(m)

    # -- the loop
    def fit(self, progress: Progress | None = None) -> dict[str, Any]:
        """Train until `config.steps`, evaluate once more if the last step has no evaluation
        (`final_evaluation_due`); return a summary. Ctrl-C saves a checkpoint first.

        ``progress(metrics)`` is called after every batch (and with the final evaluation's
        metrics); returning True stops training early (a checkpoint is still written, and no
        final evaluation is played: the run did not reach its target)."""
        try:
            if isinstance(self.agent, OfflineAgent):
                loops.fit_offline(self, progress)
            else:
                loops.fit_online(self, progress)
            if self.final_evaluation_due():
                self._final_evaluation(progress)
        except KeyboardInterrupt:
            self.save_checkpoint()
            raise
        except OSError as exc:  # the run directory stopped taking writes (metrics, pool, ...)
            raise self.write_failure(exc) from None
        except Exception as exc:
            # Ctrl-C (or `kill`) landing inside a library's context manager can come out as the
            # error its cleanup raised (tensordict's `to_module` does); it is still a stop.
            if not _interrupted(exc):
                raise
            self.save_checkpoint()
            raise KeyboardInterrupt from exc
        self.save_checkpoint()
        return {
            "steps": self.agent.steps,
            "checkpoint": str(self.run.latest),
            "elo": self.elo.rating,
            "run_dir": str(self.run.root),
            "algo": self.config.algo,
        }


def _interrupted(exc: BaseException) -> bool:
    """Whether `exc` was raised while a KeyboardInterrupt was being handled."""
    seen: set[int] = set()
    cause = exc.__context__
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            return True
        seen.add(id(cause))
        cause = cause.__context__
    return False
