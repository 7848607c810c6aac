"""Trajectory datasets on disk: what the match archive and self-play write, and what offline agents
(the Decision Transformer) train from.

A dataset is a directory::

    <path>/dataset.json     format version, observation/action spaces (JSON), capacity in steps
    <path>/episodes.jsonl   one line per episode: id, first row, length, return, flags, meta
    <path>/storage/         a torchrl `LazyMemmapStorage` (one memory-mapped file per entry)
    <path>/.lock            held (``flock``) by the one open `TrajectoryWriter`

The storage is flat, one row per step, in torchrl's layout:

===========================  ==========  ==================================================
key                          per step    meaning
===========================  ==========  ==================================================
``"observation"``            space       a tensor for a `Box` space, a TensorDict for `Dict`
``"action"``                 ``(A,)``    float32 action taken at this step
``("next", "reward")``       ``(1,)``    float32 reward that action earned
``"return_to_go"``           ``(1,)``    float32 undiscounted ``sum(reward[t:])``
``"timestep"``               ``()``      int64 step index within the episode, from 0
``"episode"``                ``()``      int64 episode id (0, 1, ... in write order)
``("next", "terminated")``   ``(1,)``    bool, True on the last step of a terminated episode
``("next", "truncated")``    ``(1,)``    bool, True on the last step of a truncated episode
``("next", "done")``         ``(1,)``    bool, ``terminated | truncated``
===========================  ==========  ==================================================

Next observations are not stored (they are the following row; the final one is dropped):
sequence models do not need them and it halves the size of image datasets.

Sub-trajectories are sampled with torchrl's `SliceSampler` keyed on ``"episode"``, so a slice
never crosses from one episode into the next. Episodes shorter than the slice are padded at
their **end** (the sampler repeats the last step) and ``"mask"`` marks the real steps: with causal
attention a right-padded window needs no attention mask, because real tokens never look ahead.
Note that `SliceSampler` picks episodes uniformly, then a window uniformly inside the episode.

Only one writer at a time may hold a dataset (an exclusive lock; a second writer gets a clear
error). Readers open a snapshot: steps appended after `TrajectoryDataset` was opened are not seen.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, SliceSampler, TensorDictReplayBuffer

from agents.spaces import space_from_dict, space_to_dict

log = logging.getLogger(__name__)

FORMAT = "arena-trajectories"
VERSION = 1
_META, _INDEX, _STORAGE, _LOCK = "dataset.json", "episodes.jsonl", "storage", ".lock"


# --------------------------------------------------------------------------- spaces <-> JSON


# --------------------------------------------------------------------------- on-disk helpers


def _read_meta(path: Path) -> dict[str, Any] | None:
    file = path / _META
    if not file.exists():
        return None
    meta = json.loads(file.read_text())
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise ValueError(
            f"{path} is not an {FORMAT} v{VERSION} dataset "
            f"(format={meta.get('format')!r}, version={meta.get('version')!r})"
        )
    return meta


def _open_storage(path: Path, capacity: int) -> LazyMemmapStorage:
    # existsok: files without a saved storage length are left from an interrupted first write.
    storage = LazyMemmapStorage(capacity, scratch_dir=path / _STORAGE, existsok=True)
    if (path / _STORAGE / "storage_metadata.json").exists():
        # Zero-copy: `loads` on the storage's own scratch dir maps the files in place.
        storage.loads(path / _STORAGE)
    return storage


def _read_index(path: Path, num_steps: int) -> tuple[list[dict[str, Any]], bool]:
    """Episode records whose rows are all inside the storage's saved length, and whether any
    record was dropped.

    `add_episode` writes the rows, then the index line, then the storage length; an interrupted
    write can therefore leave one (possibly partial) index line past the saved length.
    """
    file = path / _INDEX
    if not file.exists():
        return [], False
    lines = [line for line in file.read_text().splitlines() if line.strip()]
    episodes = []
    for line in lines:
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            rec = None
        if rec is None or rec["start"] + rec["length"] > num_steps:
            dropped = len(lines) - len(episodes)
            log.warning("dropping %d index line(s) of %s: interrupted write", dropped, path)
            break
        episodes.append(rec)
    return episodes, len(episodes) < len(lines)


def _as_array(x: Any, dtype: np.dtype | None = None) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


# --------------------------------------------------------------------------- writer


class TrajectoryWriter:
    """Appends whole episodes to a dataset directory, creating it if needed.

    Reopening an existing dataset appends to it; the spaces given must equal the stored ones.
    ``max_steps`` is the capacity of a *new* dataset (files are sparse, so a large capacity
    costs no disk until it is filled); an existing dataset keeps its own capacity.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        observation_space: gym.Space,
        action_space: gym.spaces.Box,
        max_steps: int = 1_000_000,
    ):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.path / _LOCK, "a")  # held (and locked) until `close`
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise RuntimeError(f"dataset {self.path} is already open by another writer") from None
        try:
            self._open(observation_space, action_space, max_steps)
        except BaseException:
            self._release()
            raise

    def _open(self, observation_space, action_space, max_steps) -> None:
        if not isinstance(action_space, gym.spaces.Box):
            raise TypeError(f"actions must be a Box space, got {action_space}")
        spec = {
            "observation_space": space_to_dict(observation_space),
            "action_space": space_to_dict(action_space),
        }
        meta = _read_meta(self.path)
        if meta is None:
            meta = {"format": FORMAT, "version": VERSION, **spec, "capacity": int(max_steps)}
            (self.path / _META).write_text(json.dumps(meta, indent=1))
        else:
            for key in spec:
                if meta[key] != spec[key]:
                    raise ValueError(
                        f"{key} of this writer differs from the dataset at {self.path}:\n"
                        f"  dataset: {json.dumps(meta[key])}\n  writer:  {json.dumps(spec[key])}"
                    )
        self.observation_space, self.action_space = observation_space, action_space
        self.capacity = int(meta["capacity"])
        self._storage = _open_storage(self.path, self.capacity)
        self._episodes, dropped = _read_index(self.path, len(self._storage))
        if dropped:  # rewrite the index so it matches the storage again
            self._write_index()
        self._index_file = open(self.path / _INDEX, "a")  # appended to by `add_episode`

    def _episodes_end(self) -> int:
        return self._episodes[-1]["start"] + self._episodes[-1]["length"] if self._episodes else 0

    def _write_index(self) -> None:
        with open(self.path / _INDEX, "w") as f:
            f.writelines(json.dumps(rec) + "\n" for rec in self._episodes)

    @property
    def num_steps(self) -> int:
        return self._episodes_end()

    @property
    def num_episodes(self) -> int:
        return len(self._episodes)

    def _observations(self, observations: Any, T: int) -> torch.Tensor | TensorDict:
        space = self.observation_space
        if isinstance(space, gym.spaces.Dict):
            if not isinstance(observations, Mapping) or set(observations) != set(space.spaces):
                got = sorted(observations) if isinstance(observations, Mapping) else "an array"
                raise ValueError(
                    f"observations must be a dict with keys {sorted(space.spaces)}, got {got}"
                )
            entries = {k: self._entry(observations[k], s, T, k) for k, s in space.spaces.items()}
            return TensorDict(entries, batch_size=[T])
        return self._entry(observations, space, T, "observations")

    @staticmethod
    def _entry(x: Any, space: gym.spaces.Box, T: int, name: str) -> torch.Tensor:
        x = _as_array(x, space.dtype)
        if x.shape != (T, *space.shape):
            raise ValueError(f"{name} have shape {x.shape}, expected {(T, *space.shape)}")
        return torch.from_numpy(np.ascontiguousarray(x))

    def add_episode(
        self,
        observations: np.ndarray | Mapping[str, np.ndarray],
        actions: np.ndarray,
        rewards: np.ndarray,
        *,
        terminated: bool,
        truncated: bool,
        meta: dict | None = None,
    ) -> int:
        """Append one episode of ``T`` steps; returns its episode id.

        ``observations[t]`` is what the agent saw before taking ``actions[t]``, which earned
        ``rewards[t]``: observations ``(T, *obs_shape)`` (or a dict of them), actions ``(T, A)``,
        rewards ``(T,)``. ``meta`` (JSON-able: players, seed, outcome, ...) goes to the index.
        """
        if self._storage is None:
            raise RuntimeError("writer is closed")
        rewards = np.ascontiguousarray(_as_array(rewards, np.float32).reshape(-1))
        T = len(rewards)
        if T == 0:
            raise ValueError("an episode needs at least one step")
        actions = np.ascontiguousarray(_as_array(actions, np.float32))
        if actions.shape != (T, *self.action_space.shape):
            raise ValueError(f"actions have shape {actions.shape}, expected (T={T}, A)")
        obs = self._observations(observations, T)
        start = self.num_steps
        if start + T > self.capacity:
            raise ValueError(
                f"dataset {self.path} is full: {start} + {T} steps > capacity {self.capacity}"
            )
        # Undiscounted return-to-go R_t = sum_{t' >= t} r_t' (Chen et al. 2021, section 3).
        rtg = np.cumsum(rewards[::-1], dtype=np.float64)[::-1].astype(np.float32)
        last = torch.zeros(T, 1, dtype=torch.bool)
        last[-1] = True
        term, trunc = last & bool(terminated), last & bool(truncated)
        episode_id = self.num_episodes
        td = TensorDict(
            {
                "observation": obs,
                "action": torch.from_numpy(actions),
                "return_to_go": torch.from_numpy(rtg.copy()).unsqueeze(-1),
                "timestep": torch.arange(T, dtype=torch.int64),
                "episode": torch.full((T,), episode_id, dtype=torch.int64),
                "next": {
                    "reward": torch.from_numpy(rewards).unsqueeze(-1),
                    "terminated": term,
                    "truncated": trunc,
                    "done": term | trunc,
                },
            },
            batch_size=[T],
        )
        self._storage.set(range(start, start + T), td)
        record = {
            "episode": episode_id,
            "start": start,
            "length": T,
            "return": float(rtg[0]),
            "terminated": bool(terminated),
            "truncated": bool(truncated),
            "meta": meta or {},
        }
        self._index_file.write(json.dumps(record) + "\n")
        self._index_file.flush()
        self._episodes.append(record)
        # Saves the storage's length (the data itself is already in the memory-mapped files).
        self._storage.dumps(self.path / _STORAGE)
        return episode_id

    def add_episodes(self, episodes: Iterable[Any]) -> list[int]:
        """Append episodes given as objects with ``observations``, ``actions``, ``rewards``,
        ``terminated``, ``truncated`` and ``meta`` (as `matches.archive.Episode`); returns
        their ids."""
        return [
            self.add_episode(
                e.observations,
                e.actions,
                e.rewards,
                terminated=e.terminated,
                truncated=e.truncated,
                meta=e.meta,
            )
            for e in episodes
        ]

    def _release(self) -> None:
        fcntl.flock(self._lock, fcntl.LOCK_UN)
        self._lock.close()

    def close(self) -> None:
        """Flush and release the dataset (idempotent)."""
        if getattr(self, "_storage", None) is None:
            return
        self._index_file.close()
        self._storage = None
        self._release()

    def __enter__(self) -> TrajectoryWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# --------------------------------------------------------------------------- reader


