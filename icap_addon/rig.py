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
    (or, without ``proxy_meshes``, sphere empties) show the collision proxies.  The armature space is
    the model's (metres): the object is scaled 1 / unit scale.  Returns the object."""
    groups = convert.bone_groups(model)
    parents = convert.bone_parents(model, groups)
    rest, length = convert.bone_rest(model, groups)
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    context.collection.objects.link(obj)
    obj[HAND_PROP] = json.dumps(model.to_dict())
    ownership.hand_id(obj)
    u = float(context.scene.unit_settings.scale_length) or 1.0
    obj.scale = (1.0 / u,) * 3  # the model is in metres: life size in a scene of any unit scale
    prev_active = context.view_layer.objects.active
    context.view_layer.objects.active = obj
    try:
        bpy.ops.object.mode_set(mode="EDIT")
    except RuntimeError as e:  # Blender refuses edit mode in this context
        raise convert.solver.IcapError(f"cannot edit the new armature {obj.name!r}: {e}") from None
    try:
        for bone, _ in groups:
            eb = data.edit_bones.new(bone)
            eb.head = (0.0, 0.0, 0.0)
            eb.tail = (0.0, length[bone], 0.0)
            eb.matrix = convert.matrix(rest[bone])
            if parents[bone] is not None:
                eb.parent = data.edit_bones[parents[bone]]
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    radii = {}
    for s in model.proxies:
        radii.setdefault(s.link, []).append(s.radius)
    for bone, js in groups:
        pb = obj.pose.bones[bone]
        pb.rotation_mode = "QUATERNION"
        pb[DOFS_PROP] = [model.names[j] for j in js]
        # the hinge axes in the bone's own coordinates (x, y, z per hinge) and the proxy radii
        pb[AXES_PROP] = [float(v) for j in js for v in convert.R_FIX.T @ model.axes[j]]
        pb[RADII_PROP] = [float(r) for r in radii.get(js[-1], [])]
    if proxies:
        owner = {js[-1]: b for b, js in groups}
        frames = convert.solver.forward_kinematics(model, np.zeros(model.n))
        context.view_layer.update()
        sphere = _unit_sphere() if proxy_meshes else None
        for k, s in enumerate(model.proxies):
            e = ownership.own(bpy.data.objects.new(f"{name} proxy {k:02d}", sphere), obj, "proxy")
            e["icap_proxy"] = k  # its index in the model's proxies (the overlay, the forces)
            if sphere is None:
                e.empty_display_type = "SPHERE"
                e.empty_display_size = s.radius
            context.collection.objects.link(e)
            e.parent = obj
            e.parent_type = "BONE"
            e.parent_bone = owner[s.link]
            T = frames[s.link].copy()
            T[:3, 3] = convert.solver.transform_points(frames[s.link], s.center)
            if sphere is not None:
                T[:3, :3] *= s.radius
            e.matrix_world = obj.matrix_world @ convert.matrix(T)
            e.hide_select = True
    context.view_layer.objects.active = prev_active if prev_active is not None else obj
    return obj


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
