"""Build a hand armature from a solver HandModel (the Blender side of ``icap.add_hand``)."""

from __future__ import annotations

import json

import bpy
import numpy as np

from . import convert, ownership

HAND_PROP = "icap_hand"  # on the armature object: the HandModel as JSON
DOFS_PROP = "icap_dofs"  # on each pose bone: the solver joints (hinges) it carries
AXES_PROP = "icap_axes"  # ... their hinge axes in bone coordinates, 3 numbers a hinge
RADII_PROP = "icap_proxy_radii"  # ... the radii of its collision spheres (m)


def _unit_sphere():
    import bmesh

    me = bpy.data.meshes.new("iCap proxy sphere")
    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=24, v_segments=12, radius=1.0)
    bm.to_mesh(me)
    bm.free()
    for p in me.polygons:
        p.use_smooth = True
    return me


def build_hand(context, model, name="iCap Hand", proxies=True, proxy_meshes=True):
    """A new armature object (linked to the active collection) with one bone per hinge group, the
    model stored as JSON on the object and its hinge names on each pose bone; renderable sphere meshes
    and a skinned hand surface (:func:`hand_surface`), or, without ``proxy_meshes``, sphere empties,
    show the collision proxies.  The armature space is
    the model's (metres): the object is scaled 1 / unit scale.  Returns the object."""
    groups = convert.bone_groups(model)
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    context.collection.objects.link(obj)
    obj[HAND_PROP] = json.dumps(model.to_dict())
    ownership.hand_id(obj)
    u = float(context.scene.unit_settings.scale_length) or 1.0
    obj.scale = (1.0 / u,) * 3  # the model is in metres: life size in a scene of any unit scale
    prev_active = context.view_layer.objects.active
    _edit_bones(context, obj, model)
    for bone, js in groups:
        pb = obj.pose.bones[bone]
        pb.rotation_mode = "QUATERNION"
        pb[DOFS_PROP] = [model.names[j] for j in js]
        # the hinge axes in the bone's own coordinates (x, y, z per hinge)
        pb[AXES_PROP] = [float(v) for j in js for v in convert.R_FIX.T @ model.axes[j]]
    _bone_radii(obj, model, {b: b for b, _ in groups})
    if proxies:
        owner = {js[-1]: b for b, js in groups}
        sphere = _unit_sphere() if proxy_meshes else None
        for k, s in enumerate(model.proxies):
            e = ownership.own(bpy.data.objects.new(f"{name} proxy {k:02d}", sphere), obj, "proxy")
            e["icap_proxy"] = k  # its index in the model's proxies (the overlay, the forces)
            if sphere is None:
                e.empty_display_type = "SPHERE"
            context.collection.objects.link(e)
            e.parent = obj
            e.parent_type = "BONE"
            e.parent_bone = owner[s.link]
            e.hide_select = True
        _place_proxies(obj, model, {b: b for b, _ in groups})
        if proxy_meshes:
            hand_surface(context, obj, model, name)
    context.view_layer.objects.active = prev_active if prev_active is not None else obj
    return obj


def _edit_bones(context, obj, model, bones=None):
    """The armature's edit bones at the model's rest (:func:`convert.bone_rest`): made new and parented
    (``bones`` None), or the existing ones (``bones``: {model bone: armature bone}) re-placed and
    re-lengthened.  IcapError naming the armature when Blender refuses Edit Mode (nothing changed)."""
    groups = convert.bone_groups(model)
    parents = convert.bone_parents(model, groups)
    rest, length = convert.bone_rest(model, groups)
    data = obj.data
    prev_active = context.view_layer.objects.active
    context.view_layer.objects.active = obj
    try:
        bpy.ops.object.mode_set(mode="EDIT")
    except RuntimeError as e:  # Blender refuses edit mode in this context (hidden, linked, ...)
        context.view_layer.objects.active = prev_active
        raise convert.solver.IcapError(f"cannot edit the armature {obj.name!r}: {e}") from None
    try:
        for bone, _ in groups:
            eb = data.edit_bones.new(bone) if bones is None else data.edit_bones[bones[bone]]
            eb.head = (0.0, 0.0, 0.0)
            eb.tail = (0.0, length[bone], 0.0)
            eb.roll = 0.0
            eb.matrix = convert.matrix(rest[bone])
            if bones is None and parents[bone] is not None:
                eb.parent = data.edit_bones[parents[bone]]
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        context.view_layer.objects.active = prev_active


def _bone_radii(obj, model, bones):
    """Each pose bone's :data:`RADII_PROP`: the radii of its link's collision spheres (m)."""
    radii = {}
    for s in model.proxies:
        radii.setdefault(s.link, []).append(s.radius)
    for bone, js in convert.bone_groups(model):
        obj.pose.bones[bones[bone]][RADII_PROP] = [float(r) for r in radii.get(js[-1], [])]


