"""Learning curves of runs (their RUN_DIR/metrics.jsonl), smoothed and grouped: `arena plot`, and
the curves `arena tune` draws of its re-evaluated configurations.

- **Series.** A metric's finite values against env steps (``steps``) or wall time
  (``time/elapsed``, see `arena.training.metrics`; older runs: the batches' ``time/fps`` summed
  up). Train metrics have a value per batch; evaluation metrics (``eval/return``,
  ``eval/score_vs_*``) only where an evaluation was played.
- **Smoothing** over ``w`` points of each run's own series: a trailing rolling mean
  (`rolling_mean`) or an exponential moving average of span ``w`` (`ema`); ``w = 1`` leaves the
  series as it is. Missing values (NaN) are skipped, not counted as zeros.
- **Groups.** Runs of one configuration (equal ``config.toml`` but for the seed) form a group:
  its curve is the mean across runs, on the steps where every run has been, with a band of
  the standard error of that mean or the runs' min-max.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from agents import codec
from agents.errors import ArenaError
from arena.training.metrics import ELAPSED

X = Literal["steps", "time"]
Smoother = Literal["rolling", "ema"]
Band = Literal["se", "minmax", "none"]
#: The config keys that do not make two runs different configurations.
NOT_CONFIGURATION = frozenset({"seed", "workers", "device"})


class CurveError(ArenaError, ValueError):
    """A run cannot be read or has nothing to draw (named in the message)."""


def read_metrics(run_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of RUN_DIR/metrics.jsonl (a line cut short by a crash is skipped)."""
    path = Path(run_dir) / "metrics.jsonl"
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise CurveError(f"no metrics in {run_dir}: {exc}") from None
    rows = []
    for line in lines:
        try:
            rows.append(json.loads(line))
        except ValueError:
            continue
    return rows


def series(
    rows: Sequence[Mapping[str, Any]], metric: str, x: X = "steps"
) -> tuple[np.ndarray, np.ndarray]:
    """``(x, y)`` of `metric`'s finite values in `rows`, x in env steps or wall seconds."""
    xs, ys, clock, last_steps = [], [], 0.0, 0.0
    for row in rows:
        steps = float(row.get("steps", last_steps))
        fps = row.get("time/fps")
        if isinstance(fps, int | float) and fps > 0:  # (runs written before time/elapsed)
            clock += max(steps - last_steps, 0.0) / fps
        last_steps = steps
        value = row.get(metric)
        if not isinstance(value, int | float) or not math.isfinite(value):
            continue
        if x == "time":
            elapsed = row.get(ELAPSED)
            xs.append(float(elapsed) if isinstance(elapsed, int | float) else clock)
        else:
            xs.append(steps)
        ys.append(float(value))
    return np.asarray(xs, float), np.asarray(ys, float)


def rolling_mean(y: np.ndarray, w: int) -> np.ndarray:
    """Trailing mean over the last `w` points (fewer at the start), NaN-aware."""
    if w < 1:
        raise CurveError(f"smoothing window must be >= 1, got {w}")
    y = np.asarray(y, float)
    out = np.full_like(y, np.nan)
    for i in range(len(y)):
        window = y[max(0, i - w + 1) : i + 1]
        if np.isfinite(window).any():
            out[i] = np.nanmean(window)
    return out


def ema(y: np.ndarray, w: int) -> np.ndarray:
    """Exponential moving average of span `w`: ``s_t = a * y_t + (1 - a) * s_{t-1}`` with
    ``a = 2 / (w + 1)``, started at the first value; a NaN keeps the previous average."""
    if w < 1:
        raise CurveError(f"smoothing window must be >= 1, got {w}")
    y = np.asarray(y, float)
    a, s = 2.0 / (w + 1), math.nan
    out = np.empty_like(y)
    for i, v in enumerate(y):
        if math.isfinite(v):
            s = v if math.isnan(s) else a * v + (1 - a) * s
        out[i] = s
    return out


def smooth(y: np.ndarray, w: int, method: Smoother = "rolling") -> np.ndarray:
    """`rolling_mean` or `ema` of `y` over `w` points."""
    if method not in ("rolling", "ema"):
        raise CurveError(f"smoothing is rolling or ema, got {method!r}")
    return rolling_mean(y, w) if method == "rolling" else ema(y, w)


@dataclass(frozen=True)
class GroupCurve:
    """A group's curve: the mean across its runs and the band, on a common x grid."""

    label: str
    runs: int
    x: np.ndarray
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray


