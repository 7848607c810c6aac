"""DDPG and SAC: losses, gradient isolation, bootstrapping, replay, learning, round trips."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

import agents
from agents.datasets import TrajectoryDataset, TrajectoryWriter
from agents.ddpg import DDPGAgent, DDPGConfig
from agents.errors import ConfigError
from agents.off_policy import (
    DEMO_KEY,
    FrameReplay,
    behaviour_action,
    behaviour_loss,
    demonstrations,
    to_replay,
)
from agents.sac import SACAgent, SACConfig
from agents.toy import (
    COMPETENT_PROGRESS,
    COMPETENT_RETURN,
    RANDOM_RETURN,
    SPEED,
    ReachEnv,
    blind_return,
)
from agents.training import evaluate, train

SMALL = dict(hidden=(32, 32), encoder_dim=32, batch_size=32, buffer_size=4096, warmup_steps=0)
ALGOS = {"ddpg": (DDPGAgent, DDPGConfig), "sac": (SACAgent, SACConfig)}
#: Every network layout: the registry names, SAC's older one-encoder-per-network layout, and
#: SAC's critics with layer norm.
LAYOUTS = [*ALGOS, "sac-separate", "sac-layer-norm"]
LAYOUT_OPTIONS = {
    "sac-separate": {"shared_encoder": False},
    "sac-layer-norm": {"critic_layer_norm": True},
}


def make_agent(algo: str, env: ReachEnv, seed: int = 0, device: str = "cpu", **overrides):
    if algo in LAYOUT_OPTIONS:
        algo, overrides = "sac", {**LAYOUT_OPTIONS[algo], **overrides}
    cls, config_cls = ALGOS[algo]
    return cls(
        env.observation_space,
        env.action_space,
        config_cls(**{**SMALL, **overrides}),
        device=device,
        seed=seed,
    )


def collect(agent, env: ReachEnv, steps: int = 8):
    """A ``[num_envs, steps]`` batch in the collector's layout, acting with the explore policy."""
    with torch.no_grad():
        return env.rollout(steps, agent.collector_policy(explore=True), break_when_any_done=False)


def critic_params(agent) -> list[torch.Tensor]:
    """What the critic optimiser trains (SAC's shared encoder included)."""
    return [p for group in agent.critic_optim.param_groups for p in group["params"]]


def actor_params(agent) -> list[torch.Tensor]:
    return [p for group in agent.actor_optim.param_groups for p in group["params"]]


def actor_and_critic_losses(agent, sample) -> tuple[torch.Tensor, torch.Tensor]:
    lm = agent.loss_module
    if isinstance(agent, DDPGAgent):
        return lm.loss_actor(sample)[0], lm.loss_value(sample)[0]
    if not agent.config.shared_encoder:
        return lm.actor_loss(sample)[0], lm.qvalue_v2_loss(sample)[0]
    out = lm(sample)
    return out["loss_actor"], out["loss_qvalue"]


def no_grad_on(params: list[torch.Tensor]) -> bool:
    return all(p.grad is None or not p.grad.any() for p in params)


# -- API -------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", ALGOS)
def test_registered_and_off_policy(algo):
    env = ReachEnv(num_envs=4)
    agent = agents.make(algo, env.observation_space, env.action_space, device="cpu")
    assert agent.kind == "off-policy" and agent.name == algo
    assert isinstance(agent.config, ALGOS[algo][1])


@pytest.mark.parametrize("algo", ALGOS)
def test_other_seed_and_explore_give_other_actions(algo):
    # Shapes, bounds and same seed -> same actions: tests/test_agent_contract.py.
    env = ReachEnv(num_envs=8)
    obs = env.reset()["observation"].numpy()
    a = make_agent(algo, env, seed=3).policy()
    c = make_agent(algo, env, seed=4).policy()
    greedy_a, _ = a.act(obs)
    assert not np.array_equal(greedy_a, c.act(obs)[0])
    assert not np.array_equal(greedy_a, a.act(obs, explore=True)[0])


@pytest.mark.parametrize("algo", ALGOS)
def test_warmup_acts_uniformly_then_hands_over(algo):
    env = ReachEnv(num_envs=4)
    agent = make_agent(algo, env, warmup_steps=8)
    td = env.reset()
    behaviour = warmup = agent.collector_policy(explore=True)
    warm = [behaviour(td.clone())["action"] for _ in range(2)]  # 2 calls x 4 envs = 8 frames
    assert warmup.frames_left <= 0
    greedy = agent.collector_policy(explore=False)(td.clone())["action"]
    assert all((a - greedy).abs().mean() > 0.25 for a in warm)  # uniform, not the actor
    assert agent.update(collect(agent, env, steps=2)) != {}  # 8 frames stored: learning starts
    assert agent.collector_policy(explore=True).frames_left == 0
    if algo == "ddpg":  # after warm-up: actor + N(0, 0.1^2) noise
        greedy = agent.collector_policy(explore=False)(td.clone())["action"]
        assert (behaviour(td.clone())["action"] - greedy).abs().mean() < 0.25


