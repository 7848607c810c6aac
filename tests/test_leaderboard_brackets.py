"""Bracket structure for every format: placements, rounds, byes, losses, repeats, determinism."""

from __future__ import annotations

import random
from collections import Counter
from itertools import combinations

import pytest

from leaderboard.brackets import (
    FORMATS,
    Bracket,
    BracketError,
    DoubleElimination,
    Pairing,
    RoundRobin,
    SingleElimination,
    Swiss,
    make_bracket,
)

SIZES = [2, 3, 4, 5, 6, 7, 8, 9, 12, 16]


def play(bracket: Bracket, seed: int = 0, draws: bool = False) -> list[list[Pairing]]:
    """Drive a bracket to the end with random results; returns its rounds."""
    rng = random.Random(seed)
    rounds = []
    while (pairings := bracket.next_round()) is not None:
        assert pairings, "next_round returned an empty round"
        rounds.append(pairings)
        for p in pairings:
            if draws and bracket.allows_draws and rng.random() < 0.2:
                bracket.report(p, None)
            else:
                bracket.report(p, rng.choice([p.red, p.blue]))
    assert bracket.finished
    return rounds


def names(n: int) -> list[str]:
    return [f"p{i:02d}" for i in range(n)]


@pytest.mark.parametrize("fmt", sorted(FORMATS))
@pytest.mark.parametrize("n", SIZES)
def test_common_invariants(fmt: str, n: int) -> None:
    players = names(n)
    bracket = make_bracket(fmt, players, seed=n)
    rounds = play(bracket, seed=n, draws=True)
    indices = [p.index for r in rounds for p in r]
    assert indices == list(range(len(indices)))  # schedule indices 0..G-1 in order
    for k, r in enumerate(rounds, start=1):
        seen = [x for p in r for x in (p.red, p.blue)]
        assert len(seen) == len(set(seen)), "a player twice in one round"
        assert all(p.red != p.blue for p in r), "self-match"
        assert all(p.round == k for p in r)
        assert set(seen) <= set(players)
    placements = bracket.placements()
    assert set(placements) == set(players)
    assert min(placements.values()) == 1
    standings = bracket.standings()
    assert [s.place for s in standings] == sorted(s.place for s in standings)
    assert bracket.next_round() is None  # stays finished


@pytest.mark.parametrize("n", SIZES)
def test_round_robin_each_pair_once(n: int) -> None:
    players = names(n)
    bracket = RoundRobin(players, seed=3)
    rounds = play(bracket)
    pairs = Counter(frozenset((p.red, p.blue)) for r in rounds for p in r)
    assert set(pairs) == {frozenset(c) for c in combinations(players, 2)}
    assert set(pairs.values()) == {1}
    assert len(rounds) == (n - 1 if n % 2 == 0 else n)
    if n % 2:  # everyone sits out exactly once
        assert sorted(p for ps in bracket.byes.values() for p in ps) == sorted(players)
    reds = Counter(p.red for r in rounds for p in r)
    for player in players:
        games = n - 1
        assert abs(reds[player] - (games - reds[player])) <= 2, player
    assert bracket.schedule == [[(p.red, p.blue) for p in r] for r in rounds]


def test_round_robin_two_legs_swaps_colours() -> None:
    rounds = play(RoundRobin(names(4), legs=2))
    ordered = Counter((p.red, p.blue) for r in rounds for p in r)
    assert len(ordered) == 12 and set(ordered.values()) == {1}


def test_round_robin_standings_points() -> None:
    bracket = RoundRobin(["a", "b", "c"], seed=0)
    while (ps := bracket.next_round()) is not None:
        for p in ps:
            # a beats everyone; b and c draw.
            winner = "a" if "a" in (p.red, p.blue) else None
            bracket.report(p, winner)
    s = {x.player: x for x in bracket.standings()}
    assert s["a"].points == 2 and s["a"].place == 1
    assert s["b"].points == s["c"].points == 0.5 and s["b"].place == s["c"].place == 2
    assert s["b"].draws == 1 and s["b"].losses == 1


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 7, 8, 9, 16])
def test_single_elimination_structure(n: int) -> None:
    players = names(n)
    bracket = SingleElimination(players)
    rounds = play(bracket, seed=n)
    games = [p for r in rounds for p in r]
    assert len(games) == n - 1
    size = 1 << (n - 1).bit_length()
    byes = [p for ps in bracket.byes.values() for p in ps]
    assert sorted(byes) == players[: size - n]  # the top seeds get the byes
    losses = Counter()
    for g in games:
        w = bracket.result(g)
        losses[g.blue if w == g.red else g.red] += 1
    champion = bracket.champion
    assert champion is not None and losses[champion] == 0
    assert all(losses[p] == 1 for p in players if p != champion)
    assert bracket.placements()[champion] == 1
    assert Counter(bracket.placements().values())[1] == 1


