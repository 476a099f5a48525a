"""BVH files: a joint hierarchy (offsets, channels, rotation orders) and its motion, read as text.

The local transform of joint j is ``Trans(offset_j + position channels) · R``, where R composes the
rotation channels in the order the file lists them (``Zrotation Xrotation Yrotation`` gives
``R = Rz Rx Ry``, angles in degrees).  ``Capture.markers`` are the world positions of the joints and end
sites (``<joint>_end``), so the same marker IK fits a solved skeleton onto any HandModel.  BVH is
usually y-up; ``up="y"`` turns it to the project's z-up world as Blender's importer does (BVH -z
forward -> world +y); ``up="z"`` keeps the axes; by default the up axis is taken from a body's head
above its feet, else y.  ``scale`` converts the file's length unit to metres.

BVH states no unit.  Unless ``scale`` is given, it is inferred from the skeleton's size in its rest pose
(offsets only): a skeleton with hands (a joint named like hand or wrist with finger joints below it:
a hand alone, an arm chain, a body with fingers) is measured by its hands, about 0.19 m long; one
without is measured whole, a body (joints named like spine, hip, leg, neck ...) about 1.7 m tall or
wide; the unit is whichever of m, dm, cm, mm and inch brings it closest to that; the choice is listed
in ``issues``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..capture import Capture
from ..errors import IcapError
from ..kinematics import _ancestors
from ..spatial import rotation_about_axis
from .checks import read_text

__all__ = ["BVHSkeleton", "bvh_local_rotations", "infer_scale", "infer_up", "read_bvh"]

_UNITS = {"m": 1.0, "dm": 0.1, "cm": 0.01, "inch": 0.0254, "mm": 0.001}
_BODY_WORDS = (
    "spine",
    "hip",
    "pelvis",
    "leg",
    "knee",
    "foot",
    "toe",
    "neck",
    "head",
    "thigh",
    "shin",
    "chest",
    "clavicle",
    "shoulder",
    "ankle",
)
_EXPECTED_SIZE = {"body": 1.7, "hand": 0.19, "hands": 0.19}
_MEASURED = {"body": "a body,", "hand": "a hand,", "hands": "measured by its hand(s),"}  # in the unit issue
_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
_Y_UP_TO_Z_UP = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
MAX_FRAMES = 10_000_000


@dataclass
class BVHSkeleton:
    """names (J,), parents (J,) (-1 root), offsets (J, 3) in metres (file axes), channels per joint
    (tuple of names like "Xposition"), first column of each joint's channels, end-site offsets."""

    names: tuple
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple
    channel_start: np.ndarray
    end_sites: dict


def _parse_hierarchy(path, tokens):
    names, parents, offsets, channels, starts, ends = [], [], [], [], [], {}
    stack, pos, ncol = [], 0, 0

    def expect(word):
        nonlocal pos
        if pos >= len(tokens) or tokens[pos] != word:
            got = tokens[pos] if pos < len(tokens) else "end of file"
            raise IcapError(f"{path}: expected {word!r} in the BVH hierarchy, found {got!r}")
        pos += 1

    def number():
        nonlocal pos
        try:
            v = float(tokens[pos])
            if not np.isfinite(v):
                raise ValueError
        except (ValueError, IndexError):
            raise IcapError(
                f"{path}: expected a number in the BVH hierarchy, found "
                f"{tokens[pos] if pos < len(tokens) else 'end of file'!r}"
            ) from None
        pos += 1
        return v

    expect("HIERARCHY")
    while pos < len(tokens) and tokens[pos] != "MOTION":
        tok = tokens[pos]
        if tok in ("ROOT", "JOINT"):
            if tok == "ROOT" and stack:
                raise IcapError(f"{path}: ROOT inside another joint")
            name = tokens[pos + 1]
            pos += 2
            expect("{")
            parent = stack[-1] if stack else -1
            expect("OFFSET")
            off = [number(), number(), number()]
            chans = ()
            if pos < len(tokens) and tokens[pos] == "CHANNELS":
                pos += 1
                count = int(number())
                if not 0 <= count <= 6:
                    raise IcapError(f"{path}: joint {name!r} declares {count} channels")
                chans = tuple(tokens[pos : pos + count])
                for c in chans:
                    if c[1:] not in ("position", "rotation") or c[0].lower() not in _AXES:
                        raise IcapError(f"{path}: joint {name!r} has an unknown channel {c!r}")
                pos += count
            names.append(name)
            parents.append(parent)
            offsets.append(off)
            channels.append(chans)
            starts.append(ncol)
            ncol += len(chans)
            stack.append(len(names) - 1)
        elif tok == "End":
            pos += 1
            expect("Site")
            expect("{")
            expect("OFFSET")
            if not stack:
                raise IcapError(f"{path}: End Site outside a joint")
            ends[stack[-1]] = [number(), number(), number()]
            expect("}")
        elif tok == "}":
            if not stack:
                raise IcapError(f"{path}: unbalanced '}}' in the BVH hierarchy")
            stack.pop()
            pos += 1
        else:
            raise IcapError(f"{path}: unexpected {tok!r} in the BVH hierarchy")
    if stack:
        raise IcapError(f"{path}: the BVH hierarchy is not closed (missing '}}')")
    if not names:
        raise IcapError(f"{path}: the BVH hierarchy has no joints")
    return names, parents, offsets, channels, starts, ends, ncol, pos


