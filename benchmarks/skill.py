"""Skill benchmark: every target of issue 12, section 2, measured on the champions.

    python benchmarks/skill.py                                  # every champion of the zoo
    python benchmarks/skill.py --entrant runs/ppo/latest.pt --entrant dt=runs/dt/latest.pt
    python benchmarks/skill.py --out benchmarks/results/skill.json --markdown /tmp/skill.md
    python benchmarks/skill.py --robustness                     # also train an exploiter (slow)

The champions are the zoo's (`arena.zoo.champions`, played as ``zoo:NAME``) unless ``--entrant
REF`` (repeatable; ``NAME=REF`` names one) says otherwise. All games are greedy, in the env's
default configuration (the 2.5 m out-of-reach start, the full 1000-step limit): nothing here
changes an env option unless ``--env KEY=VALUE`` asks (a what-if reading on another rule,
labelled in the report's ``env``; the targets are the defaults'). They are played as one
round robin among the champions, `random` and `still`, ``--games`` games per pairing (colours
alternate, every game on a seed of its own, ``game_seed(seed, pairing, game)``), by
`matches.tournament.MatchRunner` in ``--workers`` processes with one torch thread each. With a
single champion, it also plays ``--games`` games against its own copy, so that the
between-champions figures have games to come from (labelled as such). Every figure below is
computed from these games:

- each champion against `random` and against `still`: its share of games won (wins / games,
  draws count as not won); targets >= 0.95 and >= 0.90, for the best champion >= 0.98 both;
- against `still`: the median time to the champion's first hit in seconds, a game without one
  counting as infinitely long (censored; the JSON writes an infinite median as null), with the
  share of games that had a hit; target <= 3 s. And the share of games it lost by falling
  (it went down and did not win); target <= 0.05;
- between champions (each pair; pooled over all pairs when there are several): the share of
  games that ended by hits (``end_reason == "hits_to_win"``, not a fall or the time limit),
  target >= 0.60; the share in which both fighters landed a hit, >= 0.30; and the share of blade
  contacts on a champion that landed on its shield (its blocks over its blocks plus hits taken,
  summed over both sides and all games), >= 0.25, with its 95% bootstrap interval over the
  pair's games beside it (the target is judged on the share itself);
- Bradley–Terry ratings (`leaderboard.bradley_terry.fit_bradley_terry`, 1000 bootstrap
  resamples) of the round robin's games: the best champion (highest rating) must sit >= 600
  points above `random`, with its 95% interval entirely above `random`'s;
- with ``--robustness``: a fresh PPO learner trained ``--robust-steps`` (200k) env steps against
  the best champion alone (`arena train ppo --opponent CHAMPION --steps 200000`, the defaults
  otherwise, through `arena.training.trainer.Trainer`), then ``--games`` greedy games against it:
  the learner's share of games won; target < 0.50.

Each figure carries ``met`` (true / false) against its target in the JSON (``--out``, default
benchmarks/results/skill.json); the same table is printed as markdown and, with
``--markdown FILE``, written there.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(ROOT))

from agents import codec  # noqa: E402
from arena import zoo  # noqa: E402
from arena.env import ENTRY_POINT  # noqa: E402
from arena.env.core import SwordfightConfig  # noqa: E402
from leaderboard.bradley_terry import fit_bradley_terry  # noqa: E402
from matches.match import (  # noqa: E402
    Entrant,
    EnvSpec,
    MatchResult,
    load_policy,
    pairing_jobs,
    play_match,
)
from matches.series import SeriesSummary, colours, game_seed  # noqa: E402
from matches.tournament import MatchRunner, TournamentError, validate_entrants  # noqa: E402

BASELINES = ("random", "still")
COPY_SUFFIX = " (copy)"  #: a lone champion's sparring copy is named NAME (copy)
BOOTSTRAP = 1000  #: Bradley–Terry bootstrap resamples behind the 95% intervals
HITS_END = "hits_to_win"  #: the env's end reason of a game won by hits


# -- targets -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Target:
    """A figure's target: ``value OP threshold`` (a None value, e.g. an infinite median or a share
    of nothing, is not met)."""

    op: str  #: ">=", "<=" or "<"
    threshold: float
    unit: str = ""  #: shown after the threshold ("s", "Elo")

    def __post_init__(self) -> None:
        if self.op not in (">=", "<=", "<"):
            raise ValueError(f"unknown target operator {self.op!r}")

    def met(self, value: float | None) -> bool:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return False
        if self.op == ">=":
            return value >= self.threshold
        if self.op == "<=":
            return value <= self.threshold
        return value < self.threshold

    def __str__(self) -> str:
        return f"{self.op} {self.threshold:g}" + (f" {self.unit}" if self.unit else "")


TARGETS: dict[str, Target] = {
    "win_rate_vs_random": Target(">=", 0.95),
    "win_rate_vs_still": Target(">=", 0.90),
    "best_win_rate_vs_random": Target(">=", 0.98),
    "best_win_rate_vs_still": Target(">=", 0.98),
    "median_first_hit_s": Target("<=", 3.0, "s"),
    "lost_by_fall": Target("<=", 0.05),
    "ended_by_hits": Target(">=", 0.60),
    "both_hit": Target(">=", 0.30),
    "block_share": Target(">=", 0.25),
    "elo_over_random": Target(">=", 600.0, "Elo"),
    "robust_learner_win_rate": Target("<", 0.50),
}


def figure(key: str, value: float | None, **detail: Any) -> dict[str, Any]:
    """A figure as the JSON holds it: value, target, met, and any detail (counts, ...)."""
    target = TARGETS[key]
    return {"value": value, "target": str(target), "met": target.met(value), **detail}


# -- figures from games ------------------------------------------------------------------------
def _sides(r: MatchResult, name: str) -> tuple[str, str]:
    """(colour of entrant `name`, the other colour) in game `r`."""
    return (r.a_colour, r.b_colour) if r.a == name else (r.b_colour, r.a_colour)


def win_share(results: Sequence[MatchResult], name: str) -> dict[str, Any]:
    """Wins, draws, losses of `name` and its share of games won (draws are not wins)."""
    wins = sum(r.winner_colour == _sides(r, name)[0] for r in results)
    draws = sum(r.winner_colour is None for r in results)
    return {
        "games": len(results),
        "wins": wins,
        "draws": draws,
        "losses": len(results) - wins - draws,
        "win_rate": wins / len(results),
    }


def first_hit(results: Sequence[MatchResult], name: str, dt: float) -> dict[str, Any]:
    """Median seconds to `name`'s first hit, a game without one counting as infinity (None when
    the median is infinite), and the share of games with a hit."""
    steps = [r.first_hit.get(_sides(r, name)[0]) for r in results]
    median = float(np.median([math.inf if s is None else s * dt for s in steps]))
    return {
        "median_s": None if math.isinf(median) else median,
        "hit_share": float(np.mean([s is not None for s in steps])),
    }


def lost_by_fall(results: Sequence[MatchResult], name: str) -> float:
    """Share of games `name` lost by falling: it went down and did not win."""
    lost = []
    for r in results:
        own, _ = _sides(r, name)
        lost.append(bool(r.fell.get(own, False)) and r.winner_colour != own)
    return float(np.mean(lost))


def bout_figures(results: Sequence[MatchResult]) -> dict[str, Any]:
    """Between two champions: the shares of games ended by hits and where both landed a hit, and
    of the blade contacts on either fighter that its shield took (blocks / (blocks + hits
    taken), summed over both sides and all games; None without a contact), and the parts the
    hits landed on (every geom of a fighter but blade and shield is body: its sword's cross-guard,
    ``guard``, too)."""
    blocks = sum(r.blocks[c] for r in results for c in (r.a_colour, r.b_colour))
    hits = sum(r.hits[c] for r in results for c in (r.a_colour, r.b_colour))
    contacts = blocks + hits
    return {
        "games": len(results),
        "ended_by_hits": float(np.mean([r.end_reason == HITS_END for r in results])),
        "both_hit": float(np.mean([min(r.hits.values()) > 0 for r in results])),
        "block_share": blocks / contacts if contacts else None,
        "blocks": blocks,
        "hits": hits,
        "hits_by_part": _parts(
            r.hits_by_part[c] for r in results for c in (r.a_colour, r.b_colour)
        ),
        "end_reasons": _count(r.end_reason for r in results),
    }


def block_share_interval(
    results: Sequence[MatchResult], *, bootstrap: int, seed: int
) -> list[float] | None:
    """The 95% bootstrap interval of `bout_figures`' block share: `bootstrap` resamples of the
    games (with replacement; a game's contacts are not independent of each other), the 2.5th
    and 97.5th percentiles of their shares (None without a contact in any resample). How far
    40 games pin a pair's share down: its target is judged on the share itself."""
    if not results or bootstrap < 1:
        return None
    blocks = np.array([sum(r.blocks[c] for c in (r.a_colour, r.b_colour)) for r in results])
    hits = np.array([sum(r.hits[c] for c in (r.a_colour, r.b_colour)) for r in results])
    draws = np.random.default_rng(seed).integers(len(results), size=(bootstrap, len(results)))
    b, contacts = blocks[draws].sum(axis=1), (blocks + hits)[draws].sum(axis=1)
    shares = b[contacts > 0] / contacts[contacts > 0]
    return [float(x) for x in np.percentile(shares, [2.5, 97.5])] if len(shares) else None


def side_blocks(results: Sequence[MatchResult], name: str) -> dict[str, Any]:
    """Of the blade contacts on `name` in `results`: its blocks, the hits it took and the share
    its shield took (None without a contact): one side of `bout_figures`' block share."""
    blocks = sum(r.blocks[_sides(r, name)[0]] for r in results)
    taken = sum(r.hits[_sides(r, name)[1]] for r in results)
    contacts = blocks + taken
    return {
        "blocks": blocks,
        "hits_taken": taken,
        "share": blocks / contacts if contacts else None,
        "hits_taken_by_part": _parts(r.hits_by_part[_sides(r, name)[1]] for r in results),
    }


def _parts(tallies) -> dict[str, int]:
    """`MatchResult.hits_by_part` tallies summed, the most hit part first."""
    total: Counter[str] = Counter()
    for tally in tallies:
        total.update(tally)
    return dict(total.most_common())


def _count(items) -> dict[str, int]:
    out: dict[str, int] = {}
    for x in items:
        out[x] = out.get(x, 0) + 1
    return out


# -- playing -----------------------------------------------------------------------------------
def pairings(champions: Sequence[Entrant]) -> list[tuple[Entrant, Entrant]]:
    """The round robin among the champions and the baselines (every unordered pair, champions
    first), plus a lone champion against its own copy."""
    players = [*champions, *(Entrant(b, b) for b in BASELINES)]
    out = list(combinations(players, 2))
    if len(champions) == 1:
        c = champions[0]
        out.append((c, Entrant(c.name + COPY_SUFFIX, c.ref, c.kind)))
    return out


def play(
    pairs: Sequence[tuple[Entrant, Entrant]],
    *,
    games: int,
    seed: int,
    workers: int,
    env: EnvSpec,
    max_steps: int | None = None,
    log=print,
) -> list[list[MatchResult]]:
    """``games`` games per pairing, colours alternating, game ``g`` of pairing ``i`` on its own
    seed ``game_seed(seed, i, g)``, played by a `MatchRunner`; the results per pairing, in game
    order. These seeds were this benchmark's own while tournaments played each colour-swapped
    pair on one seed (one game twice, for deterministic policies in the mirror-symmetric env);
    they stay, so that its recorded figures replay."""
    jobs, first = [], 0
    for i, (a, b) in enumerate(pairs):
        series = pairing_jobs(
            a,
            b,
            seed=game_seed(seed, i),
            env=env,
            games=games,
            first_index=first,
            max_steps=max_steps,
            meta={"pairing": i},
        )
        jobs += [dataclasses.replace(j, seed=game_seed(seed, i, g)) for g, j in enumerate(series)]
        first += games
    log = log or (lambda _line: None)
    out: list[list[MatchResult]] = [[] for _ in pairs]
    t0 = time.perf_counter()
    with MatchRunner(workers) as runner:
        for n, result in enumerate(runner.run(jobs), 1):
            out[result.meta["pairing"]].append(result)
            if n % games == 0:
                a, b = pairs[result.meta["pairing"]]
                s = win_share(out[result.meta["pairing"]], a.name)
                log(
                    f"  {a.name} vs {b.name}: {s['wins']}-{s['draws']}-{s['losses']} "
                    f"({n}/{len(jobs)} games, {time.perf_counter() - t0:.0f} s)"
                )
    return out


def _env_dt(env: EnvSpec) -> float:
    e = env.make()
    try:
        return float(e.dt)
    finally:
        e.close()


# -- the benchmark -----------------------------------------------------------------------------
def benchmark(
    champions: Sequence[Entrant],
    *,
    games: int = 40,
    seed: int = 0,
    workers: int = 2,
    max_steps: int | None = None,
    bootstrap: int = BOOTSTRAP,
    env_options: Mapping[str, Any] | None = None,
    log=print,
) -> dict[str, Any]:
    """Every figure but robustness for `champions` (see the module docstring), as plain data.

    ``max_steps`` caps games on the runner's side (tests); None plays the env's own limit.
    ``env_options``: swordfight options other than the defaults (``--env``)."""
    if not champions:
        raise ValueError("no champions: the zoo is empty and no --entrant was given")
    if games < 2:
        raise ValueError(f"games must be >= 2 (both colours), got {games}")
    env = EnvSpec(ENTRY_POINT, dict(env_options or {}))  # the env's defaults unless asked
    clash = {c.name for c in champions} & set(BASELINES)
    if clash:
        raise ValueError(f"a champion may not be named like a baseline: {sorted(clash)}")
    validate_entrants([*champions, *(Entrant(b, b) for b in BASELINES)], env)
    dt = _env_dt(env)
    pairs = pairings(champions)
    t0 = time.perf_counter()
    played = play(
        pairs, games=games, seed=seed, workers=workers, env=env, max_steps=max_steps, log=log
    )
    wall = time.perf_counter() - t0
    by_pair = {(a.name, b.name): res for (a, b), res in zip(pairs, played, strict=True)}
    names = [c.name for c in champions]

    # Bradley–Terry on the round robin (a lone champion's games against its copy are left out:
    # the copy is no other player).
    rr = [
        (r.a, r.b, r.score_a)
        for (a, b), res in by_pair.items()
        if b != a + COPY_SUFFIX
        for r in res
    ]
    fit = fit_bradley_terry(rr, n_bootstrap=bootstrap, rng=seed)
    best = max(names, key=fit.rating)
    ratings = {
        p: {"rating": fit.rating(p), "interval_95": list(fit.interval(p))} for p in fit.players
    }
    gap = fit.rating(best) - fit.rating("random")
    separated = fit.interval(best)[0] > fit.interval("random")[1]
    elo = figure(
        "elo_over_random",
        gap,
        best=best,
        separated=separated,
        ratings=ratings,
        games=len(rr),
        bootstrap=bootstrap,
    )
    elo["met"] = elo["met"] and separated  # the target asks for both

    per_champion = {}
    for name in names:
        vs = {b: by_pair[(name, b)] for b in BASELINES}
        still = vs["still"]
        hit = first_hit(still, name, dt)
        rows = {
            "win_rate_vs_random": figure(
                "win_rate_vs_random", (s := win_share(vs["random"], name))["win_rate"], **s
            ),
            "win_rate_vs_still": figure(
                "win_rate_vs_still", (s := win_share(still, name))["win_rate"], **s
            ),
            "median_first_hit_s": figure(
                "median_first_hit_s", hit["median_s"], hit_share=hit["hit_share"]
            ),
            "lost_by_fall": figure("lost_by_fall", lost_by_fall(still, name)),
        }
        if name == best:
            for opp in BASELINES:
                rows[f"best_win_rate_vs_{opp}"] = figure(
                    f"best_win_rate_vs_{opp}", rows[f"win_rate_vs_{opp}"]["value"]
                )
        per_champion[name] = rows

    bouts, boot = [], {"bootstrap": bootstrap, "seed": seed}
    champion_pairs = [
        (a, b) for (a, b) in by_pair if a in names and (b in names or b == a + COPY_SUFFIX)
    ]
    for a, b in champion_pairs:
        copy = b == a + COPY_SUFFIX
        label = f"{a} vs its own copy (the only champion)" if copy else f"{a} vs {b}"
        bouts.append(_bout_row(label, by_pair[(a, b)], copy=copy, sides=(a, b), **boot))
    if len(champion_pairs) > 1:
        pooled = [r for p in champion_pairs for r in by_pair[p]]
        bouts.append(_bout_row("all champion pairs", pooled, copy=False, **boot))

    summaries = {f"{a} vs {b}": SeriesSummary.of(res).to_dict() for (a, b), res in by_pair.items()}
    return {
        "champions": {c.name: c.ref for c in champions},
        "best": best,
        "single_champion": len(champions) == 1,
        "games_per_figure": games,
        "seed": seed,
        "env": {
            "entry": ENTRY_POINT,
            "config": dict(env_options) if env_options else "defaults",
            "dt_s": dt,
            "max_steps": max_steps,
        },
        "greedy": True,
        "per_champion": per_champion,
        "between_champions": bouts,
        "bradley_terry": elo,
        "pairings": summaries,
        "games_wall_s": round(wall, 1),
        "notes": (
            "win_rate is wins / games (a draw is not a win); median_first_hit_s null means "
            "infinite (more than half the games without a hit, which count as never)"
        ),
    }


def _bout_row(
    label: str,
    results: Sequence[MatchResult],
    *,
    copy: bool,
    sides: Sequence[str] = (),
    bootstrap: int,
    seed: int,
) -> dict[str, Any]:
    f = bout_figures(results)
    interval = block_share_interval(results, bootstrap=bootstrap, seed=seed)
    row = {
        "pair": label,
        "against_own_copy": copy,
        "games": f["games"],
        "ended_by_hits": figure("ended_by_hits", f["ended_by_hits"]),
        "both_hit": figure("both_hit", f["both_hit"]),
        "block_share": figure(
            "block_share",
            f["block_share"],
            blocks=f["blocks"],
            hits=f["hits"],
            interval_95=interval,
        ),
        "hits_by_part": f["hits_by_part"],
        "end_reasons": f["end_reasons"],
    }
    if sides:  # whose shield: each fighter's part of the pair's blocks
        row["block_share"]["by_champion"] = {n: side_blocks(results, n) for n in sides}
    return row


# -- robustness --------------------------------------------------------------------------------
def robustness_config(opponent: str, *, steps: int, seed: int, overrides: Sequence[str] = ()):
    """The config of `arena train ppo --opponent OPPONENT --steps STEPS --seed SEED`, with
    periodic evaluation off (``eval.every=0``: it only rates the learner, and costs time) and any
    further ``--set`` overrides."""
    from arena.training.config import load_config

    return load_config(
        "ppo", None, ["eval.every=0", *overrides], steps=steps, seed=seed, opponent=opponent
    )


def robustness(
    best: Entrant,
    *,
    steps: int,
    games: int,
    seed: int,
    workers: int,
    run_dir: Path,
    overrides: Sequence[str] = (),
    log=print,
) -> dict[str, Any]:
    """Train a fresh PPO learner for `steps` env steps against `best` alone, then play `games`
    greedy games of it against `best`; its share of games won, with the training's cost."""
    from arena.training.trainer import Trainer

    log = log or (lambda _line: None)
    cfg = robustness_config(best.ref, steps=steps, seed=seed, overrides=overrides)
    trainer = Trainer(cfg, run_dir)
    t0, cpu0 = time.perf_counter(), _cpu_seconds()
    last = [0.0]

    def progress(m: Mapping[str, float]) -> bool:
        if m["steps"] - last[0] >= 20_000:
            last[0] = m["steps"]
            log(f"  robustness: {m['steps']:,.0f} steps, {time.perf_counter() - t0:.0f} s")
        return False

    trainer.fit(progress)
    train_wall, train_cpu = time.perf_counter() - t0, _cpu_seconds() - cpu0
    learner = Entrant("learner", str(trainer.run.latest), "checkpoint")
    env = EnvSpec(ENTRY_POINT, {})
    (results,) = play(
        [(learner, best)], games=games, seed=seed + 1, workers=workers, env=env, log=log
    )
    s = win_share(results, "learner")
    return {
        "opponent": best.name,
        "config": cfg.to_dict(),
        "env_steps": int(trainer.agent.steps),
        "train_wall_s": round(train_wall, 1),
        "train_cpu_s": round(train_cpu, 1),
        "learner_win_rate": figure("robust_learner_win_rate", s["win_rate"], **s),
        "summary": SeriesSummary.of(results).to_dict(),
    }


def _cpu_seconds() -> float:
    import resource

    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


# -- the table ---------------------------------------------------------------------------------
def _fmt(key: str, value: float | None) -> str:
    if value is None:
        return "∞" if key == "median_first_hit_s" else "n/a"
    if key == "median_first_hit_s":
        return f"{value:.2f} s"
    if key == "elo_over_random":
        return f"{value:+.0f}"
    return f"{value:.2f}"


def _yes(met: bool) -> str:
    return "**met**" if met else "not met"


def markdown(report: Mapping[str, Any]) -> str:
    """The report's figures as one markdown table: target, who, figure, needed, met."""
    lines = ["| target | who | figure | needed | met |", "|---|---|---:|---|---|"]

    def row(what: str, who: str, key: str, f: Mapping[str, Any], extra: str = "") -> None:
        value = _fmt(key, f["value"]) + (f" ({extra})" if extra else "")
        lines.append(f"| {what} | {who} | {value} | {f['target']} | {_yes(f['met'])} |")

    for name, rows in report["per_champion"].items():
        for opp in BASELINES:
            f = rows[f"win_rate_vs_{opp}"]
            wdl = f"{f['wins']}-{f['draws']}-{f['losses']}"
            row(f"win rate vs `{opp}`", f"`{name}`", "win_rate", f, wdl)
        for opp in BASELINES:
            if f"best_win_rate_vs_{opp}" in rows:
                f = rows[f"best_win_rate_vs_{opp}"]
                row(f"best champion: win rate vs `{opp}`", f"`{name}`", "win_rate", f)
        f = rows["median_first_hit_s"]
        row(
            "median time to first hit vs `still`",
            f"`{name}`",
            "median_first_hit_s",
            f,
            f"a hit in {f['hit_share']:.0%} of games",
        )
        row("games lost by falling vs `still`", f"`{name}`", "lost_by_fall", rows["lost_by_fall"])
    for b in report["between_champions"]:
        who = b["pair"]
        row("games ended by hits", who, "share", b["ended_by_hits"])
        row("games where both land a hit", who, "share", b["both_hit"])
        f = b["block_share"]
        extra = f"{f['blocks']} blocks, {f['hits']} hits"
        if f.get("interval_95"):
            extra += ", 95% {:.2f}..{:.2f}".format(*f["interval_95"])
        for name, side in f.get("by_champion", {}).items():
            extra += f"; `{name}` blocked {side['blocks']} of {side['blocks'] + side['hits_taken']}"
        row("blade contacts on a champion blocked", who, "share", f, extra)
    e = report["bradley_terry"]
    lo, hi = e["ratings"][e["best"]]["interval_95"]
    rlo, rhi = e["ratings"]["random"]["interval_95"]
    row(
        "Bradley–Terry rating over `random`",
        f"`{e['best']}` (best)",
        "elo_over_random",
        e,
        f"95% {lo:.0f}..{hi:.0f} vs random {rlo:.0f}..{rhi:.0f}, "
        f"{'separated' if e['separated'] else 'overlapping'}",
    )
    rob = report.get("robustness")
    if rob is not None:
        f = rob["learner_win_rate"]
        row(
            f"fresh PPO learner ({rob['env_steps']:,} steps vs it) wins",
            f"`{rob['opponent']}`",
            "win_rate",
            f,
            f"{f['wins']}-{f['draws']}-{f['losses']}",
        )
    else:
        lines.append("| fresh PPO learner (200k steps vs it) wins | best | not run | < 0.5 | - |")
    options = report["env"]["config"]
    if options != "defaults":  # `--env`: say so under the table, which judges the defaults
        shown = ", ".join(f"{k}={v!r}" for k, v in options.items())
        lines.append(f"\nA what-if on env options {shown}: the targets are judged on the defaults.")
    return "\n".join(lines) + "\n"


# -- command line ------------------------------------------------------------------------------
def champions_from(refs: Sequence[str] | None) -> list[Entrant]:
    """Entrants from ``--entrant`` references (``zoo:NAME``, a checkpoint, ``NAME=REF``), or
    every champion of the zoo."""
    texts = list(refs) if refs else [c.ref for c in zoo.champions()]
    return [Entrant.parse(zoo.entrant(t)) for t in texts]


def entrants_against(
    p: argparse.ArgumentParser, refs: Sequence[str], opponent: str
) -> tuple[list[Entrant], Entrant]:
    """The entrants and the opponent of a script that plays each entrant against one opponent
    (`guard_follow.py`, `contacts.py`), every checkpoint loaded once before any game: one that
    does not load is a command-line error that names it."""
    entrants = champions_from(refs)
    (against,) = champions_from([opponent])
    try:  # each once (an entrant may be the opponent too), beside `still`: at least two
        named = {e.name: e for e in (*entrants, against, *champions_from(["still"]))}
        validate_entrants(list(named.values()), EnvSpec(ENTRY_POINT, {}))
    except TournamentError as exc:
        p.error(str(exc))
    return entrants, against


def watched_games(entrant: Entrant, opponent: Entrant, games: int, seed: int, watch):
    """``games`` greedy games of ``entrant`` against ``opponent`` in the env's defaults, colours
    alternating (`colours`), game ``g`` on ``game_seed(seed, g)``, one at a time in this
    process, each with the `matches.match.MatchObserver` that ``watch(mine, theirs)`` makes for
    it. Yields ``(mine, theirs, result, observer)`` per game."""
    spec = EnvSpec(ENTRY_POINT, {})
    env = spec.make()  # for the spaces; each game makes its own (`play_match` closes it)
    spaces = {c: (env.observation_space(c), env.action_space(c)) for c in env.possible_agents}
    env.close()
    for g in range(games):
        s = game_seed(seed, g)
        mine, theirs = colours(g)
        observer = watch(mine, theirs)
        policies = [
            load_policy(e, *spaces[c], seed=s) for e, c in ((entrant, mine), (opponent, theirs))
        ]
        r = play_match(spec, *policies, seed=s, a_colour=mine, recorder=observer, names=("a", "b"))
        yield mine, theirs, r, observer


def _cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo): the same weights and seeds can play other games on
    another CPU, whose math kernels round differently (docs/benchmarks.md, "Skill benchmark")."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def _commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--entrant", action="append", help="a champion (repeat; default: the zoo)")
    p.add_argument("--games", type=int, default=40, help="games per figure (per pairing)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2, help="game worker processes")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "skill.json"))
    p.add_argument("--markdown", help="also write the markdown table to this file")
    p.add_argument("--robustness", action="store_true", help="train and play the exploiter")
    p.add_argument("--robust-steps", type=int, default=200_000)
    p.add_argument("--robust-dir", help="the exploiter's run directory (default: a temp folder)")
    p.add_argument("--robust-set", action="append", default=[], help="exploiter override k=v")
    p.add_argument(
        "--env",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a swordfight option off its default (a what-if reading; not with --robustness)",
    )
    args = p.parse_args(argv)
    try:
        env_options = codec.parse_overrides(args.env)
        SwordfightConfig.from_kwargs(**env_options)
    except (TypeError, ValueError) as exc:  # codec.ConfigError is a ValueError
        p.error(f"--env: {exc}")
    if env_options and args.robustness:
        p.error("--robustness trains and plays on the env's defaults: leave out --env")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    try:
        champions = champions_from(args.entrant)
    except zoo.ZooError as exc:
        p.error(str(exc))
    print(f"champions: {', '.join(c.name for c in champions) or 'none'}", flush=True)
    t0 = time.perf_counter()
    try:
        report = benchmark(
            champions,
            games=args.games,
            seed=args.seed,
            workers=args.workers,
            env_options=env_options,
        )
    except ValueError as exc:  # TournamentError included: every bad entrant, one line each
        p.error(str(exc))
    if args.robustness:
        best = next(c for c in champions if c.name == report["best"])
        run_dir = Path(args.robust_dir or tempfile.mkdtemp(prefix="skill-robust-"))
        if args.robust_dir is None:
            run_dir = run_dir / "ppo"
        print(f"robustness: training PPO against {best.name} in {run_dir}", flush=True)
        report["robustness"] = robustness(
            best,
            steps=args.robust_steps,
            games=args.games,
            seed=args.seed,
            workers=args.workers,
            run_dir=run_dir,
            overrides=args.robust_set,
        )
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    report["command"] = "python benchmarks/skill.py " + " ".join(argv or sys.argv[1:])
    report["commit"] = _commit()
    report["machine"] = f"{_cpu_model()}, {platform.machine()}, {os.cpu_count()} CPUs"
    table = markdown(report)
    report["all_met"] = _all_met(report)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1) + "\n")
    if args.markdown:
        Path(args.markdown).write_text(table)
    print(table, flush=True)
    print(f"wrote {args.out} ({report['wall_s']:.0f} s)")
    return report


def _all_met(report: Mapping[str, Any]) -> bool:
    """Whether every figure of the report met its target (robustness too, when it ran)."""
    figs = [f for rows in report["per_champion"].values() for f in rows.values()]
    figs += [b[k] for b in report["between_champions"] for k in TARGETS if k in b]
    figs.append(report["bradley_terry"])
    if "robustness" in report:
        figs.append(report["robustness"]["learner_win_rate"])
    return all(f["met"] for f in figs)


if __name__ == "__main__":
    main()
