"""One match between two policies in any two-player PettingZoo parallel env.

A match is a pure job: a `MatchJob` (two `Entrant` references, a seed, an `EnvSpec`, the
colours) goes in, a `MatchResult` comes out; both are picklable and hold no live objects, so a
process pool or Ray tasks can run them. The same job always gives the same result: the env reset
and every seeded policy draw from the match seed.

The env may offer more than the PettingZoo surface (the swordfight env does); each extra is
optional and has a default:

- ``info[agent]["score"]`` ``{colour: hits}`` (default: hits counted from events),
- ``info[agent]["events"]`` ``[{"type": "hit"|"block", "attacker", "target", "part"}]``, each
  optionally with ``"pos"``, the world contact point (the recorder marks it in 3D),
- ``info[agent]["diverged"]``, and at the last step ``info[agent]["winner"]`` (a colour or None)
  and ``info[agent]["end_reason"]`` (default winner: higher score, else higher return),
- ``info[agent]["down"]``: that fighter went down this step (default: a game whose end reason
  is "knockdown" was lost by the one that fell, and a knockdown draw means both fell; so when
  both fall in one step and the score decides, the winner's fall is missed).

A policy that raises, or returns NaN, inf or the wrong shape, forfeits: the game ends there and
the other side wins, with the reason recorded ("blue forfeits: policy returned NaN").

Inside, `play_match` is three parts: the game loop (`_play_game`: env, two policies, their state,
rewards, forfeits), the tally of hits, blocks and falls from the info (`_FightTally`, an
observer like the recorder), and the winner rule (`_winner`), which holds once for every way a
game ends, forfeits before the first step included. Seeds and colours of several games follow
`matches.series`.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from matches.series import COLOURS, colours, game_seed, play_series, series_seeds

log = logging.getLogger(__name__)


# -- references ------------------------------------------------------------------------------
@dataclass(frozen=True)
class EnvSpec:
    """A picklable recipe for an env: ``"package.module:factory"`` called with ``config``."""

    entry: str  #: "module" (factory `parallel_env`) or "module:function"
    config: Mapping[str, Any] = field(default_factory=dict)  #: keyword arguments of the factory

    def make(self) -> Any:
        """Import the module and build a fresh env."""
        module, _, fn = self.entry.partition(":")
        return getattr(importlib.import_module(module), fn or "parallel_env")(**dict(self.config))

    def with_config(self, **overrides: Any) -> EnvSpec:
        """A copy with some config keys replaced."""
        return EnvSpec(self.entry, {**dict(self.config), **overrides})


@dataclass(frozen=True)
class Entrant:
    """A player: a registered agent name or a checkpoint path, under a display name."""

    name: str  #: unique display name in a tournament
    ref: str  #: agent registry name, or checkpoint path
    kind: str = "agent"  #: "agent" | "checkpoint"

    @classmethod
    def parse(cls, text: str) -> Entrant:
        """``"random"``, ``"runs/sac/last.pt"`` or ``"champ=runs/sac/last.pt"`` (explicit name).

        A reference that names an existing path, or looks like one (has a separator or a file
        suffix), is a checkpoint; anything else is an agent name.
        """
        name, sep, ref = text.partition("=")
        if not sep:
            name, ref = "", text
        looks_like_path = (
            os.sep in ref or "/" in ref or Path(ref).suffix != "" or Path(ref).exists()
        )
        kind = "checkpoint" if looks_like_path else "agent"
        if not name:
            name = Path(ref).stem if kind == "checkpoint" else ref
        return cls(name=name, ref=ref, kind=kind)


@dataclass(frozen=True)
class MatchJob:
    """Everything a worker needs to play one game; picklable, no live objects."""

    index: int  #: schedule index in its tournament (0 outside one)
    a: Entrant
    b: Entrant
    seed: int
    env: EnvSpec
    a_colour: str = "red"  #: the colour `a` plays; `b` plays the other
    max_steps: int | None = None  #: runner-side cap on env steps (None: the env decides)
    record_path: str | None = None  #: write an .rrd recording here
    keep_episodes: bool = False  #: return both fighters' trajectories with the result
    meta: Mapping[str, Any] = field(default_factory=dict)  #: round, bracket, ... (passed on)


@dataclass(frozen=True)
class MatchResult:
    """What a game produced. Keyed by colour where a side is meant; `winner` is an entrant name."""

    a: str  #: entrant name playing `a_colour`
    b: str
    a_colour: str
    b_colour: str
    winner: str | None  #: entrant name, or None for a draw
    winner_colour: str | None
    score: dict[str, int]  #: {colour: score} (hits landed)
    hits: dict[str, int]  #: {colour: hits landed}
    blocks: dict[str, int]  #: {colour: blocks made (as the target of an attack)}
    hits_by_part: dict[str, dict[str, int]]  #: {colour: {part: hits landed there}}
    steps: int
    end_reason: str  #: env's reason, "forfeit", "max_steps", "terminated" or "truncated"
    forfeit: str | None  #: e.g. "blue forfeits: policy returned NaN"
    returns: dict[str, float]  #: {colour: undiscounted return}
    seed: int
    index: int = 0
    recording: str | None = None
    #: {colour: went down (a knockdown)}; empty where the game's maker did not say
    fell: dict[str, bool] = field(default_factory=dict)
    #: {colour: env step (1-based) of its first hit, None if it landed none}
    first_hit: dict[str, int | None] = field(default_factory=dict)
    meta: Mapping[str, Any] = field(default_factory=dict)
    wall_s: float = field(default=0.0, compare=False)
    #: `matches.archive.Episode` per fighter when asked for (``keep_episodes``); not stored
    episodes: tuple[Any, ...] | None = field(default=None, compare=False, repr=False)
    #: why a recording asked for was not written (a full disk, ...); the game itself stands
    recording_error: str | None = field(default=None, compare=False)

    @property
    def score_a(self) -> float:
        """1 if `a` won, 0 if it lost, 0.5 for a draw (the Elo outcome)."""
        return 0.5 if self.winner is None else float(self.winner == self.a)

    @property
    def draw(self) -> bool:
        return self.winner is None

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (for the store and reports)."""
        return dataclasses.asdict(self)


