"""The training loops `Trainer.fit` runs, one per kind of agent.

- `fit_online`: the torchrl collector loop (`agents.training.train`) over the self-play env or a
  Gymnasium task; after every batch the pool gets its snapshot, the learner its evaluation
  (games, or on a Gymnasium task its greedy return) and the run its checkpoint when they are
  due.
- `fit_offline`: gradient updates on batches sampled from a trajectory dataset; then, for a
  `FineTunable` agent with ``online_steps``, `finetune_by_selfplay`.
- `finetune_by_selfplay`: rounds of `num_envs` self-play games against the pool, played with
  exploration; the learner's episodes go to RUN_DIR/online, then ``online_utd`` updates per env
  step played (`FineTunable.finetune_round`).
"""

from __future__ import annotations

import logging
import math
import os
import time
from typing import TYPE_CHECKING

import numpy as np
import torch

from agents.base import FineTunable
from agents.datasets import TrajectoryDataset, TrajectoryWriter
from agents.errors import ConfigError
from arena.env import ENTRY_POINT
from arena.env.swordfight_v0 import observation_space as swordfight_observation_space
from arena.training.rundir import TrainError
from arena.training.selfplay import LATEST, SelfPlayEnv, batch_stats
from matches.series import colours, game_seed

if TYPE_CHECKING:
    from arena.training.trainer import Progress, Trainer

log = logging.getLogger(__name__)


