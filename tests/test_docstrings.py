"""What docstrings state as fact matches the code they describe."""

from __future__ import annotations

from arena.env import torchrl_env
from arena.env.core import TERMS


def test_the_torchrl_face_names_every_reward_term():
    line = next(x for x in torchrl_env.__doc__.splitlines() if "reward_terms" in x)
    assert f"(N, {len(TERMS)})" in line and ", ".join(TERMS) in line, line
