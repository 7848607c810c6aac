"""Bradley–Terry maximum-likelihood ratings on the Elo scale, with bootstrap intervals.

Model (Bradley & Terry 1952): player ``i`` has strength ``gamma_i > 0`` and beats ``j`` with
probability ``gamma_i / (gamma_i + gamma_j)``. Reported ratings are ``400 * log10(gamma_i)``
shifted by a constant, so a 400-point gap means 10:1 odds, exactly as in Elo; unlike Elo the fit
uses all games at once and does not depend on their order.

- **Draws** count as half a win for each side (a score ``s`` in [0, 1] adds ``s`` wins to ``a`` and
  ``1 - s`` to ``b``), the usual reading of Elo scores.
- **Prior.** Each player also gets ``prior_games`` (default 1) virtual *draws* against a fixed
  virtual player of rating ``anchor_rating``. Without it the maximum-likelihood rating of an
  undefeated (or winless) player is infinite, and players in groups that never met have no common
  scale. One virtual draw is a weak pull: with 20 real games it moves a rating by a few points.
  It also makes the fit unique, so no separate normalisation is needed.
- **Anchor.** After fitting, ratings are shifted so their mean is ``anchor_rating`` (default
  1200, the Elo start), or, with ``anchor_player``, so that player sits at ``anchor_rating``.
- **Algorithm.** Damped Newton on ``ln gamma`` by default: the log-likelihood is concave (strictly,
  with the prior), so a few Newton steps (each solved by conjugate gradients over the pairs)
  reach the maximum to ``tol`` Elo points. ``method="mm"`` runs Hunter's (2004) MM
  iteration instead, vectorised over the distinct pairs that met:
  ``gamma_i <- W_i / sum_j n_ij / (gamma_i + gamma_j)`` (Hunter 2004, eq. 3, with the virtual
  games added to ``W_i`` and the sum). MM raises the likelihood every step but converges
  linearly (about 6,000 iterations and 5-20 s for 1,000 players and 100,000 games, against
  8 Newton iterations and about 0.5 s); it stays as the simple reference. Games are aggregated
  per pair in a canonical order first, so a shuffled game list gives bit-identical ratings.
- **Intervals.** A nonparametric bootstrap: resample the games with replacement (drawn as one
  multinomial over the distinct ``(pair, score)`` cells, from a seeded ``numpy`` Generator), refit
  warm-started from the point estimate (to 0.01 Elo points), and take percentile intervals of
  each player's anchored rating. ``n_bootstrap=0`` skips them.

Example::

    fit = fit_bradley_terry([("a", "b", 1.0), ("b", "c", 0.5)], n_bootstrap=200, rng=0)
    fit.rating("a"), fit.interval("a"), fit.ranking()

For large inputs `fit_arrays` takes integer index arrays and skips the Python-level conversion.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Hashable, Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np

from .elo import INITIAL_RATING, Game

log = logging.getLogger(__name__)

_ELO_PER_LOG = 400.0 / math.log(10.0)  # rating points per unit of ln(gamma)


@dataclass(frozen=True, eq=False)
class BradleyTerryFit:
    """Fitted ratings; arrays are indexed like ``players`` (sorted player keys)."""

    players: tuple[Hashable, ...]
    ratings: np.ndarray  #: (P,) Elo-scale ratings, anchored
    games: np.ndarray  #: (P,) real games each player played
    iterations: int  #: MM iterations of the point estimate
    converged: bool  #: whether the point estimate met ``tol``
    lower: np.ndarray | None = None  #: (P,) lower interval bound, None without bootstrap
    upper: np.ndarray | None = None  #: (P,) upper interval bound
    confidence: float = 0.95  #: interval coverage
    n_bootstrap: int = 0  #: bootstrap resamples behind the interval

    def index(self, player: Hashable) -> int:
        """Position of ``player`` in the arrays."""
        try:
            return self._index[player]
        except KeyError:
            raise KeyError(f"player {player!r} is not in this fit") from None

    @cached_property
    def _index(self) -> dict[Hashable, int]:
        return {p: i for i, p in enumerate(self.players)}

    def rating(self, player: Hashable) -> float:
        """Rating of ``player``."""
        return float(self.ratings[self.index(player)])

    def interval(self, player: Hashable) -> tuple[float, float]:
        """``(lower, upper)`` bootstrap interval of ``player``'s rating."""
        if self.lower is None or self.upper is None:
            raise ValueError("no interval: fit with n_bootstrap > 0")
        i = self.index(player)
        return float(self.lower[i]), float(self.upper[i])

    def as_dict(self) -> dict[Hashable, float]:
        """``{player: rating}``."""
        return {p: float(r) for p, r in zip(self.players, self.ratings, strict=True)}

    def ranking(self) -> list[Hashable]:
        """Players best first (ties keep the sorted-key order)."""
        order = np.argsort(-self.ratings, kind="stable")
        return [self.players[i] for i in order]


