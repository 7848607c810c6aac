"""Rebuild the champion zoo (arena/zoo/) from nothing: train, evaluate, ship.

    python benchmarks/build_zoo.py                       # every recipe, into the package's zoo
    python benchmarks/build_zoo.py --only ppo --resume   # continue runs/zoo/ppo where it stopped
    python benchmarks/build_zoo.py --reevaluate          # the shipped champions' figures again

For each entry of `RECIPES`: a recipe with a match archive (`Archive`: tournaments of champions
already built, through `arena tournament --archive`) first plays it into ``RUNS/NAME/archive``.
Then train with `arena.training.trainer.Trainer` on the config that `arena train ALGO --set ...`
would build (`arena.training.config.load_config`; an offline recipe's with ``--dataset`` its
archive, an off-policy one's with ``--set demos=`` it) into ``RUNS/NAME`` (``--resume`` continues a
run directory that exists, within the same budget; a recipe's later legs, `Stage`, resume the
same run with their overrides, each first keeping the fighter it starts from as
``RUNS/NAME/legs/LEG.pt``, LEG 2 for the second leg, and the run directory as it was then as
``RUNS/NAME/legs/LEG.run``, where a trial of that leg can start: `save_leg_state`), play
``--games`` greedy games of the final checkpoint against `random` and against `still`
(`arena.training.evaluation.evaluate_checkpoint`, in the env the run trained in), write its
play-only copy (`agents.checkpoint.export_play_only`: no optimiser state) to ``ZOO/NAME.pt`` and
write its manifest entry (`arena.zoo.Champion`): the config, seed, env options, env steps, CPU and
wall time of the training (summed over resumes, the archive's games included), the git commit, the
figures and, for a champion with an archive, its summary. ``--zoo`` (default: ``$ARENA_ZOO_DIR`` or
the package's folder) builds a zoo elsewhere.

CPU time is this process's (`time.process_time`) plus its finished child processes'
(`resource.getrusage`), i.e. the learner and its collector processes.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import re
import resource
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from agents.checkpoint import export_play_only
from agents.registry import factory
from arena import zoo
from arena.cli.common import sigterm_as_ctrl_c
from arena.env import ENTRY_POINT
from arena.training.config import load_config, resume_config
from arena.training.evaluation import evaluate_checkpoint
from arena.training.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]
BUDGET_FILE = "zoo_build.json"  #: RUN_DIR/zoo_build.json: CPU and wall seconds so far
ARCHIVE_DIR = "archive"  #: RUN_DIR/archive: a recipe's match archive (a dataset)
ARCHIVE_FILE = "archive.json"  #: RUN_DIR/archive.json: written once the archive is complete


@dataclass(frozen=True)
class Archive:
    """An offline recipe's data: ``arena tournament -e ENTRANT -e OPPONENT --games GAMES --seed
    SEED+i --archive RUN_DIR/archive`` for each matchup ``i``, all into one dataset (both
    fighters' trajectories of every game; `matches.archive`). ``zoo:NAME`` entrants are the
    champions of the zoo being built (built by the recipes before this one), else the package's.

    Colours alternate and every game has a seed of its own (`matches.series`)."""

    matchups: tuple[tuple[str, str, int], ...]  #: (entrant, opponent, games)
    seed: int = 0  #: matchup i is a tournament seeded ``seed + i``
    workers: int = 1  #: tournament worker processes
    #: the policy's target return (``agent.target_return``) is the median return of the first
    #: matchup's entrant in its games won against this opponent
    target_opponent: str = "still"


#: In a `Stage`'s overrides: the learner as the legs before this one left it, a play-only copy
#: of the run's checkpoint written when the leg starts (``RUN_DIR/legs/LEG.pt``, written for
#: every leg and kept for a resume of the leg), as a teacher or an opponent.
LEG_START = "@leg_start"


@dataclass(frozen=True)
class Stage:
    """A further leg of a recipe's run: ``arena train --resume RUN_DIR --steps STEPS --set
    OVERRIDE ...`` once the legs before it are done (`steps` counts the whole run's env steps;
    `LEG_START` in an override: the learner as this leg found it)."""

    steps: int
    overrides: tuple[str, ...] = ()


@dataclass(frozen=True)
class Recipe:
    """How one champion is trained: ``arena train ALGO --seed SEED --set OVERRIDE ...`` for a
    budget of env steps or of wall minutes (whichever is given; both: whichever ends first).
    With an `Archive` (offline agents): ``--dataset`` its games, and ``steps`` counts gradient
    updates (then ``online_steps`` env steps of fine-tuning, if the overrides ask for them)."""

    name: str  #: played as zoo:NAME
    algo: str  #: registry name
    overrides: tuple[str, ...] = ()  #: `arena train --set` overrides (key=value)
    seed: int = 0
    steps: int | None = None  #: budget in env steps (offline: gradient updates)
    minutes: float | None = None  #: budget in wall minutes of training
    #: the match archive an offline agent learns from, or an off-policy one replays (``demos``)
    archive: Archive | None = None
    then: tuple[Stage, ...] = ()  #: legs after the first, in order


#: A drill before bouts: fights start at 1.5 m against `still` (strike a standing target) and
#: the start moves out 0.1 m each time the learner beats `still` in the trainer's probe games,
#: every 25k steps; once the start is the env's own 2.5 m the opponents are the pool's.
DRILL = (
    "curriculum.start_distance_from=1.5",
    "curriculum.distance_rule=wins",
    "curriculum.probe_every=25000",
    "curriculum.drill_opponent=still",
)

#: Off-policy learners start standing: the actor's output layer scaled to 3e-3 (the DDPG paper's
#: init), so its first actions are the zero action, the upright pose; warm-up on that policy
#: rather than uniform actions; a standing stage of 20k steps rather than 100k.
OFF_POLICY_START = (
    "agent.actor_init=0.003",
    "agent.warmup_uniform=false",
    "curriculum.stand_steps=20000",
)

#: What the SAC and DDPG recipes share after their own options: the actor's learning rate
#: raised for the imitation, zoo:ppo as the teacher, the real start, one process. (Each
#: recipe names its opponents.)
TAUGHT_OFF_POLICY = (
    "agent.actor_lr=1e-4",
    "teacher=zoo:ppo",
    "eval.every=20000",
    "workers=0",
)

#: Opponents that strike back, for the learners that zoo:ppo teaches: the learner's own
#: snapshots and a league of `still` and zoo:ppo (drawn uniformly unless a recipe sets
#: ``pool.pfsp``). Against `still` alone a learner only ever meets a blade held still; with
#: zoo:ppo in the league it meets its teacher's strike too (docs/benchmarks.md, "Defence:
#: blocks").
STRIKING_LEAGUE = ('pool.league=["still", "zoo:ppo"]',)

#: A second leg for the PPO recipes: against `still` alone, to 1.8M env steps. The drill's
#: probes move the start out only slowly (zoo:ppo's first leg reached the env's 2.5 m at 0.9M
#: steps; at 1.38M with two collector processes, whose rollouts lag the policy), and a learner
#: that gets there still finishes few games against `still`; 700k steps more train the approach
#: and strike from the start the champions are judged on (the "wins" rule stays: zoo:ppo's
#: start was 2.5 m already).
REAL_START = Stage(1_800_000, ("opponent=still",))

#: A third leg for zoo:ppo: self-play again, from the real start, to 2.5M env steps. The second
#: leg's fighter never met an opponent that strikes back (a fresh PPO trained 200k steps against
#: it won 21 of 40). Half the games against itself, half against a league of its last ten
#: snapshots and `still`, drawn by PFSP (AlphaStar's (1 - score)^2), so it keeps the strike that
#: beats `still` while it learns to fight back.
LEAGUE = Stage(2_500_000, ("opponent=", 'pool.league=["still"]', "pool.pfsp=2"))

#: A fourth leg for zoo:ppo: `LEAGUE` 300k env steps more, with the penalty for going down
#: (``env.rewards.knockdown``, zero-sum: the opponent's reward for it too) doubled to 6 in the
#: training env (the champions are judged in the env's defaults). Its third leg's fighter lost
#: 8 of 200 games against `still` (seed 100), each by a knockdown; after this leg, none, and it
#: beat that fighter 10-4-6. The same 300k steps with the penalty at 3 lost 14 of 200
#: (docs/benchmarks.md, "A steadier zoo:ppo").
STEADY = Stage(2_800_000, ("env.rewards.knockdown=6",))

#: A fifth leg for zoo:ppo: `STEADY` 150k env steps more with the guard term
#: (``env.rewards.guard``: paid each step for the shield's nearness to the line from the torso
#: to a coming blade tip; 2, i.e. 0.2 at the shaping scale of 0.1 the run has annealed to). Its
#: shield's mean cover rose from 0.08 to 0.13 over the leg, and its falls in training stayed at
#: 4-5% of the episodes; at 5 the cover went to 0.16 and the falls to 29% (docs/benchmarks.md,
#: "Defence: blocks", "A reward for keeping the shield towards the blade"). A zoo:ppo that
#: guards teaches its guard to every learner that has it as teacher: with the zoo rebuilt on
#: it, 28% of the blade contacts between champions were blocks (17% before). The leg spends
#: the last 3 of the recipe's 60 CPU minutes.
GUARD_TERM = Stage(2_950_000, ("env.rewards.guard=2",))

#: The teacher's guard: zoo:ppo's shield arm (actions 18-20) held across the front on the
#: states where the opponent's sword tip is within 0.4 m of its torso (`teacher_hold_within`);
#: elsewhere zoo:ppo's own arm plays. The pose is `benchmarks/guard_pose.py`'s on the body of
#: the zoo:ppo that ships (below).
GUARD_HOLD = ("teacher_hold={18 = -0.093, 19 = -0.732, 20 = -0.194}", "teacher_hold_within=0.4")

#: A second leg for the Decision Transformer: online fine-tuning (40k env steps, 0.1 updates
#: per step) with zoo:ppo as its teacher, whose actions on the states the DT visits replace its
#: own in the online episodes (DAgger): offline, the DT copies zoo:ppo's approach and then falls
#: or walks onto the blade where it drifts off zoo:ppo's states. With 20k steps against `still`
#: it went 40-0-0 against `still` in its build but fell in 3 of the skill benchmark's 40 games
#: (target: at most 2); 40k steps against `still` gave 38-0-2. Against `STRIKING_LEAGUE`, the
#: teacher raising `GUARD_HOLD`'s guard, it went 40-0-0 against `still` with no fall and won
#: more of its bouts (18-2-20 against zoo:ppo, 12-4-24 before), though it blocks no more.
#: It never learned the guard (`benchmarks/guard_follow.py`: its arm as far from the pose as
#: zoo:ppo's own; the DT recipe says why), and the teacher's guard raised from 0.5 m does not
#: teach it either, but its pairs block more: 0.23-0.43 of their contacts on two sets of the
#: skill benchmark's seeds where that one's read 0.18-0.32, mostly blades the others' shields
#: stop (docs/benchmarks.md, "The DT's guard: session 29").
DAGGER = Stage(
    4_000,
    (
        "online_steps=40000",
        "online_utd=0.1",
        "teacher=zoo:ppo",
        *STRIKING_LEAGUE,
        *GUARD_HOLD,
        "teacher_hold_within=0.5",
        "eval.every=0",
    ),
)

#: A second leg for I2A-PPO: a guard raised as the blade comes. Its teacher, zoo:ppo, holds the
#: shield arm across the front on the states where the opponent's sword tip is within 0.4 m of
#: its torso (`teacher_hold_within`), and zoo:ppo joins the league: an opponent that strikes.
#: The pose is the one `benchmarks/guard_pose.py` found on the body of the zoo:ppo that ships
#: (after `STEADY`): held so it blocked 29% of zoo:ppo's contacts with no fall in 20 games and
#: went 20-0-0 against `still`. A pose must be searched on its teacher's body: the one found on
#: the zoo:ppo before `STEADY` (held within 0.55 m) fell in 8 of 20 games against `still` on
#: this body, and the I2A-PPO it taught lost 16 of 40 to `still` by falling. Held always, an
#: older guard felled its holder (7-0-13 against `still`); a reward for blocks beside it paid
#: for pressing the shield into `still`'s blade (14-1-5). The teacher's term weighs 3 (1 in the
#: first leg): at 1 its guard blocked 1-15% of the contacts in its pairs, at 3 2-42%, and it
#: went 40-0-0 against `still` either way. 350k env steps (docs/benchmarks.md, "Defence:
#: blocks", "A steadier zoo:ppo").
GUARD = Stage(850_000, (*STRIKING_LEAGUE, *GUARD_HOLD, "agent.teacher_coef=3"))

RECIPES: tuple[Recipe, ...] = (
    # `arena train ppo` (pool, standing stage, shaping anneal, evaluation) with PPO kept inside
    # its trust region, and the drill. One process (the learner steps its own matches: 1.2
    # CPU ms per env step against 1.69 with two collector processes), 1.1M env steps, then
    # `REAL_START`, `LEAGUE`, `STEADY` and `GUARD_TERM`: 2.95M env steps, 59.6 CPU minutes,
    # within the 1 CPU-hour budget. (The zoo:ppo of before, two collectors and legs to 1.4M,
    # 2.2M and 3M steps, took 121 CPU minutes.) A fourth leg that taught it a guard with itself
    # as the teacher (`LEG_START`) blocked more and lost its bouts: not kept (docs/benchmarks.md,
    # "zoo:ppo rebuilt at a clean commit"); on the strong three-leg zoo:ppo's own run it kept
    # them but blocked little and fell more: not kept either.
    Recipe(
        "ppo",
        "ppo",
        overrides=(
            "agent.target_kl=0.02",
            *DRILL,
            "eval.every=250000",
            "workers=0",
        ),
        steps=1_100_000,
        then=(REAL_START, LEAGUE, STEADY, GUARD_TERM),
    ),
    # I2A-PPO, kickstarted by zoo:ppo (`teacher`): from the real start, against itself, its
    # snapshots and a league of `still` by PFSP (zoo:ppo's third leg), its policy pulled towards
    # zoo:ppo's greedy actions on its own states (`agent.teacher_coef`) beside PPO's objective.
    # No standing stage: the teacher stands. Alone, the drill recipe (1.4M env steps, 64 CPU
    # minutes) stalled at a 2.1 m start, and a leg from 2.5 m against `still` landed no hit in
    # 800k steps (2-38-0 against `still` in the skill benchmark). The zoo:i2a-ppo that ships is
    # this recipe's build in one process on the zoo:ppo that ships (22.9 CPU minutes), 38-0-2
    # against `still`. With the guard pose searched on the zoo:ppo of before, its `GUARD` leg
    # doubled its falls in training (17% of the episodes that ended to 37-41%) and it went
    # 28-0-12 against `still` (30-0-10 with `still` alone in that leg's league); with the pose
    # searched on this zoo:ppo's body it went down in 26-30% of them (docs/benchmarks.md, "The
    # zoo rebuilt within the budget").
    Recipe(
        "i2a-ppo",
        "i2a-ppo",
        overrides=(
            "teacher=zoo:ppo",
            "agent.target_kl=0.02",
            "curriculum.stand_steps=0",
            'pool.league=["still"]',
            "pool.pfsp=2",
            "eval.every=100000",
            "workers=0",
        ),
        steps=500_000,
        then=(GUARD,),
    ),
    # The Decision Transformer learns from the league's match archive: zoo:ppo's games against
    # `still` and `random` (both fighters' sides: winning, drawn and losing trajectories), then
    # asks for the return of zoo:ppo's wins against `still` (`Archive.target_opponent`). A
    # shorter context than the paper's K=20 and a short warm-up fit the CPU budget. Offline
    # alone it went 4-0-36 against `still` (34 falls); after `DAGGER` (40k steps), 40-0-0.
    # It sees its past actions. With their tokens zeroed (`agent.past_actions=false`) and the
    # archive's windows relabelled by the teacher (`agent.teacher_offline=true`) it learned
    # `DAGGER`'s guard (its arm 0.07 from the pose where the guard is due, 0.30 here, in
    # `benchmarks/guard_follow.py`), but the other shields stopped its blade far less often, and
    # its pairs blocked less (zoo:ppo's 0.18 and 0.22 on two sets of seeds, 0.23 and 0.33 here);
    # with only the teacher's guard laid over the archive's actions
    # (`agent.teacher_offline_hold_only`), 0.11 from the pose, and 0.17 and 0.21: neither kept
    # (docs/benchmarks.md, "The DT's copycat guard: session 30"). With only the shield arm's
    # past actions hidden (`agent.hidden_actions=[18,19,20]`) and `teacher_offline`, 0.06 from
    # the pose, and 0.30, 0.24 and 0.20 on three sets of seeds (0.23, 0.33, 0.33 here): not kept
    # ("The shield arm's past actions hidden: session 31").
    Recipe(
        "dt",
        "dt",
        overrides=(
            "agent.context_len=10",
            "agent.warmup_steps=500",
            "agent.lr=3e-4",
        ),
        steps=4_000,
        archive=Archive(matchups=(("zoo:ppo", "still", 80), ("zoo:ppo", "random", 20))),
        then=(DAGGER,),
    ),
    # SAC: first the same drill, at half an update per env step (twice the env steps of the default
    # 1.0 in the same CPU time), from one process (the learner steps its own matches). No
    # entropy in the critics' target: with the paper's target entropy -|A| the bonus is a cost of
    # about 3 per step against env rewards of about 0.01, so the soft return paid for falling at
    # once (the first try: 94% of 89k steps' episodes ended in the learner's fall, 32 steps long,
    # Q near 300). A target entropy of -3|A| (std about 0.012, the balance benchmark's
    # least-shaking noise) rather than -|A| (std about 0.09, which fells a fighter in seconds).
    # The actor starts at the zero action, the upright pose, with that std (`actor_init`,
    # `init_std`), and warms up on its own policy rather than uniform actions, which fell a
    # fighter in under a second; the standing stage is short, as the start already stands.
    # alpha starts at 1e-3, not 1: at 1 the actor's first updates chase entropy alone (Q is
    # still about 0) and took the entropy from -63 to +14 (std about 0.5) in 1k steps (95%
    # falls). Even so, and with the actor's learning rate at 3e-5, 256 gradient steps took the
    # greedy action from 0.000 to 0.87 (mean |a|, `benchmarks/sac_drift.py`): Adam moves every
    # output weight by the learning rate in the one direction an untrained critic's action
    # gradient points, whatever their initial scale, and the buffer, all upright poses, tells
    # the critic nothing about large actions. So the actor's loss holds TD3+BC's behaviour term
    # with the zero action as the behaviour (`action_l2`): at 30 the greedy action stays at
    # 0.002-0.008 over the same steps. It stood (0-38-2 against `still`, 40-0 against `random`)
    # but did not strike in 100k steps. So it now also replays zoo:ppo's games against `still`
    # (`demos`, half of every sample, the behaviour term towards their actions on their rows)
    # and trains against `still` from the real start, with the actor's learning rate at 1e-4:
    # 0-40-0 against `still` (no fall, still no hit), 40-0 against `random`. So zoo:ppo now
    # also teaches it (`teacher`: the behaviour term pulls towards zoo:ppo's action on its own
    # rows too, not the zero action), in 60k env steps: 38-0-2 against `still`. Its teacher
    # also raises the guard as the blade comes (`GUARD_HOLD`): 40-0-0 against `still` with no
    # fall, and more of the contacts in its pairs blocked. Trained against `STRIKING_LEAGUE`
    # rather than `still` alone: zoo:sac, 40-0-0 against `still` in its build (38-0-2, 2 falls,
    # on the skill benchmark's seeds, where the one taught against `still` went 39-0-1), and it
    # wins far more of its bouts (18-1-21 against zoo:ppo, 11-4-25 before; docs/benchmarks.md,
    # "Defence: blocks"). With its behaviour term at 60 (DDPG's) it blocked more of zoo:ppo's
    # blade (21% against 7%) and fell in 3 of 40 against `still`: not kept. Run on past its 60k
    # steps its critic diverges (critic loss 0.05 to 18,000 by 90k, the learner down in 69% of
    # its training episodes, 0-0-40 against `still`). DDPG's normalised Q term
    # (`agent.q_normalize`) kept it standing (39-0-1 against `still` on the skill benchmark's
    # seeds, 37-0-3 without) but its pairs blocked less (20-28%, 18-32% without): not kept
    # either (docs/benchmarks.md, "Trials on the zoo built on `GUARD_TERM`"). Layer norm in its
    # critics (`agent.critic_layer_norm`) stops the divergence (critic loss 0.05 at 90k), but
    # that run falls as often; so did a quarter of each sample from the demonstrations rather
    # than half, and DDPG's two settings together. Every SAC policy probed falls in about 7% of
    # its games against `still` (`benchmarks/falls.py`, 62 of 880), so 40 games meet the 5%
    # limit about one time in two ("Trials of session 20"). Each of two settings alone left it
    # there (the penalty for going down doubled to 6 in the training env, as zoo:ppo's `STEADY`:
    # 3 falls in 80; the behaviour term at 60: 4); the two together fell in 1 of 80 and none of
    # its build's 40 games or the skill benchmark's 40, and it beats zoo:ppo 28-0-12 ("Trials of
    # session 21"). Paid for its blocks too (``env.rewards.block=1``: its critic learns the value
    # of the guard its teacher raises), its pairs with zoo:ppo, zoo:dt and zoo:i2a-ppo blocked
    # 0.26-0.45 of their contacts where that one's blocked 0.14-0.31 (two sets of the skill
    # benchmark's seeds), but it fell in 5 of `falls.py`'s 80 (1 of 80 before); with the balance
    # term beside it (``env.rewards.balance=0.5``: charged for the extrapolated centre of mass
    # beyond 0.3 m of its feet) it fell in 2 of 80, and its pairs blocked more in 7 of 8
    # readings, though it wins fewer of its bouts (rated last of the five, where that one was
    # the best): zoo:sac (docs/benchmarks.md, "A reward for SAC's blocks: session 28").
    Recipe(
        "sac",
        "sac",
        overrides=(
            *OFF_POLICY_START,
            "agent.utd_ratio=0.5",
            "agent.backup_entropy=false",
            "agent.init_std=0.012",
            "agent.target_entropy=-63",
            "agent.alpha_init=0.001",
            "agent.action_l2=60",
            "env.rewards.knockdown=6",
            *TAUGHT_OFF_POLICY,
            *STRIKING_LEAGUE,
            *GUARD_HOLD,
            "env.rewards.block=1",
            "env.rewards.balance=0.5",
        ),
        steps=60_000,
        archive=Archive(matchups=(("zoo:ppo", "still", 40),)),
    ),
    # DDPG on the SAC recipe's start, demonstrations and teacher, exploring with SAC's std.
    # Without a teacher its critic diverged (Q near 110 at 50k steps; with the demonstrations
    # Q doubled every 3k steps), every episode a fall. With the teacher too, Q still climbed
    # (5.5 at 25k) and the actor followed it down (64% falls); the Q term in the actor's loss
    # divided by mean |Q| (`q_normalize`, TD3+BC) keeps the behaviour term in charge: zoo:ddpg,
    # 38-0-2 against `still` (docs/benchmarks.md "Kickstarting"). Taught by zoo:i2a-ppo instead
    # (its guard too), it blocked but lost by falling to `still` in 7% of the skill benchmark's
    # games, and SAC fell in all ("Defence: blocks"): both stay taught by zoo:ppo. Taught by
    # zoo:ppo holding the guard as the blade comes (`teacher_hold_within=0.55`, `GUARD` then), it
    # went 37-0-3 against `still` with the zoo:ppo of two builds ago as its teacher, 18-0-22 with
    # the three-leg zoo:ppo: not kept either. With the guard searched on the zoo:ppo that
    # ships (`GUARD_HOLD`) it went 36-0-4, 4 falls; with the behaviour term doubled to 60 too,
    # it imitates the guard closely enough to stand: zoo:ddpg, 40-0-0 against `still`, 15-35%
    # of the contacts in its pairs blocked (1-13% before), though it wins fewer of its bouts
    # (docs/benchmarks.md, "Defence: blocks"). Against `still` alone it landed few hits on
    # the zoo built on `GUARD_TERM` (0-0-40 against zoo:ppo; hits both ways in 20-23% of the
    # games in three of its pairs), so it trains against `STRIKING_LEAGUE` as SAC and the DT
    # do: 15-2-23 against that zoo:ppo, hits both ways in 75-95% of the games in each of its
    # pairs, and 22-37% of its pairs' contacts blocked (26-39% before; docs/benchmarks.md,
    # "Trials on the zoo built on `GUARD_TERM`"). Against the zoo:ppo before `GUARD_TERM`,
    # which guarded little, the same change had cut its pairs' blocks to 6-28% and the zoo's
    # to 10%. Paid for its blocks (``env.rewards.block=1``) as zoo:sac is, its pairs with zoo:dt
    # blocked 0.14-0.15 of their contacts on two sets of seeds (0.27-0.32): not kept
    # ("A reward for SAC's blocks: session 28"). Its teacher's guard raised from 0.5 m rather
    # than 0.4 (held there at play time, zoo:ddpg's shield stopped 0.29 of zoo:ppo's blade
    # rather than 0.18, `guard_pose.py --reflex`), it learned the earlier guard; beside the
    # zoo:dt of that change its pair with zoo:ppo blocked 0.31-0.33 where that one's read
    # 0.21-0.30, and the zoo met all but 2 figures on each of two sets of seeds (3 and 4 before),
    # though it is rated last of the five (docs/benchmarks.md, "The DT's guard: session 29").
    Recipe(
        "ddpg",
        "ddpg",
        overrides=(
            *OFF_POLICY_START,
            "agent.utd_ratio=0.5",
            "agent.exploration_noise=0.012",
            "agent.q_normalize=true",
            "agent.action_l2=60",
            *TAUGHT_OFF_POLICY,
            *STRIKING_LEAGUE,
            *GUARD_HOLD,
            "teacher_hold_within=0.5",
        ),
        steps=50_000,
        archive=Archive(matchups=(("zoo:ppo", "still", 40),)),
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


def _sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _disk_bytes(folder: Path) -> int:
    """Bytes the files under `folder` take on disk (a dataset's storage files are sparse: their
    apparent size is the capacity's)."""
    return sum(f.stat().st_blocks * 512 for f in folder.rglob("*") if f.is_file())


def _entrant(ref: str, where: Path) -> str:
    """A tournament entrant for `ref`: ``zoo:NAME`` from the zoo at `where` if it holds that
    champion, else from the package's zoo (as ``zoo:NAME=PATH``, `zoo.entrant`)."""
    if not ref.startswith(zoo.PREFIX):
        return ref
    names = {c.name for c in zoo.champions(where)}
    return zoo.entrant(ref, where if ref.removeprefix(zoo.PREFIX) in names else zoo.PACKAGE_DIR)


def _champion_paths(override: str, where: Path) -> str:
    """A ``teacher=zoo:NAME``, ``opponent=zoo:NAME`` or ``pool.league=[...]`` override with each
    ``zoo:NAME`` in it replaced by the champion's checkpoint path, from the zoo at `where` if it
    holds that champion, else from the package's (as `_entrant` does)."""
    key, _, value = override.partition("=")
    if key not in ("teacher", "opponent", "pool.league"):
        return override
    return f"{key}={_ZOO_REF.sub(lambda m: _entrant(m[0], where).partition('=')[2], value)}"


def _portable(value, where: Path, run_dir: Path | None = None):
    """`value` (a config: dicts, lists, strings) with each champion checkpoint path that
    `_champion_paths` wrote, in the zoo at `where` or the package's, named ``zoo:NAME`` again,
    and each file of the run at `run_dir` (a `LEG_START` copy) as ``RUN_DIR/...``: the manifest
    names the champions it was built from, not this machine's folders."""
    if isinstance(value, dict):
        return {k: _portable(v, where, run_dir) for k, v in value.items()}
    if isinstance(value, list | tuple):  # a config's lists are tuples (`TrainConfig.to_dict`)
        return [_portable(v, where, run_dir) for v in value]
    if isinstance(value, str) and value.endswith(".pt"):
        path = Path(value)
        if path.parent in (where.resolve(), zoo.PACKAGE_DIR.resolve()):
            return zoo.PREFIX + path.stem
        if run_dir is not None and path.is_relative_to(run_dir.resolve()):
            return f"RUN_DIR/{path.relative_to(run_dir.resolve()).as_posix()}"
    return value


_ZOO_REF = re.compile(re.escape(zoo.PREFIX) + r"[\w.-]+")


def make_archive(archive: Archive, run_dir: Path, env: dict, zoo_dir: Path) -> dict:
    """Play `archive`'s tournaments into ``RUN_DIR/archive`` (once: a complete archive is
    reused, an incomplete one is played again) and return its summary (``RUN_DIR/archive.json``):
    the matchups, the checkpoints that played, games, steps, size, returns and CPU time."""
    from matches.match import EnvSpec
    from matches.tournament import TournamentConfig, TournamentError, run_tournament

    summary_path = run_dir / ARCHIVE_FILE
    if summary_path.exists():
        return json.loads(summary_path.read_text())
    path, db = run_dir / ARCHIVE_DIR, run_dir / "archive.db"
    shutil.rmtree(path, ignore_errors=True)  # an interrupted archive: played again from scratch
    db.unlink(missing_ok=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    cpu_start, start = _cpu_seconds(), time.perf_counter()
    played = []
    for i, (entrant, opponent, games) in enumerate(archive.matchups):
        entrants = (_entrant(entrant, zoo_dir), _entrant(opponent, zoo_dir))
        config = TournamentConfig(
            entrants=entrants,
            env=EnvSpec(ENTRY_POINT, env),
            games=games,
            seed=archive.seed + i,
            db=str(db),
            name=f"archive-{i}",
            workers=archive.workers,
            archive=str(path),
        )
        try:
            run_tournament(config)
        except TournamentError as exc:
            raise SystemExit(f"archive matchup {entrant} vs {opponent}: {exc}") from None
        refs = [e.partition("=")[2] or e for e in entrants]
        played.append(
            {
                "entrant": entrant,
                "opponent": opponent,
                "games": games,
                "seed": archive.seed + i,
                "checkpoints": {
                    n: {"path": r, "sha256": _sha256(r)}
                    for n, r in zip((entrant, opponent), refs, strict=True)
                    if Path(r).is_file()
                },
            }
        )
    from agents.datasets import TrajectoryDataset

    ds = TrajectoryDataset(path)
    lengths, returns = ds.episode_lengths(), ds.episode_returns()
    infos = [ds.episode_info(i)["meta"] for i in range(ds.num_episodes)]
    first = archive.matchups[0][0]
    won = [
        r
        for r, m in zip(returns, infos, strict=True)
        if m["entrant"] == first and m["opponent"] == archive.target_opponent and m["outcome"] == 1
    ]
    if not won:
        raise SystemExit(
            f"the archive holds no game {first} won against {archive.target_opponent}: "
            "no return to ask for (play more games)"
        )
    summary = {
        "path": str(path),
        "matchups": played,
        "games": int(ds.num_episodes // 2),
        "episodes": int(ds.num_episodes),
        "steps": int(len(ds)),  # dataset rows: both fighters' steps
        "mb": round(_disk_bytes(path) / 2**20, 1),
        "return_max": float(returns.max()),
        "target_games_won": len(won),
        "target_return": float(np.median(won)),  # the median return of those wins
        "mean_length": float(lengths.mean()),
        "cpu_seconds": round(_cpu_seconds() - cpu_start, 1),
        "wall_seconds": round(time.perf_counter() - start, 1),
    }
    summary_path.write_text(json.dumps(summary, indent=1))
    return summary


#: What `save_leg_state` copies of a run directory: enough for ``--resume`` (the checkpoint,
#: config, pool, Elo, metrics, the DT's online games, an archive's summary), not its Rerun logs
#: and recordings.
LEG_STATE = (
    "checkpoints",
    "config.toml",
    "pool",
    "elo.json",
    "metrics.jsonl",
    "online",
    "legs",
    ARCHIVE_FILE,
)


def save_leg_state(trainer: Trainer, state: Path, spent: dict[str, float]) -> None:
    """``RUNS/NAME/legs/LEG.run``: the run directory as the leg found it, with the budget spent
    so far, so that a trial of this leg (or a later one) goes on from here rather than from
    nothing: copy it to ``TRIAL_RUNS/NAME`` and ``build_zoo.py --only NAME --runs TRIAL_RUNS
    --resume`` with the trial's recipe. (Written once, to a temporary name first: a half-copied
    state is never taken for one.)"""
    root = trainer.run.root
    tmp = state.with_name(state.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name in LEG_STATE:
        src = root / name
        if src.is_dir():
            shutil.copytree(src, tmp / name, ignore=shutil.ignore_patterns("*.run", "*.tmp"))
        elif src.exists():
            shutil.copy2(src, tmp / name)
    (tmp / BUDGET_FILE).write_text(json.dumps(spent, indent=1))
    tmp.rename(state)


def train(
    recipe: Recipe, run_dir: Path, resume: bool, extra: list[str], zoo_dir: Path | None = None
) -> Trainer:
    """Train (or continue) the recipe's run until its budget is spent; return the trainer.
    A recipe with an archive plays it first (`make_archive`; ``zoo_dir``: the zoo being
    built): an offline agent trains on it, asking for the archive's target return; an
    off-policy one replays it beside its own transitions (``demos``)."""
    budget_path = run_dir / BUDGET_FILE
    used = json.loads(budget_path.read_text()) if budget_path.exists() else {}
    cpu0, wall0 = used.get("cpu_seconds", 0.0), used.get("wall_seconds", 0.0)
    steps = recipe.steps if recipe.steps is not None else 10**12  # a time budget alone
    if (run_dir / "config.toml").exists():
        if not resume:
            raise SystemExit(f"{run_dir} holds a run; pass --resume to continue it")
        trainer = Trainer(resume_config(run_dir, [f"steps={steps}", *extra]), run_dir, resume=True)
    else:
        overrides = [
            _champion_paths(o, zoo_dir or zoo.folder()) for o in (*recipe.overrides, *extra)
        ]
        offline = factory(recipe.algo).kind == "offline"
        if recipe.archive is not None:  # `--dataset RUN_DIR/archive` or `--set demos=...`
            overrides = [f"{'dataset' if offline else 'demos'}={run_dir / ARCHIVE_DIR}", *overrides]
        cfg = load_config(recipe.algo, None, overrides, steps=steps, seed=recipe.seed)
        if recipe.archive is not None:  # played in the env the run trains in
            data = make_archive(recipe.archive, run_dir, cfg.env, zoo_dir or zoo.folder())
            if offline:
                overrides = [f"agent.target_return={data['target_return']}", *overrides]
                cfg = load_config(recipe.algo, None, overrides, steps=steps, seed=recipe.seed)
        trainer = Trainer(cfg, run_dir)
    budget = float("inf") if recipe.minutes is None else recipe.minutes * 60 - wall0
    cpu_start, start = _cpu_seconds(), time.perf_counter()

    def progress(m: dict[str, float]) -> bool:
        used = time.perf_counter() - start
        # Offline agents: their loss, and their fine-tuning's env steps after the updates.
        loss = f"loss {m['loss/action']:.4f}  " if "loss/action" in m else ""
        steps = m["online/steps"] if "online/steps" in m else m["steps"]
        print(
            f"{recipe.name}: steps {steps:>10,.0f}  {(wall0 + used) / 60:6.1f} min  {loss}"
            f"win {m.get('selfplay/win_rate', float('nan')):.2f}  "
            f"elo {m.get('elo/learner', 0):.0f}",
            flush=True,
        )
        return used >= budget

    def spent() -> dict[str, float]:  # the budget used so far, resumes included
        return {
            "cpu_seconds": cpu0 + _cpu_seconds() - cpu_start,
            "wall_seconds": wall0 + time.perf_counter() - start,
        }

    def unfinished(trainer: Trainer) -> bool:
        online_left = trainer.trainer_state.get("online_steps", 0) < trainer.config.online_steps
        return trainer.progress_steps < steps or online_left

    try:
        if unfinished(trainer) and budget > 0:
            with sigterm_as_ctrl_c():  # `kill PID` stops it as Ctrl-C does: checkpoint saved
                trainer.fit(progress)
        for number, stage in enumerate(recipe.then, start=2):
            if unfinished(trainer) or time.perf_counter() - start >= budget:
                break  # the leg before it did not finish
            steps = stage.steps  # config.toml keeps the legs' overrides before this one
            where = zoo_dir or zoo.folder()
            overrides = [_champion_paths(o, where) for o in (*stage.overrides, *extra)]
            # Every leg keeps the fighter it started from, for `LEG_START` and for playing each
            # leg's fighter afterwards (the run's pool keeps only its last snapshots).
            start_copy = (run_dir / "legs" / f"{number}.pt").resolve()
            if not start_copy.exists():  # (a resumed leg keeps the copy it started with)
                state = run_dir / "legs" / f"{number}.run"
                if not state.exists():
                    save_leg_state(trainer, state, spent())
                export_play_only(trainer.run.latest, start_copy)
                shutil.copy2(start_copy, state / "legs" / start_copy.name)  # a whole state
            overrides = [o.replace(LEG_START, str(start_copy)) for o in overrides]
            leg = resume_config(run_dir, [f"steps={steps}", *overrides])
            trainer = Trainer(leg, run_dir, resume=True)
            if unfinished(trainer):
                with sigterm_as_ctrl_c():
                    trainer.fit(progress)
    finally:  # an interrupted build keeps its budget too, so that --resume goes on counting
        budget_path.write_text(json.dumps(spent(), indent=1))
    return trainer


def evaluate(
    checkpoint: str, games: int, seed: int, env: dict, max_steps: int, commit: str
) -> dict:
    """Greedy games against each baseline: ``{"random": report, "still": report, "eval": how}``
    (``commit``: the code that played them)."""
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
    figures["eval"] = {
        "games": games,
        "seed": seed,
        "max_steps": max_steps,
        "greedy": True,
        "seeds": "per-game",  # `matches.series.series_seeds`: every game on its own seed
        "commit": commit,
    }
    return figures


def reevaluate(names: list[str] | None, args: argparse.Namespace) -> None:
    """``--reevaluate``: play the zoo's champions (their shipped weights) again as `build`
    evaluates them and rewrite their figures, ``eval.commit`` saying by which code; how they
    were trained (``commit``, config, budget) stays as recorded."""
    where, commit = Path(args.zoo), _commit()  # before the first entry makes the manifest dirty
    for c in zoo.champions(where):
        if names and c.name not in names:
            continue
        figures = evaluate(
            str(c.path), args.games, c.seed + 1, c.env_config, args.max_steps, commit
        )
        c = dataclasses.replace(c, figures=figures)
        zoo.write_entry(c, where)
        print(f"{c.ref}: {c.headline()}", flush=True)


def build(recipe: Recipe, args: argparse.Namespace) -> zoo.Champion:
    """One champion: train, evaluate, copy the checkpoint into the zoo, write its entry."""
    run_dir = Path(args.runs) / recipe.name
    # The code that trains (read before training: a build takes an hour, and the checkout may
    # move on meanwhile; a resumed build records the commit of its last leg).
    commit = _commit()
    trainer = train(recipe, run_dir, args.resume, args.set, Path(args.zoo))
    cfg = trainer.config
    used = json.loads((run_dir / BUDGET_FILE).read_text())
    data = {}
    if recipe.archive is not None:  # its games count in the champion's CPU and wall time
        data = json.loads((run_dir / ARCHIVE_FILE).read_text())
        used = {k: used[k] + data[k] for k in ("cpu_seconds", "wall_seconds")}
        data["online_steps"] = int(trainer.trainer_state.get("online_steps", 0))
    figures = evaluate(
        str(trainer.run.latest), args.games, cfg.seed + 1, cfg.env, args.max_steps, commit
    )
    where = Path(args.zoo)
    where.mkdir(parents=True, exist_ok=True)
    file = f"{recipe.name}.pt"
    # A play-only copy (no optimiser states); the full checkpoint stays in the run, where
    # --resume goes on from it.
    export_play_only(trainer.run.latest, where / file)
    champion = zoo.Champion(
        name=recipe.name,
        algorithm=cfg.algo,
        file=file,
        config=_portable(cfg.to_dict(), where, run_dir),
        seed=cfg.seed,
        env_config=dict(cfg.env),
        env_steps=int(trainer.agent.steps),
        cpu_seconds=round(used["cpu_seconds"], 1),
        wall_seconds=round(used["wall_seconds"], 1),
        commit=commit,
        figures=figures,
        dataset=data,
        folder=where,
    )
    zoo.write_entry(champion, where)
    return champion


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", action="append", help="build this champion only (repeat)")
    parser.add_argument("--games", type=int, default=40, help="evaluation games per baseline")
    parser.add_argument("--max-steps", type=int, default=1000, help="env steps per eval game")
    parser.add_argument(
        "--minutes", type=float, help="override every recipe's budget (minutes; one leg)"
    )
    parser.add_argument(
        "--steps", type=int, help="override every recipe's budget (env steps; one leg)"
    )
    parser.add_argument("--runs", default="runs/zoo", help="run directories go here")
    parser.add_argument("--zoo", default=str(zoo.folder()), help="the zoo folder to write")
    parser.add_argument("--resume", action="store_true", help="continue run directories")
    parser.add_argument("--set", action="append", default=[], help="extra override key=value")
    parser.add_argument(
        "--reevaluate",
        action="store_true",
        help="train nothing: play the zoo's champions again and rewrite their figures",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    known = {r.name for r in RECIPES}
    unknown = set(args.only or []) - known
    if unknown:
        parser.error(f"no recipe {', '.join(sorted(unknown))} (recipes: {', '.join(known)})")
    if args.reevaluate:
        reevaluate(args.only, args)
        return
    for recipe in RECIPES:
        if args.only and recipe.name not in args.only:
            continue
        if args.minutes is not None or args.steps is not None:
            recipe = dataclasses.replace(recipe, steps=args.steps, minutes=args.minutes, then=())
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