@pytest.mark.parametrize("layout", LAYOUTS)
def test_behaviour_acts_as_torchrls_modules(layout):
    # The plain-tensor policies give the actions of the torchrl modules they replace, bit for
    # bit, greedy and exploring (the same draws from torch's global generator): SAC's
    # ProbabilisticActor over a TanhNormal, DDPG's actor followed by AdditiveGaussianModule.
    from tensordict.nn import TensorDictSequential
    from torchrl.data import Bounded
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    from torchrl.modules import AdditiveGaussianModule

    env = ReachEnv(num_envs=64, image=True)
    agent = make_agent(layout, env, seed=1, actor_init=None)
    td = env.reset()
    if layout == "ddpg":
        noise = AdditiveGaussianModule(
            Bounded(-1.0, 1.0, shape=env.action_space.shape),
            sigma_init=agent.config.exploration_noise,
            sigma_end=agent.config.exploration_noise,
        )
        reference = {False: agent.actor, True: TensorDictSequential(agent.actor, noise)}
    else:
        reference = {False: agent.actor, True: agent.actor}
    for explore in (False, True):
        kind = ExplorationType.RANDOM if explore else ExplorationType.DETERMINISTIC
        torch.manual_seed(7)
        with torch.no_grad(), set_exploration_type(kind):
            expected = reference[explore](td.clone())["action"]
        torch.manual_seed(7)
        with torch.no_grad():
            got = agent.behaviour(explore)(td.clone())["action"]
        assert torch.equal(got, expected), (layout, explore)
    assert not torch.equal(got, agent.behaviour(False)(td.clone())["action"])


def test_sac_sample_action_is_torchrls_tanh_normal():
    # The loss's draw and log-prob: torchrl's TanhNormal.rsample_and_log_prob, on plain tensors.
    from torchrl.modules import TanhNormal

    env = ReachEnv(num_envs=64)
    agent = make_agent("sac", env, seed=2, actor_init=None)
    lm = agent.loss_module
    features = lm.encoder(env.reset()["observation"])
    torch.manual_seed(5)
    action, log_pi = lm.sample_action(features)
    torch.manual_seed(5)
    loc, scale = agent.actor_net.from_features(features)
    expected = TanhNormal(loc, scale, low=-1.0, high=1.0).rsample_and_log_prob()
    assert torch.equal(action, expected[0])
    torch.testing.assert_close(log_pi, expected[1])
    grads = torch.autograd.grad(log_pi.sum(), list(agent.actor_net.head.parameters()))
    want = torch.autograd.grad(expected[1].sum(), list(agent.actor_net.head.parameters()))
    for g, w in zip(grads, want, strict=True):
        torch.testing.assert_close(g, w)


@pytest.mark.parametrize("algo", ALGOS)
def test_actor_init_starts_at_the_zero_action_and_warmup_can_be_the_policys(algo):
    # actor_init scales the output layer (bias zeroed): greedy actions start near 0, SAC's
    # sampled ones at about init_std; warmup_uniform=False warms up on that policy, not uniform.
    env = ReachEnv(num_envs=64)
    td = env.reset()
    extra = {"init_std": 0.05} if algo == "sac" else {"exploration_noise": 0.05}
    agent = make_agent(algo, env, actor_init=1e-3, warmup_steps=1000, warmup_uniform=False, **extra)
    greedy = agent.collector_policy(explore=False)(td.clone())["action"]
    assert greedy.abs().max() < 0.01
    noisy = agent.collector_policy(explore=True)(td.clone())["action"]
    assert 0.03 < (noisy - greedy).std() < 0.07  # the policy's own noise, not uniform (0.58)
    plain = make_agent(algo, env, warmup_steps=0).collector_policy(explore=False)
    assert plain(td.clone())["action"].abs().max() > 0.05  # PyTorch's default init: far from 0


# -- losses ----------------------------------------------------------------------------------


@pytest.mark.parametrize("image", [False, True], ids=["vector", "image"])
@pytest.mark.parametrize("algo", LAYOUTS)
def test_update_finite_and_actor_loss_leaves_critic_alone(algo, image):
    env = ReachEnv(num_envs=4, image=image)
    agent = make_agent(algo, env)
    metrics = agent.update(collect(agent, env))
    assert agent.updates == 32 and {"loss/critic", "loss/actor"} <= set(metrics)
    assert all(np.isfinite(v) for v in metrics.values()), metrics

    sample = agent.replay.sample()
    for p in actor_params(agent) + critic_params(agent):
        p.grad = None  # update() left its last gradients there
    # Actor loss -> actor grads only (the critic parameters, and SAC's shared encoder, are
    # detached in it).
    loss_actor, _ = actor_and_critic_losses(agent, sample)
    loss_actor.backward()
    assert torch.isfinite(loss_actor)
    assert no_grad_on(critic_params(agent))
    assert not no_grad_on(actor_params(agent))
    # Critic loss -> critic grads only (the target is computed without grad).
    for p in actor_params(agent) + critic_params(agent):
        p.grad = None
    _, loss_critic = actor_and_critic_losses(agent, sample)
    loss_critic.backward()
    assert no_grad_on(actor_params(agent))
    assert not no_grad_on(critic_params(agent))


