"""I2A-PPO: imagination shapes and order, gradient paths, model learning, ReachEnv, round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import agents
from agents.i2a_ppo import I2AAgent, I2AConfig
from agents.ppo import Minibatch, ppo_loss
from agents.toy import COMPETENT_RETURN, ReachEnv
from agents.training import evaluate, train

SMALL = I2AConfig(
    hidden=(16,),
    encoder_dim=16,
    epochs=2,
    minibatch_size=64,
    num_rollouts=3,
    rollout_horizon=3,
    rollout_code_dim=8,
    model_hidden=(32,),
    model_epochs=2,
)


def _agent(
    env: ReachEnv, config: I2AConfig = SMALL, seed: int = 0, device: str = "cpu"
) -> I2AAgent:
    return I2AAgent(env.observation_space, env.action_space, config, device=device, seed=seed)


def _trained(config: I2AConfig = SMALL, batches: int = 2, image: bool = False) -> I2AAgent:
    env = ReachEnv(num_envs=4, seed=0, image=image)
    agent = _agent(env, config)
    train(agent, env, total_frames=64 * batches, frames_per_batch=64)
    return agent


def test_registered_as_on_policy_with_its_config():
    assert "i2a-ppo" in agents.describe()
    env = ReachEnv(num_envs=2)
    agent = agents.make("i2a-ppo", env.observation_space, env.action_space, device="cpu")
    assert isinstance(agent, I2AAgent) and agent.kind == "on-policy"
    assert agent.config_class is I2AConfig and agent.config == I2AConfig()


def test_imagination_shapes_and_distinct_first_actions():
    env = ReachEnv(num_envs=5)
    agent = _agent(env)
    core, (k, h, c, e) = agent.core, (3, 3, 8, 16)
    dirs = core.directions
    assert dirs.shape == (k, 2)
    torch.testing.assert_close(dirs.norm(dim=-1), torch.ones(k))
    f = core.encoder(env.reset()["observation"])  # (5, E)
    feats, rewards, actions = core.imagine(f)
    assert feats.shape == (h, 5, k, e) and rewards.shape == (h, 5, k, 1)
    assert actions.shape == (h, 5, k, 2) and actions.abs().max() <= 1.0
    # The K rollouts start with different actions (rollout policy's mean + fixed perturbations).
    first = actions[0]  # (5, K, 2)
    assert (first[:, :, None] - first[:, None]).abs().sum(-1).add(torch.eye(k)).min() > 0.1
    assert core.encode_rollouts(feats, rewards, actions).shape == (5, k * c)
    assert core(env.reset()["observation"]).shape == (5, e + k * c) == (5, core.out_dim)


def test_rollout_encoder_reads_the_imagined_steps_in_reverse():
    env = ReachEnv(num_envs=2)
    core = _agent(env).core
    feats, rewards, actions = core.imagine(core.encoder(env.reset()["observation"]))
    code = core.encode_rollouts(feats, rewards, actions)  # (2, K*C)
    steps = torch.cat([feats, rewards, actions], -1)  # (H, 2, K, .)
    h = torch.zeros(1, 2 * 3, 8)
    for t in reversed(range(steps.shape[0])):  # last imagined step first, step 0 last
        _, h = core.rollout_encoder(steps[t].reshape(1, 6, -1), h)
    torch.testing.assert_close(code, h.reshape(2, 3 * 8))


def test_losses_are_finite_and_the_actor_loss_reaches_the_rollout_encoder_only():
    env = ReachEnv(num_envs=4)
    agent = _agent(env)
    with torch.no_grad():
        batch = env.rollout(16, agent.collector_policy(), break_when_any_done=False)
        agent.gae(batch)
    terms = ppo_loss(
        agent.actor_net, agent.critic.module, Minibatch.of(batch.reshape(-1)), agent.config
    )
    for key in ("loss_objective", "loss_critic"):
        assert torch.isfinite(terms[key]).all(), key
    terms["loss_objective"].backward()
    core = agent.core

    def grads(module):
        return [p.grad for p in module.parameters()]

    # The imagination path is used in forward: the policy gradient reaches the rollout encoder.
    assert all(g is not None and g.abs().sum() > 0 for g in grads(core.rollout_encoder))
    # ... but not the model or the rollout policy (trained by their own losses), nor the critic.
    assert all(g is None for g in grads(core.env_model) + grads(core.rollout_policy))
    assert all(g is None or not g.any() for g in grads(agent.critic))
    # The model loss trains the model and the rollout policy, never the PPO parameters.
    agent.optimizer.zero_grad(set_to_none=True)
    metrics = agent.update_model(batch)
    assert all(math.isfinite(v) for v in metrics.values()), metrics
    assert all(p.grad is None for p in agent.params)
    assert all(p.grad is not None for p in agent.model_params)


def test_update_reports_finite_ppo_and_model_losses():
    env = ReachEnv(num_envs=4, horizon=10)
    agent = _agent(env)
    metrics = train(agent, env, total_frames=160, frames_per_batch=80)
    assert len(metrics) == 2 and agent.steps == 160 and agent.updates == 2
    for key in ("loss/actor", "loss/critic", "loss/env_model", "loss/distill", "i2a/reward_mse"):
        assert math.isfinite(metrics[-1][key]), key


def test_the_imagination_vector_changes_the_policys_actions():
    agent = _trained()
    obs = np.random.default_rng(0).uniform(-1, 1, (32, 4)).astype(np.float32)
    x = torch.as_tensor(obs)

    def loc() -> torch.Tensor:
        with torch.no_grad():
            return agent.actor_net(x)[0]  # (32, A), the pre-tanh mean of the greedy action

    base = loc()
    actions = agent.policy().act(obs)[0]
    core = agent.core
    state = {k: v.clone() for k, v in core.state_dict().items()}
    # A zeroed rollout encoder (GRU with zero weights) gives an all-zero imagination vector.
    with torch.no_grad():
        for p in core.rollout_encoder.parameters():
            p.zero_()
        assert not core(x)[:, core.encoder.out_dim :].any()
    assert (loc() - base).abs().max() > 1e-3
    assert not np.allclose(agent.policy().act(obs)[0], actions, atol=1e-4)
    core.load_state_dict(state)
    torch.testing.assert_close(loc(), base)
    # A different environment model (its predictions) changes the actions too.
    with torch.no_grad():
        core.env_model.net[-1].bias.add_(0.5)
    assert (loc() - base).abs().max() > 1e-3


def test_env_model_loss_falls_during_training():
    env = ReachEnv(num_envs=16, seed=0)
    agent = _agent(env, I2AConfig(model_epochs=2, epochs=4))
    metrics = train(agent, env, total_frames=12 * 512, frames_per_batch=512, seed=0)
    losses = [m["loss/env_model"] for m in metrics]
    first, last = np.mean(losses[:3]), np.mean(losses[-3:])
    assert last < 0.3 * first, losses
    # On batches it has not fitted yet, the model predicts next features better than "no change".
    assert metrics[-1]["i2a/feature_mse_vs_copy"] < 0.9, metrics[-1]


def test_same_seed_gives_same_training():
    def run():
        env = ReachEnv(num_envs=4, seed=1)
        agent = _agent(env, seed=2)
        train(agent, env, total_frames=128, frames_per_batch=64, seed=5)
        return agent.policy().act(np.zeros((3, 4), np.float32))[0]

    np.testing.assert_array_equal(run(), run())


def test_save_load_after_training_restores_counters_and_optimisers(tmp_path):
    # The same actions after a round trip: tests/test_agent_contract.py.
    agent = _trained(image=True)
    env = ReachEnv(num_envs=4, image=True, seed=3)
    path = agents.save(agent, tmp_path / "i2a.pt")
    loaded = agents.load(path, observation_space=env.observation_space, device="cpu")
    assert isinstance(loaded, I2AAgent) and loaded.config == agent.config
    assert loaded.steps == agent.steps == 128 and loaded.updates == agent.updates == 2
    for name in ("optimizer", "model_optimizer"):
        torch.testing.assert_close(
            getattr(loaded, name).state_dict()["state"], getattr(agent, name).state_dict()["state"]
        )


# -- learns a toy task ------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.learning
def test_i2a_learns_reach(device):
    """Random policy about -52, target-blind about -38, optimal about -5 (see agents.toy)."""
    env = ReachEnv(num_envs=16, seed=0)
    agent = _agent(env, I2AConfig(), device=device)
    train(agent, env, total_frames=40_960, frames_per_batch=1024, seed=0)
    score = evaluate(agent, ReachEnv(num_envs=64, seed=1), episodes=128)
    assert score > COMPETENT_RETURN, score
