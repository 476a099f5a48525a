"""Marker sets: which link each marker rides on and where (link frame), calibration, JSON files.

A marker on link ``-1`` rides on the root frame (the forearm).  Calibration refines the offsets from a
static span of a capture in a known posture (by default the one the marker set was designed for).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import IcapError
from .kinematics import forward_kinematics, world_poses
from .spatial import invert_transform, rigid_fit, transform_points

__all__ = [
    "MarkerSet",
    "default_marker_set",
    "marker_positions",
    "calibrate_marker_set",
    "save_marker_set",
    "load_marker_set",
    "marker_set_from_dict",
    "MARKER_SET_FORMAT",
    "MARKER_SET_VERSION",
]

MARKER_SET_FORMAT = "icap.MarkerSet"
MARKER_SET_VERSION = 1


@dataclass(frozen=True)
class MarkerSet:
    """names (m,), links (m,) link index (-1: root frame), offsets (m, 3) in the link frame (m)."""

    names: tuple
    links: tuple
    offsets: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "names", tuple(str(s) for s in self.names))
        object.__setattr__(self, "links", tuple(int(l) for l in self.links))
        off = np.asarray(self.offsets, dtype=float).reshape(-1, 3)
        object.__setattr__(self, "offsets", off)
        m = len(self.names)
        if len(set(self.names)) != m:
            raise ValueError("MarkerSet: marker names must be unique")
        if len(self.links) != m or off.shape != (m, 3):
            raise ValueError(f"MarkerSet: {m} names, {len(self.links)} links and {len(off)} offsets")
        if not np.all(np.isfinite(off)):
            raise ValueError(
                f"MarkerSet: offset of marker {self.names[int(np.argwhere(~np.isfinite(off))[0, 0])]!r} is not finite"
            )

    def check(self, model, capture=None):
        """IcapError naming the marker when a link is outside the model or a marker is not in the capture."""
        for name, l in zip(self.names, self.links):
            if not -1 <= l < model.n:
                raise IcapError(f"MarkerSet: marker {name!r} is on link {l}, the hand has {model.n} links")
        if capture is not None:
            missing = [n for n in self.names if n not in capture.marker_names]
            if missing:
                raise IcapError(
                    f"{capture.source}: the capture has no marker named "
                    f"{', '.join(repr(n) for n in missing[:6])}{' ...' if len(missing) > 6 else ''} "
                    f"(marker set expects {len(self.names)}, the capture has {len(capture.marker_names)})"
                )
        return self

    def with_prefixes(self, capture):
        """This marker set named as ``capture`` names its markers where it writes them with a subject
        prefix (Vicon's ``Sub01:wrist_radial`` for ``wrist_radial``; the one capture name that is
        ``<prefix>:<name>``), and the prefixes so used (sorted).  Names the capture has as they are,
        or not at all, stay."""
        have = set(capture.marker_names)
        by_bare = {}
        for n in capture.marker_names:
            if ":" in n:
                by_bare.setdefault(n.rsplit(":", 1)[1], []).append(n)
        names, prefixes = [], set()
        for n in self.names:
            hits = by_bare.get(n, [])
            if n not in have and len(hits) == 1:
                names.append(hits[0])
                prefixes.add(hits[0].rsplit(":", 1)[0])
            else:
                names.append(n)
        return MarkerSet(names, self.links, self.offsets), sorted(prefixes)

    def indices_in(self, capture):
        """Column of each marker in ``capture.markers``."""
        self_names = list(capture.marker_names)
        return np.array([self_names.index(n) for n in self.names])

    def to_dict(self, model=None):
        """JSON-ready; links by name ("root" for the root frame) when ``model`` is given, else by index."""

        def link(l):
            return l if model is None else ("root" if l < 0 else model.names[l])

        return {
            "format": MARKER_SET_FORMAT,
            "version": MARKER_SET_VERSION,
            "markers": [
                {"name": n, "link": link(l), "offset": o.tolist()}
                for n, l, o in zip(self.names, self.links, self.offsets)
            ],
        }


def save_marker_set(marker_set, path, model=None):
    """Write a versioned JSON file; links are stored by name when ``model`` is given (else by index)."""
    Path(path).write_text(json.dumps(marker_set.to_dict(model), indent=1))


def load_marker_set(path, model=None):
    """Read a marker-set JSON file; ValueError naming the file and field on bad content."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a valid JSON marker set ({e})") from None
    return marker_set_from_dict(d, model, source=str(path))


def marker_set_from_dict(d, model=None, source="marker set"):
    """Inverse of :meth:`MarkerSet.to_dict` (links by index, by name with ``model``, or "root")."""
    if not isinstance(d, dict) or d.get("format") != MARKER_SET_FORMAT:
        raise ValueError(f"{source}: field 'format' is not {MARKER_SET_FORMAT!r}")
    if d.get("version") != MARKER_SET_VERSION:
        raise ValueError(
            f"{source}: marker set version {d.get('version')!r} is not supported "
            f"(this icap reads version {MARKER_SET_VERSION})"
        )
    names, links, offsets = [], [], []
    for k, m in enumerate(d.get("markers", [])):
        if not isinstance(m, dict) or not {"name", "link", "offset"} <= m.keys():
            raise ValueError(f"{source}: markers[{k}] needs fields 'name', 'link', 'offset'")
        link = m["link"]
        if isinstance(link, str):
            if link == "root":
                link = -1
            elif model is None:
                raise ValueError(f"{source}: markers[{k}] names link {link!r}; give the HandModel to resolve it")
            else:
                try:
                    link = model.index(link)
                except ValueError as e:
                    raise ValueError(f"{source}: markers[{k}]: {e}") from None
        names.append(m["name"])
        links.append(link)
        offsets.append(m["offset"])
    try:
        ms = MarkerSet(names, links, np.array(offsets, dtype=float).reshape(-1, 3))
        return ms.check(model) if model is not None else ms
    except (TypeError, ValueError) as e:
        raise ValueError(f"{source}: {e}") from None


