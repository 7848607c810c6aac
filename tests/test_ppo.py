"""PPO: GAE semantics, losses, learning the toy reach task (vector and image), round trips."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import partial

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import TanhNormal
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

import agents
from agents.i2a_ppo import I2AAgent
from agents.ppo import (
    LOG_PROB_KEY,
    Minibatch,
    PPOAgent,
    PPOConfig,
    distill_loss,
    ppo_loss,
    tanh_normal_log_prob,
)
from agents.toy import COMPETENT_PROGRESS, COMPETENT_RETURN, SPEED, ReachEnv, blind_return
from agents.training import evaluate, train

SMALL = PPOConfig(hidden=(16,), encoder_dim=16, epochs=2, minibatch_size=64)


def _hand_gae(rewards, values, next_values, terminated, done, gamma, lmbda):
    """cleanrl's recursion: bootstrap unless terminated; cut the lambda-trace at done."""
    adv, last = [0.0] * len(rewards), 0.0
    for t in reversed(range(len(rewards))):
        delta = rewards[t] + gamma * (1 - terminated[t]) * next_values[t] - values[t]
        last = delta + gamma * lmbda * (1 - done[t]) * last
        adv[t] = last
    return adv


def test_gae_matches_hand_computation_with_truncation_and_termination():
    gamma, lmbda = 0.9, 0.8
    rewards = [1.0, 2.0, 3.0, 4.0, 5.0]
    values = [0.5, 1.0, 1.5, 2.0, 2.5]
    # t=1 truncated: V(s') is the real last observation's value (7.0), not the reset one.
    # t=3 terminated: V(s') must be ignored (99 would show). t=4: batch end, bootstrap.
    next_values = [1.0, 7.0, 2.0, 99.0, 3.0]
    truncated = [0, 1, 0, 0, 0]
    terminated = [0, 0, 0, 1, 0]
    done = [a | b for a, b in zip(truncated, terminated, strict=True)]

    def col(x, dtype=torch.float32):
        return torch.tensor(x, dtype=dtype).reshape(1, 5, 1)

    td = TensorDict(
        state_value=col(values),
        next=TensorDict(
            reward=col(rewards),
            state_value=col(next_values),
            done=col(done, torch.bool),
            terminated=col(terminated, torch.bool),
            truncated=col(truncated, torch.bool),
            batch_size=[1, 5],
        ),
        batch_size=[1, 5],
    )
    GAE(gamma=gamma, lmbda=lmbda, value_network=None)(td)
    expected = _hand_gae(rewards, values, next_values, terminated, done, gamma, lmbda)
    torch.testing.assert_close(td["advantage"].flatten(), torch.tensor(expected))
    # Spot-check by hand: t=3 is terminal, A = r - V; t=1 bootstraps from 7.0 and stops there.
    assert math.isclose(expected[3], 4.0 - 2.0)
    assert math.isclose(expected[1], 2.0 + 0.9 * 7.0 - 1.0)
    torch.testing.assert_close(td["value_target"], td["advantage"] + td["state_value"])


def test_agent_gae_bootstraps_from_next_observation_on_truncation_only():
    env = ReachEnv(num_envs=2, horizon=4)
    agent = PPOAgent(env.observation_space, env.action_space, SMALL, device="cpu")
    batch = env.rollout(4, break_when_any_done=False)  # step 3 truncated for both envs
    assert batch["next", "truncated"][:, -1].all()

    def advantage_last(next_obs_last, terminated):
        b = batch.clone()
        b["next", "observation"][:, -1] = next_obs_last
        b["next", "terminated"][:, -1] = terminated
        b["next", "truncated"][:, -1] = not terminated
        with torch.no_grad():
            agent.gae(b)
        return b["advantage"][:, -1]

    a, b = torch.zeros(2, 4), torch.ones(2, 4) * 0.9
    assert not torch.allclose(advantage_last(a, False), advantage_last(b, False))
    torch.testing.assert_close(advantage_last(a, True), advantage_last(b, True))


def _rollout_after_gae(agent, env, steps=16):
    with torch.no_grad():
        batch = env.rollout(steps, agent.collector_policy(), break_when_any_done=False)
        agent.gae(batch)
    return batch.reshape(-1)


