"""Self-play: the opponent pool, the reward curriculum, and the learner's view of N matches.

`SelfPlayEnv` is a single-agent torchrl env over the batched `SwordfightCore`: in each match the
learner controls one fighter (alternating colours from episode to episode, so it plays both) and
an opponent drawn from the `OpponentPool` controls the other, inside the env. Any agent's
``collector_policy`` can therefore train on it exactly as on a Gymnasium task.

Opponent sampling follows Bansal et al. (2017, "Emergent Complexity via Multi-Agent
Competition"): with probability ``latest_prob`` the current learner itself, otherwise a snapshot
drawn uniformly from the most recent ``recent_fraction`` of a window of the last ``window``
snapshots; or always a fixed opponent (``random``, ``still`` or a checkpoint). A ``league`` of
fixed members (baselines, frozen champions, exploiters) can join the snapshots, and with
``pfsp`` > 0 the draw among them is prioritised fictitious self-play (Vinyals et al. 2019,
AlphaStar): opponents the learner beats less often are drawn more often.
"""

from __future__ import annotations

import logging
import math
import re
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

import agents
from agents.base import Policy
from arena.env.core import NU, TERMS, SwordfightConfig, SwordfightCore
from arena.env.rewards import RewardConfig
from arena.env.swordfight_v0 import observation_space as swordfight_observation_space

log = logging.getLogger(__name__)

LATEST = "latest"
STANDING_HEAD_HEIGHT = 1.0  #: metres; a fighter whose head is above this counts as standing


# ---------------------------------------------------------------------- opponent pool
@dataclass(frozen=True)
class PoolConfig:
    """How the opponent pool is filled and sampled."""

    snapshot_every: int = 20_000  #: env steps between snapshots of the learner
    window: int = 10  #: snapshots kept (older ones are deleted)
    latest_prob: float = 0.5  #: probability that an episode's opponent is the current learner
    recent_fraction: float = 1.0  #: delta: sample snapshots from the most recent fraction only
    #: opponents held beside the snapshots, drawn like them: agent names, checkpoints or a
    #: champion's "zoo:NAME" (e.g. ["still", "zoo:ppo"])
    league: tuple[str, ...] = ()
    #: prioritised fictitious self-play: a draw that is not the latest learner picks opponent o
    #: with weight (1 - s_o)^pfsp, s_o the learner's smoothed score against o, (points + 1) /
    #: (games + 2) over its last `pfsp_games` finished games with o (a win 1, a draw 0.5); so
    #: 0.5 before any game. 0: uniform. Each env process keeps the scores of the games it
    #: plays, in memory (a resumed run starts them again)
    pfsp: float = 0.0
    pfsp_games: int = 50  #: the games per opponent that its PFSP score is taken over

    def __post_init__(self) -> None:
        if not 0.0 <= self.latest_prob <= 1.0:
            raise ValueError(f"latest_prob must be in [0, 1], got {self.latest_prob}")
        if not 0.0 < self.recent_fraction <= 1.0:
            raise ValueError(f"recent_fraction must be in (0, 1], got {self.recent_fraction}")
        if self.window < 1 or self.snapshot_every < 1:
            raise ValueError("window and snapshot_every must be >= 1")
        if self.pfsp < 0 or self.pfsp_games < 1:
            raise ValueError(
                f"pfsp must be >= 0 and pfsp_games >= 1, got {self.pfsp}, {self.pfsp_games}"
            )
        bad = [ref for ref in self.league if not ref.strip() or ref == LATEST]
        if bad:
            raise ValueError(f"league members must name an opponent other than {LATEST!r}: {bad}")


