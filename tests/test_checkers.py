"""The ecosystem's own checkers on every face of the env (issue 13): PettingZoo's API, seed,
max_cycles, render and performance tests; torchrl's `check_env_specs` on each torchrl face
(through `PettingZooWrapper` too); Gymnasium's `check_env` on the self-play Gymnasium face.

Episodes are kept short through ``max_cycles``. PettingZoo's `bombardment_test` and
`parallel_seed_test` are left out on purpose: the first treats AEC `step()`'s None as an
observation, the second stops after one step (tests/test_env.py still runs the latter).
"""

from __future__ import annotations

import logging
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    performance_benchmark,
    render_test,
    seed_test,
)
from rerun.chunk import RrdReader
from torchrl.envs import GymWrapper, PettingZooWrapper
from torchrl.envs.utils import check_env_specs

from agents.training import GymEnvs, make_gym_env
from arena import swordfight_v0
from arena.env import viewer
from arena.env.core import NU, TERMS
from arena.env.torchrl_env import SwordfightTorchEnv
from arena.training.selfplay import OpponentPool, SelfPlayEnv
from arena.training.selfplay_gym import ENV_ID, SelfPlayGymEnv

# torchrl's wrapper warns that it was tested with PettingZoo 1.24.3; we pin 1.27.0.
pytestmark = pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")