def infer_scale(names, parents, offsets, ends):
    """(metres per file unit, unit name, kind, size in file units) from the rest-pose size of the skeleton:
    of its hands where it has any (:func:`_hand_sizes`: an arm chain or a body with fingers is measured
    by its hands, which vary far less than what else a file holds), else of the whole."""
    pos = _rest_positions(parents, offsets)
    hands = _hand_sizes(names, parents, pos, ends)
    if hands:
        kind, size = "hands", float(np.median(hands))
    else:
        pts = np.concatenate([pos] + [pos[j] + np.asarray(o)[None] for j, o in ends.items()]) if ends else pos
        size = float(np.ptp(pts, axis=0).max())
        lower = " ".join(names).lower()
        kind = "body" if any(w in lower for w in _BODY_WORDS) else "hand"
    if size <= 0:
        return 1.0, "m", kind, size
    unit = min(_UNITS, key=lambda u: abs(np.log(size * _UNITS[u] / _EXPECTED_SIZE[kind])))
    return _UNITS[unit], unit, kind, size


_HAND_WORDS = ("hand", "wrist")
_FINGER_WORDS = ("finger", "thumb", "index", "middle", "ring", "pinky", "little")


def _hand_sizes(names, parents, pos, ends):
    """The rest-pose extent (file units) of each hand: the subtree (joints and end sites) of every
    topmost joint named like a hand or wrist whose subtree holds finger joints."""
    low = [n.lower() for n in names]
    is_hand = [any(w in n for w in _HAND_WORDS) for n in low]
    anc = _ancestors(parents)  # anc[k, j]: j is k or an ancestor of k (BVH lists parents first)
    sizes = []
    for j in range(len(names)):
        if not is_hand[j] or (parents[j] >= 0 and is_hand[parents[j]]):
            continue
        sub = np.flatnonzero(anc[:, j]).tolist()
        if not any(any(w in low[k] for w in _FINGER_WORDS) for k in sub if k != j):
            continue
        pts = [pos[k] for k in sub] + [pos[k] + np.asarray(ends[k]) for k in sub if k in ends]
        sizes.append(float(np.ptp(np.array(pts), axis=0).max()))
    return sizes


def _rest_positions(parents, offsets):
    pos = np.zeros((len(parents), 3))
    for j, par in enumerate(parents):
        pos[j] = offsets[j] + (pos[par] if par >= 0 else 0)
    return pos


def infer_up(names, parents, offsets):
    """ "y" or "z": the file axis from the feet to the head in the rest pose, when the skeleton has joints
    named like a head and feet (or toes) and that direction is mostly along y or z; else None."""
    low = [n.lower() for n in names]
    head = [j for j, n in enumerate(low) if "head" in n]
    feet = [j for j, n in enumerate(low) if "foot" in n or "toe" in n]
    if not head or not feet:
        return None
    pos = _rest_positions(parents, offsets)
    v = pos[head[0]] - pos[feet].mean(axis=0)
    axis = int(np.argmax(np.abs(v)))
    if v[axis] <= 0 or abs(v[axis]) < 0.8 * np.linalg.norm(v) or axis == 0:
        return None
    return "yz"[axis - 1]