class MatchObserver(Protocol):
    """Something that watches a match: the recorder and the trajectory archive."""

    def on_reset(self, env: Any, obs: dict, infos: dict, colours: Mapping[str, str]) -> None:
        """``colours`` maps colour -> entrant name."""

    def on_step(
        self,
        step: int,
        prev_obs: dict,
        actions: dict,
        obs: dict,
        rewards: dict,
        terminations: dict,
        truncations: dict,
        infos: dict,
    ) -> None:
        """Called after env step `step` (1-based)."""

    def on_end(self, result: MatchResult) -> str | None:
        """Finish; return the path written, if any."""


class Forfeit(Exception):
    """A policy broke the rules; carries the colour that forfeits and why."""

    def __init__(self, colour: str, reason: str):
        super().__init__(f"{colour} forfeits: {reason}")
        self.colour, self.reason = colour, reason


# -- loading entrants --------------------------------------------------------------------------
#: The seeding rule's older name (`matches.series.game_seed`; the same rule).
seed_for = game_seed


_CHECKPOINT_CACHE: dict[tuple[str, float], Any] = {}


def _load_checkpoint(path: str, observation_space: Any, action_space: Any) -> Any:
    """`agents.load(path)` checked against the env's spaces, cached per process by
    (path, mtime) so a worker loads each checkpoint once."""
    key = (str(Path(path).resolve()), Path(path).stat().st_mtime)
    if key not in _CHECKPOINT_CACHE:
        from agents.checkpoint import load  # torch: only when a checkpoint plays

        # On the CPU on every machine: a game asks for one action at a time, and a GPU in each
        # worker process would cost a CUDA context per process for no speed.
        _CHECKPOINT_CACHE[key] = load(
            path, observation_space=observation_space, action_space=action_space, device="cpu"
        )
    return _CHECKPOINT_CACHE[key]


