"""The errors `leaderboard` raises on purpose, under one root.

`LeaderboardError` is the root; every class also keeps the built-in base it had before
(`RuntimeError` or `ValueError`), so ``except RuntimeError`` / ``except ValueError`` clauses
written against older versions still catch them. `leaderboard` is a standalone library, so this
root is its own and not arena's (`agents.errors.ArenaError`).
"""

from __future__ import annotations

from pathlib import Path


class LeaderboardError(Exception):
    """Something `leaderboard` refuses to do; the message names what and why."""


class StoreError(LeaderboardError, RuntimeError):
    """The database at ``path`` cannot be used (unwritable, corrupt, newer schema, ...)."""

    def __init__(self, path: str | Path, message: str) -> None:
        self.path = str(path)
        super().__init__(f"arena store {self.path}: {message}")


class DuplicateMatchError(StoreError):
    """A match with this ``(tournament_id, schedule_index)`` is already recorded."""


class ConflictError(LeaderboardError, ValueError):
    """A name in the store is taken by something else: a player with another algorithm or
    checkpoint, a tournament that exists already or was started with other settings."""


class BracketError(LeaderboardError, RuntimeError):
    """A bracket was driven out of order (unreported games, unknown pairing, draw in a knockout)."""