def fit_online(trainer: Trainer, progress: Progress | None) -> None:
    """Collect and learn until ``config.steps`` env steps."""
    from agents.training import train

    cfg, st, agent = trainer.config, trainer.trainer_state, trainer.agent
    remaining = cfg.steps - agent.steps
    if remaining <= 0:
        return
    base_rewards = trainer.env_config.rewards

    def callback(m: dict[str, float]) -> bool:
        steps = agent.steps
        st["batches"] += 1
        if trainer.selfplay:
            cur = cfg.curriculum
            if cur.distance_rule == "wins" and steps >= cur.stand_steps:
                if steps - st.get("last_probe", 0) >= cur.probe_every:
                    m.update(trainer.probe_start())
            if trainer.workers:  # the workers follow this file (policy, steps, start distance)
                trainer.save_latest()
            rewards = cur.rewards(steps, base_rewards)
            m["curriculum/shaping"] = rewards.shaping
            m["curriculum/hit"] = rewards.hit
            m["curriculum/start_distance"] = (
                st["start_distance"]
                if cur.distance_rule == "wins"
                else cur.start_distance(steps, trainer.env_config.start_distance)
            )
            if cfg.opponent is None and steps - st["last_snapshot"] >= cfg.pool.snapshot_every:
                trainer.pool.add(agent)
                st["last_snapshot"] = steps
            if cfg.eval.every and steps - st["last_eval"] >= cfg.eval.every:
                m.update(trainer.evaluate())
            m["elo/learner"] = trainer.elo.rating
        elif cfg.eval.every and steps - st["last_eval"] >= cfg.eval.every:  # a Gymnasium task
            m.update(trainer.evaluate())
        if steps - st["last_checkpoint"] >= cfg.checkpoint_every:
            trainer.save_checkpoint()
        trainer.metrics.write(m)
        return bool(progress(m)) if progress else False

    frames = max(cfg.frames_per_batch // cfg.num_envs, 1) * cfg.num_envs
    total = math.ceil(remaining / frames) * frames
    threads = torch.get_num_threads()
    if trainer.workers:  # leave the collector processes their cores
        torch.set_num_threads(max(1, min(threads, (os.cpu_count() or 1) - trainer.workers)))
    try:
        train(
            agent,
            trainer.env,
            total_frames=total,
            frames_per_batch=frames,
            seed=game_seed(cfg.seed, st["resumes"]),
            callback=callback,
            batch_metrics=batch_stats if trainer.selfplay else None,
            ray=trainer.ray,
        )
    finally:
        torch.set_num_threads(threads)


def fit_offline(trainer: Trainer, progress: Progress | None) -> None:
    """``config.steps`` gradient updates on the dataset, then self-play fine-tuning if asked."""
    cfg, st, agent = trainer.config, trainer.trainer_state, trainer.agent
    ds = TrajectoryDataset(cfg.dataset)
    agent.prepare(ds)
    slice_len = cfg.slice_len or agent.context_len
    gen = torch.Generator().manual_seed(game_seed(cfg.seed, st["resumes"]))
    st.setdefault("updates", 0)  # for offline agents `steps` counts gradient updates
    while st["updates"] < cfg.steps:
        metrics = agent.update(ds.sample(cfg.batch_size, slice_len, generator=gen))
        st["updates"] += 1
        if st["updates"] % 50 == 0 or st["updates"] == cfg.steps:
            m = {"steps": float(st["updates"]), **{k: float(v) for k, v in metrics.items()}}
            trainer.metrics.write(m)
            if progress and progress(m):
                break
        if st["updates"] - st["last_checkpoint"] >= cfg.checkpoint_every:
            trainer.save_checkpoint()
            st["last_checkpoint"] = st["updates"]
    if cfg.online_steps and st["updates"] >= cfg.steps:
        if not isinstance(agent, FineTunable):
            raise ConfigError(f"agent {cfg.algo!r} has no online fine-tuning")
        finetune_by_selfplay(trainer, ds, progress)


def finetune_by_selfplay(trainer: Trainer, ds: TrajectoryDataset, progress: Progress | None):
    """Fine-tune a `FineTunable` agent on its own self-play games (see the module docstring)."""
    from matches.match import EnvSpec, play_match

    cfg, st, agent, pool = trainer.config, trainer.trainer_state, trainer.agent, trainer.pool
    obs_space, act_space = ds.observation_space, ds.action_space
    if (
        obs_space != swordfight_observation_space(trainer.env_config)
        or act_space != SelfPlayEnv.ACTION_SPACE
    ):
        raise ConfigError(
            f"the dataset {cfg.dataset} is not from this swordfight env "
            f"(observation space {obs_space}); online fine-tuning plays the swordfight env"
        )
    for key in ("online_steps", "online_games", "last_online_snapshot", "last_online_eval"):
        st.setdefault(key, 0)
    st.setdefault("last_online_checkpoint", 0)
    spec = EnvSpec(ENTRY_POINT, cfg.env)
    rng = np.random.default_rng([cfg.seed, 17, st["resumes"]])
    capacity = max(1_000_000, 2 * (cfg.online_steps + cfg.num_envs * trainer.env_config.max_steps))
    try:
        writer = TrajectoryWriter(trainer.run.online, obs_space, act_space, max_steps=capacity)
    except (OSError, RuntimeError, ValueError) as exc:
        raise TrainError(f"cannot open the online dataset {trainer.run.online}: {exc}") from None
    try:
        while st["online_steps"] < cfg.online_steps:
            t0 = time.perf_counter()
            learner = agent.policy()
            episodes, scores, played = [], [], 0
            for _ in range(cfg.num_envs):
                ref = pool.sample(rng)
                try:
                    opponent = pool.policy(ref, learner, obs_space, act_space)
                except (OSError, ValueError) as exc:  # a snapshot deleted or unreadable
                    log.warning("opponent %s unavailable (%s); playing the learner", ref, exc)
                    ref, opponent = LATEST, learner
                name = pool.name_of(ref)
                game = st["online_games"]
                result = play_match(
                    spec,
                    learner,
                    opponent,
                    seed=game_seed(cfg.seed, game),
                    a_colour=colours(game)[0],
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
                m = agent.finetune_round(episodes, writer, ds, updates, cfg.batch_size)
            except OSError as exc:
                raise TrainError(f"could not write the online dataset: {exc}") from None
            st["online_steps"] += played
            steps = st["online_steps"]
            m["online/steps"] = float(steps)
            m["selfplay/win_rate"] = float(np.mean(scores))
            m["time/fps"] = played / (time.perf_counter() - t0)
            if (
                cfg.opponent is None
                and steps - st["last_online_snapshot"] >= cfg.pool.snapshot_every
            ):
                pool.add(agent)
                st["last_online_snapshot"] = steps
            if cfg.eval.every and steps - st["last_online_eval"] >= cfg.eval.every:
                m.update(trainer.evaluate())
                st["last_online_eval"] = steps
            m["elo/learner"] = trainer.elo.rating
            trainer.metrics.write({"steps": float(agent.updates), **m})  # gradient updates in all
            if steps - st["last_online_checkpoint"] >= cfg.checkpoint_every:
                trainer.save_checkpoint()
                st["last_online_checkpoint"] = steps
            if progress and progress(m):
                break
    finally:
        writer.close()
