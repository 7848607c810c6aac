"""Sequential Elo ratings.

Elo (Elo 1978) keeps one number per player and moves it after every game::

    expected_a = 1 / (1 + 10 ** ((r_b - r_a) / 400))
    r_a' = r_a + k * (score_a - expected_a)
    r_b' = r_b + k * ((1 - score_a) - (1 - expected_a))

``score_a`` is 1 for a win, 0.5 for a draw and 0 for a loss. Both players use the same ``k``, so an
update is zero-sum: the sum of all ratings never drifts from ``initial * n_players``.

Elo depends on the order of games (a late upset moves ratings more than an early one). For an
order-free estimate of the same scale, with intervals, use `leaderboard.bradley_terry`.

Example::

    table = EloTable(k=32)
    table.apply(Game("alice", "bob", 1.0))   # alice beat bob
    table.rating("alice")                    # 1216.0
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable
from dataclasses import dataclass, field
from typing import NamedTuple

INITIAL_RATING = 1200.0  #: rating of a player who has not played yet
DEFAULT_K = 32.0  #: rating points a player gains for an upset win against an equal (k / 2)

WIN, DRAW, LOSS = 1.0, 0.5, 0.0  #: scores of the first player of a game


class Game(NamedTuple):
    """One game between two players: ``score_a`` is player ``a``'s score (1 win, 0.5 draw, 0 loss).

    Any hashable, sortable player key works (names, database ids). A plain ``(a, b, score_a)``
    tuple is accepted wherever a `Game` is.
    """

    a: Hashable
    b: Hashable
    score_a: float


def _check_score(score_a: float) -> float:
    score_a = float(score_a)
    if not 0.0 <= score_a <= 1.0:
        raise ValueError(f"score_a must be in [0, 1] (1 win, 0.5 draw, 0 loss), got {score_a}")
    return score_a


def expected_score(ra: float, rb: float) -> float:
    """Expected score of a player rated ``ra`` against one rated ``rb`` (in (0, 1)).

    ``expected_score(ra, rb) + expected_score(rb, ra) == 1``.
    """
    return 1.0 / (1.0 + 10.0 ** ((rb - ra) / 400.0))


def update(ra: float, rb: float, score_a: float, k: float = DEFAULT_K) -> tuple[float, float]:
    """Ratings ``(ra', rb')`` after one game in which player A scored ``score_a``.

    Zero-sum: ``ra' + rb' == ra + rb`` (up to rounding).
    """
    score_a = _check_score(score_a)
    delta = k * (score_a - expected_score(ra, rb))
    return ra + delta, rb - delta


@dataclass(frozen=True)
class EloUpdate:
    """One applied game: who played, the score, and both ratings before and after."""

    a: Hashable
    b: Hashable
    score_a: float
    a_before: float
    b_before: float
    a_after: float
    b_after: float

    @property
    def delta(self) -> float:
        """Points player A gained (player B lost the same)."""
        return self.a_after - self.a_before


@dataclass
class EloTable:
    """Ratings of a set of players, updated game by game in the order games are applied.

    Players appear on first use at ``initial``. ``history`` holds every applied `EloUpdate`.
    """

    k: float = DEFAULT_K
    initial: float = INITIAL_RATING
    ratings: dict[Hashable, float] = field(default_factory=dict)
    history: list[EloUpdate] = field(default_factory=list)

    def rating(self, player: Hashable) -> float:
        """Current rating of ``player`` (``initial`` if it has not played)."""
        return self.ratings.get(player, self.initial)

    def apply(self, game: Game | tuple[Hashable, Hashable, float]) -> EloUpdate:
        """Apply one game ``(a, b, score_a)`` and return the update it made."""
        a, b, score_a = game
        if a == b:
            raise ValueError(f"a player cannot play itself: {a!r}")
        ra, rb = self.rating(a), self.rating(b)
        ra2, rb2 = update(ra, rb, score_a, self.k)
        self.ratings[a], self.ratings[b] = ra2, rb2
        record = EloUpdate(a, b, float(score_a), ra, rb, ra2, rb2)
        self.history.append(record)
        return record

    def apply_many(self, games: Iterable[Game | tuple[Hashable, Hashable, float]]) -> None:
        """Apply games in order."""
        for game in games:
            self.apply(game)

    def history_of(self, player: Hashable) -> list[float]:
        """Ratings of ``player`` over time: ``initial`` then its rating after each of its games."""
        out = [self.initial]
        for u in self.history:
            if u.a == player:
                out.append(u.a_after)
            elif u.b == player:
                out.append(u.b_after)
        return out

    def ranking(self) -> list[tuple[Hashable, float]]:
        """``(player, rating)`` pairs, best first."""
        return sorted(self.ratings.items(), key=lambda kv: -kv[1])
