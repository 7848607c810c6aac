"""Tournament brackets: round robin, single elimination, double elimination and Swiss.

Every format is an object with one interface, so a tournament runner drives them all alike::

    bracket = make_bracket("swiss", players, seed=7, ratings=elo, rounds=5)
    while (pairings := bracket.next_round()) is not None:
        for p in pairings:                      # games of one round: play them in parallel
            winner = play(p.red, p.blue)        # a player, or None for a draw (see below)
            bracket.report(p, winner)
    bracket.placements()                        # {player: place}, 1 = best, ties share a place

- `Bracket.next_round` returns the games that can be played now, as `Pairing` objects, or None
  when the bracket is finished. Every game of a round must be reported before the next call
  (a `BracketError` otherwise). Byes are not games: they are never returned and are listed in
  `Bracket.byes`.
- `Pairing.index` numbers games 0, 1, 2, ... in the order they are issued. Brackets are
  deterministic: the same players, options, seed and reported results give the same pairings and
  indices, so ``(tournament, index)`` identifies a game across runs. To **resume**, build the
  bracket again from `Bracket.seeding` (with ``ratings=None``) and the same seed and options, and
  report the stored results of the indices already played before playing the rest.
- **A runner's questions** are answered by the format, so a runner never switches on its name:
  `Bracket.expected_games` (games in all, for a progress bar), `Bracket.is_final` (the deciding
  round), `Bracket.decide` (a pairing's winner over several games), and the class attributes
  `allows_draws`, `options` (constructor options) and `rated_seeding` (seed by rating first).
- **Seeding.** ``players`` in the given order are the seeds (first = top seed) unless ``ratings``
  is given; then players are sorted by rating, best first, and equal ratings are ordered by a
  shuffle drawn from ``seed``. Round robin also uses ``seed`` to shuffle its schedule.
- **Colours.** ``red`` and ``blue`` are the two sides of a game; each format balances them (a
  player's red and blue counts differ by at most about one).
- **Draws.** Round robin and Swiss accept ``winner=None`` (half a point each). Elimination
  formats need a winner for every game; `Bracket.resolve_draw` gives the documented rule: the
  player with the higher match score advances, and on equal scores the better (lower-numbered)
  seed. A runner may instead replay the game and report the replay's winner.

Placements: round robin and Swiss rank by points (win 1, draw 0.5, Swiss bye 1), then a tiebreak
(Sonneborn–Berger in round robin, Buchholz in Swiss), then seed. Elimination formats place the
champion first, then players by how late they were knocked out; players knocked out in the same
round share a place (single elimination of 8: 1, 2, 3, 3, 5, 5, 5, 5).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .errors import BracketError

Player = Hashable


@dataclass(frozen=True)
class Pairing:
    """One game to play."""

    index: int  #: schedule index: 0, 1, 2, ... in issue order, unique within the bracket
    round: int  #: 1-based round (the `Bracket.next_round` call that issued it)
    red: Player
    blue: Player
    #: which part of the bracket: "main", or "winners" / "losers" / "grand_final" (double elim)
    stage: str = "main"
    #: round within ``stage`` (in knockouts: 1 = first round of that bracket)
    stage_round: int = 1


@dataclass(frozen=True)
class Standing:
    """One player's line in `Bracket.standings`."""

    player: Player
    place: int  #: 1 = best; equal lines share a place
    seed: int  #: 1-based seed
    points: float  #: wins + 0.5 * draws (+ 1 per Swiss bye)
    wins: int
    losses: int
    draws: int
    byes: int
    tiebreak: float = 0.0  #: Sonneborn–Berger (round robin) or Buchholz (Swiss); 0 in knockouts