def load_policy(entrant: Entrant, observation_space: Any, action_space: Any, *, seed: int) -> Any:
    """Build the entrant's `agents.Policy` for one side of a match."""
    if entrant.kind == "checkpoint":
        obj = _load_checkpoint(entrant.ref, observation_space, action_space)
    else:
        import agents

        try:  # baselines and most agents take a seed; those that don't are deterministic
            obj = agents.make(entrant.ref, observation_space, action_space, seed=seed)
        except TypeError as exc:
            if "seed" not in str(exc):
                raise
            obj = agents.make(entrant.ref, observation_space, action_space)
    policy = obj.policy() if hasattr(obj, "policy") and callable(obj.policy) else obj
    rng = getattr(policy, "rng", None)
    if isinstance(rng, np.random.Generator):  # seeded from the match, not from the checkpoint
        policy.rng = np.random.default_rng(seed)
    return policy


# -- playing -------------------------------------------------------------------------------------
def _batch(obs: Any) -> Any:
    """One observation -> a batch of one (dict entries batched separately)."""
    if isinstance(obs, Mapping):
        return {k: _batch(v) for k, v in obs.items()}
    return np.asarray(obs)[None]


def _checked_action(colour: str, out: Any, action_space: Any) -> np.ndarray:
    if not (isinstance(out, tuple) and len(out) == 2):
        raise Forfeit(colour, f"policy returned {type(out).__name__}, expected (actions, state)")
    try:
        act = np.asarray(out[0], dtype=np.float32)
    except (TypeError, ValueError) as exc:
        raise Forfeit(colour, f"policy returned non-numeric actions ({exc})") from None
    want = (1, *action_space.shape)
    if act.shape != want:
        raise Forfeit(colour, f"policy returned shape {act.shape}, expected {want}")
    if np.isnan(act).any():
        raise Forfeit(colour, "policy returned NaN")
    if np.isinf(act).any():
        raise Forfeit(colour, "policy returned inf")
    low, high = getattr(action_space, "low", None), getattr(action_space, "high", None)
    if low is not None:
        act = np.clip(act, low, high)
    return act[0]


def _resolve_colour(a_colour: str, agents: Sequence[str]) -> tuple[str, str]:
    if len(agents) != 2:
        raise ValueError(f"a match needs a two-player env, got agents {list(agents)}")
    if a_colour in agents:
        a = a_colour
    elif a_colour in COLOURS:  # "red"/"blue" name the first/second side of any env
        a = agents[COLOURS.index(a_colour)]
    else:
        raise ValueError(f"unknown colour {a_colour!r}; the env's agents are {list(agents)}")
    return a, agents[1 - list(agents).index(a)]


@dataclass
class _Played:
    """What the game loop saw, before any tally or winner rule."""

    steps: int
    returns: dict[str, float]  #: {colour: undiscounted return}
    info: dict[str, Any]  #: match-level info (`_shared_info`), the latest value of each key
    end_reason: str
    forfeits: list[Forfeit]  #: the sides that broke the rules (then end_reason is "forfeit")


def _play_game(
    env: Any,
    policies: Mapping[str, Any],
    *,
    seed: int,
    max_steps: int | None,
    explore: bool,
    observers: Sequence[MatchObserver],
    names: Mapping[str, str],
) -> _Played:
    """Step `env` with ``policies`` ({colour: policy}, A's colour first) until the env ends the
    game, the runner's cap ``max_steps`` is reached, or a policy forfeits. Knows nothing of what
    the game is about: hits and winners are read from the result by `_FightTally` and `_winner`.
    """
    sides = tuple(policies)
    obs, infos = env.reset(seed=seed)
    spaces = {c: env.action_space(c) for c in sides}
    states = {c: p.initial_state(1) for c, p in policies.items()}
    last_reward: dict[str, np.ndarray | None] = dict.fromkeys(sides)
    returns = dict.fromkeys(sides, 0.0)
    info = _shared_info(infos, sides)
    for o in observers:
        o.on_reset(env, obs, infos, names)
    steps, forfeits, capped = 0, [], False
    terms = truncs = {}
    while env.agents:
        if max_steps is not None and steps >= max_steps:
            capped = True
            break
        actions = {}
        for c in env.agents:
            try:
                out = policies[c].act(
                    _batch(obs[c]), states[c], reward=last_reward[c], explore=explore
                )
                actions[c] = _checked_action(c, out, spaces[c])
                states[c] = out[1]
            except Forfeit as f:
                forfeits.append(f)
            except Exception as exc:  # any error in a policy is that side's forfeit
                log.info("policy for %s raised", c, exc_info=True)
                forfeits.append(Forfeit(c, f"policy raised {type(exc).__name__}: {exc}"))
        if forfeits:
            break
        prev_obs = obs
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
        for c in sides:
            r = float(rewards.get(c, 0.0))
            returns[c] += r
            last_reward[c] = np.array([r], dtype=np.float32)
        info.update(_shared_info(infos, sides))
        for o in observers:
            o.on_step(steps, prev_obs, actions, obs, rewards, terms, truncs, infos)
    if forfeits:
        end_reason = "forfeit"
    elif capped:
        end_reason = "max_steps"
    elif info.get("diverged") and "end_reason" not in info:
        end_reason = "diverged"
    else:
        end_reason = str(info.get("end_reason") or _default_end_reason(terms, truncs))
    return _Played(steps, returns, info, end_reason, forfeits)