class OpponentPool:
    """Snapshots of the learner on disk (``folder/snap_<steps>.pt``) plus the sampling rule.

    The folder is the pool's whole state, so a resumed run finds the same pool. Without a folder
    the pool holds no snapshots: its draw is the fixed opponent, else always the latest learner.
    """

    def __init__(
        self,
        folder: str | Path | None,
        config: PoolConfig | None = None,
        fixed: str | None = None,
    ):
        self.folder = None if folder is None else Path(folder)
        self.config = config or PoolConfig()
        self.fixed = fixed  #: an agent name or checkpoint path that is always the opponent
        self._cache: dict[str, Policy] = {}
        #: the learner's points (1 won, 0.5 drawn, 0 lost) in its last games with each opponent
        self.results: dict[str, deque[float]] = {}

    def snapshots(self) -> list[Path]:
        """Snapshot files, oldest first."""
        if self.folder is None or not self.folder.is_dir():
            return []
        files = [p for p in self.folder.glob("snap_*.pt") if re.fullmatch(r"snap_\d+\.pt", p.name)]
        return sorted(files, key=lambda p: int(p.stem.split("_")[1]))

    def add(self, agent: agents.Agent) -> Path:
        """Save a snapshot of `agent` and drop the ones that fell out of the window."""
        from agents.checkpoint import save

        if self.folder is None:
            raise ValueError("this opponent pool has no folder to save snapshots in")
        path = save(agent, self.folder / f"snap_{agent.steps:010d}.pt", role="snapshot")
        for old in self.snapshots()[: -self.config.window]:
            old.unlink(missing_ok=True)
            self._cache.pop(str(old), None)
            self.results.pop(str(old), None)
        return path

    def candidates(self) -> list[str]:
        """What a non-latest draw picks from: the most recent fraction of the window's
        snapshots (paths), then the league."""
        snaps = self.snapshots()[-self.config.window :]
        keep = max(1, math.ceil(self.config.recent_fraction * len(snaps))) if snaps else 0
        return [str(p) for p in snaps[len(snaps) - keep :]] + list(self.config.league)

    def score(self, ref: str) -> float:
        """The learner's smoothed score against `ref`: (points + 1) / (games + 2)."""
        games = self.results.get(ref, ())
        return (sum(games) + 1.0) / (len(games) + 2.0)

    def record(self, ref: str, outcome: float) -> None:
        """A finished game of the learner against `ref` (+1 won, 0 drawn, -1 lost), for PFSP."""
        if ref == LATEST or ref == self.fixed:
            return
        games = self.results.setdefault(ref, deque(maxlen=self.config.pfsp_games))
        games.append((float(outcome) + 1.0) / 2.0)

    def sample(self, rng: np.random.Generator) -> str:
        """An opponent reference for one episode: `LATEST`, a snapshot path, a league member,
        or the fixed one."""
        if self.fixed is not None:
            return self.fixed
        candidates = self.candidates()
        if not candidates or rng.random() < self.config.latest_prob:
            return LATEST
        if self.config.pfsp > 0:
            weights = np.array([(1.0 - self.score(c)) ** self.config.pfsp for c in candidates])
            return candidates[int(rng.choice(len(candidates), p=weights / weights.sum()))]
        return candidates[int(rng.integers(len(candidates)))]

    @staticmethod
    def name_of(ref: str) -> str:
        """An opponent reference as a player name: a snapshot's file stem, else the reference."""
        return Path(ref).stem if ref.endswith(".pt") else ref

    def policy(
        self, ref: str, latest: Policy, obs_space: gym.Space, act_space: gym.Space
    ) -> Policy:
        """The policy a reference names (an agent, a checkpoint or a champion's ``zoo:NAME``;
        loaded once, then cached)."""
        if ref == LATEST:
            return latest
        if ref not in self._cache:
            if ref in agents.available():
                self._cache[ref] = agents.make(ref, obs_space, act_space).policy()
            else:
                from agents.checkpoint import load
                from arena.zoo import resolve

                path = resolve(ref)  # a champion's zoo:NAME -> its checkpoint
                agent = load(
                    path, observation_space=obs_space, action_space=act_space, device="cpu"
                )
                self._cache[ref] = agent.policy()
        return self._cache[ref]


