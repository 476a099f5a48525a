"""BVH files: a joint hierarchy (offsets, channels, rotation orders) and its motion, read as text.

The local transform of joint j is ``Trans(offset_j + position channels) · R``, where R composes the
rotation channels in the order the file lists them (``Zrotation Xrotation Yrotation`` gives
``R = Rz Rx Ry``, angles in degrees).  ``Capture.markers`` are the world positions of the joints and end
sites (``<joint>_end``), so the same marker IK fits a solved skeleton onto any HandModel.  BVH is
usually y-up; ``up="y"`` (the default) turns it to the project's z-up world as Blender's importer does
(BVH -z forward -> world +y).  ``scale`` converts the file's length unit to metres.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..capture import Capture
from ..spatial import rotation_about_axis

__all__ = ["BVHSkeleton", "bvh_local_rotations", "read_bvh"]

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
            raise ValueError(f"{path}: expected {word!r} in the BVH hierarchy, found {got!r}")
        pos += 1

    def number():
        nonlocal pos
        try:
            v = float(tokens[pos])
        except (ValueError, IndexError):
            raise ValueError(f"{path}: expected a number in the BVH hierarchy, found "
                             f"{tokens[pos] if pos < len(tokens) else 'end of file'!r}") from None
        pos += 1
        return v

    expect("HIERARCHY")
    while pos < len(tokens) and tokens[pos] != "MOTION":
        tok = tokens[pos]
        if tok in ("ROOT", "JOINT"):
            if tok == "ROOT" and stack:
                raise ValueError(f"{path}: ROOT inside another joint")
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
                    raise ValueError(f"{path}: joint {name!r} declares {count} channels")
                chans = tuple(tokens[pos:pos + count])
                for c in chans:
                    if c[1:] not in ("position", "rotation") or c[0].lower() not in _AXES:
                        raise ValueError(f"{path}: joint {name!r} has an unknown channel {c!r}")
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
                raise ValueError(f"{path}: End Site outside a joint")
            ends[stack[-1]] = [number(), number(), number()]
            expect("}")
        elif tok == "}":
            if not stack:
                raise ValueError(f"{path}: unbalanced '}}' in the BVH hierarchy")
            stack.pop()
            pos += 1
        else:
            raise ValueError(f"{path}: unexpected {tok!r} in the BVH hierarchy")
    if stack:
        raise ValueError(f"{path}: the BVH hierarchy is not closed (missing '}}')")
    if not names:
        raise ValueError(f"{path}: the BVH hierarchy has no joints")
    return names, parents, offsets, channels, starts, ends, ncol, pos


def read_bvh(path, *, scale=1.0, up="y"):
    """Read a BVH file into a :class:`Capture` (joints as markers, the skeleton and raw channels kept)."""
    path = Path(path)
    try:
        text = Path(path).read_text()
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text BVH file") from None
    head, sep, motion = text.partition("MOTION")
    if not sep:
        raise ValueError(f"{path}: no MOTION section (not a BVH file, or truncated)")
    names, parents, offsets, channels, starts, ends, ncol, _ = _parse_hierarchy(path, head.split() + ["MOTION"])
    lines = [l for l in motion.splitlines() if l.strip()]
    try:
        if not lines[0].strip().startswith("Frames:") or not lines[1].strip().startswith("Frame Time:"):
            raise IndexError
        T = int(lines[0].split(":", 1)[1])
        dt = float(lines[1].split(":", 1)[1])
    except (IndexError, ValueError):
        raise ValueError(f"{path}: the MOTION section needs 'Frames: N' and 'Frame Time: dt' lines") from None
    if T <= 0:
        raise ValueError(f"{path}: the BVH file has zero frames")
    if T > MAX_FRAMES:
        raise ValueError(f"{path}: declares {T} frames, more than {MAX_FRAMES}")
    if not dt > 0:
        raise ValueError(f"{path}: frame time {dt} is not positive")
    rows = lines[2:]
    if len(rows) < T:
        raise ValueError(f"{path}: declares {T} frames but holds {len(rows)} (truncated)")
    data = np.empty((T, ncol))
    for i in range(T):
        vals = rows[i].split()
        if len(vals) != ncol:
            raise ValueError(f"{path}: frame {i + 1} has {len(vals)} values, the hierarchy has {ncol} channels")
        try:
            data[i] = [float(v) for v in vals]
        except ValueError:
            raise ValueError(f"{path}: frame {i + 1} has a value that is not a number") from None
    skel = BVHSkeleton(tuple(names), np.array(parents), np.array(offsets, float) * scale, tuple(channels),
                       np.array(starts), {j: np.array(o, float) * scale for j, o in ends.items()})
    if up.lower() not in ("y", "z"):
        raise ValueError(f"read_bvh: up must be 'y' or 'z', got {up!r}")
    conv = _Y_UP_TO_Z_UP if up.lower() == "y" else np.eye(3)
    positions = _joint_positions(skel, data, scale) @ conv.T
    marker_names = list(names) + [f"{names[j]}_end" for j in sorted(skel.end_sites)]
    return Capture(times=np.arange(T) * dt, rate=1.0 / dt, marker_names=marker_names, markers=positions,
                   source=str(path), meta={"kind": "bvh", "scale": scale, "up": up}, skeleton=skel,
                   channels=data)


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
