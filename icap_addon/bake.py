"""Bulk keyframe writing (Blender 5.0 slotted actions): solver arrays -> F-curves via foreach_set.

Keys are written in one call per F-curve (``keyframe_points.add`` + ``foreach_set("co")``), never by
``keyframe_insert``; a new action is made each time, so an existing animation is never overwritten.
"""

from __future__ import annotations

import bpy
import numpy as np

from . import convert
from . import timing as _timing

LINEAR = 1  # index of 'LINEAR' in Keyframe.interpolation


def _write_curve(action, obj, path, index, group, frames, values):
    fc = action.fcurve_ensure_for_datablock(obj, path, index=index, group_name=group)
    fc.keyframe_points.clear()
    fc.keyframe_points.add(len(frames))
    co = np.empty(2 * len(frames), dtype=np.float32)
    co[0::2], co[1::2] = frames, values
    fc.keyframe_points.foreach_set("co", co)
    # linear keys, one per frame, already in order: their handles are never used, so no update()
    fc.keyframe_points.foreach_set("interpolation", np.full(len(frames), LINEAR, dtype=np.int8))
    return fc


def _fcurves(action):
    """{(data_path, array_index): F-curve} of every channelbag of ``action`` (slotted, Blender 5.0)."""
    curves = {}
    for layer in action.layers:
        for strip in layer.strips:
            for slot in action.slots:
                bag = strip.channelbag(slot)
                if bag is not None:
                    curves.update({(fc.data_path, fc.array_index): fc for fc in bag.fcurves})
    return curves


def _keys(fc):
    """(frames (K,), values (K,)) of an F-curve's keyframe points."""
    co = np.empty(2 * len(fc.keyframe_points))
    fc.keyframe_points.foreach_get("co", co)
    return co[0::2], co[1::2]


def keep_outside(action, source, obj, lo, hi):
    """Every F-curve of ``action`` (on ``obj``) that ``source`` animates too gets ``source``'s keys at
    the frames outside [lo, hi] beside its own inside: a resimulated range with the capture's motion
    before and after it, instead of the range's end poses held."""
    theirs = _fcurves(source)
    for key, fc in _fcurves(action).items():
        if key not in theirs:
            continue
        f, v = _keys(theirs[key])
        out = (f < lo - 1e-6) | (f > hi + 1e-6)
        if not out.any():
            continue
        g, w = _keys(fc)
        inside = (g >= lo - 1e-6) & (g <= hi + 1e-6)
        frames, values = np.r_[f[out], g[inside]], np.r_[v[out], w[inside]]
        order = np.argsort(frames, kind="stable")
        group = fc.group.name if fc.group is not None else ""  # group_name takes no None
        _write_curve(action, obj, key[0], key[1], group, frames[order], values[order])


def new_action(obj, name):
    """A new action assigned to ``obj`` (its previous action is left as it was, unassigned; every
    action keeps a fake user so that an unassigned one survives saving)."""
    if obj.animation_data is not None and obj.animation_data.action is not None:
        obj.animation_data.action.use_fake_user = True
    action = bpy.data.actions.new(name)
    action.use_fake_user = True
    if obj.animation_data is None:
        obj.animation_data_create()
    obj.animation_data.action = action
    return action


def _frames(n, frame_start, frames):
    return frame_start + np.arange(n, dtype=np.float64) if frames is None else np.asarray(frames, np.float64)


def write_pose(
    action,
    obj,
    model,
    theta,
    frame_start=1,
    frames=None,
    root=None,
    bones=None,
    placement=None,
    parent_motion=None,
    key_root=True,
):
    """Rotation keys of every bone for joint angles theta (T, n), at ``frames`` (T,) (default one a frame
    from frame_start).  root (T, 4, 4): the hand's root poses in the armature's space (the capture's
    lab), keyed on the root bones (location and rotation), so the object stays where the user put it:
    a root bone's pose matrix rest·B = root·rest·R_hinges, i.e. B = rest⁻¹·root·rest·R_hinges.
    A root bone with a parent bone (a character's hand on its forearm: Blender ignores a connected
    bone's location, and a parent posed by constraints moves it) cannot carry that: with ``placement``
    (the object's matrix_basis before iCap keyed it, :func:`convert.root_on_object`) the object does,
    matrix_basis(t) = placement·root(t)·Q(t)⁻¹ with ``parent_motion`` Q (T, 4, 4) what the parents do
    to the bone (:func:`icap_addon.wrist.parent_motion`; identity when None), and the bone keeps
    B = R_hinges: the world pose placement·root·rest·R_hinges whatever the arm does.
    key_root False: the root bone is not keyed at all (the rig's own animation drives the wrist).
    bones: {model bone: pose bone name} (:func:`convert.bone_map`; default the model's names)."""
    groups = convert.bone_groups(model)
    parents = convert.bone_parents(model, groups)
    frames = _frames(len(theta), frame_start, frames)
    for bone, q in convert.bone_quaternions(model, groups, theta).items():
        if parents[bone] is None and not key_root:
            continue
        name = bones[bone] if bones else bone
        path = f'pose.bones["{name}"]'
        obj.pose.bones[name].rotation_mode = "QUATERNION"
        if root is not None and parents[bone] is None and placement is not None:
            M = np.asarray(placement, float) @ np.asarray(root)
            if parent_motion is not None:
                M = M @ np.linalg.inv(parent_motion)
            write_object_motion(action, obj, M, frames=frames)
        elif root is not None and parents[bone] is None:
            rest = convert.array(obj.data.bones[name].matrix_local)
            Rh = np.tile(np.eye(4), (len(q), 1, 1))
            Rh[:, :3, :3] = convert.solver.spatial.matrix_from_quaternion(q)
            loc, q, _ = convert.decompose(np.linalg.inv(rest) @ np.asarray(root) @ rest @ Rh)
            for i in range(3):
                _write_curve(action, obj, path + ".location", i, name, frames, loc[:, i])
        for i in range(4):
            _write_curve(action, obj, path + ".rotation_quaternion", i, name, frames, q[:, i])


