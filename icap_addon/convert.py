"""All Blender <-> numpy conversion of the add-on: rig layout, axes, rotations (one module).

A solver joint named ``"<bone>.<dof>"`` is a hinge of Blender bone ``<bone>``; the hinges of a bone
are consecutive joints with identity offsets between them, the first one's frame is the bone's rest
frame.  Blender bones point along their local +Y; a solver link points along its +x, so

    bone frame = link frame · R_FIX,   R_FIX = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]

(bone X = −link y, bone Y = link x, bone Z = link z).  A pose bone's rotation (relative to rest, in
bone coordinates) is ``R_FIXᵀ · Π_j Rot(a_j, θ_j) · R_FIX`` over the bone's hinges.  Quaternions are
(w, x, y, z) as Blender's.  Also here: a take's arrays to and from ID properties, Blender meshes
to solver bodies (with Blender's BVHTree as the nearest-point query), poses to object transforms,
matrices both ways (:func:`matrix`, :func:`array`), and the one NaN convention of what the add-on
stores (:data:`NAN_STORED`).  Blender objects are passed in by the operators; only ``mathutils`` is
imported, lazily.
"""

from __future__ import annotations

import json

import numpy as np

from ._solver import solver

#: How NaN is stored in ID properties and in the events JSON (neither keeps NaN portably): this value;
#: anything above NAN_STORED / 10 reads back as NaN.
NAN_STORED = 1e30

R_FIX = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
T_FIX = np.eye(4)
T_FIX[:3, :3] = R_FIX


def bone_groups(model):
    """[(bone name, [joint indices]), ...] in the model's order; IcapError if a bone's hinges are
    not consecutive with identity offsets between them."""
    groups = []
    bone_map = getattr(model, "bone_map", {})  # a bound rig's {canonical bone: rig bone} (solver.rig_model)
    for i, name in enumerate(model.names):
        bone = bone_map.get(name.split(".")[0], name.split(".")[0])
        if groups and groups[-1][0] == bone and model.parents[i] == groups[-1][1][-1]:
            if not np.allclose(model.offsets[i], np.eye(4), atol=1e-12):
                raise solver.IcapError(
                    f"joint {name!r}: the hinges of bone {bone!r} must share one frame "
                    f"(identity offset after the first)"
                )
            groups[-1][1].append(i)
        else:
            if any(g[0] == bone for g in groups):
                raise solver.IcapError(f"joint {name!r}: bone {bone!r} already has hinges elsewhere in the tree")
            groups.append((bone, [i]))
    return groups


def bone_parents(model, groups):
    """Parent bone name (or None) of each group."""
    owner = {j: b for b, js in groups for j in js}
    return {b: (owner[int(model.parents[js[0]])] if model.parents[js[0]] >= 0 else None) for b, js in groups}


def bone_rest(model, groups):
    """{bone: (4, 4) rest matrix in armature space}, {bone: length (m)}: the first hinge's frame at
    θ = 0 times T_FIX; the length reaches the nearest child bone, or the bone's farthest proxy."""
    frames = solver.forward_kinematics(model, np.zeros(model.n))
    first = {b: js[0] for b, js in groups}
    rest, length = {}, {}
    for b, js in groups:
        rest[b] = frames[js[0]] @ T_FIX
        kids = [c for c, cj in groups if model.parents[cj[0]] == js[-1]]
        if kids:
            d = [np.linalg.norm(frames[first[c], :3, 3] - frames[js[0], :3, 3]) for c in kids]
            L = min(x for x in d if x > 1e-6) if any(x > 1e-6 for x in d) else 0.02
        else:
            ext = [np.linalg.norm(np.asarray(s.center)) + s.radius for s in model.proxies if s.link == js[-1]]
            L = max(ext) if ext else 0.02
        length[b] = float(L)
    return rest, length