# ---------------------------------------------------------------------- curriculum
@dataclass(frozen=True)
class CurriculumConfig:
    """Reward schedule: an optional standing stage, then shaping annealed from dense to sparse."""

    #: first stage, env steps: hits are not rewarded and the opponent is `stand_opponent`
    #: (learn to stand before you fight); 0 skips it
    stand_steps: int = 100_000
    #: the first stage's opponent: "still" stands and never attacks, so an episode ends when the
    #: learner falls (a pool opponent's fall would end it too, hiding how long the learner stood);
    #: "" keeps the pool's opponents
    stand_opponent: str = "still"
    shaping_start: float = 1.0  #: shaping scale when the anneal begins
    shaping_end: float = 0.1  #: shaping scale after the anneal
    anneal_steps: int = 2_000_000  #: env steps over which shaping goes linearly start -> end
    #: start distance (metres) of the first fights; after the standing stage it moves linearly
    #: to the env's own ``start_distance`` over `distance_steps` env steps (None: always the
    #: env's). Champions are judged from the env's start, whatever this was.
    start_distance_from: float | None = None
    #: how the start moves out: "steps", linearly over `distance_steps`; "wins", by
    #: `distance_increment` each time the learner scores `promote_at` or more in `probe_games`
    #: greedy games against `still` from the current start, played every `probe_every` env steps
    #: after the standing stage (the trainer keeps the distance; workers read it from latest.pt)
    distance_rule: Literal["steps", "wins"] = "steps"
    distance_steps: int = 1_000_000  #: "steps": env steps over which the start moves out
    distance_increment: float = 0.1  #: "wins": metres per promotion
    promote_at: float = 0.75  #: "wins": probe score (draws half) that moves the start out
    probe_every: int = 50_000  #: "wins": env steps between probes
    probe_games: int = 4  #: "wins": greedy games against `still` per probe
    #: a drill before bouts: while the start is closer than the env's own (after the standing
    #: stage), the opponent is this one instead of the pool's choice ("still": strike a standing
    #: target, then step in to it as the start moves out); "" fights the pool all along
    drill_opponent: str = ""

    def start_distance(self, step: int, target: float) -> float:
        """The "steps" rule's start distance at env step `step`, moving towards `target` (the
        "wins" rule starts at `start_distance_from` and moves on the trainer's probes)."""
        if self.start_distance_from is None:
            return target
        if self.distance_rule == "wins":
            return self.start_distance_from
        frac = min(1.0, max(0.0, (step - self.stand_steps) / max(self.distance_steps, 1)))
        return self.start_distance_from + frac * (target - self.start_distance_from)

    def opponent(
        self, step: int, start_distance: float | None = None, target: float | None = None
    ) -> str | None:
        """The fixed opponent in force at env step `step` with the start at `start_distance`
        metres (the env's own: `target`), or None for the pool's choice."""
        if step < self.stand_steps:
            return self.stand_opponent or None
        closer = start_distance is not None and target is not None and start_distance < target
        return (self.drill_opponent or None) if closer else None

    def rewards(self, step: int, base: RewardConfig) -> RewardConfig:
        """The reward weights in force at env step `step`."""
        if step < self.stand_steps:
            return replace(base, hit=0.0, shaping=self.shaping_start)
        frac = min(1.0, (step - self.stand_steps) / max(self.anneal_steps, 1))
        return replace(
            base, shaping=self.shaping_start + frac * (self.shaping_end - self.shaping_start)
        )


