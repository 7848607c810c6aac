"""Sequential Elo: expected scores, zero-sum updates, a worked example, draws."""

from __future__ import annotations

import itertools

import pytest

from leaderboard.elo import DRAW, LOSS, WIN, EloTable, Game, expected_score, update


@pytest.mark.parametrize("ra, rb", [(1200, 1200), (1200, 1400), (800, 2000), (1500.5, 1499.5)])
def test_expected_scores_sum_to_one(ra: float, rb: float) -> None:
    assert expected_score(ra, rb) + expected_score(rb, ra) == pytest.approx(1.0, abs=1e-12)
    assert 0.0 < expected_score(ra, rb) < 1.0


def test_expected_score_equal_ratings_and_400_points() -> None:
    assert expected_score(1200, 1200) == 0.5
    # A 400-point edge means 10:1 odds.
    assert expected_score(1600, 1200) == pytest.approx(10 / 11)


@pytest.mark.parametrize("score", [WIN, DRAW, LOSS])
def test_update_is_zero_sum(score: float) -> None:
    for ra, rb in itertools.product([1000.0, 1200.0, 1537.0], repeat=2):
        ra2, rb2 = update(ra, rb, score, k=24)
        assert ra2 + rb2 == pytest.approx(ra + rb, abs=1e-9)


def test_worked_example_1200_vs_1400() -> None:
    # E_A = 1 / (1 + 10^(200/400)) = 0.2403; a win gains 32 * (1 - 0.2403) = 24.31.
    ra, rb = update(1200, 1400, WIN, k=32)
    assert ra - 1200 == pytest.approx(24.31, abs=0.005)
    assert rb - 1400 == pytest.approx(-24.31, abs=0.005)
    ra, _ = update(1200, 1400, LOSS, k=32)
    assert ra - 1200 == pytest.approx(-7.69, abs=0.005)


def test_draw_counts_half() -> None:
    ra, rb = update(1200, 1200, DRAW)
    assert (ra, rb) == (1200, 1200)
    # A draw is the average of a win and a loss.
    win, loss, draw = (update(1200, 1400, s)[0] for s in (WIN, LOSS, DRAW))
    assert draw == pytest.approx((win + loss) / 2)
    assert draw > 1200  # the underdog gains from a draw


def test_invalid_score_rejected() -> None:
    with pytest.raises(ValueError):
        update(1200, 1200, 2.0)


def test_table_applies_games_and_keeps_history() -> None:
    table = EloTable(k=32)
    games = [Game("a", "b", WIN), ("b", "c", DRAW), Game("c", "a", WIN), ("a", "c", LOSS)]
    table.apply_many(games)
    assert len(table.history) == 4
    assert sum(table.ratings.values()) == pytest.approx(3 * 1200)
    assert table.rating("new") == 1200
    h = table.history_of("a")
    assert h[0] == 1200 and len(h) == 4 and h[-1] == table.rating("a")
    assert table.history[0].delta == pytest.approx(16.0)
    assert [p for p, _ in table.ranking()][0] == "c"
    with pytest.raises(ValueError):
        table.apply(("a", "a", WIN))
