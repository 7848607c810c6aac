"""Rebuild the champion zoo (arena/zoo/) from nothing: train, evaluate, ship.

    python benchmarks/build_zoo.py                       # every recipe, into the package's zoo
    python benchmarks/build_zoo.py --only ppo --resume   # continue runs/zoo/ppo where it stopped

For each entry of `RECIPES`: train with `arena.training.trainer.Trainer` on the config that
`arena train ALGO --set ...` would build (`arena.training.config.load_config`) into
``RUNS/NAME`` (``--resume`` continues a run directory that exists, within the same budget),
play ``--games`` greedy games of the final checkpoint against `random` and against `still`
(`arena.training.evaluation.evaluate_checkpoint`, in the env the run trained in), copy the
checkpoint to ``ZOO/NAME.pt`` and write its manifest entry (`arena.zoo.Champion`): the config,
seed, env options, env steps, CPU and wall time of the training (summed over resumes), the git
commit and the figures. ``--zoo`` (default: ``$ARENA_ZOO_DIR`` or the package's folder) builds a
zoo elsewhere.

CPU time is this process's (`time.process_time`) plus its finished child processes'
(`resource.getrusage`), i.e. the learner and its collector processes.
"""

from __future__ import annotations

import argparse
import json
import logging
import resource
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from arena import zoo
from arena.cli.common import sigterm_as_ctrl_c
from arena.training.config import load_config, resume_config
from arena.training.evaluation import evaluate_checkpoint
from arena.training.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]
BUDGET_FILE = "zoo_build.json"  #: RUN_DIR/zoo_build.json: CPU and wall seconds so far


@dataclass(frozen=True)
class Recipe:
    """How one champion is trained: ``arena train ALGO --seed SEED --set OVERRIDE ...`` for a
    budget of env steps or of wall minutes (whichever is given; both: whichever ends first)."""

    name: str  #: played as zoo:NAME
    algo: str  #: registry name
    overrides: tuple[str, ...] = ()  #: `arena train --set` overrides (key=value)
    seed: int = 0
    steps: int | None = None  #: budget in env steps
    minutes: float | None = None  #: budget in wall minutes of training


RECIPES: tuple[Recipe, ...] = (
    # `arena train ppo` (pool, standing stage, shaping anneal, evaluation) with PPO kept inside
    # its trust region, and a drill before bouts: fights start at 1.5 m against `still` (strike
    # a standing target) and the start moves out 0.1 m each time the learner beats `still` in
    # the trainer's probe games, every 25k steps; once the start is the env's own 2.5 m the
    # opponents are the pool's. Two collector processes; 1.4M env steps (about 1 CPU-hour here).
    Recipe(
        "ppo",
        "ppo",
        overrides=(
            "agent.target_kl=0.02",
            "curriculum.start_distance_from=1.5",
            "curriculum.distance_rule=wins",
            "curriculum.probe_every=25000",
            "curriculum.drill_opponent=still",
            "eval.every=250000",
            "workers=2",
        ),
        steps=1_400_000,
    ),
    # I2A-PPO is PPO with an imagination core: the same drill recipe and budget.
    Recipe(
        "i2a-ppo",
        "i2a-ppo",
        overrides=(
            "agent.target_kl=0.02",
            "curriculum.start_distance_from=1.5",
            "curriculum.distance_rule=wins",
            "curriculum.probe_every=25000",
            "curriculum.drill_opponent=still",
            "eval.every=250000",
            "workers=2",
        ),
        steps=1_400_000,
    ),
    # SAC: the same drill, at half an update per env step (twice the env steps of the default
    # 1.0 in the same CPU time), from one process (the learner steps its own matches).
    Recipe(
        "sac",
        "sac",
        overrides=(
            "agent.utd_ratio=0.5",
            "curriculum.start_distance_from=1.5",
            "curriculum.distance_rule=wins",
            "curriculum.probe_every=25000",
            "curriculum.drill_opponent=still",
            "eval.every=100000",
        ),
        steps=300_000,
    ),
)