def bone_quaternions(model, groups, theta):
    """{bone: (T, 4)} pose-bone rotations (w, x, y, z) for joint angles theta (T, n), all frames at once."""
    theta = np.atleast_2d(np.asarray(theta, float))
    out = {}
    for b, js in groups:
        R = np.broadcast_to(np.eye(3), (len(theta), 3, 3))
        for j in js:
            R = R @ solver.rotation_about_axis(model.axes[j], theta[:, j])
        out[b] = solver.spatial.quaternion_from_matrix(R_FIX.T @ R @ R_FIX)
    return out


def link_frames_from_bones(model, groups, bone_matrices):
    """Solver link frames of each bone's last hinge from Blender pose-bone matrices (armature space):
    the inverse of ``frame · T_FIX``.  bone_matrices {bone: (4, 4)} -> {link index: (4, 4)}."""
    return {js[-1]: np.asarray(bone_matrices[b]) @ T_FIX.T for b, js in groups}


# ---------------------------------------------------------------------- matrices and stored values


def matrix(a):
    """A mathutils.Matrix from a numpy (4, 4) (or (3, 3)) array."""
    from mathutils import Matrix

    return Matrix(np.asarray(a, float).tolist())


def array(m):
    """A numpy float array from a mathutils Matrix or Vector (e.g. ``obj.matrix_world`` -> (4, 4))."""
    return np.array(m, dtype=float)


def object_scale(obj):
    """(3,) the scale of an object's world matrix (the norms of its columns)."""
    return np.linalg.norm(array(obj.matrix_world)[:3, :3], axis=0)


def to_stored(a):
    """A flat list of floats for an ID property or JSON, NaN as :data:`NAN_STORED`."""
    return np.nan_to_num(np.asarray(a, float), nan=NAN_STORED).ravel().tolist()


def from_stored(values, shape):
    """The inverse of :func:`to_stored`: a float array of ``shape``, NaN where NAN_STORED was stored."""
    a = np.array(values, float).reshape(shape)
    a[a > NAN_STORED / 10] = np.nan
    return a


# ---------------------------------------------------------------------- a take in ID properties


def take_to_idprops(times, theta, root, tracks, rate):
    """A dict of plain lists for ``obj["icap_capture"]`` (ID properties keep lists of floats)."""
    return {
        "rate": float(rate),
        "times": np.asarray(times, float).tolist(),
        "theta": np.asarray(theta, float).ravel().tolist(),
        "root": np.asarray(root, float).ravel().tolist(),
        "tracks": [
            {"link": int(t.link), "name": t.name, "points": to_stored(t.points), "forces": t.forces.ravel().tolist()}
            for t in tracks
        ],
    }


def take_from_idprops(d, n):
    """(times (T,), theta (T, n), root (T, 4, 4), tracks, rate) from ``obj["icap_capture"]``; IcapError
    naming the field when the stored take is incomplete or does not fit a hand of n joints."""
    try:
        times = np.array(d["times"], float)
        T = len(times)
        theta = np.array(d["theta"], float).reshape(T, n)
        root = np.array(d["root"], float).reshape(T, 4, 4)
        tracks = [
            solver.ContactTrack(
                int(t["link"]),
                from_stored(t["points"], (T, 3)),
                np.array(t["forces"], float).reshape(T, 3),
                name=str(t["name"]),
            )
            for t in d["tracks"]
        ]
        return times, theta, root, tracks, float(d["rate"])
    except KeyError as e:
        raise solver.IcapError(f"the imported capture on this hand has no field {e} (import it again)") from None
    except (TypeError, ValueError) as e:
        raise solver.IcapError(f"the imported capture on this hand does not fit it ({e}; import it again)") from None