@pytest.mark.parametrize("algo", LAYOUTS)
def test_normaliser_stats_reach_every_encoder_copy(algo):
    env = ReachEnv(num_envs=4)
    agent = make_agent(algo, env, warmup_steps=10**6)  # no gradient steps: stats only
    agent.update(collect(agent, env))
    mean = agent.actor_encoder.norms["observation"].mean
    assert mean.abs().sum() > 0
    copies = [
        v for k, v in agent.loss_module.state_dict().items() if k.endswith("norms.observation.mean")
    ]
    # DDPG: online and target actor and critic; SAC: the shared encoder, or actor + 2 stacks.
    assert len(copies) == {"ddpg": 4, "sac": 1, "sac-separate": 3, "sac-layer-norm": 1}[algo]
    for copy in copies:
        torch.testing.assert_close(copy, mean.expand_as(copy))


# -- bootstrapping ---------------------------------------------------------------------------


def one_transition(terminated: bool, truncated: bool) -> TensorDict:
    gen = torch.Generator().manual_seed(0)  # the same s, a, r, s' for every variant
    flag = lambda v: torch.full((3, 1), v)  # noqa: E731
    return TensorDict(
        {
            "observation": torch.rand(3, 4, generator=gen) * 2 - 1,
            "action": torch.rand(3, 2, generator=gen) * 2 - 1,
            ("next", "observation"): torch.rand(3, 4, generator=gen) * 2 - 1,
            ("next", "reward"): -torch.rand(3, 1, generator=gen),
            ("next", "terminated"): flag(terminated),
            ("next", "truncated"): flag(truncated),
            ("next", "done"): flag(terminated or truncated),
        },
        batch_size=[3],
    )


@pytest.mark.parametrize("algo", LAYOUTS)
def test_truncation_bootstraps_termination_does_not(algo):
    env = ReachEnv(num_envs=4)
    agent = make_agent(algo, env, gamma=0.9)
    gamma = agent.config.gamma
    reward = one_transition(False, False)["next", "reward"].squeeze(-1)

    def target(terminated, truncated):
        torch.manual_seed(0)  # SAC samples a' ~ pi(s'): the same draw for every variant
        return agent.critic_target(one_transition(terminated, truncated))

    terminal, truncated, ongoing = target(True, False), target(False, True), target(False, False)
    torch.testing.assert_close(terminal, reward)  # y = r
    torch.testing.assert_close(truncated, ongoing)  # y = r + gamma * V(s'), done or not
    assert (truncated - reward).abs().min() > 1e-4
    if algo == "ddpg":  # V(s') = Q'(s', mu'(s')); targets equal the online nets at init
        td = one_transition(False, True)["next"].clone()
        with torch.no_grad():
            q_next = agent.critic(agent.actor(td))["state_action_value"].squeeze(-1)
        torch.testing.assert_close(truncated, reward + gamma * q_next)


@pytest.mark.parametrize("shared", [True, False], ids=["shared", "separate"])
@pytest.mark.parametrize("image", [False, True], ids=["vector", "image"])
def test_sac_critic_target_is_the_one_its_critic_loss_regresses_on(image, shared):
    # critic_target rebuilds the loss's soft target from its public parts; the loss's own
    # computation must agree: loss_qvalue = mean_b sum_i (Q_i(s, a) - y)^2.
    env = ReachEnv(num_envs=4, image=image)
    agent = make_agent("sac", env, shared_encoder=shared)
    agent.update(collect(agent, env))  # the targets have moved off the online critics
    sample, lm = agent.replay.sample(), agent.loss_module
    torch.manual_seed(0)
    y = agent.critic_target(sample)  # (B,)
    torch.manual_seed(0)  # the target's draw a' ~ pi(s') comes first in both losses
    with torch.no_grad():
        if shared:
            loss = lm(sample.clone())["loss_qvalue"]
            q = lm.critic(lm.encoder(sample["observation"]), sample["action"])  # (2, B)
        else:
            loss, _ = lm.qvalue_v2_loss(sample.clone())
            q = []
            for params in lm.qvalue_network_params.unbind(0):
                with params.to_module(lm.qvalue_network):
                    value = lm.qvalue_network(sample.clone())["state_action_value"]
                    q.append(value.squeeze(-1))
            q = torch.stack(q)
    torch.testing.assert_close(loss, (q - y).square().sum(0).mean())


