"""Learning curves of every agent on Gymnasium Pendulum-v1, with Stable-Baselines3 as the peer.

    python benchmarks/learn.py [--algos sac,sb3-sac,ddpg,sb3-ddpg,dt,ppo,sb3-ppo,i2a-ppo]
        [--steps 20000 | --steps sac=20000,ppo=100000] [--eval-every sac=2000,...]
        [--eval-episodes 10] [--seed 0] [--threads 1] [--out results.json] [--plot curves.png]
        [--dataset DIR]
    python benchmarks/learn.py --algos ppo,sac,ddpg --speed-rounds 3 [--env Hopper-v5]

Each algorithm trains on Pendulum-v1 (200-step episodes that end by truncation only, so the
"bootstrap on truncated" path is exercised). Every ``--eval-every`` env steps it prints the greedy
policy's mean return over ``--eval-episodes`` episodes (`agents.training.evaluate`, the same
seeded start states at every point and for every algorithm) and the training wall time so far,
evaluation excluded. Targets (the issue's): SAC and DDPG >= -200 within 20k steps; PPO and
I2A-PPO >= -300 within 200k; the Decision Transformer, trained offline on SAC's data, >= -250.

- **Peers.** ``sb3-sac``, ``sb3-ddpg`` and ``sb3-ppo`` run Stable-Baselines3 with the
  hyper-parameters of ours (`SAC_CONFIG`, `DDPG_CONFIG`, `PPO_CONFIG`: network sizes, learning
  rates, batch/minibatch size, gamma, buffer, rollout length, epochs, warm-up, exploration
  noise, number of envs, update schedule, observation normalisation via `VecNormalize`),
  evaluated through the same `evaluate` on the same env. The table gives our wall time per 10k
  env steps divided by theirs (target <= 1.0) and both returns at the same steps.
  Run ours and the peer back to back (``--algos sac,sb3-sac``) so both see the same machine load.
- **Decision Transformer.** ``sac`` writes what it learned from into a `TrajectoryWriter` dataset
  (``--dataset``): every episode of its replay buffer (uniform warm-up, then its stochastic policy
  as it improved), plus stochastic rollouts of the checkpoints saved at each evaluation point, so
  returns spread from random to expert. ``dt`` then `fit`s on it (``--steps dt=N`` counts gradient
  steps) and is evaluated conditioned on the best return in the data. ``dt`` without a dataset
  runs ``sac`` first.
- ``--threads`` sets ``torch.set_num_threads`` for us and SB3 alike (one process).
- ``--out`` merges this run's results into the JSON file (keyed by algorithm), with the load
  average before and after each algorithm; ``--plot`` draws every curve in that file.
  ``--algos ""`` runs nothing and prints the table (and plot) of what ``--out`` holds.
- **Speed** (``--speed-rounds R``): no curves; ours and its peer train alternately, R rounds of
  `SPEED_STEPS` env steps a side, and the median of the rounds' time ratios is the figure
  (into ``OUT_speed.json``, keyed by task: ``--env`` picks another Gymnasium task). A curve
  run's "ours / SB3 time" compares two runs minutes apart, on a shared machine whose speed
  drifts by tens of percent in that time.

Not part of CI.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.transforms import Compose, RewardSum, StepCounter

from agents import checkpoint
from agents.datasets import TrajectoryDataset, TrajectoryWriter
from agents.ddpg import DDPGAgent, DDPGConfig
from agents.decision_transformer import DecisionTransformerAgent, DTConfig, DTPolicy
from agents.i2a_ppo import I2AAgent, I2AConfig
from agents.ppo import PPOAgent, PPOConfig
from agents.sac import SACAgent, SACConfig
from agents.training import evaluate, make_gym_env, train

ENV_ID = "Pendulum-v1"
EPISODE_LEN = 200  # Pendulum-v1's TimeLimit

# ----------------------------------------------------------------------------------------------
# Settings: ours, and the peer's translation of them
# ----------------------------------------------------------------------------------------------

#: rl-zoo's Pendulum SAC learning rate (1e-3) for actor, critics and alpha alike (SB3 has one
#: learning rate), 1k warm-up steps (the budget is 20k). ``hidden=(256,)`` after the 256-wide
#: encoder layer gives the usual two hidden layers of 256 (cleanrl's and SB3's), not three.
SAC_CONFIG = SACConfig(
    actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3, warmup_steps=1_000, hidden=(256,)
)
#: cleanrl's DDPG (two hidden layers of 256, as above) with its 5k warm-up steps. With only 1k
#: (SAC's setting) the actor saturates at one action bound within the first few hundred gradient
#: steps, while the critic is still flat in the action, and never recovers (greedy return stuck
#: at -1414.5 for 20k steps): Adam turns the critic's tiny but consistent dQ/da into full-size
#: steps, and tanh's vanishing gradient keeps the actor at the bound.
DDPG_CONFIG = DDPGConfig(warmup_steps=5_000, hidden=(256,))
#: Off-policy schedule: collect one episode, then take `utd_ratio` gradient steps per env step.
OFF_POLICY_FRAMES = EPISODE_LEN
#: rl-zoo's Pendulum PPO (gamma 0.9, lr 1e-3, 4 envs x 1024 steps, 10 epochs of minibatch 64),
#: without its gSDE exploration (our PPO has a state-independent std); two hidden layers of 64
#: (the encoder's, then ``hidden``), SB3's default.
PPO_CONFIG = PPOConfig(
    gamma=0.9, gae_lambda=0.95, lr=1e-3, epochs=10, minibatch_size=64, hidden=(64,)
)
PPO_ENVS, PPO_STEPS_PER_ENV = 4, 1024
#: I2A: PPO's settings plus the imagination's defaults.
I2A_CONFIG = I2AConfig(**dataclasses.asdict(PPO_CONFIG))
#: A small DT for a 2-core CPU (the paper's 128-wide, K=20 model costs ~0.6 s per step here):
#: 64 wide, K=10 (Pendulum is Markov in its observation), shorter warm-up and a higher lr than
#: the paper's 10k steps at 1e-4, for a couple of thousand gradient steps.
DT_CONFIG = DTConfig(context_len=10, embed_dim=64, encoder_dim=64, lr=3e-4, warmup_steps=200)
#: Stochastic rollouts of each SAC checkpoint added to the DT dataset.
DT_SNAPSHOT_EPISODES = 10

TARGETS = {
    "sac": -200.0,
    "sb3-sac": -200.0,
    "ddpg": -200.0,
    "sb3-ddpg": -200.0,
    "ppo": -300.0,
    "sb3-ppo": -300.0,
    "i2a-ppo": -300.0,
    "dt": -250.0,
}
DEFAULT_STEPS = {
    "sac": 20_000,
    "sb3-sac": 20_000,
    "ddpg": 20_000,
    "sb3-ddpg": 20_000,
    "ppo": 200_000,
    "sb3-ppo": 200_000,
    "i2a-ppo": 200_000,
    "dt": 2_000,  # gradient steps
}
DEFAULT_EVAL_EVERY = {
    "sac": 2_000,
    "sb3-sac": 2_000,
    "ddpg": 2_000,
    "sb3-ddpg": 2_000,
    "ppo": 10_000,
    "sb3-ppo": 10_000,
    "i2a-ppo": 10_000,
    "dt": 250,
}
#: The peer each of ours is compared with.
PEER = {"sac": "sb3-sac", "ddpg": "sb3-ddpg", "ppo": "sb3-ppo"}
ALGOS = list(TARGETS)


ON_POLICY = ("ppo", "sb3-ppo", "i2a-ppo")


def frames_per_batch(algo: str) -> int:
    return PPO_ENVS * PPO_STEPS_PER_ENV if algo in ON_POLICY else OFF_POLICY_FRAMES


def num_envs(algo: str) -> int:
    return PPO_ENVS if algo in ON_POLICY else 1


# ----------------------------------------------------------------------------------------------
# Curves
# ----------------------------------------------------------------------------------------------


class Curve:
    """Greedy evaluations at batch boundaries, and the training wall time without them."""

    def __init__(self, algo: str, eval_every: int, batch: int, evaluate_fn: Callable[[], float]):
        self.algo, self.evaluate_fn = algo, evaluate_fn
        # Whole batches, so ours and the peer evaluate at exactly the same env steps.
        self.every = max(1, math.ceil(eval_every / batch)) * batch
        self.next = self.every
        self.points: list[dict[str, float]] = []
        self.eval_s = 0.0
        self.start = time.perf_counter()

    def train_s(self) -> float:
        return time.perf_counter() - self.start - self.eval_s

    def maybe_eval(self, steps: int, force: bool = False) -> None:
        if steps < self.next and not force:
            return
        if self.points and self.points[-1]["steps"] == steps:
            return
        train_s = self.train_s()
        tic = time.perf_counter()
        ret = self.evaluate_fn()
        self.eval_s += time.perf_counter() - tic
        self.points.append({"steps": steps, "return": ret, "train_s": train_s})
        print(f"{self.algo:>8} {steps:>9} {ret:>10.1f} {train_s:>10.1f}", flush=True)
        while self.next <= steps:
            self.next += self.every


def header(algo: str, what: str) -> None:
    print(f"\n== {algo} on {ENV_ID}: {what}")
    print(f"{'algo':>8} {'steps':>9} {'return':>10} {'train s':>10}", flush=True)


def close(env: EnvBase) -> None:
    """Close `env` and restore our thread count: torchrl's batched envs raise
    ``torch.get_num_threads()`` when they close (they assume their workers held threads), which
    would leave every later run (ours or SB3's) with more threads than ``--threads``."""
    threads = torch.get_num_threads()
    if not env.is_closed:
        env.close()
    torch.set_num_threads(threads)


def eval_env(episodes: int, seed: int) -> EnvBase:
    """One sub-env per evaluation episode (all episodes run in one batched pass)."""
    return make_gym_env(ENV_ID, num_envs=episodes, seed=seed)


# ----------------------------------------------------------------------------------------------
# Ours: SAC, DDPG, PPO, I2A-PPO
# ----------------------------------------------------------------------------------------------


def build(algo: str, env: EnvBase, seed: int):
    obs, act = env.observation_space, env.action_space
    if algo == "sac":
        return SACAgent(obs, act, SAC_CONFIG, seed=seed, device="cpu")
    if algo == "ddpg":
        return DDPGAgent(obs, act, DDPG_CONFIG, seed=seed, device="cpu")
    if algo == "ppo":
        return PPOAgent(obs, act, PPO_CONFIG, seed=seed, device="cpu")
    if algo == "i2a-ppo":
        return I2AAgent(obs, act, I2A_CONFIG, seed=seed, device="cpu")
    raise KeyError(algo)


def run_ours(algo: str, steps: int, args, ckpt_dir: Path | None = None) -> tuple[dict, Any]:
    """Train one of our online agents; checkpoints at each evaluation go to `ckpt_dir`."""
    env = make_gym_env(ENV_ID, num_envs=num_envs(algo), seed=args.seed)
    ev = eval_env(args.eval_episodes, args.seed + 1000)
    agent = build(algo, env, args.seed)
    batch = frames_per_batch(algo)
    steps = math.ceil(steps / batch) * batch
    curve = Curve(
        algo,
        args.eval_every[algo],
        batch,
        lambda: evaluate(agent, ev, args.eval_episodes, seed=args.seed + 1),
    )
    header(algo, f"{steps} env steps, {num_envs(algo)} env(s), seed {args.seed}")

    def on_batch(m: dict[str, float]) -> None:
        frames = int(m["frames"])
        before = len(curve.points)
        curve.maybe_eval(frames, force=frames >= steps)
        if ckpt_dir is not None and len(curve.points) > before:
            tic = time.perf_counter()
            checkpoint.save(agent, ckpt_dir / f"{algo}_{frames:07d}.pt", env=ENV_ID)
            curve.eval_s += time.perf_counter() - tic

    threads = torch.get_num_threads()
    train(agent, env, total_frames=steps, frames_per_batch=batch, seed=args.seed, callback=on_batch)
    torch.set_num_threads(threads)  # the collector's shutdown closes `env` (see `close`)
    close(ev)
    result = summarise(algo, curve, steps)
    result["config"] = dataclasses.asdict(agent.config)
    result["schedule"] = {"num_envs": num_envs(algo), "frames_per_batch": batch}
    result["gradient_steps"] = int(getattr(agent, "updates", 0))
    close(env)
    return result, agent


# ----------------------------------------------------------------------------------------------
# The peer: Stable-Baselines3 with our settings
# ----------------------------------------------------------------------------------------------


class SB3Module(TensorDictModuleBase):
    """An SB3 model as a tensordict policy for `evaluate`: normalises observations with its
    `VecNormalize` statistics, acts greedily, maps its env-space action back to [-1, 1]."""

    def __init__(self, model, vecnorm, action_space: gym.spaces.Box):
        super().__init__()
        self.model, self.vecnorm = model, vecnorm
        self.low, self.high = action_space.low, action_space.high
        self.in_keys, self.out_keys = ["observation"], ["action"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        obs = td["observation"].reshape(-1, *self.model.observation_space.shape).numpy()
        action, _ = self.model.predict(self.vecnorm.normalize_obs(obs), deterministic=True)
        scaled = 2.0 * (action - self.low) / (self.high - self.low) - 1.0  # (B, A) in [-1, 1]
        td["action"] = torch.as_tensor(scaled, dtype=torch.float32).reshape(
            *td.batch_size, *self.low.shape
        )
        return td


def sb3_learning_starts(cfg) -> int:
    """SB3's ``learning_starts`` that takes the gradient steps ours takes. Ours learns from the
    batch that brings the stored steps to ``warmup_steps``; SB3 trains after a rollout only
    once ``num_timesteps > learning_starts``, so ``learning_starts=warmup_steps`` skips that
    batch: 1,000 gradient steps against our 1,200 in SAC's 2,000-step speed round, 5,000 against
    5,200 in DDPG's. One less lines the two up (SB3 then acts uniformly for one step less)."""
    return cfg.warmup_steps - 1


def sb3_model(algo: str, seed: int, env_id: str = ENV_ID):
    """Stable-Baselines3's `algo` (``sb3-sac``, ``sb3-ddpg``, ``sb3-ppo``) with our settings, on
    its own vectorised `env_id`; returns ``(model, venv, hidden)``."""
    from stable_baselines3 import DDPG, PPO, SAC
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import VecNormalize

    n = num_envs(algo)
    cfg = {"sb3-sac": SAC_CONFIG, "sb3-ddpg": DDPG_CONFIG}.get(algo, PPO_CONFIG)
    venv = make_vec_env(env_id, n_envs=n, seed=seed)
    # Our encoders normalise observations with running statistics (clipped at 10 std) and
    # leave rewards alone; VecNormalize does the same for SB3 (for SAC it normalises replay
    # samples with the current statistics, as our encoders do).
    venv = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0, gamma=cfg.gamma)
    # Our nets are ObsEncoder (Linear + ReLU) then an MLP of `hidden`: one more hidden layer.
    hidden = [cfg.encoder_dim, *cfg.hidden]
    if algo == "sb3-sac":
        if not (cfg.actor_lr == cfg.critic_lr == cfg.alpha_lr):
            raise ValueError("SB3's SAC has one learning rate; make SAC_CONFIG's lrs equal")
        model = SAC(
            "MlpPolicy",
            venv,
            learning_rate=cfg.actor_lr,
            buffer_size=cfg.buffer_size,
            learning_starts=sb3_learning_starts(cfg),
            batch_size=cfg.batch_size,
            tau=cfg.tau,
            gamma=cfg.gamma,
            # Our schedule: one episode collected, then one gradient step per env step.
            train_freq=(OFF_POLICY_FRAMES, "step"),
            gradient_steps=int(OFF_POLICY_FRAMES * cfg.utd_ratio),
            ent_coef=f"auto_{cfg.alpha_init}",
            target_entropy="auto",  # -|A|, as ours
            policy_kwargs={"net_arch": {"pi": hidden, "qf": hidden}},
            seed=seed,
            device="cpu",
        )
    elif algo == "sb3-ddpg":
        if cfg.actor_lr != cfg.critic_lr:
            raise ValueError("SB3's DDPG has one learning rate; make DDPG_CONFIG's lrs equal")
        dims = venv.action_space.shape[0]
        model = DDPG(
            "MlpPolicy",
            venv,
            learning_rate=cfg.actor_lr,
            buffer_size=cfg.buffer_size,
            learning_starts=sb3_learning_starts(cfg),  # uniform random actions until then
            batch_size=cfg.batch_size,
            tau=cfg.tau,
            gamma=cfg.gamma,
            train_freq=(OFF_POLICY_FRAMES, "step"),
            gradient_steps=int(OFF_POLICY_FRAMES * cfg.utd_ratio),
            # Gaussian noise of our std on the [-1, 1] actions (SB3 adds it before unscaling)
            action_noise=NormalActionNoise(np.zeros(dims), np.full(dims, cfg.exploration_noise)),
            policy_kwargs={"net_arch": {"pi": hidden, "qf": hidden}},
            seed=seed,
            device="cpu",
        )
    else:
        model = PPO(
            "MlpPolicy",
            venv,
            learning_rate=cfg.lr,
            n_steps=PPO_STEPS_PER_ENV,
            batch_size=cfg.minibatch_size,
            n_epochs=cfg.epochs,
            gamma=cfg.gamma,
            gae_lambda=cfg.gae_lambda,
            clip_range=cfg.clip_epsilon,
            ent_coef=cfg.entropy_coeff,
            vf_coef=cfg.critic_coeff,
            max_grad_norm=cfg.max_grad_norm,
            normalize_advantage=cfg.normalize_advantage,
            policy_kwargs={
                "net_arch": {"pi": hidden, "vf": hidden},
                "activation_fn": torch.nn.Tanh,
                "log_std_init": cfg.init_log_std,
            },
            seed=seed,
            device="cpu",
        )
    return model, venv, hidden


def run_sb3(algo: str, steps: int, args) -> dict:
    from stable_baselines3.common.callbacks import BaseCallback

    n = num_envs(algo)
    batch = frames_per_batch(algo)
    steps = math.ceil(steps / batch) * batch
    model, venv, hidden = sb3_model(algo, args.seed)
    ev = eval_env(args.eval_episodes, args.seed + 1000)
    module = SB3Module(model, venv, venv.action_space)
    curve = Curve(
        algo,
        args.eval_every[algo],
        batch,
        lambda: evaluate(module, ev, args.eval_episodes, seed=args.seed + 1),
    )

    class OnRollout(BaseCallback):
        # A rollout starts right after the previous `train()`: the model has learned from every
        # step so far, the same point at which our `train` callback evaluates.
        def _on_rollout_start(self) -> None:
            if self.num_timesteps:
                curve.maybe_eval(self.num_timesteps)

        def _on_step(self) -> bool:
            return True

    header(algo, f"{steps} env steps, {n} env(s), seed {args.seed} (stable-baselines3)")
    curve.start = time.perf_counter()
    model.learn(total_timesteps=steps, callback=OnRollout())
    curve.maybe_eval(model.num_timesteps, force=True)
    close(ev)
    result = summarise(algo, curve, steps)
    result["config"] = {
        k: (str(v) if not isinstance(v, int | float | str | bool | type(None)) else v)
        for k, v in {
            "learning_rate": model.learning_rate,
            "gamma": model.gamma,
            "batch_size": model.batch_size,
            "net_arch": hidden,
            **(
                {
                    "buffer_size": model.buffer_size,
                    "learning_starts": model.learning_starts,
                    "train_freq": str(model.train_freq),
                    "gradient_steps": model.gradient_steps,
                }
                if algo in ("sb3-sac", "sb3-ddpg")
                else {
                    "n_steps": model.n_steps,
                    "n_epochs": model.n_epochs,
                    "gae_lambda": model.gae_lambda,
                }
            ),
        }.items()
    }
    result["schedule"] = {"num_envs": n, "frames_per_batch": batch}
    venv.close()
    return result


# ----------------------------------------------------------------------------------------------
# Decision Transformer on SAC's data
# ----------------------------------------------------------------------------------------------


def write_sac_dataset(agent: SACAgent, ckpt_dir: Path, path: Path, args) -> dict:
    """SAC's replay buffer, episode by episode, then stochastic rollouts of its checkpoints."""
    if path.exists():
        shutil.rmtree(path)
    n = len(agent.replay)
    if n != agent.frames_stored:
        raise RuntimeError("the replay buffer wrapped around; its episodes are out of order")
    rows = agent.replay[0:n]  # (n,), in collection order (one env)
    done = rows["next", "done"].reshape(-1)
    ends = done.nonzero().flatten().tolist()
    counts = {"replay": 0, "snapshots": 0}
    with TrajectoryWriter(path, agent.observation_space, agent.action_space) as writer:
        start = 0
        for end in ends:
            ep = rows[start : end + 1]
            writer.add_episode(
                ep["observation"].numpy(),
                ep["action"].numpy(),
                ep["next", "reward"].numpy(),
                terminated=bool(ep["next", "terminated"][-1]),
                truncated=not bool(ep["next", "terminated"][-1]),
                meta={"source": "sac-replay", "first_frame": start},
            )
            counts["replay"] += 1
            start = end + 1
        env = make_gym_env(ENV_ID, num_envs=DT_SNAPSHOT_EPISODES, seed=args.seed + 2000)
        for i, ckpt in enumerate(sorted(ckpt_dir.glob("sac_*.pt"))):
            snap = checkpoint.load(ckpt, device="cpu")
            with torch.no_grad(), torch.random.fork_rng(devices=[]):
                torch.manual_seed(args.seed + i)
                env.set_seed(args.seed + 2000 + 100 * i)
                td = env.rollout(EPISODE_LEN, snap.collector_policy(explore=True))  # (N, T)
            if not bool(td["next", "done"][:, -1].all()):
                raise RuntimeError("snapshot rollouts must end in exactly one episode each")
            for j in range(td.shape[0]):
                writer.add_episode(
                    td["observation"][j].numpy(),
                    td["action"][j].numpy(),
                    td["next", "reward"][j].numpy(),
                    terminated=bool(td["next", "terminated"][j, -1]),
                    truncated=not bool(td["next", "terminated"][j, -1]),
                    meta={"source": "sac-snapshot", "steps": snap.steps},
                )
                counts["snapshots"] += 1
        close(env)
    data = TrajectoryDataset(path)
    returns = data.episode_returns()
    info = {
        "path": str(path),
        "episodes": counts,
        "steps": len(data),
        "return_min": float(returns.min()),
        "return_median": float(np.median(returns)),
        "return_max": float(returns.max()),
    }
    print(
        f"dataset {path}: {counts['replay']} replay + {counts['snapshots']} snapshot episodes, "
        f"{len(data)} steps, returns min/median/max "
        f"{returns.min():.0f}/{np.median(returns):.0f}/{returns.max():.0f}"
    )
    return info


class DTModule(TensorDictModuleBase):
    """A `DTPolicy` as a tensordict policy for `evaluate`.

    The policy needs the previous reward and the episode start; the eval env supplies them with
    torchrl's `StepCounter` (``"step_count"``, 0 after a reset) and `RewardSum`
    (``"episode_reward"``; the reward is its increment). Episodes of a batched env must run in
    lockstep (a `DTState` holds one length for the batch), which fixed-length Pendulum does.
    """

    def __init__(self, policy: DTPolicy):
        super().__init__()
        self.policy = policy
        self.in_keys, self.out_keys = ["observation", "step_count", "episode_reward"], ["action"]
        self.obs_shape = policy.observation_space.shape
        self.state, self.prev_total = None, None

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        obs = td["observation"].reshape(-1, *self.obs_shape).numpy()  # (B, D)
        fresh = td["step_count"].reshape(-1) == 0  # (B,)
        total = td["episode_reward"].reshape(-1).numpy()  # (B,)
        if bool(fresh.all()):
            self.state, reward = None, None
        elif bool(fresh.any()):
            raise ValueError("DTModule needs the episodes of a batched env to run in lockstep")
        else:
            reward = total - self.prev_total
        action, self.state = self.policy.act(obs, self.state, reward=reward)
        self.prev_total = total
        td["action"] = torch.as_tensor(action).reshape(*td.batch_size, *action.shape[1:])
        return td


def run_dt(steps: int, dataset_path: Path, args) -> dict:
    data = TrajectoryDataset(dataset_path)
    agent = DecisionTransformerAgent(
        data.observation_space, data.action_space, DT_CONFIG, seed=args.seed, device="cpu"
    )
    agent.prepare(data)
    ev = eval_env(args.eval_episodes, args.seed + 1000)
    ev = TransformedEnv(ev, Compose(StepCounter(), RewardSum()))
    curve = Curve(
        "dt",
        args.eval_every["dt"],
        1,
        lambda: evaluate(DTModule(agent.policy()), ev, args.eval_episodes, seed=args.seed + 1),
    )
    header(
        "dt",
        f"{steps} gradient steps (batch {DT_CONFIG.batch_size}, K={DT_CONFIG.context_len}) on "
        f"{data.num_episodes} SAC episodes, target return {agent.best_return:.1f}",
    )
    done = 0
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(args.seed)  # dropout
        while done < steps:
            chunk = min(curve.next - done, steps - done)
            agent.fit(data, chunk)
            done += chunk
            curve.maybe_eval(done, force=done >= steps)
        # Beside the best return (the target the issue asks for): how the final model follows
        # lower targets (a return-conditioned policy should roughly track them).
        returns = data.episode_returns()
        sweep = {}
        for name, target in (
            ("p50", float(np.percentile(returns, 50))),
            ("p90", float(np.percentile(returns, 90))),
            ("best", agent.best_return),
        ):
            module = DTModule(agent.policy(target_return=target))
            ret = evaluate(module, ev, args.eval_episodes, seed=args.seed + 1)
            sweep[name] = {"target": target, "return": ret}
            print(f"dt conditioned on the {name} return {target:.1f}: {ret:.1f}")
    close(ev)
    result = summarise("dt", curve, steps)
    result["target_sweep"] = sweep
    result["config"] = dataclasses.asdict(agent.config)
    result["target_return"] = agent.best_return
    result["x"] = "gradient steps"
    return result


# ----------------------------------------------------------------------------------------------
# Summary, table, plot
# ----------------------------------------------------------------------------------------------


def summarise(algo: str, curve: Curve, steps: int) -> dict:
    points = curve.points
    target = TARGETS[algo]
    reached = next((p["steps"] for p in points if p["return"] >= target), None)
    last = points[-1]
    return {
        "algo": algo,
        "steps": int(last["steps"]),
        "curve": points,
        "final_return": last["return"],
        "best_return": max(p["return"] for p in points),
        "target": target,
        "first_step_at_target": reached,
        "final_at_target": bool(last["return"] >= target),
        "train_s": last["train_s"],
        "s_per_10k": last["train_s"] / last["steps"] * 10_000,
    }


#: Env steps each side trains per timing round (`--speed-rounds`): five PPO rollouts; for the
#: off-policy pairs their warm-up (uniform actions, no update) and then as many steps again with
#: one gradient step each.
SPEED_STEPS = {
    "ppo": 5 * PPO_ENVS * PPO_STEPS_PER_ENV,
    "sac": 2 * SAC_CONFIG.warmup_steps,
    "ddpg": 2 * DDPG_CONFIG.warmup_steps,
}


def time_ours(algo: str, steps: int, seed: int, env_id: str = ENV_ID) -> float:
    """Wall seconds of our `algo` training `steps` env steps on `env_id` (no evaluation)."""
    env = make_gym_env(env_id, num_envs=num_envs(algo), seed=seed)
    agent = build(algo, env, seed)
    threads = torch.get_num_threads()
    tic = time.perf_counter()
    train(agent, env, total_frames=steps, frames_per_batch=frames_per_batch(algo), seed=seed)
    elapsed = time.perf_counter() - tic
    torch.set_num_threads(threads)
    close(env)
    return elapsed


def time_sb3(algo: str, steps: int, seed: int, env_id: str = ENV_ID) -> float:
    """The same for Stable-Baselines3's `algo` (``sb3-...``)."""
    model, venv, _ = sb3_model(algo, seed, env_id)
    tic = time.perf_counter()
    model.learn(total_timesteps=steps)
    elapsed = time.perf_counter() - tic
    venv.close()
    return elapsed


def speed(algos: list[str], rounds: int, seed: int, env_id: str = ENV_ID) -> dict[str, dict]:
    """Ours against its SB3 peer, alternating within each round, so that both see the same
    machine load (these machines are shared: a 4-minute run of either drifts by up to 40% from
    one run to the next). The figure is the median of the rounds' ratios."""
    out = {}
    for algo in [a for a in algos if a in PEER]:
        steps = SPEED_STEPS[algo]
        print(f"\n== speed on {env_id}: {algo} against {PEER[algo]}, {steps} env steps a side")
        ratios, ours_s, peer_s = [], [], []
        for r in range(rounds):
            ours_s.append(time_ours(algo, steps, seed, env_id))
            peer_s.append(time_sb3(PEER[algo], steps, seed, env_id))
            ratios.append(ours_s[-1] / peer_s[-1])
            print(
                f"round {r}: ours {ours_s[-1]:.1f} s, {PEER[algo]} {peer_s[-1]:.1f} s, "
                f"ratio {ratios[-1]:.2f}",
                flush=True,
            )
        out[algo] = {
            "steps": steps,
            "ours_s": ours_s,
            "peer_s": peer_s,
            "ratios": ratios,
            "median_ratio": float(np.median(ratios)),
        }
        print(f"{algo}: ours / {PEER[algo]} time, median of {rounds}: {np.median(ratios):.2f}")
    return out


def load_average() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def return_at(result: dict, steps: int) -> float | None:
    return next((p["return"] for p in result["curve"] if p["steps"] == steps), None)


def print_table(runs: dict[str, dict]) -> None:
    print(
        "\n| algo | steps | final return | best | target | first step >= target | final >= target "
        "| train s | s / 10k steps | ours / SB3 time | load avg before -> after |"
    )
    print("|---|---:|---:|---:|---:|---:|:---:|---:|---:|---:|---|")
    for algo in ALGOS:
        r = runs.get(algo)
        if r is None:
            continue
        ratio = "-"
        peer = runs.get(PEER.get(algo, ""))
        if peer is not None:
            ratio = f"{r['s_per_10k'] / peer['s_per_10k']:.2f}"
        unit = " (grad)" if algo == "dt" else ""
        per_10k = "-" if algo == "dt" else f"{r['s_per_10k']:.1f}"  # dt's steps are gradient steps
        reached = r["first_step_at_target"]
        print(
            f"| {algo} | {r['steps']}{unit} | {r['final_return']:.1f} | {r['best_return']:.1f} "
            f"| {r['target']:.0f} | {reached if reached is not None else 'not reached'} "
            f"| {'yes' if r['final_at_target'] else 'no'} | {r['train_s']:.0f} "
            f"| {per_10k} | {ratio} "
            f"| {r['load_before'][0]} -> {r['load_after'][0]} |"
        )
    for ours, theirs in PEER.items():
        if ours in runs and theirs in runs:
            a, b = runs[ours], runs[theirs]
            common = [p["steps"] for p in a["curve"] if return_at(b, p["steps"]) is not None]
            if common:
                print(f"\nreturns at equal steps, {ours} vs {theirs}:")
                for s in common:
                    print(f"  {s:>8}: {return_at(a, s):8.1f}  {return_at(b, s):8.1f}")


def plot(runs: dict[str, dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = [
        ("off-policy (env steps)", ["sac", "sb3-sac", "ddpg", "sb3-ddpg"]),
        ("on-policy (env steps)", ["ppo", "sb3-ppo", "i2a-ppo"]),
        ("DT on SAC's data (gradient steps)", ["dt"]),
    ]
    groups = [(t, [a for a in g if a in runs]) for t, g in groups]
    groups = [(t, g) for t, g in groups if g]
    fig, axes = plt.subplots(1, len(groups), figsize=(5 * len(groups), 4), squeeze=False)
    for ax, (title, algos) in zip(axes[0], groups, strict=True):
        for algo in algos:
            c = runs[algo]["curve"]
            ax.plot([p["steps"] for p in c], [p["return"] for p in c], marker=".", label=algo)
        for target in sorted({TARGETS[a] for a in algos}):
            ax.axhline(target, color="grey", linestyle=":", linewidth=1)
        ax.set_title(f"{ENV_ID}: {title}")
        ax.set_xlabel("steps")
        ax.set_ylabel("greedy return")
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    print(f"plot: {path}")


# ----------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------


def per_algo(text: str | None, defaults: dict[str, int]) -> dict[str, int]:
    """``"20000"`` (every algorithm) or ``"sac=20000,ppo=1e5"`` over `defaults`."""
    out = dict(defaults)
    if not text:
        return out
    for part in text.split(","):
        if "=" in part:
            name, value = part.split("=", 1)
            if name not in out:
                raise SystemExit(f"unknown algorithm {name!r}; choose from {', '.join(ALGOS)}")
            out[name] = int(float(value))
        else:
            out = {k: int(float(part)) for k in out}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algos", default="sac,sb3-sac,ddpg,sb3-ddpg,dt,ppo,sb3-ppo,i2a-ppo")
    parser.add_argument("--steps", help="N for all, or algo=N,... (dt: gradient steps)")
    parser.add_argument("--eval-every", help="N for all, or algo=N,...")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (us and SB3)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/learn_pendulum.json"))
    parser.add_argument("--plot", type=Path, default=None, help="PNG of every curve in --out")
    parser.add_argument(
        "--dataset", type=Path, default=None, help="SAC's dataset for dt (written by sac)"
    )
    parser.add_argument(
        "--speed-rounds",
        type=int,
        default=0,
        help="instead of curves: time ours and the SB3 peer alternately, R rounds (short runs)",
    )
    parser.add_argument(
        "--env",
        default=ENV_ID,
        help="the Gymnasium task of --speed-rounds (curves and their targets are Pendulum-v1's)",
    )
    args = parser.parse_args()
    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    unknown = sorted(set(algos) - set(ALGOS))
    if unknown:
        raise SystemExit(f"unknown algorithms {unknown}; choose from {', '.join(ALGOS)}")
    args.steps = per_algo(args.steps, DEFAULT_STEPS)
    args.eval_every = per_algo(args.eval_every, DEFAULT_EVAL_EVERY)
    dataset = args.dataset or Path(f"/tmp/arena-learn-{ENV_ID}-sac-seed{args.seed}")
    if "dt" in algos and "sac" not in algos and not (dataset / "dataset.json").exists():
        print(f"no SAC dataset at {dataset}: running sac first")
        algos.insert(algos.index("dt"), "sac")
    torch.set_num_threads(args.threads)
    if args.env != ENV_ID and not args.speed_rounds:
        raise SystemExit(f"--env {args.env}: only with --speed-rounds (the curves are {ENV_ID}'s)")
    if args.speed_rounds:
        out = args.out.with_name(args.out.stem + "_speed.json")
        result = speed(algos, args.speed_rounds, args.seed, args.env)
        done = json.loads(out.read_text()) if out.exists() else {}
        when = time.strftime("%Y-%m-%d %H:%M:%S")
        done.setdefault(args.env, {}).update({k: {**v, "when": when} for k, v in result.items()})
        out.write_text(json.dumps(done, indent=1))
        print(f"results in {out}")
        return

    runs: dict[str, dict] = {}
    if args.out.exists():
        runs = json.loads(args.out.read_text()).get("runs", {})
    env_info = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "cpus": os.cpu_count(),
        "threads": args.threads,
        "seed": args.seed,
    }
    print(f"{env_info}; load average {load_average()}")
    for algo in algos:
        torch.set_num_threads(args.threads)
        before = load_average()
        tic = time.perf_counter()
        if algo in ("sac", "ddpg", "ppo", "i2a-ppo"):
            ckpt_dir = dataset.with_name(dataset.name + "-checkpoints") if algo == "sac" else None
            if ckpt_dir is not None:
                shutil.rmtree(ckpt_dir, ignore_errors=True)
            result, agent = run_ours(algo, args.steps[algo], args, ckpt_dir)
            if algo == "sac":
                result["dataset"] = write_sac_dataset(agent, ckpt_dir, dataset, args)
        elif algo.startswith("sb3-"):
            result = run_sb3(algo, args.steps[algo], args)
        else:
            result = run_dt(args.steps["dt"], dataset, args)
        result.update(
            load_before=before,
            load_after=load_average(),
            wall_s=time.perf_counter() - tic,
            when=time.strftime("%Y-%m-%d %H:%M:%S"),
            eval_episodes=args.eval_episodes,
            threads_at_end=torch.get_num_threads(),
            machine=env_info,
        )
        # Re-read before writing: another invocation may have added its algorithms meanwhile.
        if args.out.exists():
            runs.update(json.loads(args.out.read_text()).get("runs", {}))
        runs[algo] = result
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"env": ENV_ID, "runs": runs}, indent=1))
    print(f"\nload average at the end {load_average()}; results in {args.out}")
    print_table(runs)
    if args.plot is not None:
        plot(runs, args.plot)


if __name__ == "__main__":
    main()
