"""Trajectory datasets: round trip, append, rtg, slice sampling, spec checks (agents.datasets)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from agents.datasets import TrajectoryDataset, TrajectoryWriter
from agents.spaces import space_from_dict, space_to_dict

DICT_OBS = gym.spaces.Dict(
    vision=gym.spaces.Box(0, 255, (4, 4, 3), np.uint8),
    proprio=gym.spaces.Box(-1.0, 1.0, (2,), np.float32),
)
VEC_OBS = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
ACT = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)


def _dict_episode(rng: np.random.Generator, T: int):
    obs = {
        "vision": rng.integers(0, 256, (T, 4, 4, 3), dtype=np.uint8),
        "proprio": rng.uniform(-1, 1, (T, 2)).astype(np.float32),
    }
    return obs, rng.uniform(-1, 1, (T, 2)).astype(np.float32), rng.normal(size=T).astype(np.float32)


def test_space_json_round_trip():
    for space in (DICT_OBS, VEC_OBS, ACT, gym.spaces.Box(np.array([0, -1]), np.array([1, 2]))):
        assert space_from_dict(json.loads(json.dumps(space_to_dict(space)))) == space


def test_round_trip_append_and_rtg(tmp_path):
    rng = np.random.default_rng(0)
    written = []
    with TrajectoryWriter(tmp_path, DICT_OBS, ACT, max_steps=1000) as w:
        for T in (3, 8):
            ep = _dict_episode(rng, T)
            w.add_episode(*ep, terminated=True, truncated=False, meta={"players": ["a", "b"]})
            written.append(ep)
    # Reopen and append, as the match archive does over time.
    obs, act, _ = _dict_episode(rng, 3)
    hand_rewards = np.array([1.0, 2.0, 3.0], np.float32)
    with TrajectoryWriter(tmp_path, DICT_OBS, ACT) as w:
        assert w.num_episodes == 2 and w.num_steps == 11
        assert w.add_episode(obs, act, hand_rewards, terminated=False, truncated=True) == 2
    written.append((obs, act, hand_rewards))

    ds = TrajectoryDataset(tmp_path)
    assert ds.observation_space == DICT_OBS and ds.action_space == ACT
    assert len(ds) == 14 and ds.num_episodes == 3
    np.testing.assert_allclose(ds.episode_returns(), [ep[2].sum() for ep in written], rtol=1e-6)
    assert ds.episode_info(0)["meta"] == {"players": ["a", "b"]}
    for i, (episode, (obs, act, rew)) in enumerate(zip(ds, written, strict=True)):
        T = len(rew)
        np.testing.assert_array_equal(episode["observation", "vision"].numpy(), obs["vision"])
        np.testing.assert_array_equal(episode["observation", "proprio"].numpy(), obs["proprio"])
        np.testing.assert_array_equal(episode["action"].numpy(), act)
        np.testing.assert_array_equal(episode["next", "reward"].squeeze(-1).numpy(), rew)
        assert episode["timestep"].tolist() == list(range(T))
        assert episode["episode"].tolist() == [i] * T
        done = episode["next", "done"].squeeze(-1)
        assert done.tolist() == [False] * (T - 1) + [True]
    # Hand computation: rewards (1, 2, 3) -> returns-to-go (6, 5, 3); truncated, not terminated.
    last = ds.episode(2)
    assert last["return_to_go"].squeeze(-1).tolist() == [6.0, 5.0, 3.0]
    assert last["next", "truncated"].squeeze(-1).tolist() == [False, False, True]
    assert not last["next", "terminated"].any()


def test_sampled_slices_stay_in_one_episode(tmp_path):
    rng = np.random.default_rng(1)
    lengths = (2, 9, 5, 1, 12)
    with TrajectoryWriter(tmp_path, VEC_OBS, ACT) as w:
        for T in lengths:
            # Observation column 0 is the episode index, column 1 the timestep: checkable below.
            obs = np.stack([np.full(T, len(lengths)), np.arange(T), rng.normal(size=T)], 1)
            obs[:, 0] = w.num_episodes
            w.add_episode(
                obs,
                rng.uniform(-1, 1, (T, 2)),
                rng.normal(size=T),
                terminated=True,
                truncated=False,
            )
    ds = TrajectoryDataset(tmp_path)
    K = 4
    batch = ds.sample(256, K, generator=0)
    assert batch.batch_size == torch.Size([256, K])
    assert batch["observation"].shape == (256, K, 3) and batch["return_to_go"].shape == (256, K, 1)
    mask, ep, t = batch["mask"], batch["episode"], batch["timestep"]
    for row in range(256):
        n = int(mask[row].sum())
        assert mask[row].tolist() == [True] * n + [False] * (K - n)  # padding only at the end
        assert n == min(K, lengths[ep[row, 0]])  # only episodes shorter than K are padded
        assert (ep[row] == ep[row, 0]).all()  # never crosses into another episode
        assert t[row, :n].tolist() == list(range(int(t[row, 0]), int(t[row, 0]) + n))
        assert (batch["observation"][row, :n, 0] == ep[row, :n]).all()
        assert (batch["observation"][row, :n, 1] == t[row, :n]).all()
    assert set(ep[:, 0].tolist()) == set(range(len(lengths)))
    # Same seed, same batch; another seed, another batch.
    again = ds.sample(256, K, generator=torch.Generator().manual_seed(0))
    assert torch.equal(again["timestep"], t) and torch.equal(again["episode"], ep)
    assert not torch.equal(ds.sample(256, K, generator=1)["timestep"], batch["timestep"])


def test_writer_spec_mismatch_is_an_error(tmp_path):
    rng = np.random.default_rng(2)
    with TrajectoryWriter(tmp_path, DICT_OBS, ACT) as w:
        w.add_episode(*_dict_episode(rng, 2), terminated=True, truncated=False)
    with pytest.raises(ValueError, match="observation_space .* differs"):
        TrajectoryWriter(tmp_path, VEC_OBS, ACT)
    with pytest.raises(ValueError, match="action_space .* differs"):
        TrajectoryWriter(tmp_path, DICT_OBS, gym.spaces.Box(-1.0, 1.0, (3,), np.float32))
    # The failed writers released the lock: a matching writer can still append.
    with TrajectoryWriter(tmp_path, DICT_OBS, ACT) as w:
        w.add_episode(*_dict_episode(rng, 2), terminated=True, truncated=False)
    assert TrajectoryDataset(tmp_path).num_episodes == 2


def test_writer_errors(tmp_path):
    rng = np.random.default_rng(3)
    with TrajectoryWriter(tmp_path, VEC_OBS, ACT, max_steps=5) as w:
        with pytest.raises(RuntimeError, match="another writer"):
            TrajectoryWriter(tmp_path, VEC_OBS, ACT)
        with pytest.raises(ValueError, match="shape"):
            w.add_episode(
                np.zeros((3, 4)), np.zeros((3, 2)), np.zeros(3), terminated=True, truncated=False
            )
        with pytest.raises(ValueError, match="dict"):
            TrajectoryWriter(tmp_path / "d", DICT_OBS, ACT).add_episode(
                np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(3), terminated=True, truncated=False
            )
        w.add_episode(
            rng.normal(size=(4, 3)), np.zeros((4, 2)), np.zeros(4), terminated=True, truncated=False
        )
        with pytest.raises(ValueError, match="full"):
            w.add_episode(
                np.zeros((2, 3)), np.zeros((2, 2)), np.zeros(2), terminated=True, truncated=False
            )
    with pytest.raises(FileNotFoundError):
        TrajectoryDataset(tmp_path / "nowhere")


def test_interrupted_write_is_dropped(tmp_path):
    with TrajectoryWriter(tmp_path, VEC_OBS, ACT) as w:
        w.add_episode(
            np.zeros((2, 3)), np.zeros((2, 2)), np.ones(2), terminated=True, truncated=False
        )
    # An index line whose rows never made it into the storage's saved length.
    with open(tmp_path / "episodes.jsonl", "a") as f:
        f.write(json.dumps({"episode": 1, "start": 2, "length": 3, "return": 0.0}) + "\n")
    assert TrajectoryDataset(tmp_path).num_episodes == 1
    with TrajectoryWriter(tmp_path, VEC_OBS, ACT) as w:
        assert (
            w.add_episode(
                np.zeros((3, 3)), np.zeros((3, 2)), np.ones(3), terminated=True, truncated=False
            )
            == 1
        )
    ds = TrajectoryDataset(tmp_path)
    assert len(ds) == 5 and ds.episode_returns().tolist() == [2.0, 3.0]
