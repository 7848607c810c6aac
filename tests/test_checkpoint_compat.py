"""Checkpoints written by earlier code still load and act the same.

The files under ``tests/data/checkpoints`` were written by ``make_checkpoints.py`` there (one
update on a synthetic batch, then `agents.save`); ``expected_actions.json`` holds each agent's
greedy actions on a fixed observation at save time. A refactor that renames a state_dict entry,
or changes what a loaded agent computes, fails here.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

import agents

DATA = Path(__file__).parent / "data" / "checkpoints"
EXPECTED = json.loads((DATA / "expected_actions.json").read_text())


def _maker():
    spec = importlib.util.spec_from_file_location("make_checkpoints", DATA / "make_checkpoints.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_old_checkpoint_loads_and_acts_as_saved(name):
    maker = _maker()
    agent = agents.load(DATA / f"{name}.pt", device="cpu")
    assert agent.name == name and agent.steps == 8
    actions, _ = agent.policy().act(maker.observation(5, seed=123))
    np.testing.assert_allclose(actions, np.asarray(EXPECTED[name]), rtol=0, atol=1e-6)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_old_checkpoint_state_dict_keys_unchanged(name):
    stored = torch.load(DATA / f"{name}.pt", map_location="cpu", weights_only=True)["state_dict"]
    agent = agents.load(DATA / f"{name}.pt", device="cpu")
    assert set(agent.state_dict()) == set(stored)


def test_a_config_field_added_later_takes_its_legacy_value():
    # sac.pt predates `shared_encoder`: its networks are one encoder per network, so the
    # missing field must mean False there, while a new agent defaults to True.
    stored = torch.load(DATA / "sac.pt", map_location="cpu", weights_only=True)["config"]
    assert "shared_encoder" not in stored
    assert agents.load(DATA / "sac.pt", device="cpu").config.shared_encoder is False
    assert agents.registry.factory("sac").config_class().shared_encoder is True