def _place_proxies(obj, model, bones):
    """Each proxy object of the hand (``icap_proxy`` k) at its sphere: parented to its link's bone, so
    its local matrix is the sphere's rest pose in armature space seen from the bone's tail,
    ``(B_rest · Ty(L))⁻¹ · P_rest`` (parent inverse identity; B_rest the bone's ``matrix_local``, L its
    length), scaled by the radius for a unit-sphere mesh, its display size the radius for an empty: the
    same at any pose of the armature."""
    frames = convert.solver.forward_kinematics(model, np.zeros(model.n))
    owner = {js[-1]: bones[b] for b, js in convert.bone_groups(model)}
    for e in ownership.owned(obj, bpy.data.objects, "proxy"):
        k = e.get("icap_proxy")
        if k is None or not 0 <= int(k) < len(model.proxies):
            continue
        s = model.proxies[int(k)]
        P = frames[s.link].copy()
        P[:3, 3] = convert.solver.transform_points(frames[s.link], s.center)
        if e.type == "EMPTY":
            e.empty_display_size = s.radius
        else:
            P[:3, :3] *= s.radius
        b = obj.data.bones[owner[s.link]]
        tail = convert.array(b.matrix_local)
        tail[:3, 3] += tail[:3, 1] * b.length
        e.parent_bone = owner[s.link]
        e.matrix_parent_inverse.identity()
        e.matrix_basis = convert.matrix(np.linalg.solve(tail, P))


def refit_hand(context, obj, model, bones):
    """The add-on's hand ``obj`` re-made to ``model`` (same joints, other lengths: a fitted subject's
    hand): its bones re-placed and re-lengthened at the model's rest, the stored HandModel replaced, its
    proxies moved and resized, its skin (role "skin") re-made inside them; bone names, rolls of pose,
    animation and everything else kept.  bones: {model bone: armature bone} (:func:`convert.bone_map`).
    IcapError, with nothing changed, when the armature cannot be edited or its joints are not the
    model's."""
    old = json.loads(obj[HAND_PROP])
    if list(old["names"]) != list(model.names):
        raise convert.solver.IcapError(f"armature {obj.name!r}: its joints are not those of the fitted hand")
    _edit_bones(context, obj, model, bones)
    obj[HAND_PROP] = json.dumps(model.to_dict())
    _bone_radii(obj, model, bones)
    _place_proxies(obj, model, bones)
    for skin in ownership.owned(obj, bpy.data.objects, "skin"):
        if skin.type == "MESH":
            _reskin(skin, model, bones)


SKIN_SHRINK = 0.97  # the surface sits this fraction inside the proxies' union: contact keeps it out


def _sphere_verts(center, radius, seg=16, rings=8):
    """UV sphere vertices (K, 3) and quad/tri faces (index lists) about ``center``."""
    th = np.linspace(0, np.pi, rings + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, seg, endpoint=False)
    ring = np.stack(
        [np.outer(np.sin(th), np.cos(ph)), np.outer(np.sin(th), np.sin(ph)), np.outer(np.cos(th), 1 + 0 * ph)], -1
    )
    v = np.vstack([[0, 0, 1], ring.reshape(-1, 3), [0, 0, -1]]) * radius + center
    idx = lambda i, j: 1 + i * seg + j % seg  # noqa: E731
    faces = [[0, idx(0, j + 1), idx(0, j)] for j in range(seg)]
    faces += [
        [idx(i, j), idx(i, j + 1), idx(i + 1, j + 1), idx(i + 1, j)] for i in range(rings - 2) for j in range(seg)
    ]
    last = len(v) - 1
    faces += [[last, idx(rings - 2, j), idx(rings - 2, j + 1)] for j in range(seg)]
    return v, faces


def _tube_verts(a, b, radius, seg=16, rings=4):
    """An open cylinder from ``a`` to ``b`` (vertices (K, 3), faces, the parameter t (K,) along it)."""
    axis = (b - a) / np.linalg.norm(b - a)
    u = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    ph = np.linspace(0, 2 * np.pi, seg, endpoint=False)
    t = np.repeat(np.linspace(0, 1, rings + 1), seg)
    circle = np.tile(radius * (np.outer(np.cos(ph), u) + np.outer(np.sin(ph), w)), (rings + 1, 1))
    v = a + t[:, None] * (b - a) + circle
    faces = [
        [i * seg + j, i * seg + (j + 1) % seg, (i + 1) * seg + (j + 1) % seg, (i + 1) * seg + j]
        for i in range(rings)
        for j in range(seg)
    ]
    return v, faces, t


def _waist(ra, rb, d):
    """The radius of the circle where two overlapping spheres (radii ra, rb, centres d apart) meet."""
    x = (d * d + ra * ra - rb * rb) / (2 * d)
    return float(np.sqrt(max(ra * ra - x * x, 0.0)))