def test_sac_without_entropy_backup_targets_the_env_return_alone():
    # backup_entropy=False: y = r + gamma * (1 - terminated) * min_i Q'_i(s', a'), no
    # -alpha * log pi(a'|s') term; with it (the default) the same draw adds exactly that term.
    env = ReachEnv(num_envs=4)
    soft = make_agent("sac", env, alpha_init=0.5)
    hard = make_agent("sac", env, alpha_init=0.5, backup_entropy=False)
    hard.loss_module.load_state_dict(soft.loss_module.state_dict())
    batch = one_transition(False, False)
    reward = batch["next", "reward"].squeeze(-1)
    lm = soft.loss_module
    torch.manual_seed(0)
    y_soft = soft.critic_target(batch)
    torch.manual_seed(0)
    y_hard = hard.critic_target(batch)
    torch.manual_seed(0)
    with torch.no_grad():
        features = lm.encoder(batch["next", "observation"])
        a_next, log_pi = lm.sample_action(features)
        q_next = lm.critic_target(features, a_next).min(0).values
    gamma = soft.config.gamma
    torch.testing.assert_close(y_hard, reward + gamma * q_next)
    torch.testing.assert_close(y_soft, reward + gamma * (q_next - 0.5 * log_pi))
    with pytest.raises(ConfigError, match="backup_entropy"):
        make_agent("sac", env, backup_entropy=False, shared_encoder=False)


def test_sac_action_l2_adds_the_mean_squared_action_to_the_actor_loss():
    env = ReachEnv(num_envs=4)
    plain = make_agent("sac", env)
    pulled = make_agent("sac", env, action_l2=2.0)
    pulled.loss_module.load_state_dict(plain.loss_module.state_dict())
    batch = one_transition(False, False)
    losses = []
    for agent in (plain, pulled):
        torch.manual_seed(0)
        losses.append(agent.loss_module(batch)["loss_actor"])
    torch.manual_seed(0)
    with torch.no_grad():  # the same draws: the critic target's, then the actor's
        lm = plain.loss_module
        lm.sample_action(lm.encoder(batch["next", "observation"]))
        action, _ = lm.sample_action(lm.encoder(batch["observation"]))
    torch.testing.assert_close(losses[1] - losses[0], 2.0 * action.square().mean())
    with pytest.raises(ConfigError, match="action_l2"):
        make_agent("sac", env, action_l2=1.0, shared_encoder=False)


def test_ddpg_action_l2_pulls_the_actor_to_the_zero_action():
    # The actor's update follows -Q + action_l2 * mean(mu(s)^2): with a large weight, a few
    # updates on a fixed batch shrink mu(s); without it they do not (the critic's gradient).
    env = ReachEnv(num_envs=16)
    batch = collect(make_agent("ddpg", env), env, steps=8)
    sizes = {}
    for l2 in (0.0, 100.0):
        agent = make_agent("ddpg", env, action_l2=l2, actor_init=1.0, actor_lr=1e-3)
        obs = batch.select("observation").reshape(-1)
        greedy = agent.collector_policy(explore=False)
        before = greedy(obs.clone())["action"].abs().mean()
        agent.update(batch.clone())  # 128 transitions at utd 1: 128 gradient steps
        sizes[l2] = (before, greedy(obs.clone())["action"].abs().mean())
    assert sizes[100.0][1] < 0.2 * sizes[100.0][0]
    assert sizes[0.0][1] > 0.5 * sizes[0.0][0]


@pytest.mark.parametrize("image", [False, True], ids=["vector", "image"])
def test_ddpg_gradient_step_is_torchrls_ddpg_loss_and_soft_update(image):
    # The step runs on plain tensors; torchrl's DDPGLoss and SoftUpdate define it.
    from agents.off_policy import clip_and_step

    env = ReachEnv(num_envs=4, image=image)
    kw = dict(q_normalize=True, action_l2=0.5, max_grad_norm=1.0, warmup_steps=10**6)
    ours, ref = make_agent("ddpg", env, **kw), make_agent("ddpg", env, **kw)
    batch = collect(ours, env)
    for agent in (ours, ref):
        agent.update(batch.clone())  # fills the replay and the normaliser; no gradient step
    sample = ours.replay.sample()
    for _ in range(3):  # targets move away from the online nets after the first step
        ours._gradient_step(sample.clone())
        lm, cfg = ref.loss_module, ref.config
        loss_critic, meta = lm.loss_value(sample.clone())
        ref.critic_optim.zero_grad(set_to_none=True)
        loss_critic.backward()
        clip_and_step(ref.critic_optim, cfg.max_grad_norm)
        loss_actor, _ = lm.loss_actor(sample.clone())
        loss_actor = loss_actor / meta["pred_value"].detach().abs().mean().clamp(min=1.0)
        with lm.actor_network_params.to_module(lm.actor_network):
            action = lm.actor_network(sample.select("observation").clone())["action"]
        loss_actor = loss_actor + cfg.action_l2 * behaviour_loss(action, sample, True)
        ref.actor_optim.zero_grad(set_to_none=True)
        loss_actor.backward()
        clip_and_step(ref.actor_optim, cfg.max_grad_norm)
        ref.target_updater.step()  # torchrl's SoftUpdate
    expected = ref.loss_module.state_dict()
    for key, value in ours.loss_module.state_dict().items():
        torch.testing.assert_close(value, expected[key], msg=key)