def test_losses_are_finite_and_the_actor_loss_leaves_the_critic_alone():
    env = ReachEnv(num_envs=4)
    agent = PPOAgent(env.observation_space, env.action_space, SMALL, device="cpu")
    mb = Minibatch.of(_rollout_after_gae(agent, env))
    terms = ppo_loss(agent.actor_net, agent.critic.module, mb, agent.config)
    for key in ("loss_objective", "loss_critic"):
        assert torch.isfinite(terms[key]).all(), key
    terms["loss_objective"].backward()
    assert all(p.grad is None or not p.grad.any() for p in agent.critic.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in agent.actor.parameters())


def test_tanh_normal_log_prob_is_torchrls():
    gen = torch.Generator().manual_seed(0)
    loc = torch.randn(64, 3, generator=gen) * 2
    scale = torch.rand(64, 3, generator=gen) * 0.5 + 0.05
    action = torch.rand(64, 3, generator=gen) * 2 - 1
    action[0] = torch.tensor([1.0, -1.0, 0.999999])  # saturated: the clamped atanh
    expected = TanhNormal(loc, scale, low=-1.0, high=1.0).log_prob(action)
    torch.testing.assert_close(tanh_normal_log_prob(loc, scale, action), expected)


def test_policy_acts_as_torchrls_probabilistic_actor():
    # Greedy: the same actions as the actor in torchrl's deterministic mode (what checkpoints
    # trained before `TanhGaussianPolicy` acted with), bit for bit.
    env = ReachEnv(num_envs=8, image=True)
    agent = PPOAgent(env.observation_space, env.action_space, SMALL, device="cpu")
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        expected = agent.actor(td.clone())["action"]
    greedy = agent.collector_policy(explore=False)(td.clone())
    assert torch.equal(greedy["action"], expected)
    # Exploring: the log-prob written is torchrl's density of the action written.
    sample = agent.collector_policy(explore=True)(td.clone())
    loc, scale = agent.actor_net(td["observation"])
    expected_lp = TanhNormal(loc, scale, low=-1.0, high=1.0).log_prob(sample["action"])
    torch.testing.assert_close(sample[LOG_PROB_KEY], expected_lp)
    assert not torch.allclose(sample["action"], greedy["action"])


@pytest.mark.parametrize("entropy_coeff", [0.0, 0.01])
def test_ppo_loss_is_torchrls_clip_ppo_loss(entropy_coeff):
    env = ReachEnv(num_envs=4)
    cfg = replace(SMALL, entropy_coeff=entropy_coeff)
    agent = PPOAgent(env.observation_space, env.action_space, cfg, device="cpu")
    flat = _rollout_after_gae(agent, env)
    with torch.no_grad():  # move the policy away from the one that collected
        for p in agent.actor_net.head.parameters():
            p.add_(0.3 * torch.randn_like(p))
    reference = ClipPPOLoss(
        agent.actor,
        agent.critic,
        clip_epsilon=cfg.clip_epsilon,
        entropy_bonus=entropy_coeff > 0,
        entropy_coeff=entropy_coeff or None,
        critic_coeff=cfg.critic_coeff,
        loss_critic_type="l2",
        normalize_advantage=cfg.normalize_advantage,
    )
    reference.set_keys(sample_log_prob=LOG_PROB_KEY)
    torch.manual_seed(1)
    expected = reference(flat.clone())
    torch.manual_seed(1)
    terms = ppo_loss(agent.actor_net, agent.critic.module, Minibatch.of(flat), cfg)
    assert 0 < float(terms["clip_fraction"]) < 1  # the clip is exercised
    for key in ("loss_objective", "loss_critic", "clip_fraction", "kl_approx"):
        torch.testing.assert_close(terms[key], expected[key], msg=key)
    if entropy_coeff:
        # One-sample estimates from different draws: equal in expectation, not per draw, so
        # compare their means over many draws (each a mean over the batch's rows).
        mb = Minibatch.of(flat)
        torch.manual_seed(2)
        with torch.no_grad():
            ours = torch.stack(
                [
                    ppo_loss(agent.actor_net, agent.critic.module, mb, cfg)["loss_entropy"]
                    for _ in range(400)
                ]
            ).mean()
            theirs = torch.stack(
                [reference(flat.clone())["loss_entropy"] for _ in range(400)]
            ).mean()
        assert ours < 0 and theirs < 0
        # 400 draws leave ~2% of noise; a wrong sign, weight or Jacobian term is far off.
        torch.testing.assert_close(ours, theirs, rtol=0.1, atol=0.0)


