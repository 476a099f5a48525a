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
    compliance used (NaN as NAN_STORED) and the reasons."""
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

    def __init__(self, vertices, faces):
        from mathutils.bvhtree import BVHTree

        self.mesh = solver.contact.MeshQuery(vertices, faces, search=False)  # its pseudo-normals only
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


def mesh_body(obj, depsgraph):
    """A solver Body from a Blender mesh object: its evaluated mesh triangulated, in its own frame at
    its world pose (scale baked into the vertices); Rigid Body settings give dynamic / mass / friction."""
    ev = obj.evaluated_get(depsgraph)
    mesh = ev.to_mesh()
    try:
        mesh.calc_loop_triangles()
        V = np.empty(len(mesh.vertices) * 3)
        mesh.vertices.foreach_get("co", V)
        F = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
        mesh.loop_triangles.foreach_get("vertices", F)
    finally:
        ev.to_mesh_clear()
    M = array(obj.matrix_world)
    scale = np.linalg.norm(M[:3, :3], axis=0)
    pose = M.copy()
    pose[:3, :3] = M[:3, :3] / scale
    V = V.reshape(-1, 3) * scale
    F = F.reshape(-1, 3)
    rb = obj.rigid_body
    dynamic = rb is not None and rb.type == "ACTIVE" and rb.enabled
    friction = rb.friction if rb is not None else None
    return solver.Body(
        V,
        F,
        pose=pose,
        dynamic=dynamic,
        mass=rb.mass if dynamic else None,
        friction=friction,
        name=obj.name,
        query=BVHQuery(V, F),
    )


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