def events_to_json(events, tracks):
    """The contact events as JSON for ``obj["icap_events"]``: per event its frame, end, track (index and
    name), valid and flagged per joint (:attr:`solver.ContactEvent.flagged`), the number flagged, the
    compliance used, the 90 % interval and SNR of each estimate (NaN as NAN_STORED) and the reasons."""
    return json.dumps(
        [
            {
                "frame": int(e.frame),
                "end": int(e.end),
                "track": int(e.track),
                "name": str(tracks[e.track].name or e.track),
                "valid": [bool(v) for v in e.valid],
                "flagged_joints": [bool(f) for f in e.flagged],
                "flagged": int(e.flagged.sum()),
                "compliance": to_stored(e.compliance),
                "interval": to_stored(e.interval),  # (n, 2) flattened: low, high per joint
                "snr": to_stored(e.snr),
                "reason": [str(r) for r in e.reason],
            }
            for e in events
        ]
    )


def events_from_json(text):
    """The events stored by :func:`events_to_json` (a list of dicts)."""
    return json.loads(text)


# ---------------------------------------------------------------------- Blender meshes as bodies


class BVHQuery:
    """``nearest(points, max_distance)`` of solver.contact on Blender's BVHTree (mesh frame): the tree
    finds each point's nearest triangle; the closest point, outward normal and signed distance then
    come from the solver's angle-weighted pseudo-normals of that triangle's nearest feature (a face
    normal alone gives the wrong side near edges and vertices).  NaN rows where nothing is within
    reach (``max_distance`` one number or one per point)."""

    def __init__(self, vertices, faces, name="mesh"):
        from mathutils.bvhtree import BVHTree

        self.mesh = solver.contact.MeshQuery(vertices, faces, name, search=False)  # its pseudo-normals only
        self.tree = BVHTree.FromPolygons(np.asarray(vertices).tolist(), np.asarray(faces).tolist())

    def nearest(self, points, max_distance):
        p = np.asarray(points, float).reshape(-1, 3)
        closest = np.full_like(p, np.nan)
        normal = np.full_like(p, np.nan)
        dist = np.full(len(p), np.nan)
        reach = np.broadcast_to(np.asarray(max_distance, dtype=float), (len(p),))
        found, tris = [], []
        for i, (x, r) in enumerate(zip(p.tolist(), reach.tolist())):
            loc, _, index, _ = self.tree.find_nearest(x, r)
            if loc is not None:
                found.append(i)
                tris.append(index)
        if found:
            closest[found], normal[found], dist[found] = self.mesh.signed_nearest_on(p[found], tris)
        return closest, normal, dist


SHELL_THICKNESS = 0.001  # m: an open surface is simulated as a closed shell this thick around it


def _edges(F):
    """Undirected edges (E, 2) of faces (F, 3), their use counts, and each face edge's index (F*3,)."""
    e = np.sort(np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    uniq, inv, counts = np.unique(e, axis=0, return_inverse=True, return_counts=True)
    return uniq, counts, inv.ravel()


def _boundary_edges(F):
    """(a, b): the edges (E,) (E,) used by one face only, each as its face runs it (a -> b)."""
    directed = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)
    _, counts, inv = _edges(F)
    return directed[counts[inv] == 1].T


def _is_closed(F):
    """Whether every edge of the faces F (M, 3) is used by exactly two of them."""
    return bool(np.all(_edges(F)[1] == 2))


def _double_areas(V, F):
    """(M,) twice each triangle's area."""
    return np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)


def _signed_volume(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _vertex_normals(V, F):
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    vn = np.zeros_like(V)
    for k in range(3):
        np.add.at(vn, F[:, k], n)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)


def _shell(V, F, thickness):
    """A closed shell of ``thickness`` around the open surface (V, F): the surface offset by ±h/2 along
    its vertex normals, the lower copy flipped, walls along its boundary edges -> (V', F')."""
    n = _vertex_normals(V, F) * (thickness / 2)
    nv = len(V)
    a, b = _boundary_edges(F)
    walls = np.concatenate([np.stack([a, a + nv, b + nv], 1), np.stack([a, b + nv, b], 1)])
    return np.concatenate([V + n, V - n]), np.concatenate([F, F[:, ::-1] + nv, walls])


