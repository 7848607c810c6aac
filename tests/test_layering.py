"""The package layering of DESIGN.md, held with `ast`:

arena -> agents, matches, leaderboard;  matches -> agents, leaderboard;  agents -> (none of ours);
leaderboard -> (none of ours, and no torch or mujoco).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = {"arena", "agents", "matches", "leaderboard"}
ALLOWED = {
    "arena": {"arena", "agents", "matches", "leaderboard"},
    "matches": {"matches", "agents", "leaderboard"},
    "agents": {"agents"},
    "leaderboard": {"leaderboard"},
}
FORBIDDEN_THIRD_PARTY = {"leaderboard": {"torch", "mujoco", "torchrl", "tensordict"}}


def imported_top_levels(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_follow_the_layers(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"package {package} has no files"
    for path in files:
        imported = imported_top_levels(path)
        bad = (imported & OURS) - ALLOWED[package]
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}, against the layering"
        banned = imported & FORBIDDEN_THIRD_PARTY.get(package, set())
        assert not banned, f"{path.relative_to(ROOT)} imports {sorted(banned)}"
