"""The built-in adult human right hand (24 hinges), and its fingertips.

Root frame: the forearm at the wrist crease, x distal (towards the fingers), y radial (towards the
thumb), z dorsal (out of the back of the hand); the palm faces -z.  Every finger's link frames have x
along the bone; positive flexion (about each finger's +y) curls the finger towards the palm and
positive abduction (about +z) moves it towards the thumb.

Segment lengths are fractions of hand length (wrist crease to the tip of the middle finger) from
Buchholz, Armstrong & Goldstein, "Anthropometric data for describing the kinematics of the human
hand", Ergonomics 35(3):261-273, 1992 (Table 2, segment length / hand length), scaled to a hand
length of 0.19 m, near the adult mean in that study.  Phalanx radii are half typical finger breadths.

Joint limits (``HandModel.limits``; IK projects onto them and the synthesis holds them as LCP rows,
:mod:`solver.limits`) are active ranges of motion as the American Academy of Orthopaedic Surgeons
publishes them (AAOS, "Joint Motion: Method of Measuring and Recording", 1965; Greene & Heckman,
"The Clinical Measurement of Joint Motion", AAOS 1994), with Hume et al., "Functional range of motion
of the joints of the hand", J Hand Surg 15A:240-243, 1990 for what daily tasks use (well inside
them).  Degrees, flexion positive (extension negative), here against the AAOS value:

=========================  ============  ====================================================
joint                      here          AAOS active range
=========================  ============  ====================================================
wrist flexion (palm.flex)  −70 … 80      extension 70, flexion 80
wrist deviation            −30 … 20      ulnar 30, radial 20
finger MCP flexion         −20 … 90      flexion 90 (hyperextension up to 45, mostly passive)
finger MCP abduction       −20 … 20      (not tabulated; ±20 about each finger's splay)
finger PIP flexion         0 … 110       flexion 100 (110 here: the upper end of normal hands)
finger DIP flexion         −10 … 80      flexion 90, hyperextension 10
thumb CMC abd. / flex.     −15 … 60,     palmar abduction 70
                           −20 … 50
thumb MCP flexion          −10 … 60      flexion 50 (60 here)
thumb IP flexion           −15 … 80      flexion 80, hyperextension 20
ring / little CMC flexion  0 … 10 / 20   (the palm arch: not tabulated)
=========================  ============  ====================================================

Where a value here exceeds the AAOS one (PIP, thumb MCP: by 10°) it is kept so that captured and
benchmark poses (generated at 0.7-0.8 of these upper limits) stay as they were.

Joints are named ``"<bone>.<dof>"``: the add-on makes one Blender bone per ``<bone>`` and keys one
property value per hinge of that bone.
"""

from __future__ import annotations

import numpy as np

from .kinematics import HandModel, Sphere
from .spatial import make_transform, rotation_about_axis

__all__ = ["default_hand", "fingertips", "HAND_LENGTH", "SEGMENT_FRACTIONS"]

HAND_LENGTH = 0.19  # m

# Buchholz et al. 1992: metacarpal, proximal, (middle), distal phalanx length / hand length.
SEGMENT_FRACTIONS = {
    "thumb": (0.251, 0.196, 0.158),
    "index": (0.374, 0.265, 0.143, 0.097),
    "middle": (0.373, 0.277, 0.170, 0.108),
    "ring": (0.336, 0.259, 0.165, 0.107),
    "little": (0.295, 0.206, 0.117, 0.093),
}

# Base of each metacarpal (carpometacarpal joint) in the palm frame (m), and the splay of the finger
# about z at the MCP joint (rad, positive radial).
_CMC_BASE = {
    "index": (0.012, 0.012, 0.0),
    "middle": (0.012, 0.002, 0.0),
    "ring": (0.012, -0.009, 0.0),
    "little": (0.012, -0.018, 0.0),
}
_MCP_Y = {"index": 0.024, "middle": 0.004, "ring": -0.014, "little": -0.031}
_SPLAY = {"index": np.radians(6.0), "middle": 0.0, "ring": np.radians(-5.0), "little": np.radians(-11.0)}
# Phalanx radii (m): proximal, middle, distal.
_RADII = {
    "thumb": (0.012, 0.0100, 0.0090),
    "index": (0.0095, 0.0085, 0.0075),
    "middle": (0.0100, 0.0090, 0.0078),
    "ring": (0.0093, 0.0083, 0.0073),
    "little": (0.0083, 0.0073, 0.0065),
}

_deg = np.radians


def _rot(axis, deg):
    return rotation_about_axis(np.asarray(axis, float), _deg(deg))


def _phalanx_spheres(link, length, radius, distal):
    """Spheres along a bone of ``length`` on x; on a distal phalanx the last one reaches the tip."""
    k = max(2, int(round(length / radius)))
    if distal:
        xs = np.linspace(0.3 * length, length - 0.35 * radius, k)
    else:
        xs = (np.arange(k) + 0.5) * length / k
    # Centres slightly palmar of the bone axis: the pulp of the finger is on the palm side.
    return [Sphere(link, (float(x), 0.0, -0.15 * radius), radius) for x in xs]


