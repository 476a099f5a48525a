"""Collision-proxy sizes from a character's skin: where a mesh is deformed by the bound armature, each
finger bone's spheres get the radius of the skin around it (so that contact keeps the *skin*, not only
the bones, out of props)."""

from __future__ import annotations

import bpy
import numpy as np

from . import convert

PERCENTILE = 95  # of the weighted vertices' distances to the bone: the sphere radius
MIN_VERTICES = 4


def skinned_meshes(arm_obj):
    """Mesh objects with an Armature modifier on ``arm_obj``."""
    return [
        o
        for o in bpy.data.objects
        if o.type == "MESH" and any(m.type == "ARMATURE" and m.object == arm_obj for m in o.modifiers)
    ]


def _segment_distance(P, a, b):
    """Distances (k,) of points P (k, 3) to the segment a-b."""
    d = b - a
    t = np.clip((P - a) @ d / max(d @ d, 1e-18), 0.0, 1.0)
    return np.linalg.norm(P - (a + t[:, None] * d), axis=1)


def skin_radii(arm_obj, bone_map):
    """({canonical bone: radius (m)}, {bone: reach (m)}) for the finger and thumb bones whose skin is
    found: the PERCENTILE-th percentile of its vertices' distances to the bone (at least MIN_VERTICES
    of them), and how far along the bone from its head the skin goes (its farthest vertex); the palm
    keeps its default grid.  ({}, {}) when no mesh is skinned to the armature."""
    out, reach = {}, {}
    meshes = skinned_meshes(arm_obj)
    for canon, name in bone_map.items():
        if canon == "palm":
            continue
        b = arm_obj.data.bones[name]
        a, t = np.array(b.head_local, float), np.array(b.tail_local, float)
        pts = [p for m in meshes if (p := convert.skin_points(m, arm_obj, name)) is not None and len(p)]
        if pts and sum(len(p) for p in pts) >= MIN_VERTICES:
            P = np.concatenate(pts)
            out[canon] = float(np.percentile(_segment_distance(P, a, t), PERCENTILE))
            reach[canon] = float(((P - a) @ (t - a)).max() / np.linalg.norm(t - a))
    return out, reach
