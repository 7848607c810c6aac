"""Re-evaluation: the best trials' configurations and the control trained again on fresh seeds.

The best trial of a search is often a lucky seed. So the top K complete trials' parameters and
the defaults (the study's base config: the agent's defaults with the user's options, the
control) each train again with S seeds that no trial used (``seed + 1 ... seed + S``), to the
same steps, unpruned. A configuration's result is the mean of its S final scores with their
standard deviation and a 95% Student-t interval; its rank after re-evaluation can differ from
its rank in the search, and the table shows both.

Runs go to OUT/reeval/LABEL/seed_S; each leaves a ``result.json`` when it ends, so a stopped
re-evaluation starts again with the runs it has not finished.
"""

from __future__ import annotations

import json
import math
import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from arena.tuning.objective import run_scored
from arena.tuning.study import StudySpec

#: Two-sided 95% Student-t quantiles t(0.975, df) for df = 1 ... 30.
T_975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip
DEFAULT_LABEL = "default"


def t_quantile(df: int) -> float:
    """t(0.975, df); above 30 degrees of freedom, the normal's 1.96."""
    return T_975[df - 1] if df <= len(T_975) else 1.96


@dataclass(frozen=True)
class Stats:
    """Mean, standard deviation and a 95% interval of a sample."""

    n: int
    mean: float
    std: float  #: sample standard deviation (ddof 1; 0 for one value)
    low: float  #: 95% interval, mean -/+ t(0.975, n-1) * std / sqrt(n) (the mean for n = 1)
    high: float

    @classmethod
    def of(cls, values: Sequence[float]) -> Stats:
        n = len(values)
        if n == 0:
            return cls(0, math.nan, math.nan, math.nan, math.nan)
        mean = sum(values) / n
        std = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else 0.0
        half = t_quantile(n - 1) * std / math.sqrt(n) if n > 1 else 0.0
        return cls(n, mean, std, mean - half, mean + half)


@dataclass(frozen=True)
class Candidate:
    """A configuration to re-evaluate: the control or a trial's parameters."""

    label: str  #: ``default`` or ``trial_NNNN``
    params: dict[str, Any]
    trial: int | None = None
    search_value: float | None = None
    search_rank: int | None = None  #: 1 = the search's best


@dataclass(frozen=True)
class Row:
    """One configuration's line of the re-evaluation table."""

    label: str
    trial: int | None
    params: dict[str, Any]
    search_value: float | None
    search_rank: int | None
    values: tuple[float, ...]  #: the final score of each seed
    seeds: tuple[int, ...]
    stats: Stats
    rank: int  #: 1 = the best mean after re-evaluation
    run_dirs: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["params"] = {k: list(v) if isinstance(v, tuple) else v for k, v in self.params.items()}
        return d


def candidates(study: Any, space: Any, top_k: int) -> list[Candidate]:
    """The control, then the `top_k` best complete trials (best first), with their ranks."""
    from optuna.trial import TrialState

    done = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE]
    done.sort(key=lambda t: (_descending(t.value), t.number))
    out = [Candidate(DEFAULT_LABEL, {})]
    for rank, t in enumerate(done[:top_k], 1):
        out.append(
            Candidate(f"trial_{t.number:04d}", space.decode(t.params), t.number, t.value, rank)
        )
    return out


def _descending(value: float | None) -> float:
    """A sort key: the largest first, NaN and None last."""
    return -value if value is not None and math.isfinite(value) else math.inf


def reeval_seeds(seed: int, seeds: int) -> list[int]:
    """Seeds no trial trained with (trials use ``seed``)."""
    return [seed + 1 + i for i in range(seeds)]


def _run(spec: StudySpec, params: dict[str, Any], seed: int, run_dir: str) -> dict[str, Any]:
    """One re-evaluation run (its result is read back from ``result.json`` on a restart)."""
    done = Path(run_dir) / "result.json"
    if done.exists():
        return json.loads(done.read_text())
    result = run_scored(spec.trial_config(params, seed=seed), run_dir)
    out = {"value": result.value, "steps": result.steps, "curve": result.curve}
    done.write_text(json.dumps(out))
    return out


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def reevaluate(
    spec: StudySpec,
    cands: Sequence[Candidate],
    seeds: int,
    *,
    workers: int = 1,
    on_run: Callable[[str, int, float], None] | None = None,
) -> list[Row]:
    """Train each candidate with `seeds` fresh seeds (`workers` processes at a time); rows in
    the order of `cands`, ranked by mean. ``on_run(label, seed, value)`` hears of each run."""
    jobs = [
        (c, s, str(Path(spec.out) / "reeval" / c.label / f"seed_{s}"))
        for c in cands
        for s in reeval_seeds(spec.seed, seeds)
    ]
    results: dict[tuple[str, int], dict[str, Any]] = {}
    if workers <= 1:
        for c, s, run_dir in jobs:
            results[c.label, s] = _run(spec, c.params, s, run_dir)
            if on_run:
                on_run(c.label, s, results[c.label, s]["value"])
    else:
        ctx = multiprocessing.get_context("spawn")  # no fork of a process holding torch threads
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_one_thread) as pool:
            futures = {pool.submit(_run, spec, c.params, s, d): (c.label, s) for c, s, d in jobs}
            for future in as_completed(futures):
                key = futures[future]
                results[key] = future.result()
                if on_run:
                    on_run(*key, results[key]["value"])
    stats = {
        c.label: Stats.of([results[c.label, s]["value"] for s in reeval_seeds(spec.seed, seeds)])
        for c in cands
    }
    order = sorted(cands, key=lambda c: _descending(stats[c.label].mean))
    ranks = {c.label: i for i, c in enumerate(order, 1)}
    rows = []
    for c in cands:
        ss = reeval_seeds(spec.seed, seeds)
        rows.append(
            Row(
                c.label,
                c.trial,
                c.params,
                c.search_value,
                c.search_rank,
                tuple(results[c.label, s]["value"] for s in ss),
                tuple(ss),
                stats[c.label],
                ranks[c.label],
                tuple(d for cc, s, d in jobs if cc.label == c.label),
            )
        )
    return rows
