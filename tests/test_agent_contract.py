"""The agent contract (`agents.base`), checked on every registered agent by `check_agent`, and
`check_agent` itself catching agents that break it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

import agents
from agents.base import Agent, FineTunable, OfflineAgent, Policy
from agents.testing import AgentCheckError, check_agent


@pytest.mark.parametrize("name", agents.available())
def test_agent_meets_the_contract(name):
    checks = check_agent(name)
    assert "checkpoint" in checks
    assert ("update" in checks) == (agents.registry.factory(name).kind != "none")


def test_kinds_are_the_classes_the_trainer_dispatches_on():
    from agents.decision_transformer import DecisionTransformerAgent
    from agents.i2a_ppo import I2AAgent
    from agents.ppo import PPOAgent

    assert issubclass(DecisionTransformerAgent, FineTunable)
    assert issubclass(DecisionTransformerAgent, OfflineAgent)
    assert not issubclass(PPOAgent, OfflineAgent)
    for cls in (PPOAgent, I2AAgent):
        assert cls.selfplay_defaults == {"init_log_std": -3.0}
    assert agents.registry.factory("sac").selfplay_defaults == {}


# -- check_agent catches broken agents --------------------------------------------------------


class _Fixed(Policy):
    def __init__(self, agent, value):
        self.observation_space, self.action_space = agent.observation_space, agent.action_space
        self.value = value

    def act(self, obs, state=None, *, reward=None, explore=False):
        n = len(next(iter(obs.values()))) if isinstance(obs, dict) else len(obs)
        return np.full((n, *self.action_space.shape), self.value, np.float32), state


class Good(Agent):
    name, description, kind = "test-good", "Acts 0.5.", "none"

    def policy(self):
        return _Fixed(self, 0.5)


def test_a_minimal_agent_passes():
    assert check_agent(Good) == ["fields", "construct", "act", "seed", "state_dict", "checkpoint"]
    assert "test-good" not in agents.available()  # registered for the check only


class OutOfBounds(Good):
    name = "test-out-of-bounds"

    def policy(self):
        return _Fixed(self, 1.5)


class Unseeded(Good):
    name = "test-unseeded"

    def policy(self):
        return _Fixed(self, float(np.random.uniform(-1, 1)))


class Unsafe(Good):
    name = "test-unsafe"

    def state_dict(self):
        return {"rng": np.random.default_rng(0)}


class NoKind(Good):
    name, kind = "test-no-kind", "learning"


@dataclass  # not frozen
class _Config:
    lr: float = 1e-3


class MutableConfig(Good):
    name, config_class = "test-mutable", _Config


class OnPolicyWithoutCollector(Good):
    name, kind = "test-no-collector", "on-policy"


class OfflineByName(Good):
    name, kind = "test-offline-by-name", "offline"


class UnknownTrainingOnly(Good):
    name = "test-unknown-training-only"
    training_only = frozenset({"nowhere/weights."})  # no entry "nowhere" in its state_dict


@pytest.mark.parametrize(
    "cls, check",
    [
        (UnknownTrainingOnly, "checkpoint"),
        (OutOfBounds, "act"),
        (Unseeded, "seed"),
        (Unsafe, "state_dict"),
        (NoKind, "fields"),
        (MutableConfig, "fields"),
        (OnPolicyWithoutCollector, "fields"),
        (OfflineByName, "fields"),
    ],
)
def test_check_agent_names_the_failed_check_and_the_agent(cls, check):
    with pytest.raises(AgentCheckError, match=rf"agent '{cls.name}' fails check '{check}"):
        check_agent(cls)
    assert cls.name not in agents.available()


def test_a_name_taken_by_another_class_fails():
    class Impostor(Good):
        name = "ppo"

    with pytest.raises(AgentCheckError, match="registered to another class"):
        check_agent(Impostor)
