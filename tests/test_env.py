"""The swordfight env: API, invariants, rewards, fairness, bad input, both faces."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch
from pettingzoo.test import parallel_api_test, parallel_seed_test
from torchrl.envs.utils import check_env_specs

from arena import swordfight_v0
from arena.env.core import NU, SwordfightConfig, SwordfightCore, proprio_names
from arena.env.physics import JOINTS
from arena.env.rewards import (
    BALANCE_MARGIN,
    GUARD_REACH,
    GUARD_WIDTH,
    TERMS,
    balance_excess,
    guard_cover,
)
from arena.env.torchrl_env import SwordfightTorchEnv
from matches.drawing import Drawable, Scenery


def random_actions(rng, env):
    return {a: rng.uniform(-1, 1, NU).astype(np.float32) for a in env.possible_agents}


def zero_actions():
    return {a: np.zeros(NU, np.float32) for a in ("red", "blue")}


# ---------------------------------------------------------------- API and model


def test_pettingzoo_parallel_api():
    parallel_api_test(swordfight_v0.parallel_env(max_steps=150), num_cycles=200)


def test_pettingzoo_seed():
    parallel_seed_test(lambda: swordfight_v0.parallel_env(max_steps=60))


def test_aec_env_runs():
    env = swordfight_v0.env(max_steps=20)
    env.reset(seed=0)
    steps = 0
    for _agent in env.agent_iter():
        _, _, term, trunc, _ = env.last()
        env.step(None if term or trunc else np.zeros(NU, np.float32))
        steps += 1
    assert steps >= 40


def test_torchrl_batched_face_specs():
    env = SwordfightTorchEnv(3, max_steps=20)
    check_env_specs(env)
    rollout = env.rollout(30, break_when_any_done=False)
    assert rollout.shape == (3, 30)
    assert rollout["red", "observation", "vision"].dtype == torch.uint8
    # the next observation is not the current one (the classic "next state == state" bug)
    assert not torch.equal(
        rollout["red", "observation", "proprio"], rollout["next", "red", "observation", "proprio"]
    )


def test_pinned_model_counts():
    env = swordfight_v0.parallel_env()
    m = env.model
    assert m.nu == 2 * 21 and len(JOINTS) == 21
    assert m.nbody == 1 + 2 * 16
    assert m.njnt == 2 * 22  # a free joint and 21 hinges per fighter
    assert m.ncam == 2
    for colour in ("red", "blue"):
        for j in JOINTS:
            assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{colour}/{j}") >= 0
    assert env.frame_skip == 5 and math.isclose(env.dt, 0.025)
    obs_space = env.observation_space("red")
    assert obs_space["vision"].shape == (10, 10, 3) and obs_space["proprio"].shape == (67,)
    assert env.observation_space("red") is env.observation_space("blue")  # built once
    assert len(proprio_names()) == 67 and len(proprio_names(False)) == 55


# ---------------------------------------------------------------- invariants over rollouts


def test_long_random_rollout_no_nan_obs_in_space_not_constant():
    env = swordfight_v0.parallel_env(max_steps=400)
    space = env.observation_space("red")
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=1)
    history = []
    for t in range(1200):
        obs, rewards, term, trunc, infos = env.step(random_actions(rng, env))
        for a in env.possible_agents:
            assert np.isfinite(obs[a]["proprio"]).all()
            assert space.contains(obs[a]), f"observation of {a} outside its space at step {t}"
            assert np.isfinite(rewards[a])
        history.append(obs["red"])
        if any(term.values()) or any(trunc.values()):
            obs, _ = env.reset()
    proprio = np.stack([o["proprio"] for o in history])
    vision = np.stack([o["vision"] for o in history])
    constant = [n for n, s in zip(proprio_names(), proprio.std(axis=0), strict=True) if s == 0]
    assert not constant, f"proprio entries constant over a random rollout: {constant}"
    assert (vision.reshape(len(vision), -1).std(axis=0) > 0).mean() > 0.5


def test_observations_do_not_alias_internal_buffers():
    env = swordfight_v0.parallel_env()
    obs, _ = env.reset(seed=0)
    saved = {a: {k: v.copy() for k, v in o.items()} for a, o in obs.items()}
    rng = np.random.default_rng(0)
    for _ in range(3):
        env.step(random_actions(rng, env))
    for a in obs:
        for k in obs[a]:
            np.testing.assert_array_equal(obs[a][k], saved[a][k])
    obs2, *_ = env.step(random_actions(rng, env))
    obs2["red"]["proprio"][:] = 123.0
    assert not np.allclose(env.core.datas[0].qpos[:5], 123.0)


def test_randomised_resets():
    env = swordfight_v0.parallel_env()
    a, _ = env.reset(seed=1)
    b, _ = env.reset(seed=2)
    c, _ = env.reset(seed=1)
    assert not np.array_equal(a["red"]["proprio"], b["red"]["proprio"])
    np.testing.assert_array_equal(a["red"]["proprio"], c["red"]["proprio"])


def test_reward_is_exactly_sum_of_terms():
    env = swordfight_v0.parallel_env(max_steps=300)
    rng = np.random.default_rng(3)
    env.reset(seed=3)
    seen = dict.fromkeys(TERMS, False)
    for _ in range(300):
        _, rewards, term, trunc, infos = env.step(random_actions(rng, env))
        for a in env.possible_agents:
            terms = infos[a]["reward_terms"]
            assert set(terms) == set(TERMS)
            assert rewards[a] == sum(terms[t] for t in TERMS)
            for t in TERMS:
                seen[t] |= terms[t] != 0.0
        if any(term.values()) or any(trunc.values()):
            break
    assert seen["upright"] and seen["approach"] and seen["control"]


def test_shaping_scales_non_outcome_terms():
    rewards = {"block": 0.5, "guard": 0.2, "balance": 1.0}  # off by default
    w1 = SwordfightConfig.from_kwargs(rewards=rewards, shaping=1.0).rewards.weights()
    w0 = SwordfightConfig.from_kwargs(rewards=rewards, shaping=0.0).rewards.weights()
    assert (w0[:2] == w1[:2]).all() and (w1[:2] != 0).all()  # hit, knockdown: outcome terms
    assert (w0[2:] == 0).all() and (w1[2:] != 0).all()
    with pytest.raises(ValueError, match="shaping"):
        SwordfightConfig.from_kwargs(shaping=1.5)


# ---------------------------------------------------------------- hits and blocks


def _place_blue_on_red_blade(env, target: str, from_tip: float = 0.15) -> None:
    """Move blue bodily so that its `target` geom's centre sits on red's blade, `from_tip` metres
    from the tip."""
    m, d, L = env.model, env.data, env.core.layout
    tip = d.site_xpos[L.sword_tip[0]]
    hand = d.xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "red/right_hand")]
    point = tip - from_tip * (tip - hand) / np.linalg.norm(tip - hand)
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"blue/{target}")
    adr = L.root_qpos[1]
    d.qpos[adr : adr + 3] += point - d.geom_xpos[g]
    mujoco.mj_forward(m, d)


@pytest.mark.parametrize("target,kind", [("torso", "hit"), ("head", "hit"), ("shield", "block")])
def test_hit_and_block_on_hand_built_states(target, kind):
    env = swordfight_v0.parallel_env(hits_to_win=3)
    env.reset(seed=0)
    # the tip just pierces the (thin) shield; it reaches well into a body
    _place_blue_on_red_blade(env, target, from_tip=0.0 if target == "shield" else 0.15)
    _, rewards, _, _, infos = env.step(zero_actions())
    events = infos["red"]["events"]
    assert len(events) == 1, events
    assert events, "no contact event from a blade inside the opponent"
    assert events[0]["type"] == kind and events[0]["attacker"] == "red"
    assert events[0]["target"] == "blue"
    # the contact point: on red's blade, inside the blue part put there
    point = env.data.geom_xpos[
        mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, f"blue/{target}")
    ]
    assert np.linalg.norm(np.subtract(events[0]["pos"], point)) < 0.15
    if kind == "hit":
        assert events[0]["part"] == target
        assert infos["red"]["reward_terms"]["hit"] == 1.0
        assert infos["blue"]["reward_terms"]["hit"] == -1.0
        assert infos["red"]["score"] == {"red": 1, "blue": 0}
    else:
        assert infos["blue"]["blocks"] == 1
        assert infos["red"]["reward_terms"]["hit"] == 0.0 == infos["blue"]["reward_terms"]["hit"]
        assert infos["blue"]["reward_terms"]["block"] == 0.0  # blocks earn nothing by default
        assert infos["red"]["score"] == {"red": 0, "blue": 0}
    # zero-sum outcome
    assert infos["red"]["reward_terms"]["hit"] + infos["blue"]["reward_terms"]["hit"] == 0.0


def test_a_block_reward_pays_the_shield_once_per_contact():
    env = swordfight_v0.parallel_env(hits_to_win=3, rewards={"block": 0.5})
    env.reset(seed=0)
    _place_blue_on_red_blade(env, "shield", from_tip=0.0)
    _, rewards, _, _, infos = env.step(zero_actions())
    assert infos["blue"]["blocks"] == 1
    assert infos["blue"]["reward_terms"]["block"] == 0.5  # shaping 1
    assert infos["red"]["reward_terms"]["block"] == 0.0
    assert rewards["blue"] == sum(infos["blue"]["reward_terms"].values())
    _place_blue_on_red_blade(env, "shield", from_tip=0.0)
    _, _, _, _, infos = env.step(zero_actions())  # still on the shield: the same block
    assert infos["blue"]["reward_terms"]["block"] == 0.0


def test_guard_cover_measures_the_shield_against_the_line_to_the_blade():
    torso, tip = np.zeros(3), np.array([0.6, 0.0, 0.0])
    on_line = guard_cover(torso, tip, np.array([0.3, 0.0, 0.0]))
    half_off = guard_cover(torso, tip, np.array([0.3, GUARD_WIDTH / 2, 0.0]))
    far_off = guard_cover(torso, tip, np.array([0.3, 0.0, GUARD_WIDTH + 0.01]))
    behind = guard_cover(torso, tip, np.array([-GUARD_WIDTH / 2, 0.0, 0.0]))  # nearest: the torso
    assert on_line == 1.0 and half_off == pytest.approx(0.5) and far_off == 0.0
    assert behind == pytest.approx(0.5)
    out_of_reach = np.array([GUARD_REACH + 0.01, 0.0, 0.0])
    assert guard_cover(torso, out_of_reach, np.array([0.3, 0.0, 0.0])) == 0.0
    # batched over leading axes
    both = guard_cover(np.zeros((2, 3)), np.stack([tip, out_of_reach]), np.full((2, 3), 0.1))
    assert both.shape == (2,) and both[0] > 0.0 and both[1] == 0.0


def test_a_guard_reward_pays_a_shield_in_the_blades_way_each_step():
    env = swordfight_v0.parallel_env(hits_to_win=3)
    env.reset(seed=0)
    _place_blue_on_red_blade(env, "shield", from_tip=0.0)
    _, _, _, _, infos = env.step(zero_actions())
    assert infos["blue"]["reward_terms"]["guard"] == 0.0  # off by default

    env = swordfight_v0.parallel_env(hits_to_win=3, rewards={"guard": 0.5})
    env.reset(seed=0)
    _, _, _, _, infos = env.step(zero_actions())  # 2.5 m apart: no blade within reach
    assert infos["blue"]["reward_terms"]["guard"] == 0.0 == infos["red"]["reward_terms"]["guard"]
    _place_blue_on_red_blade(env, "shield", from_tip=0.0)
    _, rewards, _, _, infos = env.step(zero_actions())
    d, L = env.data, env.core.layout
    cover = guard_cover(d.xpos[L.torso[1]], d.site_xpos[L.sword_tip[0]], d.geom_xpos[L.shield[1]])
    assert 0.5 < cover <= 1.0  # the shield sits on red's blade tip, in front of blue's torso
    assert infos["blue"]["reward_terms"]["guard"] == pytest.approx(0.5 * cover)
    assert rewards["blue"] == sum(infos["blue"]["reward_terms"].values())


def test_balance_excess_measures_the_extrapolated_centre_of_mass_beyond_the_feet():
    feet = np.array([[-0.05, -0.1, 0.0], [0.05, -0.1, 0.0], [-0.05, 0.1, 0.0], [0.05, 0.1, 0.0]])
    com, still = np.array([0.0, 0.0, 1.0]), np.zeros(3)
    assert balance_excess(com, still, feet) == 0.0  # over the feet, at rest
    lean = np.array([BALANCE_MARGIN + 0.1, 0.0, 1.0])
    assert balance_excess(lean, still, feet) == pytest.approx(0.1)
    # moving at v: the extrapolated centre is v / sqrt(g / height) ahead (1 m high: v / 3.13)
    v = np.array([0.0, (BALANCE_MARGIN + 0.2) * np.sqrt(9.81), 0.0])
    assert balance_excess(com, v, feet) == pytest.approx(0.2)
    assert balance_excess(com, -v, feet) == pytest.approx(0.2)
    both = balance_excess(np.stack([com, lean]), np.zeros((2, 3)), np.stack([feet, feet]))
    assert both.shape == (2,) and both[0] == 0.0 and both[1] == pytest.approx(0.1)


def test_a_balance_reward_charges_a_fighter_whose_mass_leaves_its_feet():
    env = swordfight_v0.parallel_env(hits_to_win=3)
    env.reset(seed=0)
    _, _, _, _, infos = env.step(zero_actions())
    assert infos["red"]["reward_terms"]["balance"] == 0.0  # off by default

    env = swordfight_v0.parallel_env(hits_to_win=3, rewards={"balance": 2.0})
    env.reset(seed=0)
    _, _, _, _, infos = env.step(zero_actions())  # standing still over its feet
    terms = {c: infos[c]["reward_terms"]["balance"] for c in ("red", "blue")}
    assert terms == {"red": 0.0, "blue": 0.0}
    m, d, L = env.model, env.data, env.core.layout
    d.qvel[L.root_dof[0]] = 2.5  # red's whole body shoved at 2.5 m/s along x
    mujoco.mj_forward(m, d)
    _, rewards, _, _, infos = env.step(zero_actions())
    mujoco.mj_subtreeVel(m, d)
    excess = balance_excess(
        d.subtree_com[L.torso[0]], d.subtree_linvel[L.torso[0]], d.geom_xpos[L.feet[0]]
    )
    assert excess > 0.2  # the shove carries its centre of mass well beyond the margin
    assert infos["red"]["reward_terms"]["balance"] == pytest.approx(-2.0 * excess)
    assert infos["blue"]["reward_terms"]["balance"] == 0.0
    assert rewards["red"] == sum(infos["red"]["reward_terms"].values())


def test_contact_counts_once_until_blade_leaves():
    env = swordfight_v0.parallel_env(hits_to_win=10)
    env.reset(seed=0)
    _place_blue_on_red_blade(env, "torso")
    hits = 0
    for _ in range(2):  # still inside: the same contact
        _, _, _, _, infos = env.step(zero_actions())
        hits += sum(e["type"] == "hit" for e in infos["red"]["events"])
        _place_blue_on_red_blade(env, "torso")
    assert hits == 1
    # the blade leaves, then comes back: a new hit
    d, adr = env.data, env.core.layout.root_qpos[1]
    d.qpos[adr] += 1.5
    mujoco.mj_forward(env.model, d)
    env.step(zero_actions())
    _place_blue_on_red_blade(env, "torso")
    _, _, _, _, infos = env.step(zero_actions())
    assert [e["type"] for e in infos["red"]["events"]] == ["hit"]
    assert infos["red"]["score"]["red"] == 2


def test_no_hit_when_apart():
    env = swordfight_v0.parallel_env()
    env.reset(seed=0)
    for _ in range(40):
        _, _, _, _, infos = env.step(zero_actions())
        assert infos["red"]["events"] == [] and infos["red"]["reward_terms"]["hit"] == 0.0


def test_reaching_hits_to_win_terminates_with_winner():
    env = swordfight_v0.parallel_env(hits_to_win=1)
    env.reset(seed=0)
    _place_blue_on_red_blade(env, "torso")
    _, _, term, trunc, infos = env.step(zero_actions())
    assert term == {"red": True, "blue": True} and not any(trunc.values())
    assert infos["blue"]["winner"] == "red" and infos["blue"]["end_reason"] == "hits_to_win"
    assert env.agents == []


def test_truncation_after_max_steps_is_a_draw():
    env = swordfight_v0.parallel_env(max_steps=25)
    env.reset(seed=0)
    for _ in range(25):
        _, _, term, trunc, infos = env.step(zero_actions())
    assert trunc["red"] and not term["red"]
    assert infos["red"]["winner"] is None and infos["red"]["end_reason"] == "time_limit"


def _fall_red(env, max_steps: int = 200):
    """Random actions for red, the zero action (stands) for blue, until the episode ends."""
    rng = np.random.default_rng(0)
    for t in range(max_steps):
        actions = {"red": rng.uniform(-1, 1, NU).astype(np.float32), "blue": zero_actions()["red"]}
        _, rewards, term, trunc, infos = env.step(actions)
        if term["red"] or trunc["red"]:
            return t + 1, rewards, term, trunc, infos
    raise AssertionError("the episode did not end")


def test_knockdown_ends_the_episode_and_the_fallen_fighter_loses():
    env = swordfight_v0.parallel_env()
    env.reset(seed=0)
    steps, rewards, term, trunc, infos = _fall_red(env)
    heads = env.core.head_heights()[0]
    assert heads[0] < 0.8 < 1.3 < heads[1]  # red fell, blue still stands
    assert term == {"red": True, "blue": True} and not any(trunc.values())
    assert infos["red"]["winner"] == "blue" and infos["red"]["end_reason"] == "knockdown"
    assert infos["red"]["score"] == {"red": 0, "blue": 0}  # won on the knockdown, not on hits
    assert infos["red"]["reward_terms"]["knockdown"] == -3.0
    assert infos["blue"]["reward_terms"]["knockdown"] == 3.0
    assert rewards["red"] == sum(infos["red"]["reward_terms"].values())
    assert 10 < steps < 200


def test_knockdown_beats_the_score_and_can_be_turned_off():
    env = swordfight_v0.parallel_env()
    env.reset(seed=0)
    env.core.score[0] = (2, 0)  # red leads on hits, then falls: red still loses
    *_, infos = _fall_red(env)
    assert infos["red"]["winner"] == "blue"
    off = swordfight_v0.parallel_env(knockdown_height=0.0, max_steps=200)
    off.reset(seed=0)
    steps, *_, infos = _fall_red(off)
    assert steps == 200 and infos["red"]["end_reason"] == "time_limit"
    assert off.core.head_heights()[0, 0] < 0.8  # fell, and the fight went on
    with pytest.raises(ValueError, match="knockdown_height"):
        swordfight_v0.parallel_env(knockdown_height=2.0)


def test_both_down_in_one_step_the_score_decides():
    # Standing still, both heads (1.48 m at the mirrored start) sink below 1.476 m in one step.
    core = SwordfightCore(SwordfightConfig(knockdown_height=1.476), 2)
    core.reset_all(seed=0)
    core.score[0], core.score[1] = (1, 0), (0, 0)
    for _ in range(50):
        out = core.step(np.zeros((2, 2, NU)))
        if out["ended"].all():
            break
    assert out["down"].all() and (out["terms"][:, :, 1] == 0).all()  # zero-sum: cancels out
    assert out["winner"].tolist() == [0, -1]  # red's lead wins match 0; match 1 is a draw


# ---------------------------------------------------------------- fairness


def _rotate_and_swap(env) -> np.ndarray:
    """The mirrored situation: swap the fighters and turn the world 180 degrees about z."""
    m, d, L = env.model, env.data, env.core.layout
    qpos, qvel = d.qpos.copy(), d.qvel.copy()
    for f in (0, 1):
        src, dst = L.root_qpos[1 - f], L.root_qpos[f]
        x, y, z = qpos[src : src + 3]
        d.qpos[dst : dst + 3] = (-x, -y, z)
        quat = np.empty(4)
        mujoco.mju_mulQuat(quat, np.array([0.0, 0.0, 0.0, 1.0]), qpos[src + 3 : src + 7])
        d.qpos[dst + 3 : dst + 7] = quat
        sv, dv = L.root_dof[1 - f], L.root_dof[f]
        vx, vy, vz = qvel[sv : sv + 3]
        d.qvel[dv : dv + 3] = (-vx, -vy, vz)  # world frame: rotates
        d.qvel[dv + 3 : dv + 6] = qvel[sv + 3 : sv + 6]  # body frame: unchanged
        d.qpos[L.joint_qpos[f]] = qpos[L.joint_qpos[1 - f]]
        d.qvel[L.joint_dof[f]] = qvel[L.joint_dof[1 - f]]
    mujoco.mj_forward(m, d)


def test_mirror_fairness_of_observations():
    # Random actions fall within 30 steps (no knockdown) and may land hits (no hits limit).
    env = swordfight_v0.parallel_env(knockdown_height=0.0, hits_to_win=1000)
    env.reset(seed=5)
    rng = np.random.default_rng(5)
    for _ in range(30):  # a generic, asymmetric situation
        obs, *_ = env.step(random_actions(rng, env))
    before = env.core.observe()
    _rotate_and_swap(env)
    after = env.core.observe()
    for f in (0, 1):
        np.testing.assert_allclose(
            after["proprio"][0, 1 - f], before["proprio"][0, f], atol=1e-4, rtol=1e-4
        )
        diff = np.abs(after["vision"][0, 1 - f].astype(int) - before["vision"][0, f].astype(int))
        assert (diff > 2).mean() < 0.03  # identical up to rays grazing an edge


def test_mirrored_start_is_symmetric():
    env = swordfight_v0.parallel_env()
    obs, _ = env.reset(seed=11)
    np.testing.assert_allclose(obs["red"]["proprio"], obs["blue"]["proprio"], atol=1e-5)
    assert np.abs(obs["red"]["vision"].astype(int) - obs["blue"]["vision"].astype(int)).max() <= 2


# ---------------------------------------------------------------- determinism and bad input


def test_same_seed_same_actions_identical_trajectory():
    def run():
        env = swordfight_v0.parallel_env(max_steps=120, knockdown_height=0.0)
        env.reset(seed=42)
        rng = np.random.default_rng(7)
        out = []
        for _ in range(120):
            obs, rewards, *_ = env.step(random_actions(rng, env))
            out.append((obs["red"]["proprio"].copy(), obs["blue"]["vision"].copy(), rewards["red"]))
        return out

    for (p1, v1, r1), (p2, v2, r2) in zip(run(), run(), strict=True):
        np.testing.assert_array_equal(p1, p2)
        np.testing.assert_array_equal(v1, v2)
        assert r1 == r2


@pytest.mark.parametrize(
    "bad,match",
    [
        (np.zeros(20), "blue.*shape"),
        (np.full(NU, np.nan), "blue.*NaN"),
        (np.array([np.inf] + [0.0] * (NU - 1)), "blue.*inf"),
    ],
)
def test_bad_actions_raise_naming_the_fighter(bad, match):
    env = swordfight_v0.parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step({"red": np.zeros(NU), "blue": bad})


def test_out_of_range_actions_are_clipped():
    def run(scale):
        env = swordfight_v0.parallel_env()
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        for _ in range(10):
            acts = {a: np.sign(rng.uniform(-1, 1, NU)) * scale for a in env.possible_agents}
            obs, *_ = env.step(acts)
        return obs["red"]["proprio"]

    np.testing.assert_array_equal(run(1.0), run(7.0))


def test_divergence_ends_episode_without_nan():
    env = swordfight_v0.parallel_env()
    env.reset(seed=0)
    env.data.qvel[:] = 1e12  # blow the simulation up
    obs, rewards, term, trunc, infos = env.step(zero_actions())
    assert infos["red"]["diverged"] and trunc["red"]
    assert infos["red"]["end_reason"] == "diverged"
    for a in env.possible_agents:
        assert np.isfinite(obs[a]["proprio"]).all() and np.isfinite(rewards[a])


def test_unknown_option_is_rejected():
    with pytest.raises(TypeError, match="arena_sise"):
        swordfight_v0.parallel_env(arena_sise=3)


# ---------------------------------------------------------------- options, cameras, drawing


def test_opponent_state_false_hides_the_opponent():
    env = swordfight_v0.parallel_env(opponent_state=False)
    obs, _ = env.reset(seed=0)
    assert obs["red"]["proprio"].shape == (55,)
    before = env.core.observe()["proprio"][0, 0]
    adr = env.core.layout.root_qpos[1]
    env.data.qpos[adr : adr + 2] += (0.5, 0.7)  # move blue
    mujoco.mj_forward(env.model, env.data)
    after = env.core.observe()
    np.testing.assert_array_equal(after["proprio"][0, 0], before)
    assert not np.array_equal(after["vision"][0, 0], env.core.observe()["vision"][0, 1])


def test_camera_resolution_is_configurable():
    env = swordfight_v0.parallel_env(camera_height=16, camera_width=24)
    obs, _ = env.reset(seed=0)
    assert obs["red"]["vision"].shape == (16, 24, 3)


def _opponent_columns(image: np.ndarray, opponent_rgb: np.ndarray) -> np.ndarray:
    """Columns of pixels whose chromaticity is nearest the opponent body's colour."""
    from arena.env.cameras import PALETTE

    img = image.astype(float) + 1.0
    chroma = img / img.sum(-1, keepdims=True)
    pal = (PALETTE + 1e-3) / (PALETTE + 1e-3).sum(-1, keepdims=True)
    nearest = np.argmin(((chroma[..., None, :] - pal) ** 2).sum(-1), axis=-1)
    target = int(np.argmin(((pal - opponent_rgb / opponent_rgb.sum()) ** 2).sum(-1)))
    return np.nonzero(nearest == target)[1]