def read_bvh(path, *, scale=None, up=None):
    """Read a BVH file into a :class:`Capture` (joints as markers, the skeleton and raw channels kept).

    ``scale``: metres per file unit; None infers it from the skeleton's size (see the module docstring).
    ``up``: the file's up axis, "y" or "z"; None takes it from the head above the feet when the skeleton
    has both (listed in ``issues``), else "y".
    IcapError naming the file for a bad hierarchy, a frame time that is not a positive finite number of
    seconds, or a motion value that is not a finite number (naming the frame)."""
    path = Path(path)
    text = read_text(path)
    head, sep, motion = text.partition("MOTION")
    if not sep:
        raise IcapError(f"{path}: no MOTION section (not a BVH file, or truncated)")
    names, parents, offsets, channels, starts, ends, ncol, _ = _parse_hierarchy(path, head.split() + ["MOTION"])
    data, dt = _read_motion(path, motion, ncol)
    T = len(data)
    issues = []
    if scale is None:
        scale, unit, kind, size = infer_scale(names, parents, np.array(offsets, float), ends)
        issues.append(
            f"{path}: BVH states no unit; the skeleton ({_MEASURED[kind]} {size:.3g} file units across at rest) "
            f"is read in {unit} ({scale:g} m per unit); give scale= to override"
        )
    skel = BVHSkeleton(
        tuple(names),
        np.array(parents),
        np.array(offsets, float) * scale,
        tuple(channels),
        np.array(starts),
        {j: np.array(o, float) * scale for j, o in ends.items()},
    )
    if up is None:
        up = infer_up(names, parents, np.array(offsets, float)) or "y"
        if up == "z":
            issues.append(
                f"{path}: the skeleton's head is above its feet along the file's z axis; read as z-up "
                f"(give up='y' to override)"
            )
    if up.lower() not in ("y", "z"):
        raise IcapError(f"read_bvh: up must be 'y' or 'z', got {up!r}")
    conv = _Y_UP_TO_Z_UP if up.lower() == "y" else np.eye(3)
    positions = _joint_positions(skel, data, scale) @ conv.T
    marker_names = list(names) + [f"{names[j]}_end" for j in sorted(skel.end_sites)]
    return Capture(
        times=np.arange(T) * dt,
        rate=1.0 / dt,
        marker_names=marker_names,
        markers=positions,
        source=str(path),
        meta={"kind": "bvh", "scale": scale, "up": up},
        skeleton=skel,
        channels=data,
        issues=issues,
    )


def _read_motion(path, motion, ncol):
    """The MOTION section's frames (T, ncol) and frame time (s), every value checked finite."""
    lines = [l for l in motion.splitlines() if l.strip()]
    try:
        if not lines[0].strip().startswith("Frames:") or not lines[1].strip().startswith("Frame Time:"):
            raise IndexError
        T = int(lines[0].split(":", 1)[1])
        dt = float(lines[1].split(":", 1)[1])
    except (IndexError, ValueError):
        raise IcapError(f"{path}: the MOTION section needs 'Frames: N' and 'Frame Time: dt' lines") from None
    if T <= 0:
        raise IcapError(f"{path}: the BVH file has zero frames")
    if T > MAX_FRAMES:
        raise IcapError(f"{path}: declares {T} frames, more than {MAX_FRAMES}")
    if not (np.isfinite(dt) and dt > 0):
        raise IcapError(
            f"{path}: 'Frame Time: {lines[1].split(':', 1)[1].strip()}' is not a positive, finite number of seconds"
        )
    rows = lines[2:]
    if len(rows) < T:
        raise IcapError(f"{path}: declares {T} frames but holds {len(rows)} (truncated)")
    data = np.empty((T, ncol))
    for i in range(T):
        vals = rows[i].split()
        if len(vals) != ncol:
            raise IcapError(f"{path}: frame {i + 1} has {len(vals)} values, the hierarchy has {ncol} channels")
        try:
            data[i] = [float(v) for v in vals]
        except ValueError:
            raise IcapError(f"{path}: frame {i + 1} has a value that is not a number") from None
        if not np.all(np.isfinite(data[i])):
            c = int(np.flatnonzero(~np.isfinite(data[i]))[0])
            raise IcapError(f"{path}: frame {i + 1} has a non-finite value ({vals[c]!r} in column {c + 1})")
    return data, dt


def bvh_local_rotations(skeleton, channels):
    """(T, J, 3, 3) local rotation of every joint: its rotation channels composed in file order."""
    T = len(channels)
    R = np.tile(np.eye(3), (T, len(skeleton.names), 1, 1))
    for j, chans in enumerate(skeleton.channels):
        for c, name in enumerate(chans):
            if name.endswith("rotation"):
                angle = np.radians(channels[:, skeleton.channel_start[j] + c])
                R[:, j] = R[:, j] @ rotation_about_axis(_AXES[name[0].lower()], angle)
    return R


def _joint_positions(skel, channels, scale):
    """(T, J + ends, 3) world positions in file axes: p_j = p_parent + R_parent (offset_j + translation)."""
    T, J = len(channels), len(skel.names)
    R_local = bvh_local_rotations(skel, channels)
    R_world = np.empty((T, J, 3, 3))
    p_world = np.empty((T, J, 3))
    for j in range(J):
        local = np.broadcast_to(skel.offsets[j], (T, 3)).copy()
        for c, name in enumerate(skel.channels[j]):
            if name.endswith("position"):
                local[:, "xyz".index(name[0].lower())] += channels[:, skel.channel_start[j] + c] * scale
        par = skel.parents[j]
        if par < 0:
            R_world[:, j], p_world[:, j] = R_local[:, j], local
        else:
            R_world[:, j] = R_world[:, par] @ R_local[:, j]
            p_world[:, j] = p_world[:, par] + np.einsum("tij,tj->ti", R_world[:, par], local)
    ends = [p_world[:, j] + R_world[:, j] @ skel.end_sites[j] for j in sorted(skel.end_sites)]
    return np.concatenate([p_world] + [e[:, None] for e in ends], axis=1) if ends else p_world
