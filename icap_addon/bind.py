"""``icap.bind_armature``: make the animator's own armature an iCap hand, without changing its bones.

A preset (``presets/<id>.json``: ``sides`` {"R": token, "L": token}, an optional bone-name ``prefix``
regular expression, ``bones`` {canonical bone: rig bone pattern with ``{side}``}) maps the canonical
bones of :mod:`solver.rig_model` to the rig's.  ``AUTO`` picks the preset and side that name the most
required bones (the right hand when both are complete).  The binding is checked completely before
anything is written: missing bones, a rig bone named for two hand bones, a hand bone that is not a
descendant of its parent's, all named in one IcapError.  Then, as :func:`rig.build_hand` does: the
HandModel as JSON in ``obj["icap_hand"]`` (plus ``obj["icap_binding"]``, the bone map and canonical
frames), the hinge names, axes and proxy radii on the mapped pose bones (the fingers' rotation mode
set to quaternions, which is what the bake keys; the wrist's left as the rig's animation has it), and
the proxies as sphere empties ``<hand> proxy NN`` parented to the bones.
"""

from __future__ import annotations

import json
import re
from importlib import import_module
from pathlib import Path

import bpy
import numpy as np

from . import convert, ownership, rig
from ._solver import solver
from .skin import skin_radii, skinned_meshes

rig_model = import_module(solver.__name__ + ".rig_model")  # the solver package does not import it itself

BINDING_PROP = "icap_binding"
NLA_TRACK = "iCap: original animation"
HANDEDNESS_CLEAR = 0.2  # |h| of rig_model.handedness above which the rest pose clearly shows the side
PRESET_DIR = Path(__file__).with_name("presets")
REQUIRED = rig_model.CANONICAL_BONES
OPTIONAL = rig_model.OPTIONAL_BONES


def presets():
    """{preset id: preset dict} from ``presets/*.json``, sorted by id."""
    return {p.stem: json.loads(p.read_text()) for p in sorted(PRESET_DIR.glob("*.json"))}


def preset_items(self=None, context=None):
    items = [
        ("AUTO", "Auto", "Detect the preset from the bone names"),
        ("CUSTOM", "Custom", "The bone map edited in the list (Fill from Preset), or given as JSON"),
    ]
    return items + [(k.upper(), p["name"], f"Bone names of {p['name']}") for k, p in presets().items()]


def match_preset(bone_names, preset, side):
    """{canonical bone: rig bone} of ``preset`` on ``side`` ('R'/'L') for the armature's bone names."""
    prefix = re.compile(f"^(?:{preset['prefix']})?") if preset.get("prefix") else None
    stripped = {}
    for name in bone_names:
        stripped.setdefault(prefix.sub("", name, count=1) if prefix else name, name)
    token = preset["sides"][side]
    found = {}
    for canon, pattern in preset["bones"].items():
        name = pattern.format(side=token)
        if name in stripped:
            found[canon] = stripped[name]
    return found


def detect(bone_names, preset="AUTO", side="AUTO"):
    """(preset id, side, bone map, notes) with the most required bones named; side 'AUTO' prefers a
    complete right hand, then a complete left one.  The map may be incomplete (see :func:`check_map`)."""
    table = presets()
    ids = list(table) if preset == "AUTO" else [preset.lower()]
    if any(i not in table for i in ids):
        raise solver.IcapError(f"no bone preset {preset!r} (have: {', '.join(sorted(table))})")
    sides = ("R", "L") if side == "AUTO" else (side,)
    best, notes = None, []
    for pid in ids:
        for s in sides:
            found = match_preset(bone_names, table[pid], s)
            score = sum(c in found for c in REQUIRED)
            if best is None or score > best[0]:
                best = (score, pid, s, found)
    score, pid, s, found = best
    if side == "AUTO" and s == "R" and score == len(REQUIRED):
        if sum(c in match_preset(bone_names, table[pid], "L") for c in REQUIRED) == len(REQUIRED):
            notes.append(
                f"both hands are complete ({table[pid]['name']}): bound the right one (side 'L' for the other)"
            )
    return pid, s, found, notes