def test_single_elimination_standard_seeding_and_places() -> None:
    players = names(8)
    bracket = SingleElimination(players)
    first = bracket.next_round()
    pairs = {frozenset((p.red, p.blue)) for p in first}
    assert pairs == {frozenset((players[i], players[7 - i])) for i in range(4)}  # 1v8, 2v7, ...
    for p in first:  # favourites win
        bracket.report(p, min(p.red, p.blue))
    semis = bracket.next_round()
    # 1 and 2 are on opposite halves: they can only meet in the final.
    assert {frozenset((p.red, p.blue)) for p in semis} == {
        frozenset((players[0], players[3])),
        frozenset((players[1], players[2])),
    }
    for p in semis:
        bracket.report(p, min(p.red, p.blue))
    (final,) = bracket.next_round()
    bracket.report(final, final.blue)
    assert bracket.next_round() is None
    places = sorted(bracket.placements().values())
    assert places == [1, 2, 3, 3, 5, 5, 5, 5]


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 7, 8, 9, 12, 16])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_double_elimination_two_losses_out(n: int, seed: int) -> None:
    players = names(n)
    bracket = DoubleElimination(players, seed=seed)
    rounds = play(bracket, seed=seed + 10 * n)
    losses, last_game = Counter(), {}
    for r in rounds:
        for g in r:
            for p in (g.red, g.blue):
                assert losses[p] < 2, f"{p} played after being knocked out"
                last_game[p] = g.index
            w = bracket.result(g)
            losses[g.blue if w == g.red else g.red] += 1
    champion = bracket.champion
    assert champion is not None and losses[champion] <= 1
    assert all(losses[p] == 2 for p in players if p != champion)
    games = sum(len(r) for r in rounds)
    assert games in (2 * n - 2, 2 * n - 1)  # 2n - 1 when the grand final is reset
    assert bracket.placements()[champion] == 1
    stages = {g.stage for r in rounds for g in r}
    assert "grand_final" in stages


def test_double_elimination_reset() -> None:
    bracket = DoubleElimination(names(4))
    while (ps := bracket.next_round()) is not None:
        for p in ps:
            if p.stage == "grand_final":
                # The losers-bracket champion (blue side) wins the first final: a reset follows.
                bracket.report(p, p.blue if p.stage_round == 1 else p.red)
            else:
                bracket.report(p, min(p.red, p.blue))
    finals = [p for p in bracket.pairings() if p.stage == "grand_final"]
    assert len(finals) == 2
    assert bracket.champion == finals[1].red == "p00"


@pytest.mark.parametrize("n", [4, 6, 7, 8, 9, 10, 16, 17])
def test_swiss_no_repeats_and_rounds(n: int) -> None:
    rounds_wanted = min(n - 1, 5) if n % 2 == 0 else min(n - 2, 5)
    bracket = Swiss(names(n), rounds=rounds_wanted, seed=1)
    rounds = play(bracket, seed=n, draws=True)
    assert len(rounds) == rounds_wanted
    pairs = Counter(frozenset((p.red, p.blue)) for r in rounds for p in r)
    assert set(pairs.values()) == {1}, "repeat pairing although one was avoidable"
    for r in rounds:
        assert len(r) == n // 2
    if n % 2:
        byes = [p for ps in bracket.byes.values() for p in ps]
        assert len(byes) == rounds_wanted and len(set(byes)) == len(byes)
    standings = bracket.standings()
    total = sum(s.points for s in standings)
    assert total == pytest.approx(sum(len(r) for r in rounds) + (rounds_wanted if n % 2 else 0))


def test_swiss_bye_goes_to_lowest_scorer() -> None:
    players = names(5)
    bracket = Swiss(players, rounds=3)
    first = bracket.next_round()
    assert bracket.byes[1] == ["p04"]  # lowest seed, nobody has points yet
    for p in first:
        bracket.report(p, min(p.red, p.blue))  # better seed wins
    points = {s.player: s.points for s in bracket.standings()}
    bracket.next_round()
    (bye,) = bracket.byes[2]
    assert bye != "p04"
    assert points[bye] == min(v for k, v in points.items() if k != "p04")


def test_swiss_pairs_by_score() -> None:
    bracket = Swiss(names(8), rounds=3)
    first = bracket.next_round()
    # Round 1, one score group: top half meets bottom half (1v5, 2v6, ...).
    assert {frozenset((p.red, p.blue)) for p in first} == {
        frozenset((f"p0{i}", f"p0{i + 4}")) for i in range(4)
    }
    for p in first:
        bracket.report(p, min(p.red, p.blue))
    second = bracket.next_round()
    points = {s.player: s.points for s in bracket.standings()}
    for p in second:
        assert points[p.red] == points[p.blue]  # winners meet winners