def _surface(model):
    """The hand surface's geometry in armature space at rest: vertices (V, 3), faces, and per vertex
    its weights {model bone: w} (see :func:`hand_surface`)."""
    owner = {js[-1]: b for b, js in convert.bone_groups(model)}
    F = convert.solver.forward_kinematics(model, np.zeros(model.n))
    P = np.array([convert.solver.transform_points(F[s.link], s.center) for s in model.proxies])
    R = np.array([s.radius for s in model.proxies])
    verts, faces, weights = [], [], []  # weights: per vertex {bone: w}
    for k, s in enumerate(model.proxies):
        v, f = _sphere_verts(P[k], SKIN_SHRINK * R[k])
        faces += [[len(verts) + i for i in q] for q in f]
        verts += list(v)
        weights += [{owner[s.link]: 1.0}] * len(v)
    for a, sa in enumerate(model.proxies):
        for b, sb in enumerate(model.proxies[a + 1 :], a + 1):
            d = float(np.linalg.norm(P[a] - P[b]))
            near = sa.link == sb.link or model.parents[sb.link] == sa.link or model.parents[sa.link] == sb.link
            if not (near and 0 < d < R[a] + R[b]):
                continue
            v, f, t = _tube_verts(P[a], P[b], SKIN_SHRINK * _waist(R[a], R[b], d))
            faces += [[len(verts) + i for i in q] for q in f]
            verts += list(v)
            ba, bb = owner[sa.link], owner[sb.link]
            weights += [{ba: 1.0} if ba == bb else {ba: 1 - x, bb: x} for x in t]
    return verts, faces, weights


def _surface_mesh(model, mesh_name):
    verts, faces, weights = _surface(model)
    me = bpy.data.meshes.new(mesh_name)
    me.from_pydata([tuple(map(float, v)) for v in verts], [], faces)
    me.shade_smooth()
    return me, weights


def _weigh(skin, weights, bones):
    """The skin's vertex groups (one per bone, armature bone names) filled with ``weights``."""
    for bone in dict.fromkeys(b for wd in weights for b in wd):
        if bones[bone] not in skin.vertex_groups:
            skin.vertex_groups.new(name=bones[bone])
    for i, wd in enumerate(weights):
        for bone, wt in wd.items():
            if wt > 0:
                skin.vertex_groups[bones[bone]].add([i], float(wt), "REPLACE")


def hand_surface(context, obj, model, name):
    """A renderable skin for the add-on's own hand: a sphere inside each collision proxy and a tube
    through the waist of every pair of overlapping proxies on one link or on a parent and child link,
    all :data:`SKIN_SHRINK` inside the proxies' union (so a resimulation that keeps the proxies out of a
    prop keeps this skin out too), shaded smooth, in armature space, weighted to the proxies' bones
    (a tube between two bones blends linearly along itself) and deformed by an Armature modifier.
    Owned by the hand (role "skin"; Clear keeps it).  Returns the mesh object."""
    me, weights = _surface_mesh(model, f"{name} skin")
    skin = ownership.own(bpy.data.objects.new(f"{name} skin", me), obj, "skin")
    context.collection.objects.link(skin)
    skin.parent = obj
    for bone, _ in convert.bone_groups(model):
        skin.vertex_groups.new(name=bone)
    _weigh(skin, weights, {b: b for b, _ in convert.bone_groups(model)})
    skin.modifiers.new("Armature", "ARMATURE").object = obj
    return skin


def _reskin(skin, model, bones):
    """The hand's skin object given a new surface for ``model`` (its materials, modifiers and vertex
    group names kept; the old mesh removed when nothing else uses it)."""
    old = skin.data
    me, weights = _surface_mesh(model, old.name)
    for m in old.materials:
        me.materials.append(m)
    skin.data = me
    if old.users == 0:
        bpy.data.meshes.remove(old)
    _weigh(skin, weights, bones)


def armature_active(cls, context):
    """An operator's poll: Object Mode and an armature active, else False with a message saying so."""
    o = context.active_object
    if context.mode != "OBJECT":
        cls.poll_message_set("Switch to Object Mode")
        return False
    if o is None or o.type != "ARMATURE":
        cls.poll_message_set("Make an armature active (Add iCap Hand, or bind your rig)")
        return False
    return True


def hand_model(obj):
    """The solver HandModel stored on an armature built by :func:`build_hand`; IcapError if there is none."""
    if obj is None or obj.type != "ARMATURE" or HAND_PROP not in obj:
        raise convert.solver.IcapError(
            f"{getattr(obj, 'name', 'nothing')!r} is not an iCap hand armature (no '{HAND_PROP}' "
            f"property: build one with Add Hand)"
        )
    model = convert.solver.HandModel.from_dict(json.loads(obj[HAND_PROP]), source=f"armature {obj.name!r}")
    if "icap_binding" in obj:  # a character rig bound by icap.bind_armature: its bone map and frames
        from .bind import attach

        attach(model, obj)
    return model