class Bracket(abc.ABC):
    """Common driver: issues rounds, checks reports, tallies results. See the module docstring."""

    format: ClassVar[str]
    allows_draws: ClassVar[bool] = False
    #: keyword options the constructor takes besides players, ratings and seed
    options: ClassVar[tuple[str, ...]] = ()
    #: whether seeds shape the draw, so a runner should rank players by rating first (knockouts
    #: and Swiss); round robin meets every pair anyway and only shuffles its schedule
    rated_seeding: ClassVar[bool] = True

    def __init__(
        self,
        players: Sequence[Player],
        *,
        ratings: Mapping[Player, float] | None = None,
        seed: int = 0,
    ) -> None:
        players = list(players)
        if len(players) < 2:
            raise ValueError(f"a bracket needs at least 2 players, got {len(players)}")
        if len(set(players)) != len(players):
            raise ValueError("players must be distinct")
        self.seed = int(seed)
        # Separate streams for seeding ties and for the format's own draws, so a bracket rebuilt
        # from `seeding` without ratings draws the same schedule as the original.
        self._rng = np.random.default_rng([self.seed, 1])
        if ratings is not None:
            missing = [p for p in players if p not in ratings]
            if missing:
                raise ValueError(f"no rating for {missing!r}")
            order = np.random.default_rng([self.seed, 0]).permutation(len(players))  # ties
            shuffled = [players[i] for i in order]
            players = sorted(shuffled, key=lambda p: -float(ratings[p]))
        #: players in seed order (first = top seed); rebuild from this to resume
        self.seeding: tuple[Player, ...] = tuple(players)
        self._seed_of = {p: i + 1 for i, p in enumerate(players)}
        self.byes: dict[int, list[Player]] = {}  #: round -> players with a bye in it
        self._round = 0
        self._next_index = 0
        self._issued: dict[int, Pairing] = {}
        self._pending: set[int] = set()
        self._results: dict[int, Player | None] = {}  # index -> winner (None = draw)
        self._finished = False

    # ---------------------------------------------------------------- driving
    def next_round(self) -> list[Pairing] | None:
        """The games of the next round, or None when the bracket is finished."""
        if self._pending:
            raise BracketError(
                f"round {self._round} has {len(self._pending)} unreported game(s): "
                f"{sorted(self._pending)}"
            )
        if self._finished:
            return None
        self._round += 1
        pairings = self._next_pairings()
        if pairings is None:
            self._round -= 1
            self._finished = True
            return None
        for p in pairings:
            self._issued[p.index] = p
            self._pending.add(p.index)
        return pairings

    def report(self, pairing: Pairing, winner: Player | None) -> None:
        """Record the result of an issued game: ``winner`` is red, blue, or None for a draw."""
        issued = self._issued.get(pairing.index)
        if issued != pairing:
            raise BracketError(f"pairing {pairing} was not issued by this bracket")
        if pairing.index not in self._pending:
            raise BracketError(f"game {pairing.index} was already reported")
        if winner is None and not self.allows_draws:
            raise BracketError(
                f"{self.format} needs a winner for every game; decide draws with "
                "resolve_draw() or a replay"
            )
        if winner is not None and winner not in (pairing.red, pairing.blue):
            raise BracketError(f"winner {winner!r} did not play game {pairing.index}")
        self._pending.discard(pairing.index)
        self._results[pairing.index] = winner
        self._on_result(pairing, winner)

    @property
    def finished(self) -> bool:
        """True once every game is played and `next_round` has nothing more to give."""
        if self._finished:
            return True
        return not self._pending and self._is_complete()

    @property
    def round(self) -> int:
        """Rounds issued so far."""
        return self._round

    def pairings(self) -> list[Pairing]:
        """Every game issued so far, in index order."""
        return [self._issued[i] for i in sorted(self._issued)]

    def result(self, pairing: Pairing) -> Player | None:
        """Reported winner of ``pairing`` (None for a draw); KeyError if not reported."""
        return self._results[pairing.index]

    def seed_of(self, player: Player) -> int:
        """1-based seed of ``player``."""
        return self._seed_of[player]

    def resolve_draw(self, pairing: Pairing, score_red: float, score_blue: float) -> Player:
        """Winner of a drawn knockout game: higher match score, then the better seed."""
        if score_red != score_blue:
            return pairing.red if score_red > score_blue else pairing.blue
        return min((pairing.red, pairing.blue), key=self.seed_of)

    def decide(
        self,
        pairing: Pairing,
        points_red: float,
        points_blue: float,
        score_red: float,
        score_blue: float,
    ) -> Player | None:
        """The winner of a pairing played over several games: more game points (win 1, draw
        0.5); on equal points a draw where the format allows one, else `resolve_draw` on the
        total match scores."""
        if points_red != points_blue:
            return pairing.red if points_red > points_blue else pairing.blue
        if self.allows_draws:
            return None
        return self.resolve_draw(pairing, score_red, score_blue)

    @abc.abstractmethod
    def is_final(self, pairing: Pairing) -> bool:
        """Whether ``pairing`` belongs to the deciding round (the games worth recording)."""

    @abc.abstractmethod
    def expected_games(self) -> int:
        """Games the bracket issues in all, known up front (double elimination: without the
        grand-final reset, which depends on a result)."""

    def placements(self) -> dict[Player, int]:
        """``{player: place}`` from `standings` (1 = best; ties share a place)."""
        return {s.player: s.place for s in self.standings()}

    # ---------------------------------------------------------------- subclass hooks
    @abc.abstractmethod
    def _next_pairings(self) -> list[Pairing] | None:
        """Pairings of round ``self._round`` (made with `_pairing`), or None when finished."""

    def _on_result(self, pairing: Pairing, winner: Player | None) -> None:  # noqa: B027
        """React to one reported result (knockouts advance players here)."""

    @abc.abstractmethod
    def _is_complete(self) -> bool:
        """No more games will be issued."""

    @abc.abstractmethod
    def standings(self) -> list[Standing]:
        """Lines for every player, best first."""

    # ---------------------------------------------------------------- helpers
    def _pairing(
        self, red: Player, blue: Player, stage: str = "main", stage_round: int = 1
    ) -> Pairing:
        p = Pairing(self._next_index, self._round, red, blue, stage, stage_round)
        self._next_index += 1
        return p

    def _tally(self) -> dict[Player, list[int]]:
        """``{player: [wins, losses, draws]}`` over reported games."""
        t = {p: [0, 0, 0] for p in self.seeding}
        for idx, winner in self._results.items():
            g = self._issued[idx]
            if winner is None:
                t[g.red][2] += 1
                t[g.blue][2] += 1
            else:
                loser = g.blue if winner == g.red else g.red
                t[winner][0] += 1
                t[loser][1] += 1
        return t

    def _bye_counts(self) -> dict[Player, int]:
        counts = dict.fromkeys(self.seeding, 0)
        for players in self.byes.values():
            for p in players:
                counts[p] += 1
        return counts

    def _score_standings(self, bye_points: float, tiebreak: Mapping[Player, float]):
        """Standings ranked by points, then ``tiebreak``, then seed."""
        tally, byes = self._tally(), self._bye_counts()
        rows = []
        for p in self.seeding:
            w, l, d = tally[p]
            points = w + 0.5 * d + bye_points * byes[p]
            rows.append((p, points, w, l, d, byes[p], tiebreak.get(p, 0.0)))
        rows.sort(key=lambda r: (-r[1], -r[6], self.seed_of(r[0])))
        out, place = [], 0
        for k, r in enumerate(rows):
            if k == 0 or (r[1], r[6]) != (rows[k - 1][1], rows[k - 1][6]):
                place = k + 1
            out.append(
                Standing(r[0], place, self.seed_of(r[0]), r[1], r[2], r[3], r[4], r[5], r[6])
            )
        return out

    def _points(self, bye_points: float) -> dict[Player, float]:
        tally, byes = self._tally(), self._bye_counts()
        return {p: tally[p][0] + 0.5 * tally[p][2] + bye_points * byes[p] for p in self.seeding}


