"""Matches between two policies in any two-player PettingZoo parallel env: play, record, archive,
and run tournaments.

- `matches.match`: `play_match`, `play_pairing`, and the pure job pair `MatchJob` -> `run_job`
  -> `MatchResult` (picklable; what worker processes run).
- `matches.series`: the one seeding rule (`game_seed`) and colour rule (`colours`), `play_series`
  (colour-alternated games between two live policies) and `SeriesSummary` (a series from A's side).
- `matches.recorder`: `MatchRecorder`, a match as a Rerun .rrd (bodies, scenery, cameras, score,
  events, hits marked in 3D) with its viewer layout (a blueprint).
- `matches.archive`: `MatchArchive`, both fighters' trajectories into an `agents.datasets` dataset.
- `matches.tournament`: `TournamentConfig` -> `run_tournament` (brackets and the SQLite store from
  `leaderboard`), `MatchRunner` (schedule-ordered results from a process pool).
- `matches.drawing`: the `Drawable` (and optional `Scenery`) interface an env offers so the
  recorder can draw it.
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
from matches.series import SeriesSummary, colours, game_seed, play_series, series_seeds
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
    "SeriesSummary",
    "TournamentConfig",
    "TournamentError",
    "TournamentSummary",
    "colours",
    "game_seed",
    "pairing_jobs",
    "play_match",
    "play_pairing",
    "play_series",
    "run_job",
    "run_tournament",
    "series_seeds",
]
