"""Default against tuned, both re-evaluated over fresh seeds: `arena tune` as a benchmark.

    python benchmarks/tune.py [--algos sac,ppo] [--envs Pendulum-v1,Hopper-v5] [--swordfight]
        [--trials 20] [--steps sac=20000,ppo=200000] [--reevaluate 3] [--seeds 5]
        [--workers 2] [--pruner median] [--space ALGO=FILE.toml] [--set KEY=VALUE ...]
        [--out benchmarks/results/tune]

For each algorithm and Gymnasium task (and, with ``--swordfight``, PPO on the swordfight env
against the fixed panel ``still``, ``random``, ``zoo:ppo``) it runs one study
(`arena.tuning.tune`: ``--trials`` trials of ``--steps`` env steps, pruned by the median rule),
then trains the defaults and the ``--reevaluate`` best trials again over ``--seeds`` fresh seeds.
The figure is the re-evaluated mean and its 95% interval of the defaults and of the best
re-evaluated configuration ("tuned"), with the search budget beside it: the search's own best
value is not reported as the result, since it is one lucky seed among many.

The verdict: "helped" where the tuned interval lies above the defaults', "worse" where the
tuned mean is below the defaults', else "no clear gain". Each study's folder
(OUT/ALGO-TASK/) holds its summary.json, best.toml and PNGs (optimization history, parameter
importances, learning curves of the re-evaluated configurations); OUT/results.json gathers the
rows (merged by study, with the wall time and load average of each), and the table is printed as
Markdown. ``--set`` overrides go to every study's base config (e.g. ``num_envs=4``).

The issue's full budget (SAC and PPO on Pendulum-v1 and Hopper-v5, 5 seeds) is the default; on
the 2-core development machine only small budgets fit (docs/benchmarks.md says which ran). Not
part of CI.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

DEFAULT_STEPS = {"sac": 20_000, "ppo": 200_000, "ddpg": 20_000, "i2a-ppo": 200_000}
SWORDFIGHT_PANEL = ("still", "random", "zoo:ppo")


def _per_algo(text: str, default: dict[str, Any], cast=int) -> dict[str, Any]:
    """``"sac=20000,ppo=1e5"`` or one value for all -> ``{algo: value}``."""
    out = dict(default)
    for part in filter(None, text.split(",")):
        if "=" in part:
            k, v = part.split("=", 1)
            out[k] = cast(float(v)) if cast is int else cast(v)
        else:
            out = {k: cast(float(part)) if cast is int else cast(part) for k in out}
    return out


def verdict(default: dict[str, float], tuned: dict[str, float]) -> str:
    if tuned["low"] > default["high"]:
        return "helped"
    if tuned["mean"] < default["mean"]:
        return "worse"
    return "no clear gain"


def run_study(algo: str, task: str | None, args: argparse.Namespace, out: Path) -> dict[str, Any]:
    """One study, re-evaluated; its row of the table."""
    from arena.training.config import load_config
    from arena.tuning.tune import TuneOptions, finish, make_spec, search

    steps = args.steps[algo]
    base = load_config(algo, None, args.set, steps=steps, gym_env=task, seed=args.seed)
    name = f"{algo}-{task or 'swordfight'}"
    opts = TuneOptions(
        study=name,
        trials=args.trials,
        out=str(out / name),
        workers=args.workers,
        pruner=args.pruner,
        panel=SWORDFIGHT_PANEL,
        reevaluate=args.reevaluate,
        seeds=args.seeds,
        seed=args.seed,
        space=args.space.get(algo),
    )
    spec = make_spec(base, opts)
    load_before, t0 = list(os.getloadavg()), time.perf_counter()

    def said(t) -> None:
        print(
            f"  {name}: {t.finished}/{args.trials} trials, best {t.best}, pruned {t.pruned}",
            flush=True,
        )

    search(spec, workers=args.workers, on_tally=said, poll_s=30.0)
    t_search = time.perf_counter() - t0
    result = finish(
        spec,
        reevaluate_top=args.reevaluate,
        seeds=args.seeds,
        workers=args.workers,
        on_run=lambda label, s, v: print(f"  {name}: {label} seed {s}: {v:.4g}", flush=True),
    )
    rows = {r.label: r for r in result.rows}
    best = min((r for r in result.rows if r.label != "default"), key=lambda r: r.rank)
    summary = json.loads(Path(result.files["summary"]).read_text())

    def stats(r) -> dict[str, float]:
        return {"mean": r.stats.mean, "low": r.stats.low, "high": r.stats.high, "std": r.stats.std}

    row = {
        "algo": algo,
        "task": task or "swordfight",
        "objective": summary["objective"],
        "budget": summary["budget"],
        "counts": summary["counts"],
        "search_best": result.tally.best,
        "default": stats(rows["default"]),
        "tuned": {**stats(best), "label": best.label, "params": summary["best"]["params"]},
        "tuned_search_rank": best.search_rank,
        "seeds": args.seeds,
        "wall_s": {"search": round(t_search), "total": round(time.perf_counter() - t0)},
        "load": {"before": load_before, "after": list(os.getloadavg())},
        "folder": str(out / name),
    }
    row["verdict"] = verdict(row["default"], row["tuned"])
    return row


def table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| algorithm | task | search budget | defaults (mean, 95% interval) | tuned | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        b = r["budget"]
        budget = (
            f"{b['trials']} trials x {b['steps_per_trial']:,} steps ({r['counts']['PRUNED']} "
            f"pruned; {b['env_steps_searched']:,} steps searched)"
        )

        def cell(s: dict[str, float]) -> str:
            return f"{s['mean']:.4g} [{s['low']:.4g}, {s['high']:.4g}]"

        lines.append(
            f"| {r['algo']} | {r['task']} | {budget} | {cell(r['default'])} | "
            f"{cell(r['tuned'])} ({r['tuned']['label']}) | {r['verdict']} ({r['seeds']} seeds) |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algos", default="sac,ppo")
    parser.add_argument("--envs", default="Pendulum-v1,Hopper-v5")
    parser.add_argument("--swordfight", action="store_true", help="also PPO on the swordfight env")
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--steps", default="")
    parser.add_argument("--reevaluate", type=int, default=3)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--pruner", default="median")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--space", default="", help="ALGO=FILE.toml[,ALGO=FILE.toml]")
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--out", default="benchmarks/results/tune")
    args = parser.parse_args()
    args.steps = _per_algo(args.steps, DEFAULT_STEPS)
    args.space = _per_algo(args.space, {}, cast=str)

    import optuna
    import torch

    torch.set_num_threads(1)  # a trial in this process on one thread, as in each worker
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    studies: list[tuple[str, str | None]] = [
        (a, e)
        for a in filter(None, args.algos.split(","))
        for e in filter(None, args.envs.split(","))
    ]
    if args.swordfight:
        studies.append(("ppo", None))
    results_path = out / "results.json"
    results = json.loads(results_path.read_text()) if results_path.exists() else {}
    for algo, task in studies:
        print(f"{algo} on {task or 'swordfight'}:", flush=True)
        row = run_study(algo, task, args, out)
        results[f"{algo}-{task or 'swordfight'}"] = row
        results_path.write_text(json.dumps(results, indent=1))
    print(table(list(results.values())))


if __name__ == "__main__":
    main()
