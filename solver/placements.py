"""Props placed where they overlap a hand's pose: the scenes of the start-inside surveys (issue 16).

An animator drops a prop roughly where the captured hand is, often through it.  These functions make
such scenes with a stated overlap, so that a resimulation can be checked on placements nobody chose:

- :func:`pose_along`: T_world_body putting a mesh at the centre of a group of the hand's proxies,
  moved along a direction until its deepest proxy is a given depth inside it (bisection on the offset,
  trimesh's signed distance, independent of the synthesis' own contact search);
- :func:`random_placement`: by seed, a box (3–8 cm edges), an ellipsoid (1.5–4 cm, axes scaled
  0.6–1.4) or a cylinder, randomly rotated, placed so through a random group along a random direction
  (``benchmarks/placements.py``, tests/test_limits.py).
"""

from __future__ import annotations

import numpy as np
import trimesh

from .kinematics import Pose
from .spatial import make_transform, transform_points

__all__ = ["GROUPS", "pose_along", "random_placement"]

GROUPS = ("palm", "thumb", "index", "middle", "ring", "little")  # proxy groups by link-name prefix


def pose_along(hand, theta, root, mesh: trimesh.Trimesh, group: str, u, depth: float, span=(-0.1, 0.2)) -> np.ndarray:
    """T_world_body (4, 4) putting ``mesh`` (its own frame) at the centre of the proxies of the links
    whose names start with ``group`` (at θ (n,), T_world_root (4, 4)) moved along u (3,) world by an
    offset within ``span`` (m), with its deepest proxy ``depth`` m inside it."""
    c = transform_points(Pose(hand, theta, root).frames[hand.proxy_links], hand.proxy_centers)
    base = c[[hand.names[link].startswith(group) for link in hand.proxy_links]].mean(axis=0)
    u = np.asarray(u, float)
    lo, hi = span
    for _ in range(40):
        d = 0.5 * (lo + hi)
        pen = (hand.proxy_radii + trimesh.proximity.signed_distance(mesh, c - (base + u * d))).max()
        lo, hi = (d, hi) if pen > depth else (lo, d)
    return make_transform(p=base + u * hi)


def random_placement(hand, theta, root, seed: int, depth: float = 0.02) -> tuple[trimesh.Trimesh, np.ndarray]:
    """(mesh in its own frame, T_world_body): the prop of ``seed`` (see the module docstring) with the
    hand's deepest proxy ``depth`` m inside it at θ, root."""
    rng = np.random.default_rng(seed)
    kind = seed % 3
    if kind == 0:
        mesh = trimesh.creation.box(extents=rng.uniform(0.03, 0.08, 3))
    elif kind == 1:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=rng.uniform(0.015, 0.04))
        mesh.apply_scale(rng.uniform(0.6, 1.4, 3))
    else:
        mesh = trimesh.creation.cylinder(radius=rng.uniform(0.01, 0.03), height=rng.uniform(0.04, 0.1))
    mesh.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
    group = GROUPS[rng.integers(len(GROUPS))]
    u = rng.normal(size=3)
    return mesh, pose_along(hand, theta, root, mesh, group, u / np.linalg.norm(u), depth)