def default_hand(hand_length: float = HAND_LENGTH) -> HandModel:
    """The adult human right hand: 24 hinges, sphere proxies on the palm and on every phalanx.

    Wrist (flexion, radial deviation) moves the palm; thumb CMC (abduction, flexion), MCP, IP; index
    and middle MCP (abduction, flexion), PIP, DIP; ring and little also a CMC flexion (the palm arch).
    ``hand_length`` (m) scales every length and radius.
    """
    s = hand_length / HAND_LENGTH
    names, parents, offsets, axes, limits, proxies = [], [], [], [], [], []

    def joint(name, parent, offset, axis, lo, hi):
        names.append(name)
        parents.append(parent if isinstance(parent, int) else names.index(parent))
        offsets.append(offset)
        axes.append(axis)
        limits.append((_deg(lo), _deg(hi)))
        return len(names) - 1

    I4 = np.eye(4)
    Y, Z = (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
    joint("palm.flex", -1, I4, Y, -70, 80)
    palm = joint("palm.dev", "palm.flex", I4, Z, -30, 20)
    for x in (0.025, 0.045, 0.065):
        for y in (0.018, 0.004, -0.010, -0.024):
            proxies.append(Sphere(palm, (x * s, y * s, -0.004 * s), 0.012 * s))

    # Thumb: metacarpal from the trapeziometacarpal joint, pointing distal-radial and palmar, pronated
    # about its own axis so that flexion (local +y, mostly palmar -z) sweeps across the palm and
    # abduction (local +z, mostly radial +y) lifts the thumb away from the palm.
    L = [f * hand_length for f in SEGMENT_FRACTIONS["thumb"]]
    R = _rot(Z, 45.0) @ _rot(Y, 25.0) @ _rot((1, 0, 0), -70.0)
    cmc = make_transform(R, np.array([0.020, 0.022, -0.010]) * s)
    joint("thumb_metacarpal.abd", palm, cmc, Z, -15, 60)
    mc = joint("thumb_metacarpal.flex", "thumb_metacarpal.abd", I4, Y, -20, 50)
    pp = joint("thumb_proximal.flex", mc, make_transform(p=(L[0], 0, 0)), Y, -10, 60)
    dp = joint("thumb_distal.flex", pp, make_transform(p=(L[1], 0, 0)), Y, -15, 80)
    r = [v * s for v in _RADII["thumb"]]
    proxies += [Sphere(mc, (0.55 * L[0], 0.0, -0.4 * r[0]), r[0])]
    proxies += _phalanx_spheres(pp, L[1], r[1], False) + _phalanx_spheres(dp, L[2], r[2], True)

    for finger in ("index", "middle", "ring", "little"):
        L = [f * hand_length for f in SEGMENT_FRACTIONS[finger]]
        base = np.array(_CMC_BASE[finger]) * s
        dy = _MCP_Y[finger] * s - base[1]
        mcp = base + np.array([np.sqrt(L[0] ** 2 - dy**2), dy, 0.0])
        parent = palm
        if finger in ("ring", "little"):
            # Mobile CMC joint (palm arch): the metacarpal head moves palmar about an oblique axis.
            d = (mcp - base) / np.linalg.norm(mcp - base)
            R_mc = np.column_stack([d, np.cross(Z, d), Z])
            parent = joint(
                f"{finger}_metacarpal.flex",
                palm,
                make_transform(R_mc, base),
                (0.25, 1.0, 0.0),
                0,
                10 if finger == "ring" else 20,
            )
            mcp_in_parent = R_mc.T @ (mcp - base)
            R_mcp = R_mc.T @ _rot(Z, np.degrees(_SPLAY[finger]))
        else:
            mcp_in_parent = mcp
            R_mcp = _rot(Z, np.degrees(_SPLAY[finger]))
        joint(f"{finger}_proximal.abd", parent, make_transform(R_mcp, mcp_in_parent), Z, -20, 20)
        pp = joint(f"{finger}_proximal.flex", f"{finger}_proximal.abd", I4, Y, -20, 90)
        mp = joint(f"{finger}_middle.flex", pp, make_transform(p=(L[1], 0, 0)), Y, 0, 110)
        dp = joint(f"{finger}_distal.flex", mp, make_transform(p=(L[2], 0, 0)), Y, -10, 80)
        r = [v * s for v in _RADII[finger]]
        proxies += (
            _phalanx_spheres(pp, L[1], r[0], False)
            + _phalanx_spheres(mp, L[2], r[1], False)
            + _phalanx_spheres(dp, L[3], r[2], True)
        )

    return HandModel(names, parents, np.array(offsets), np.array(axes), proxies=proxies, limits=np.array(limits))


def fingertips(model: HandModel) -> list:
    """The tip of every leaf link that carries proxies: ``[(link, point (3,) in the link frame), ...]``.

    The point is where the link's farthest sphere ends, along the direction from the link origin to
    that sphere's centre (for the default hand: the tips of the five distal phalanges).
    """
    tips = []
    links, centers, radii = model.proxy_links, model.proxy_centers, model.proxy_radii
    for i in range(model.n):
        if model.children(i) or not np.any(links == i):
            continue
        c, rad = centers[links == i], radii[links == i]
        k = int(np.argmax(np.linalg.norm(c, axis=1)))
        d = c[k] / max(np.linalg.norm(c[k]), 1e-12)
        tips.append((i, c[k] + rad[k] * d))
    return tips