@pytest.mark.parametrize("algo", ["ddpg", "sac"])
def test_q_normalize_keeps_the_actors_q_term_at_unit_scale(algo):
    # TD3+BC's lambda: the Q term divided by the batch's mean |Q| (above 1), so a critic that
    # grows by 1000 leaves the actor's loss (and gradient) where it was.
    env = ReachEnv(num_envs=16)
    batch = collect(make_agent(algo, env), env, steps=2)
    # SAC: with alpha near 0 its actor loss is the Q term (and the entropy term's few 1e-3)
    kw = {"alpha_init": 1e-3} if algo == "sac" else {}
    for normalize in (False, True):
        agent = make_agent(algo, env, q_normalize=normalize, warmup_steps=0, utd_ratio=0.25, **kw)
        heads = (
            [agent.critic.module.head] if algo == "ddpg" else list(agent.loss_module.critic.heads)
        )
        with torch.no_grad():
            for head in heads:
                head[-1].bias += 1000.0
        metrics = agent.update(batch.clone())
        if algo == "ddpg":
            assert metrics["train/q_mean"] > 900
        assert (abs(metrics["loss/actor"]) < 1.1) == normalize, metrics


@pytest.mark.parametrize("option", ["q_normalize", "critic_layer_norm"])
def test_sac_option_needs_the_shared_encoder(option):
    with pytest.raises(ConfigError, match=f"{option} needs shared_encoder"):
        make_agent("sac", ReachEnv(num_envs=2), **{option: True, "shared_encoder": False})


def test_replay_needs_terminated():
    batch = one_transition(False, True)
    del batch["next", "terminated"]
    with pytest.raises(KeyError, match="terminated"):  # it would fall back to "done"
        to_replay(batch, torch.device("cpu"))


# -- replay contents -------------------------------------------------------------------------


@pytest.mark.parametrize("image", [False, True], ids=["vector", "image"])
@pytest.mark.parametrize("algo", ALGOS)
def test_replay_next_obs_is_the_env_transition(algo, image):
    # Horizon 5 so that the batch crosses many episode ends (the next-state bug lives there).
    env = ReachEnv(num_envs=4, image=image, horizon=5)
    agent = make_agent(algo, env, warmup_steps=10**6, buffer_size=1024)
    train(agent, env, total_frames=400, frames_per_batch=40, seed=0)
    assert len(agent.replay) == 400
    data = agent.replay[:]
    if image:
        pos, next_pos = data["observation", "proprio"], data["next", "observation", "proprio"]
        assert not torch.equal(data["observation", "vision"], data["next", "observation", "vision"])
    else:
        pos, next_pos = data["observation"][:, :2], data["next", "observation"][:, :2]
        # The target is part of the state and stays put within an episode, resets included.
        torch.testing.assert_close(data["observation"][:, 2:], data["next", "observation"][:, 2:])
    assert (next_pos != pos).any(-1).float().mean() > 0.95
    expected = (pos + SPEED * data["action"].clamp(-1, 1)).clamp(-1, 1)
    torch.testing.assert_close(next_pos, expected)  # s' = f(s, a), also on done rows
    assert data["next", "done"].any() and data["next", "truncated"].any()


def flat_batches(image: bool, count: int, steps: int = 10, horizon: int = 5):
    """`count` consecutive collected batches of ReachEnv(num_envs=4), flattened as `update` does."""
    env = ReachEnv(num_envs=4, image=image, horizon=horizon, seed=2)
    agent = make_agent("sac", env, warmup_steps=10**6)
    policy = agent.collector_policy(explore=True)
    with torch.no_grad():
        rollout = env.rollout(steps * count, policy, break_when_any_done=False)  # (4, T)
    return [to_replay(b, torch.device("cpu")) for b in rollout.split(steps, dim=1)]


