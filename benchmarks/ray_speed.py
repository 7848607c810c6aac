"""Ray against the process pool: match throughput, where the 2-worker speed-up goes, the cost
per task and per stored match, and self-play collection on Ray actors (not CI).

    python benchmarks/ray_speed.py [--jobs 16] [--steps 200] [--train-steps 8192]

Measured side by side in one run, on a local Ray of this machine's cores (run it on a quiet
machine; the figures of a loaded one are noisy):

- matches/s with 1 and 2 workers on the process pool (`MatchRunner`) and on Ray tasks
  (`matches.distributed.RayExecutor`; 1 worker: tasks of 2 CPUs, so one runs at a time), warmed
  up; Ray's overhead against the pool at 2 workers (target <= 10%) and each one's 2-worker
  speed-up over 1 (target >= 1.8x);
- where the speed-up goes: the mean time a worker spends in one match (``MatchResult.wall_s``)
  at 1 and at 2 workers; their ratio is the speed-up the cores allow (two games slowing each
  other down on shared cores, caches and memory, with the driver and anything else running),
  the rest is dispatch;
- a no-op Ray task's round trip, and the driver's cost per stored match (one SQLite transaction
  with its Elo update, `leaderboard.store.Store.record_match`): the two numbers the cluster
  estimate in docs/benchmarks.md starts from;
- self-play env steps/s of `arena train ppo` with 2 collector processes, with 2 Ray collectors
  (``--ray local --workers 2``) and with the env in the learner's process (``--workers 0``).

Matches are `random` vs `random` with the knockdown rule off and ``hits_to_win`` out of reach, so
every match lasts ``--steps`` env steps. Writes benchmarks/results/ray_speed.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

from matches.match import Entrant, EnvSpec, MatchJob
from matches.tournament import MatchRunner

RESULTS = Path(__file__).parent / "results" / "ray_speed.json"


def jobs(spec: EnvSpec, n: int, first_seed: int = 0) -> list[MatchJob]:
    a, b = Entrant.parse("random"), Entrant.parse("random")
    return [MatchJob(i, a, b, seed=first_seed + i, env=spec) for i in range(n)]


def throughput(spec: EnvSpec, n: int, runner: MatchRunner, warm: int) -> dict[str, float]:
    """Matches/s over `n` matches after `warm` warm-up matches, and the mean worker time per
    match."""
    list(runner.run(jobs(spec, warm, first_seed=10_000)))  # start and warm every worker
    t0 = time.perf_counter()
    results = list(runner.run(jobs(spec, n)))
    elapsed = time.perf_counter() - t0
    assert len(results) == n
    return {
        "matches_per_s": n / elapsed,
        "match_s": statistics.fmean(r.wall_s for r in results),
    }


def task_round_trip_ms(repeats: int = 200) -> float:
    """The median wall time of a no-op Ray task, submit to result."""
    import ray

    @ray.remote(num_cpus=1)
    def nothing() -> None:
        return None

    ray.get([nothing.remote() for _ in range(8)])  # workers started
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        ray.get(nothing.remote())
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def store_ms_per_match(n: int = 300) -> float:
    """The driver's cost of one stored match: `Store.record_match` (a transaction with both
    players' Elo updates), on a file in the temp folder."""
    from leaderboard.store import Store

    with tempfile.TemporaryDirectory() as tmp, Store(Path(tmp) / "league.db") as store:
        a = store.add_player("a", algorithm="random").id
        b = store.add_player("b", algorithm="random").id
        t = store.create_tournament("bench", "round_robin", 0, {})
        t0 = time.perf_counter()
        for i in range(n):
            store.record_match(
                red_id=a, blue_id=b, result="draw", tournament_id=t.id, round=0,
                schedule_index=i, seed=i, score_red=1, score_blue=1, steps=200,
            )  # fmt: skip
        return 1e3 * (time.perf_counter() - t0) / n


