"""What a study leaves in its output folder.

OUT/best.toml                  the chosen configuration as a train config
                               (``arena train --config OUT/best.toml``): the best mean after
                               re-evaluation (the defaults, if they won), else the search's best
OUT/summary.json               the budget, the space, every trial, the re-evaluation table
OUT/optimization_history.png   each trial's value and the best so far (Optuna's plot)
OUT/param_importances.png      fANOVA importances of the parameters (Optuna's plot)
OUT/curves.png                 learning curves of the re-evaluated configurations: mean across
                               seeds with a standard-error band (`arena.training.curves`)
OUT/tune.db                    the study (SQLite, unless --storage named another database)
OUT/trials/NNNN/               each trial's run directory
OUT/reeval/LABEL/seed_S/       each re-evaluation run's directory
"""

from __future__ import annotations

import json
import logging
import math
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents import codec
from arena.training import curves
from arena.tuning.objective import objective_metric
from arena.tuning.reevaluation import DEFAULT_LABEL, Row
from arena.tuning.space import apply
from arena.tuning.study import ERROR_ATTR, StudySpec

log = logging.getLogger(__name__)


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def trial_rows(study: Any, spec: StudySpec) -> list[dict[str, Any]]:
    """Every trial as plain data: number, state, value, parameters, steps, run directory."""
    rows = []
    for t in study.get_trials(deepcopy=False):
        rows.append(
            {
                "number": t.number,
                "state": t.state.name,
                "value": _plain(t.value),
                "params": {k: _plain(v) for k, v in spec.space.decode(t.params).items()},
                "steps": t.user_attrs.get("steps"),
                "evaluations": len(t.intermediate_values),
                "retry_of": t.system_attrs.get("failed_trial"),
                "error": t.user_attrs.get(ERROR_ATTR),
                "run_dir": t.user_attrs.get("run_dir"),
            }
        )
    return rows


def choose(study: Any, spec: StudySpec, rows: Sequence[Row]) -> dict[str, Any]:
    """The configuration best.toml holds: the best re-evaluated mean, else the search's best."""
    if rows:
        best = min(rows, key=lambda r: r.rank)
        return {
            "source": "reevaluation",
            "label": best.label,
            "trial": best.trial,
            "params": best.params,
            "value": best.stats.mean,
            "interval": [best.stats.low, best.stats.high],
            "seeds": best.stats.n,
        }
    t = study.best_trial  # (ValueError when no trial completed)
    return {
        "source": "search",
        "label": f"trial_{t.number:04d}",
        "trial": t.number,
        "params": spec.space.decode(t.params),
        "value": t.value,
    }


def write_best(spec: StudySpec, chosen: dict[str, Any], out: Path) -> Path:
    """OUT/best.toml: the base config with the chosen parameters, as `arena train` reads it."""
    cfg = apply(spec.base, chosen["params"])
    how = (
        f"mean {chosen['value']:.4g} over {chosen['seeds']} fresh seeds, 95% interval "
        f"[{chosen['interval'][0]:.4g}, {chosen['interval'][1]:.4g}]"
        if chosen["source"] == "reevaluation"
        else f"the search's best value {chosen['value']:.4g} (one seed, not re-evaluated)"
    )
    header = (
        f"# arena tune {spec.base.algo}, study {spec.name!r}: {chosen['label']}, {how}; "
        f"score {objective_metric(spec.base)} after {spec.base.steps:,} env steps.\n"
        f"# Train it: arena train --config {out / 'best.toml'}\n"
    )
    path = out / "best.toml"
    path.write_text(header + codec.to_toml(cfg.to_dict()))
    return path


def write_summary(
    study: Any, spec: StudySpec, rows: Sequence[Row], chosen: dict[str, Any], out: Path
) -> Path:
    """OUT/summary.json."""
    trials = trial_rows(study, spec)
    finished = [t for t in trials if t["state"] in ("COMPLETE", "PRUNED")]
    budget = {
        "trials": spec.trials,
        "steps_per_trial": spec.base.steps,
        "eval_every": spec.eval_every,
        "env_steps_searched": sum(t["steps"] or 0 for t in finished),
        "reevaluated_configurations": len(rows),
        "seeds_per_configuration": rows[0].stats.n if rows else 0,
        "env_steps_reevaluated": len(rows) * (rows[0].stats.n if rows else 0) * spec.base.steps,
    }
    summary = {
        "study": spec.name,
        "storage": spec.storage,
        "algo": spec.base.algo,
        "task": f"gym:{spec.base.gym_env}" if spec.base.gym_env else "swordfight",
        "objective": objective_metric(spec.base),
        "panel": list(spec.panel) if not spec.base.gym_env else None,
        "pruner": spec.pruner,
        "seed": spec.seed,
        "budget": budget,
        "space": spec.space.to_tables(),
        "counts": {s: sum(t["state"] == s for t in trials) for s in ("COMPLETE", "PRUNED", "FAIL")},
        "best_trial": max(
            (t for t in trials if t["state"] == "COMPLETE"),
            key=lambda t: t["value"],
            default=None,
        ),
        "reevaluation": [r.to_dict() for r in rows],
        "best": {**chosen, "params": {k: _plain(v) for k, v in chosen["params"].items()}},
        "trials": trials,
    }
    path = out / "summary.json"
    path.write_text(json.dumps(_plain_tree(summary), indent=1))
    return path


def _plain_tree(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain_tree(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain_tree(v) for v in value]
    return _plain(value)


def write_plots(study: Any, spec: StudySpec, rows: Sequence[Row], out: Path) -> list[Path]:
    """The PNGs: optimization history, parameter importances (needs two complete trials and a
    parameter that varied), learning curves of the re-evaluated configurations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna
    from optuna.visualization import matplotlib as ovm

    written = []
    for name, draw in (
        ("optimization_history.png", ovm.plot_optimization_history),
        ("param_importances.png", ovm.plot_param_importances),
    ):
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                ax = draw(study)
            for w in caught:  # e.g. too few trials for importances: say so, as a log line
                if not issubclass(w.category, optuna.exceptions.ExperimentalWarning):
                    log.warning("%s: %s", name, w.message)
            fig = ax.figure if hasattr(ax, "figure") else ax[0].figure
            fig.set_size_inches(7, 4.5)
            fig.savefig(out / name, dpi=90, bbox_inches="tight")
            plt.close(fig)
            written.append(out / name)
        except (ValueError, RuntimeError, ZeroDivisionError) as exc:  # too few trials for it
            log.warning("no %s: %s", name, exc)
    if rows:
        groups = {
            ("defaults" if r.label == DEFAULT_LABEL else r.label): list(r.run_dirs) for r in rows
        }
        metric = objective_metric(spec.base)
        metrics = [metric, "train/episode_return"]
        curves.plot(
            groups,
            metrics,
            out / "curves.png",
            window={"train/episode_return": 10},  # evaluations are means already
            title=f"{spec.base.algo}: re-evaluated over {rows[0].stats.n} seeds "
            f"({spec.base.steps:,} env steps each)",
        )
        written.append(out / "curves.png")
    return written
