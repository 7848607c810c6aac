"""A series of games between two policies: the one seeding rule and the one colour rule.

**Seeds.** Every seed this package derives comes from `game_seed`: numpy's `SeedSequence`
hashes its integer keys into one 32-bit seed, so neighbouring keys (seed 0 and 1, game 3 and 4)
give unrelated streams, with no prime arithmetic to keep apart. Keys must be non-negative.

- a game of a series: ``game_seed(series_seed, game)`` (`series_seeds`);
- a tournament pairing: ``game_seed(tournament_seed, pairing_index)`` as its series seed;
- one side's policy in a match: ``game_seed(match_seed, side)`` (side 0 plays A, 1 plays B).

**Colours.** Game ``g`` of a series gives A red when ``g`` is even and blue when it is odd
(`colours`), and every game has a seed of its own. The env's start is mirror symmetric (both
fighters get the same seeded noise), so neither colour starts better placed, and two
deterministic policies play the same game on both colours of one seed: a colour-swapped pair on
one seed, the rule before, was one game counted twice. That rule (``game_seed(series_seed,
game // 2)``, ``paired=True``) stays for tournaments stored with it, so that one interrupted
before still resumes on the same games.

`play_series` plays such a series between two live policies; `SeriesSummary` sums it up from A's
side (what `arena eval` and the trainer's evaluation report).
"""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matches.match import EnvSpec, MatchObserver, MatchResult

#: Default colour names; an env whose agents are named otherwise maps red -> its first agent.
COLOURS = ("red", "blue")


def game_seed(*keys: int) -> int:
    """A 32-bit seed hashed from non-negative integer ``keys`` by `numpy.random.SeedSequence`:
    ``game_seed(seed, 3)`` and ``game_seed(seed, 4)`` draw independent streams."""
    return int(np.random.SeedSequence(list(keys)).generate_state(1)[0])


