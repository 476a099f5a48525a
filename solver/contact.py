"""Contact geometry (notes §7.1.1): proxies against triangle meshes, and the polyhedral friction cone.

A :class:`MeshQuery` answers "nearest point of the mesh to x" with the signed distance, exactly: a
k-d tree of triangle centroids gives the nearest centroid (a point whose nearest centroid is farther
than the query distance plus the largest triangle circumradius has nothing within reach); the exact
distance u to that centroid's triangle bounds the answer from above.  Triangles are grouped into
patches of neighbours, each bounded by a flat cylinder around its plane; only patches whose bound is
within u are opened, and in them only triangles whose own bound (height over its plane, in-plane
distance to its centroid less its circumradius) is within u get the exact point–triangle closest
point (Ericson, Real-Time Collision Detection §5.1.5), all at once.  The sign uses angle-weighted
pseudo-normals (Bærentzen & Aanæs 2005) of the closest feature
(face, edge or vertex): negative inside a closed mesh, on the back side of an open one.

Any object with the same ``nearest(points, max_distance)`` method can stand in (the add-on passes
one built on Blender's BVHTree).

Friction cone of contact i: ``D_i = (d_i0, d_i1 … d_i2m)`` with the outward normal d_i0 and 2m unit
tangents in opposite pairs, ``E_i = (0, −1, …, −1)``, ``F_i = (μ_i, −1, …, −1)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from .errors import IcapError
from .spatial import cross

__all__ = ["MeshQuery", "CoherentQuery", "check_mesh", "crease_points", "friction_basis", "closest_points_on_triangles"]


def check_mesh(vertices: ArrayLike, faces: ArrayLike, name: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Validated float vertices (V, 3) and int faces (F, 3); IcapError naming the mesh and the problem."""
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise IcapError(f"{name}: vertices have shape {v.shape}, expected (V, 3) with V > 0")
    if not np.all(np.isfinite(v)):
        raise IcapError(f"{name}: vertex {int(np.argwhere(~np.isfinite(v))[0, 0])} is not finite (NaN or inf)")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise IcapError(f"{name}: has no triangle faces (faces shape {f.shape}, expected (F, 3) with F > 0)")
    if not np.issubdtype(f.dtype, np.integer):
        raise IcapError(f"{name}: face indices must be integers")
    if f.min() < 0 or f.max() >= len(v):
        raise IcapError(f"{name}: face indices outside 0..{len(v) - 1}")
    tri = v[f]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    scale = np.ptp(v, axis=0).max()
    bad = np.flatnonzero(area2 <= 1e-12 * max(scale, 1e-300) ** 2)
    if len(bad):
        raise IcapError(
            f"{name}: triangle {int(bad[0])} is degenerate (zero area)"
            f"{f' and {len(bad) - 1} more' if len(bad) > 1 else ''}"
        )
    return v, f.astype(np.int64)


def closest_points_on_triangles(p: ArrayLike, a: ArrayLike, b: ArrayLike, c: ArrayLike) -> tuple:
    """Closest points of triangles (a, b, c) to points p, all (K, 3) -> points (K, 3) and the feature
    code (K,): 0 face interior, 1/2/3 edge ab/bc/ca, 4/5/6 vertex a/b/c (Ericson §5.1.5, vectorised)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ki,ki->k", ab, ap), np.einsum("ki,ki->k", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ki,ki->k", ab, bp), np.einsum("ki,ki->k", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ki,ki->k", ab, cp), np.einsum("ki,ki->k", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    out = np.empty_like(p)
    code = np.full(len(p), -1)

    def take(mask, pts, k):
        m = mask & (code < 0)
        out[m] = pts[m] if pts.ndim == 2 else pts
        code[m] = k

    with np.errstate(invalid="ignore", divide="ignore"):
        take((d1 <= 0) & (d2 <= 0), a, 4)
        take((d3 >= 0) & (d4 <= d3), b, 5)
        take((d6 >= 0) & (d5 <= d6), c, 6)
        v = d1 / (d1 - d3)
        take((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + v[:, None] * ab, 1)
        w = d2 / (d2 - d6)
        take((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + w[:, None] * ac, 3)
        w2 = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        take((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), b + w2[:, None] * (c - b), 2)
        denom = 1.0 / (va + vb + vc)
        v3, w3 = vb * denom, vc * denom
        take(np.ones(len(p), bool), a + v3[:, None] * ab + w3[:, None] * ac, 0)
    return out, code


def _edge_normal_sums(faces, n_vertices, face_normals):
    """The mesh's unique edges (E, 2) (vertex pairs, sorted), the edge of each face side (3F,) in
    face order (sides ab, bc, ca), and per edge the sum of its faces' unit normals (E, 3)."""
    sides = np.sort(np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], 1), axis=2).reshape(-1, 2)
    uniq, inv = np.unique(sides[:, 0] * n_vertices + sides[:, 1], return_inverse=True)
    summed = np.zeros((len(uniq), 3))
    np.add.at(summed, inv, np.repeat(face_normals, 3, axis=0))
    return np.stack(np.divmod(uniq, n_vertices), axis=1), inv, summed


