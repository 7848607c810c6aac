"""Gymnasium spaces as plain data (JSON-able: lists, numbers, strings), for checkpoints and
datasets. Supports `Box` and `Dict` of `Box`; a uniform bound is stored as one number (an image
Box would otherwise store H*W*C of them), and a `Dict` keeps its key order."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np


def _bound(x: np.ndarray) -> Any:
    flat = x.reshape(-1)
    if flat.size and np.all(flat == flat[0]):
        return flat[0].item()
    return x.tolist()


def space_to_dict(space: gym.Space) -> dict[str, Any]:
    """A `Box` or `Dict` of `Box` as plain data."""
    if isinstance(space, gym.spaces.Box):
        return {
            "type": "Box",
            "shape": list(space.shape),
            "dtype": np.dtype(space.dtype).name,
            "low": _bound(np.asarray(space.low)),
            "high": _bound(np.asarray(space.high)),
        }
    if isinstance(space, gym.spaces.Dict):
        return {"type": "Dict", "spaces": {k: space_to_dict(s) for k, s in space.spaces.items()}}
    raise TypeError(f"only Box and Dict-of-Box spaces are supported, got {space}")


def space_from_dict(d: Mapping[str, Any]) -> gym.Space:
    """Inverse of `space_to_dict`."""
    if d["type"] == "Box":
        dtype = np.dtype(d["dtype"])
        shape = tuple(d["shape"])
        low = np.broadcast_to(np.asarray(d["low"], dtype=dtype), shape)
        high = np.broadcast_to(np.asarray(d["high"], dtype=dtype), shape)
        return gym.spaces.Box(low=low, high=high, shape=shape, dtype=dtype)
    if d["type"] == "Dict":
        # A list of pairs keeps the stored key order (a plain dict would be sorted by gymnasium).
        return gym.spaces.Dict([(k, space_from_dict(s)) for k, s in d["spaces"].items()])
    raise ValueError(f"unknown space type {d['type']!r}")
