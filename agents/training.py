"""The generic training loop every agent uses, its evaluation, and a Gymnasium env helper.

`train` runs a torchrl `Collector` over a batched env with ``agent.collector_policy(explore=True)``
and hands each batch (shape ``[*env_batch, T]``) to ``agent.update``. What the agent does with it
depends on its ``kind`` (see `agents.base.Agent`): on-policy agents run their epochs on the
rollout, off-policy agents add it to their replay buffer and take gradient steps.

Weight sync: given an env, the collector runs the agent's own modules (same parameter objects) in
this process, so every update is seen by the next collected step without any copying. Given a
list of env factories, a torchrl `MultiAsyncCollector` runs one collector process per factory,
and they keep collecting while this process learns. With the learner on the CPU, torchrl hands
them its own parameters and buffers in shared memory, so they act with each update as it lands
(with ``update_policy_weights_`` made a no-op, the workers' episodes in
`test_ppo_learns_reach_with_collector_processes` still improved): a batch may span an update,
which PPO's clipped ratio against the stored behaviour log-probabilities allows for.
``update_policy_weights_()`` after every update is then a copy onto the same memory; for a
learner on a GPU it refreshes the collector processes' CPU copies of its policy. Such a learner
acts in this process on its device (the collector moves observations to it and actions back to
the CPU envs; `collector_devices`).

Sampling uses torch's global generator; `train` and `evaluate` run inside
``torch.random.fork_rng`` seeded with ``seed``, so they are reproducible and leave the caller's
global RNG state untouched.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector, MultiAsyncCollector
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.data.utils import numpy_to_torch_dtype_dict
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from agents.base import Agent, rng_devices

log = logging.getLogger(__name__)


class _EpisodeTracker:
    """Undiscounted returns and lengths of the episodes each batch finishes, carried across
    batches by the collector's trajectory ids (unique across collector processes too)."""

    def __init__(self) -> None:
        self.open: dict[int, tuple[float, int]] = {}  # traj id -> (return, length) so far

    def __call__(self, batch: TensorDictBase) -> tuple[list[float], list[int]]:
        ids = batch["collector", "traj_ids"].reshape(-1)
        uniq, inv = torch.unique(ids, return_inverse=True)
        sums = torch.zeros(len(uniq), dtype=torch.float64)
        sums.index_add_(0, inv, batch["next", "reward"].reshape(-1).double())
        counts = torch.bincount(inv, minlength=len(uniq))
        ended = torch.zeros(len(uniq), dtype=torch.bool)
        ended[inv[batch["next", "done"].reshape(-1)]] = True
        returns: list[float] = []
        lengths: list[int] = []
        rows = zip(uniq.tolist(), sums.tolist(), counts.tolist(), ended.tolist(), strict=True)
        for u, r, n, e in rows:
            r0, n0 = self.open.pop(u, (0.0, 0))
            if e:
                returns.append(r0 + r)
                lengths.append(n0 + n)
            else:
                self.open[u] = (r0 + r, n0 + n)
        return returns, lengths