CAP_FRACTION = 0.10  # an open mesh whose holes' caps add at most this share of its area is closed (a cup
# 8 cm across and 10 cm tall: its mouth adds 17 %, so it stays open; Suzanne's eye sockets and eyes: 4.7 %)


def _cap_holes(V, F):
    """(V', F', number of holes, the caps' share of the surface area) with every boundary loop of
    (V, F) capped by a fan of triangles around the loop's centroid (wound against the loop's faces, so
    the orientation stays consistent); None when the boundary is not a set of simple loops (a vertex
    with other than one boundary edge leaving it, as its faces run them)."""
    a, b = _boundary_edges(F)
    if len(np.unique(a)) != len(a) or set(a.tolist()) != set(b.tolist()):
        return None
    after = dict(zip(a.tolist(), b.tolist()))
    loops, seen = [], set()
    for start in a.tolist():
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = after[v]
        if v != start:
            return None
        loops.append(loop)
    Vs, Fs = [V], [F]
    for loop in loops:
        c = len(V) + len(Vs) - 1
        Vs.append(V[loop].mean(axis=0, keepdims=True))
        Fs.append(np.array([(after[v], v, c) for v in loop]))
    V2, F2 = np.concatenate(Vs), np.concatenate(Fs)
    area = _double_areas(V2, F2)
    return V2, F2, len(loops), float(area[len(F) :].sum() / area.sum())


def clean_mesh(V, F, name, thickness=SHELL_THICKNESS):
    """A triangle mesh (V (N, 3), F (M, 3), metres) as the solver needs it (solver.contact.check_mesh)
    -> (V', F', issues naming ``name``): coincident vertices merged; zero-area, duplicate and flipped
    duplicate triangles dropped; unused (loose) vertices dropped; an open mesh whose holes are small
    (simple boundary loops whose caps add at most CAP_FRACTION to its area, e.g. Suzanne's eye sockets)
    closed by capping them (:func:`_cap_holes`); a closed mesh whose normals point inward flipped; any
    other open surface (a sheet, or a two-sided sheet made of a face and its flipped copy) made a closed
    shell ``thickness`` thick, so it is a contact surface from both sides."""
    V, F = np.asarray(V, float).reshape(-1, 3), np.asarray(F, np.int64).reshape(-1, 3)
    issues, fixed = [], []
    if len(V) == 0 or len(F) == 0:
        raise solver.IcapError(f"mesh {name!r}: has no faces")
    bad = np.flatnonzero(~np.isfinite(V).all(axis=1))
    if len(bad):
        raise solver.IcapError(
            f"mesh {name!r}: vertex {int(bad[0])}{f' and {len(bad) - 1} more' if len(bad) > 1 else ''} not finite "
            f"(NaN or inf) in the evaluated mesh (a modifier or a script wrote it)"
        )
    ext = max(float(np.ptp(V, axis=0).max()), 1e-12)
    _, first, inv = np.unique(
        np.round(V / (1e-7 * ext)).astype(np.int64), axis=0, return_index=True, return_inverse=True
    )
    if len(first) < len(V):
        fixed.append(f"{len(V) - len(first)} coincident vertices merged")
    V, F = V[first], inv.ravel()[F]
    flat = len(F) - len(_without_flat(V, F, ext))
    if flat:
        fixed.append(f"{flat} zero-area triangles dropped")
    F = _without_flat(V, F, ext)
    if len(F) == 0:
        raise solver.IcapError(f"mesh {name!r}: every triangle has zero area")
    _, keep = np.unique(np.sort(F, axis=1), axis=0, return_index=True)
    if len(keep) < len(F):
        fixed.append(f"{len(F) - len(keep)} duplicate (or flipped duplicate) triangles dropped")
    F = F[np.sort(keep)]
    used = np.unique(F)
    if len(used) < len(V):
        fixed.append(f"{len(V) - len(used)} loose vertices dropped")
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    V, F = V[used], remap[F]
    if fixed:
        issues.append(f"mesh {name!r} cleaned for the solver (not in your mesh): {', '.join(fixed)}")
    closed = _is_closed(F)
    if not closed:
        capped = _cap_holes(V, F)
        if capped is not None and capped[3] <= CAP_FRACTION and _is_closed(capped[1]):
            V, F, holes, share = capped
            closed = True
            issues.append(
                f"mesh {name!r} has {holes} small hole(s) (their caps add {100 * share:.1f} % to its area): "
                f"closed for the solver, a solid"
            )
    if closed:
        if _signed_volume(V, F) < 0:
            F = F[:, ::-1].copy()
            issues.append(f"mesh {name!r}: its normals point inward; flipped for the solver (recalculate them)")
        return V, _without_flat(V, F, ext), issues
    V, F = _shell(V, F, thickness)
    issues.append(f"mesh {name!r} is an open surface: simulated from both sides, as a {thickness * 1e3:g} mm shell")
    return V, _without_flat(V, F, ext), issues


