"""Weighted reward terms. A fighter's reward is exactly the sum of its terms.

- ``hit``: +``hit`` to the attacker and -``hit`` to the one hit, for each new blade contact with the
  opponent's body (not its sword or shield). Zero-sum: the outcome never inflates Elo.
- ``knockdown``: +``knockdown`` to a fighter whose opponent is knocked down (head below the env's
  ``knockdown_height``, which ends the episode) and -``knockdown`` to the one down. Zero-sum.
- ``upright``: head height above the pelvis, metres (about 0.6 standing, 0 or less fallen).
- ``approach``: decrease of the torso-to-torso distance since the last step, metres.
- ``control``: minus the mean squared action.
- ``block``: +``block`` to a fighter whose shield stopped a new blade contact (a block; it counts
  once, as a hit does). Off (0) by default: the game does not score blocks, so this is a training
  lever, a defence drill's reward, not a rule.
- ``guard``: +``guard`` x `guard_cover` per step: how near the fighter's shield is to the line
  from its torso to the opponent's sword tip while that tip is within `GUARD_REACH` of the torso
  (1 on the line, falling linearly to 0 at `GUARD_WIDTH` from it). Off (0) by default: a dense
  drill's reward for keeping the shield towards a coming blade, which the sparse ``block`` term
  does not teach (a learner exploring near the zero action never holds a shield in a blade's
  way, so it is never paid for one).
- ``balance``: -``balance`` x `balance_excess` per step: how far (metres) the fighter's
  extrapolated centre of mass (Hof et al. 2005: the centre of mass plus its velocity over
  ``sqrt(g / height)``, the point over which the body would come to rest) lies beyond
  `BALANCE_MARGIN` of the centre of its feet, horizontally. Off (0) by default: a lever against
  the lunge that topples a fighter, which the knockdown penalty pays for only once it is down.

The non-outcome terms are multiplied by ``shaping`` in [0, 1], so a trainer can anneal from dense
to sparse rewards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TERMS = ("hit", "knockdown", "upright", "approach", "control", "block", "guard", "balance")
GUARD_REACH = 0.9  #: metres from the torso within which an opponent's sword tip calls for a guard
GUARD_WIDTH = 0.5  #: metres from the torso-to-tip line at which the guard term reaches 0
#: metres from the feet's centre that the extrapolated centre of mass may reach before the balance
#: term charges: about the 75th percentile of the zoo:ppo that ships, walking in and striking
#: against `still` (it passes 0.6 m on 0.3% of its steps and never falls); a rebuild that falls
#: passes 0.6 m on 7% of them, 15-61 steps before each fall (`benchmarks/lean.py`)
BALANCE_MARGIN = 0.3
GRAVITY = 9.81


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the reward terms."""

    hit: float = 1.0  #: per hit landed (and minus per hit taken)
    knockdown: float = 3.0  #: for knocking the opponent down (minus for going down): a bout's worth
    upright: float = 0.01  #: per metre of head height above the pelvis, per step
    approach: float = 0.5  #: per metre the distance to the opponent shrank this step
    control: float = 0.001  #: per unit of mean squared action, per step
    block: float = 0.0  #: per blade stopped by this fighter's shield (off by default)
    guard: float = 0.0  #: per step, times `guard_cover` (off by default)
    balance: float = 0.0  #: per step, times minus `balance_excess` (off by default)
    shaping: float = 1.0  #: scale in [0, 1] on upright, approach, control, block, guard, balance

    def __post_init__(self) -> None:
        if not 0.0 <= self.shaping <= 1.0:
            raise ValueError(f"RewardConfig.shaping must be in [0, 1], got {self.shaping}")

    def weights(self) -> np.ndarray:
        """``(8,)`` effective weight of each term in `TERMS` order."""
        s = self.shaping
        return np.array(
            [
                self.hit,
                self.knockdown,
                s * self.upright,
                s * self.approach,
                -s * self.control,
                s * self.block,
                s * self.guard,
                -s * self.balance,
            ]
        )