def _drivers(obj, name, limit=400):
    """Every bone whose motion reaches bone ``name``: its ancestors and, transitively, the bones their
    Copy Transforms constraints follow (and those bones' ancestors) -- how a generated rig's deform and
    ORG bones follow its controls."""
    seen, todo = set(), [name]
    while todo and len(seen) < limit:
        b = obj.data.bones[todo.pop()]
        for p in [b.parent] if b.parent is not None else []:
            if p.name not in seen:
                seen.add(p.name)
                todo.append(p.name)
        for c in obj.pose.bones[b.name].constraints:
            t = getattr(c, "subtarget", "")
            if c.type == "COPY_TRANSFORMS" and not c.mute and c.target == obj and t in obj.data.bones and t not in seen:
                seen.add(t)
                todo.append(t)
    return seen


def check_map(obj, bone_map, what):
    """IcapError naming every problem of ``bone_map`` on the armature ``obj``: required hand bones
    unmapped, rig bones that do not exist, one rig bone for two hand bones, a hand bone whose rig bone
    does not move with its parent hand bone's (:func:`_drivers`)."""
    arm = obj.data
    problems = []
    missing = [c for c in REQUIRED if not bone_map.get(c)]
    if len(missing) == len(REQUIRED):
        raise solver.IcapError(
            f"{what.split(' (')[0]}: no hand bones found (a hand armature names its finger bones as one of the "
            f"presets {', '.join(sorted(presets()))}, or give a Custom bone map)"
        )
    if missing:
        problems.append("hand bones not found: " + ", ".join(missing))
    absent = [f"{c} -> {b!r}" for c, b in bone_map.items() if b and b not in arm.bones]
    if absent:
        problems.append("no such bones: " + ", ".join(absent))
    seen = {}
    for c, b in bone_map.items():
        seen.setdefault(b, []).append(c)
    twice = [f"{b!r} for {' and '.join(cs)}" for b, cs in seen.items() if b and len(cs) > 1]
    if twice:
        problems.append("a bone named twice: " + "; ".join(twice))
    if not problems:
        problems += _hierarchy_problems(obj, bone_map)
    if problems:
        raise solver.IcapError(f"{what}: " + "; ".join(problems) + " (nothing was changed)")


def _hierarchy_problems(obj, bone_map):
    out = []
    for _name, bone, parent, _ in rig_model._joints(bone_map):
        if parent is not None and bone_map[parent] not in _drivers(obj, bone_map[bone]):
            out.append(f"{bone_map[bone]!r} ({bone}) is not a child of {bone_map[parent]!r} ({parent})")
    return sorted(set(out))


def _limits(obj, model, groups):
    """{joint name: (lo, hi)} from Limit Rotation constraints on the bones, for hinges on the bone's ±X/±Z."""
    out = {}
    for bone, js in groups:
        for con in obj.pose.bones[bone].constraints:
            if con.type != "LIMIT_ROTATION" or con.mute:
                continue
            for j in js:
                a = convert.R_FIX.T @ model.axes[j]  # in bone coordinates
                for k, ax in enumerate("xyz"):
                    if abs(a[k]) > 0.999 and getattr(con, f"use_limit_{ax}"):
                        lo, hi = getattr(con, f"min_{ax}"), getattr(con, f"max_{ax}")
                        out[model.names[j]] = (lo, hi) if a[k] > 0 else (-hi, -lo)
    return out


