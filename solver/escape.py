"""A way out for the proxies that the start-inside ramp could not push out (issue 16).

The ramp (:mod:`solver.limits`) pushes the hand out of a prop by the step's LCP: each step is the
equilibrium of the compliant hand within its joint limits and the joint speed bound, linearised where
the step starts.  Where the only ways out lie further away in joint space (the straight push goes
deeper first, or runs into a limit: a finger curled around a box placed obliquely through it), no step
moves the hand out and the ramp stalls.  This module searches for such a way out, from where the
hand is when the ramp stalls or overruns (:func:`solver.synthesis._escape_step`), for each group of
stuck proxies:

- the groups: the stuck proxies of each finger (the branch of the hand they ride on), and those on
  the palm;
- the *joints* that may carry a group out: those on its links' chains that do not carry every proxy
  (a finger's own joints; for the palm's group, the wrist joints, the fingers carried along);
- the candidate postures of those joints: every corner of their limit box and the rest posture (0,
  clipped to the limits), approached along the straight line in joint space from where the hand is;
- on each line, the first of ``samples`` points at which every proxy of the group is out of every
  body (depth ≤ 0, ``depth(θ)`` as the step's contact search measures it) and no other proxy the
  joints carry is deeper than it is now;
- of those, first the ones whose way there (the samples before it) keeps every carried proxy within
  ``PATH_TOL`` of its depth now (the group passes through the prop it is inside, but no deeper than it
  started), then the least excess where every way goes deeper; among equals the nearest in max-norm
  (the fewest steps at the speed bound).  The way is checked at the samples only, and preferred, not
  required: a check that refused deeper ways left a Rigify hand under Suzanne with none.

The search is a pure function of ``depth``; :mod:`solver.synthesis` moves the joints there at the
speed bound with the contacts of the proxies the escape prescribes set aside (its fingers pass
through the prop that they are already inside) and hands them back to the contact solve once the
group is out.  None for a group: no way out within the limits exists on these lines (a palm that only the
root, which the capture drives, could carry out), or its joints follow their reference rigidly.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["Escape", "escape_groups", "escape_joints", "find_escape"]

MAX_CORNERS_JOINTS = 6  # 2^6 corners at most: a group with more joints tries the rest posture only


@dataclass(frozen=True)
class Escape:
    """A way out for ``proxies`` (indices): their ``joints`` (q,) moved to ``target`` (q,) (rad), the
    largest joint change ``distance`` (rad) away from where the search started; ``moved``: the proxies
    whose motion the escape prescribes (those joints carry them, and every joint of their own that
    moves them is one of those; their contacts are set aside while it is under way)."""

    proxies: tuple
    joints: np.ndarray
    target: np.ndarray
    distance: float
    moved: tuple = ()


def _carry_all(hand) -> np.ndarray:
    """(n,) bool: the joints that carry every proxy (the wrist of a hand)."""
    return hand.ancestors[hand.proxy_links].all(axis=0)


def escape_groups(hand, proxies) -> list[tuple]:
    """``proxies`` grouped by the branch they ride on: the first joint on their chain (from the root)
    that does not carry every proxy (a finger's first joint); proxies that no such joint carries (on
    the palm) form one group."""
    everything = _carry_all(hand)
    depth = hand.ancestors.sum(axis=1)  # a joint's place on its chain: how many joints lead to it
    groups = {}
    for p in proxies:
        chain = np.flatnonzero(hand.ancestors[hand.proxy_links[p]] & ~everything)
        key = int(chain[np.argmin(depth[chain])]) if len(chain) else -1
        groups.setdefault(key, []).append(int(p))
    return [tuple(g) for _, g in sorted(groups.items())]


def escape_joints(hand, proxies, movable=None) -> np.ndarray:
    """The joints (indices) that may carry the group ``proxies`` out: those on their links' chains that
    do not carry every proxy (the finger's own joints); for a group on the palm, every joint on their
    chains (the wrist); of them only the ``movable`` ones ((n,) bool, None: all; a joint that follows
    its reference rigidly, as a bound rig's wrist does, is not)."""
    chain = hand.ancestors[hand.proxy_links[list(proxies)]].any(axis=0)
    own = chain & ~_carry_all(hand)
    joints = own if own.any() else chain
    return np.flatnonzero(joints if movable is None else joints & movable)


def _candidates(limits: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """(C, q) the postures of ``joints`` to head for: every corner of their limit box (for at most
    MAX_CORNERS_JOINTS joints) and the rest posture 0 clipped to the limits."""
    lo, hi = limits[joints].T
    rest = np.clip(0.0, lo, hi)[None]
    if len(joints) > MAX_CORNERS_JOINTS:
        return rest
    corners = np.array(list(itertools.product(*zip(lo, hi))))
    return np.vstack([rest, corners])


PATH_TOL = 5e-4  # m: a way out whose path goes no deeper than this beyond where it starts counts as shallow


def find_escape(
    hand,
    theta: np.ndarray,
    proxies,
    depth: Callable[[np.ndarray], np.ndarray],
    samples: int = 12,
    movable: np.ndarray | None = None,
) -> Escape | None:
    """The best way out for ``proxies`` from the configuration θ (n,) (see the module docstring);
    ``depth(θ)`` (P,): how deep each proxy is inside any body at θ (m, ≤ 0 outside); ``movable``: see
    :func:`escape_joints` (None: every joint may move); None when none of the group's joints may.  Of
    the lines that lead out, those whose samples on the way keep every proxy the joints carry within
    ``PATH_TOL`` of its depth now come first, then the least excess; among equals, the nearest in
    max-norm."""
    proxies = tuple(int(p) for p in proxies)
    joints = escape_joints(hand, proxies, movable)
    if not len(joints):
        return None
    now = depth(theta)
    mine = np.isin(np.arange(len(now)), proxies)
    chains = hand.ancestors[hand.proxy_links]  # (P, n)
    moved = chains[:, joints].any(axis=1)  # (P,) the proxies the joints carry
    own = chains & ~_carry_all(hand)
    own[:, joints] = False
    prescribed = tuple(np.flatnonzero(moved & ~own.any(axis=1)).tolist())  # no other joint of theirs moves them
    line = _Line(theta, joints, depth, mine, moved, allowed=np.maximum(now, 0.0))
    best, best_key = None, (np.inf, np.inf)
    for goal in _candidates(hand.limits, joints):
        found = line.walk(goal, samples, best_key)
        if found is not None:
            best_key, target = found
            best = Escape(proxies, joints, target, best_key[1], prescribed)
    return best


@dataclass
class _Line:
    """The straight lines in joint space from θ (n,) along which the search walks: ``joints`` move,
    ``depth`` measures; ``mine`` (P,) the group, ``moved`` (P,) every proxy the joints carry,
    ``allowed`` (P,) how deep each may be at the end (as deep as now, or out)."""

    theta: np.ndarray
    joints: np.ndarray
    depth: Callable[[np.ndarray], np.ndarray]
    mine: np.ndarray
    moved: np.ndarray
    allowed: np.ndarray

    def walk(self, goal: np.ndarray, samples: int, bound: tuple) -> tuple | None:
        """((excess, distance), target (q,)) at the first of ``samples`` points towards ``goal`` (q,)
        where the group is out and the others no deeper than allowed; excess: how much deeper than
        allowed (beyond PATH_TOL, m) any carried proxy went on the way.  None where no point is out or
        the key cannot beat ``bound``."""
        start, others = self.theta[self.joints], self.moved & ~self.mine
        excess = 0.0
        for s in np.arange(1, samples + 1) / samples:
            trial = self.theta.copy()
            trial[self.joints] = start + s * (goal - start)
            dist = float(np.abs(trial[self.joints] - start).max())
            if (excess, dist) >= bound:
                return None
            d = self.depth(trial)
            if (d[self.mine] <= 0).all() and (d[others] <= self.allowed[others] + 1e-9).all():
                return (excess, dist), trial[self.joints].copy()
            over = float((d[self.moved] - self.allowed[self.moved]).max(initial=0.0))
            excess = max(excess, max(over - PATH_TOL, 0.0))
        return None