def place_markers(model, links, offsets, theta, root):
    """Marker positions in the frame-last layout, ``x = R_link offset + p_link``: links (m,) (-1 for
    the root frame), offsets (m, 3), theta (T, n), root (T, 4, 4) -> x (m, 3, T) and the forward
    pass's joint origins P and axes A (for Jacobians of the same configuration)."""
    W, P, A = world_poses(model, theta, root)
    x = np.empty((len(links), 3, len(theta)))
    on_link = np.flatnonzero(links >= 0)
    on_root = np.flatnonzero(links < 0)
    x[on_link] = np.einsum("krct,kr->kct", W[links[on_link]], offsets[on_link]) + P[links[on_link]]
    if len(on_root):
        x[on_root] = np.einsum("tcr,kr->kct", root[:, :3, :3], offsets[on_root]) + root[:, :3, 3].T
    return x, P, A


def marker_positions(model, marker_set, theta, root=None):
    """World positions of the markers: ``(T, m, 3)`` for theta ``(T, n)`` (or ``(m, 3)`` for one frame)."""
    theta = np.asarray(theta, dtype=float)
    single = theta.ndim == 1
    theta = np.atleast_2d(theta)
    root = np.broadcast_to(np.eye(4) if root is None else np.asarray(root, float), (len(theta), 4, 4))
    x, _, _ = place_markers(model, np.array(marker_set.links), marker_set.offsets, theta, root)
    x = x.transpose(2, 0, 1)
    return x[0] if single else x


def default_marker_set(model):
    """25 markers for :func:`solver.default_hand`: three on the forearm at the wrist, four on the back of
    the palm (two on the ring and little metacarpal heads), three per finger and on the thumb (dorsal,
    at 70 % of each segment, 2 mm above the skin), and nails of the thumb, index and middle finger."""
    names, links, offsets = [], [], []

    def add(name, link, p):
        names.append(name)
        links.append(-1 if link is None else model.index(link))
        offsets.append(p)

    add("wrist_radial", None, (-0.005, 0.028, 0.004))
    add("wrist_ulnar", None, (-0.005, -0.026, 0.004))
    add("forearm", None, (-0.06, 0.0, 0.022))
    add("palm_index", "palm.dev", (0.065, 0.022, 0.016))
    add("palm_middle", "palm.dev", (0.035, 0.002, 0.018))
    add("ring_mc", "ring_metacarpal.flex", (0.05, 0.0, 0.014))
    add("little_mc", "little_metacarpal.flex", (0.042, 0.0, 0.013))
    radii = {s.link: s.radius for s in model.proxies}
    for finger in ("thumb", "index", "middle", "ring", "little"):
        segs = (
            ["thumb_metacarpal.flex", "thumb_proximal.flex", "thumb_distal.flex"]
            if finger == "thumb"
            else [f"{finger}_proximal.flex", f"{finger}_middle.flex", f"{finger}_distal.flex"]
        )
        for seg in segs:
            i = model.index(seg)
            child = model.children(i)
            length = model.offsets[child[0], 0, 3] if child else 0.02
            r = radii.get(i, 0.008)
            add(f"{seg.split('.')[0]}", seg, (0.7 * length, 0.0, r + 0.002))
    for finger in ("thumb", "index", "middle"):
        seg = f"{finger}_distal.flex"
        tip = max(s.center[0] + s.radius for s in model.proxies if s.link == model.index(seg))
        add(f"{finger}_nail", seg, (tip - 0.004, 0.0, 0.006))
    return MarkerSet(names, links, np.array(offsets))


def calibrate_marker_set(model, marker_set, capture, frames=slice(0, 25), theta=None):
    """Refine the marker offsets from a static span of ``capture`` held in posture ``theta`` (default
    all zeros, the marker set's design posture).

    The root pose is fitted rigidly (Kabsch) to the marker set's current offsets, then each marker's
    offset becomes its mean measured position in its link frame.  Returns ``(marker_set, T_world_root)``.
    ValueError naming the marker when one is never seen in the span.
    """
    marker_set.check(model, capture)
    theta = np.zeros(model.n) if theta is None else np.asarray(theta, dtype=float)
    measured = np.nanmean(capture.markers[frames][:, marker_set.indices_in(capture)], axis=0)  # (m, 3)
    unseen = [n for n, x in zip(marker_set.names, measured) if not np.all(np.isfinite(x))]
    if unseen:
        raise ValueError(f"{capture.source}: marker {unseen[0]!r} is not seen in the calibration span")
    nominal = marker_positions(model, marker_set, theta)
    T_world_root = rigid_fit(nominal, measured)
    frames_link = forward_kinematics(model, theta, T_world_root)
    links = np.array(marker_set.links)
    poses = np.where((links < 0)[:, None, None], T_world_root[None], frames_link[np.maximum(links, 0)])
    offsets = transform_points(invert_transform(poses), measured)
    return MarkerSet(marker_set.names, marker_set.links, offsets), T_world_root