def test_replay_stores_each_observation_once():
    (batch,) = flat_batches(image=True, count=1)  # 4 envs x 10 steps, episodes of 5
    replay = FrameReplay(1024, 32, torch.device("cpu"), torch.Generator().manual_seed(0))
    replay.extend(batch)
    done = batch["next", "done"].reshape(4, 10)
    # One frame per row, plus s' where no next row holds it: episode ends, each env's last step.
    assert replay.frames_stored == 40 + int(done[:, :-1].sum()) + 4
    assert replay._frames["observation", "vision"].dtype == torch.uint8
    assert (replay[:] == batch).all()  # every key of every transition comes back


@pytest.mark.parametrize("image", [False, True], ids=["vector", "image"])
def test_replay_wraps_around_to_the_newest_transitions(image):
    batches = flat_batches(image=image, count=12)  # 480 transitions through 100 slots
    replay = FrameReplay(100, 32, torch.device("cpu"), torch.Generator().manual_seed(0))
    for batch in batches:
        replay.extend(batch)
    stream = torch.cat(batches)
    n = len(replay)
    assert 80 <= n <= 100  # transitions whose frames were overwritten are dropped
    assert (replay[:] == stream[-n:]).all()
    sample = replay.sample()
    rows = [(stream[-n:]["action"] == a).all(-1).nonzero() for a in sample["action"]]
    assert all(len(r) == 1 for r in rows)  # every sample is one of the window's transitions
    picked = stream[-n:][torch.cat(rows).squeeze(-1)]
    assert (sample == picked).all()


def test_replay_keeps_the_newest_rows_of_a_batch_too_large_for_it():
    (batch,) = flat_batches(image=False, count=1, steps=40)  # 160 transitions
    replay = FrameReplay(100, 32, torch.device("cpu"), torch.Generator().manual_seed(0))
    replay.extend(batch)
    assert 80 <= len(replay) <= 100
    assert (replay[:] == batch[-len(replay) :]).all()


def test_300k_image_transitions_fit_in_2_gib():
    # The swordfight env's observation: a 10x10 uint8 camera and 67 proprio floats, 21 actions.
    n, cap = 64, 3000
    gen = torch.Generator().manual_seed(0)
    seq = TensorDict(
        vision=torch.randint(0, 256, (n + 1, 10, 10, 3), dtype=torch.uint8, generator=gen),
        proprio=torch.randn(n + 1, 67, generator=gen),
        batch_size=[n + 1],
    )
    flag = torch.zeros(n, 1, dtype=torch.bool)
    batch = TensorDict(
        {
            "observation": seq[:-1],
            "action": torch.rand(n, 21),
            ("next", "observation"): seq[1:],
            ("next", "reward"): torch.zeros(n, 1),
            ("next", "done"): flag,
            ("next", "terminated"): flag,
            ("next", "truncated"): flag,
        },
        batch_size=[n],
    )
    replay = FrameReplay(cap, 32, torch.device("cpu"), torch.Generator())
    replay.extend(batch)
    per_transition = replay.nbytes() / cap
    obs_bytes = 10 * 10 * 3 + 67 * 4
    assert per_transition < 1.2 * obs_bytes + 21 * 4 + 32  # s once (+ ring slack), not twice
    assert per_transition * 300_000 < 2 * 2**30


# -- learning --------------------------------------------------------------------------------


def learn(agent, frames: int) -> float:
    train(agent, ReachEnv(num_envs=16, seed=0), total_frames=frames, frames_per_batch=160, seed=0)
    return evaluate(agent, ReachEnv(num_envs=16, seed=1), episodes=64)


@pytest.mark.parametrize("q_normalize", [False, True])
@pytest.mark.learning
def test_ddpg_learns_reach(q_normalize, device):
    env = ReachEnv(num_envs=16)
    agent = make_agent(
        "ddpg",
        env,
        device=device,
        q_normalize=q_normalize,
        hidden=(64, 64),
        encoder_dim=64,
        batch_size=128,
        buffer_size=20_000,
        warmup_steps=1000,
        actor_lr=1e-3,
        critic_lr=1e-3,
        utd_ratio=0.25,
    )
    ret = learn(agent, 4000)
    # Random about -52, target-blind about -38, optimal about -5.
    assert ret > COMPETENT_RETURN, f"DDPG return {ret:.1f} (random {RANDOM_RETURN})"


@pytest.mark.parametrize(
    "options",
    [{}, {"backup_entropy": False}, {"critic_layer_norm": True}],
    ids=["soft-q", "no-entropy-backup", "critic-layer-norm"],
)
@pytest.mark.learning
def test_sac_learns_reach(options, device):
    env = ReachEnv(num_envs=16)
    agent = make_agent(
        "sac",
        env,
        device=device,
        **options,
        hidden=(64, 64),
        encoder_dim=64,
        batch_size=128,
        buffer_size=20_000,
        warmup_steps=1000,
        actor_lr=1e-3,
        critic_lr=1e-3,
        utd_ratio=0.25,
        alpha_init=0.1,
    )
    ret = learn(agent, 4000)
    assert ret > COMPETENT_RETURN, f"SAC return {ret:.1f} (random {RANDOM_RETURN})"


