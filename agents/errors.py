"""The root of arena's domain errors.

Every error that a user's input can cause (a bad config, an unreadable checkpoint, a tournament
that cannot start) is an `ArenaError`; the CLI prints its message on one line and exits non-zero,
and lets anything else (a programming error) surface with its traceback. `leaderboard` is a
standalone library and has its own root, `leaderboard.LeaderboardError`.
"""

from __future__ import annotations


class ArenaError(Exception):
    """A domain error whose message names what was wrong."""


class ConfigError(ArenaError, ValueError):
    """A config (file, ``--set`` override, command-line option) is invalid: unknown key, wrong type,
    value out of range."""


class CheckpointError(ArenaError, ValueError):
    """A file is not a readable arena checkpoint, or does not fit the requested spaces."""
