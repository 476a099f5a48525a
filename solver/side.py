"""Which hand: of a hand model, and of a capture's markers (a right or a left hand).

A HandModel is a right hand, or a left one made by :func:`solver.glove.mirror_hand` (the same joint
names, limits and angles; FK conjugated by the mirror y -> −y of its root frame).  Its side is where
its thumb is: on +y of the root frame (x distal, z dorsal) for a right hand, −y for a left one.

The side of a capture's markers comes from the hand-back markers whose nominal places a protocol
gives (``Assignment.places``, in the palm frame of the built-in right hand) and the markers on the
fingers: in each frame the normal n of the hand-back triangle is taken with the orientation that makes
the nominal triangle → measured triangle a turn, not a reflection (on a right hand n is then dorsal,
on a left hand palmar), and the thumb's markers lie on the palmar side of the hand's back whatever
the posture (its metacarpal leaves the carpus in front of the palm: 56-71 mm below the hand's back
on a glove subject, fingers straight or bent): their median height along n is negative on a right
hand and positive on a left one.  Without thumb markers, the fingers' (palmar when they curl, but up
to 20 mm above the hand's back when they are straight or bent back: a weaker sign).
"""

from __future__ import annotations

import numpy as np

from .glove import MIRROR_Y, mirror_hand
from .kinematics import forward_kinematics

__all__ = ["SIDE_MIN_MM", "marker_side", "mirrored_take", "model_side"]

SIDE_MIN_MM = 5.0  # the least median height (mm) of the finger markers off the hand's back that tells the side


def model_side(model) -> str:
    """ "right" or "left": the side of the thumb's first joint in the root frame at θ = 0."""
    thumb = [i for i, n in enumerate(model.names) if n.startswith("thumb")]
    if not thumb:
        return "right"
    F = forward_kinematics(model, np.zeros(model.n))
    return "right" if F[thumb[0], 1, 3] >= 0 else "left"


def marker_side(capture, assignment):
    """(side, height_mm): "right", "left" or None (not told), and the median height (mm) along the
    hand-back normal n (module docstring) of the thumb's markers (else of all not on the palm):
    negative on a right hand.
    None when fewer than three hand-back markers have nominal places, no other marker is assigned,
    or the height is within :data:`SIDE_MIN_MM` of 0."""
    places = getattr(assignment, "places", None) or {}
    names = list(capture.marker_names)
    back = [n for n in assignment if assignment[n] == "palm" and n in places][:3]
    others = [names.index(n) for n in assignment if assignment[n] not in ("palm", "forearm", "root")]
    thumb = [names.index(n) for n in assignment if assignment[n].startswith("thumb")]
    others = thumb or others
    if len(back) < 3 or not others:
        return None, float("nan")
    Q = capture.markers[:, [names.index(n) for n in back]]  # (T, 3, 3)
    u = np.array([places[n] for n in back], float)[:, :2]
    turn = np.sign(np.cross(u[1] - u[0], u[2] - u[0]))  # the nominal triangle's turn seen from dorsal (+z)
    n = turn * np.cross(Q[:, 1] - Q[:, 0], Q[:, 2] - Q[:, 0])
    with np.errstate(invalid="ignore", divide="ignore"):  # a frame missing one of them: NaN, left out
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
    h = np.einsum("tmk,tk->tm", capture.markers[:, others] - Q.mean(axis=1, keepdims=True), n)
    height = float(np.nanmedian(h)) * 1e3 if np.isfinite(h).any() else float("nan")
    if not abs(height) > SIDE_MIN_MM:
        return None, height
    return ("right" if height < 0 else "left"), height


def mirrored_take(take, model):
    """(the take seen in the world's mirror y -> −y, the mirror image of ``model``): the same θ on
    :func:`solver.glove.mirror_hand` (a right hand's take becomes a left hand's, and back).  With
    FK of the mirror image ``T_root_link' = M T_root_link M`` (M = diag(1, −1, 1)), a point q of a
    link at x = root · M T_root_link M q is seen at W x = (W root M) · T_root_link · (M q): the root
    becomes W root M (proper), markers, contact points and forces W x, a sensor's pose W pose M (its
    frame mirrored, a proper one).  ``take``: a solver Take."""
    from dataclasses import replace

    W, M = np.eye(4), np.eye(4)
    W[:3, :3] = M[:3, :3] = MIRROR_Y
    root = W @ np.asarray(take.ik.root, float) @ M
    tracks = [replace(t, points=t.points @ MIRROR_Y, forces=t.forces @ MIRROR_Y) for t in take.tracks]
    markers = take.capture.markers
    capture = replace(take.capture, markers=None if markers is None else np.asarray(markers, float) @ MIRROR_Y)
    sensors = [replace(s, pose=W @ np.asarray(s.pose, float) @ M) for s in take.setup.sensors]
    mirrored = replace(take, capture=capture, ik=replace(take.ik, root=root), tracks=tracks)
    return replace(mirrored, setup=replace(take.setup, sensors=sensors)), mirror_hand(model)