def selfplay_fps(steps: int, workers: int, ray_resources=None, runner=None) -> float:
    """Env steps/s of PPO self-play training (mean over batches after the first), evaluation
    and snapshots off, so the loop measured is collection + learning."""
    from arena.training.config import load_config
    from arena.training.trainer import Trainer

    cfg = load_config(
        "ppo",
        None,
        ["frames_per_batch=2048", "eval.every=0", "pool.snapshot_every=100000000"],
        steps=steps,
        num_envs=8,
        workers=workers,
    )
    fps = []
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, Path(tmp) / "run", ray=ray_resources, runner=runner)
        trainer.fit(lambda m: fps.append(m["time/fps"]) and None)
    return statistics.fmean(fps[1:]) if len(fps) > 1 else math.nan


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="arena.swordfight_v0")
    p.add_argument("--jobs", type=int, default=16, help="matches per throughput measurement")
    p.add_argument("--steps", type=int, default=200, help="env steps per match")
    p.add_argument("--train-steps", type=int, default=8192, help="env steps per training run")
    p.add_argument("--note", default="", help="recorded with the figures (e.g. 'loaded')")
    args = p.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from agents.training import RAY_COLLECTOR_RESOURCES
    from matches.distributed import RayExecutor, ray_session

    spec = EnvSpec(
        args.env, {"max_steps": args.steps, "hits_to_win": 10**6, "knockdown_height": 0.0}
    )
    cores = os.cpu_count() or 1
    out: dict = {"cores": cores, "jobs": args.jobs, "steps_per_match": args.steps}
    out["note"] = args.note
    with MatchRunner(1) as r:
        out["pool_1"] = throughput(spec, args.jobs, r, warm=1)
    with MatchRunner(2) as r:
        out["pool_2"] = throughput(spec, args.jobs, r, warm=2)
    out["train_fps_local_0"] = selfplay_fps(args.train_steps, 0)
    out["train_fps_pool_2"] = selfplay_fps(args.train_steps, 2)
    t0 = time.perf_counter()
    with (
        tempfile.TemporaryDirectory(prefix="ray-") as tmp,
        ray_session("local", num_cpus=2, temp_dir=tmp),
    ):
        out["ray_init_s"] = time.perf_counter() - t0
        out["ray_task_round_trip_ms"] = task_round_trip_ms()
        one = RayExecutor(num_cpus=2)  # one task at a time on the 2 CPUs
        out["ray_1"] = throughput(spec, args.jobs, MatchRunner(1, executor=one), warm=2)
        one.shutdown()
        two = RayExecutor()
        out["ray_2"] = throughput(spec, args.jobs, MatchRunner(2, executor=two), warm=2)
        # The evaluation runner is unused (eval.every=0); the collectors share the 2 CPUs.
        resources = {**RAY_COLLECTOR_RESOURCES, "num_cpus": 0.5}
        out["train_fps_ray_2"] = selfplay_fps(
            args.train_steps, 2, resources, MatchRunner(1, executor=two)
        )
        two.shutdown()
    out["store_ms_per_match"] = store_ms_per_match()
    for kind in ("pool", "ray"):
        one, two = out[f"{kind}_1"], out[f"{kind}_2"]
        out[f"{kind}_speedup"] = two["matches_per_s"] / one["matches_per_s"]
        # what the cores allow: two games at once, each slower than one alone
        out[f"{kind}_speedup_cores_allow"] = 2 * one["match_s"] / two["match_s"]
    out["ray_overhead_vs_pool"] = 1 - out["ray_2"]["matches_per_s"] / out["pool_2"]["matches_per_s"]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=1) + "\n")
    for kind in ("pool", "ray"):
        one, two = out[f"{kind}_1"], out[f"{kind}_2"]
        print(
            f"{kind}: matches/s 1 worker {one['matches_per_s']:.2f}, 2 workers "
            f"{two['matches_per_s']:.2f}: {out[f'{kind}_speedup']:.2f}x (target >= 1.8x); "
            f"s per match in a worker {one['match_s']:.3f} -> {two['match_s']:.3f}, so the "
            f"cores allow {out[f'{kind}_speedup_cores_allow']:.2f}x"
        )
    print(f"Ray overhead vs the pool at 2 workers: {100 * out['ray_overhead_vs_pool']:.1f}% "
          "(target <= 10%)")  # fmt: skip
    print(f"Ray: init {out['ray_init_s']:.1f} s, task round trip "
          f"{out['ray_task_round_trip_ms']:.2f} ms; store {out['store_ms_per_match']:.2f} ms "
          "per match")  # fmt: skip
    print(f"self-play env steps/s: in process {out['train_fps_local_0']:.0f}, 2 collector "
          f"processes {out['train_fps_pool_2']:.0f}, 2 Ray collectors "
          f"{out['train_fps_ray_2']:.0f}")  # fmt: skip
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