def _without_flat(V, F, ext):
    """F without the zero-area triangles that capping a hole whose rim runs straight through its
    centroid, or a shell's walls along such a rim, make (they carry no surface)."""
    return F[_double_areas(V, F) > 1e-10 * ext**2]


SCALE_TOL = 1e-4  # relative: a scale that differs by less along the axes or over time is one scale


def similarity_faults(L):
    """(uneven, mirrored), bool arrays (...,), of linear parts L (..., 3, 3) of world matrices: scaled
    differently along its axes or sheared (beyond SCALE_TOL); a negative determinant (a mirror)."""
    s = np.linalg.norm(L, axis=-2)
    R = L / s[..., None, :]
    orthonormal = np.isclose(np.swapaxes(R, -1, -2) @ R, np.eye(3), atol=SCALE_TOL).all(axis=(-2, -1))
    uneven = (np.ptp(s, axis=-1) > SCALE_TOL * s.max(axis=-1)) | ~orthonormal
    return uneven, np.linalg.det(R) < 0


def scale_drift(W, W0):
    """(K,) how far world matrices W (K, 4, 4) depart from rigid motions of W0 (4, 4): the largest
    |column length − 1| of W_t · W0⁻¹ (0 while the object keeps its shape and size)."""
    rel = np.asarray(W, float)[:, :3, :3] @ np.linalg.inv(np.asarray(W0, float)[:3, :3])
    return np.abs(np.linalg.norm(rel, axis=1) - 1.0).max(axis=1)


def rigid_and_scale(M, what, mirrored_hint="un-mirror it (a positive scale)"):
    """(4, 4) world matrix -> (its rigid part (4, 4), its uniform scale); IcapError naming ``what`` when
    it is scaled differently along its axes (or sheared), or mirrored (a negative scale: the rigid
    part would not be a rotation; ``mirrored_hint`` says what to do): :func:`similarity_faults`."""
    M = np.asarray(M, float)
    s = np.linalg.norm(M[:3, :3], axis=0)
    R = M[:3, :3] / s
    uneven, mirrored = similarity_faults(M[:3, :3])
    if uneven:
        raise solver.IcapError(
            f"{what} is scaled non-uniformly in the world ({s.round(4).tolist()}, its parents' scale included): "
            f"make it uniform (Object > Apply > Scale, or even the scale of it and its parents)"
        )
    if mirrored:
        raise solver.IcapError(
            f"{what} is mirrored in the world (a negative scale, its parents' included): {mirrored_hint}"
        )
    out = M.copy()
    out[:3, :3] = R
    return out, float(s.mean())


def scaled_model(model, k):
    """The hand model ``k`` times as large (offsets' translations, proxy centres and radii)."""
    if k == 1.0:
        return model
    d = model.to_dict()
    off = np.array(d["offsets"], float)
    off[:, :3, 3] *= k
    d["offsets"] = off.tolist()
    for p in d["proxies"]:
        p["center"] = [c * k for c in p["center"]]
        p["radius"] *= k
    return solver.HandModel.from_dict(d)


