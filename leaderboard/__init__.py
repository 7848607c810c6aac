"""Ratings, brackets and a results store for two-player games; pure Python + numpy.

- `leaderboard.elo`: sequential Elo (`expected_score`, `update`, `EloTable`).
- `leaderboard.bradley_terry`: order-free Bradley–Terry ratings on the Elo scale with bootstrap
  intervals (`fit_bradley_terry`, `fit_arrays`).
- `leaderboard.brackets`: round robin, single and double elimination, Swiss, behind one
  `next_round` / `report` / `standings` interface (`make_bracket`).
- `leaderboard.store`: the SQLite league store (`Store`): players, tournaments, matches, Elo
  history, standings, fight statistics and head-to-head scores; safe for several writing processes.
- `leaderboard.errors`: `LeaderboardError`, the root of every error raised here on purpose
  (`StoreError`, `DuplicateMatchError`, `ConflictError`, `BracketError`).

Nothing here imports torch, MuJoCo or the rest of arena, so it serves any game.
"""

from __future__ import annotations

from .brackets import (
    FORMATS,
    Bracket,
    DoubleElimination,
    Pairing,
    RoundRobin,
    SingleElimination,
    Standing,
    Swiss,
    make_bracket,
)
from .bradley_terry import BradleyTerryFit, fit_arrays, fit_bradley_terry
from .elo import (
    DEFAULT_K,
    DRAW,
    INITIAL_RATING,
    LOSS,
    WIN,
    EloTable,
    EloUpdate,
    Game,
    expected_score,
    update,
)
from .errors import (
    BracketError,
    ConflictError,
    DuplicateMatchError,
    LeaderboardError,
    StoreError,
)
from .store import (
    EloPoint,
    FightStats,
    HeadToHead,
    MatchRow,
    PlayerRow,
    RecordedMatch,
    StandingRow,
    Store,
    TournamentRow,
)

__all__ = [
    "DEFAULT_K",
    "DRAW",
    "FORMATS",
    "INITIAL_RATING",
    "LeaderboardError",
    "LOSS",
    "WIN",
    "BradleyTerryFit",
    "Bracket",
    "BracketError",
    "ConflictError",
    "DoubleElimination",
    "DuplicateMatchError",
    "EloPoint",
    "EloTable",
    "EloUpdate",
    "FightStats",
    "Game",
    "HeadToHead",
    "MatchRow",
    "Pairing",
    "PlayerRow",
    "RecordedMatch",
    "RoundRobin",
    "SingleElimination",
    "Standing",
    "StandingRow",
    "Store",
    "StoreError",
    "Swiss",
    "TournamentRow",
    "expected_score",
    "fit_arrays",
    "fit_bradley_terry",
    "make_bracket",
    "update",
]