def test_raycast_and_opengl_cameras_agree_coarsely():
    from arena.env.cameras import PALETTE

    try:
        gl = swordfight_v0.parallel_env(camera="opengl", camera_height=24, camera_width=24)
    except RuntimeError as exc:
        pytest.fail(f"OpenGL camera unavailable (MUJOCO_GL=egl expected to work here): {exc}")
    rc = swordfight_v0.parallel_env(camera_height=24, camera_width=24)
    og, _ = gl.reset(seed=3)
    orc, _ = rc.reset(seed=3)
    for a in ("red", "blue"):
        cols_gl = _opponent_columns(og[a]["vision"], PALETTE[5])
        cols_rc = _opponent_columns(orc[a]["vision"], PALETTE[5])
        assert len(cols_gl) >= 5 and len(cols_rc) >= 5
        assert abs(cols_gl.mean() - cols_rc.mean()) < 3.0  # same region of the image


def test_render_rgb_array_and_clear_error_without_gl(monkeypatch):
    env = swordfight_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 640, 3) and frame.std() > 0
    env.close()

    def no_gl(*args, **kwargs):
        raise mujoco.FatalError("gladLoadGL error")

    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    env = swordfight_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    with pytest.raises(RuntimeError, match="MUJOCO_GL"):
        env.render()
    with pytest.raises(RuntimeError, match="MUJOCO_GL"):
        swordfight_v0.parallel_env(camera="opengl")


