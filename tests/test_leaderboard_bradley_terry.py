"""Bradley–Terry: recovers known strengths, order-free, finite for undefeated players, intervals."""

from __future__ import annotations

import numpy as np
import pytest

from leaderboard.bradley_terry import fit_arrays, fit_bradley_terry
from leaderboard.elo import expected_score

TRUE = {f"p{i}": 1200.0 + 100.0 * (i - 3.5) for i in range(8)}  # 850 .. 1550, mean 1200


def synthetic_games(n: int, seed: int, draw_rate: float = 0.1) -> list[tuple[str, str, float]]:
    """Games between random pairs drawn from the Bradley–Terry model with some draws."""
    rng = np.random.default_rng(seed)
    names = list(TRUE)
    games = []
    for _ in range(n):
        a, b = rng.choice(len(names), size=2, replace=False)
        pa = expected_score(TRUE[names[a]], TRUE[names[b]])
        # Draws take equal mass from both outcomes, so the expected score stays pa.
        p_draw = draw_rate * 2.0 * min(pa, 1.0 - pa)
        u = rng.random()
        score = 1.0 if u < pa - p_draw / 2 else 0.5 if u < pa + p_draw / 2 else 0.0
        games.append((names[a], names[b], score))
    return games


def test_recovers_known_strengths() -> None:
    fit = fit_bradley_terry(synthetic_games(6000, seed=1))
    assert fit.converged
    assert fit.ranking() == sorted(TRUE, key=lambda p: -TRUE[p])
    assert np.mean(fit.ratings) == pytest.approx(1200.0)
    for p, r in TRUE.items():
        assert fit.rating(p) == pytest.approx(r, abs=40.0), p


def test_independent_of_game_order() -> None:
    games = synthetic_games(1500, seed=2)
    shuffled = list(games)
    np.random.default_rng(0).shuffle(shuffled)
    flipped = [(b, a, 1.0 - s) for a, b, s in shuffled]  # same games, sides swapped
    f1 = fit_bradley_terry(games, n_bootstrap=50, rng=3)
    f2 = fit_bradley_terry(shuffled, n_bootstrap=50, rng=3)
    f3 = fit_bradley_terry(flipped)
    assert f1.players == f2.players
    np.testing.assert_array_equal(f1.ratings, f2.ratings)
    np.testing.assert_array_equal(f1.lower, f2.lower)
    np.testing.assert_array_equal(f1.upper, f2.upper)
    np.testing.assert_allclose(f1.ratings, f3.ratings, atol=1e-9)


def test_newton_and_mm_agree() -> None:
    games = synthetic_games(800, seed=4)
    newton = fit_bradley_terry(games, method="newton", tol=1e-8)
    mm = fit_bradley_terry(games, method="mm", tol=1e-8)
    assert newton.converged and mm.converged
    assert newton.iterations < 20 < mm.iterations
    np.testing.assert_allclose(newton.ratings, mm.ratings, atol=1e-4)


def test_undefeated_player_stays_finite_and_on_top() -> None:
    games = [("champ", "b", 1.0)] * 10 + [("b", "c", 1.0), ("c", "b", 0.5)] * 5
    fit = fit_bradley_terry(games, players=["idle"])
    assert np.all(np.isfinite(fit.ratings))
    assert fit.ranking()[0] == "champ"
    assert fit.rating("champ") - fit.rating("b") < 1000  # the prior keeps it finite
    # A player without games sits between the others, where the prior puts it.
    assert fit.rating("c") < fit.rating("idle") < fit.rating("champ")
    assert fit.games[fit.index("idle")] == 0


def test_draws_count_half() -> None:
    # Two draws carry the same information as a win and a loss.
    draws = fit_bradley_terry([("a", "b", 0.5), ("a", "b", 0.5), ("b", "c", 1.0)])
    split = fit_bradley_terry([("a", "b", 1.0), ("b", "a", 1.0), ("b", "c", 1.0)])
    np.testing.assert_allclose(draws.ratings, split.ratings, atol=1e-8)
    even = fit_bradley_terry([("a", "b", 0.5), ("b", "a", 0.5)])
    assert even.rating("a") == pytest.approx(even.rating("b"), abs=1e-8)


def test_anchor_player() -> None:
    fit = fit_bradley_terry(synthetic_games(500, seed=5), anchor_player="p0", anchor_rating=1000)
    assert fit.rating("p0") == pytest.approx(1000.0)
    centred = fit_bradley_terry(synthetic_games(500, seed=5))
    np.testing.assert_allclose(
        fit.ratings - fit.ratings.mean(), centred.ratings - centred.ratings.mean(), atol=1e-9
    )


def test_intervals_cover_truth_and_widen_with_fewer_games() -> None:
    many = fit_bradley_terry(synthetic_games(4000, seed=6), n_bootstrap=200, rng=0)
    few = fit_bradley_terry(synthetic_games(400, seed=6), n_bootstrap=200, rng=0)
    truth = np.array([TRUE[p] for p in many.players])
    assert np.all(many.lower <= many.ratings) and np.all(many.ratings <= many.upper)
    covered = np.mean((many.lower <= truth) & (truth <= many.upper))
    assert covered >= 0.75  # nominal 95 %, 8 players
    width_many = np.mean(many.upper - many.lower)
    width_few = np.mean(few.upper - few.lower)
    assert width_few > 2.0 * width_many  # ~ sqrt(10) narrower with 10x the games
    lo, hi = many.interval("p7")
    assert lo < many.rating("p7") < hi


def test_bootstrap_is_seeded() -> None:
    games = synthetic_games(300, seed=7)
    a = fit_bradley_terry(games, n_bootstrap=30, rng=11)
    b = fit_bradley_terry(games, n_bootstrap=30, rng=np.random.default_rng(11))
    c = fit_bradley_terry(games, n_bootstrap=30, rng=12)
    np.testing.assert_array_equal(a.lower, b.lower)
    assert not np.array_equal(a.lower, c.lower)
    with pytest.raises(ValueError):
        a_no = fit_bradley_terry(games)
        a_no.interval("p0")


def test_fit_arrays_and_validation() -> None:
    a = np.array([0, 1, 2, 0])
    b = np.array([1, 2, 0, 2])
    s = np.array([1.0, 1.0, 0.5, 1.0])
    fit = fit_arrays(a, b, s, 4)
    assert fit.players == (0, 1, 2, 3)
    assert fit.ranking()[0] == 0
    assert list(fit.games) == [3, 2, 3, 0]
    with pytest.raises(ValueError):
        fit_arrays(np.array([0]), np.array([0]), np.array([1.0]), 2)
    with pytest.raises(ValueError):
        fit_arrays(np.array([0]), np.array([1]), np.array([1.5]), 2)
    with pytest.raises(ValueError):
        fit_arrays(a, b, s, 4, prior_games=0)


def test_empty_input() -> None:
    fit = fit_bradley_terry([], players=["a", "b"])
    np.testing.assert_allclose(fit.ratings, [1200.0, 1200.0])