def test_swiss_default_rounds() -> None:
    assert Swiss(names(16)).rounds == 4
    assert Swiss(names(5)).rounds == 3


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_deterministic_for_a_seed(fmt: str) -> None:
    players = names(7)
    ratings = {p: 1200.0 + (i % 3) * 10 for i, p in enumerate(players)}  # ties to break

    def schedule(seed: int) -> list[tuple]:
        b = make_bracket(fmt, players, seed=seed, ratings=ratings)
        rounds = play(b, seed=5)
        return [(p.index, p.round, p.red, p.blue, p.stage) for r in rounds for p in r]

    assert schedule(1) == schedule(1)
    assert any(schedule(1) != schedule(s) for s in range(2, 6))


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_rebuild_from_seeding_resumes(fmt: str) -> None:
    players = names(6)
    ratings = {p: float(i % 2) for i, p in enumerate(players)}
    original = make_bracket(fmt, players, seed=4, ratings=ratings)
    rounds = play(original, seed=9)
    rebuilt = make_bracket(fmt, list(original.seeding), seed=4)
    results = {p.index: original.result(p) for r in rounds for p in r}
    while (ps := rebuilt.next_round()) is not None:
        for p in ps:
            assert p == original.pairings()[p.index]
            rebuilt.report(p, results[p.index])
    assert rebuilt.placements() == original.placements()


@pytest.mark.parametrize("fmt", sorted(FORMATS))
@pytest.mark.parametrize("n", SIZES)
def test_formats_answer_a_runners_questions(fmt: str, n: int) -> None:
    bracket = make_bracket(fmt, names(n), seed=n)
    expected = bracket.expected_games()
    rounds = play(bracket, seed=n)
    issued = [p for r in rounds for p in r]
    reset = sum(p.stage == "grand_final" and p.stage_round == 2 for p in issued)
    assert len(issued) - reset == expected
    assert all(bracket.is_final(p) for p in rounds[-1])  # the last round decides
    finals = {p.round for p in issued if bracket.is_final(p)}
    assert finals == {r[0].round for r in rounds[-1 - reset :]}
    assert set(bracket.options) <= {"legs", "rounds"}


def test_decide_a_pairing_over_several_games() -> None:
    knockout, league = SingleElimination(names(2)), RoundRobin(names(2))
    (k,), (r,) = knockout.next_round(), league.next_round()
    assert knockout.decide(k, 1.5, 0.5, 0, 9) == k.red  # points first
    assert league.decide(r, 1.0, 1.0, 3, 0) is None  # a draw where draws count
    assert knockout.decide(k, 1.0, 1.0, 2, 3) == k.blue  # then the match score
    assert knockout.decide(k, 1.0, 1.0, 2, 2) == "p00"  # then the better seed


def test_errors_share_one_root() -> None:
    from leaderboard.errors import ConflictError, DuplicateMatchError, LeaderboardError, StoreError

    for cls, old_base in (
        (BracketError, RuntimeError),
        (StoreError, RuntimeError),
        (DuplicateMatchError, StoreError),
        (ConflictError, ValueError),
    ):
        assert issubclass(cls, LeaderboardError) and issubclass(cls, old_base)


def test_seeded_by_rating() -> None:
    ratings = {"a": 1000.0, "b": 1500.0, "c": 1300.0, "d": 1100.0}
    bracket = SingleElimination(list(ratings), ratings=ratings)
    assert bracket.seeding == ("b", "c", "d", "a")
    assert bracket.seed_of("b") == 1


def test_driving_errors() -> None:
    bracket = SingleElimination(names(4))
    first = bracket.next_round()
    with pytest.raises(BracketError):
        bracket.next_round()  # games still unreported
    with pytest.raises(BracketError):
        bracket.report(first[0], None)  # knockouts need a winner
    with pytest.raises(BracketError):
        bracket.report(first[0], "p03" if "p03" not in (first[0].red, first[0].blue) else "p01")
    bracket.report(first[0], first[0].red)
    with pytest.raises(BracketError):
        bracket.report(first[0], first[0].red)  # twice
    fake = Pairing(99, 1, "p00", "p01")
    with pytest.raises(BracketError):
        bracket.report(fake, "p00")
    with pytest.raises(ValueError):
        SingleElimination(["solo"])
    with pytest.raises(ValueError):
        RoundRobin(["a", "a"])
    with pytest.raises(ValueError):
        make_bracket("ladder", names(4))


def test_resolve_draw_rule() -> None:
    bracket = SingleElimination(names(4))
    (g, _) = bracket.next_round()  # p00 v p03
    assert bracket.resolve_draw(g, 3.0, 1.0) == g.red
    assert bracket.resolve_draw(g, 1.0, 3.0) == g.blue
    assert bracket.resolve_draw(g, 2.0, 2.0) == "p00"  # equal scores: the better seed