def _side(rest, side):
    """The side to bind: ``side``, or (``'AUTO'``) the rest geometry's (:func:`solver.rig_model.handedness`);
    a note when the geometry clearly says the other hand (the names may be wrong: the fingers would bend
    backwards)."""
    geo, h = rig_model.handedness(rest)
    if side == "AUTO":
        return geo, [f"side {geo} from the rest pose (thumb {abs(h):.2f} to the palm side)"]
    if geo != side and abs(h) > HANDEDNESS_CLEAR:
        return side, [
            f"the bones are named for the {'right' if side == 'R' else 'left'} hand but their rest pose "
            f"is a {'right' if geo == 'R' else 'left'} hand's (thumb on the other side): check the side"
        ]
    return side, []


def build_binding(obj, preset="AUTO", side="AUTO", bone_map=None):
    """(RigModel, Binding, notes) for the armature ``obj`` (nothing written); IcapError when it is not a
    complete hand."""
    if obj is None or obj.type != "ARMATURE":
        raise solver.IcapError(f"{getattr(obj, 'name', 'nothing')!r} is not an armature")
    what = f"armature {obj.name!r}"
    arm = obj.data
    if preset == "CUSTOM":
        if not bone_map:
            raise solver.IcapError(f"{what}: the Custom preset needs a bone map")
        pid, s, notes = "CUSTOM", side, []
    else:
        pid, s, bone_map, notes = detect([b.name for b in arm.bones], preset, side)
    check_map(obj, bone_map, f"{what} ({pid}, side {s})")
    mapped = {c: b for c, b in bone_map.items() if b and c in REQUIRED + OPTIONAL}
    rest = convert.rest_bones(obj, mapped)
    s, side_note = _side(rest, s)
    notes += side_note
    radii, reach = skin_radii(obj, mapped)
    rm = rig_model.build_rig_model(rest, s, radii=radii, reach=reach)
    model = rig_model.attach_binding(rm.model, rig_model.Binding.of(rm, mapped, pid))
    limits = _limits(obj, model, convert.bone_groups(model))
    if limits:
        rm = rig_model.build_rig_model(rest, s, limits=limits, radii=radii, reach=reach)
        rig_model.attach_binding(rm.model, rig_model.Binding.of(rm, mapped, pid))
        notes.append(f"joint limits from Limit Rotation constraints: {', '.join(sorted(limits))}")
    if radii:
        notes.append(
            f"proxy radii from the skin of {', '.join(o.name for o in skinned_meshes(obj))} ({len(radii)} bones)"
        )
    return rm, rm.model.binding, notes


def write_binding(context, obj, model, binding):
    """Store the model on ``obj`` as :func:`rig.build_hand` does and make its proxies."""
    groups = convert.bone_groups(model)
    obj[rig.HAND_PROP] = json.dumps(model.to_dict())
    obj[BINDING_PROP] = binding.to_json()
    radii = {}
    for s in model.proxies:
        radii.setdefault(s.link, []).append(s.radius)
    for bone, js in groups:
        pb = obj.pose.bones[bone]
        if model.parents[js[0]] >= 0:  # the wrist keeps its mode: the arm's own animation may key it
            pb.rotation_mode = "QUATERNION"
        pb[rig.DOFS_PROP] = [model.names[j] for j in js]
        pb[rig.AXES_PROP] = [float(v) for j in js for v in convert.R_FIX.T @ model.axes[j]]
        pb[rig.RADII_PROP] = [float(r) for r in radii.get(js[-1], [])]
    for old in [o for o in bpy.data.objects if o.parent == obj and o.name.startswith(f"{obj.name} proxy ")]:
        bpy.data.objects.remove(old)
    owner = {js[-1]: b for b, js in groups}
    context.view_layer.update()
    frames = solver.forward_kinematics(model, np.zeros(model.n))
    for k, s in enumerate(model.proxies):
        e = ownership.own(bpy.data.objects.new(f"{obj.name} proxy {k:02d}", None), obj, "proxy")
        e["icap_proxy"] = k  # its index in the model's proxies (the overlay, the forces), as on Add Hand's
        e.empty_display_type = "SPHERE"
        e.empty_display_size = s.radius
        context.collection.objects.link(e)
        e.parent, e.parent_type, e.parent_bone = obj, "BONE", owner[s.link]
        T = frames[s.link].copy()
        T[:3, 3] = solver.transform_points(frames[s.link], s.center)
        e.matrix_world = obj.matrix_world @ convert.matrix(T)
        e.hide_select = True