def train(
    agent: Agent,
    env: EnvBase | Sequence[Callable[[], EnvBase]],
    total_frames: int,
    frames_per_batch: int,
    *,
    seed: int = 0,
    init_random_frames: int = 0,
    callback: Callable[[dict[str, float]], Any] | None = None,
    batch_metrics: Callable[[TensorDictBase], dict[str, float]] | None = None,
    ray: Mapping[str, Any] | None = None,
) -> list[dict[str, float]]:
    """Train `agent` on `env` for `total_frames` env steps; return one metrics dict per batch.

    Each dict holds ``frames`` (total so far), ``steps`` (``agent.steps``), ``time/fps``,
    ``train/episode_return`` and ``train/episode_length`` (means over episodes finished in the
    batch, NaN if none finished) and whatever ``agent.update`` returned. ``callback(metrics)`` is
    called after every batch; a callback returning ``True`` stops training early.
    ``batch_metrics(batch)`` adds metrics computed from each collected batch (env statistics).
    ``init_random_frames`` uniform random frames come first (off-policy warm-up).
    `env` is an env, or a list of env factories for asynchronous collector processes (see the
    module docstring); their batches are ``[*env_batch, T]`` too, one worker's at a time.
    With ``ray`` (the Ray resources each collector reserves, e.g. `RAY_COLLECTOR_RESOURCES`)
    those collectors are Ray actors (torchrl's `RayCollector`, on whatever cluster this process
    is connected to: the caller connects it, so that the collector does not start a Ray of its
    own and stop it again) instead of local processes; weights go to them through Ray after
    every update.
    """
    metrics: list[dict[str, float]] = []
    tracker = _EpisodeTracker()
    remote = not isinstance(env, EnvBase)
    options = dict(
        frames_per_batch=frames_per_batch,
        total_frames=total_frames,
        init_random_frames=init_random_frames or None,
        exploration_type=ExplorationType.RANDOM,
        # Our policies read the env's keys only; they need no InitTracker or other transform.
        auto_register_policy_transforms=False,
    )
    options.update(collector_devices(agent.device, remote))
    policy = agent.collector_policy(explore=True)
    with torch.random.fork_rng(devices=rng_devices(agent.device, None if remote else env.device)):
        torch.manual_seed(seed)
        if remote and ray is not None:
            collector = _ray_collector(list(env), policy, options, ray)
            collector.set_seed(seed)
        elif remote:
            collector = MultiAsyncCollector(list(env), policy, **options)
            collector.set_seed(seed)
        else:
            env.set_seed(seed)
            collector = Collector(env, policy, **options)
        frames = 0
        try:
            tic = time.perf_counter()
            for batch in collector:
                n = batch.numel()
                frames += n
                agent.steps += n
                returns, lengths = tracker(batch)
                info = agent.update(batch)
                if remote and ray is not None:
                    collector.update_policy_weights_(policy)
                elif remote:
                    collector.update_policy_weights_()
                toc = time.perf_counter()
                m = {
                    "frames": float(frames),
                    "steps": float(agent.steps),
                    "time/fps": n / max(toc - tic, 1e-9),
                    "train/episode_return": float(np.mean(returns)) if returns else math.nan,
                    "train/episode_length": float(np.mean(lengths)) if lengths else math.nan,
                    **{k: float(v) for k, v in info.items()},
                }
                tic = toc
                if batch_metrics is not None:
                    m.update(batch_metrics(batch))
                metrics.append(m)
                log.debug("frames=%d %s", frames, m)
                if callback is not None and callback(m) is True:
                    break
        finally:
            threads = torch.get_num_threads()
            collector.shutdown()
            # torchrl's batched envs raise the thread count when they close; keep the caller's.
            torch.set_num_threads(threads)
    return metrics


def collector_devices(learner: torch.device, remote: bool) -> dict[str, torch.device]:
    """The collector's device options for a learner on `learner`: none on the CPU (the collector
    runs the learner's own modules). On a GPU the envs still step on the CPU: in this process the
    collector moves each observation to the learner's device and the action back; a collector
    process (or Ray actor) acts with a CPU copy of the policy, which `update_policy_weights_`
    refreshes after every update."""
    if learner.type == "cpu":
        return {}
    cpu = torch.device("cpu")
    return {"policy_device": cpu if remote else learner, "env_device": cpu, "storing_device": cpu}


#: what a remote collector reserves on its Ray node by default: one CPU (it steps its envs on
#: one thread) and this much memory (torchrl's default is 2 GiB; a self-play shard of a few
#: matches with a small policy stays well under 1 GiB)
RAY_COLLECTOR_RESOURCES = {"num_cpus": 1, "memory": 1024**3}


def _ray_collector(
    envs: list[Callable[[], EnvBase]], policy: Any, options: dict, resources: Mapping[str, Any]
) -> Any:
    """A torchrl `RayCollector` with one remote `Collector` per env factory, asynchronous (a
    batch from whichever is ready first, as `MultiAsyncCollector`), the policy's weights sent
    before the first batch (the remote copies start from the pickled policy, but torchrl sends
    weights only once told to)."""
    import ray
    from torchrl.collectors.distributed import RayCollector

    if not ray.is_initialized():  # RayCollector would start one, then stop it when done
        raise RuntimeError("train(ray=True): connect to Ray first (ray.init)")
    options = dict(options)
    init_random = options.pop("init_random_frames") or -1
    kwargs = {"auto_register_policy_transforms": options.pop("auto_register_policy_transforms")}
    collector = RayCollector(
        envs,
        policy,
        collector_class=Collector,
        collector_kwargs=kwargs,
        remote_configs=dict(resources),
        sync=False,
        init_random_frames=init_random,
        **options,
    )
    collector.update_policy_weights_(policy)
    return collector