@dataclass(frozen=True)
class _Pairs:
    """Games aggregated per distinct pair ``i < j`` (all arrays in a canonical order)."""

    n_players: int
    pi: np.ndarray  # (M,) int, first player of each pair
    pj: np.ndarray  # (M,) int, second player, pi < pj
    n: np.ndarray  # (M,) float, games the pair played
    w: np.ndarray  # (M,) float, wins of pi (draws count half)
    # Distinct (pair, score) cells, for the bootstrap.
    cell_pair: np.ndarray  # (C,) int, index into the pair arrays
    cell_score: np.ndarray  # (C,) float, score of pi in that cell
    cell_count: np.ndarray  # (C,) int, games in that cell

    def wins_and_games(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-player real wins and games, ``(P,)`` each."""
        p = self.n_players
        wins = np.bincount(self.pi, self.w, p) + np.bincount(self.pj, self.n - self.w, p)
        games = np.bincount(self.pi, self.n, p) + np.bincount(self.pj, self.n, p)
        return wins, games


def _aggregate(a: np.ndarray, b: np.ndarray, score_a: np.ndarray, n_players: int) -> _Pairs:
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    s = np.asarray(score_a, dtype=np.float64)
    if not (a.shape == b.shape == s.shape and a.ndim == 1):
        raise ValueError("a, b and score_a must be 1-D arrays of one length")
    if a.size and (min(a.min(), b.min()) < 0 or max(a.max(), b.max()) >= n_players):
        raise ValueError(f"player indices must be in [0, {n_players})")
    if np.any(a == b):
        raise ValueError("a player cannot play itself")
    if np.any((s < 0) | (s > 1)) or np.any(np.isnan(s)):
        raise ValueError("scores must be in [0, 1] (1 win, 0.5 draw, 0 loss)")
    swap = a > b
    pi = np.where(swap, b, a)
    pj = np.where(swap, a, b)
    si = np.where(swap, 1.0 - s, s)  # score of pi
    # Canonical order (by pair, then score) so float sums do not depend on the input order.
    key = pi * n_players + pj
    order = np.lexsort((si, key))
    key, si = key[order], si[order]
    first = np.ones(key.size, dtype=bool)
    first[1:] = (key[1:] != key[:-1]) | (si[1:] != si[:-1])
    cell_start = np.flatnonzero(first)
    cell_key = key[cell_start]
    cell_score = si[cell_start]
    cell_count = np.diff(np.r_[cell_start, key.size])
    pair_key, cell_pair = np.unique(cell_key, return_inverse=True)
    n = np.bincount(cell_pair, cell_count.astype(np.float64), pair_key.size)
    w = np.bincount(cell_pair, cell_count * cell_score, pair_key.size)
    return _Pairs(
        n_players=n_players,
        pi=pair_key // n_players,
        pj=pair_key % n_players,
        n=n,
        w=w,
        cell_pair=cell_pair,
        cell_score=cell_score,
        cell_count=cell_count,
    )


def _mm(
    pi: np.ndarray,
    pj: np.ndarray,
    n: np.ndarray,
    wins: np.ndarray,
    *,
    prior_games: float,
    tol: float,
    max_iter: int,
    init: np.ndarray | None,
) -> tuple[np.ndarray, int, bool]:
    """Hunter's MM iteration. Returns ``(ln gamma (P,), iterations, converged)``.

    The virtual opponent has gamma = 1 (ln gamma = 0) and is not updated, which fixes the scale.
    """
    p = wins.size
    w_total = wins + 0.5 * prior_games  # (P,) real wins + virtual draws
    gamma = np.ones(p) if init is None else np.exp(init)
    tol_log = tol / _ELO_PER_LOG
    for it in range(1, max_iter + 1):
        t = n / (gamma[pi] + gamma[pj])  # (M,)
        denom = np.bincount(pi, t, p) + np.bincount(pj, t, p) + prior_games / (gamma + 1.0)
        new = w_total / denom
        step = np.max(np.abs(np.log(new) - np.log(gamma))) if p else 0.0
        gamma = new
        if step < tol_log:
            return np.log(gamma), it, True
    return np.log(gamma), max_iter, False


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # = 1 / (1 + exp(-x)), without overflow


def _newton(
    pi: np.ndarray,
    pj: np.ndarray,
    n: np.ndarray,
    wins: np.ndarray,
    *,
    prior_games: float,
    tol: float,
    max_iter: int,
    init: np.ndarray | None,
) -> tuple[np.ndarray, int, bool]:
    """Damped Newton on ln gamma. Returns ``(ln gamma (P,), iterations, converged)``.

    The log-likelihood is concave, and strictly so with the prior, whose virtual opponent sits
    at ln gamma = 0 and fixes the scale. Gradient ``g_i = W_i + c/2 - sum_j n_ij p_ij - c s_i``
    and Hessian ``-(L + diag(c s_i (1 - s_i)))``, with ``L`` the Laplacian of the pair weights
    ``n_ij p_ij (1 - p_ij)``, ``p_ij = sigmoid(theta_i - theta_j)``, ``s_i = sigmoid(theta_i)``.
    The step is solved matrix-free by preconditioned conjugate gradients (O(pairs) per CG step,
    no P x P matrix, which was slower even at P = 1,000); it is halved until the likelihood
    rises, so no start diverges.
    """
    p, c = wins.size, prior_games
    theta = np.zeros(p) if init is None else init.astype(np.float64, copy=True)
    tol_log = tol / _ELO_PER_LOG

    def objective(th: np.ndarray) -> float:
        # Per pair, w_ij th_i + (n_ij - w_ij) th_j summed over pairs is sum_i W_i th_i.
        real = np.dot(wins, th) - np.sum(n * np.logaddexp(th[pi], th[pj]))
        return float(real + np.sum(0.5 * c * th - c * np.logaddexp(th, 0.0)))

    f = objective(theta)
    for it in range(1, max_iter + 1):
        pij = _sigmoid(theta[pi] - theta[pj])  # (M,)
        s = _sigmoid(theta)  # (P,)
        grad = wins + 0.5 * c - np.bincount(pi, n * pij, p) - np.bincount(pj, n * (1 - pij), p)
        grad -= c * s
        h = n * pij * (1.0 - pij)  # (M,) Laplacian weights
        diag = np.bincount(pi, h, p) + np.bincount(pj, h, p) + c * s * (1.0 - s)  # (P,)
        step = _cg(pi, pj, h, diag, grad)  # solves -Hessian @ step = grad
        t = 1.0
        while True:
            cand = theta + t * step
            f_cand = objective(cand)
            if f_cand >= f - 1e-12 * abs(f) or t < 1e-8:
                break
            t *= 0.5
        theta, f = cand, f_cand
        if np.max(np.abs(t * step), initial=0.0) < tol_log:
            return theta, it, True
    return theta, max_iter, False


def _cg(
    pi: np.ndarray, pj: np.ndarray, h: np.ndarray, diag: np.ndarray, rhs: np.ndarray
) -> np.ndarray:
    """Solve ``(diag - offdiag(h)) x = rhs`` by Jacobi-preconditioned conjugate gradients."""
    p = diag.size

    def matvec(x: np.ndarray) -> np.ndarray:
        return diag * x - np.bincount(pi, h * x[pj], p) - np.bincount(pj, h * x[pi], p)

    x = np.zeros(p)
    r = rhs.copy()
    z = r / diag
    d = z.copy()
    rz = r @ z
    stop = 1e-20 * float(rhs @ rhs)  # relative residual 1e-10
    for _ in range(10 * p):
        if r @ r <= stop:
            break
        ad = matvec(d)
        alpha = rz / (d @ ad)
        x += alpha * d
        r -= alpha * ad
        z = r / diag
        rz_new = r @ z
        d = z + (rz_new / rz) * d
        rz = rz_new
    return x


def _anchor(log_gamma: np.ndarray, anchor_rating: float, anchor_index: int | None) -> np.ndarray:
    """Elo-scale ratings of ``log_gamma`` (..., P), shifted to the anchor along the last axis."""
    r = log_gamma * _ELO_PER_LOG
    if anchor_index is None:
        ref = r.mean(axis=-1, keepdims=True)
    else:
        ref = r[..., anchor_index : anchor_index + 1]
    return r - ref + anchor_rating


_SOLVERS = {"newton": _newton, "mm": _mm}


def fit_arrays(
    a: np.ndarray,
    b: np.ndarray,
    score_a: np.ndarray,
    n_players: int,
    *,
    prior_games: float = 1.0,
    anchor_rating: float = INITIAL_RATING,
    anchor_index: int | None = None,
    n_bootstrap: int = 0,
    confidence: float = 0.95,
    rng: np.random.Generator | int | None = 0,
    tol: float = 1e-6,
    max_iter: int | None = None,
    method: Literal["newton", "mm"] = "newton",
) -> BradleyTerryFit:
    """Fit Bradley–Terry ratings to games given as integer player indices.

    ``a``, ``b`` and ``score_a`` are ``(G,)`` arrays; players are ``0 .. n_players - 1`` and the
    returned fit's ``players`` is ``tuple(range(n_players))``. ``tol`` is the largest rating change
    (Elo points) in an iteration at which MM stops. ``rng`` (a Generator or a seed) draws the
    bootstrap resamples. ``method`` picks the solver: damped Newton (default; a handful of
    iterations) or Hunter's MM (simple, monotone, but thousands of iterations on big fields); both
    find the same maximum. See the module docstring for the model, prior and anchor.
    """
    if method not in _SOLVERS:
        raise ValueError(f"method must be one of {sorted(_SOLVERS)}, got {method!r}")
    if max_iter is None:
        max_iter = 200 if method == "newton" else 100_000
    if prior_games <= 0:
        raise ValueError("prior_games must be > 0 (it keeps undefeated players finite)")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if anchor_index is not None and not 0 <= anchor_index < n_players:
        raise ValueError(f"anchor_index {anchor_index} out of range")
    pairs = _aggregate(a, b, score_a, n_players)
    wins, games = pairs.wins_and_games()
    solver = _SOLVERS[method]
    kw = dict(prior_games=prior_games, tol=tol, max_iter=max_iter)
    log_gamma, iterations, converged = solver(pairs.pi, pairs.pj, pairs.n, wins, init=None, **kw)
    if not converged:
        log.warning("Bradley-Terry %s did not converge in %d iterations", method, max_iter)
    ratings = _anchor(log_gamma, anchor_rating, anchor_index)
    lower = upper = None
    if n_bootstrap > 0:
        gen = np.random.default_rng(rng)
        # Percentiles need no micro-Elo precision: stop each refit at 0.01 Elo points.
        boot_kw = {**kw, "tol": max(tol, 1e-2)}
        boot = _bootstrap(pairs, log_gamma, n_bootstrap, gen, solver, boot_kw)
        boot = _anchor(boot, anchor_rating, anchor_index)  # (B, P)
        alpha = (1.0 - confidence) / 2.0
        lower, upper = np.quantile(boot, [alpha, 1.0 - alpha], axis=0)
    return BradleyTerryFit(
        players=tuple(range(n_players)),
        ratings=ratings,
        games=games.round().astype(np.int64),
        iterations=iterations,
        converged=converged,
        lower=lower,
        upper=upper,
        confidence=confidence,
        n_bootstrap=n_bootstrap,
    )


def _bootstrap(
    pairs: _Pairs,
    log_gamma: np.ndarray,
    n_bootstrap: int,
    rng: np.random.Generator,
    solver: Callable[..., tuple[np.ndarray, int, bool]],
    kw: dict,
) -> np.ndarray:
    """``(B, P)`` ln-gamma fits on games resampled with replacement."""
    p, m = pairs.n_players, pairs.n.size
    total = int(pairs.cell_count.sum())
    probs = pairs.cell_count / max(total, 1)
    out = np.empty((n_bootstrap, p))
    for r in range(n_bootstrap):
        counts = rng.multinomial(total, probs) if total else pairs.cell_count
        n = np.bincount(pairs.cell_pair, counts.astype(np.float64), m)
        w = np.bincount(pairs.cell_pair, counts * pairs.cell_score, m)
        wins = np.bincount(pairs.pi, w, p) + np.bincount(pairs.pj, n - w, p)
        out[r], _, _ = solver(pairs.pi, pairs.pj, n, wins, init=log_gamma, **kw)
    return out


def fit_bradley_terry(
    games: Iterable[Game | tuple[Hashable, Hashable, float]],
    *,
    players: Sequence[Hashable] = (),
    prior_games: float = 1.0,
    anchor_rating: float = INITIAL_RATING,
    anchor_player: Hashable | None = None,
    n_bootstrap: int = 0,
    confidence: float = 0.95,
    rng: np.random.Generator | int | None = 0,
    tol: float = 1e-6,
    max_iter: int | None = None,
    method: Literal["newton", "mm"] = "newton",
) -> BradleyTerryFit:
    """Fit Bradley–Terry ratings to ``games``, each ``(a, b, score_a)``.

    ``players`` adds players without games (they get ``anchor_rating``-ish ratings from the
    prior). Player keys must be sortable (all names, or all ids): the fit's ``players`` are sorted
    so the result does not depend on the order games arrive in. With ``n_bootstrap > 0`` the fit
    carries ``confidence`` percentile intervals from that many resamples drawn from ``rng``.
    Other arguments as in `fit_arrays`.
    """
    rows = list(games)
    keys = sorted({g[0] for g in rows} | {g[1] for g in rows} | set(players))
    index = {p: i for i, p in enumerate(keys)}
    a = np.fromiter((index[g[0]] for g in rows), np.int64, len(rows))
    b = np.fromiter((index[g[1]] for g in rows), np.int64, len(rows))
    s = np.fromiter((g[2] for g in rows), np.float64, len(rows))
    if anchor_player is not None and anchor_player not in index:
        raise KeyError(f"anchor_player {anchor_player!r} has no games and is not in players")
    fit = fit_arrays(
        a,
        b,
        s,
        len(keys),
        prior_games=prior_games,
        anchor_rating=anchor_rating,
        anchor_index=None if anchor_player is None else index[anchor_player],
        n_bootstrap=n_bootstrap,
        confidence=confidence,
        rng=rng,
        tol=tol,
        max_iter=max_iter,
        method=method,
    )
    return BradleyTerryFit(
        players=tuple(keys),
        ratings=fit.ratings,
        games=fit.games,
        iterations=fit.iterations,
        converged=fit.converged,
        lower=fit.lower,
        upper=fit.upper,
        confidence=fit.confidence,
        n_bootstrap=fit.n_bootstrap,
    )
