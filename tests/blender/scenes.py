"""Scenes animators make, for tests/blender/test_scenes.py: the sample take on an iCap hand with a
prop placed where its index fingertip presses, and judges that read only what the viewport shows
(world positions and radii of the proxy spheres from the evaluated scene, frame by frame)."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

SAMPLE = Path(__file__).resolve().parents[2] / "icap_addon" / "data" / "sample_stroke.c3d"
TRUTH = np.load(SAMPLE.with_suffix(".truth.npz"))
TOP = float(TRUTH["plate_point"][2]) + 0.003  # 3 mm above the captured plate: the finger must be stopped
WHERE = np.array([0.15, 0.033, TOP])  # (lab) on the top of the prop, under the index fingertip only


def activate(hand, *selected):
    for o in bpy.context.selected_objects:
        o.select_set(False)
    for o in (*selected, hand):
        o.select_set(True)
    bpy.context.view_layer.objects.active = hand


def add_hand(name=None):
    assert bpy.ops.icap.add_hand() == {"FINISHED"}
    hand = bpy.context.active_object
    if name:
        hand.name = name
    return hand


def import_and_estimate(hand, **kw):
    activate(hand)
    assert bpy.ops.icap.import_capture(filepath=str(SAMPLE), **kw) == {"FINISHED"}
    assert bpy.ops.icap.estimate() == {"FINISHED"}


def box(size, T_world_lab=None, scale=1.0, name="Box"):
    """A cube of ``size`` (lab metres) whose top centre is at WHERE, carried by T_world_lab (4, 4)."""
    bpy.ops.mesh.primitive_cube_add(size=size * scale)
    cube = bpy.context.active_object
    cube.name = name
    M = np.eye(4)
    M[:3, 3] = (WHERE - [0, 0, size / 2]) * scale
    if T_world_lab is not None:
        M = np.asarray(T_world_lab) @ M
    cube.matrix_world = Matrix(M.tolist())
    return cube


def sheet(size, flipped_copy=False, facing_down=False, name="Sheet"):
    """A square sheet of ``size`` at WHERE (a quad; its flipped copy too; or facing down)."""
    h = size / 2
    v = [(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)]
    faces = [(0, 3, 2, 1)] if facing_down else [(0, 1, 2, 3)]
    if flipped_copy:
        v += v
        faces.append((4, 7, 6, 5))
    me = bpy.data.meshes.new(name)
    me.from_pydata(v, [], faces)
    obj = bpy.data.objects.new(name, me)
    bpy.context.collection.objects.link(obj)
    obj.location = tuple(WHERE)
    return obj


def proxies(hand):
    return sorted((o for o in bpy.data.objects if o.parent == hand and " proxy " in o.name), key=lambda o: o.name)


def spheres(hand):
    """World centres (P, 3) and radii (P,) of the hand's proxy spheres at the current frame."""
    c, r = [], []
    for o in proxies(hand):
        M = np.array(o.matrix_world)
        s = np.linalg.norm(M[:3, :3], axis=0).mean()
        c.append(M[:3, 3])
        r.append(s * (o.empty_display_size if o.type == "EMPTY" else 1.0))
    return np.array(c), np.array(r)


def frames_of(action):
    a, b = action.frame_range
    return np.arange(int(np.floor(a)), int(np.ceil(b)) + 1)


def over_frames(hand, frames, judge):
    """judge(centres, radii) at each scene frame -> array (K, ...)."""
    scene = bpy.context.scene
    out = []
    for f in frames:
        scene.frame_set(int(f))
        out.append(judge(*spheres(hand)))
    return np.array(out)


