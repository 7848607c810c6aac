"""Matches between two policies in any two-player PettingZoo parallel env: play, record, archive,
and run tournaments.

- `matches.match`: `play_match`, `play_pairing`, and the pure job pair `MatchJob` -> `run_job`
  -> `MatchResult` (picklable; what worker processes run).
- `matches.recorder`: `MatchRecorder`, a match as a Rerun .rrd (bodies, cameras, score, events).
- `matches.archive`: `MatchArchive`, both fighters' trajectories into an `agents.datasets` dataset.
- `matches.tournament`: `TournamentConfig` -> `run_tournament` (brackets and the SQLite store from
  `leaderboard`), `MatchRunner` (schedule-ordered results from a process pool).
- `matches.drawing`: the `Drawable` interface an env offers so the recorder can draw it.
"""

from __future__ import annotations

from matches.match import (
    Entrant,
    EnvSpec,
    MatchJob,
    MatchResult,
    pairing_jobs,
    play_match,
    play_pairing,
    run_job,
)
from matches.tournament import (
    MatchRunner,
    TournamentConfig,
    TournamentError,
    TournamentSummary,
    run_tournament,
)

__all__ = [
    "Entrant",
    "EnvSpec",
    "MatchJob",
    "MatchResult",
    "MatchRunner",
    "TournamentConfig",
    "TournamentError",
    "TournamentSummary",
    "pairing_jobs",
    "play_match",
    "play_pairing",
    "run_job",
    "run_tournament",
]