@pytest.mark.slow
@pytest.mark.learning
def test_sac_learns_reach_from_pixels(device):
    """The target is only in the image, so beating the best blind policy needs the shared
    encoder, which only the critic loss trains (the actor reads it with the gradient stopped).

    Progress reward, random about 0.01, blind about 0.30, optimal about 0.97; this config
    reached 0.80-0.89 for seeds 0-2 (the one-encoder-per-network layout 0.85 for seed 0, in
    3.5 times the time), about 40 s on a shared core.
    """
    kw = {"image": True, "reward": "progress"}
    env = ReachEnv(num_envs=16, seed=0, **kw)
    agent = make_agent(
        "sac",
        env,
        device=device,
        hidden=(64, 64),
        encoder_dim=64,
        batch_size=128,
        buffer_size=20_000,
        warmup_steps=1000,
        actor_lr=1e-3,
        critic_lr=1e-3,
        utd_ratio=0.5,
        alpha_init=0.1,
    )
    train(agent, env, total_frames=4000, frames_per_batch=160, seed=0)
    score = evaluate(agent, ReachEnv(num_envs=64, seed=1, **kw), episodes=128)
    blind = blind_return(episodes=128, num_envs=64, seed=1, **kw)  # about 0.30
    assert blind < COMPETENT_PROGRESS - 0.2
    assert score > COMPETENT_PROGRESS, (score, blind)


# -- checkpoints -----------------------------------------------------------------------------


# image=True also guards the Dict key order: a checkpoint rebuilds the space from a plain dict,
# which gymnasium sorts ("proprio", "vision") where ReachEnv has ("vision", "proprio").
@pytest.mark.parametrize("image", [False, True], ids=["vector", "image"])
@pytest.mark.parametrize("algo", LAYOUTS)
def test_save_load_same_actions_and_counters(algo, image, tmp_path):
    checkpoint = pytest.importorskip("agents.checkpoint")
    env = ReachEnv(num_envs=4, image=image)
    agent = make_agent(algo, env)
    agent.update(collect(agent, env))
    agent.steps = 32
    path = checkpoint.save(agent, tmp_path / f"{agent.name}.pt")
    loaded = checkpoint.load(path, device="cpu")
    assert type(loaded) is type(agent) and loaded.config == agent.config
    assert (loaded.steps, loaded.updates, loaded.frames_stored) == (32, 32, 32)
    obs = env.reset()["observation"]
    obs = {k: v.numpy() for k, v in obs.items()} if image else obs.numpy()
    np.testing.assert_array_equal(agent.policy().act(obs)[0], loaded.policy().act(obs)[0])
    # Optimiser moments and target networks came back too: the next step matches.
    sample = agent.replay.sample()
    torch.manual_seed(0)
    m1 = agent._gradient_step(sample.clone())
    torch.manual_seed(0)
    m2 = loaded._gradient_step(sample.clone())
    assert m1 == pytest.approx(m2)
    np.testing.assert_array_equal(agent.policy().act(obs)[0], loaded.policy().act(obs)[0])


# -- demonstrations --------------------------------------------------------------------------


def record_oracle(path, episodes: int, seed: int = 0, horizon: int = 50) -> TrajectoryDataset:
    """`episodes` ReachEnv episodes of the optimal policy, written as a trajectory dataset."""
    env = ReachEnv(num_envs=1, seed=seed, horizon=horizon)
    writer = TrajectoryWriter(path, env.observation_space, env.action_space)
    for _ in range(episodes):
        td, obs, acts, rews = env.reset(), [], [], []
        while True:
            o = td["observation"]
            a = ((o[:, 2:] - o[:, :2]) / SPEED).clamp(-1, 1)
            out = env.step(td.set("action", a))["next"]
            obs.append(o[0].numpy()), acts.append(a[0].numpy())
            rews.append(float(out["reward"][0, 0]))
            if out["done"].any():
                break
            td = out
        writer.add_episode(
            np.stack(obs),
            np.stack(acts),
            np.array(rews),
            terminated=bool(out["terminated"][0, 0]),
            truncated=bool(out["truncated"][0, 0]),
        )
    writer.close()
    return TrajectoryDataset(path)


