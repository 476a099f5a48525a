"""The escape search of the start-inside ramp (solver.escape): groups, joints, and a way out that is
checked with forward kinematics written here."""

import numpy as np
import pytest

import solver
from solver.escape import escape_groups, escape_joints, find_escape
from solver.kinematics import Pose
from solver.spatial import transform_points

FINGERS = ("thumb", "index", "middle", "ring", "little")


@pytest.fixture(scope="module")
def hand():
    return solver.default_hand()


def _centres(hand, theta):
    return transform_points(Pose(hand, theta, np.eye(4)).frames[hand.proxy_links], hand.proxy_centers)


def test_stuck_proxies_are_grouped_by_finger_and_the_palm_by_the_wrist(hand):
    groups = escape_groups(hand, range(len(hand.proxies)))
    assert len(groups) == 6 and sorted(p for g in groups for p in g) == list(range(len(hand.proxies)))
    for g in groups:
        links = {hand.names[hand.proxy_links[p]].split("_")[0].split(".")[0] for p in g}
        assert len(links) == 1, links
        (part,) = links
        names = {hand.names[j] for j in escape_joints(hand, g)}
        if part == "palm":
            assert names == {"palm.flex", "palm.dev"}
        else:
            assert part in FINGERS and names == {n for n in hand.names if n.startswith(part + "_")}


def test_the_way_out_is_within_the_limits_and_leaves_the_others_no_deeper(hand):
    """The index finger curled through a slab (0 <= y <= 2 cm in the root frame, its proxies' depth:
    how far each sphere reaches into it, written here): the way out found has every index proxy out of
    the slab, every other proxy no deeper than before, the index joints within their limits, only the
    index joints moved; and a slab no posture leaves (every proxy inside for any θ) has none."""
    theta = np.clip(np.radians(40.0), *hand.limits.T)
    index = [p for p, link in enumerate(hand.proxy_links) if hand.names[link].startswith("index")]
    c0 = _centres(hand, theta)
    lo_y = float(c0[index, 1].mean()) - 0.01

    def depth(th):
        y = _centres(hand, th)[:, 1]
        return np.minimum(y - lo_y, lo_y + 0.02 - y) + hand.proxy_radii  # > 0: inside the slab

    now = depth(theta)
    stuck = [p for p in index if now[p] > 0]
    assert stuck
    e = find_escape(hand, theta, stuck, depth)
    assert e is not None
    after = theta.copy()
    after[e.joints] = e.target
    d = depth(after)
    assert (d[stuck] <= 0).all()
    others = np.setdiff1d(np.arange(len(d)), stuck)
    assert (d[others] <= np.maximum(now[others], 0) + 1e-9).all()
    lo, hi = hand.limits[e.joints].T
    assert np.all(e.target >= lo - 1e-12) and np.all(e.target <= hi + 1e-12)
    assert {hand.names[j] for j in e.joints} == {n for n in hand.names if n.startswith("index_")}
    assert e.distance == pytest.approx(np.abs(e.target - theta[e.joints]).max())
    assert find_escape(hand, theta, stuck, lambda th: np.ones(len(hand.proxies))) is None


def test_a_way_out_that_goes_no_deeper_is_taken_before_a_nearer_one_that_does(hand):
    """The index finger inside a prop whose depth (written here) depends on its MCP angle m alone: out
    below m0 − 0.3 rad, behind a ridge 15 mm deep on the way there, or above m0 + 0.5 rad, getting
    shallower all the way from 5 mm.  The way down is the nearer; the search takes the way up, and the
    straight line to the escape's posture, sampled finely, stays no deeper than the start."""
    from solver.escape import PATH_TOL

    theta = np.clip(np.radians(40.0), *hand.limits.T)
    mcp = hand.index("index_proximal.flex")
    m0 = theta[mcp]
    carried = hand.ancestors[hand.proxy_links][:, mcp]

    def depth(th):
        m = th[mcp] - m0
        inside = (-0.3 < m) & (m < 0.5)
        d = 0.005 * (1 - max(m, 0.0) / 0.5) + (0.01 if -0.25 < m < -0.05 else 0.0)
        return np.where(carried & inside, d, -0.001)

    stuck = np.flatnonzero(carried).tolist()
    e = find_escape(hand, theta, stuck, depth)
    assert e is not None
    goal = theta.copy()
    goal[e.joints] = e.target
    assert goal[mcp] >= m0 + 0.5, goal[mcp] - m0  # up, not down past the ridge
    way = [depth(theta + s * (goal - theta)).max() for s in np.linspace(0, 1, 200)]
    assert max(way) <= depth(theta).max() + PATH_TOL, max(way)
