"""Bradley–Terry fit speed: 1,000 players, 100,000 games (target: point estimate <= 10 s).

Run: ``python benchmarks/bradley_terry.py [--players 1000] [--games 100000] [--bootstrap 100]
[--mm]``. Prints the point-estimate time (from index arrays and from a list of name tuples),
the bootstrap time per resample and in total, and the recovery error against the true ratings.
``--mm`` also times Hunter's MM iteration on the same data for comparison.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from leaderboard.bradley_terry import fit_arrays, fit_bradley_terry


def synthetic(players: int, games: int, seed: int) -> tuple[np.ndarray, ...]:
    """Random pairs; true ratings ~ N(1200, 200); 10 % of the closest-game mass drawn."""
    rng = np.random.default_rng(seed)
    true = rng.normal(1200.0, 200.0, players)
    a = rng.integers(0, players, games)
    b = rng.integers(0, players - 1, games)
    b = np.where(b >= a, b + 1, b)  # no self-games
    pa = 1.0 / (1.0 + 10.0 ** ((true[b] - true[a]) / 400.0))
    p_draw = 0.2 * np.minimum(pa, 1.0 - pa)
    u = rng.random(games)
    score = np.where(u < pa - p_draw / 2, 1.0, np.where(u < pa + p_draw / 2, 0.5, 0.0))
    return a, b, score, true


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--players", type=int, default=1000)
    parser.add_argument("--games", type=int, default=100_000)
    parser.add_argument("--bootstrap", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mm", action="store_true", help="also time Hunter's MM iteration")
    args = parser.parse_args()

    a, b, score, true = synthetic(args.players, args.games, args.seed)
    print(f"{args.players} players, {args.games} games")

    t0 = time.perf_counter()
    fit = fit_arrays(a, b, score, args.players)
    t_arrays = time.perf_counter() - t0
    rmse = np.sqrt(np.mean((fit.ratings - fit.ratings.mean() - (true - true.mean())) ** 2))
    print(
        f"point estimate (newton, arrays): {t_arrays:7.3f} s  "
        f"({fit.iterations} iterations, converged={fit.converged}, rmse vs truth {rmse:.1f} Elo)"
    )

    names = [f"player{i:04d}" for i in range(args.players)]
    tuples = [(names[i], names[j], s) for i, j, s in zip(a, b, score, strict=True)]
    t0 = time.perf_counter()
    fit_bradley_terry(tuples)
    print(f"point estimate (newton, tuples): {time.perf_counter() - t0:7.3f} s")

    if args.mm:
        t0 = time.perf_counter()
        mm = fit_arrays(a, b, score, args.players, method="mm")
        dt = time.perf_counter() - t0
        gap = np.max(np.abs(mm.ratings - fit.ratings))
        print(
            f"point estimate (mm, arrays):     {dt:7.3f} s  ({mm.iterations} iterations, "
            f"max gap to newton {gap:.1e} Elo)"
        )

    if args.bootstrap > 0:
        t0 = time.perf_counter()
        boot = fit_arrays(a, b, score, args.players, n_bootstrap=args.bootstrap, rng=args.seed)
        dt = time.perf_counter() - t0 - t_arrays
        width = np.mean(boot.upper - boot.lower)
        cover = np.mean(
            (boot.lower - boot.ratings.mean() <= true - true.mean())
            & (true - true.mean() <= boot.upper - boot.ratings.mean())
        )
        print(
            f"bootstrap ({args.bootstrap} resamples):      {dt:7.3f} s  "
            f"({dt / args.bootstrap * 1000:.0f} ms each; mean 95% width {width:.0f} Elo, "
            f"covers truth for {cover:.0%})"
        )


if __name__ == "__main__":
    main()
