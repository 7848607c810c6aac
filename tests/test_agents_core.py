"""Core agent plumbing: registry and plugins, ObsEncoder, ReachEnv, checkpoints."""

from __future__ import annotations

import pickle
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

import agents
from agents import base, registry
from agents.checkpoint import CheckpointError, load, save
from agents.nets import ObsEncoder, obs_to_torch
from agents.ppo import PPOConfig
from agents.spaces import space_from_dict, space_to_dict
from agents.toy import (
    COMPETENT_PROGRESS,
    COMPETENT_RETURN,
    ReachEnv,
    blind_return,
    oracle_return,
    random_return,
)

BOX = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
ACT = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
DICT = gym.spaces.Dict(
    vision=gym.spaces.Box(0, 255, (10, 10, 3), np.uint8),
    proprio=gym.spaces.Box(-np.inf, np.inf, (5,), np.float32),
)
SMALL_PPO = PPOConfig(hidden=(16,), encoder_dim=16, epochs=1, minibatch_size=64)


# -- registry ---------------------------------------------------------------------------------


def test_builtin_agents_are_registered():
    names = agents.available()
    assert {"random", "still", "ppo"} <= set(names)
    assert agents.describe()["ppo"]
    with pytest.raises(KeyError, match="unknown agent"):
        agents.make("no-such-agent", BOX, ACT)


class _FakeEntryPoint:
    def __init__(self, name, obj=None, error=None):
        self.name, self.value, self._obj, self._error = name, f"fake:{name}", obj, error

    def load(self):
        if self._error:
            raise self._error
        return self._obj


@pytest.fixture
def fresh_registry():
    """Entry points read again at the start and at the end (they are cached per process)."""
    registry.reload()
    yield registry
    registry.reload()


def test_entry_point_plugins_are_discovered(monkeypatch, caplog, fresh_registry):
    class PluginAgent(base.Agent):
        """A plugin agent from another package."""

        name, kind = "plugin", "none"

        def policy(self):
            raise NotImplementedError

    calls = []

    def fake_entry_points(group):
        assert group == registry.ENTRY_POINT_GROUP
        calls.append(group)
        return [
            _FakeEntryPoint("plugin", PluginAgent),
            _FakeEntryPoint("broken", error=ImportError("missing dependency")),
            _FakeEntryPoint("ppo", PluginAgent),  # a built-in's name: ignored
        ]

    monkeypatch.setattr(registry, "entry_points", fake_entry_points)
    names = agents.available()
    assert "plugin" in names and "ppo" in names and "broken" not in names
    assert "broken" in caplog.text  # a broken plugin is logged, not fatal
    assert agents.describe()["plugin"] == "A plugin agent from another package."
    assert isinstance(agents.make("plugin", BOX, ACT), PluginAgent)
    assert registry.factory("ppo").__name__ == "PPOAgent"
    assert calls == [registry.ENTRY_POINT_GROUP]  # read once, however often it is asked


def test_register_reads_the_class_fields_and_refuses_taken_names():
    @agents.register
    class Mine(base.Agent):
        name, description, kind = "test-mine", "Mine.", "none"

        def policy(self):
            raise NotImplementedError

    try:
        assert "test-mine" in agents.available() and agents.describe()["test-mine"] == "Mine."
        assert agents.register(Mine) is Mine  # registering the same class again is harmless
        other = type("Other", (Mine,), {})
        with pytest.raises(ValueError, match="already registered"):
            agents.register(other)
        with pytest.raises(ValueError, match="built-in"):
            agents.register(type("P", (Mine,), {"name": "ppo"}))
    finally:
        registry.unregister("test-mine")
    assert "test-mine" not in agents.available()


def test_unknown_agent_is_a_key_error_and_an_arena_error_listing_names():
    from agents.errors import ArenaError

    with pytest.raises(registry.UnknownAgentError) as info:
        registry.factory("no-such-agent")
    assert isinstance(info.value, KeyError) and isinstance(info.value, ArenaError)
    assert str(info.value).startswith("unknown agent 'no-such-agent'; available: ddpg, dt")