def test_collector_policy_and_numpy_policy_share_weights():
    env = ReachEnv(num_envs=2)
    agent = PPOAgent(env.observation_space, env.action_space, SMALL, device="cpu")
    ids = {id(p) for p in agent.actor.parameters()}
    assert {id(p) for p in agent.collector_policy().parameters()} == ids
    assert {id(p) for p in agent.collector_policy(explore=False).parameters()} == ids
    for module in agent.policy().modules.values():  # greedy and exploring
        assert {id(p) for p in module.parameters()} == ids


def test_train_reports_metrics_and_counts_steps():
    env = ReachEnv(num_envs=4, horizon=10)
    agent = PPOAgent(env.observation_space, env.action_space, SMALL, device="cpu")
    metrics = train(agent, env, total_frames=160, frames_per_batch=80)
    assert len(metrics) == 2 and agent.steps == 160
    for key in ("train/episode_return", "loss/actor", "loss/critic", "frames"):
        assert math.isfinite(metrics[-1][key]), key
    assert metrics[-1]["train/episode_length"] == 10


def test_policy_explores_on_request():
    # Greedy determinism, shapes and bounds: tests/test_agent_contract.py.
    env = ReachEnv(num_envs=2, image=True)
    agent = PPOAgent(env.observation_space, env.action_space, SMALL, device="cpu")
    obs = {k: v.numpy() for k, v in env.reset()["observation"].items()}
    policy = agent.policy()
    a1, _ = policy.act(obs)
    s, _ = policy.act(obs, explore=True)
    assert not np.allclose(s, a1)


def test_target_kl_stops_the_epochs_early():
    env = ReachEnv(num_envs=4, seed=0)
    # Four minibatches an epoch: the first one's KL is exactly 0 (the collecting policy), the
    # next three are taken after gradient steps.
    cfg = PPOConfig(epochs=4, minibatch_size=64)
    loose = PPOAgent(env.observation_space, env.action_space, cfg)
    tight = PPOAgent(env.observation_space, env.action_space, replace(cfg, target_kl=1e-12))
    m_loose = train(loose, ReachEnv(num_envs=4, seed=0), total_frames=256, frames_per_batch=256)
    m_tight = train(tight, ReachEnv(num_envs=4, seed=0), total_frames=256, frames_per_batch=256)
    assert m_loose[-1]["ppo/epochs"] == 4
    assert m_tight[-1]["ppo/epochs"] == 1  # the first epoch already left the (tiny) region


def test_same_seed_gives_same_training():
    def run():
        env = ReachEnv(num_envs=4, seed=1)
        agent = PPOAgent(env.observation_space, env.action_space, SMALL, device="cpu", seed=2)
        train(agent, env, total_frames=128, frames_per_batch=64, seed=5)
        return agent.policy().act(np.zeros((3, 4), np.float32))[0]

    np.testing.assert_array_equal(run(), run())


def test_save_load_after_training_restores_counters_and_optimiser(tmp_path):
    # The same actions after a round trip: tests/test_agent_contract.py.
    env = ReachEnv(num_envs=4, image=True)
    agent = agents.make("ppo", env.observation_space, env.action_space, config=SMALL, device="cpu")
    train(agent, env, total_frames=128, frames_per_batch=64)
    path = agents.save(agent, tmp_path / "ppo.pt")
    loaded = agents.load(path, observation_space=env.observation_space, device="cpu")
    assert loaded.steps == agent.steps == 128 and loaded.updates == agent.updates == 2
    torch.testing.assert_close(
        loaded.optimizer.state_dict()["state"], agent.optimizer.state_dict()["state"]
    )


# -- learns a toy task ------------------------------------------------------------------------


@pytest.mark.learning
def test_ppo_learns_reach(device):
    """Random policy about -52, target-blind about -38, optimal about -5 (see agents.toy)."""
    env = ReachEnv(num_envs=16, seed=0)
    agent = PPOAgent(env.observation_space, env.action_space, device=device, seed=0)
    train(agent, env, total_frames=40_960, frames_per_batch=1024, seed=0)
    score = evaluate(agent, ReachEnv(num_envs=64, seed=1), episodes=128)
    assert score > COMPETENT_RETURN, score


@pytest.mark.learning
def test_ppo_learns_reach_with_collector_processes(device):
    """Two collector processes keep stepping while this one learns. The episodes they collect
    must improve too: with stale weights in the workers they would stay at random's -52."""
    factories = [partial(ReachEnv, num_envs=8, seed=s) for s in (0, 1)]
    env = ReachEnv(num_envs=2)
    agent = PPOAgent(env.observation_space, env.action_space, device=device, seed=0)
    metrics = train(agent, factories, total_frames=40_960, frames_per_batch=1024, seed=0)
    assert agent.steps == 40_960
    collected = np.mean([m["train/episode_return"] for m in metrics[-4:]])
    score = evaluate(agent, ReachEnv(num_envs=64, seed=1), episodes=128)
    assert score > COMPETENT_RETURN and collected > -30, (score, collected)