def box_depth(obj):
    """judge: how deep (world units) each sphere is inside the box ``obj`` (a cube mesh, any pose and
    uniform scale): radius minus the distance of its centre to the box (negative: outside)."""

    def judge(c, r):
        M = np.array(obj.matrix_world)
        s = np.linalg.norm(M[:3, :3], axis=0).mean()
        loc = (np.linalg.inv(M) @ np.c_[c, np.ones(len(c))].T).T[:, :3]
        v = np.array([v.co for v in obj.data.vertices])
        lo, hi = v.min(axis=0), v.max(axis=0)
        q = np.maximum(np.maximum(lo - loc, loc - hi), 0)
        outside = np.linalg.norm(q, axis=1)
        inside = np.minimum(loc - lo, hi - loc).min(axis=1)
        sd = np.where(outside > 0, outside, -np.maximum(inside, 0)) * s
        return r - sd

    return judge


def sheet_depth(obj, side=1.0):
    """judge: how far each sphere reaches through the flat sheet ``obj`` from its ``side`` (+1 above):
    radius minus the centre's height on that side, for centres over the sheet (else −inf)."""

    def judge(c, r):
        M = np.array(obj.matrix_world)
        loc = (np.linalg.inv(M) @ np.c_[c, np.ones(len(c))].T).T[:, :3]
        v = np.array([v.co for v in obj.data.vertices])
        over = np.all((loc[:, :2] >= v[:, :2].min(0)) & (loc[:, :2] <= v[:, :2].max(0)), axis=1)
        return np.where(over, r - side * loc[:, 2], -np.inf)

    return judge


def snapshot():
    """What a failing operator must not change: objects (type, parent, world matrix, custom
    properties, action), actions (their F-curves and keys), the scene's frames, rate and markers."""

    def props(idb):
        return {
            k: str(
                idb[k].to_dict()
                if hasattr(idb[k], "to_dict")
                else list(idb[k])
                if hasattr(idb[k], "__len__") and not isinstance(idb[k], str)
                else idb[k]
            )
            for k in idb.keys()
        }

    bpy.context.scene.frame_set(bpy.context.scene.frame_current)  # evaluated, not stale, values
    objs = {}
    for o in bpy.data.objects:
        ad = o.animation_data
        objs[o.name] = (
            o.type,
            o.parent.name if o.parent else None,
            np.round(np.array(o.matrix_world), 9).tolist(),
            props(o),
            ad.action.name if ad and ad.action else None,
            {pb.name: props(pb) for pb in o.pose.bones} if o.pose else None,
            o.rigid_body.kinematic if o.rigid_body else None,
        )
    acts = {}
    for a in bpy.data.actions:
        curves = []
        for layer in a.layers:
            for strip in layer.strips:
                for slot in a.slots:
                    bag = strip.channelbag(slot)
                    for fc in bag.fcurves if bag else []:
                        co = np.empty(2 * len(fc.keyframe_points))
                        fc.keyframe_points.foreach_get("co", co)
                        curves.append((fc.data_path, fc.array_index, co.round(7).tolist()))
        acts[a.name] = (props(a), sorted(curves))
    s = bpy.context.scene
    return {
        "objects": objs,
        "actions": acts,
        "scene": (s.frame_start, s.frame_end, s.frame_current, s.render.fps, s.render.fps_base),
        "markers": sorted((m.name, m.frame) for m in s.timeline_markers),
        "icap": {k: str(getattr(s.icap, k)) for k in s.icap.bl_rna.properties.keys() if k != "rna_type"},
    }


def pose_randomly(obj, model, rng):
    """Set ``obj``'s pose bones to joint angles drawn uniformly within ``model``'s limits (the bake's
    bone quaternions); -> (θ (n,), the bone groups)."""
    from icap_addon import convert

    groups = convert.bone_groups(model)
    theta = rng.uniform(model.limits[:, 0], model.limits[:, 1])
    for bone, q in convert.bone_quaternions(model, groups, theta[None]).items():
        obj.pose.bones[bone].rotation_quaternion = q[0]
    bpy.context.view_layer.update()
    return theta, groups


def fcurves(action):
    """The F-curves of a layered action (Blender 5: layers › strips › channel bags per slot)."""
    for layer in action.layers:
        for strip in layer.strips:
            for slot in action.slots:
                bag = strip.channelbag(slot)
                if bag is not None:
                    yield from bag.fcurves