def _hinge_curves(model, prop, bones=None):
    """Where each hinge's value of a per-hinge bone property ``prop`` is animated: (bone, the bone's
    joints, joint, F-curve data path, array index), one per joint (an array property, indexed by
    hinge, when the bone has several)."""
    for bone, js in convert.bone_groups(model):
        name = bones[bone] if bones else bone
        for k, j in enumerate(js):
            yield name, js, j, f'pose.bones["{name}"]["{prop}"]', k if len(js) > 1 else 0


def write_bone_property(action, obj, model, prop, values, frame_start=1, frames=None, bones=None):
    """An animated ID property ``prop`` on each pose bone: one value per hinge of the bone (an array
    when it has several), keyed at ``frames`` (T,) (default every frame from frame_start) from values
    (T, n).  bones: as in :func:`write_pose`."""
    frames = _frames(len(values), frame_start, frames)
    for bone, js, j, path, index in _hinge_curves(model, prop, bones):
        if index == 0:  # the property itself, at the first frame's value
            v0 = np.asarray(values[0], np.float32).astype(float)  # as the float32 keys evaluate
            obj.pose.bones[bone][prop] = [float(v0[i]) for i in js] if len(js) > 1 else float(v0[j])
        _write_curve(action, obj, path, index, bone, frames, values[:, j])


def write_object_motion(action, obj, T_world, frame_start=1, scale=None, frames=None):
    """Location and rotation keys of an object for poses T_world (T, 4, 4) of its matrix_basis (its
    world poses when it has no parent), at ``frames`` (default one a frame from frame_start)."""
    T_world = np.asarray(T_world, float)
    frames = _frames(len(T_world), frame_start, frames)
    obj.rotation_mode = "QUATERNION"
    R = T_world[:, :3, :3] / np.linalg.norm(T_world[:, :3, :3], axis=1, keepdims=True)  # scale left out
    q = convert.solver.spatial.quaternion_from_matrix(R)
    for i in range(3):
        _write_curve(action, obj, "location", i, "Object Transforms", frames, T_world[:, i, 3])
    for i in range(4):
        _write_curve(action, obj, "rotation_quaternion", i, "Object Transforms", frames, q[:, i])
    if scale is not None:
        obj.scale = tuple(float(s) for s in scale)


def refresh(obj):
    """Make the dependency graph see F-curves added to an action already assigned (new animated
    properties are only picked up when the action is assigned again)."""
    action = obj.animation_data.action
    slot = obj.animation_data.action_slot
    obj.animation_data.action = None
    obj.animation_data.action = action
    if slot is not None:
        obj.animation_data.action_slot = slot


def marker_empties(context, capture, timing, action_prefix, parent=None, every_sample=False, on_made=None):
    """One small empty per marker (child of ``parent``: the lab is the armature's space), its location
    keyed on the scene frames of ``timing`` (:class:`timing.Timing`); a gap takes the place where the
    marker is next seen (after its last sighting, that last place).  on_made(empty, action): e.g. to
    mark them owned."""
    frames = timing.key_frames(capture.times, every_sample)
    at = timing.times(frames)
    made = []
    for k, name in enumerate(capture.marker_names):
        x = capture.markers[:, k].copy()
        seen = np.all(np.isfinite(x), axis=1)
        if not seen.any():
            continue
        idx = np.flatnonzero(seen)
        fill = idx[np.clip(np.searchsorted(idx, np.arange(len(x))), 0, len(idx) - 1)]
        x[~seen] = x[fill[~seen]]
        x = _timing.resample(capture.times, x, at)
        e = bpy.data.objects.new(f"{action_prefix} {name}", None)
        e.empty_display_type = "PLAIN_AXES"
        e.empty_display_size = 0.004
        context.collection.objects.link(e)
        if parent is not None:
            e.parent = parent
        act = new_action(e, f"{action_prefix} {name}")
        if on_made is not None:
            on_made(e, act)
        for i in range(3):
            _write_curve(act, e, "location", i, "Object Transforms", frames, x[:, i])
        refresh(e)
        made.append(e)
    return made


def read_bone_property(action, obj, model, prop, frames, bones=None):
    """Values (T, n) of an animated per-hinge property at the given frames, from its F-curves in
    ``action`` (keys interpolated linearly, as written); None if any hinge has no curve."""
    curves = _fcurves(action)
    out = np.empty((len(frames), model.n))
    for _, _, j, path, index in _hinge_curves(model, prop, bones):
        fc = curves.get((path, index))
        if fc is None or len(fc.keyframe_points) == 0:
            return None
        f, v = _keys(fc)
        out[:, j] = np.interp(frames, f, v)
    return out
