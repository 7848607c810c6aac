"""Shared test setup: one torch thread (CI has 2 cores and tests run side by side), headless GL,
an empty champion zoo (tests that want one build it; tests/test_zoo.py checks the shipped one),
and the device the learning tests train on.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

#: Where the tests marked ``learning`` put their learner: ``ARENA_TEST_DEVICE`` (cpu unless set).
#: `benchmarks/gpu_check.py` runs them with ``cuda`` on a machine that has a GPU.
TEST_DEVICE = os.environ.get("ARENA_TEST_DEVICE", "cpu")


def pytest_configure(config):
    try:
        device = torch.device(TEST_DEVICE)
    except RuntimeError as exc:
        message = f"ARENA_TEST_DEVICE={TEST_DEVICE!r} is no torch device: {exc}"
        raise pytest.UsageError(message) from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise pytest.UsageError(f"ARENA_TEST_DEVICE={TEST_DEVICE!r}, but torch sees no CUDA GPU")


@pytest.fixture
def device() -> str:
    """The learning tests' device (`TEST_DEVICE`)."""
    return TEST_DEVICE


@pytest.fixture(scope="session")
def _empty_zoo_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("empty_zoo")


@pytest.fixture(autouse=True)
def _empty_zoo(_empty_zoo_dir, monkeypatch):
    """Point `arena.zoo` at an empty folder, so that what the package ships (champions that
    `arena tournament` plays by default) does not change what other tests play."""
    monkeypatch.setenv("ARENA_ZOO_DIR", str(_empty_zoo_dir))