def test_drawable_geometry_and_poses():
    env = swordfight_v0.parallel_env()
    assert isinstance(env, Drawable)
    env.reset(seed=0)
    bodies, shapes = env.draw_bodies(), env.draw_shapes()
    assert len(bodies) == 32 and bodies[0] == "red/body/torso" and "blue/body/head" in bodies
    assert {s.kind for s in shapes} == {"capsule", "sphere", "box"}
    assert {s.name for s in shapes} >= {"sword", "shield", "head", "torso"}
    assert all(0 <= s.body < len(bodies) for s in shapes)
    pos0, quat0 = env.draw_poses()
    assert pos0.shape == (32, 3) and quat0.shape == (32, 4)
    env.step(random_actions(np.random.default_rng(0), env))
    pos1, _ = env.draw_poses()
    assert not np.array_equal(pos0, pos1)
    images = env.camera_images()
    assert images["red"].shape == (10, 10, 3)


def test_batched_core_matches_single_match():
    """The torchrl face and the PettingZoo face run the same simulation."""
    core = SwordfightCore(SwordfightConfig(), num_matches=2)
    core.reset(0, seed=9)
    core.reset(1, seed=9)
    single = swordfight_v0.parallel_env()
    single.reset(seed=9)
    rng = np.random.default_rng(1)
    for _ in range(20):
        act = rng.uniform(-1, 1, (2, NU))
        out = core.step(np.stack([act, act]))
        obs, *_ = single.step({"red": act[0], "blue": act[1]})
        np.testing.assert_array_equal(out["obs"]["proprio"][1, 0], obs["red"]["proprio"])
        np.testing.assert_array_equal(out["obs"]["proprio"][0], out["obs"]["proprio"][1])