def test_importing_agents_imports_no_algorithm():
    import subprocess
    import sys

    code = (
        "import sys, agents; agents.available(); "
        "print(sorted(m for m in sys.modules if m.startswith('agents.')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    for module in ("agents.ppo", "agents.sac", "agents.ddpg", "agents.decision_transformer"):
        assert module not in out, out


# -- ObsEncoder -------------------------------------------------------------------------------


@pytest.mark.parametrize("batch", [(), (3,), (2, 5)])
def test_obs_encoder_box_any_batch_dims(batch):
    enc = ObsEncoder(BOX, hidden=32)
    assert enc(torch.randn(*batch, 4)).shape == (*batch, 32)
    assert enc.out_dim == 32


@pytest.mark.parametrize("batch", [(), (3,), (2, 5)])
def test_obs_encoder_dict_with_image_any_batch_dims(batch):
    enc = ObsEncoder(DICT, hidden=32)
    obs = TensorDict(
        vision=torch.randint(0, 256, (*batch, 10, 10, 3), dtype=torch.uint8),
        proprio=torch.randn(*batch, 5),
        batch_size=batch,
    )
    assert enc(obs).shape == (*batch, 32)
    assert "vision" in enc.cnns and "proprio" in enc.norms


def test_obs_encoder_cnn_works_on_larger_images():
    space = gym.spaces.Dict(vision=gym.spaces.Box(0, 255, (32, 24, 3), np.uint8))
    enc = ObsEncoder(space, hidden=8)
    obs = TensorDict(vision=torch.zeros(2, 32, 24, 3, dtype=torch.uint8), batch_size=[2])
    assert enc(obs).shape == (2, 8)


def test_normalizer_updates_only_explicitly_and_is_saved():
    enc = ObsEncoder(BOX, hidden=8)
    x = torch.randn(1000, 4) * 3 + 5
    enc.train()
    enc(x)
    assert torch.all(enc.norms["observation"].mean == 0)  # forward never updates
    enc.update_normalizer(x.reshape(10, 100, 4))
    stats = enc.norms["observation"]
    torch.testing.assert_close(stats.mean.float(), x.mean(0), atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(stats.var.float(), x.var(0, unbiased=False), atol=1e-3, rtol=1e-3)
    clone = ObsEncoder(BOX, hidden=8)
    clone.load_state_dict(enc.state_dict())
    torch.testing.assert_close(clone(x), enc(x))


def test_obs_to_torch_batches_numpy():
    t = obs_to_torch(np.zeros((3, 4), np.float32), "cpu")
    assert isinstance(t, torch.Tensor) and t.shape == (3, 4)
    obs = {"vision": np.zeros((3, 10, 10, 3), np.uint8), "proprio": np.zeros((3, 5), np.float32)}
    td = obs_to_torch(obs, "cpu")
    assert td.batch_size == (3,) and td["vision"].dtype == torch.uint8


# -- ReachEnv ---------------------------------------------------------------------------------


@pytest.mark.parametrize("image", [False, True])
def test_reach_env_specs(image):
    env = ReachEnv(num_envs=4, image=image)
    check_env_specs(env, seed=0)
    td = env.reset()
    assert env.observation_space.contains(
        {k: v[0].numpy() for k, v in td["observation"].items()}
        if image
        else td["observation"][0].numpy()
    )


def test_reach_env_image_shows_target_only_in_image():
    env = ReachEnv(num_envs=8, image=True)
    obs = env.reset()["observation"]
    assert obs["proprio"].shape == (8, 2)  # position only, no target
    red = obs["vision"][..., 0]
    assert torch.all((red == 255).flatten(1).sum(-1) == 1)  # exactly one target pixel per env


def test_reach_env_returns_separate_random_blind_and_oracle():
    random_r, blind_r, oracle_r = (
        f(episodes=256, num_envs=64) for f in (random_return, blind_return, oracle_return)
    )
    assert random_r < blind_r < COMPETENT_RETURN - 10 < oracle_r - 10
    assert -56 < random_r < -48
    kw = {"episodes": 256, "num_envs": 64, "reward": "progress"}
    assert random_return(**kw) < blind_return(**kw) < COMPETENT_PROGRESS - 0.2
    assert oracle_return(**kw) > COMPETENT_PROGRESS + 0.2


def test_reach_env_truncates_and_terminates():
    env = ReachEnv(num_envs=16, horizon=20, radius=0.0)  # radius 0: it cannot terminate
    td = env.rollout(20, policy=None, break_when_any_done=False)  # random actions
    assert td["next", "truncated"][:, -1].all() and not td["next", "truncated"][:, :-1].any()
    assert not td["next", "terminated"].any()
    env = ReachEnv(num_envs=16, horizon=20)
    step = env.rand_step(env.reset())
    env.pos.copy_(env.target)  # standing on the target: the next step terminates
    step = env.step(step.set("action", torch.zeros(16, 2)))
    assert step["next", "terminated"].all() and not step["next", "truncated"].any()


# -- checkpoints ------------------------------------------------------------------------------


def _obs(space, n=5, seed=0):
    rng = np.random.default_rng(seed)
    if isinstance(space, gym.spaces.Dict):
        return {
            "vision": rng.integers(0, 256, (n, 10, 10, 3), dtype=np.uint8),
            "proprio": rng.normal(size=(n, 5)).astype(np.float32),
        }
    return rng.uniform(-1, 1, (n, 4)).astype(np.float32)


def test_space_round_trip():
    for space in (BOX, DICT):
        back = space_from_dict(space_to_dict(space))
        assert back == space and list(getattr(back, "spaces", {})) == list(
            getattr(space, "spaces", {})
        )


@pytest.mark.parametrize("space", [BOX, DICT], ids=["box", "dict"])
def test_checkpoint_round_trip_gives_identical_actions(tmp_path, space):
    agent = agents.make("ppo", space, ACT, config=SMALL_PPO, device="cpu", seed=3)
    agent.steps = 1234
    # Non-trivial normaliser statistics must travel too.
    obs = _obs(space, n=64)
    for enc in agent._encoders():
        enc.update_normalizer(obs_to_torch(obs))
    path = save(agent, tmp_path / "ppo.pt", trainer="test")
    assert [p.name for p in tmp_path.iterdir()] == ["ppo.pt"]  # no temp file left behind
    loaded = agents.load(path, observation_space=space, action_space=ACT, device="cpu")
    assert type(loaded) is type(agent) and loaded.config == agent.config and loaded.steps == 1234
    a, _ = agent.policy().act(_obs(space))
    b, _ = loaded.policy().act(_obs(space))
    np.testing.assert_array_equal(a, b)


@pytest.fixture
def valid_file(tmp_path) -> Path:
    return save(agents.make("ppo", BOX, ACT, config=SMALL_PPO, device="cpu"), tmp_path / "ok.pt")


def test_truncated_file_raises_checkpoint_error(tmp_path, valid_file):
    bad = tmp_path / "truncated.pt"
    bad.write_bytes(valid_file.read_bytes()[: valid_file.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="truncated.pt"):
        load(bad)


def test_corrupted_file_raises_checkpoint_error(tmp_path):
    bad = tmp_path / "garbage.pt"
    bad.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(CheckpointError, match="garbage.pt"):
        load(bad)


def test_foreign_files_raise_checkpoint_error(tmp_path):
    other = tmp_path / "other.pt"
    torch.save({"model": torch.zeros(3)}, other)
    with pytest.raises(CheckpointError, match="other.pt.*format tag"):
        load(other)
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    with pytest.raises(CheckpointError, match="notes.txt"):
        load(text)


class _Evil:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


@pytest.mark.parametrize("container", ["pickle", "torch"])
def test_malicious_file_does_not_run_code(tmp_path, container):
    marker = tmp_path / "pwned"
    bad = tmp_path / "evil.pt"
    payload = {"format": "arena-checkpoint", "version": 1, "state_dict": _Evil(marker)}
    if container == "pickle":
        bad.write_bytes(pickle.dumps(payload, protocol=2))
    else:
        torch.save(payload, bad)
    assert not marker.exists()
    with pytest.raises(CheckpointError, match="evil.pt"):
        load(bad)
    assert not marker.exists()


def test_space_mismatch_names_both_spaces(valid_file):
    other = gym.spaces.Box(-1.0, 1.0, (7,), np.float32)
    with pytest.raises(CheckpointError) as info:
        load(valid_file, observation_space=other)
    msg = str(info.value)
    assert "ok.pt" in msg and "(4,)" in msg and "(7,)" in msg
    with pytest.raises(CheckpointError, match=r"action space.*\(2,\).*\(3,\)"):
        load(valid_file, action_space=gym.spaces.Box(-1.0, 1.0, (3,), np.float32))


# -- play-only checkpoints --------------------------------------------------------------------

#: What each built-in agent's play-only checkpoint leaves out (a new agent adds its line).
LEFT_OUT = {
    "random": [],
    "still": [],
    "ppo": ["optimizer"],
    "i2a-ppo": ["model_optimizer", "optimizer"],
    "ddpg": [
        "actor_optim",
        "critic_optim",
        "frames_stored",
        "loss_module/target_actor_network_params.",
        "loss_module/target_value_network_params.",
        "loss_module/value_network_params.",
        "owed_updates",
        "replay_rng",
    ],
    "sac": [
        "actor_optim",
        "alpha_optim",
        "critic_optim",
        "frames_stored",
        "loss_module/critic.",
        "loss_module/critic_target.",
        "owed_updates",
        "replay_rng",
    ],
    "dt": ["optimizer", "sample_gen", "scheduler"],
}
#: Config fields shrunk for a quick training, where the agent's config has them.
TINY = {
    "hidden": (16,),
    "encoder_dim": 16,
    "epochs": 1,
    "minibatch_size": 32,
    "model_epochs": 1,
    "model_minibatch_size": 32,
    "batch_size": 16,
    "buffer_size": 512,
    "warmup_steps": 32,
    "utd_ratio": 0.25,
    "context_len": 3,
    "embed_dim": 16,
    "n_layer": 1,
    "max_timestep": 32,
}


def _trained(name: str, tmp_path: Path) -> base.Agent:
    """A small `name` agent that took a few gradient steps on ReachEnv (or on a dataset of
    random ReachEnv-shaped episodes), so that its optimisers hold state."""
    from dataclasses import fields, replace

    from agents.datasets import TrajectoryDataset, TrajectoryWriter
    from agents.training import train
    from matches.archive import Episode

    cls = registry.factory(name)
    env = ReachEnv(num_envs=4, seed=0, horizon=10)
    config = None
    if cls.config_class is not None:
        config = cls.config_class()
        names = {f.name for f in fields(config)}
        config = replace(config, **{k: v for k, v in TINY.items() if k in names})
    agent = agents.make(
        name, env.observation_space, env.action_space, config=config, device="cpu", seed=3
    )
    if cls.kind in ("on-policy", "off-policy"):
        train(agent, env, 128, 64, seed=0)
    elif cls.kind == "offline":
        rng = np.random.default_rng(0)
        episodes = [
            Episode(
                rng.uniform(-1, 1, (n, 4)).astype(np.float32),
                rng.uniform(-1, 1, (n, 2)).astype(np.float32),
                rng.normal(size=n).astype(np.float32),
                terminated=True,
                truncated=False,
            )
            for n in (4, 7, 9)
        ]
        with TrajectoryWriter(tmp_path / "data", env.observation_space, env.action_space) as w:
            w.add_episodes(episodes)
        agent.fit(TrajectoryDataset(tmp_path / "data"), steps=3, batch_size=4)
    return agent


def _play(agent: base.Agent, obs: np.ndarray, explore: bool) -> list[np.ndarray]:
    """Four steps' actions on `obs` (torch seeded per step; rewards handed back)."""
    policy, out = agent.policy(), []
    state = policy.initial_state(len(obs))
    for step in range(4):
        reward = None if step == 0 else np.full(len(obs), 0.25, np.float32)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(step)
            actions, state = policy.act(obs, state, reward=reward, explore=explore)
        out.append(actions)
    return out


@pytest.fixture(params=sorted(agents.available()))
def full_and_play(request, tmp_path) -> tuple[str, Path, Path]:
    """(name, its full checkpoint, its play-only export) of a trained small agent."""
    name = request.param
    assert name in LEFT_OUT, f"pin what a play-only {name!r} checkpoint leaves out in LEFT_OUT"
    agent = _trained(name, tmp_path)
    full = save(agent, tmp_path / "full.pt", role="test")
    play = agents.checkpoint.export_play_only(full, tmp_path / "play.pt")
    return name, full, play


def test_a_play_only_export_acts_as_the_full_checkpoint(full_and_play):
    name, full, play = full_and_play
    stored, meta = torch.load(play, weights_only=True), agents.checkpoint.read(full)
    assert stored["play_only"] is True and stored["left_out"] == LEFT_OUT[name]
    assert set(stored["state_dict"]) == set(meta["state_dict"]) - set(LEFT_OUT[name])
    assert meta["play_only"] is False and meta["left_out"] == []
    assert {k: stored[k] for k in ("config", "steps", "extra")} == {
        k: meta[k] for k in ("config", "steps", "extra")
    }
    if LEFT_OUT[name]:
        assert play.stat().st_size < full.stat().st_size
    for part in LEFT_OUT[name]:  # ENTRY/PREFIX: those tensors of the entry, not the entry
        entry, sep, prefix = part.partition("/")
        if sep:
            kept = stored["state_dict"][entry]
            assert kept and not any(k.startswith(prefix) for k in kept), (entry, prefix)
    a, b = load(full, device="cpu"), load(play, device="cpu")
    assert a.steps == b.steps and (a.steps > 0 or a.kind == "none")
    obs = np.random.default_rng(5).uniform(-1, 1, (6, 4)).astype(np.float32)
    for explore in (False, True):
        for x, y in zip(_play(a, obs, explore), _play(b, obs, explore), strict=True):
            np.testing.assert_array_equal(x, y)
    again = agents.checkpoint.export_play_only(play, play)  # in place: still the same file
    assert torch.load(again, weights_only=True)["left_out"] == LEFT_OUT[name]


def test_resuming_from_a_play_only_export_is_refused(full_and_play):
    _, full, play = full_and_play
    assert load(full, device="cpu", resume=True).steps == load(full, device="cpu").steps
    with pytest.raises(CheckpointError, match="play.pt is a play-only export.*cannot resume"):
        load(play, device="cpu", resume=True)


def _drop_a_weight(state: dict) -> str:
    """Delete one tensor from the first entry that holds tensors; return its entry's name."""
    for key, part in state.items():
        if not isinstance(part, dict):
            continue
        tensors = [k for k, v in part.items() if torch.is_tensor(v)]
        if tensors:
            del part[tensors[0]]
            return key
    raise AssertionError("no weights to drop")


def test_a_play_only_file_missing_a_weight_is_a_checkpoint_error(full_and_play, tmp_path):
    name, _, play = full_and_play
    payload = torch.load(play, weights_only=True)
    if not payload["state_dict"]:
        assert registry.factory(name).kind == "none"  # a baseline has no weights to lose
        return
    entry = next(iter(payload["state_dict"]))
    for what, change, says in (
        ("part", lambda s: s.pop(entry), re.escape(f"missing ['{entry}']")),
        # torch's strict loading says "Missing key(s)"; a lenient part (DDPG's loss) is ours
        ("tensor", _drop_a_weight, "Missing key|missing tensors"),
    ):
        broken = torch.load(play, weights_only=True)
        change(broken["state_dict"])
        torch.save(broken, tmp_path / f"no-{what}.pt")
        with pytest.raises(CheckpointError, match=f"no-{what}.pt") as info:
            load(tmp_path / f"no-{what}.pt", device="cpu")
        assert re.search(says, str(info.value)), info.value
    # nor may a play-only file say that it left a weight out on purpose
    claims = torch.load(play, weights_only=True)
    claims["state_dict"].pop(entry)
    claims["left_out"] = sorted([*claims["left_out"], entry])
    torch.save(claims, tmp_path / "claims.pt")
    with pytest.raises(CheckpointError, match=f"leaving out \\['{entry}'\\], which are not"):
        load(tmp_path / "claims.pt", device="cpu")


def test_a_plugin_that_declares_nothing_loses_only_its_optimiser_states(tmp_path):
    class Plugin(base.Agent):
        name, description, kind = "test-plugin", "A linear policy with Adam.", "none"

        def __init__(self, observation_space, action_space, config=None, *, device="auto", seed=0):
            super().__init__(observation_space, action_space, config, device=device, seed=seed)
            torch.manual_seed(seed)
            self.net = torch.nn.Linear(4, 2)
            self.optim = torch.optim.Adam(self.net.parameters())
            self.rng = torch.Generator().manual_seed(seed)

        def policy(self):
            raise NotImplementedError("not played here")

        def state_dict(self):
            return {
                "net": self.net.state_dict(),
                "optim": self.optim.state_dict(),
                "rng": self.rng.get_state(),
            }

        def load_state_dict(self, state):
            self.net.load_state_dict(state["net"])
            self.optim.load_state_dict(state["optim"])
            self.rng.set_state(state["rng"])

    registry.register(Plugin)
    try:
        agent = Plugin(BOX, ACT)
        agent.net(torch.ones(3, 4)).sum().backward()
        agent.optim.step()  # Adam's moments now hold state
        path = save(agent, tmp_path / "plugin.pt", play_only=True)
        stored = torch.load(path, weights_only=True)
        assert stored["left_out"] == ["optim"] and set(stored["state_dict"]) == {"net", "rng"}
        loaded = load(path)
        for a, b in zip(agent.net.parameters(), loaded.net.parameters(), strict=True):
            assert torch.equal(a, b)
    finally:
        registry.unregister(Plugin.name)


def test_collector_devices_keep_the_envs_on_the_cpu_and_a_gpu_learner_acting_on_its_own():
    from agents.training import collector_devices

    cpu, gpu = torch.device("cpu"), torch.device("cuda", 0)
    assert collector_devices(cpu, remote=False) == collector_devices(cpu, remote=True) == {}
    here = {"policy_device": gpu, "env_device": cpu, "storing_device": cpu}
    assert collector_devices(gpu, remote=False) == here
    # collector processes act with CPU copies, which update_policy_weights_ refreshes
    assert collector_devices(gpu, remote=True) == {**here, "policy_device": cpu}