def reward_terms(
    weights: np.ndarray,
    new_hits: np.ndarray,
    down: np.ndarray,
    head_above_pelvis: np.ndarray,
    dist_prev: np.ndarray,
    dist_now: np.ndarray,
    action_sq: np.ndarray,
    new_blocks: np.ndarray,
    guard: np.ndarray | float = 0.0,
    balance: np.ndarray | float = 0.0,
) -> np.ndarray:
    """``(..., 2, 8)`` weighted terms for both fighters; inputs are ``(..., 2)`` except distances
    ``(...)``. ``new_hits[..., f]`` counts hits fighter f landed this step, ``new_blocks[..., f]``
    blades fighter f's shield stopped; ``down[..., f]`` is 1 where fighter f was knocked down
    this step; ``guard[..., f]`` is fighter f's `guard_cover`, ``balance[..., f]`` its
    `balance_excess`."""
    raw = np.empty((*head_above_pelvis.shape, len(TERMS)))
    # Each term computed straight into its column (the env steps this every step: no temporaries).
    np.subtract(new_hits, new_hits[..., ::-1], out=raw[..., 0])
    np.subtract(down[..., ::-1], down, out=raw[..., 1], dtype=float)
    raw[..., 2] = head_above_pelvis
    np.subtract(dist_prev[..., None], dist_now[..., None], out=raw[..., 3])
    raw[..., 4] = action_sq
    raw[..., 5] = new_blocks
    raw[..., 6] = guard
    raw[..., 7] = balance
    raw *= weights
    return raw


def guard_cover(torso: np.ndarray, opp_tip: np.ndarray, shield: np.ndarray) -> np.ndarray:
    """``(...)`` in [0, 1]: how well a shield (centre ``shield``) covers a torso (``torso``) from
    the opponent's sword tip (``opp_tip``); world positions ``(..., 3)``. 0 where the tip is
    `GUARD_REACH` or more from the torso; else ``1 - d / GUARD_WIDTH`` clipped at 0, ``d`` the
    distance from the shield's centre to the segment torso -> tip. In zoo:ppo's games against
    zoo:ddpg the shield's centre was a median 0.25 m from that segment at the blocks and 0.46 m
    at the hits."""
    seg = opp_tip - torso
    length_sq = np.einsum("...i,...i->...", seg, seg)
    along = np.einsum("...i,...i->...", shield - torso, seg) / np.maximum(length_sq, 1e-12)
    nearest = torso + np.clip(along, 0.0, 1.0)[..., None] * seg
    d = np.linalg.norm(shield - nearest, axis=-1)
    cover = np.clip(1.0 - d / GUARD_WIDTH, 0.0, 1.0)
    return np.where(length_sq < GUARD_REACH**2, cover, 0.0)


def balance_excess(
    com: np.ndarray, com_vel: np.ndarray, feet: np.ndarray, margin: float = BALANCE_MARGIN
) -> np.ndarray:
    """``(...)`` metres, >= 0: how far the extrapolated centre of mass lies beyond ``margin`` of
    the feet's centre, horizontally. ``com`` and ``com_vel`` ``(..., 3)``: the body's centre of
    mass (world) and its velocity; ``feet`` ``(..., K, 3)``: the foot geoms' centres. The
    extrapolated centre is ``com + com_vel / sqrt(g / com_z)`` (Hof, Gazendam and Sinke 2005):
    where the inverted pendulum's motion would carry the centre of mass to rest."""
    omega = np.sqrt(GRAVITY / np.maximum(com[..., 2], 0.1))
    xcom = com[..., :2] + com_vel[..., :2] / omega[..., None]
    off = np.linalg.norm(xcom - feet[..., :2].mean(axis=-2), axis=-1)
    return np.maximum(off - margin, 0.0)