@torch.no_grad()
def evaluate(
    agent_or_policy: Agent | Callable[[TensorDictBase], TensorDictBase],
    env: EnvBase,
    episodes: int,
    *,
    seed: int | None = 0,
    max_steps: int = 100_000,
) -> float:
    """Mean undiscounted return over `episodes` episodes, acting deterministically.

    `agent_or_policy` is an `Agent` (its ``collector_policy(explore=False)`` is used) or a
    tensordict module. On a batched env each sub-env contributes its first
    ``ceil(episodes / N)`` episodes, so short episodes are not over-represented.
    """
    if isinstance(agent_or_policy, Agent):
        policy, device = agent_or_policy.collector_policy(explore=False), agent_or_policy.device
    else:
        policy, device = agent_or_policy, env.device or torch.device("cpu")
        if isinstance(policy, torch.nn.Module):
            device = next((p.device for p in policy.parameters()), device)
    n_envs = max(1, env.batch_size.numel())
    per_env = math.ceil(episodes / n_envs)
    returns: list[list[float]] = [[] for _ in range(n_envs)]
    acc = torch.zeros(n_envs)
    with (
        torch.random.fork_rng(devices=rng_devices(device, env.device)),
        set_exploration_type(ExplorationType.DETERMINISTIC),
    ):
        if seed is not None:
            torch.manual_seed(seed)
            env.set_seed(seed)
        td = env.reset()
        for _ in range(max_steps):
            if device.type == "cpu" or td.device == device:
                td = policy(td)
            else:  # the policy is on a GPU, the env elsewhere: the action goes back there
                td.set("action", policy(td.to(device)).get("action").to(td.device or "cpu"))
            td, td_next = env.step_and_maybe_reset(td)
            acc += td["next", "reward"].reshape(n_envs).float().cpu()
            done = td["next", "done"].reshape(n_envs).cpu()
            for i in done.nonzero().flatten().tolist():
                returns[i].append(float(acc[i]))
            acc[done] = 0.0
            td = td_next
            if all(len(r) >= per_env for r in returns):
                break
        else:
            raise RuntimeError(f"evaluate: fewer than {episodes} episodes in {max_steps} steps")
    return float(np.mean([r for rs in returns for r in rs[:per_env]]))


class GymEnvs(EnvBase):
    """Gymnasium envs stepped one after another in this process, behind one torchrl env of batch
    ``[N]`` (``[]`` for one env with ``batched=False``).

    What torchrl's `GymWrapper` over Gymnasium's `SyncVectorEnv` does for `Box` and
    `Dict`-of-`Box` observations (the spaces agents take; a `Box` under ``"observation"``, a
    `Dict`'s entries under their own keys), with less between the policy and the physics: the
    vector env gathers every sub-env's info dict on every step and the wrapper converts its
    outputs through their specs. Without them a PPO speed round on Hopper-v5 takes 0.90-0.96x
    the time (four rounds alternating with the wrapper; docs/benchmarks.md "Speed against
    Stable-Baselines3"). The transitions are the same (tests/test_checkers.py): seeds
    ``seed + i`` for env ``i`` as the vector env gives them, and finished envs are reset by
    torchrl (``"_reset"`` masks), so the episode's real last observation is
    ``("next", "observation")`` and the reset one the next step's.
    """

    def __init__(self, envs: Sequence[gym.Env], *, batched: bool = True):
        if not envs or (not batched and len(envs) != 1):
            raise ValueError(f"GymEnvs: {len(envs)} env(s); batched=False takes exactly one")
        self.num_envs = len(envs)
        lead = (self.num_envs,) if batched else ()
        super().__init__(batch_size=torch.Size(lead))
        self.envs = list(envs)
        space, act = envs[0].observation_space, envs[0].action_space
        self._spaces = (
            dict(space.spaces) if isinstance(space, gym.spaces.Dict) else {"observation": space}
        )
        self._dict_obs = isinstance(space, gym.spaces.Dict)
        for key, sub in self._spaces.items():
            if not isinstance(sub, gym.spaces.Box):
                raise TypeError(f"GymEnvs: observation {key!r} is {sub}; only Box is supported")
        if not isinstance(act, gym.spaces.Box):
            raise TypeError(f"GymEnvs: the action space is {act}; only Box is supported")
        self._lead = lead
        self.observation_spec = Composite(
            {k: _box_spec(sub, lead) for k, sub in self._spaces.items()}, shape=lead
        )
        self.action_spec = _box_spec(act, lead, dtype=torch.float32)
        self.reward_spec = Unbounded(lead + (1,), dtype=torch.float32)
        flag = lambda: Categorical(2, lead + (1,), dtype=torch.bool)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=lead)
        n = self.num_envs
        self._obs = {k: np.zeros((n, *sub.shape), sub.dtype) for k, sub in self._spaces.items()}

    def _set_seed(self, seed: int | None) -> None:
        for i, env in enumerate(self.envs):
            self._store(i, env.reset(seed=None if seed is None else seed + i)[0])

    def _store(self, i: int, obs: Any) -> None:
        if self._dict_obs:
            for k, buf in self._obs.items():
                buf[i] = obs[k]
        else:
            self._obs["observation"][i] = obs

    def _out(self, terminated: np.ndarray, truncated: np.ndarray) -> dict[str, torch.Tensor]:
        shape = self._lead + (1,)
        term = torch.from_numpy(terminated).reshape(shape)
        trunc = torch.from_numpy(truncated).reshape(shape)
        out = {
            k: torch.from_numpy(buf.copy()).reshape(self._lead + buf.shape[1:])
            for k, buf in self._obs.items()
        }
        out.update(done=term | trunc, terminated=term, truncated=trunc)
        return out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.num_envs).cpu().numpy()
        for i, env in enumerate(self.envs):
            if mask is None or mask[i]:
                self._store(i, env.reset()[0])
        unset = np.zeros(self.num_envs, dtype=bool)
        return TensorDict(self._out(unset, unset.copy()), batch_size=self.batch_size)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get("action").detach().cpu().numpy().reshape(self.num_envs, -1)
        reward = np.empty(self.num_envs, dtype=np.float32)
        terminated = np.empty(self.num_envs, dtype=bool)
        truncated = np.empty(self.num_envs, dtype=bool)
        for i, env in enumerate(self.envs):
            obs, reward[i], terminated[i], truncated[i], _ = env.step(actions[i])
            self._store(i, obs)
        out = self._out(terminated, truncated)
        out["reward"] = torch.from_numpy(reward).reshape(self._lead + (1,))
        return TensorDict(out, batch_size=self.batch_size)

    def close(self, *, raise_if_closed: bool = True) -> None:
        for env in self.envs:
            env.close()
        super().close(raise_if_closed=raise_if_closed)