_LEFT_HINT = "for a left hand bind a left rig (Use Armature as iCap Hand, Side Left) instead of mirroring a right one"


def solver_root(T_world_arm, unit, root_lab, what="the armature"):
    """The solver's root (T, 4, 4) (metres, rigid) and the hand's scale k: the capture's root poses
    ``root_lab`` (T, 4, 4), in the armature's space (the lab), carried into the world by T_world_arm
    ((4, 4), or (T, 4, 4) when the armature moves; Blender units) and ``unit`` (m per Blender unit):
    x_m = unit · T_world_arm · x_lab, i.e. root = [R·R_root, k·R·t_root + unit·a] with k = unit·s;
    IcapError naming ``what`` when it is scaled non-uniformly or mirrored at any sample, or when its
    scale changes over the take (the hand would change size: the solver's hand has one)."""
    root_lab = np.asarray(root_lab, float)
    A = np.broadcast_to(np.asarray(T_world_arm, float), (len(root_lab), 4, 4))
    bad = np.logical_or(*similarity_faults(A[:, :3, :3]))
    k = int(np.argmax(bad)) if bad.any() else 0
    rigid_and_scale(A[k], what if k == 0 else f"{what} (at capture sample {k})", _LEFT_HINT)  # its error, if any
    scales = np.linalg.norm(A[:, :3, :3], axis=1).mean(axis=1)  # (T,) uniform by now
    s = float(scales[0])
    if scale_drift(A, A[0]).max() > SCALE_TOL:
        lo, hi = int(np.argmin(scales)), int(np.argmax(scales))
        raise solver.IcapError(
            f"{what}: its world scale changes over the take ({scales[lo]:.4g} at capture sample {lo}, "
            f"{scales[hi]:.4g} at {hi}, its parents' included): Resimulate needs one scale (the hand would "
            f"change size); key its location and rotation only"
        )
    W = A.copy()
    W[:, :3, :3] /= s
    W[:, :3, 3] *= unit
    k = unit * s
    R = root_lab.copy()
    R[:, :3, 3] *= k
    return W @ R, k


def evaluated_vertices(obj, depsgraph):
    """(V, 3) the vertices of ``obj``'s evaluated surface (modifiers, shape keys; a curve or text as
    its mesh) in its own coordinates."""
    ev = obj.evaluated_get(depsgraph)
    mesh = ev.to_mesh()
    try:
        V = np.empty(len(mesh.vertices) * 3)
        mesh.vertices.foreach_get("co", V)
    finally:
        ev.to_mesh_clear()
    return V.reshape(-1, 3)


def mesh_body(obj, depsgraph, unit=1.0, world=None, dynamic=None, name=None):
    """A solver Body from a Blender mesh object, in the world (metres: Blender units × ``unit``): its
    evaluated mesh triangulated and cleaned (:func:`clean_mesh`; never in the user's mesh), at identity
    pose; ``world`` replaces its evaluated world matrix.  Rigid Body settings give dynamic / mass /
    friction (``dynamic`` overrides).  -> (Body, issues)."""
    ev = obj.evaluated_get(depsgraph)
    mesh = ev.to_mesh()
    try:
        mesh.calc_loop_triangles()
        V = np.empty(len(mesh.vertices) * 3)
        mesh.vertices.foreach_get("co", V)
        F = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
        mesh.loop_triangles.foreach_get("vertices", F)
        M = array(ev.matrix_world) if world is None else np.asarray(world, float)
    finally:
        ev.to_mesh_clear()
    V = (V.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]) * unit
    F = F.reshape(-1, 3)
    if np.linalg.det(M[:3, :3]) < 0:  # a mirrored object: its triangles' winding turns with it
        F = F[:, ::-1]
    V, F, issues = clean_mesh(V, F, obj.name)
    rb = obj.rigid_body
    if dynamic is None:
        dynamic = rb is not None and rb.type == "ACTIVE" and rb.enabled
    body = solver.Body(
        V,
        F,
        dynamic=dynamic,
        mass=rb.mass if dynamic and rb is not None else None,
        friction=rb.friction if rb is not None else None,
        name=name or obj.name,
        query=BVHQuery(V, F, f"mesh {obj.name!r}"),
    )
    return body, issues


