"""Marker protocols: templates of marker names → bones for the common hand marker layouts.

A protocol maps canonical marker names to *bone* names (the ``<bone>`` part of the hand's joint names
``"<bone>.<dof>"``, e.g. ``"index_distal"``, ``"palm"``), the assignment :func:`solver.fit_subject`
takes; where on its bone each marker sits is fitted from the recording.

* ``"glove"``: three markers on the back of the hand (radial, ulnar, proximal), two per finger (on the
  proximal and middle phalanx) and two on the thumb (proximal and distal phalanx): 13 markers.  The
  fingers' distal joints move no marker: they are reported as undetermined and held.  (With the
  second marker on the distal phalanx instead, PIP and DIP have two mirror solutions that fit
  equally well over the whole take, within the limits: no per-frame or temporal test can choose.)
* ``"dorsal_clusters"``: three on the back of the hand and one on every phalanx (thumb: metacarpal,
  proximal, distal): 18 markers.
* ``"tip_only"``: three on the back of the hand and one on each distal phalanx: 8 markers (the
  distal flexions are then not determined separately and are held, see :func:`solver.solve_ik`).

Bones resolve to links with :func:`bone_link` ("forearm" or "root": the root frame).

:func:`marker_protocol` returns an :class:`Assignment`: the dict, plus the protocol's *nominal places*
of the markers whose place on the hand the layout fixes (``Assignment.places``: the glove's and the
clusters' three hand-back markers, in the palm frame of the built-in hand, :func:`solver.default_hand`
at 0.19 m; scaled with the fitted hand).  :func:`solver.fit_subject` holds those markers' offsets
near them by a Gaussian prior of standard deviation :data:`PLACE_SIGMA` (a glove's markers sit within
a few mm of where the layout puts them).  Without it the palm's rotation about the flexion axis is
nearly a gauge of the fit: it trades with every MCP flexion, and only the palm markers' nominal
plane pins it.
"""

from __future__ import annotations

import re

import numpy as np

from .errors import IcapError

__all__ = ["PLACE_SIGMA", "PROTOCOLS", "Assignment", "bone_link", "bones", "marker_protocol"]

_FINGERS = ("index", "middle", "ring", "little")
_HAND_BACK = {"hand_radial": "palm", "hand_ulnar": "palm", "hand_proximal": "palm"}
# Where a glove puts its hand-back markers: palm frame of the built-in 0.19 m hand (x distal, y radial,
# z dorsal; m): over the index and the little metacarpal heads and over the carpus on the middle ray;
# marker centres ~12 mm above the skin (a marker on its base plate).
_HAND_BACK_PLACES = {
    "hand_radial": (0.075, 0.025, 0.021),
    "hand_ulnar": (0.069, -0.032, 0.018),
    "hand_proximal": (0.023, 0.0, 0.023),
}
PLACE_SIGMA = 0.003  # m: how far a marker sits from its nominal place (a glove's placement error)


def _glove():
    out = dict(_HAND_BACK)
    for f, segs in (("thumb", ("proximal", "distal")),) + tuple((f, ("proximal", "middle")) for f in _FINGERS):
        for seg in segs:
            out[f"{f}_{seg}"] = f"{f}_{seg}"
    return out


def _dorsal():
    out = dict(_HAND_BACK)
    for seg in ("metacarpal", "proximal", "distal"):
        out[f"thumb_{seg}"] = f"thumb_{seg}"
    for f in _FINGERS:
        for seg in ("proximal", "middle", "distal"):
            out[f"{f}_{seg}"] = f"{f}_{seg}"
    return out


def _tips():
    out = dict(_HAND_BACK)
    for f in ("thumb",) + _FINGERS:
        out[f"{f}_tip"] = f"{f}_distal"
    return out


PROTOCOLS = {"glove": _glove(), "dorsal_clusters": _dorsal(), "tip_only": _tips()}
PLACES = {"glove": _HAND_BACK_PLACES, "dorsal_clusters": _HAND_BACK_PLACES, "tip_only": _HAND_BACK_PLACES}


