"""Decision Transformer: causality, policy state, checkpoints, and learning from a toy dataset."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

import agents
from agents.checkpoint import load, save
from agents.datasets import TrajectoryDataset, TrajectoryWriter
from agents.decision_transformer import (
    DecisionTransformerAgent,
    DecisionTransformerNet,
    DTConfig,
)
from agents.errors import CheckpointError
from agents.toy import COMPETENT_PROGRESS, RANDOM_RETURN, SPEED, ReachEnv
from matches.archive import Episode

SMALL = DTConfig(context_len=5, embed_dim=32, n_layer=2, n_head=2, max_timestep=64, dropout=0.1)
#: The learning tests' settings.
LEARN = DTConfig(
    context_len=5,
    embed_dim=64,
    n_layer=2,
    n_head=1,
    dropout=0.0,
    lr=1e-3,
    warmup_steps=100,
    batch_size=64,
    max_timestep=64,
)


def collect_reach(path, num_envs=100, rounds=3, seed=0, noise=(0.0, 0.25, 0.5, 0.75, 1.0)):
    """Episodes of ReachEnv by a scripted controller (full speed to the target) mixed with
    uniform noise, ``a = (1 - eps) * expert + eps * uniform``, eps cycling over `noise`: a
    spread of returns from competent to random. Each episode's eps is in its meta."""
    env = ReachEnv(num_envs, seed=seed)
    gen = torch.Generator().manual_seed(seed)
    eps = torch.tensor(noise).repeat(num_envs // len(noise) + 1)[:num_envs, None]  # (N, 1)
    with TrajectoryWriter(path, env.observation_space, env.action_space) as writer:
        for _ in range(rounds):
            td = env.reset()
            obs, actions, rewards, ends = [], [], [], {}
            for t in range(env.horizon):
                expert = ((env.target - env.pos) / SPEED).clamp(-1, 1)
                noisy = torch.rand(num_envs, 2, generator=gen) * 2 - 1
                action = (1 - eps) * expert + eps * noisy
                obs.append(td["observation"].clone())
                actions.append(action)
                td = env.step(td.set("action", action))
                rewards.append(td["next", "reward"].squeeze(-1))
                for i in td["next", "done"].squeeze(-1).nonzero().flatten().tolist():
                    ends.setdefault(i, (t + 1, bool(td["next", "terminated"][i])))
                td = td["next"].exclude("reward")
                if len(ends) == num_envs:
                    break
            obs_, act_, rew_ = torch.stack(obs, 1), torch.stack(actions, 1), torch.stack(rewards, 1)
            for i, (T, term) in sorted(ends.items()):
                writer.add_episode(
                    obs_[i, :T].numpy(),
                    act_[i, :T].numpy(),
                    rew_[i, :T].numpy(),
                    terminated=term,
                    truncated=not term,
                    meta={"eps": float(eps[i])},
                )


def evaluate(policy, episodes=100, seed=123) -> float:
    """Mean return of a numpy `policy` over one batch of ReachEnv episodes (rewards fed back)."""
    env = ReachEnv(episodes, seed=seed)
    td, state, reward = env.reset(), None, None
    ret, alive = torch.zeros(episodes), torch.ones(episodes, dtype=torch.bool)
    for _ in range(env.horizon):
        action, state = policy.act(td["observation"].numpy(), state, reward=reward)
        td = env.step(td.set("action", torch.from_numpy(action)))
        r = td["next", "reward"].squeeze(-1)
        ret += r * alive
        alive &= ~td["next", "done"].squeeze(-1)
        reward = r.numpy()
        td = td["next"].exclude("reward")
        if not alive.any():
            break
    return float(ret.mean())


@pytest.fixture(scope="module")
def reach_dataset(tmp_path_factory) -> TrajectoryDataset:
    path = tmp_path_factory.mktemp("reach")
    collect_reach(path)
    return TrajectoryDataset(path)


def test_registered_as_offline():
    assert "dt" in agents.available()
    env = ReachEnv(2)
    agent = agents.make("dt", env.observation_space, env.action_space, config=SMALL, device="cpu")
    assert isinstance(agent, DecisionTransformerAgent) and agent.kind == "offline"
    assert isinstance(agent, agents.FineTunable) and agent.context_len == SMALL.context_len


def test_a_changed_learning_rate_rescales_the_schedule_it_resumes(tmp_path):
    env = ReachEnv(2)
    agent = agents.make("dt", env.observation_space, env.action_space, config=SMALL, device="cpu")
    for _ in range(3):  # into the warm-up: the rate is a fraction of the base rate
        agent.optimizer.step()
        agent.scheduler.step()
    now = agent.optimizer.param_groups[0]["lr"]
    assert 0 < now < SMALL.lr
    save(agent, tmp_path / "dt.pt")
    same = load(tmp_path / "dt.pt", config={"context_len": SMALL.context_len})
    assert same.optimizer.param_groups[0]["lr"] == now  # no option changed: the saved state
    again = load(tmp_path / "dt.pt", config={"lr": 2 * SMALL.lr})
    assert again.config.lr == 2 * SMALL.lr and again.scheduler.base_lrs == [2 * SMALL.lr]
    assert again.optimizer.param_groups[0]["lr"] == pytest.approx(2 * now)
    again.scheduler.step()  # the schedule goes on from the new base rate
    agent.scheduler.step()
    lr = again.optimizer.param_groups[0]["lr"]
    assert lr == pytest.approx(2 * agent.optimizer.param_groups[0]["lr"])
    with pytest.raises(CheckpointError, match="agent.lr"):
        load(tmp_path / "dt.pt", config={"lr": "fast"})


def test_causality():
    """A token at step 3 changes no prediction before it (the action token: none up to step 3)."""
    env = ReachEnv(2)
    torch.manual_seed(0)
    net = DecisionTransformerNet(env.observation_space, 2, SMALL).eval()
    B, K = 3, SMALL.context_len
    inputs = {
        "observation": torch.randn(B, K, 4),
        "action": torch.rand(B, K, 2) * 2 - 1,
        "return_to_go": torch.randn(B, K, 1),
        "timestep": torch.arange(K).expand(B, K) + 7,
    }
    with torch.no_grad():
        base = net(**inputs)  # (B, K, A)
        for key, first_affected in (("observation", 3), ("return_to_go", 3), ("action", 4)):
            changed = {k: v.clone() for k, v in inputs.items()}
            changed[key][:, 3] += 1.0
            out = net(**changed)
            torch.testing.assert_close(out[:, :first_affected], base[:, :first_affected])
            assert not torch.allclose(out[:, first_affected], base[:, first_affected]), key
        later = dict(inputs, timestep=inputs["timestep"].clone())
        later["timestep"][:, 4] += 5
        torch.testing.assert_close(net(**later)[:, :4], base[:, :4])


def _net_and_window(**config) -> tuple[DecisionTransformerNet, dict[str, torch.Tensor]]:
    """A seeded SMALL net on the 2-d reach task (in eval mode) and a random batch of 3 windows."""
    env = ReachEnv(2)
    torch.manual_seed(0)
    net = DecisionTransformerNet(env.observation_space, 2, replace(SMALL, **config))
    net.eval()
    B, K = 3, SMALL.context_len
    inputs = {
        "observation": torch.randn(B, K, 4),
        "action": torch.rand(B, K, 2) * 2 - 1,
        "return_to_go": torch.randn(B, K, 1),
        "timestep": torch.arange(K).expand(B, K),
    }
    return net, inputs


def test_without_past_actions_no_prediction_reads_an_action():
    """``past_actions=False``: the actions in the context change no prediction; observations
    still do (the same weights with the paper's action tokens read them)."""
    net, inputs = _net_and_window(past_actions=False)
    B, K = inputs["timestep"].shape
    other = dict(inputs, action=torch.rand(B, K, 2) * 2 - 1)
    moved = dict(inputs, observation=inputs["observation"] + 1.0)
    with torch.no_grad():
        base = net(**inputs)
        torch.testing.assert_close(net(**other), base)
        assert not torch.allclose(net(**moved), base)
        net.past_actions = True
        assert not torch.allclose(net(**other), net(**inputs))


def test_hidden_actions_are_not_read_the_others_are():
    """``hidden_actions``: the past values of those dimensions change no prediction; those of
    the other dimensions still do. Indices out of range or repeated are config errors."""
    net, inputs = _net_and_window(hidden_actions=(1,))
    B, K = inputs["timestep"].shape
    hidden_moved, shown_moved = inputs["action"].clone(), inputs["action"].clone()
    hidden_moved[..., 1] = torch.rand(B, K) * 2 - 1
    shown_moved[..., 0] = torch.rand(B, K) * 2 - 1
    with torch.no_grad():
        base = net(**inputs)
        torch.testing.assert_close(net(**dict(inputs, action=hidden_moved)), base)
        assert not torch.allclose(net(**dict(inputs, action=shown_moved)), base)
    assert inputs["action"][..., 1].abs().sum() > 0  # the caller's tensor is left as it was
    with pytest.raises(ValueError, match="hidden_actions: index 2 is out of range"):
        _net_and_window(hidden_actions=(2,))
    with pytest.raises(ValueError, match="distinct action indices"):
        replace(SMALL, hidden_actions=(1, 1))


def test_loss_ignores_padding(reach_dataset):
    """DTLoss reads ``"mask"``: what sits in padded steps does not change the loss."""
    env = ReachEnv(2)
    agent = DecisionTransformerAgent(env.observation_space, env.action_space, SMALL, device="cpu")
    agent.net.eval()
    batch = reach_dataset.sample(8, SMALL.context_len, generator=0)
    batch["mask"][:, 3:] = False
    garbage = batch.clone()
    garbage["action"][:, 3:] = 100.0
    garbage["observation"][:, 3:] = -100.0
    with torch.no_grad():
        base, other = agent.loss_module(batch)["loss"], agent.loss_module(garbage)["loss"]
    torch.testing.assert_close(base, other)
    batch["mask"][:] = True
    with torch.no_grad():
        assert not torch.allclose(agent.loss_module(batch)["loss"], base)


def test_image_observations_and_policy_state(tmp_path):
    """Dict (image + vector) observations train and act; the context lives in the state."""
    env = ReachEnv(4, image=True)
    rng = np.random.default_rng(0)
    with TrajectoryWriter(tmp_path, env.observation_space, env.action_space) as w:
        for T in (3, 9):
            obs = {
                "vision": rng.integers(0, 256, (T, 10, 10, 3), dtype=np.uint8),
                "proprio": rng.uniform(-1, 1, (T, 2)).astype(np.float32),
            }
            w.add_episode(
                obs, rng.uniform(-1, 1, (T, 2)), -np.ones(T), terminated=True, truncated=False
            )
    ds = TrajectoryDataset(tmp_path)
    agent = DecisionTransformerAgent(ds.observation_space, ds.action_space, SMALL, device="cpu")
    metrics = agent.fit(ds, steps=2, batch_size=4)
    assert np.isfinite(metrics["loss/action"])
    assert agent.best_return == -3.0 and float(agent.net.return_scale) == 9.0

    policy = agent.policy(target_return=10.0)
    obs = {k: v[:4] for k, v in ds.episode(1)["observation"].numpy().items()}
    state0 = policy.initial_state(4)
    a0, state = policy.act(obs, state0)  # shapes and bounds: tests/test_agent_contract.py
    rewards = [0.5, 1.0, 2.0, 0.25, 1.0, 1.0, 3.0]
    for r in rewards:  # more steps than K: the window rolls
        action, state = policy.act(obs, state, reward=np.full(4, r))
    assert state.length == SMALL.context_len and state.t == len(rewards) + 1
    assert state.timestep[0].tolist() == list(range(len(rewards) + 1 - SMALL.context_len, 8))
    # Return-to-go: the target minus every reward received so far.
    np.testing.assert_allclose(state.return_to_go[:, -1], 10.0 - sum(rewards))
    # Acting never mutates a state handed in, so replaying from one gives the same action.
    again, _ = policy.act(obs, state0)
    np.testing.assert_array_equal(again, a0)
    with pytest.raises(ValueError, match="reward"):
        policy.act(obs, state)


def test_save_load_same_actions(tmp_path, reach_dataset):
    checkpoint = pytest.importorskip("agents.checkpoint")
    agent = DecisionTransformerAgent(
        reach_dataset.observation_space, reach_dataset.action_space, SMALL, device="cpu", seed=3
    )
    agent.fit(reach_dataset, steps=3, batch_size=8)
    checkpoint.save(agent, tmp_path / "dt.pt")
    loaded = checkpoint.load(tmp_path / "dt.pt", device="cpu")
    assert loaded.config == SMALL and loaded.best_return == agent.best_return
    obs = reach_dataset.episode(0)["observation"][:1].expand(6, 4).numpy()
    obs = obs + np.linspace(0, 0.5, 6, dtype=np.float32)[:, None]
    p, q = agent.policy(), loaded.policy()
    sp, sq = None, None
    for step in range(7):
        reward = None if step == 0 else np.full(6, -0.5, np.float32)
        ap, sp = p.act(obs, sp, reward=reward)
        aq, sq = q.act(obs, sq, reward=reward)
        np.testing.assert_array_equal(ap, aq)
    # Training resumes identically too (optimiser, scheduler and sampling state restored;
    # dropout draws from torch's global RNG, seeded here).
    resumed = []
    for a in (agent, loaded):
        torch.manual_seed(0)
        resumed.append(a.fit(reach_dataset, 2, 8))
    assert resumed[0] == resumed[1]


@pytest.mark.slow
@pytest.mark.learning
@pytest.mark.parametrize("past_actions", [True, False])
def test_learns_reach_from_mixed_dataset(reach_dataset, device, past_actions):
    """Conditioned on the dataset's best return, DT acts like the scripted controller; on a low
    return, like the noisy behaviour. Returns are negative distances, so scores are normalised:
    0 = uniform random policy, 1 = the best (noise-free) behaviour in the dataset. Without its
    past actions it learns from returns-to-go and states alone."""
    returns = reach_dataset.episode_returns()
    eps = np.array([reach_dataset.episode_info(i)["meta"]["eps"] for i in range(len(returns))])
    best_behaviour, noisiest = returns[eps == 0].mean(), returns[eps == 1].mean()
    agent = DecisionTransformerAgent(
        reach_dataset.observation_space,
        reach_dataset.action_space,
        replace(LEARN, past_actions=past_actions),
        device=device,
    )
    agent.fit(reach_dataset, steps=500)

    def score(ret: float) -> float:
        return (ret - RANDOM_RETURN) / (best_behaviour - RANDOM_RETURN)

    high = score(evaluate(agent.policy()))  # default target: the dataset's best episode return
    low = score(evaluate(agent.policy(target_return=noisiest)))
    print(f"normalised score: conditioned on the best return {high:.2f}, on a low one {low:.2f}")
    assert high >= 0.8, (high, low)
    assert high - low >= 0.3, (high, low)


# ---------------------------------------------------------------------- online fine-tuning


def play_reach(policy, num_envs: int, seed: int, explore: bool) -> tuple[list[Episode], float]:
    """One batch of ReachEnv episodes (``reward="progress"``) played by a numpy `policy` with
    rewards fed back; returns them as `Episode`s (what self-play games give) and their mean
    return."""
    env = ReachEnv(num_envs, seed=seed, reward="progress")
    td, state, reward = env.reset(), None, None
    obs, actions, rewards, ends = [], [], [], {}
    for t in range(env.horizon):
        o = td["observation"].numpy()
        action, state = policy.act(o, state, reward=reward, explore=explore)
        td = env.step(td.set("action", torch.from_numpy(action)))
        reward = td["next", "reward"].squeeze(-1).numpy()
        obs.append(o), actions.append(action), rewards.append(reward)
        for i in td["next", "done"].squeeze(-1).nonzero().flatten().tolist():
            ends.setdefault(i, (t + 1, bool(td["next", "terminated"][i])))
        td = td["next"].exclude("reward")
        if len(ends) == num_envs:
            break
    o_, a_, r_ = np.stack(obs, 1), np.stack(actions, 1), np.stack(rewards, 1)
    episodes = [
        Episode(o_[i, :T], a_[i, :T], r_[i, :T], terminated=term, truncated=not term)
        for i, (T, term) in sorted(ends.items())
    ]
    return episodes, float(np.mean([e.rewards.sum() for e in episodes]))


ENDED = {"terminated": True, "truncated": False}


def test_exploration_noise_is_what_the_context_remembers():
    env = ReachEnv(3)
    agent = DecisionTransformerAgent(env.observation_space, env.action_space, SMALL, device="cpu")
    policy = agent.policy(target_return=1.0)
    obs = env.reset()["observation"].numpy()
    greedy, _ = policy.act(obs)
    noisy, state = policy.act(obs, explore=True)
    assert np.all(np.abs(noisy) <= 1) and not np.allclose(noisy, greedy)
    np.testing.assert_allclose(state.action[:, 0], noisy)  # the action taken, noise included
    np.testing.assert_allclose(policy.act(obs)[0], greedy)  # greedy stays deterministic


def _offline_and_online(tmp_path, env) -> tuple[TrajectoryDataset, TrajectoryDataset]:
    """Two datasets of four 8-step episodes, told apart by their actions: 0.5 offline, -0.5
    online."""
    datasets = []
    for name, action in (("offline", 0.5), ("online", -0.5)):
        with TrajectoryWriter(tmp_path / name, env.observation_space, env.action_space) as w:
            for _ in range(4):
                w.add_episode(np.zeros((8, 4)), np.full((8, 2), action), np.ones(8), **ENDED)
        datasets.append(TrajectoryDataset(tmp_path / name))
    return datasets[0], datasets[1]


def test_fit_mixes_offline_and_online_windows(tmp_path):
    """``online_fraction`` of each batch comes from the online episodes (actions tell the two
    datasets apart here), and all of it without an offline dataset."""
    env = ReachEnv(1)
    offline, online = _offline_and_online(tmp_path, env)
    config = replace(SMALL, online_fraction=0.25)
    agent = DecisionTransformerAgent(env.observation_space, env.action_space, config, device="cpu")
    seen = []
    agent.update = lambda batch: seen.append(batch["action"][..., 0]) or {"loss/action": 0.0}
    agent.fit(offline, 2, batch_size=16, online=online)
    agent.fit(None, 1, batch_size=16, online=online)
    assert [int((a < 0).all(-1).sum()) for a in seen] == [4, 4, 16]
    assert [int((a > 0).all(-1).sum()) for a in seen] == [12, 12, 0]


def test_teacher_offline_relabels_the_offline_windows(tmp_path):
    """With a teacher and ``teacher_offline``, the offline windows of each batch carry the
    teacher's actions on their states; the online ones keep what was stored (their episodes
    were relabelled when stored); without the option the offline actions stay the dataset's."""
    env = ReachEnv(1)
    offline, online = _offline_and_online(tmp_path, env)
    seen = {}
    for on in (False, True):
        config = replace(SMALL, online_fraction=0.25, teacher_offline=on)
        agent = DecisionTransformerAgent(
            env.observation_space, env.action_space, config, device="cpu"
        )
        agent.set_teacher(lambda obs: torch.full((len(obs), 2), 0.9))
        batches = []
        agent.update = lambda batch, out=batches: out.append(batch["action"]) or {"loss/action": 0}
        agent.fit(offline, 1, batch_size=16, online=online)
        seen[on] = sorted(set(batches[0].flatten().tolist()))
    assert seen[False] == [-0.5, 0.5]
    assert seen[True] == [-0.5, pytest.approx(0.9)]


def test_teacher_offline_hold_only_lays_the_hold_over_the_recorded_actions(tmp_path):
    """With ``teacher_offline_hold_only`` the offline windows keep their recorded actions (0.5)
    except where the teacher holds a dimension (1 -> 0.9); without it they are the teacher's
    own (`still`: 0) with the hold. The online windows keep what was stored (-0.5)."""
    from agents.baselines import StillPolicy
    from agents.policy import policy_teacher

    env = ReachEnv(1)
    offline, online = _offline_and_online(tmp_path, env)
    teacher = policy_teacher(
        StillPolicy(env.observation_space, env.action_space), "still", {1: 0.9}
    )
    seen = {}
    for hold_only in (False, True):
        config = replace(
            SMALL, online_fraction=0.25, teacher_offline=True, teacher_offline_hold_only=hold_only
        )
        agent = DecisionTransformerAgent(
            env.observation_space, env.action_space, config, device="cpu"
        )
        agent.set_teacher(teacher)
        batches = []
        agent.update = lambda batch, out=batches: out.append(batch["action"]) or {"loss/action": 0}
        agent.fit(offline, 1, batch_size=16, online=online)
        offline_rows = batches[0][:12].reshape(-1, 2)
        seen[hold_only] = [sorted(set(offline_rows[:, d].tolist())) for d in (0, 1)]
        assert (batches[0][12:] == -0.5).all()
    assert seen[False] == [[0.0], [pytest.approx(0.9)]]
    assert seen[True] == [[0.5], [pytest.approx(0.9)]]
    with pytest.raises(ValueError, match="teacher_offline_hold_only needs teacher_offline"):
        replace(SMALL, teacher_offline_hold_only=True)


@pytest.mark.slow
@pytest.mark.learning
def test_online_fine_tuning_learns_from_its_own_episodes(tmp_path, device):
    """With no offline data at all, a DT that plays ReachEnv with exploration noise and trains
    on its own episodes (`finetune_round`: hindsight returns-to-go, a target return that follows
    the best one reached) learns to go to the target. Mean return ("progress" reward): uniform
    random about 0.01, the best target-blind policy 0.30, optimal 0.97; this run about 0.46.
    If the online episodes were not trained on, or the target stayed put, it stays near -0.1."""
    env = ReachEnv(1)
    config = replace(LEARN, explore_std=0.5)
    agent = DecisionTransformerAgent(env.observation_space, env.action_space, config, device=device)
    agent.best_return = 0.0  # nothing played yet: ask for no progress
    untrained = play_reach(agent.policy(), 200, seed=123, explore=False)[1]
    with TrajectoryWriter(tmp_path, env.observation_space, env.action_space) as writer:
        for r in range(6):
            episodes, _ = play_reach(agent.policy(), 100, seed=1000 + r, explore=True)
            metrics = agent.finetune_round(episodes, writer, None, updates=200)
    assert metrics["online/episodes"] == 100 and len(TrajectoryDataset(tmp_path)) > 100
    assert agent.best_return > 0.5  # the target rose with the returns reached
    trained = play_reach(agent.policy(), 200, seed=123, explore=False)[1]
    print(f"mean return: untrained {untrained:.2f}, after 6 online rounds {trained:.2f}")
    assert trained >= 0.3, (untrained, trained)


@pytest.mark.learning
def test_a_teacher_relabels_the_online_episodes_dagger(tmp_path, device):
    """Two online rounds (200 updates each) from scratch: alone the DT stays near random (about
    0.07, "progress" reward); with the optimal policy as its teacher, whose actions on the
    states it visited replace its own (`set_teacher`, DAgger), it reaches the optimum (about
    1.0; optimal 0.97, the best target-blind policy 0.30)."""
    env = ReachEnv(1)
    scores = {}
    for taught in (False, True):
        config = replace(LEARN, explore_std=0.5)
        agent = DecisionTransformerAgent(
            env.observation_space, env.action_space, config, device=device
        )
        agent.best_return = 0.0
        if taught:
            agent.set_teacher(lambda obs: ((obs[:, 2:] - obs[:, :2]) / SPEED).clamp(-1, 1))
        with TrajectoryWriter(tmp_path / str(taught), env.observation_space, env.action_space) as w:
            for r in range(2):
                episodes, _ = play_reach(agent.policy(), 100, seed=1000 + r, explore=True)
                agent.finetune_round(episodes, w, None, updates=200)
        scores[taught] = play_reach(agent.policy(), 200, seed=123, explore=False)[1]
        stored = TrajectoryDataset(tmp_path / str(taught))
        assert (stored.episode_info(0)["meta"].get("actions") == "teacher") == taught
    assert scores[True] > COMPETENT_PROGRESS > scores[False], scores
