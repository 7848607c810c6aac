"""How far a fighter leans out of its balance: the extrapolated centre of mass against `still`.

    python benchmarks/lean.py zoo:ppo RUNS/ppo/legs/5.pt [--games 20] [--seed 7] [--out FILE.json]

Each entrant plays ``--games`` greedy games as red against `still` (blue) in the env's defaults,
game ``g`` on ``game_seed(seed, g)``, every entrant on the same seeds. Each step it measures
red's `arena.env.rewards.balance_excess` feature before the margin: the horizontal distance from
the extrapolated centre of mass (Hof et al. 2005: the centre of mass plus its velocity over
``sqrt(g / height)``) to the centre of its feet. It prints, per entrant, the games won and lost by
falling, the share of steps on which that distance passed the balance term's margin
(`BALANCE_MARGIN`, 0.3 m) and 0.6 m, and for each fall how many steps before it the distance
first passed 0.6 m: whether a lean announces the fall, early enough for a reward to act on.
With ``--out`` it writes the same as JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import mujoco
import numpy as np
import skill  # benchmarks/skill.py, beside this script
import torch

from arena.env import ENTRY_POINT, swordfight_v0
from arena.env.rewards import BALANCE_MARGIN, balance_excess
from matches.match import Entrant, EnvSpec, _batch, load_policy
from matches.series import game_seed
from matches.tournament import TournamentError, validate_entrants

FAR = 0.6  #: metres: a lean that, in the games measured, came before every fall


def lean(entrant: Entrant, games: int, seed: int) -> dict:
    """``games`` games of ``entrant`` as red against `still`, each step's xcom-to-feet distance
    recorded, summarised by `summary`."""
    env = swordfight_v0.parallel_env()
    m, L = env.model, env.core.layout
    (still,) = skill.champions_from(["still"])
    rows = []
    for g in range(games):
        s = game_seed(seed, g)
        obs, _ = env.reset(seed=s)
        policies = {
            c: load_policy(e, env.observation_space(c), env.action_space(c), seed=s)
            for c, e in (("red", entrant), ("blue", still))
        }
        states = {c: p.initial_state(1) for c, p in policies.items()}
        dist, info = [], {}
        while env.agents:
            actions = {}
            for c in env.agents:
                a, states[c] = policies[c].act(_batch(obs[c]), states[c], explore=False)
                actions[c] = np.asarray(a, dtype=np.float32)[0]
            obs, _, _, _, infos = env.step(actions)
            info = infos.get("red", info)
            d = env.data
            mujoco.mj_subtreeVel(m, d)
            beyond = balance_excess(
                d.subtree_com[L.torso[0]],
                d.subtree_linvel[L.torso[0]],
                d.geom_xpos[L.feet[0]],
                margin=0.0,
            )
            dist.append(float(beyond))
        fell = info.get("end_reason") == "knockdown" and info.get("winner") != "red"
        rows.append({"seed": s, "winner": info.get("winner"), "fell": fell, "dist": dist})
    return summary(entrant.name, rows)


def summary(name: str, rows: list[dict]) -> dict:
    every = np.concatenate([r["dist"] for r in rows])
    lead = []
    for r in rows:
        if r["fell"]:
            far = np.flatnonzero(np.asarray(r["dist"]) > FAR)
            lead.append(len(r["dist"]) - int(far[0]) if len(far) else 0)
    return {
        "entrant": name,
        "games": len(rows),
        "wins": sum(r["winner"] == "red" for r in rows),
        "falls": sum(r["fell"] for r in rows),
        "steps": len(every),
        "share_beyond_margin": float(np.mean(every > BALANCE_MARGIN)),
        "share_beyond_far": float(np.mean(every > FAR)),
        "median_m": float(np.median(every)),
        "p90_m": float(np.percentile(every, 90)),
        "steps_from_far_to_fall": lead,
        "games_detail": [{k: v for k, v in r.items() if k != "dist"} for r in rows],
    }


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("entrants", nargs="+", help="zoo:NAME, a checkpoint, or NAME=REF")
    p.add_argument("--games", type=int, default=20)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--out", type=Path, help="write the blocks as JSON here")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    entrants = skill.champions_from(args.entrants)
    try:  # a checkpoint that does not load: an error that names it, before any game
        validate_entrants([*entrants, *skill.champions_from(["still"])], EnvSpec(ENTRY_POINT, {}))
    except TournamentError as exc:
        p.error(str(exc))
    blocks = [lean(e, args.games, args.seed) for e in entrants]
    for b in blocks:
        print(
            f"{b['entrant']}: {b['wins']} wins, {b['falls']} falls in {b['games']} games; "
            f"xcom to feet median {b['median_m']:.2f} m, 90th percentile {b['p90_m']:.2f} m; "
            f"beyond {BALANCE_MARGIN} m on {b['share_beyond_margin']:.0%} of "
            f"{b['steps']} steps, beyond {FAR} m on {b['share_beyond_far']:.1%}; "
            f"steps from passing {FAR} m to each fall: {b['steps_from_far_to_fall']}"
        )
    if args.out:
        args.out.write_text(json.dumps(blocks, indent=1) + "\n")
    return blocks


if __name__ == "__main__":
    main()