class _FightTally:
    """Hits and blocks per colour from ``info["events"]``, falls from ``info[colour]["down"]``
    (`MatchObserver` of one game).

    A hit is credited to its attacker (and the body part it struck), a block to the target who
    made it. The score is the env's ``info["score"]`` where it keeps one, else hits landed.
    """

    def __init__(self, sides: Sequence[str]):
        self.sides = tuple(sides)
        self.hits = dict.fromkeys(self.sides, 0)
        self.blocks = dict.fromkeys(self.sides, 0)
        self.hits_by_part: dict[str, dict[str, int]] = {c: {} for c in self.sides}
        self.down = dict.fromkeys(self.sides, False)
        self.first_hit: dict[str, int | None] = dict.fromkeys(self.sides, None)
        self.reports_down = False  #: the env says who went down (else `fell` infers it)

    def on_reset(self, env: Any, obs: dict, infos: dict, colours: Mapping[str, str]) -> None:
        pass

    def on_step(self, step, prev_obs, actions, obs, rewards, terms, truncs, infos) -> None:
        for ev in _shared_info(infos, self.sides).get("events", ()) or ():
            if ev.get("type") == "hit" and ev.get("attacker") in self.hits:
                self.hits[ev["attacker"]] += 1
                if self.first_hit[ev["attacker"]] is None:
                    self.first_hit[ev["attacker"]] = int(step)
                by_part = self.hits_by_part[ev["attacker"]]
                part = str(ev.get("part", "?"))
                by_part[part] = by_part.get(part, 0) + 1
            elif ev.get("type") == "block" and ev.get("target") in self.blocks:
                self.blocks[ev["target"]] += 1
        for c in self.sides:
            own = infos.get(c) or {}
            if "down" in own:
                self.reports_down = True
                self.down[c] |= bool(own["down"])

    def on_end(self, result: MatchResult) -> str | None:
        return None

    def score(self, info: Mapping[str, Any]) -> dict[str, int]:
        """``{colour: score}`` at the end of a game whose match-level info is ``info``."""
        score = {c: int(v) for c, v in (info.get("score") or self.hits).items() if c in self.sides}
        return {c: score.get(c, 0) for c in self.sides}

    def fell(self, end_reason: str, winner: str | None) -> dict[str, bool]:
        """``{colour: went down}``: as the env reported, else inferred from a "knockdown" end
        (the loser fell; in a draw, both did)."""
        if self.reports_down:
            return dict(self.down)
        if end_reason != "knockdown":
            return dict.fromkeys(self.sides, False)
        return {c: winner is None or c != winner for c in self.sides}


def _winner(
    sides: tuple[str, str], played: _Played, tally: _FightTally, score: Mapping[str, int]
) -> str | None:
    """The winning colour, or None for a draw; the one winner rule, forfeits included:

    1. a side that forfeits loses (both forfeiting: a draw);
    2. else the env's ``info["winner"]``, unless the runner's cap ended the game;
    3. else the higher score, where the env keeps a score or any hit landed;
    4. else the higher return.
    """
    ca, cb = sides
    forfeited = {f.colour for f in played.forfeits}
    if forfeited:
        return None if forfeited >= {ca, cb} else (cb if ca in forfeited else ca)
    if played.end_reason != "max_steps" and "winner" in played.info:
        return played.info["winner"]
    if "score" in played.info or any(tally.hits.values()):
        return _larger(score, ca, cb)
    return _larger(played.returns, ca, cb)