def _box_spec(space: gym.spaces.Box, lead: tuple[int, ...], dtype: torch.dtype | None = None):
    """A torchrl spec of `space` with the batch dimensions `lead` in front: `Bounded` where every
    bound is finite, `Unbounded` otherwise."""
    dtype = dtype or numpy_to_torch_dtype_dict[np.dtype(space.dtype)]
    shape = lead + space.shape
    low, high = np.asarray(space.low), np.asarray(space.high)
    if np.isfinite(low).all() and np.isfinite(high).all():
        return Bounded(
            torch.as_tensor(low, dtype=dtype).expand(shape),
            torch.as_tensor(high, dtype=dtype).expand(shape),
            shape,
            dtype=dtype,
        )
    return Unbounded(shape, dtype=dtype)


def make_gym_env(env_id: str, num_envs: int = 1, seed: int = 0, **kwargs) -> EnvBase:
    """A torchrl env over `num_envs` of Gymnasium's `env_id`, actions rescaled to ``[-1, 1]``.

    One process: a `GymEnvs` of batch ``[num_envs]`` (``[]`` for one env), stepped without
    Gymnasium's autoreset: torchrl resets each finished env itself. With Gymnasium's own
    autoreset, torchrl wraps the env in a `VecGymEnvTransform` that reads the final observation
    out of every step's info dict and swaps it in: collecting 12,288 steps on 4 Hopper-v5 envs
    took 1.5x as long that way (6.6-7.7 s against 4.1-5.0). A torchrl `SerialEnv` of `num_envs`
    `GymEnv` gives the same transitions at twice the cost per step: its per-env tensordict work
    cost more than Pendulum's physics (`benchmarks/learn.py`). Actions are rescaled inside each
    Gymnasium env (its `RescaleAction` wrapper), not by a torchrl transform.
    The returned env carries ``observation_space`` / ``action_space`` of ONE env as gymnasium
    spaces (the action space is the rescaled ``[-1, 1]`` box), which is what agents are built
    from.
    """
    kwargs.setdefault("disable_env_checker", True)  # as torchrl's GymEnv does
    envs = [
        gym.wrappers.RescaleAction(gym.make(env_id, **kwargs), -1.0, 1.0) for _ in range(num_envs)
    ]
    env = GymEnvs(envs, batched=num_envs > 1)
    env.set_seed(seed)
    env.observation_space = envs[0].observation_space
    env.action_space = gym.spaces.Box(-1.0, 1.0, envs[0].action_space.shape, np.float32)
    return env