# ---------------------------------------------------------------------- the learner's env
class SelfPlayEnv(EnvBase):
    """N swordfights seen from the learner's side; the opponents act inside the env.

    Keys: ``"observation"`` ({"vision", "proprio"} of the learner's fighter), ``"action"`` (N, 21),
    ``"reward"`` (N, 1), ``done``/``terminated``/``truncated``, and for statistics
    (`batch_stats`) ``"reward_terms"`` (N, 8), ``"outcome"`` (N, 1: +1 won, -1 lost, 0 a draw
    or not over), ``"standing"`` (N, 1: the learner's head above `STANDING_HEAD_HEIGHT`),
    and ``"down"`` (N, 1: the learner was knocked down this step).
    """

    ACTION_SPACE = gym.spaces.Box(-1.0, 1.0, (NU,), np.float32)

    def __init__(
        self,
        num_envs: int,
        pool: OpponentPool,
        latest: Callable[[], Policy],
        *,
        seed: int = 0,
        config: SwordfightConfig | None = None,
        curriculum: CurriculumConfig | None = None,
        learner_steps: Callable[[], int] | None = None,
        distance: Callable[[], float] | None = None,
    ):
        super().__init__(device="cpu", batch_size=torch.Size([num_envs]))
        self.config = config or SwordfightConfig()
        self.core = SwordfightCore(self.config, num_matches=num_envs)
        self.pool, self.latest = pool, latest
        # The curriculum follows the learner's step count (the trainer's, or the one in the
        # checkpoint a worker follows), so every worker process uses the same reward weights.
        self.curriculum, self.learner_steps = curriculum, learner_steps
        self._curriculum_at: int | None = None
        self.start_distance = self.config.start_distance  #: of the next episodes (curriculum)
        self.distance = distance  #: the trainer's start distance ("wins" rule), if it keeps one
        self.num_envs = n = num_envs
        self.observation_space = swordfight_observation_space(self.config)
        self.action_space = self.ACTION_SPACE
        self.rng = np.random.default_rng(seed)
        self.side = np.arange(n) % 2  # the learner's fighter in each match (0 red, 1 blue)
        self.opponents: list[str] = [LATEST] * n
        # Snapshot and fixed opponents are resolved once per episode (the pool may delete a
        # snapshot file mid-episode); LATEST is looked up every step, to follow the learner.
        self._opp_policy: list[Policy | None] = [None] * n
        self.opp_states: list[Any] = [None] * n
        self.opp_reward: np.ndarray = np.zeros(n)
        self.episodes = np.zeros(n, np.int64)
        self._obs: dict[str, np.ndarray] | None = None
        self._first = np.ones(n, bool)  # opponent's first step of the episode (no reward yet)
        self._drawn = np.zeros(n, bool)  # the opponent is the pool's draw (its result is kept)

        h, w = self.config.camera_height, self.config.camera_width
        f32 = torch.float32
        self.observation_spec = Composite(
            observation=Composite(
                vision=Bounded(0, 255, (n, h, w, 3), dtype=torch.uint8),
                proprio=Unbounded((n, self.config.proprio_dim), dtype=f32),
                shape=(n,),
            ),
            reward_terms=Unbounded((n, len(TERMS)), dtype=f32),
            outcome=Unbounded((n, 1), dtype=f32),
            standing=Categorical(2, (n, 1), dtype=torch.bool),
            down=Categorical(2, (n, 1), dtype=torch.bool),
            shape=(n,),
        )
        self.action_spec = Bounded(-1.0, 1.0, (n, NU), dtype=f32)
        self.reward_spec = Unbounded((n, 1), dtype=f32)
        flag = lambda: Categorical(2, (n, 1), dtype=torch.bool)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=(n,))

    def _apply_curriculum(self) -> None:
        if self.distance is not None:
            self.start_distance = self.distance()
        if self.curriculum is None or self.learner_steps is None:
            return
        steps = self.learner_steps()
        if steps != self._curriculum_at:
            self._curriculum_at = steps
            rewards = self.curriculum.rewards(steps, self.config.rewards)
            self.core.reward_weights = rewards.weights()
            if self.distance is None:
                target = self.config.start_distance
                self.start_distance = self.curriculum.start_distance(steps, target)

    def _set_seed(self, seed: int | None) -> None:
        # Seeding restarts the stream: the same seed gives the same episodes, colours included.
        self.rng = np.random.default_rng(seed)
        self.episodes[:] = 0

    # -- helpers
    def _mine(self, obs: dict[str, np.ndarray], side: np.ndarray) -> dict[str, torch.Tensor]:
        rows = np.arange(self.num_envs)
        return {k: torch.from_numpy(v[rows, side]) for k, v in obs.items()}

    def _opponent_actions(self) -> np.ndarray:
        """(N, 21) actions of every match's opponent, one batched call per opponent policy."""
        assert self._obs is not None
        out = np.zeros((self.num_envs, NU), np.float32)
        opp_side = 1 - self.side
        latest = self.latest()
        groups: dict[int, tuple[Policy, list[int]]] = {}
        for i, policy in enumerate(self._opp_policy):
            if not self.core.done[i]:
                policy = latest if policy is None else policy
                groups.setdefault(id(policy), (policy, []))[1].append(i)
        for policy, idx in groups.values():
            ix = np.array(idx)
            obs = {k: v[ix, opp_side[ix]] for k, v in self._obs.items()}
            if policy.initial_state(1) is None:  # memoryless: one call for the whole group
                act, _ = policy.act(obs, None, explore=True)
                out[ix] = act
                continue
            for j, i in enumerate(idx):  # per-episode state: one call per match
                reward = None if self._first[i] else self.opp_reward[i : i + 1]
                one = {k: v[j : j + 1] for k, v in obs.items()}
                act, self.opp_states[i] = policy.act(one, self.opp_states[i], reward=reward)
                out[i] = act[0]
        # Snapshots are our own nets, but a diverged one must not crash training.
        return np.clip(np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0), -1.0, 1.0)

    def _standing(self) -> torch.Tensor:
        heads = self.core.head_heights()[np.arange(self.num_envs), self.side]
        return torch.from_numpy(heads > STANDING_HEAD_HEIGHT).reshape(self.num_envs, 1)

    # -- torchrl
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        n = self.num_envs
        self._apply_curriculum()
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(n).numpy()
        latest = self.latest()
        stage_opponent = None  # the curriculum's fixed opponent of the current stage, if any
        if self.curriculum is not None and self.learner_steps is not None:
            stage_opponent = self.curriculum.opponent(
                self.learner_steps(), self.start_distance, self.config.start_distance - 1e-6
            )
        for i in np.arange(n) if mask is None else np.flatnonzero(mask):
            self.core.reset(int(i), int(self.rng.integers(2**31)), self.start_distance)
            self.side[i] = (i + self.episodes[i]) % 2  # alternate colours episode by episode
            self.episodes[i] += 1
            ref = self.pool.sample(self.rng)
            self._drawn[i] = not (self.pool.fixed is None and stage_opponent)
            if not self._drawn[i]:
                ref = stage_opponent
            try:
                policy = self.pool.policy(ref, latest, self.observation_space, self.action_space)
            except (OSError, ValueError) as exc:  # a snapshot deleted or unreadable: play latest
                log.warning("opponent %s unavailable (%s); playing the latest learner", ref, exc)
                ref, policy = LATEST, latest
                self._drawn[i] = False
            self.opponents[i] = ref
            self._opp_policy[i] = None if ref == LATEST else policy
            self.opp_states[i] = policy.initial_state(1)
            self._first[i] = True
        self._obs = self.core.observe()
        done = torch.from_numpy(self.core.done.copy()).reshape(n, 1)
        return TensorDict(
            {
                "observation": self._mine(self._obs, self.side),
                "reward_terms": torch.zeros((n, len(TERMS))),
                "outcome": torch.zeros((n, 1)),
                "standing": self._standing(),
                "down": torch.zeros((n, 1), dtype=torch.bool),
                "done": done,
                "terminated": done.clone(),
                "truncated": done.clone(),
            },
            batch_size=self.batch_size,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        n, rows = self.num_envs, np.arange(self.num_envs)
        self._apply_curriculum()
        learner = tensordict.get("action").detach().cpu().numpy().reshape(n, NU)
        actions = np.empty((n, 2, NU))
        actions[rows, self.side] = learner
        actions[rows, 1 - self.side] = self._opponent_actions()
        out = self.core.step(actions)
        self._obs = out["obs"]
        self.opp_reward = out["reward"][rows, 1 - self.side]
        self._first[:] = False
        won, lost = out["winner"] == self.side, out["winner"] == 1 - self.side
        outcome = np.where(out["ended"] & won, 1.0, np.where(out["ended"] & lost, -1.0, 0.0))
        for i in np.flatnonzero(out["ended"] & self._drawn):
            self.pool.record(self.opponents[i], outcome[i])
        reward = out["reward"][rows, self.side].astype(np.float32)
        terminated = torch.from_numpy(out["terminated"]).reshape(n, 1)
        truncated = torch.from_numpy(out["truncated"]).reshape(n, 1)
        return TensorDict(
            {
                "observation": self._mine(out["obs"], self.side),
                "reward": torch.from_numpy(reward).reshape(n, 1),
                "reward_terms": torch.from_numpy(out["terms"][rows, self.side].astype(np.float32)),
                "outcome": torch.from_numpy(outcome.astype(np.float32)).reshape(n, 1),
                "standing": self._standing(),
                "down": torch.from_numpy(out["down"][rows, self.side]).reshape(n, 1),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
            batch_size=self.batch_size,
        )


def batch_stats(batch: TensorDictBase) -> dict[str, float]:
    """Learner statistics of a collected `SelfPlayEnv` batch: ``selfplay/win_rate`` (finished
    episodes, draws half), ``selfplay/episodes``, ``selfplay/knocked_down`` (the fraction of them
    the learner ended on the floor), ``selfplay/standing`` (fraction of steps with the head above
    `STANDING_HEAD_HEIGHT`), and the mean ``reward/<term>`` per step."""
    nxt = batch["next"]
    done = nxt["done"].reshape(-1)
    outcome = nxt["outcome"].reshape(-1)[done]
    games = int(done.sum())
    out = {
        "selfplay/episodes": float(games),
        "selfplay/win_rate": float((outcome + 1).mean() / 2) if games else math.nan,
        "selfplay/knocked_down": (
            float(nxt["down"].reshape(-1)[done].float().mean()) if games else math.nan
        ),
        "selfplay/standing": float(nxt["standing"].float().mean()),
    }
    terms = nxt["reward_terms"].reshape(-1, len(TERMS)).mean(0)
    out.update({f"reward/{t}": float(v) for t, v in zip(TERMS, terms, strict=True)})
    return out


class CheckpointFollower:
    """The learner's latest policy and step count, read from a checkpoint file that the trainer
    rewrites (atomically) after every update; used by env worker processes. Reloads when the file
    changes."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._key: tuple[int, int] | None = None
        self._policy: Policy | None = None
        self._steps = 0
        self._extra: dict[str, Any] = {}

    def _refresh(self) -> None:
        st = self.path.stat()
        key = (st.st_mtime_ns, st.st_size)
        if key != self._key:
            from agents.checkpoint import load, metadata_of

            agent = load(self.path, device="cpu")
            self._extra = dict(metadata_of(self.path).get("extra", {}))
            self._policy, self._steps, self._key = agent.policy(), agent.steps, key

    def __call__(self) -> Policy:
        self._refresh()
        assert self._policy is not None
        return self._policy

    def steps(self) -> int:
        self._refresh()
        return self._steps

    def distance(self) -> float:
        """The start distance the trainer saved with the checkpoint ("wins" curriculum)."""
        self._refresh()
        return float(self._extra["start_distance"])


def make_worker_env(
    num_envs: int,
    pool_dir: str,
    pool_config: PoolConfig,
    fixed: str | None,
    latest: str,
    seed: int,
    config: SwordfightConfig,
    curriculum: CurriculumConfig,
) -> SelfPlayEnv:
    """A `SelfPlayEnv` shard for an env worker process (all arguments picklable)."""
    torch.set_num_threads(1)
    pool = OpponentPool(pool_dir, pool_config, fixed=fixed)
    follower = CheckpointFollower(latest)
    return SelfPlayEnv(
        num_envs,
        pool,
        follower,
        seed=seed,
        config=config,
        curriculum=curriculum,
        learner_steps=follower.steps,
        distance=follower.distance if curriculum.distance_rule == "wins" else None,
    )