def test_demonstrations_are_the_datasets_steps_with_the_next_row_as_s_prime(tmp_path):
    env = ReachEnv(num_envs=1)
    writer = TrajectoryWriter(tmp_path / "d", env.observation_space, env.action_space)
    obs = np.arange(20, dtype=np.float32).reshape(5, 4)
    acts, rews = np.zeros((5, 2), np.float32), np.arange(5, dtype=np.float32)
    writer.add_episode(obs[:3], acts[:3], rews[:3], terminated=True, truncated=False)
    writer.add_episode(obs[3:], acts[3:], rews[3:], terminated=False, truncated=True)
    writer.close()
    data = demonstrations(TrajectoryDataset(tmp_path / "d"))
    # the terminated episode's 3 steps (its last s' is its s: never bootstrapped from); the
    # truncated one's first step only (its last step's s' was not recorded)
    assert data.shape == (4,)
    assert data["observation"][:, 0].tolist() == [0, 4, 8, 12]
    assert data["next", "observation"][:, 0].tolist() == [4, 8, 8, 16]
    assert data["next", "reward"][:, 0].tolist() == [0, 1, 2, 3]
    assert data["next", "terminated"][:, 0].tolist() == [False, False, True, False]


@pytest.mark.parametrize("algo", ALGOS)
def test_a_sample_holds_demo_ratio_of_demonstrations(algo, tmp_path):
    env = ReachEnv(num_envs=4)
    demos = demonstrations(record_oracle(tmp_path / "d", episodes=3))
    agent = make_agent(algo, env, demo_ratio=0.25, action_l2=1.0)
    agent.add_demonstrations(demos)
    agent.update(collect(agent, env, steps=8))  # 32 own transitions
    sample = agent._sample()
    assert sample.shape == (32,) and sample[DEMO_KEY].sum() == 8
    own = set(map(tuple, agent.replay[:]["observation"].tolist()))
    shown = set(map(tuple, demos["observation"].tolist()))
    rows = list(map(tuple, sample["observation"].tolist()))
    assert all((r in shown) == d for r, d in zip(rows, sample[DEMO_KEY].tolist(), strict=True))
    assert all(r in own for r, d in zip(rows, sample[DEMO_KEY].tolist(), strict=True) if not d)
    # action_l2's behaviour is the demonstrated action on the demonstrations' rows, else zero
    b = behaviour_action(sample)
    torch.testing.assert_close(b[sample[DEMO_KEY]], sample["action"][sample[DEMO_KEY]])
    assert not b[~sample[DEMO_KEY]].any()
    a = torch.rand(32, 2)
    squared = (a - b).square().mean(-1)
    torch.testing.assert_close(behaviour_loss(a, sample, True), squared.mean())
    torch.testing.assert_close(behaviour_loss(a, sample, False), squared[sample[DEMO_KEY]].mean())
    with pytest.raises(ConfigError, match="demo_ratio"):
        make_agent(algo, env, demo_ratio=1.0).add_demonstrations(demos)
    # with a teacher: its actions on the own rows' states, the demonstrated ones on theirs
    agent.set_teacher(lambda obs: obs[:, 2:] - obs[:, :2])
    sample = agent._sample()
    own, b = ~sample[DEMO_KEY], behaviour_action(sample)
    torch.testing.assert_close(
        b[own], (sample["observation"][:, 2:] - sample["observation"][:, :2])[own]
    )
    torch.testing.assert_close(b[~own], sample["action"][~own])
    with pytest.raises(ConfigError, match="action_l2 > 0"):
        make_agent(algo, env).set_teacher(lambda obs: obs)


@pytest.mark.parametrize("algo", ALGOS)
def test_demonstrations_or_a_teacher_teach_reach_in_a_budget_too_small_without(algo, tmp_path):
    # 1,280 env steps of a policy that starts at the zero action: too few to learn reach from
    # its own data alone; with 40 optimal episodes replayed (half of every sample) and the
    # behaviour term towards their actions, or with the behaviour term towards the optimal
    # policy's actions on its own states (a teacher), the same budget reaches a competent return
    # (DDPG: -47 alone, -13 with demonstrations, -6 with the teacher; SAC: -32, -11, -6).
    demos = demonstrations(record_oracle(tmp_path / "d", episodes=40, seed=3))
    returns = {}
    for with_demos in (False, True, "teacher"):
        env = ReachEnv(num_envs=16)
        agent = make_agent(
            algo,
            env,
            hidden=(64, 64),
            encoder_dim=64,
            batch_size=128,
            buffer_size=20_000,
            warmup_steps=320,
            warmup_uniform=False,
            actor_init=0.003,
            action_l2=1.0,
            utd_ratio=0.5,
            **({"alpha_init": 0.01} if algo == "sac" else {}),
        )
        if with_demos == "teacher":  # kickstarting: the optimal policy's actions on own states
            agent.set_teacher(lambda obs: ((obs[:, 2:] - obs[:, :2]) / SPEED).clamp(-1, 1))
        elif with_demos:
            agent.add_demonstrations(demos)
        returns[with_demos] = learn(agent, 1280)
    assert returns[True] > COMPETENT_RETURN and returns["teacher"] > COMPETENT_RETURN, returns
    assert returns[False] < COMPETENT_RETURN, returns