@pytest.mark.parametrize("arena_size", [2.0, 3.0])
def test_scenery_is_the_floor_and_walls_sized_from_the_config(arena_size):
    env = swordfight_v0.parallel_env(arena_size=arena_size)
    assert isinstance(env, Scenery)
    shapes = {s.name: s for s in env.draw_scenery()}
    assert set(shapes) == {"floor", "wall_px", "wall_nx", "wall_py", "wall_ny"}
    floor = shapes["floor"]
    assert floor.size == pytest.approx((arena_size, arena_size, 0.01))
    assert floor.pos[2] + floor.size[2] == pytest.approx(0.0)  # its top is the ground
    assert shapes["wall_px"].pos[0] - shapes["wall_px"].size[0] == pytest.approx(arena_size)
    assert shapes["wall_ny"].pos[1] + shapes["wall_ny"].size[1] == pytest.approx(-arena_size)
    eye, target = env.draw_eye()
    assert eye[1] < -arena_size and eye[2] > 1.0 and target[2] > 0  # beside and above the walls


def test_cross_guard_is_a_hit_unless_the_option_takes_it_off_target():
    """`SwordfightConfig.cross_guard_hits`: either fighter's blade on the other's cross-guard is a
    hit by default and no event without it; on every other part the rule is the same both ways,
    and the same for both attackers (a fighter's blade on itself is never an event)."""
    from arena.env.core import _BLOCK, _HIT, _NO_EVENT

    default, fencing = SwordfightCore(), SwordfightCore(SwordfightConfig(cross_guard_hits=False))
    L = default.layout
    parts = sorted({p for g, p in enumerate(L.geom_part) if L.geom_owner[g] >= 0} - {"sword"})
    assert {"guard", "right_hand", "torso", "shield"} <= set(parts)

    def meaning(core: SwordfightCore, attacker: int, part: str) -> int:
        owner, names = L.geom_owner, L.geom_part
        (sword,) = [g for g, p in enumerate(names) if p == "sword" and owner[g] == attacker]
        (geom,) = [g for g, p in enumerate(names) if p == part and owner[g] == 1 - attacker]
        (own,) = [g for g, p in enumerate(names) if p == part and owner[g] == attacker]
        table = core.events_table[attacker]
        assert table[sword, own] == _NO_EVENT and table[sword, geom] == table[geom, sword]
        return int(table[sword, geom])

    for attacker in (0, 1):
        for part in parts:
            expect = {"shield": _BLOCK, "guard": _HIT}.get(part, _HIT)
            assert meaning(default, attacker, part) == expect, (attacker, part)
            expect = _NO_EVENT if part == "guard" else expect
            assert meaning(fencing, attacker, part) == expect, (attacker, part)