# ==================================================================== round robin
class RoundRobin(Bracket):
    """Every pair meets once (``legs=2``: twice, colours swapped), by the circle method.

    With an odd field one player sits out each round (listed in `byes`, worth no points). All
    rounds are fixed up front (`schedule`); `next_round` hands them out one by one.
    """

    format = "round_robin"
    allows_draws = True
    options = ("legs",)
    rated_seeding = False

    def __init__(
        self,
        players: Sequence[Player],
        *,
        ratings: Mapping[Player, float] | None = None,
        seed: int = 0,
        legs: int = 1,
    ) -> None:
        super().__init__(players, ratings=ratings, seed=seed)
        if legs not in (1, 2):
            raise ValueError(f"legs must be 1 or 2, got {legs}")
        self.legs = legs
        self._rounds = self._circle()

    def _circle(self) -> list[list[tuple[Player, Player]]]:
        order = [self.seeding[i] for i in self._rng.permutation(len(self.seeding))]
        slots: list[Player | None] = order + ([None] if len(order) % 2 else [])
        n = len(slots)
        reds = dict.fromkeys(order, 0)
        rounds, self._bye_of_round = [], []
        for _ in range(n - 1):
            games, bye = [], None
            for i in range(n // 2):
                x, y = slots[i], slots[n - 1 - i]
                if x is None or y is None:
                    bye = y if x is None else x
                    continue
                # Give red to whoever has had it less; on a tie alternate by board.
                if reds[x] > reds[y] or (reds[x] == reds[y] and (len(rounds) + i) % 2):
                    x, y = y, x
                reds[x] += 1
                games.append((x, y))
            rounds.append(games)
            self._bye_of_round.append(bye)
            slots = [slots[0], slots[-1], *slots[1:-1]]  # rotate all but the first slot
        if self.legs == 2:
            rounds += [[(b, a) for a, b in games] for games in rounds]
            self._bye_of_round += self._bye_of_round
        return rounds

    @property
    def schedule(self) -> list[list[tuple[Player, Player]]]:
        """Every round's ``(red, blue)`` games, fixed up front."""
        return [list(r) for r in self._rounds]

    def _next_pairings(self) -> list[Pairing] | None:
        r = self._round
        if r > len(self._rounds):
            return None
        bye = self._bye_of_round[r - 1]
        if bye is not None:
            self.byes[r] = [bye]
        return [self._pairing(a, b, "main", r) for a, b in self._rounds[r - 1]]

    def _is_complete(self) -> bool:
        return self._round >= len(self._rounds)

    def is_final(self, pairing: Pairing) -> bool:
        """The last round of the schedule."""
        return pairing.round == len(self._rounds)

    def expected_games(self) -> int:
        return sum(len(r) for r in self._rounds)

    def standings(self) -> list[Standing]:
        """Points, then Sonneborn–Berger (points of beaten opponents + half of drawn), then seed."""
        points = self._points(bye_points=0.0)
        sb = dict.fromkeys(self.seeding, 0.0)
        for idx, winner in self._results.items():
            g = self._issued[idx]
            if winner is None:
                sb[g.red] += 0.5 * points[g.blue]
                sb[g.blue] += 0.5 * points[g.red]
            else:
                sb[winner] += points[g.blue if winner == g.red else g.red]
        return self._score_standings(0.0, sb)


# ==================================================================== Swiss
class Swiss(Bracket):
    """``rounds`` rounds (default ``ceil(log2(N))``), each pairing players with equal scores.

    Pairing: players are ranked by points, then seed; within each score group the top half meets
    the bottom half (Dutch system), odd players float down to the next group, and no pair meets
    twice while any repeat-free pairing exists (a depth-first search finds one). With an odd
    field the lowest-ranked player who has not had a bye gets one (worth a win), as long as the
    others can still be paired without repeats. Red goes to whoever has had fewer reds.
    """

    format = "swiss"
    allows_draws = True
    options = ("rounds",)
    _SEARCH_BUDGET = 20_000  # search nodes per round before settling for a repeat

    def __init__(
        self,
        players: Sequence[Player],
        *,
        ratings: Mapping[Player, float] | None = None,
        seed: int = 0,
        rounds: int | None = None,
    ) -> None:
        super().__init__(players, ratings=ratings, seed=seed)
        n = len(self.seeding)
        self.rounds = max(1, math.ceil(math.log2(n))) if rounds is None else int(rounds)
        if self.rounds < 1:
            raise ValueError(f"rounds must be >= 1, got {rounds}")
        self._met: dict[Player, set[Player]] = {p: set() for p in self.seeding}
        self._reds = dict.fromkeys(self.seeding, 0)
        self._blues = dict.fromkeys(self.seeding, 0)

    def _next_pairings(self) -> list[Pairing] | None:
        if self._round > self.rounds:
            return None
        points = self._points(bye_points=1.0)
        ranked = sorted(self.seeding, key=lambda p: (-points[p], self.seed_of(p)))
        bye = None
        if len(ranked) % 2:
            had_bye = {p for ps in self.byes.values() for p in ps}
            candidates = [p for p in reversed(ranked) if p not in had_bye] or list(reversed(ranked))
            for c in candidates:
                pairs = self._pair([p for p in ranked if p != c], points)
                if pairs is not None:
                    bye = c
                    break
            else:
                bye = candidates[0]
                pairs = self._pair_greedy([p for p in ranked if p != bye])
            self.byes[self._round] = [bye]
        else:
            pairs = self._pair(ranked, points) or self._pair_greedy(ranked)
        out = []
        for board, (x, y) in enumerate(pairs):
            bx, by = self._reds[x] - self._blues[x], self._reds[y] - self._blues[y]
            if bx > by or (bx == by and (self._round + board) % 2 == 0):
                x, y = y, x
            self._reds[x] += 1
            self._blues[y] += 1
            self._met[x].add(y)
            self._met[y].add(x)
            out.append(self._pairing(x, y, "main", self._round))
        return out

    def _pair(
        self, ranked: list[Player], points: Mapping[Player, float]
    ) -> list[tuple[Player, Player]] | None:
        """Repeat-free pairing of ``ranked`` preferring Dutch partners, or None."""
        budget = [self._SEARCH_BUDGET]

        def solve(rest: list[Player]) -> list[tuple[Player, Player]] | None:
            if not rest:
                return []
            budget[0] -= 1
            if budget[0] < 0:
                return None
            p, others = rest[0], rest[1:]
            group = [q for q in others if points[q] == points[p]]
            k = max(0, (len(group) + 1) // 2 - 1)  # Dutch partner: top half meets bottom half
            preferred = group[k:] + group[:k][::-1]
            lower = [q for q in others if points[q] != points[p]]
            for q in preferred + lower:
                if q in self._met[p]:
                    continue
                sub = solve([x for x in others if x != q])
                if sub is not None:
                    return [(p, q), *sub]
            return None

        return solve(ranked)

    def _pair_greedy(self, ranked: list[Player]) -> list[tuple[Player, Player]]:
        """Fallback when repeats are unavoidable: pair top-down, fresh opponents first."""
        rest, out = list(ranked), []
        while rest:
            p = rest.pop(0)
            q = next((q for q in rest if q not in self._met[p]), rest[0])
            rest.remove(q)
            out.append((p, q))
        return out

    def _is_complete(self) -> bool:
        return self._round >= self.rounds

    def is_final(self, pairing: Pairing) -> bool:
        """The last of the ``rounds`` rounds."""
        return pairing.round == self.rounds

    def expected_games(self) -> int:
        return self.rounds * (len(self.seeding) // 2)

    def standings(self) -> list[Standing]:
        """Points (bye = 1), then Buchholz (sum of opponents' points), then seed."""
        points = self._points(bye_points=1.0)
        buchholz = {p: float(sum(points[q] for q in self._met[p])) for p in self.seeding}
        return self._score_standings(1.0, buchholz)


# ==================================================================== knockouts
_BYE = object()  # the empty side of a bye


@dataclass
class _Node:
    """One knockout game slot. Sides come from seeds or from earlier nodes' winners/losers."""

    id: int
    stage: str
    stage_round: int
    depth: int  # knock-out order: losers eliminated here place above those of lower depth
    sources: tuple[tuple[str, Any], tuple[str, Any]]  # ("seed", player) | ("winner"/"loser", id)
    eliminates: bool = True  # the loser is out
    winner: Any = None
    loser: Any = None
    pairing: Pairing | None = None

    @property
    def done(self) -> bool:
        return self.winner is not None


def _standard_order(size: int) -> list[int]:
    """Bracket positions of seeds 1..size (a power of two) so seed s meets size + 1 - s first."""
    order = [1]
    while len(order) < size:
        m = 2 * len(order)
        order = [x for s in order for x in (s, m + 1 - s)]
    return order


class _Knockout(Bracket):
    """A graph of `_Node` s: a node is played once both sides are known; byes resolve at once."""

    def __init__(
        self,
        players: Sequence[Player],
        *,
        ratings: Mapping[Player, float] | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__(players, ratings=ratings, seed=seed)
        n = len(self.seeding)
        self.size = 1 << (n - 1).bit_length()  # bracket size: next power of two
        self.levels = self.size.bit_length() - 1  # rounds of a single-elimination bracket
        self._nodes: list[_Node] = []
        self._eliminated: dict[Player, int] = {}  # player -> depth of the node that put it out
        self._champion: Player | None = None
        self._build()
        self._resolve_byes()

    @abc.abstractmethod
    def _build(self) -> None:
        """Add the format's nodes (`_add`), first round from `_first_round_sides`."""

    def _first_round_sides(self) -> list[tuple[str, Any]]:
        """Seed sources in bracket order; seeds beyond the field are byes (top seeds get them)."""
        return [
            ("seed", self.seeding[s - 1] if s <= len(self.seeding) else _BYE)
            for s in _standard_order(self.size)
        ]

    def _add(self, stage, stage_round, depth, a, b, eliminates=True) -> int:
        node = _Node(len(self._nodes), stage, stage_round, depth, (a, b), eliminates)
        self._nodes.append(node)
        return node.id

    def _side(self, source: tuple[str, Any]) -> Any:
        kind, ref = source
        if kind == "seed":
            return ref
        node = self._nodes[ref]
        if not node.done:
            return None
        return node.winner if kind == "winner" else node.loser

    def _resolve_byes(self) -> None:
        """Settle every node with a bye side (repeatedly, as byes propagate).

        Runs after each result, so a bye counts for the round after the current one.
        """
        changed = True
        while changed:
            changed = False
            for node in self._nodes:
                if node.done or node.pairing is not None:
                    continue
                a, b = (self._side(s) for s in node.sources)
                if a is None or b is None:
                    continue
                if a is _BYE or b is _BYE:
                    node.winner = b if a is _BYE else a
                    node.loser = _BYE
                    if node.winner is not _BYE:
                        self.byes.setdefault(self._round + 1, []).append(node.winner)
                    changed = True

    def _next_pairings(self) -> list[Pairing] | None:
        out = []
        for node in self._nodes:
            if node.done or node.pairing is not None:
                continue
            a, b = (self._side(s) for s in node.sources)
            if a is None or b is None:
                continue
            node.pairing = self._pairing(a, b, node.stage, node.stage_round)
            out.append(node.pairing)
        return out or None

    def _on_result(self, pairing: Pairing, winner: Player | None) -> None:
        node = next(n for n in self._nodes if n.pairing == pairing)
        node.winner = winner
        node.loser = pairing.blue if winner == pairing.red else pairing.red
        if node.eliminates:
            self._eliminated[node.loser] = node.depth
        self._after_result(node)
        self._resolve_byes()

    def _after_result(self, node: _Node) -> None:
        """Hook for formats that grow the graph (the grand-final reset)."""

    def _is_complete(self) -> bool:
        return all(n.done for n in self._nodes)

    @property
    def champion(self) -> Player | None:
        """The winner, once the bracket is finished."""
        return self._champion

    def standings(self) -> list[Standing]:
        """Champion first, then by how late players were knocked out; same round, same place."""
        tally, byes = self._tally(), self._bye_counts()
        big = max((n.depth for n in self._nodes), default=0) + 1

        def depth(p: Player) -> int:
            if p == self._champion:
                return big + 1
            return self._eliminated.get(p, big)  # still alive: above everyone knocked out

        players = sorted(self.seeding, key=lambda p: (-depth(p), self.seed_of(p)))
        out, place = [], 0
        for k, p in enumerate(players):
            if k == 0 or depth(p) != depth(players[k - 1]):
                place = k + 1
            w, l, d = tally[p]
            out.append(Standing(p, place, self.seed_of(p), float(w), w, l, d, byes[p]))
        return out


class SingleElimination(_Knockout):
    """Standard seeded knockout: seed 1 meets seed N (or a bye) first; N - 1 games in all.

    With N not a power of two the top ``2**k - N`` seeds get a first-round bye.
    """

    format = "single_elimination"

    def _build(self) -> None:
        sides = self._first_round_sides()
        ids = [self._add("main", 1, 1, sides[i], sides[i + 1]) for i in range(0, len(sides), 2)]
        for r in range(2, self.levels + 1):
            ids = [
                self._add("main", r, r, ("winner", ids[i]), ("winner", ids[i + 1]))
                for i in range(0, len(ids), 2)
            ]
        self._final = ids[0]

    def _after_result(self, node: _Node) -> None:
        if node.id == self._final:
            self._champion = node.winner

    def is_final(self, pairing: Pairing) -> bool:
        """The last round, the one game between the two halves' winners."""
        return pairing.stage_round == self.levels

    def expected_games(self) -> int:
        return len(self.seeding) - 1


class DoubleElimination(_Knockout):
    """Winners bracket, losers bracket and a grand final; a player is out after two losses.

    Losers of winners-bracket round ``r`` drop into the losers bracket, which alternates rounds
    among its own survivors with rounds against the new drop-ins (drop-in order reversed every
    other round to delay rematches). The grand final sets the winners-bracket champion (no loss)
    against the losers-bracket champion (one loss); if the latter wins, a deciding reset game
    follows, so the champion ends with at most one loss and everyone else with exactly two.
    """

    format = "double_elimination"

    def _build(self) -> None:
        sides = self._first_round_sides()
        k = self.levels
        winners = [
            [
                self._add("winners", 1, 0, sides[i], sides[i + 1], False)
                for i in range(0, len(sides), 2)
            ]
        ]
        for r in range(2, k + 1):
            prev = winners[-1]
            winners.append(
                [
                    self._add("winners", r, 0, ("winner", prev[i]), ("winner", prev[i + 1]), False)
                    for i in range(0, len(prev), 2)
                ]
            )
        if k == 1:
            losers_champion = ("loser", winners[0][0])
            gf_depth = 1
        else:
            # Losers round 1: losers of winners round 1, in pairs.
            lr = 1
            w1 = winners[0]
            alive = [
                self._add("losers", lr, lr, ("loser", w1[i]), ("loser", w1[i + 1]))
                for i in range(0, len(w1), 2)
            ]
            for r in range(2, k + 1):
                # Drop-in round: survivors meet the losers of winners round r.
                lr += 1
                drops = [("loser", i) for i in winners[r - 1]]
                if r % 2 == 0:
                    drops = drops[::-1]
                alive = [
                    self._add("losers", lr, lr, ("winner", a), d)
                    for a, d in zip(alive, drops, strict=True)
                ]
                if len(alive) > 1:
                    # Consolidation round: survivors meet each other.
                    lr += 1
                    alive = [
                        self._add("losers", lr, lr, ("winner", alive[i]), ("winner", alive[i + 1]))
                        for i in range(0, len(alive), 2)
                    ]
            losers_champion = ("winner", alive[0])
            gf_depth = lr + 1
        self._gf_depth = gf_depth
        self._grand_final = self._add(
            "grand_final", 1, gf_depth, ("winner", winners[-1][0]), losers_champion, False
        )
        self._reset: int | None = None

    def _after_result(self, node: _Node) -> None:
        if node.id == self._grand_final:
            winners_champion = self._side(node.sources[0])
            if node.winner == winners_champion:
                self._champion = node.winner
                self._eliminated[node.loser] = self._gf_depth
            else:  # the winners-bracket champion's first loss: play the reset game
                self._reset = self._add(
                    "grand_final",
                    2,
                    self._gf_depth,
                    ("seed", winners_champion),
                    ("seed", node.winner),
                )
        elif node.id == self._reset:
            self._champion = node.winner

    def is_final(self, pairing: Pairing) -> bool:
        """The grand final and its reset game."""
        return pairing.stage == "grand_final"

    def expected_games(self) -> int:
        return 2 * len(self.seeding) - 2


FORMATS: dict[str, type[Bracket]] = {
    cls.format: cls for cls in (RoundRobin, SingleElimination, DoubleElimination, Swiss)
}


def make_bracket(
    format: str,
    players: Sequence[Player],
    *,
    seed: int = 0,
    ratings: Mapping[Player, float] | None = None,
    **options: Any,
) -> Bracket:
    """Build a bracket by format name (a key of `FORMATS`); ``options`` go to its class (its
    `Bracket.options`: ``legs`` for round robin, ``rounds`` for Swiss)."""
    try:
        cls = FORMATS[format]
    except KeyError:
        raise ValueError(f"unknown format {format!r}; choose from {sorted(FORMATS)}") from None
    return cls(players, seed=seed, ratings=ratings, **options)