def aggregate(
    curves: Sequence[tuple[np.ndarray, np.ndarray]], label: str, band: Band = "se"
) -> GroupCurve:
    """The mean of (already smoothed) curves where all of them have been: on the union of
    their x values inside the common range, each run linearly interpolated; the band is the
    standard error of the mean (``se``, none for one run), the runs' ``minmax`` or ``none``."""
    curves = [(x, y) for x, y in curves if len(x)]
    if not curves:
        raise CurveError(f"{label}: nothing to draw")
    lo = max(float(x[0]) for x, _ in curves)
    hi = min(float(x[-1]) for x, _ in curves)
    grid = np.unique(np.concatenate([x[(x >= lo) & (x <= hi)] for x, _ in curves]))
    if not len(grid):  # runs that do not overlap: each on its own x
        grid = np.unique(np.concatenate([x for x, _ in curves]))
    ys = np.stack([np.interp(grid, x, y) for x, y in curves])  # (runs, points)
    mean = ys.mean(axis=0)
    if band == "minmax":
        low, high = ys.min(axis=0), ys.max(axis=0)
    elif band == "se" and len(ys) > 1:
        se = ys.std(axis=0, ddof=1) / math.sqrt(len(ys))
        low, high = mean - se, mean + se
    elif band in ("se", "none"):
        low = high = mean
    else:
        raise CurveError(f"band is se, minmax or none, got {band!r}")
    return GroupCurve(label, len(ys), grid, mean, low, high)


def group_runs(run_dirs: Sequence[str | os.PathLike]) -> dict[str, list[Path]]:
    """Runs grouped by configuration (their ``config.toml`` but for the seed), in the order
    given; a group is labelled by its runs' common folder (``reeval/trial_7`` for
    ``reeval/trial_7/seed_*``), else by its first run."""
    keyed: dict[str, list[Path]] = {}
    for run in map(Path, run_dirs):
        config = run / "config.toml"
        if config.exists():
            data = {k: v for k, v in codec.read_toml(config).items() if k not in NOT_CONFIGURATION}
            key = json.dumps(data, sort_keys=True, default=str)
        else:
            key = str(run.resolve())
        keyed.setdefault(key, []).append(run)
    groups: dict[str, list[Path]] = {}
    for runs in keyed.values():
        label = str(runs[0])
        if len(runs) > 1:
            common = os.path.commonpath([str(r) for r in runs])
            label = common if common not in ("", ".", "/") else f"{runs[0]} +{len(runs) - 1}"
        while label in groups:
            label += "'"
        groups[label] = runs
    return groups


def default_metric(run_dirs: Sequence[str | os.PathLike]) -> str:
    """``eval/return`` where the runs have it (Gymnasium tasks), else
    ``eval/score_vs_baselines`` (swordfight evaluations), else ``train/episode_return``."""
    seen: set[str] = set()
    for run in run_dirs:
        for row in read_metrics(run):
            seen |= {k for k, v in row.items() if isinstance(v, int | float)}
    for metric in ("eval/return", "eval/score_vs_baselines"):
        if metric in seen:
            return metric
    return "train/episode_return"


def group_curves(
    groups: Mapping[str, Sequence[str | os.PathLike]],
    metric: str,
    *,
    window: int = 1,
    method: Smoother = "rolling",
    band: Band = "se",
    x: X = "steps",
) -> list[GroupCurve]:
    """One `GroupCurve` of `metric` per group of runs, each run smoothed first."""
    out = []
    for label, runs in groups.items():
        curves = []
        for run in runs:
            xs, ys = series(read_metrics(run), metric, x)
            if len(xs):
                curves.append((xs, smooth(ys, window, method)))
        if not curves:
            raise CurveError(f"no {metric!r} in {', '.join(map(str, runs))}")
        out.append(aggregate(curves, label, band))
    return out


def plot(
    groups: Mapping[str, Sequence[str | os.PathLike]],
    metrics: Sequence[str],
    to: str | os.PathLike,
    *,
    window: int | Mapping[str, int] = 1,
    method: Smoother = "rolling",
    band: Band = "se",
    x: X = "steps",
    title: str | None = None,
) -> dict[str, list[GroupCurve]]:
    """Draw one panel per metric, one line (and band) per group, to the PNG `to`; return the
    curves drawn, by metric. ``window`` may differ per metric (a mapping; 1 where missing)."""
    import matplotlib

    matplotlib.use("Agg")  # files only, whatever the display
    import matplotlib.pyplot as plt

    windows = {m: window.get(m, 1) if isinstance(window, Mapping) else window for m in metrics}
    drawn = {
        m: group_curves(groups, m, window=windows[m], method=method, band=band, x=x)
        for m in metrics
    }
    fig, axes = plt.subplots(1, len(metrics), figsize=(6 * len(metrics), 4), squeeze=False)
    for ax, (metric, curves) in zip(axes[0], drawn.items(), strict=True):
        for c in curves:
            (line,) = ax.plot(c.x, c.mean, label=f"{c.label} (n={c.runs})")
            if band != "none" and c.runs > 1:
                ax.fill_between(c.x, c.low, c.high, color=line.get_color(), alpha=0.2, lw=0)
        smoothing = f", {method} {windows[metric]}" if windows[metric] > 1 else ""
        spread = {"se": ", band: standard error", "minmax": ", band: min-max"}.get(band, "")
        ax.set_title(f"{metric}{smoothing}{spread}", fontsize=10)
        ax.set_xlabel("env steps" if x == "steps" else "wall time (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    Path(to).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(to, dpi=90)
    plt.close(fig)
    return drawn