def body_worlds(M0, poses, unit):
    """World matrices (T, 4, 4) (Blender units) of an object at world matrix M0 (4, 4) when its solver
    body (identity pose at the start, metres) moves by ``poses`` (T, 4, 4): x' = P(t)·x in metres."""
    P = np.array(poses, float)
    P[:, :3, 3] /= unit
    return P @ np.asarray(M0, float)


def decompose(M):
    """Matrices (T, 4, 4) -> locations (T, 3), quaternions (T, 4) (w, x, y, z), scales (T, 3)."""
    M = np.asarray(M, float)
    s = np.linalg.norm(M[:, :3, :3], axis=1)
    return M[:, :3, 3].copy(), solver.spatial.quaternion_from_matrix(M[:, :3, :3] / s[:, None, :]), s


def bone_map(obj, model):
    """{model bone: pose bone name}: each model bone found on the armature by its stored hinge names
    (``icap_dofs``), so renamed bones still work; a bone without the metadata keeps its name.  IcapError
    naming the missing bones (before anything is written)."""
    by_dofs = {}
    for pb in obj.pose.bones:
        for d in pb.get("icap_dofs", []):
            by_dofs[str(d)] = pb.name
    out, missing = {}, []
    for bone, js in bone_groups(model):
        name = by_dofs.get(model.names[js[0]], bone if bone in obj.pose.bones and not by_dofs else None)
        if name is None and bone in obj.pose.bones and "icap_dofs" not in obj.pose.bones[bone]:
            name = bone
        if name is None:
            missing.append(bone)
        out[bone] = name
    if missing:
        raise solver.IcapError(
            f"armature {obj.name!r} has no bone carrying the hinges of {', '.join(map(repr, missing))} "
            f"(deleted, or its icap_dofs property removed)"
        )
    return out


# ---------------------------------------------------------------------- a character rig's rest bones


def rest_bones(obj, bone_map):
    """solver.rig_model.BoneRest of the armature ``obj`` for ``bone_map`` {canonical bone: rig bone}:
    each bone's rest matrix in armature space (``Bone.matrix_local``) as a link frame ``M · T_FIXᵀ``
    (x along the bone), its length, its own X, Y, Z axes (for the roll)."""
    frames, lengths, axes = {}, {}, {}
    for canon, name in bone_map.items():
        b = obj.data.bones[name]
        M = array(b.matrix_local)
        frames[canon] = M @ T_FIX.T
        lengths[canon] = float(b.length)
        axes[canon] = M[:3, :3].copy()
    return solver.rig_model.BoneRest(frames, lengths, axes)


def skin_points(mesh_obj, arm_obj, group):
    """(k, 3) rest positions (armature space) of the vertices of ``mesh_obj`` weighted ≥ 0.5 to the
    vertex group ``group``, or None when the mesh has no such group."""
    vg = mesh_obj.vertex_groups.get(group)
    if vg is None:
        return None
    idx = vg.index
    co = [v.co for v in mesh_obj.data.vertices if any(g.group == idx and g.weight >= 0.5 for g in v.groups)]
    if not co:
        return np.empty((0, 3))
    M = np.linalg.solve(array(arm_obj.matrix_world), array(mesh_obj.matrix_world))
    P = np.array(co, float)
    return P @ M[:3, :3].T + M[:3, 3]


