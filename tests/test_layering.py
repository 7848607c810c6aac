"""The package layering (see the README's Layout), held with `ast`.

    arena.cli -> everything below
    arena.tuning -> arena.training and what it may import (the search runs trainers)
    arena.training -> arena.env, arena.zoo, agents, matches, leaderboard
    arena.zoo -> arena.env, agents (the champion zoo: manifest and package data)
    matches -> agents, leaderboard
    arena.env, agents, leaderboard -> none of ours (leaderboard: no torch or MuJoCo either)

`arena/swordfight_v0.py` is the env's entry point (``from arena import swordfight_v0``) and may
import `arena.env` alone; `arena/__init__.py` imports nothing.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ALLOWED = {
    "arena.env": set(),
    "agents": set(),
    "leaderboard": set(),
    "matches": {"agents", "leaderboard"},
    "arena.zoo": {"arena.env", "agents"},
    "arena.training": {"arena.env", "arena.zoo", "agents", "matches", "leaderboard"},
    "arena.tuning": {
        "arena.training",
        "arena.env",
        "arena.zoo",
        "agents",
        "matches",
        "leaderboard",
    },
    "arena.cli": {
        "arena.env",
        "arena.training",
        "arena.tuning",
        "arena.zoo",
        "agents",
        "matches",
        "leaderboard",
    },
    "arena.swordfight_v0": {"arena.env"},
    "arena": set(),  # arena/__init__.py
}
FORBIDDEN_THIRD_PARTY = {"leaderboard": {"torch", "mujoco", "torchrl", "tensordict"}}


def layer_of(module: str) -> str | None:
    """The layer a dotted module name belongs to (``arena.env.core`` -> ``arena.env``), None if
    it is not ours."""
    parts = module.split(".")
    if parts[0] == "arena":
        return ".".join(parts[:2])
    return parts[0] if parts[0] in ALLOWED else None


def imports_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            if node.module == "arena":  # `from arena import swordfight_v0`
                names |= {f"arena.{alias.name}" for alias in node.names}
    return names


def files_of(layer: str) -> list[Path]:
    path = ROOT.joinpath(*layer.split("."))
    if path.with_suffix(".py").is_file():
        return [path.with_suffix(".py")]
    if layer == "arena":
        return [path / "__init__.py"]
    return sorted(path.rglob("*.py"))


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_layer_imports_follow_the_arrows(layer):
    files = files_of(layer)
    assert files, f"layer {layer} has no files"
    for path in files:
        imported = imports_of(path)
        ours = {layer_of(m) for m in imported} - {None, layer}
        bad = ours - ALLOWED[layer]
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}, against the layering"
        banned = {m.split(".")[0] for m in imported} & FORBIDDEN_THIRD_PARTY.get(layer, set())
        assert not banned, f"{path.relative_to(ROOT)} imports {sorted(banned)}"


def test_every_arena_module_is_in_a_layer():
    for path in sorted((ROOT / "arena").rglob("*.py")):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        assert layer_of(module) in ALLOWED, f"{module} belongs to no layer"
