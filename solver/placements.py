"""Props placed where they overlap a hand's pose: the scenes of the start-inside surveys (issue 16).

An animator drops a prop roughly where the captured hand is, often through it.  These functions make
such scenes with a stated overlap, so that a resimulation can be checked on placements nobody chose:

- :func:`pose_along`: T_world_body putting a mesh at the centre of a group of the hand's proxies,
  moved along a direction until its deepest proxy is a given depth inside it (bisection on the offset,
  trimesh's signed distance, independent of the synthesis' own contact search);
- :func:`random_placement`: by seed, a box (3–8 cm edges), an ellipsoid (1.5–4 cm, axes scaled
  0.6–1.4) or a cylinder, randomly rotated, placed so through a random group along a random direction
  (``benchmarks/placements.py``, tests/test_limits.py); a prop that cannot reach the depth along its
  line (too small, or the line misses the hand) is drawn again from the same seed's stream.
"""

from __future__ import annotations

import numpy as np
import trimesh

from .kinematics import Pose
from .spatial import make_transform, transform_points

__all__ = ["GROUPS", "pose_along", "random_placement"]

GROUPS = ("palm", "thumb", "index", "middle", "ring", "little")  # proxy groups by link-name prefix


MAX_DRAWS = 20  # props drawn by random_placement before it gives up on a seed
SCAN = 61  # offsets tried along the direction where the bisection over the whole span lands beside the prop


def pose_along(hand, theta, root, mesh: trimesh.Trimesh, group: str, u, depth: float, span=(-0.1, 0.2)) -> np.ndarray:
    """T_world_body (4, 4) putting ``mesh`` (its own frame) at the centre of the proxies of the links
    whose names start with ``group`` (at θ (n,), T_world_root (4, 4)) moved along u (3,) world by an
    offset within ``span`` (m), with its deepest proxy ``depth`` m inside it: the offset bisected over
    the span; where that lands beside the prop (the prop clear of the hand at both ends of the span, so
    the bisection follows no crossing), the offsets are scanned (``SCAN`` of them) and the crossing out
    of that depth after the deepest one is bisected.  ValueError where no offset puts any proxy that
    deep (a prop too small for it, or a line that misses the hand)."""
    c = transform_points(Pose(hand, theta, root).frames[hand.proxy_links], hand.proxy_centers)
    base = c[[hand.names[link].startswith(group) for link in hand.proxy_links]].mean(axis=0)
    u = np.asarray(u, float)

    def penetration(d):
        return (hand.proxy_radii + trimesh.proximity.signed_distance(mesh, c - (base + u * d))).max()

    d = _crossing(penetration, *span, depth)
    if abs(penetration(d) - depth) > 1e-4 * max(depth, 1e-3):
        grid = np.linspace(*span, SCAN)
        pen = np.array([penetration(x) for x in grid])
        deepest = int(pen.argmax())
        exits = np.flatnonzero(pen[deepest:] <= depth)
        if pen[deepest] <= depth or not len(exits):
            raise ValueError(
                f"pose_along: no offset in {span} m along {np.round(u, 3)} puts a proxy of '{group}' {depth} m "
                f"inside the mesh (deepest {pen[deepest]:.4f} m)"
            )
        d = _crossing(penetration, grid[deepest + exits[0] - 1], grid[deepest + exits[0]], depth)
    return make_transform(p=base + u * d)


def _crossing(penetration, lo: float, hi: float, depth: float) -> float:
    """The offset in [lo, hi] where ``penetration`` falls to ``depth`` (bisection, 40 halvings, deeper at
    lo); the end nearer hi of the last bracket."""
    for _ in range(40):
        d = 0.5 * (lo + hi)
        lo, hi = (d, hi) if penetration(d) > depth else (lo, d)
    return hi


def random_placement(hand, theta, root, seed: int, depth: float = 0.02) -> tuple[trimesh.Trimesh, np.ndarray]:
    """(mesh in its own frame, T_world_body): the prop of ``seed`` (see the module docstring) with the
    hand's deepest proxy ``depth`` m inside it at θ, root."""
    rng = np.random.default_rng(seed)
    kind = seed % 3
    for _ in range(MAX_DRAWS):
        mesh = _random_prop(rng, kind)
        group = GROUPS[rng.integers(len(GROUPS))]
        u = rng.normal(size=3)
        try:
            return mesh, pose_along(hand, theta, root, mesh, group, u / np.linalg.norm(u), depth)
        except ValueError:
            continue  # this prop cannot reach that deep into the group: draw another
    raise ValueError(f"random_placement: seed {seed} found no prop {depth} m into the hand in {MAX_DRAWS} draws")


def _random_prop(rng, kind: int) -> trimesh.Trimesh:
    """A randomly rotated box (kind 0), ellipsoid (1) or cylinder (2) of the sizes in the module docstring."""
    if kind == 0:
        mesh = trimesh.creation.box(extents=rng.uniform(0.03, 0.08, 3))
    elif kind == 1:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=rng.uniform(0.015, 0.04))
        mesh.apply_scale(rng.uniform(0.6, 1.4, 3))
    else:
        mesh = trimesh.creation.cylinder(radius=rng.uniform(0.01, 0.03), height=rng.uniform(0.04, 0.1))
    mesh.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
    return mesh