def crease_points(vertices: ArrayLike, faces: ArrayLike, spacing: float, angle: float = 10.0) -> np.ndarray:
    """Points (P, 3) along a mesh's creases and borders, every ``spacing`` or closer, its vertices
    excluded: edges whose two faces meet at more than ``angle`` degrees (|n1 + n2| = 2 cos(θ/2)), or
    that have one face or more than two.  Where a sharp edge of the mesh can press into another body
    between its vertices."""
    v, f = np.asarray(vertices, float), np.asarray(faces)
    t = v[f]
    n = cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    edges, inv, summed = _edge_normal_sums(f, len(v), n / np.linalg.norm(n, axis=1, keepdims=True))
    crease = (np.bincount(inv) != 2) | (np.linalg.norm(summed, axis=1) < 2 * np.cos(np.radians(angle) / 2))
    a, b = v[edges[crease, 0]], v[edges[crease, 1]]
    count = np.floor(np.linalg.norm(b - a, axis=1) / spacing).astype(np.int64)  # interior points per edge
    edge = np.repeat(np.arange(len(a)), count)
    t = (np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count) + 1) / np.repeat(count + 1, count)
    return a[edge] + t[:, None] * (b[edge] - a[edge])


class MeshQuery:
    """Nearest-point queries with signed distance on one triangle mesh (its own frame), built once."""

    def __init__(self, vertices, faces, name="mesh", *, search=True):
        """search=False leaves out the k-d tree: for a caller that finds the nearest triangles itself and
        wants only :meth:`signed_nearest_on`."""
        self.vertices, self.faces = check_mesh(vertices, faces, name)
        self.name = name
        tri = self.vertices[self.faces]
        self.centroids = tri.mean(axis=1)
        self.radii = np.linalg.norm(tri - self.centroids[:, None], axis=2).max(axis=1)  # circumradius bound
        self.reach = float(self.radii.max())
        self._slack = 1e-9 * float(np.ptp(self.vertices, axis=0).max())
        self.tree = cKDTree(self.centroids, balanced_tree=False, compact_nodes=False) if search else None
        if search:
            self._build_patches(tri)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.face_normals = n / np.linalg.norm(n, axis=1, keepdims=True)
        # Angle-weighted vertex pseudo-normals and edge pseudo-normals (sum of the adjacent faces').
        vn = np.zeros_like(self.vertices)
        for k in range(3):
            e1 = tri[:, (k + 1) % 3] - tri[:, k]
            e2 = tri[:, (k + 2) % 3] - tri[:, k]
            cosang = np.einsum("fi,fi->f", e1, e2) / (np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1))
            np.add.at(vn, self.faces[:, k], np.arccos(np.clip(cosang, -1, 1))[:, None] * self.face_normals)
        self.vertex_normals = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
        _, inv, en = _edge_normal_sums(self.faces, len(self.vertices), self.face_normals)
        self.edge_normals = (en / np.maximum(np.linalg.norm(en, axis=1, keepdims=True), 1e-300))[inv].reshape(-1, 3, 3)
        self.closed = bool(np.all(np.bincount(inv) == 2))

    def _build_patches(self, tri, size=32):
        """Patches of <= ``size`` neighbouring triangles (the leaves of a median-split k-d tree of the
        centroids; a leaf that spans far, e.g. two sheets of a thin part, is split until its radius is
        within 3x the median's or it is one triangle), each bounded by a disc-shaped cylinder: centre
        c, axis n (the patch's area-weighted normal), half-height t and radius ρ over its vertices.
        A point p at height h = n·(p − c) and distance ℓ from the axis is at least
        sqrt(max(|h| − t, 0)² + max(ℓ − ρ, 0)²) from the patch: close to the exact distance for a flat
        patch, where a ball around the centroids bounds loosely."""

        def leaves_of(idx, leafsize):
            out, stack = [], [cKDTree(self.centroids[idx], leafsize=leafsize, balanced_tree=True).tree]
            while stack:
                node = stack.pop()
                if node.split_dim == -1:
                    out.append(idx[node.indices])
                else:
                    stack += [node.lesser, node.greater]
            return out

        def radius(leaf):
            v = tri[leaf].reshape(-1, 3)
            return np.linalg.norm(v - self.centroids[leaf].mean(axis=0), axis=1).max()

        leaves = leaves_of(np.arange(len(tri)), size)
        radii = np.array([radius(x) for x in leaves])
        limit = max(3.0 * np.median(radii), self.reach)
        done = [x for x, r in zip(leaves, radii) if r <= limit]
        wide = [x for x, r in zip(leaves, radii) if r > limit]
        while wide:
            leaf = wide.pop()
            parts = leaves_of(leaf, max(1, len(leaf) // 2))
            for part in parts:  # (a leaf the tree cannot split further stays as it is)
                (done if len(part) == 1 or len(parts) == 1 or radius(part) <= limit else wide).append(part)
        counts = np.array([len(x) for x in done])
        self.patch_tris = np.concatenate(done).astype(np.int64)  # triangles, patch by patch
        self.patch_start = np.concatenate([[0], np.cumsum(counts)])
        starts = self.patch_start[:-1]
        pid = np.repeat(np.arange(len(done)), counts)
        centre = np.add.reduceat(self.centroids[self.patch_tris], starts) / counts[:, None]
        t = tri[self.patch_tris]
        area_n = np.add.reduceat(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), starts)
        size_n = np.linalg.norm(area_n, axis=1, keepdims=True)
        axis = np.where(size_n > 0, area_n / np.where(size_n > 0, size_n, 1.0), [[0.0, 0.0, 1.0]])
        rel = t - centre[pid][:, None]  # (F, 3, 3) vertices
        h = np.einsum("fvi,fi->fv", rel, axis[pid])
        r2 = np.einsum("fvi,fvi->fv", rel, rel)
        self.patch_centre, self.patch_axis = centre, axis
        self.patch_half_height = np.maximum.reduceat(np.abs(h).max(axis=1), starts)
        self.patch_radius = np.sqrt(np.maximum.reduceat(np.maximum(r2 - h * h, 0.0).max(axis=1), starts))
        self.patch_reach = float(np.sqrt(np.maximum.reduceat(r2.max(axis=1), starts)).max())
        self.patch_tree = cKDTree(centre)

    def _candidates(self, p, bound):
        """Triangles that may hold a point within ``bound`` (K,) of points p (K, 3): (row, triangle)
        pairs, rows indexing p, from the patches whose cylinder bound is within it."""
        lists = self.patch_tree.query_ball_point(p, bound + self.patch_reach)
        counts = np.fromiter((len(x) for x in lists), np.int64, len(lists))
        if not counts.sum():
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        patch = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists])
        row = np.repeat(np.arange(len(p)), counts)
        rel = p[row] - self.patch_centre[patch]
        h = np.einsum("ki,ki->k", rel, self.patch_axis[patch])
        lateral = np.sqrt(np.maximum(np.einsum("ki,ki->k", rel, rel) - h * h, 0.0)) - self.patch_radius[patch]
        lower2 = np.square(np.maximum(np.abs(h) - self.patch_half_height[patch], 0.0)) + np.square(
            np.maximum(lateral, 0.0)
        )
        keep = lower2 <= bound[row] ** 2
        row, patch = row[keep], patch[keep]
        n_tri = self.patch_start[patch + 1] - self.patch_start[patch]
        first = np.repeat(self.patch_start[patch] - np.concatenate([[0], np.cumsum(n_tri)[:-1]]), n_tri)
        return np.repeat(row, n_tri), self.patch_tris[first + np.arange(n_tri.sum())]

    def nearest(self, points, max_distance):
        """For points (N, 3) in the mesh frame: closest points (N, 3), outward unit normals (N, 3) and
        signed distances (N,); NaN rows where no part of the mesh is within ``max_distance`` (one
        number, or one per point).

        The normal is the direction from the closest point to the query point, signed so it points out
        of the mesh (the pseudo-normal of the closest feature where the point lies on the surface).
        """
        if self.tree is None:
            raise IcapError(f"{self.name}: this MeshQuery was built with search=False; it has no nearest()")
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        N = len(p)
        reach_of = np.broadcast_to(np.asarray(max_distance, dtype=float), (N,))  # per point, or one for all
        closest = np.full((N, 3), np.nan)
        normal = np.full((N, 3), np.nan)
        dist = np.full(N, np.nan)
        # Broad phase: the nearest centroid; nothing within max_distance if it is beyond max + reach.
        c_dist, c_tri = self.tree.query(p, k=1, distance_upper_bound=float(reach_of.max()) + self.reach)
        near = np.flatnonzero(c_dist <= reach_of + self.reach)
        if not len(near):
            return closest, normal, dist
        # The exact distance to the nearest centroid's triangle bounds the answer from above (or the
        # reach, if less): only triangles whose lower bound is within it can hold the nearest point.
        pn = p[near]
        t = self.vertices[self.faces[c_tri[near]]]
        q, _ = closest_points_on_triangles(pn, t[:, 0], t[:, 1], t[:, 2])
        # (with a slack of 1e-9 of the mesh's size: a point on the surface has u = 0, and the bounds'
        # round-off must not prune the triangle it lies on)
        bound = np.minimum(np.linalg.norm(pn - q, axis=1), reach_of[near]) * (1 + 1e-9) + self._slack
        rows, cand_tri = self._candidates(pn, bound)
        # Per triangle: d² >= (height over its plane)² + (distance within the plane)², and within the
        # plane the triangle is no nearer than its centroid less its circumradius.
        rel = pn[rows] - self.centroids[cand_tri]
        height = np.einsum("ki,ki->k", rel, self.face_normals[cand_tri])
        lateral = np.sqrt(np.maximum(np.einsum("ki,ki->k", rel, rel) - height * height, 0.0)) - self.radii[cand_tri]
        keep = height * height + np.square(np.maximum(lateral, 0.0)) <= bound[rows] ** 2
        rows, cand_tri = rows[keep], cand_tri[keep]
        if not len(rows):
            return closest, normal, dist
        t = self.vertices[self.faces[cand_tri]]
        q, code = closest_points_on_triangles(pn[rows], t[:, 0], t[:, 1], t[:, 2])
        d2 = np.einsum("ki,ki->k", pn[rows] - q, pn[rows] - q)
        order = np.lexsort((d2, rows))
        keep = np.concatenate([[True], rows[order][1:] != rows[order][:-1]])
        best = order[keep]
        r, tri, qb, cb = near[rows[best]], cand_tri[best], q[best], code[best]
        ok = d2[best] <= reach_of[r] ** 2
        r, tri, qb, cb = r[ok], tri[ok], qb[ok], cb[ok]
        closest[r], normal[r], dist[r] = self._signed(p[r], tri, qb, cb)
        return closest, normal, dist

    def _signed(self, p, tri, q, code):
        """Points p (K, 3) whose nearest points q (K, 3) lie on triangles tri (K,) at features code
        (K,) -> q, the outward normal and the signed distance, by the feature's pseudo-normal."""
        pseudo = np.where((code == 0)[:, None], self.face_normals[tri], 0.0)
        for k, (e, v) in enumerate(((1, 4), (2, 5), (3, 6))):
            pseudo = np.where((code == e)[:, None], self.edge_normals[tri, k], pseudo)
            pseudo = np.where((code == v)[:, None], self.vertex_normals[self.faces[tri, k]], pseudo)
        diff = p - q
        d = np.linalg.norm(diff, axis=1)
        sign = np.where(np.einsum("ki,ki->k", diff, pseudo) < 0, -1.0, 1.0)
        nrm = np.where((d > 1e-12)[:, None], sign[:, None] * diff / np.maximum(d, 1e-300)[:, None], pseudo)
        return q, nrm, sign * d

    def signed_nearest_on(self, points, triangles):
        """Closest points, outward normals and signed distances of points (K, 3) to the given
        triangles (K,) known to hold their nearest points (e.g. from another search structure such
        as Blender's BVHTree): the same answer as :meth:`nearest` for those points."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        tri = np.asarray(triangles, dtype=np.int64)
        t = self.vertices[self.faces[tri]]
        q, code = closest_points_on_triangles(p, t[:, 0], t[:, 1], t[:, 2])
        return self._signed(p, tri, q, code)


class CoherentQuery:
    """Exact ``nearest(points, max_distance)`` for a set of points that moves a little between calls
    (the hand's proxies from step to step), skipping the points that cannot have come within reach.

    The distance to a mesh is 1-Lipschitz in the point: a point whose distance was at least L when it
    was last asked, and has moved by δ since, is at least L − δ away now.  Each asked point is asked
    of the wrapped query with its reach plus ``slack``, so L is its exact |distance| when found and
    reach + slack when not; until L − δ drops to its reach it is answered "nothing within reach"
    (NaN rows) without a query.  Answers are those of the wrapped query; the points are identified by
    their row, and a call with a different number of points starts afresh.
    """

    def __init__(self, query, slack=0.005):
        self.query = query
        self.slack = float(slack)
        self.anchor = None  # (N, 3) where each point was last asked
        self.lower = None  # (N,) lower bound of its distance there

    def nearest(self, points, max_distance):
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        N = len(p)
        reach = np.broadcast_to(np.asarray(max_distance, dtype=float), (N,))
        if self.anchor is None or len(self.anchor) != N:
            self.anchor = np.full((N, 3), np.nan)
            self.lower = np.full(N, -np.inf)
        moved = np.linalg.norm(p - self.anchor, axis=1)
        ask = np.flatnonzero(~(self.lower - moved > reach))  # NaN anchors (never asked) included
        closest = np.full((N, 3), np.nan)
        normal = np.full((N, 3), np.nan)
        dist = np.full(N, np.nan)
        if len(ask):
            wide = reach[ask] + self.slack
            c, n, d = self.query.nearest(p[ask], wide)
            found = np.isfinite(d)
            self.anchor[ask] = p[ask]
            self.lower[ask] = np.where(found, np.abs(d), wide)
            within = found & (np.abs(d) <= reach[ask])
            rows = ask[within]
            closest[rows], normal[rows], dist[rows] = c[within], n[within], d[within]
        return closest, normal, dist


def friction_basis(normals: ArrayLike, directions: int = 8, reference: ArrayLike = (1.0, 0.0, 0.0)) -> np.ndarray:
    """D for contacts with outward unit normals (N, 3): (N, 3, 1 + directions), column 0 the normal,
    then unit tangents in opposite pairs (d_{2j-1} = −d_{2j}) at angles π j / m, m = directions / 2,
    starting from ``reference`` projected on the tangent plane (so that the cone keeps its orientation
    from step to step)."""
    if directions < 2 or directions % 2:
        raise IcapError(f"friction_directions must be an even number >= 2, got {directions}")
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    ref = np.broadcast_to(np.asarray(reference, float), n.shape).copy()
    u = ref - np.einsum("ki,ki->k", ref, n)[:, None] * n
    size = np.linalg.norm(u, axis=1)
    bad = size < 1e-6
    if bad.any():  # the reference along the normal: another axis
        alt = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
        u[bad] = (alt - np.einsum("ki,ki->k", alt, n)[:, None] * n)[bad]
        size = np.linalg.norm(u, axis=1)
    u /= size[:, None]
    v = cross(n, u)
    m = directions // 2
    ang = np.pi * np.arange(m) / m
    t = np.cos(ang)[None, :, None] * u[:, None] + np.sin(ang)[None, :, None] * v[:, None]  # (N, m, 3)
    tang = np.stack([t, -t], axis=2).reshape(len(n), directions, 3)
    return np.concatenate([n[:, None], tang], axis=1).transpose(0, 2, 1)