def series_seeds(seed: int, games: int, *, paired: bool = False) -> list[int]:
    """The seeds of a series' ``games`` games: game ``g`` on ``game_seed(seed, g)``. With
    ``paired``, the older rule: colour-swapped pairs (0 and 1, 2 and 3, ...) share
    ``game_seed(seed, g // 2)``."""
    return [game_seed(seed, g // 2 if paired else g) for g in range(games)]


def colours(game: int) -> tuple[str, str]:
    """``(A's colour, B's colour)`` in game ``game`` of a series: A is red in even games."""
    return (COLOURS[0], COLOURS[1]) if game % 2 == 0 else (COLOURS[1], COLOURS[0])


@dataclass(frozen=True)
class SeriesSummary:
    """A series from A's side: the `a` entrant of each result, on that result's colour."""

    games: int
    wins: int
    draws: int
    losses: int
    hits_per_game: float  #: hits A landed, mean per game
    hits_taken_per_game: float  #: hits B landed on A, mean per game
    mean_return: float  #: A's undiscounted return, mean per game
    steps_per_game: float  #: game length in env steps, mean
    end_reasons: dict[str, int] = field(default_factory=dict)  #: reason -> games, first seen first
    #: share of the games A lost by falling (A went down and did not win)
    lost_by_fall: float = 0.0
    #: median env step of A's first hit, games without one counting as never (None: more than
    #: half the games had none)
    median_first_hit_step: float | None = None

    @classmethod
    def of(cls, results: Sequence[MatchResult]) -> SeriesSummary:
        """Sum up ``results`` (at least one). A game is A's win when the winning colour is A's,
        so a series between two entrants of the same name still counts right."""
        if not results:
            raise ValueError("a series summary needs at least one game")
        reasons: dict[str, int] = {}
        for r in results:
            reasons[r.end_reason] = reasons.get(r.end_reason, 0) + 1
        wins = sum(r.winner_colour is not None and r.winner_colour == r.a_colour for r in results)
        draws = sum(r.winner_colour is None for r in results)
        return cls(
            games=len(results),
            wins=wins,
            draws=draws,
            losses=len(results) - wins - draws,
            hits_per_game=float(np.mean([r.hits[r.a_colour] for r in results])),
            hits_taken_per_game=float(np.mean([r.hits[r.b_colour] for r in results])),
            mean_return=float(np.mean([r.returns[r.a_colour] for r in results])),
            steps_per_game=float(np.mean([r.steps for r in results])),
            end_reasons=reasons,
            lost_by_fall=float(
                np.mean(
                    [
                        r.fell.get(r.a_colour, False) and r.winner_colour != r.a_colour
                        for r in results
                    ]
                )
            ),
            median_first_hit_step=_median_or_none([r.first_hit.get(r.a_colour) for r in results]),
        )

    @property
    def points(self) -> float:
        """Wins + half the draws."""
        return self.wins + 0.5 * self.draws

    @property
    def score(self) -> float:
        """Points per game in [0, 1] (a draw is half a win): the mean Elo outcome."""
        return self.points / self.games

    def to_dict(self) -> dict[str, Any]:
        """The keys `arena eval` reports: the counts, ``win_rate`` (= `score`), the means and
        ``end_reasons``."""
        return {
            "games": self.games,
            "wins": self.wins,
            "draws": self.draws,
            "losses": self.losses,
            "win_rate": self.score,
            "hits_per_game": self.hits_per_game,
            "hits_taken_per_game": self.hits_taken_per_game,
            "mean_return": self.mean_return,
            "steps_per_game": self.steps_per_game,
            "end_reasons": dict(self.end_reasons),
            "lost_by_fall": self.lost_by_fall,
            "median_first_hit_step": self.median_first_hit_step,
        }


def _lost_by_fall(r: MatchResult) -> bool:
    return r.fell.get(r.a_colour, False) and r.winner_colour != r.a_colour


def _median_or_none(steps: Sequence[int | None]) -> float | None:
    """The median of `steps`, None standing for never; None if the median is never."""
    median = float(np.median([math.inf if s is None else s for s in steps]))
    return None if math.isinf(median) else median


@contextlib.contextmanager
def one_torch_thread() -> Iterator[None]:
    """Run the body with one torch thread, then give the thread count back.

    A game asks each policy for one observation's action at a time; torch's default of a
    thread per core makes each such call several times slower (1.5 ms against 9.7 ms per act
    on 2 cores). Tournament workers run with one thread for the same reason. Where torch is not
    imported, no policy uses it and nothing changes."""
    torch = sys.modules.get("torch")
    if torch is None:
        yield
        return
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


#: ``recorder(game) -> MatchObserver | path | None``: what to record game ``game`` with
RecorderFn = Callable[[int], "MatchObserver | str | None"]
#: ``progress(result)``: called after each game of a series with its result
SeriesProgressFn = Callable[["MatchResult"], None]


def play_series(
    env_fn_or_spec: EnvSpec | Callable[[], Any],
    policy_a: Any,
    policy_b: Any,
    games: int,
    *,
    seed: int,
    names: tuple[str, str] = ("a", "b"),
    recorder: RecorderFn | None = None,
    progress: SeriesProgressFn | None = None,
    **play_match_kwargs: Any,
) -> list[MatchResult]:
    """Play ``games`` games of `policy_a` against `policy_b`, colours alternating (`colours`)
    and each game on its own seed (`series_seeds`); results in game order, ``index`` = game.

    ``recorder(game)`` gives game ``game``'s recorder or .rrd path (None: not recorded);
    ``progress(result)`` hears of each game as it ends; other keywords (``max_steps``,
    ``explore``, ``archive``, ``keep_episodes``, ``meta``) go to `matches.match.play_match`.
    The games play with one torch thread (`one_torch_thread`). Sum the results up with
    `SeriesSummary.of`.
    """
    from matches.match import play_match  # match.py imports the seeding rule from here

    if games < 1:
        raise ValueError(f"a series needs at least one game, got {games}")
    results = []
    with one_torch_thread():
        for g, s in enumerate(series_seeds(seed, games)):
            result = play_match(
                env_fn_or_spec,
                policy_a,
                policy_b,
                seed=s,
                a_colour=colours(g)[0],
                recorder=None if recorder is None else recorder(g),
                names=names,
                index=g,
                **play_match_kwargs,
            )
            results.append(result)
            if progress is not None:
                progress(result)
    return results
