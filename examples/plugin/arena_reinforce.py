"""REINFORCE with a learned baseline (Williams 1992; Sutton & Barto, 2nd ed., Sec. 13.4), as an
arena agent plugin: copy this file, rename the agent, change `update`.

Actions are ``tanh(u)`` with ``u ~ N(mu(obs), std)``; the collector stores ``u`` as
``"pre_action"``, and the policy gradient uses ``log N(u)``: tanh does not depend on the weights,
so its Jacobian drops out of ``grad log pi``.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from agents.base import Agent, Policy
from agents.nets import ObsEncoder, mlp, obs_to_torch
from agents.search import Choice, Float


@dataclass(frozen=True)
class ReinforceConfig:
    """Hyper-parameters of `ReinforceAgent`."""

    lr: float = 3e-3  #: Adam learning rate
    gamma: float = 0.99  #: discount factor
    hidden: tuple[int, ...] = (64,)  #: hidden sizes of the policy and value heads
    init_log_std: float = -0.5  #: initial log std of ``u``


class Net(nn.Module):
    """A shared `ObsEncoder` (any dict/vector observation), a mean head and a value head."""

    def __init__(self, observation_space, action_dim: int, config: ReinforceConfig):
        super().__init__()
        self.encoder = ObsEncoder(observation_space, hidden=64)
        self.mean = mlp(64, action_dim, config.hidden)
        self.value = mlp(64, 1, config.hidden)
        self.log_std = nn.Parameter(torch.full((action_dim,), config.init_log_std))


class Actor(TensorDictModuleBase):
    """Reads ``"observation"``, writes ``"action"`` and ``"pre_action"`` (``u``)."""

    def __init__(self, net: Net, explore: bool):
        super().__init__()
        self.net, self.explore = net, explore
        self.in_keys, self.out_keys = ["observation"], ["action", "pre_action"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        mu = self.net.mean(self.net.encoder(td["observation"]))  # (*B, A)
        u = mu + self.net.log_std.exp() * torch.randn_like(mu) if self.explore else mu
        return td.set("pre_action", u).set("action", torch.tanh(u))


class ReinforcePolicy(Policy):
    def __init__(self, agent: ReinforceAgent):
        self.observation_space, self.action_space = agent.observation_space, agent.action_space
        self.agent = agent

    @torch.no_grad()
    def act(self, obs, state=None, *, reward=None, explore=False):
        x = obs_to_torch(obs, self.agent.device)
        td = self.agent.collector_policy(explore)(TensorDict(observation=x, batch_size=x.shape[:1]))
        return td["action"].cpu().numpy().astype(np.float32), state


class ReinforceAgent(Agent):
    """REINFORCE with a state-value baseline: one gradient step per collected rollout."""

    name = "reinforce"
    description = "REINFORCE with a learned baseline (the example plugin)."
    kind = "on-policy"
    config_class = ReinforceConfig
    # As PPO's: wide exploration noise on position servos knocks a swordfighter over.
    selfplay_defaults = MappingProxyType({"init_log_std": -3.0})
    # What `arena tune reinforce` searches: ranges over the config's fields (plain data).
    search_space = MappingProxyType(
        {
            "lr": Float(1e-4, 1e-2, log=True),
            "gamma": Choice((0.9, 0.95, 0.99)),
            "hidden": Choice(((64,), (64, 64))),
        }
    )

    def __init__(self, observation_space, action_space, config=None, *, device="auto", seed=0):
        super().__init__(observation_space, action_space, config, device=device, seed=seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            net = Net(observation_space, int(np.prod(action_space.shape)), self.config)
        self.net = net.to(self.device)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=self.config.lr)

    def policy(self) -> Policy:
        return ReinforcePolicy(self)

    def collector_policy(self, explore: bool = True) -> Actor:
        return Actor(self.net, explore)

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """One step on a ``[N, T]`` rollout: returns-to-go within each episode, bootstrapped with
        V(s') where time ran out or the rollout cut the episode (never on termination)."""
        batch, gamma = batch.to(self.device), self.config.gamma
        obs = batch["observation"]
        reward, done = batch["next", "reward"][..., 0], batch["next", "done"][..., 0]  # (N, T)
        alive = 1.0 - batch["next", "terminated"][..., 0].float()  # (N, T)
        features = self.net.encoder(obs)  # (N, T, F)
        value = self.net.value(features)[..., 0]  # (N, T)
        with torch.no_grad():
            next_value = self.net.value(self.net.encoder(batch["next", "observation"]))[..., 0]
            g, returns = next_value[:, -1], torch.zeros_like(reward)
            for t in reversed(range(reward.shape[1])):
                g = torch.where(done[:, t], next_value[:, t], g)  # an episode ends at t
                g = returns[:, t] = reward[:, t] + gamma * alive[:, t] * g
            advantage = returns - value
            advantage = (advantage - advantage.mean()) / (advantage.std() + 1e-8)
        mu = self.net.mean(features)  # (N, T, A)
        dist = torch.distributions.Normal(mu, self.net.log_std.exp())
        log_pi = dist.log_prob(batch["pre_action"]).sum(-1)  # (N, T)
        actor_loss = -(log_pi * advantage).mean()
        critic_loss = 0.5 * (value - returns).square().mean()
        self.optimizer.zero_grad(set_to_none=True)
        (actor_loss + critic_loss).backward()
        self.optimizer.step()
        self.net.encoder.update_normalizer(obs)  # after the step: one normalisation per rollout
        return {"loss/actor": actor_loss.item(), "loss/critic": critic_loss.item()}

    def state_dict(self) -> dict:
        return {"net": self.net.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