@pytest.mark.parametrize("cls", [PPOAgent, I2AAgent])
@pytest.mark.learning
def test_a_teacher_kickstarts_reach_in_a_budget_too_small_without_it(cls, device):
    """4,096 env steps: PPO and I2A-PPO alone stay near random's -52; pulled towards the
    optimal policy's actions (`set_teacher`) they reach a competent return (-10 and -9)."""
    scores = {}
    for taught in (False, True):
        env = ReachEnv(num_envs=16, seed=0)
        agent = cls(env.observation_space, env.action_space, device=device, seed=0)
        if taught:
            agent.set_teacher(lambda obs: ((obs[:, 2:] - obs[:, :2]) / SPEED).clamp(-1, 1))
        metrics = train(agent, env, total_frames=4096, frames_per_batch=1024, seed=0)
        scores[taught] = evaluate(agent, ReachEnv(num_envs=64, seed=1), episodes=128)
        assert ("loss/teacher" in metrics[-1]) == taught
    assert scores[True] > COMPETENT_RETURN > scores[False], scores


def test_distill_loss_is_the_kl_between_gaussians_of_one_std():
    loc, teacher, scale = torch.tensor([[0.0, 1.0]]), torch.tensor([[0.5, 1.0]]), torch.tensor(0.5)
    # KL(N(0.5, 0.5) || N(0, 0.5)) = 0.5^2 / (2 * 0.5^2) = 0.5; the second actuator adds 0
    assert float(distill_loss(loc, teacher, scale)) == pytest.approx(0.5)


@pytest.mark.learning
def test_ppo_learns_reach_from_pixels(device):
    """The target is only in the image: beating the best blind policy needs the CNN.

    Progress reward, random about 0.01, blind about 0.30, optimal about 0.97; this config reached
    0.77-0.81 for seeds 0-2 in about 20 s on one core.
    """
    kw = {"image": True, "reward": "progress"}
    env = ReachEnv(num_envs=16, seed=0, **kw)
    config = PPOConfig(epochs=4, minibatch_size=512, lr=1e-3)
    agent = PPOAgent(env.observation_space, env.action_space, config, device=device, seed=0)
    train(agent, env, total_frames=32_768, frames_per_batch=1024, seed=0)
    score = evaluate(agent, ReachEnv(num_envs=64, seed=1, **kw), episodes=128)
    blind = blind_return(episodes=128, num_envs=64, seed=1, **kw)  # about 0.30
    assert blind < COMPETENT_PROGRESS - 0.2
    assert score > COMPETENT_PROGRESS, (score, blind)


def test_ppo_runs_on_a_gymnasium_env():
    from agents.training import make_gym_env

    env = make_gym_env("Pendulum-v1", num_envs=2, seed=0)
    assert env.action_space.shape == (1,) and env.action_space.high[0] == 1.0
    agent = PPOAgent(env.observation_space, env.action_space, SMALL, device="cpu")
    metrics = train(agent, env, total_frames=400, frames_per_batch=200)
    assert metrics[-1]["train/episode_return"] < 0  # one 200-step episode per env finished
    assert evaluate(agent, env, episodes=2) < 0


def test_batched_gymnasium_env_bootstraps_from_the_real_last_observation():
    from agents.training import make_gym_env

    env = make_gym_env("Pendulum-v1", num_envs=2, seed=0)
    batch = env.rollout(201, break_when_any_done=False)  # (2, 201): 200-step episodes
    assert batch["next", "truncated"][:, 199].all() and not batch["next", "done"][:, :199].any()
    assert not batch["next", "terminated"].any()
    # The last step's s' continues the episode (Pendulum moves < 1 rad/step); the next root
    # observation is a fresh reset state.
    last, after = batch["next", "observation"][:, 199], batch["observation"][:, 200]
    step = (batch["next", "observation"][:, :199] - batch["observation"][:, :199]).abs().amax()
    assert (last - batch["observation"][:, 199]).abs().amax() <= step
    assert not torch.allclose(last, after)
    torch.testing.assert_close(
        batch["observation"][:, 1:199], batch["next", "observation"][:, :198]
    )
    # Each env of the batch is seeded apart.
    assert not torch.allclose(batch["observation"][0, 0], batch["observation"][1, 0])
