"""Shared test setup: one torch thread (CI has 2 cores and tests run side by side), headless GL."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

torch.set_num_threads(1)