class TrajectoryDataset:
    """Read access to a dataset directory: spaces, episodes, and ``[B, K]`` slice sampling."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        meta = _read_meta(self.path)
        if meta is None:
            raise FileNotFoundError(f"no trajectory dataset at {self.path} (missing {_META})")
        self.observation_space = space_from_dict(meta["observation_space"])
        self.action_space: gym.spaces.Box = space_from_dict(meta["action_space"])
        self.capacity = int(meta["capacity"])
        self._storage = _open_storage(self.path, self.capacity)
        self._episodes, _ = _read_index(self.path, len(self._storage))
        self._buffers: dict[int, TensorDictReplayBuffer] = {}

    def __len__(self) -> int:
        """Number of steps."""
        return self._episodes[-1]["start"] + self._episodes[-1]["length"] if self._episodes else 0

    @property
    def num_episodes(self) -> int:
        return len(self._episodes)

    @property
    def storage(self) -> LazyMemmapStorage:
        """The underlying torchrl storage (rows ``[0, len(self))`` are valid)."""
        return self._storage

    def episode_returns(self) -> np.ndarray:
        """Undiscounted return of every episode, ``(num_episodes,)`` float64."""
        return np.array([rec["return"] for rec in self._episodes], dtype=np.float64)

    def episode_lengths(self) -> np.ndarray:
        return np.array([rec["length"] for rec in self._episodes], dtype=np.int64)

    def episode_info(self, i: int) -> dict[str, Any]:
        """Index record of episode `i`: start row, length, return, flags and its ``meta``."""
        return dict(self._episodes[i])

    def episode(self, i: int) -> TensorDict:
        """Episode `i` as a TensorDict ``[T]`` (a copy, safe to modify)."""
        rec = self._episodes[i]
        return self._storage[rec["start"] : rec["start"] + rec["length"]].clone()

    def __iter__(self) -> Iterator[TensorDict]:
        for i in range(self.num_episodes):
            yield self.episode(i)

    def replay_buffer(
        self, slice_len: int, batch_size: int | None = None
    ) -> TensorDictReplayBuffer:
        """A torchrl buffer over this dataset whose ``sample(n)`` gives ``n // slice_len`` slices
        of ``slice_len`` steps, flat (``[n]``); see `sample` for the ``[B, K]`` form."""
        if len(self) == 0:
            raise ValueError(f"dataset {self.path} is empty")
        if batch_size is not None and batch_size % slice_len:
            raise ValueError("batch_size must be a multiple of slice_len")
        sampler = SliceSampler(
            slice_len=slice_len,
            traj_key="episode",
            strict_length=False,  # keep episodes shorter than the slice ...
            pad_output=True,  # ... padded at their end, with ("collector", "mask")
            cache_values=True,  # the snapshot is static
            truncated_key=None,  # keep the stored flags instead of marking slice ends
            init_key=None,
        )
        return TensorDictReplayBuffer(storage=self._storage, sampler=sampler, batch_size=batch_size)

    def sample(
        self,
        batch_size: int,
        slice_len: int,
        generator: torch.Generator | int | None = None,
    ) -> TensorDict:
        """``batch_size`` windows of ``slice_len`` consecutive steps of one episode each.

        Returns a TensorDict ``[batch_size, slice_len]`` with the storage keys and ``"mask"``
        (bool, False on padding after the end of an episode shorter than ``slice_len``).
        ``generator`` is a ``torch.Generator`` or a seed; None uses torch's global RNG.
        """
        rb = self._buffers.get(slice_len)
        if rb is None:
            rb = self._buffers[slice_len] = self.replay_buffer(slice_len)
        if isinstance(generator, int):
            generator = torch.Generator().manual_seed(generator)
        rb.set_rng(generator)
        flat = rb.sample(batch_size * slice_len)  # (B * K,)
        mask = flat.get(("collector", "mask"), None)
        flat = flat.exclude("index", "collector")
        out = flat.reshape(batch_size, slice_len)  # (B, K)
        if mask is None:  # no episode was shorter than the slice
            mask = torch.ones(batch_size * slice_len, dtype=torch.bool)
        out.set("mask", mask.reshape(batch_size, slice_len))
        return out
