"""Test armatures with the exact bone names of each preset, and the judging of a resimulated bound rig
from the evaluated scene (shared by the bind tests)."""

from __future__ import annotations

import json
from pathlib import Path

import bpy
import numpy as np

import solver
from icap_addon import bind
from solver import rig_model

SAMPLE = Path(__file__).resolve().parents[2] / "icap_addon" / "data" / "sample_stroke.c3d"
BODY = ("spine", "forearm", "head")  # non-hand bones of every test armature ("head" has its own animation)


def canonical_parent(canon, present):
    if canon == "palm":
        return "forearm"
    finger, seg = canon.split("_")
    order = (
        ["metacarpal", "proximal", "middle", "distal"] if finger != "thumb" else ["metacarpal", "proximal", "distal"]
    )
    k = order.index(seg)
    for prev in reversed(order[:k]):
        if f"{finger}_{prev}" in present:
            return f"{finger}_{prev}"
    return "palm"


def preset_names(preset, side, prefix=""):
    p = bind.presets()[preset]
    return {c: prefix + pat.format(side=p["sides"][side]) for c, pat in p["bones"].items()}


def build_armature(context, preset, side, *, prefix="", seed=0, scale=1.0, name=None):
    """An armature with the preset's exact names on one side: the default hand's rest pose (mirrored
    for 'L', scaled), random bone rolls, a small body (spine, forearm, head) and a keyed head."""
    rest = rig_model.default_rest()
    names = preset_names(preset, side, prefix)
    present = [c for c in rest.frames if c in names]
    rng = np.random.default_rng(seed)
    mirror = np.diag([-1.0, 1.0, 1.0]) if side == "L" else np.eye(3)
    data = bpy.data.armatures.new(name or f"{preset} {side}")
    obj = bpy.data.objects.new(data.name, data)
    context.collection.objects.link(obj)
    context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    eb = {}
    for b, h, t in (
        ("spine", (0, 0, -0.5), (0, 0, -0.2)),
        ("forearm", (-0.25, 0, 0), (0, 0, 0)),
        ("head", (0, 0, 0.2), (0, 0, 0.4)),
    ):
        e = data.edit_bones.new(b)
        e.head, e.tail = mirror @ np.array(h, float) * scale, mirror @ np.array(t, float) * scale
        eb[b] = e
    eb["forearm"].parent = eb["spine"]
    eb["head"].parent = eb["spine"]
    for c in present:
        F = rest.frames[c]
        e = data.edit_bones.new(names[c])
        e.head = mirror @ F[:3, 3] * scale
        e.tail = mirror @ (F[:3, 3] + rest.lengths[c] * F[:3, 0]) * scale
        e.roll = float(rng.uniform(-np.pi, np.pi))
        eb[c] = e
    for c in present:
        p = canonical_parent(c, present)
        eb[c].parent = eb[p] if p in eb else eb[names[p]] if p in names and names[p] in data.edit_bones else None
        eb[c].use_connect = False
    bpy.ops.object.mode_set(mode="OBJECT")
    obj.animation_data_create()
    act = bpy.data.actions.new(f"{data.name} body")
    obj.animation_data.action = act
    for k, fr in enumerate((1, 400)):
        obj.pose.bones["head"].rotation_mode = "XYZ"
        obj.pose.bones["head"].rotation_euler = (0.3 * k, 0.0, 0.2)
        obj.pose.bones["head"].keyframe_insert("rotation_euler", frame=fr)
    return obj


def proxies(obj):
    return sorted(
        (o for o in bpy.data.objects if o.parent == obj and o.name.startswith(f"{obj.name} proxy ")),
        key=lambda o: o.name,
    )


def proxy_world(obj, frames):
    """(F, k, 3) centres and (k,) radii of the hand's proxies from the evaluated scene at ``frames``."""
    scene = bpy.context.scene
    ps = proxies(obj)
    out = np.empty((len(frames), len(ps), 3))
    for i, f in enumerate(frames):
        scene.frame_set(int(f))
        dg = bpy.context.evaluated_depsgraph_get()
        out[i] = [np.array(p.evaluated_get(dg).matrix_world.translation) for p in ps]
    radii = np.array([p.empty_display_size * max(p.matrix_world.to_scale()) for p in ps])
    return out, radii


def index_tip_proxies(obj):
    """Proxy objects on the index distal bone (names from the binding)."""
    bone = json.loads(obj[bind.BINDING_PROP])["bone_map"]["index_distal"]
    return [k for k, p in enumerate(proxies(obj)) if p.parent_bone == bone]


def box_sdf(points, center, half):
    q = np.abs(points - center) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def take_frames(obj):
    """The scene frames of the imported take (scene start to the capture action's last key): Import
    keeps a longer scene range over a rig's own animation (the test rigs' body is keyed to 400)."""
    from icap_addon import ownership

    capture = next(iter(ownership.owned(obj, bpy.data.actions, "capture")))
    return np.arange(bpy.context.scene.frame_start, int(np.ceil(capture.frame_range[1])) + 1)