@pytest.fixture
def headless(monkeypatch):
    """No display and no Rerun viewer listening, as in CI (whatever the machine has)."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(viewer, "_viewer_listening", lambda port=viewer.VIEWER_PORT: False)


# ---------------------------------------------------------------- PettingZoo


@pytest.mark.filterwarnings("ignore::UserWarning:pettingzoo.test.api_test")
@pytest.mark.parametrize("numeric_infos", [False, True])
def test_pettingzoo_aec_api(numeric_infos):
    api_test(swordfight_v0.env(max_cycles=30, numeric_infos=numeric_infos), num_cycles=40)


def test_pettingzoo_parallel_api_with_numeric_infos():
    parallel_api_test(swordfight_v0.parallel_env(max_cycles=30, numeric_infos=True), num_cycles=40)


def test_pettingzoo_aec_seed():
    seed_test(lambda: swordfight_v0.env(max_cycles=30), num_cycles=40)


def test_pettingzoo_max_cycles():
    max_cycles_test(swordfight_v0)


def test_max_cycles_is_an_alias_of_max_steps():
    assert swordfight_v0.parallel_env(max_cycles=7).config.max_steps == 7
    assert swordfight_v0.parallel_env(max_cycles=7, max_steps=7).config.max_steps == 7
    with pytest.raises(TypeError, match="alias"):
        swordfight_v0.parallel_env(max_cycles=7, max_steps=8)
    assert SwordfightTorchEnv(1, max_cycles=3).config.max_steps == 3


def test_pettingzoo_render(headless):
    render_test(lambda render_mode=None: swordfight_v0.env(render_mode=render_mode, max_cycles=10))


def test_pettingzoo_performance_benchmark(capsys):
    performance_benchmark(swordfight_v0.env(max_cycles=20))  # runs for 5 s, resets included
    assert "turns per second" in capsys.readouterr().out


# ---------------------------------------------------------------- render_mode="human"


def test_human_mode_streams_bodies_cameras_and_score(tmp_path, monkeypatch):
    path = tmp_path / "live.rrd"

    def to_file(rec):  # stands in for a live viewer
        rec.save(path)
        return str(path)

    monkeypatch.setattr(viewer, "attach_viewer", to_file)
    env = swordfight_v0.parallel_env(render_mode="human", max_cycles=5)
    env.reset(seed=0)
    while env.agents:
        env.step({a: np.zeros(NU, np.float32) for a in env.agents})
    assert env.render() is None
    env.close()
    entities: dict[str, int] = {}
    for chunk in RrdReader(path).store().stream():
        key = ("static:" if chunk.is_static else "") + chunk.entity_path
        entities[key] = entities.get(key, 0) + chunk.num_rows
    bodies = env.draw_bodies()
    assert all(f"static:/{b}" in entities for b in bodies[:3])
    for path_ in (f"/{bodies[0]}", "/red/camera", "/blue/camera", "/score/red"):
        assert entities.get(path_, 0) >= 6, path_  # the reset and five steps


def test_human_mode_headless_warns_and_buffers_nothing(headless, caplog):
    env = swordfight_v0.parallel_env(render_mode="human", max_cycles=3)
    with caplog.at_level(logging.WARNING, logger="arena.env.viewer"):
        env.reset(seed=0)
        env.step({a: np.zeros(NU, np.float32) for a in env.agents})
    assert "nothing is shown" in caplog.text
    assert env._view is not None and env._view.rec is None
    env.close()


# ---------------------------------------------------------------- numeric infos


def test_numeric_infos_hold_the_same_facts_as_the_full_ones():
    full = swordfight_v0.parallel_env(max_cycles=6)
    num = swordfight_v0.parallel_env(max_cycles=6, numeric_infos=True)
    rng = np.random.default_rng(0)
    _, fi = full.reset(seed=3)
    _, ni = num.reset(seed=3)
    keys = set(ni["red"])
    while full.agents:
        actions = {a: rng.uniform(-1, 1, NU).astype(np.float32) for a in full.agents}
        *_, fi = full.step(actions)
        *_, ni = num.step(actions)
        for a in ("red", "blue"):
            assert set(ni[a]) == keys  # the same keys every step: what torchrl builds specs from
            terms = [fi[a]["reward_terms"][t] for t in TERMS]
            np.testing.assert_allclose(ni[a]["reward_terms"], terms, rtol=1e-6)
            assert ni[a]["score"].tolist() == [fi[a]["score"]["red"], fi[a]["score"]["blue"]]
            assert ni[a]["hits"] == fi[a]["hits"] and ni[a]["down"] == fi[a]["down"]
    for a in ("red", "blue"):
        assert swordfight_v0.END_REASONS[ni[a]["end_reason"]] == fi[a]["end_reason"] == "time_limit"
        assert ni[a]["outcome"] == 0 and fi[a]["winner"] is None


def test_default_infos_are_not_for_torchrl_the_option_is():
    with pytest.raises(RuntimeError, match="dtype of dict"):
        PettingZooWrapper(swordfight_v0.parallel_env(max_cycles=5))
    env = PettingZooWrapper(swordfight_v0.parallel_env(max_cycles=5, numeric_infos=True))
    rollout = env.rollout(12, break_when_any_done=False)  # over two episode ends
    assert rollout["next", "red", "info", "reward_terms"].shape == (12, 1, len(TERMS))
    ended = rollout["next", "done"].reshape(-1)
    assert ended.tolist() == [i in (4, 9) for i in range(12)]
    reasons = rollout["next", "blue", "info", "end_reason"].reshape(-1)
    assert reasons[ended].tolist() == [swordfight_v0.END_REASONS.index("time_limit")] * 2


# ---------------------------------------------------------------- torchrl: every face

FACES = {
    "pettingzoo_parallel": lambda: PettingZooWrapper(
        swordfight_v0.parallel_env(max_cycles=10, numeric_infos=True)
    ),
    "pettingzoo_aec": lambda: PettingZooWrapper(
        swordfight_v0.env(max_cycles=10, numeric_infos=True), use_mask=True
    ),
    "batched": lambda: SwordfightTorchEnv(2, max_steps=10),
    "selfplay": lambda: SelfPlayEnv(2, OpponentPool(None, fixed="random"), latest=lambda: None),
    "selfplay_gymnasium": lambda: GymWrapper(SelfPlayGymEnv("random", max_steps=10)),
    "selfplay_gymnasium_in_gym_envs": lambda: GymEnvs(
        [SelfPlayGymEnv("random", max_steps=10) for _ in range(2)]
    ),
    "hopper_in_gym_envs": lambda: make_gym_env("Hopper-v5", num_envs=2),
}


@pytest.mark.parametrize("face", sorted(FACES))
def test_torchrl_check_env_specs(face):
    check_env_specs(FACES[face](), seed=0)


# ---------------------------------------------------------------- Gymnasium


def test_gymnasium_check_env_on_the_selfplay_face():
    env = gym.make(f"arena.training.selfplay_gym:{ENV_ID}", max_steps=20)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity")  # proprio is unbounded
        check_env(env.unwrapped)  # seeding, determinism, spaces, rgb_array render
    env.close()


def test_selfplay_gymnasium_face_plays_both_colours_against_its_opponent():
    env = SelfPlayGymEnv("still", max_steps=3)
    colours = []
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space and info["opponent"] == "still"
    for _ in range(4):
        colours.append(info["colour"])
        done = False
        while not done:
            obs, reward, term, trunc, info = env.step(env.action_space.sample())
            assert reward == pytest.approx(sum(info["reward_terms"].values()), abs=1e-5)
            done = term or trunc
        obs, info = env.reset()
    assert colours == ["red", "blue", "red", "blue"]
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="latest"):
        SelfPlayGymEnv("latest")


def _vector_env_in_gym_wrapper(make, n: int, seed: int) -> GymWrapper:
    """What `make_gym_env` was before `GymEnvs`: torchrl's wrapper over Gymnasium's vector env."""
    if n == 1:
        env = GymWrapper(make())
    else:
        mode = {"autoreset_mode": gym.vector.AutoresetMode.DISABLED}
        env = GymWrapper(gym.vector.SyncVectorEnv([make] * n, **mode))
    env.set_seed(seed)
    return env


@pytest.mark.parametrize(
    "task",
    [
        ("Pendulum-v1", 1),
        ("Hopper-v5", 1),
        ("Hopper-v5", 3),
        ("selfplay", 2),  # Dict observations (vision, proprio), an episode every 6 steps
    ],
)
def test_gym_envs_step_as_torchrl_gym_wrapper_over_the_vector_env(task):
    """The same keys, dtypes and values, episode ends and resets included, under seeded random
    actions."""
    env_id, n = task
    if env_id == "selfplay":

        def make():
            return SelfPlayGymEnv("still", max_steps=6)
    else:

        def make():
            return gym.wrappers.RescaleAction(gym.make(env_id, disable_env_checker=True), -1.0, 1.0)

    ours = GymEnvs([make() for _ in range(n)], batched=n > 1)
    ours.set_seed(7)
    rollouts = []
    for env in (ours, _vector_env_in_gym_wrapper(make, n, 7)):
        torch.manual_seed(0)
        rollouts.append(env.rollout(450, break_when_any_done=False))
        env.close()
    a, b = rollouts
    keys = sorted(a.keys(True, True), key=str)
    assert keys == sorted(b.keys(True, True), key=str)
    assert a["next", "done"].sum() >= 2 * n  # resets were exercised
    for key in keys:
        assert a[key].dtype == b[key].dtype, key
        assert torch.equal(a[key], b[key]), key


def test_gym_envs_name_what_they_cannot_wrap():
    discrete = gym.make("CartPole-v1")
    with pytest.raises(TypeError, match="action space is Discrete"):
        GymEnvs([discrete])
    with pytest.raises(ValueError, match="exactly one"):
        GymEnvs([gym.make("Pendulum-v1"), gym.make("Pendulum-v1")], batched=False)


def test_gymnasium_mujoco_tasks_build():
    """``arena train --env gym:Hopper-v5`` needs gymnasium[mujoco] (imageio) installed."""
    env = gym.make("Hopper-v5")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.close()