def _preset_pose_properties(obj, binding):
    """Apply a preset's ``pose_properties`` (e.g. Rigify's IK_FK switch to FK, so that the bound FK
    controls move the hand); returns notes naming what was set."""
    p = presets().get(binding.preset, {})
    notes = []
    for item in p.get("pose_properties", []):
        bone = item["bone"].format(side=p["sides"][binding.side])
        pb = obj.pose.bones.get(bone)
        if pb is not None and item["property"] in pb:
            pb[item["property"]] = item["value"]
            notes.append(f"set {bone}[{item['property']!r}] = {item['value']} ({p.get('note', p['name'])})")
    return notes


def bind(context, obj, preset="AUTO", side="AUTO", bone_map=None):
    """Bind ``obj``; returns (Binding, notes).  IcapError (nothing written) when it is not a complete hand."""
    rm, binding, notes = build_binding(obj, preset, side, bone_map)
    notes += _preset_pose_properties(obj, binding)
    pose = obj.data.pose_position
    obj.data.pose_position = "REST"  # proxies placed at the rest pose the model was built from
    try:
        write_binding(context, obj, rm.model, binding)
    finally:
        obj.data.pose_position = pose
    kept = keep_animation(obj)
    if kept:
        notes.append(f"the armature's action {kept!r} now plays from the NLA track {NLA_TRACK!r}, under iCap's")
    scale = convert.object_scale(obj)  # a uniform scale (its own or its parents') is followed; not an uneven one
    if max(scale) - min(scale) > 1e-6 * max(scale):
        notes.append(
            f"{obj.name!r} is scaled unevenly {tuple(round(s, 4) for s in scale)}: Resimulate needs a uniform "
            "scale (apply it, or even it)"
        )
    return binding, notes + list(rm.issues)


def keep_animation(obj, action=None):
    """Put the armature's action (the body, the arm), or ``action``, on an NLA strip of a track of its
    own, so that it keeps playing for every bone iCap's actions do not key; returns its name, or None
    when there is nothing to keep (no action, one of iCap's, or already on the NLA: a rig bound again).
    The armature's own action is then unassigned (the NLA plays it); a given ``action`` stays as it is."""
    ad = obj.animation_data
    given = action is not None
    action = action if given else (ad.action if ad is not None else None)
    if action is None or action.name.startswith("iCap") or ownership.OWNER in action:
        return None
    if any(s.action == action for t in ad.nla_tracks for s in t.strips):
        return None
    action.use_fake_user = True
    track = ad.nla_tracks.new()
    track.name = NLA_TRACK if ad.nla_tracks.get(NLA_TRACK) is None else f"{NLA_TRACK} ({action.name})"
    track.strips.new(action.name, int(action.frame_range[0]), action)
    if not given:
        ad.action = None
    return action.name


def kept_action(obj):
    """The armature's own action that :func:`keep_animation` moved to the NLA at bind time, or None."""
    ad = obj.animation_data
    track = ad.nla_tracks.get(NLA_TRACK) if ad is not None else None
    return track.strips[0].action if track is not None and len(track.strips) else None


SIDE_ITEMS = [("AUTO", "Auto", "Detect"), ("R", "Right", "Right hand"), ("L", "Left", "Left hand")]


class _RigPreset:
    """What the operators that read a rig through a preset share: the preset and side options, and a
    poll for an active armature."""

    bl_options = {"REGISTER", "UNDO"}

    preset: bpy.props.EnumProperty(name="Preset", items=preset_items, default=0)
    side: bpy.props.EnumProperty(name="Side", items=SIDE_ITEMS, default="AUTO")

    @classmethod
    def poll(cls, context):
        return rig.armature_active(cls, context)


