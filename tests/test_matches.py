"""matches.match and matches.archive on the toy tag env: determinism, colours, forfeits."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import toy_tag

from agents.base import Policy
from matches.match import (
    Entrant,
    EnvSpec,
    MatchJob,
    pairing_jobs,
    play_match,
    play_pairing,
    run_job,
)
from matches.series import SeriesSummary, colours, game_seed, play_series, series_seeds

SPEC = EnvSpec("toy_tag", {"max_steps": 60})


class Chaser(Policy):
    """Runs at the opponent and attacks when close: beats `still` on the toy env."""

    def __init__(self, attack: bool = True):
        self.attack = attack

    def act(self, obs, state=None, *, reward=None, explore=False):
        rel = obs["proprio"][:, 2:4]  # (B, 2) opponent - me
        close = np.linalg.norm(rel, axis=1, keepdims=True) < 0.4
        attack = np.where(close & self.attack, 1.0, -1.0)
        return np.concatenate([np.clip(rel * 5, -1, 1), attack], axis=1).astype(np.float32), state


class Still(Policy):
    def __init__(self, dim: int = 3):
        self.dim = dim

    def act(self, obs, state=None, *, reward=None, explore=False):
        return np.zeros((len(obs["proprio"]), self.dim), np.float32), state


class Broken(Policy):
    """Behaves until `after` steps, then misbehaves in the way `how` says."""

    def __init__(self, how: str, after: int = 3):
        self.how, self.after, self.t = how, after, 0

    def act(self, obs, state=None, *, reward=None, explore=False):
        self.t += 1
        a = np.zeros((1, 3), np.float32)
        if self.t > self.after:
            if self.how == "raise":
                raise RuntimeError("boom")
            if self.how == "nan":
                a[0, 1] = np.nan
            if self.how == "inf":
                a[0, 0] = np.inf
            if self.how == "shape":
                a = np.zeros((1, 5), np.float32)
        return a, state


def env_fn(**config):
    return lambda: toy_tag.parallel_env(**{"max_steps": 60, **config})


def test_same_job_twice_gives_the_same_result_and_results_pickle():
    job = MatchJob(0, Entrant.parse("random"), Entrant.parse("random"), seed=7, env=SPEC)
    first, second = run_job(job), run_job(job)
    assert first == second
    assert pickle.loads(pickle.dumps(first)) == first
    assert pickle.loads(pickle.dumps(job)) == job
    other = run_job(MatchJob(0, job.a, job.b, seed=8, env=SPEC))
    assert other.returns != first.returns or other.steps != first.steps


def test_hits_score_and_winner_come_from_the_env():
    r = play_match(env_fn(), Chaser(), Still(), seed=1, names=("chaser", "still"))
    assert r.winner == "chaser" and r.winner_colour == "red" and r.end_reason == "hits_to_win"
    assert r.score == {"red": 3, "blue": 0} and r.hits["red"] == 3
    assert sum(r.hits_by_part["red"].values()) == 3 and r.forfeit is None
    assert r.score_a == 1.0


def test_blocks_are_credited_to_the_target():
    r = play_match(env_fn(), Chaser(), Chaser(), seed=2)
    assert r.blocks["red"] > 0 and r.blocks["blue"] > 0
    assert r.hits == {"red": 0, "blue": 0} and r.draw


def test_pairing_plays_both_colours_each_game_on_its_own_seed():
    jobs = pairing_jobs(Entrant.parse("random"), Entrant.parse("still"), seed=3, env=SPEC, games=4)
    assert [j.a_colour for j in jobs] == ["red", "blue", "red", "blue"]
    assert [j.seed for j in jobs] == series_seeds(3, 4) and len({j.seed for j in jobs}) == 4
    assert [j.index for j in jobs] == [0, 1, 2, 3]
    results = play_pairing(env_fn(), Chaser(), Still(), seed=3, names=("chaser", "still"))
    assert [(r.a_colour, r.b_colour) for r in results] == [("red", "blue"), ("blue", "red")]
    assert [r.winner for r in results] == ["chaser", "chaser"]
    assert [r.winner_colour for r in results] == ["red", "blue"]


def test_the_seeding_rule_is_pinned():
    # Stored tournaments resume by recomputing the seeds of the games still to play: changing
    # this rule would give an interrupted tournament other games than it started with.
    assert game_seed(0, 0) == 2968811710 and game_seed(3, 1) == 457190280
    assert game_seed(game_seed(11, 4), 1) == 4129472439  # tournament seed 11, pairing 4, game 2
    assert series_seeds(3, 3) == [game_seed(3, 0), game_seed(3, 1), game_seed(3, 2)]
    # the older rule, each colour-swapped pair on one seed, as tournaments stored by it resume
    assert series_seeds(3, 4, paired=True) == [game_seed(3, 0)] * 2 + [game_seed(3, 1)] * 2
    assert [colours(g) for g in range(3)] == [("red", "blue"), ("blue", "red"), ("red", "blue")]


def test_a_series_between_deterministic_policies_plays_distinct_games():
    # The swordfight start is mirror symmetric (both fighters get the same seeded noise): on one
    # seed, two deterministic policies play the same game on either colour, so colour-swapped
    # pairs on one seed counted each game twice.
    from arena.env.swordfight_v0 import parallel_env

    results = play_series(parallel_env, Still(21), Still(21), 2, seed=0, max_steps=10)
    assert results[0].seed != results[1].seed
    assert results[0].returns["red"] != results[1].returns["blue"]
    paired = [
        play_match(
            parallel_env, Still(21), Still(21), seed=results[0].seed, a_colour=c, max_steps=10
        )
        for c in ("red", "blue")
    ]
    # one game, seen from each side (to rounding: the physics' order of bodies differs)
    assert paired[0].returns["red"] == pytest.approx(paired[1].returns["blue"], rel=1e-9)


def test_series_summary_is_the_series_from_a_side():
    recorded = []
    results = play_series(
        env_fn(),
        Chaser(),
        Still(),
        4,
        seed=3,
        names=("chaser", "still"),
        recorder=lambda g: recorded.append(g),  # None: nothing recorded
        max_steps=40,
    )
    assert recorded == [0, 1, 2, 3] and [r.index for r in results] == [0, 1, 2, 3]
    assert [r.a_colour for r in results] == ["red", "blue", "red", "blue"]
    assert [r.seed for r in results] == series_seeds(3, 4)
    s = SeriesSummary.of(results)
    assert (s.games, s.wins, s.draws, s.losses) == (4, 4, 0, 0) and s.score == 1.0
    hits = [r.hits[r.a_colour] for r in results]
    assert s.hits_per_game == np.mean(hits) > 0 and s.hits_taken_per_game == 0.0
    assert s.mean_return == np.mean([r.returns[r.a_colour] for r in results])
    assert s.steps_per_game == np.mean([r.steps for r in results])
    assert s.end_reasons == {"hits_to_win": 4}
    assert s.to_dict()["win_rate"] == 1.0
    firsts = [r.first_hit[r.a_colour] for r in results]
    assert all(1 <= f <= r.steps for f, r in zip(firsts, results, strict=True))
    assert s.median_first_hit_step == np.median(firsts) and s.lost_by_fall == 0.0
    assert all(r.first_hit[r.b_colour] is None for r in results)  # still never hits
    even = SeriesSummary.of(play_series(env_fn(), Still(), Still(), 2, seed=0, max_steps=5))
    assert (even.draws, even.points, even.score) == (2, 1.0, 0.5)
    assert even.median_first_hit_step is None  # no hit in most games: the median is never
    with pytest.raises(ValueError):
        play_series(env_fn(), Still(), Still(), 0, seed=0)


@pytest.mark.parametrize(
    ("how", "reason"),
    [
        ("raise", "blue forfeits: policy raised RuntimeError: boom"),
        ("nan", "blue forfeits: policy returned NaN"),
        ("inf", "blue forfeits: policy returned inf"),
        ("shape", "blue forfeits: policy returned shape (1, 5), expected (1, 3)"),
    ],
)
def test_a_misbehaving_policy_forfeits(how, reason):
    r = play_match(env_fn(), Still(), Broken(how), seed=0, names=("good", "bad"))
    assert r.forfeit == reason
    assert r.winner == "good" and r.end_reason == "forfeit" and r.steps == 3


def test_both_forfeiting_is_a_draw():
    r = play_match(env_fn(), Broken("nan", 0), Broken("raise", 0), seed=0)
    assert r.draw and "red forfeits" in r.forfeit and "blue forfeits" in r.forfeit


def test_plain_env_defaults_winner_by_return_and_runner_cap():
    # The bare env has no score/winner/events in info: the higher return wins.
    r = play_match(env_fn(bare=True), Chaser(), Still(), seed=1, names=("chaser", "still"))
    assert r.winner == "chaser" and r.end_reason == "terminated" and r.returns["red"] == 3.0
    capped = play_match(env_fn(bare=True), Still(), Still(), seed=1, max_steps=5)
    assert capped.steps == 5 and capped.end_reason == "max_steps" and capped.draw


def test_unloadable_entrant_forfeits_before_the_first_step(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    job = MatchJob(0, Entrant.parse("random"), Entrant.parse(str(bad)), seed=0, env=SPEC)
    r = run_job(job)
    assert r.winner == "random" and r.steps == 0 and "blue forfeits: could not load" in r.forfeit


def test_checkpoint_entrant_plays(tmp_path):
    import agents

    env = toy_tag.parallel_env()
    agent = agents.make("random", env.observation_space("red"), env.action_space("red"))
    path = agents.save(agent, tmp_path / "rand.pt")
    e = Entrant.parse(f"champ={path}")
    assert (e.name, e.kind) == ("champ", "checkpoint")
    job = MatchJob(0, e, Entrant.parse("still"), seed=4, env=SPEC)
    r = run_job(job)
    assert r.forfeit is None and r.a == "champ" and r == run_job(job)


def test_archive_round_trip(tmp_path):
    from agents.datasets import TrajectoryDataset
    from matches.archive import MatchArchive

    env = toy_tag.parallel_env()
    with MatchArchive(tmp_path / "ds", env.observation_space("red"), env.action_space("red")) as a:
        r = play_match(env_fn(), Chaser(), Still(), seed=1, archive=a, names=("chaser", "still"))
        kept = play_match(env_fn(), Chaser(), Still(), seed=1, keep_episodes=True).episodes
    ds = TrajectoryDataset(tmp_path / "ds")
    assert ds.num_episodes == 2 and list(ds.episode_lengths()) == [r.steps, r.steps]
    red, blue = ds.episode_info(0), ds.episode_info(1)
    assert red["meta"]["entrant"] == "chaser" and red["meta"]["outcome"] == 1.0
    assert blue["meta"]["colour"] == "blue" and blue["meta"]["outcome"] == 0.0
    assert red["terminated"] and red["return"] == 3.0
    ep = ds.episode(0)
    np.testing.assert_array_equal(
        ep["observation", "vision"].numpy(), kept[0].observations["vision"]
    )
    np.testing.assert_allclose(ep["action"].numpy(), kept[0].actions)
    # observations[t] is what the fighter saw before acting: the first is the reset observation
    first, _ = toy_tag.parallel_env().reset(seed=1)
    np.testing.assert_array_equal(kept[0].observations["proprio"][0], first["red"]["proprio"])


def test_swordfight_match_is_deterministic_and_swaps_colours():
    spec = EnvSpec("arena.swordfight_v0", {"max_steps": 20})  # random falls after about 25
    jobs = pairing_jobs(Entrant.parse("random"), Entrant.parse("still"), seed=5, env=spec)
    first = [run_job(j) for j in jobs]
    assert [r.a_colour for r in first] == ["red", "blue"]
    assert all(r.steps == 20 and r.end_reason == "time_limit" and r.forfeit is None for r in first)
    assert [run_job(j) for j in reversed(jobs)][::-1] == first  # order in a worker is irrelevant


def test_games_play_with_one_torch_thread_and_give_the_count_back(monkeypatch):
    import torch

    import matches.tournament as tournament

    seen, done = [], []

    class Counting(Still):
        def act(self, obs, state=None, *, reward=None, explore=False):
            seen.append(torch.get_num_threads())
            return super().act(obs, state)

    def counting_job(job):
        seen.append(torch.get_num_threads())
        return run_job(job)

    monkeypatch.setattr(tournament, "run_job", counting_job)
    jobs = pairing_jobs(
        Entrant.parse("random"), Entrant.parse("still"), seed=0, env=SPEC, games=1, max_steps=5
    )
    threads = torch.get_num_threads()
    torch.set_num_threads(3)
    try:
        results = play_series(
            env_fn(), Counting(), Still(), 2, seed=0, max_steps=5, progress=done.append
        )
        after_series = torch.get_num_threads()
        list(tournament.MatchRunner(1).run(jobs))  # a tournament with one worker: in process
        after_tournament = torch.get_num_threads()
    finally:
        torch.set_num_threads(threads)
    assert seen and set(seen) == {1}
    assert after_series == after_tournament == 3
    assert done == results  # progress heard of each game, in order