def plate_under_index(context, obj, press=0.003, size=(0.05, 0.05, 0.01)):
    """A box plate whose top is ``press`` above the lowest point the imported motion's index distal
    proxies reach, centred under that point; returns (plate object, top z, every frame where the capture
    goes > 1 mm below the top)."""
    frames = take_frames(obj)
    X, r = proxy_world(obj, frames)
    tip = index_tip_proxies(obj)
    bottom = X[:, tip, 2] - r[tip]
    f, k = np.unravel_index(np.argmin(bottom), bottom.shape)
    top = float(bottom[f, k] + press)
    c = X[f, tip[k]].copy()
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(c[0], c[1], top - size[2] / 2))
    plate = context.active_object
    plate.scale = size
    plate.name = "plate"
    context.view_layer.update()
    return plate, top, frames[(bottom < top - 1e-3).any(axis=1)]


def judge(obj, plate, frames):
    """(deepest proxy penetration into the plate over all frames (m), the index tip's largest gap to the
    plate over ``frames`` (m)) from the evaluated scene."""
    allf = take_frames(obj)
    X, r = proxy_world(obj, allf)
    c = np.array(plate.matrix_world.translation)
    half = np.array(plate.scale) / 2
    depth = r - box_sdf(X, c, half)
    tip = index_tip_proxies(obj)
    sel = np.isin(allf, frames)
    gap = (box_sdf(X[sel][:, tip], c, half) - r[tip]).min(axis=1)
    return float(depth.max()), float(gap.max()) if len(gap) else np.nan


def run_pipeline(context, obj, wrist=None, **bind_options):
    """bind -> Import the sample (``wrist``: Import's option, None its default) -> Estimate -> plate
    under the index tip -> Resimulate; returns the plate and the contact frames."""
    context.view_layer.objects.active = obj
    obj.select_set(True)
    assert bpy.ops.icap.bind_armature(**bind_options) == {"FINISHED"}
    options = {"wrist": wrist} if wrist else {}
    assert bpy.ops.icap.import_capture(filepath=str(SAMPLE), **options) == {"FINISHED"}
    assert bpy.ops.icap.estimate() == {"FINISHED"}
    plate, top, frames = plate_under_index(context, obj)
    captured = judge(obj, plate, frames)
    for o in context.selected_objects:
        o.select_set(False)
    plate.select_set(True)
    obj.select_set(True)
    context.view_layer.objects.active = obj
    assert bpy.ops.icap.resimulate() == {"FINISHED"}
    return plate, frames, captured


def keyed_bones(action):
    out = set()
    for layer in action.layers:
        for strip in layer.strips:
            for slot in action.slots:
                bag = strip.channelbag(slot)
                if bag is not None:
                    out |= {fc.data_path.split('"')[1] for fc in bag.fcurves if fc.data_path.startswith("pose.bones")}
    return out


__all__ = ["build_armature", "run_pipeline", "judge", "keyed_bones", "preset_names", "BODY", "solver"]


def capsule_skin(context, obj, radius_of):
    """A skin for ``obj``: a capsule around every finger and thumb bone (radius_of(bone name) m, caps
    centred on head and tail), joined into one mesh and parented with automatic weights."""
    import bmesh

    verts, faces = [], []
    names = [
        b.name for b in obj.data.bones if b.name not in BODY and b.parent is not None and b.parent.name not in BODY
    ]
    for name in names:
        b = obj.data.bones[name]
        r = radius_of(name)
        bm = bmesh.new()
        bmesh.ops.create_uvsphere(bm, u_segments=16, v_segments=10, radius=r)
        M = np.array(obj.matrix_world) @ np.array(b.matrix_local)
        base = len(verts)
        for v in bm.verts:
            p = np.array(v.co, float)
            if p[1] > 0:
                p[1] += b.length
            verts.append((M[:3, :3] @ p + M[:3, 3]).tolist())
        faces += [[base + v.index for v in f.verts] for f in bm.faces]
        bm.free()
    me = bpy.data.meshes.new("skin")
    me.from_pydata(verts, [], faces)
    skin = bpy.data.objects.new("skin", me)
    context.collection.objects.link(skin)
    for o in context.selected_objects:
        o.select_set(False)
    skin.select_set(True)
    obj.select_set(True)
    context.view_layer.objects.active = obj
    bpy.ops.object.parent_set(type="ARMATURE_AUTO")
    skin.select_set(False)
    return skin


def skin_depth(skin, plate, frames):
    """Deepest skin vertex inside the box plate over ``frames`` (m), from the evaluated mesh."""
    scene = bpy.context.scene
    c = np.array(plate.matrix_world.translation)
    half = np.array(plate.scale) / 2
    worst = -np.inf
    for f in frames:
        scene.frame_set(int(f))
        dg = bpy.context.evaluated_depsgraph_get()
        ev = skin.evaluated_get(dg)
        me = ev.to_mesh()
        co = np.empty(len(me.vertices) * 3)
        me.vertices.foreach_get("co", co)
        M = np.array(ev.matrix_world)
        ev.to_mesh_clear()
        P = co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
        worst = max(worst, float(-box_sdf(P, c, half).min()))
    return worst
