"""Shared test helpers: the shared data folder, a random branching-tree generator, random rigid
transforms, points near the bunny."""

from __future__ import annotations

import os
from pathlib import Path

import solver

#: The shared data folder (the one place that says where it is): $ICAP_SHARED_DATA, by default
#: ../shared/data beside the project.  Tests that need it skip with a reason when it is absent.
SHARED_DATA = Path(os.environ.get("ICAP_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
BUNNY = SHARED_DATA / "meshes" / "bunny.obj"


def points_near_the_bunny(rng, count, seed, reach=(0.009, 0.014)):
    """The shared bunny, 12 cm long and subdivided once (vertices, faces), with ``count`` points
    between 3 mm inside and 12 mm outside its surface and a random reach (m) per point."""
    import numpy as np
    import trimesh

    mesh = trimesh.load(BUNNY, force="mesh", process=False)
    v, f = trimesh.remesh.subdivide(mesh.vertices * (0.12 / np.ptp(mesh.vertices, axis=0).max()), mesh.faces)
    m = trimesh.Trimesh(v, f, process=False)
    pts, tri = trimesh.sample.sample_surface(m, count, seed=seed)
    pts = pts + m.face_normals[tri] * rng.uniform(-0.003, 0.012, size=(count, 1))
    return v, f, pts, rng.uniform(*reach, count)


def random_rotation(rng, size=None):
    """Uniform random rotations from normalised Gaussian quaternions: ``(3, 3)`` or ``(size, 3, 3)``."""
    q = rng.normal(size=(4,) if size is None else (size, 4))
    return solver.spatial.matrix_from_quaternion(q)


def random_transform(rng, size=None, scale=0.1):
    R = random_rotation(rng, size)
    p = rng.normal(scale=scale, size=R.shape[:-2] + (3,))
    return solver.make_transform(R, p)


def random_tree(rng, n, proxies_per_link=1):
    """A random branching hinge tree of n joints: random parents (< i), offsets, axes and proxies."""
    parents = [-1] + [int(rng.integers(-1, i)) if rng.random() < 0.15 else int(rng.integers(0, i)) for i in range(1, n)]
    offsets = random_transform(rng, n, scale=0.05)
    axes = rng.normal(size=(n, 3))
    proxies = [
        (i, rng.normal(scale=0.02, size=3), 0.005 + 0.01 * rng.random())
        for i in range(n)
        for _ in range(proxies_per_link)
    ]
    names = [f"j{i}" for i in range(n)]
    return solver.HandModel(names, parents, offsets, axes, proxies=proxies)
