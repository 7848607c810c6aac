"""Match throughput, recording overhead and recording size (not CI).

    python benchmarks/match_speed.py [--env arena.swordfight_v0] [--jobs 8] [--steps 200]

Prints, measured side by side in this run:

- matches/s with 1 worker (in process) and 2 workers (process pool, warmed up); target >= 1.8x,
- the wall time of a 1000-step match recorded vs not (min of interleaved repeats); target <= 15%,
- the .rrd size of that 1000-step match; target <= 5 MB.

Matches are `random` vs `random` with ``hits_to_win`` high enough and the knockdown rule off, so
that every match lasts ``--steps`` env steps and the work per match is fixed.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from matches.match import Entrant, EnvSpec, MatchJob, run_job
from matches.tournament import MatchRunner


def jobs(spec: EnvSpec, n: int, first_seed: int = 0) -> list[MatchJob]:
    a, b = Entrant.parse("random"), Entrant.parse("random")
    return [MatchJob(i, a, b, seed=first_seed + i, env=spec) for i in range(n)]


def throughput(spec: EnvSpec, n: int, workers: int) -> float:
    with MatchRunner(workers) as runner:
        list(runner.run(jobs(spec, workers, first_seed=10_000)))  # warm up every worker
        t0 = time.perf_counter()
        results = list(runner.run(jobs(spec, n)))
        elapsed = time.perf_counter() - t0
    assert len(results) == n
    return n / elapsed


def recording(spec: EnvSpec, repeats: int, folder: Path) -> tuple[float, float, int]:
    job = jobs(spec, 1)[0]
    run_job(job)  # warm up (imports, first env build)
    run_job(MatchJob(0, job.a, job.b, job.seed, job.env, record_path=str(folder / "warm.rrd")))
    plain, recorded = [], []
    for r in range(repeats):
        t0 = time.perf_counter()
        run_job(job)
        plain.append(time.perf_counter() - t0)
        path = folder / f"m{r}.rrd"
        t0 = time.perf_counter()
        result = run_job(MatchJob(0, job.a, job.b, job.seed, job.env, record_path=str(path)))
        recorded.append(time.perf_counter() - t0)
    assert result.steps == spec.config["max_steps"], result
    return min(plain), min(recorded), os.path.getsize(path)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="arena.swordfight_v0")
    p.add_argument("--jobs", type=int, default=8, help="matches per throughput measurement")
    p.add_argument("--steps", type=int, default=200, help="env steps per throughput match")
    p.add_argument("--repeats", type=int, default=3, help="recorded/plain pairs of 1000 steps")
    args = p.parse_args()
    spec = EnvSpec(
        args.env, {"max_steps": args.steps, "hits_to_win": 10**6, "knockdown_height": 0.0}
    )

    one = throughput(spec, args.jobs, 1)
    two = throughput(spec, args.jobs, 2)
    print(f"matches/s ({args.steps} steps): 1 worker {one:.2f}, 2 workers {two:.2f}")
    print(f"  speed-up {two / one:.2f}x (target >= 1.8x; {os.cpu_count()} cores here)")

    long = EnvSpec(args.env, {"max_steps": 1000, "hits_to_win": 10**6, "knockdown_height": 0.0})
    with tempfile.TemporaryDirectory() as tmp:
        plain, rec, size = recording(long, args.repeats, Path(tmp))
    print(f"1000-step match: {plain:.2f} s plain, {rec:.2f} s recorded")
    print(f"  recording overhead {100 * (rec - plain) / plain:.1f}% (target <= 15%)")
    print(f"  .rrd size {size / 1e6:.2f} MB (target <= 5 MB)")


if __name__ == "__main__":
    main()