class ICAP_OT_bind_armature(_RigPreset, bpy.types.Operator):
    """Make the active armature (a character rig) an iCap hand: a HandModel from its rest pose and a bone map"""

    bl_idname = "icap.bind_armature"
    bl_label = "Use Armature as iCap Hand"

    bone_map: bpy.props.StringProperty(
        name="Bone Map", description="Custom: JSON {hand bone: rig bone} (empty: the list in the Your Rig panel)"
    )

    def execute(self, context):
        obj = context.active_object
        try:
            custom = None
            if self.preset == "CUSTOM":
                custom = json.loads(self.bone_map) if self.bone_map else list_map(obj)
            binding, notes = bind(context, obj, self.preset, self.side, custom)
        except (solver.IcapError, json.JSONDecodeError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        for n in notes:
            self.report({"WARNING"}, n)
        self.report(
            {"INFO"},
            f"{obj.name!r}: bound as a {'right' if binding.side == 'R' else 'left'} hand "
            f"({binding.preset}, {len(binding.bone_map)} bones)",
        )
        return {"FINISHED"}


def unbind(obj):
    """Remove what :func:`bind` wrote on ``obj`` (model, binding, pose-bone properties, proxies) and give
    it back the action that :func:`keep_animation` moved to the NLA; iCap's baked actions stay."""
    for key in (rig.HAND_PROP, BINDING_PROP):
        if key in obj:
            del obj[key]
    for pb in obj.pose.bones:
        for key in (rig.DOFS_PROP, rig.AXES_PROP, rig.RADII_PROP):
            if key in pb:
                del pb[key]
    for o in [o for o in bpy.data.objects if o.parent == obj and o.name.startswith(f"{obj.name} proxy ")]:
        bpy.data.objects.remove(o)
    ad = obj.animation_data
    if ad is not None and ad.nla_tracks.get(NLA_TRACK) is not None:
        action = kept_action(obj)
        for t in [t for t in ad.nla_tracks if t.name.startswith(NLA_TRACK)]:
            ad.nla_tracks.remove(t)
        ad.action = action


def list_map(obj):
    """{hand bone: rig bone} of the armature's Custom bone map list (``obj.icap_bone_map``); IcapError
    naming the rows when the list is empty, a row's hand bone is not one, or one is there twice."""
    rows = [(r.role.strip(), r.bone.strip()) for r in obj.icap_bone_map]
    what = f"armature {obj.name!r} (Custom bone map)"
    if not rows:
        raise solver.IcapError(f"{what}: the list is empty (Fill from Preset, then edit it)")
    known = REQUIRED + OPTIONAL
    unknown = [r for r, _ in rows if r not in known]
    if unknown:
        raise solver.IcapError(f"{what}: not hand bones: {', '.join(map(repr, unknown))} (nothing was changed)")
    roles = [r for r, _ in rows]
    twice = sorted({r for r in roles if roles.count(r) > 1})
    if twice:
        raise solver.IcapError(f"{what}: rows for the same hand bone: {', '.join(twice)} (nothing was changed)")
    return {r: b for r, b in rows}


def fill_list(obj, preset="AUTO", side="AUTO"):
    """Fill the armature's Custom bone map list with the best-matching preset's map (:func:`detect`):
    a row per hand bone, required then optional, the rig's bone or empty where the preset found none.
    Returns (preset id, side, number of rows filled)."""
    pid, s, found, _ = detect([b.name for b in obj.data.bones], preset, side)
    obj.icap_bone_map.clear()
    for role in REQUIRED + OPTIONAL:
        row = obj.icap_bone_map.add()
        row.role, row.bone = role, found.get(role, "")
    obj.icap_bone_map_index = 0
    return pid, s, len(found)


class ICAP_OT_fill_bone_map(_RigPreset, bpy.types.Operator):
    """Fill the Custom bone map list of the active armature from the preset that matches its bone names best"""

    bl_idname = "icap.fill_bone_map"
    bl_label = "Fill from Preset"

    def execute(self, context):
        obj = context.active_object
        try:
            pid, side, n = fill_list(obj, "AUTO" if self.preset == "CUSTOM" else self.preset, self.side)
        except solver.IcapError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        total = len(REQUIRED) + len(OPTIONAL)
        self.report({"INFO"}, f"{obj.name!r}: bone map filled from {pid}, side {side} ({n} of {total} bones found)")
        return {"FINISHED"}


class ICAP_UL_bone_map(bpy.types.UIList):
    """A row of the Custom bone map: the hand bone, and the rig's bone picked from the armature."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        missing = item.bone and item.bone not in data.data.bones
        row.label(text=item.role, icon="ERROR" if missing or (not item.bone and item.role in REQUIRED) else "BONE_DATA")
        row.prop_search(item, "bone", data.data, "bones", text="")


class ICAP_OT_unbind_armature(bpy.types.Operator):
    """Make the active bound armature a plain armature again (its own animation back as its action)"""

    bl_idname = "icap.unbind_armature"
    bl_label = "Stop Using Armature as iCap Hand"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE" and BINDING_PROP in obj

    def execute(self, context):
        unbind(context.active_object)
        self.report({"INFO"}, f"{context.active_object.name!r}: no longer an iCap hand")
        return {"FINISHED"}


class ICAP_PT_bind(bpy.types.Panel):
    """Your own rig: bind it, see its bone map."""

    bl_label = "Your Rig"
    bl_idname = "ICAP_PT_bind"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "iCap"

    def draw(self, context):
        layout = self.layout
        obj = context.active_object
        layout.operator("icap.bind_armature", icon="OUTLINER_OB_ARMATURE")
        if obj is None or obj.type != "ARMATURE":
            return
        box = layout.box()
        box.label(text="Custom bone map")
        box.operator("icap.fill_bone_map", icon="FILE_REFRESH")
        if len(obj.icap_bone_map):
            box.template_list("ICAP_UL_bone_map", "", obj, "icap_bone_map", obj, "icap_bone_map_index", rows=6)
            box.operator("icap.bind_armature", text="Bind with this Map", icon="CHECKMARK").preset = "CUSTOM"
        if BINDING_PROP not in obj:
            return
        b = json.loads(obj[BINDING_PROP])
        layout.label(text=f"{b['preset']}, {'right' if b['side'] == 'R' else 'left'} hand", icon="CHECKMARK")
        if "icap_wrist" in obj:  # set by Import (its Wrist option) and Interaction from Animation
            arm = obj["icap_wrist"] == "RIG"
            layout.label(text=f"Wrist: {'your arm animation' if arm else 'the captured path'}", icon="BONE_DATA")
        ad = obj.animation_data
        if ad is not None and ad.action is not None and ad.action.get(ownership.OWNER) == ownership.hand_id(obj):
            row = layout.row(align=True)  # iCap's action over the rig's own animation (the NLA): Blender's mix
            row.prop(ad, "action_influence", text="iCap Influence")
            row.prop(ad, "action_blend_type", text="")
        col = layout.column(align=True)
        for canon, bone in b["bone_map"].items():
            col.label(text=f"{canon}: {bone}")
        layout.operator("icap.unbind_armature", icon="X")


classes = (ICAP_OT_bind_armature, ICAP_OT_fill_bone_map, ICAP_UL_bone_map, ICAP_OT_unbind_armature, ICAP_PT_bind)


def attach(model, obj):
    """Give the HandModel read from a bound armature ``obj`` its binding (bone map, canonical frames)."""
    return rig_model.attach_binding(model, rig_model.Binding.from_json(obj[BINDING_PROP], f"armature {obj.name!r}"))