def root_on_object(obj, model, bones=None):
    """True when the hand's root bone has a parent bone (a character's hand on its forearm: Blender
    ignores a connected bone's location, and a parent posed by constraints moves it): the captured
    root motion is then keyed on the armature object (:func:`icap_addon.bake.write_pose`) and the
    solver takes it from the object's evaluated world."""
    groups = bone_groups(model)
    parents = bone_parents(model, groups)
    for bone, _ in groups:
        if parents[bone] is None:
            name = bones[bone] if bones else bone
            b = obj.data.bones.get(name)
            if b is not None and b.parent is not None:
                return True
    return False


PLACEMENT_PROP = "icap_placement"


def placement(obj):
    """The armature's matrix_basis (4, 4) as the user placed it: stored on the first import that keys
    the root motion on the object (later imports reuse it), else the current one."""
    if PLACEMENT_PROP in obj:
        return np.array(obj[PLACEMENT_PROP], float).reshape(4, 4)
    M = array(obj.matrix_basis)
    obj[PLACEMENT_PROP] = M.ravel().tolist()
    return M


# ---------------------------------------------------------------------- animation already on the rig


def animated_values(id_block, data_path, frames, index=0):
    """(K,) the value of an animatable property at scene ``frames`` (K,) (fractional allowed): its
    F-curve in the ID's assigned action (slotted, Blender 5.0) evaluated there, or the property's current
    value held when it is not animated.  ``data_path`` e.g. ``"icap.firmness"`` on a scene."""
    frames = np.asarray(frames, float)
    ad = id_block.animation_data
    action = ad.action if ad is not None else None
    slot = ad.action_slot if ad is not None else None
    if action is not None and slot is not None:
        for layer in action.layers:
            for strip in layer.strips:
                bag = strip.channelbag(slot)
                fc = bag.fcurves.find(data_path, index=index) if bag is not None else None
                if fc is not None and len(fc.keyframe_points):
                    return np.array([fc.evaluate(float(f)) for f in frames])
    return np.full(len(frames), float(id_block.path_resolve(data_path)))


def pose_to_angles(model, groups, bases, rests):
    """Joint angles and root from pose-bone transforms (the inverse of :func:`bone_quaternions` and of
    ``bake.write_pose``'s root): bases {bone: (T, 4, 4) matrix_basis}, rests {bone: (4, 4) matrix_local}.

    Each bone's rotation in link axes, ``R = R_FIX · R_basis · R_FIXᵀ``, is decomposed onto its hinge axes
    (``R ≈ Π Rot(a_j, θ_j)``, least squares, as :mod:`solver.glove`); the root bone's whole basis B gives
    ``T_lab_root = rest · B · Rh⁻¹ · rest⁻¹`` with Rh its hinge rotation (bone axes), so a turn off the
    wrist hinges (and any location) is root motion.  -> theta (T, n), root (T, 4, 4) in armature space,
    residual {bone: max rad off its hinges (non-root bones; dropped)}."""

    parents = bone_parents(model, groups)
    T = len(next(iter(bases.values())))
    theta, root, residual = np.zeros((T, model.n)), np.tile(np.eye(4), (T, 1, 1)), {}
    for b, js in groups:
        B = np.asarray(bases[b], float)
        R = R_FIX @ B[:, :3, :3] @ R_FIX.T
        th, res = solver.glove.decompose_on_hinges(R, np.array([model.axes[j] for j in js]))
        theta[:, js] = th
        if parents[b] is None:
            Rh = np.tile(np.eye(4), (T, 1, 1))
            Rh[:, :3, :3] = R_FIX.T @ _hinges(model, js, th) @ R_FIX
            rest = np.asarray(rests[b], float)
            root = rest @ B @ np.linalg.inv(Rh) @ np.linalg.inv(rest)
        else:
            residual[b] = float(res.max()) if len(res) else 0.0
    return theta, root, residual


def _hinges(model, js, th):
    R = np.broadcast_to(np.eye(3), (len(th), 3, 3))
    for k, j in enumerate(js):
        R = R @ solver.rotation_about_axis(model.axes[j], th[:, k])
    return R