def _result(
    sides: tuple[str, str],
    names: tuple[str, str],
    played: _Played,
    tally: _FightTally,
    *,
    seed: int,
    index: int,
    meta: Mapping[str, Any] | None,
) -> MatchResult:
    """A game's `MatchResult` from what the loop saw and what the tally counted."""
    score = tally.score(played.info)
    winner_colour = _winner(sides, played, tally, score)
    entrant = dict(zip(sides, names, strict=True))
    return MatchResult(
        a=names[0],
        b=names[1],
        a_colour=sides[0],
        b_colour=sides[1],
        winner=entrant.get(winner_colour) if winner_colour is not None else None,
        winner_colour=winner_colour,
        score=score,
        hits=tally.hits,
        blocks=tally.blocks,
        hits_by_part=tally.hits_by_part,
        steps=played.steps,
        end_reason=played.end_reason,
        forfeit="; ".join(str(f) for f in played.forfeits) or None,
        returns=played.returns,
        seed=seed,
        index=index,
        fell=tally.fell(played.end_reason, winner_colour),
        first_hit=dict(tally.first_hit),
        meta=dict(meta or {}),
    )


def play_match(
    env_fn_or_spec: EnvSpec | Callable[[], Any],
    policy_a: Any,
    policy_b: Any,
    *,
    seed: int,
    a_colour: str = "red",
    max_steps: int | None = None,
    recorder: MatchObserver | str | os.PathLike | None = None,
    archive: Any = None,
    keep_episodes: bool = False,
    names: tuple[str, str] = ("a", "b"),
    index: int = 0,
    meta: Mapping[str, Any] | None = None,
    explore: bool = False,
) -> MatchResult:
    """Play one game of `policy_a` (as `a_colour`) against `policy_b`; return its result.

    Policies act greedily unless ``explore`` (sample, as in training).

    ``recorder`` is a `matches.recorder.MatchRecorder` or a path to write an .rrd to; a
    recording that cannot be written (a full disk) is logged and named in
    ``result.recording_error``, and the result comes back without it;
    ``archive`` a `matches.archive.MatchArchive` that receives both fighters' episodes;
    ``keep_episodes`` returns them in ``result.episodes`` instead. ``names`` are the entrant
    names the result uses for the winner.
    """
    t0 = time.perf_counter()
    env = env_fn_or_spec.make() if isinstance(env_fn_or_spec, EnvSpec) else env_fn_or_spec()
    if isinstance(recorder, str | os.PathLike):
        from matches.recorder import MatchRecorder

        recorder = MatchRecorder(recorder)
    collector = None
    if archive is not None or keep_episodes:
        from matches.archive import EpisodeCollector

        collector = EpisodeCollector()
    try:
        sides = _resolve_colour(a_colour, env.possible_agents)
        tally = _FightTally(sides)
        observers = [o for o in (tally, recorder, collector) if o is not None]
        played = _play_game(
            env,
            dict(zip(sides, (policy_a, policy_b), strict=True)),
            seed=seed,
            max_steps=max_steps,
            explore=explore,
            observers=observers,
            names=dict(zip(sides, names, strict=True)),
        )
    finally:
        env.close()
    result = _result(sides, names, played, tally, seed=seed, index=index, meta=meta)
    path = failed = None
    for o in observers:
        if o is not recorder:
            o.on_end(result)
            continue
        # A recording that cannot be written fails alone: the game was played and stands.
        try:
            path = o.on_end(result)
        except OSError as exc:
            failed = f"{exc.filename or getattr(o, 'path', '')}: {exc.strerror or exc}"
            log.warning("game %d (%s vs %s) not recorded: %s", index, *names, failed)
    episodes = None
    if collector is not None:
        if archive is not None:
            archive.add(collector.episodes)
        if keep_episodes:
            episodes = tuple(collector.episodes)
    return dataclasses.replace(
        result,
        recording=path,
        recording_error=failed,
        episodes=episodes,
        wall_s=time.perf_counter() - t0,
    )