MARKER_HEIGHT = 0.002  # m: a finger marker's centre above the skin (a 4-6 mm marker stuck on)


class Assignment(dict):
    """``{marker name: bone name}`` (a dict) with ``places``: ``{marker name: (3,) nominal offset in
    its bone's link frame (m) for the built-in 0.19 m hand}`` for the markers a protocol places,
    ``protocol``, its name, and ``marker_height`` (m): where the finger markers' centres sit above the
    skin (MARKER_HEIGHT; clusters on posts sit 10-20 mm up).  A plain dict is an assignment without
    places, at MARKER_HEIGHT."""

    def __init__(self, mapping=(), places=None, protocol="", marker_height=MARKER_HEIGHT):
        super().__init__(mapping)
        self.places = {k: tuple(map(float, v)) for k, v in (places or {}).items() if k in self}
        self.protocol = protocol
        if not (np.isfinite(marker_height) and 0.0 <= marker_height < 0.05):
            raise IcapError(f"marker height {marker_height!r} m: expected 0 to 0.05 m above the skin")
        self.marker_height = float(marker_height)


def _norm(s):
    return re.sub(r"[^a-z0-9]", "", s.lower())


def marker_protocol(name, names=None, marker_height=MARKER_HEIGHT):
    """The assignment ``{marker name: bone name}`` of protocol ``name`` ("glove", "dorsal_clusters",
    "tip_only"; spaces and dashes allowed).  With ``names`` (a capture's marker names), each template
    marker is matched to the capture name that equals it or ends with it, ignoring case and
    punctuation (so ``"RH:Index_Distal"`` matches ``index_distal``), and the capture's names are
    returned; ``marker_height`` (m): the finger markers' centres above the skin, the prior of their
    places (a marker alone on the last marked bone of a finger leaves that joint's zero angle to it:
    20-26° off at 17 mm posts read as 2 mm).  -> :class:`Assignment` (a dict, with the protocol's
    nominal ``places``).  IcapError
    naming the protocol, or the template markers the capture lacks."""
    key = _norm(name)
    table = {_norm(k): k for k in PROTOCOLS}
    if key not in table:
        raise IcapError(f"unknown marker protocol {name!r}; known: {', '.join(PROTOCOLS)}")
    template, places = PROTOCOLS[table[key]], PLACES[table[key]]
    if names is None:
        return Assignment(template, places, table[key], marker_height)
    normed = [(_norm(n), n) for n in names]
    out, missing, placed = {}, [], {}
    for marker, bone in template.items():
        k = _norm(marker)
        hits = [n for nn, n in normed if nn == k] or [n for nn, n in normed if nn.endswith(k)]
        if len(hits) == 1:
            out[hits[0]] = bone
            if marker in places:
                placed[hits[0]] = places[marker]
        else:
            missing.append(marker if not hits else f"{marker} (ambiguous: {', '.join(hits)})")
    if missing:
        raise IcapError(
            f"marker protocol {table[key]!r}: the capture has no marker for "
            f"{', '.join(missing[:6])}{' ...' if len(missing) > 6 else ''}"
        )
    return Assignment(out, placed, table[key], marker_height)


def bones(model):
    """The bone names of ``model``: the ``<bone>`` parts of its joint names, in joint order."""
    return list(dict.fromkeys(n.split(".")[0] for n in model.names))


def bone_link(model, bone):
    """The link a marker on ``bone`` rides on: the last joint named ``"<bone>.<dof>"`` (or a joint of
    that exact name); ``-1`` for "forearm"/"root".  IcapError naming the bone when there is none."""
    if bone in ("forearm", "root"):
        return -1
    hits = [i for i, n in enumerate(model.names) if n == bone or n.split(".")[0] == bone]
    if not hits:
        raise IcapError(f"the hand has no bone {bone!r} (bones: {', '.join(bones(model))})")
    return max(hits)