def _cpu_seconds() -> float:
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def _commit() -> str:
    """``git rev-parse HEAD`` of this checkout, with ``+dirty`` if it has uncommitted changes."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def train(recipe: Recipe, run_dir: Path, resume: bool, extra: list[str]) -> Trainer:
    """Train (or continue) the recipe's run until its budget is spent; return the trainer."""
    budget_path = run_dir / BUDGET_FILE
    used = json.loads(budget_path.read_text()) if budget_path.exists() else {}
    cpu0, wall0 = used.get("cpu_seconds", 0.0), used.get("wall_seconds", 0.0)
    steps = recipe.steps if recipe.steps is not None else 10**12  # a time budget alone
    if (run_dir / "config.toml").exists():
        if not resume:
            raise SystemExit(f"{run_dir} holds a run; pass --resume to continue it")
        trainer = Trainer(resume_config(run_dir, [f"steps={steps}", *extra]), run_dir, resume=True)
    else:
        overrides = [*recipe.overrides, *extra]
        cfg = load_config(recipe.algo, None, overrides, steps=steps, seed=recipe.seed)
        trainer = Trainer(cfg, run_dir)
    budget = float("inf") if recipe.minutes is None else recipe.minutes * 60 - wall0
    cpu_start, start = _cpu_seconds(), time.perf_counter()

    def progress(m: dict[str, float]) -> bool:
        used = time.perf_counter() - start
        print(
            f"{recipe.name}: steps {m['steps']:>10,.0f}  {(wall0 + used) / 60:6.1f} min  "
            f"win {m.get('selfplay/win_rate', float('nan')):.2f}  "
            f"elo {m.get('elo/learner', 0):.0f}",
            flush=True,
        )
        return used >= budget

    try:
        if trainer.progress_steps < steps and budget > 0:
            with sigterm_as_ctrl_c():  # `kill PID` stops it as Ctrl-C does: checkpoint saved
                trainer.fit(progress)
    finally:  # an interrupted build keeps its budget too, so that --resume goes on counting
        used = {
            "cpu_seconds": cpu0 + _cpu_seconds() - cpu_start,
            "wall_seconds": wall0 + time.perf_counter() - start,
        }
        budget_path.write_text(json.dumps(used, indent=1))
    return trainer


def evaluate(checkpoint: str, games: int, seed: int, env: dict, max_steps: int) -> dict:
    """Greedy games against each baseline: ``{"random": report, "still": report, "eval": how}``."""
    figures: dict = {
        opp: evaluate_checkpoint(
            checkpoint,
            opponent=opp,
            episodes=games,
            seed=seed,
            max_steps=max_steps,
            env_config=env,
        )
        for opp in ("random", "still")
    }
    figures["eval"] = {"games": games, "seed": seed, "max_steps": max_steps, "greedy": True}
    return figures


def build(recipe: Recipe, args: argparse.Namespace) -> zoo.Champion:
    """One champion: train, evaluate, copy the checkpoint into the zoo, write its entry."""
    run_dir = Path(args.runs) / recipe.name
    trainer = train(recipe, run_dir, args.resume, args.set)
    cfg = trainer.config
    used = json.loads((run_dir / BUDGET_FILE).read_text())
    figures = evaluate(str(trainer.run.latest), args.games, cfg.seed + 1, cfg.env, args.max_steps)
    where = Path(args.zoo)
    where.mkdir(parents=True, exist_ok=True)
    file = f"{recipe.name}.pt"
    commit = _commit()  # before the copy: a champion shipped into the package dirties it
    shutil.copyfile(trainer.run.latest, where / file)
    champion = zoo.Champion(
        name=recipe.name,
        algorithm=cfg.algo,
        file=file,
        config=cfg.to_dict(),
        seed=cfg.seed,
        env_config=dict(cfg.env),
        env_steps=int(trainer.agent.steps),
        cpu_seconds=round(used["cpu_seconds"], 1),
        wall_seconds=round(used["wall_seconds"], 1),
        commit=commit,
        figures=figures,
        folder=where,
    )
    zoo.write_entry(champion, where)
    return champion


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", action="append", help="build this champion only (repeat)")
    parser.add_argument("--games", type=int, default=40, help="evaluation games per baseline")
    parser.add_argument("--max-steps", type=int, default=1000, help="env steps per eval game")
    parser.add_argument("--minutes", type=float, help="override every recipe's budget (minutes)")
    parser.add_argument("--steps", type=int, help="override every recipe's budget (env steps)")
    parser.add_argument("--runs", default="runs/zoo", help="run directories go here")
    parser.add_argument("--zoo", default=str(zoo.folder()), help="the zoo folder to write")
    parser.add_argument("--resume", action="store_true", help="continue run directories")
    parser.add_argument("--set", action="append", default=[], help="extra override key=value")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    known = {r.name for r in RECIPES}
    unknown = set(args.only or []) - known
    if unknown:
        parser.error(f"no recipe {', '.join(sorted(unknown))} (recipes: {', '.join(known)})")
    for recipe in RECIPES:
        if args.only and recipe.name not in args.only:
            continue
        if args.minutes is not None or args.steps is not None:
            recipe = Recipe(
                recipe.name, recipe.algo, recipe.overrides, recipe.seed, args.steps, args.minutes
            )
        try:
            champion = build(recipe, args)
        except KeyboardInterrupt:
            raise SystemExit(f"interrupted: {recipe.name} saved; --resume continues it") from None
        print(
            f"{champion.ref}: {champion.env_steps:,} env steps, "
            f"{champion.cpu_seconds / 60:.1f} CPU min; {champion.headline()}",
            flush=True,
        )


if __name__ == "__main__":
    main()