def _shared_info(infos: Mapping[str, Any], colours: Sequence[str]) -> dict[str, Any]:
    """The match-level keys (score, events, winner, ...) from the first side that has them."""
    out: dict[str, Any] = {}
    for c in colours:
        for k, v in (infos.get(c) or {}).items():
            out.setdefault(k, v)
    out.pop("reward_terms", None)  # per-agent, not match-level
    return out


def _default_end_reason(terms: Mapping[str, bool], truncs: Mapping[str, bool]) -> str:
    if any(terms.values()):
        return "terminated"
    return "truncated" if any(truncs.values()) else "ended"


def _larger(values: Mapping[str, float], ca: str, cb: str) -> str | None:
    if math.isclose(values[ca], values[cb], abs_tol=1e-9):
        return None
    return ca if values[ca] > values[cb] else cb


# -- jobs ---------------------------------------------------------------------------------------
def run_job(job: MatchJob) -> MatchResult:
    """Play `job` start to finish in this process (the function worker processes run).

    Loading errors become a forfeit of the side that failed to load, so one broken checkpoint
    cannot stop a tournament after validation passed.
    """
    env = job.env.make()
    try:
        sides = _resolve_colour(job.a_colour, env.possible_agents)
        obs_spaces = {c: env.observation_space(c) for c in sides}
        act_spaces = {c: env.action_space(c) for c in sides}
    finally:
        env.close()
    policies, broken = {}, []
    for side, (colour, entrant) in enumerate(zip(sides, (job.a, job.b), strict=True)):
        try:
            policies[colour] = load_policy(
                entrant, obs_spaces[colour], act_spaces[colour], seed=game_seed(job.seed, side)
            )
        except Exception as exc:
            log.warning("could not load %s: %s", entrant.name, exc)
            broken.append(Forfeit(colour, f"could not load {entrant.ref!r} ({exc})"))
    names = (job.a.name, job.b.name)
    if broken:  # forfeited before the first step
        played = _Played(0, dict.fromkeys(sides, 0.0), {}, "forfeit", broken)
        return _result(
            sides, names, played, _FightTally(sides), seed=job.seed, index=job.index, meta=job.meta
        )

    return play_match(
        job.env,
        policies[sides[0]],
        policies[sides[1]],
        seed=job.seed,
        a_colour=sides[0],
        max_steps=job.max_steps,
        recorder=job.record_path,
        keep_episodes=job.keep_episodes,
        names=names,
        index=job.index,
        meta=job.meta,
    )


def pairing_jobs(
    a: Entrant,
    b: Entrant,
    *,
    seed: int,
    env: EnvSpec,
    games: int = 2,
    first_index: int = 0,
    max_steps: int | None = None,
    meta: Mapping[str, Any] | None = None,
    paired: bool = False,
) -> list[MatchJob]:
    """The games of one pairing as jobs, by the series rules of `matches.series`: colours
    alternate and each game has a seed of its own (``paired``: the older rule, each
    colour-swapped pair on one seed, for a tournament stored with it)."""
    return [
        MatchJob(
            index=first_index + g,
            a=a,
            b=b,
            seed=s,
            env=env,
            a_colour=colours(g)[0],
            max_steps=max_steps,
            meta={**dict(meta or {}), "game": g},
        )
        for g, s in enumerate(series_seeds(seed, games, paired=paired))
    ]


def play_pairing(
    env_fn_or_spec: EnvSpec | Callable[[], Any],
    policy_a: Any,
    policy_b: Any,
    *,
    seed: int,
    games: int = 2,
    max_steps: int | None = None,
    names: tuple[str, str] = ("a", "b"),
) -> list[MatchResult]:
    """`matches.series.play_series` under its older name: `games` games between two live
    policies, `policy_a` red in even games and blue in odd ones, each game on its own seed."""
    return play_series(
        env_fn_or_spec, policy_a, policy_b, games, seed=seed, max_steps=max_steps, names=names
    )
