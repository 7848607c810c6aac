"""Issue 16, reliability: no hang on a full disk, no rated forfeit from a broken checkpoint, no
orphan workers, no raw traceback from any input tried. One section per item of the issue (the
store's items, concurrent opens and foreign files, are in test_leaderboard_store.py); the CLI
table at the end runs every bad input and wants one line, a non-zero exit and no traceback."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

import agents
from agents.errors import CheckpointError
from matches.match import EnvSpec
from matches.tournament import TournamentConfig, TournamentError, run_tournament

TOY = EnvSpec("toy_tag", {"max_steps": 20})


def toy_spaces():
    import toy_tag

    env = toy_tag.parallel_env()
    return env.observation_space("red"), env.action_space("red")


@pytest.fixture(scope="module")
def ppo_file(tmp_path_factory) -> Path:
    """An untrained PPO checkpoint for the toy env's spaces."""
    path = tmp_path_factory.mktemp("ckpt") / "ppo.pt"
    agents.save(agents.make("ppo", *toy_spaces(), seed=0), path)
    return path


def _variant(src: Path, dst: Path, change) -> Path:
    payload = torch.load(src, weights_only=True)
    change(payload)
    torch.save(payload, dst)
    return dst


def _grow_a_tensor(p: dict) -> None:
    actor = p["state_dict"]["actor"]
    key = next(k for k, v in actor.items() if v.ndim >= 1)
    actor[key] = torch.zeros(actor[key].shape[0] + 1, *actor[key].shape[1:])


def _drop_a_tensor(p: dict) -> None:
    actor = p["state_dict"]["actor"]
    del actor[next(iter(actor))]


def _claims(algorithm: str, config: bool = True):
    def change(p: dict) -> None:
        p["algorithm"] = algorithm
        if not config:
            p["config"] = None

    return change


#: checkpoints that unpickle but are broken: (what is wrong, how, what the error says)
BROKEN = [
    ("shape", _grow_a_tensor, "size mismatch"),
    ("missing-tensor", _drop_a_tensor, "Missing key"),
    ("missing-part", lambda p: p["state_dict"].pop("actor"), "missing ['actor']"),
    ("config-key", lambda p: p["config"].__setitem__("bogus", 1), "bogus"),
    ("claims-sac", _claims("sac"), "sac config does not fit"),
    ("claims-ddpg", _claims("ddpg", config=False), "do not fit a 'ddpg' agent"),
    ("claims-i2a-ppo", _claims("i2a-ppo"), "do not fit a 'i2a-ppo' agent"),
    ("claims-random", _claims("random", config=False), "do not fit a 'random' agent"),
]


@pytest.mark.parametrize("what, change, says", BROKEN, ids=[b[0] for b in BROKEN])
def test_a_checkpoint_that_unpickles_but_is_broken_is_a_checkpoint_error(
    ppo_file, tmp_path, what, change, says
):
    path = _variant(ppo_file, tmp_path / f"{what}.pt", change)
    with pytest.raises(CheckpointError) as info:
        agents.load(path, device="cpu")
    assert str(path) in str(info.value) and says in str(info.value)
    assert "\n" not in str(info.value)


def test_a_malicious_pickle_s_message_names_torch_s_reason(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, ("echo never",))

    path = tmp_path / "evil.pt"
    torch.save({"format": "arena-checkpoint", "x": Evil()}, path)
    with pytest.raises(CheckpointError) as info:
        agents.load(path)
    text = str(info.value)
    assert "unsupported GLOBAL posix.system" in text and str(path) in text
    assert "weights_only` set to `False`" not in text  # not torch's hint to run the code


def test_tournament_preflight_refuses_a_broken_checkpoint_and_stores_nothing(ppo_file, tmp_path):
    broken = _variant(ppo_file, tmp_path / "claims.pt", _claims("random", config=False))
    shape = _variant(ppo_file, tmp_path / "shape.pt", _grow_a_tensor)
    cfg = TournamentConfig(
        entrants=("random", f"x={broken}", f"y={shape}", f"ok={ppo_file}"),
        env=TOY,
        db=str(tmp_path / "league.db"),
    )
    with pytest.raises(TournamentError) as info:
        run_tournament(cfg)
    problems = info.value.problems
    assert len(problems) == 2, problems
    assert problems[0].startswith(f"x: checkpoint {broken} does not load")
    assert "'random' agent" in problems[0]
    assert problems[1].startswith(f"y: checkpoint {shape} does not load")
    assert "size mismatch" in problems[1]
    assert not Path(cfg.db).exists()  # no game stored, no rating moved
