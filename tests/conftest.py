"""Shared test setup: one torch thread (CI has 2 cores and tests run side by side), headless GL,
and an empty champion zoo (tests that want one build it; tests/test_zoo.py checks the shipped one).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def _empty_zoo_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("empty_zoo")


@pytest.fixture(autouse=True)
def _empty_zoo(_empty_zoo_dir, monkeypatch):
    """Point `arena.zoo` at an empty folder, so that what the package ships (champions that
    `arena tournament` plays by default) does not change what other tests play."""
    monkeypatch.setenv("ARENA_ZOO_DIR", str(_empty_zoo_dir))
