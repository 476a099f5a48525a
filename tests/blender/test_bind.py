"""icap.bind_armature: every preset's exact bone names, both sides, the whole workflow on the bound rig
judged from the evaluated scene; wrong bone maps refused with nothing written."""

import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes as sc  # noqa: E402
from bind_rigs import BODY, SAMPLE, build_armature, judge, keyed_bones, preset_names, run_pipeline, take_frames  # noqa: E402

import solver  # noqa: E402
from icap_addon import bind, convert, ownership, rig  # noqa: E402

PRESETS = ["auto_rig_pro", "mixamo", "mpfb", "unreal", "vrm", "vrm0", "vroid"]
PENETRATION = 0.5e-3
GAP = 1e-3


def _check_resimulated(obj, plate, frames, captured):
    assert captured[0] > 2e-3, "the captured motion itself should go ~3 mm into the plate"
    action = obj.animation_data.action
    assert action.name.startswith("iCap ") and "resimulated" in action.name
    bmap = json.loads(obj[bind.BINDING_PROP])["bone_map"]
    keyed = keyed_bones(action)
    # the wrist (palm) is keyed only on the captured path; by default the rig's own animation drives it
    expect = set(bmap.values()) - ({bmap["palm"]} if obj.get("icap_wrist", "RIG") == "RIG" else set())
    assert keyed == expect, keyed ^ expect
    assert not keyed & set(BODY)
    depth, gap = judge(obj, plate, frames)
    assert len(frames) > 0
    assert depth <= PENETRATION, f"a proxy {depth * 1e3:.2f} mm inside the plate"
    assert gap <= GAP, f"index tip {gap * 1e3:.2f} mm off the plate at a contact frame"
    print(
        f"\n{obj.name}: deepest proxy {depth * 1e3:.3f} mm inside, largest tip gap {gap * 1e3:.3f} mm "
        f"over {len(frames)} contact frames"
    )
    return depth, gap


@pytest.mark.parametrize("side", ["R", "L"])
@pytest.mark.parametrize("preset", PRESETS)
def test_bound_preset_rig_resimulates_against_a_plate(empty_scene, preset, side):
    ctx = bpy.context
    obj = build_armature(ctx, preset, side, prefix="mixamorig:" if preset == "mixamo" else "", seed=len(preset))
    plate, frames, captured = run_pipeline(ctx, obj)
    b = json.loads(obj[bind.BINDING_PROP])
    assert b["preset"] == preset and b["side"] == side
    _check_resimulated(obj, plate, frames, captured)
    # the body's own animation still plays (from the NLA), untouched by iCap
    ctx.scene.frame_set(400)
    np.testing.assert_allclose(np.array(obj.pose.bones["head"].rotation_euler), (0.3, 0.0, 0.2), atol=1e-6)


@pytest.mark.parametrize("side", ["R", "L"])
def test_rigify_metarig_binds_and_resimulates(empty_scene, side):
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    obj = bpy.context.active_object
    plate, frames, captured = run_pipeline(bpy.context, obj, side=side)
    assert json.loads(obj[bind.BINDING_PROP])["preset"] == "rigify_metarig"
    _check_resimulated(obj, plate, frames, captured)
    # the rig's proxies are indexed like Add Hand's: the contact overlay draws on the bound rig too
    from icap_addon import overlay

    proxies = sorted(int(o["icap_proxy"]) for o in obj.children if "icap_proxy" in o)
    assert proxies == list(range(len(proxies))) and len(proxies) > 0
    drawn = 0
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        drawn += len(overlay.force_segments(bpy.context.scene))
    assert drawn > 0


def test_mixamo_prefix_variants_and_no_prefix_are_detected(empty_scene):
    for prefix in ("", "mixamorig:", "mixamorig7:"):
        obj = build_armature(bpy.context, "mixamo", "R", prefix=prefix, name=f"mx{prefix}")
        pid, side, found, _ = bind.detect([b.name for b in obj.data.bones])
        assert (pid, side) == ("mixamo", "R")
        assert found["index_distal"] == f"{prefix}RightHandIndex3"


def test_bound_rig_pose_matches_the_solver_kinematics(empty_scene):
    rng = np.random.default_rng(3)
    for side in ("R", "L"):
        obj = build_armature(bpy.context, "unreal", side, seed=5)
        bpy.context.view_layer.objects.active = obj
        assert bpy.ops.icap.bind_armature() == {"FINISHED"}
        model = rig.hand_model(obj)
        theta, groups = sc.pose_randomly(obj, model, rng)
        frames = solver.forward_kinematics(model, theta)
        for bone, js in groups:
            np.testing.assert_allclose(
                np.array(obj.pose.bones[bone].matrix) @ convert.T_FIX.T, frames[js[-1]], atol=1e-5, err_msg=bone
            )


def _nothing_written(obj):
    assert rig.HAND_PROP not in obj and bind.BINDING_PROP not in obj
    assert not [o for o in bpy.data.objects if o.parent == obj]
    assert all(rig.DOFS_PROP not in pb for pb in obj.pose.bones)


def test_a_missing_finger_is_named_and_nothing_written(empty_scene):
    obj = build_armature(bpy.context, "unreal", "R")
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for n in ("ring_01_r", "ring_02_r", "ring_03_r"):
        obj.data.edit_bones.remove(obj.data.edit_bones[n])
    bpy.ops.object.mode_set(mode="OBJECT")
    with pytest.raises(RuntimeError, match="hand bones not found: ring_proximal, ring_middle, ring_distal"):
        bpy.ops.icap.bind_armature()
    _nothing_written(obj)


def test_a_bone_named_twice_in_a_custom_map_is_named(empty_scene):
    obj = build_armature(bpy.context, "unreal", "R")
    bpy.context.view_layer.objects.active = obj
    m = preset_names("unreal", "R")
    m["middle_distal"] = m["index_distal"]
    with pytest.raises(RuntimeError, match="a bone named twice: 'index_03_r' for index_distal and middle_distal"):
        bpy.ops.icap.bind_armature(preset="CUSTOM", side="R", bone_map=json.dumps(m))
    _nothing_written(obj)


def test_a_custom_map_binds_like_its_preset(empty_scene):
    obj = build_armature(bpy.context, "unreal", "R")
    bpy.context.view_layer.objects.active = obj
    m = {c: b for c, b in preset_names("unreal", "R").items()}
    assert bpy.ops.icap.bind_armature(preset="CUSTOM", side="R", bone_map=json.dumps(m)) == {"FINISHED"}
    assert rig.hand_model(obj).n == 24


def test_a_non_hand_armature_is_refused(empty_scene):
    data = bpy.data.armatures.new("legs")
    obj = bpy.data.objects.new("legs", data)
    bpy.context.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for n in ("thigh.L", "shin.L", "foot.L"):
        e = data.edit_bones.new(n)
        e.tail = (0, 0, 0.3)
    bpy.ops.object.mode_set(mode="OBJECT")
    with pytest.raises(RuntimeError, match="armature 'legs'.*no hand bones found"):
        bpy.ops.icap.bind_armature()
    _nothing_written(obj)


def test_a_finger_under_the_wrong_parent_is_named(empty_scene):
    obj = build_armature(bpy.context, "vroid", "R")
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    obj.data.edit_bones["J_Bip_R_Index2"].parent = obj.data.edit_bones["J_Bip_R_Middle1"]
    bpy.ops.object.mode_set(mode="OBJECT")
    with pytest.raises(RuntimeError, match="'J_Bip_R_Index2' \\(index_middle\\) is not a child of 'J_Bip_R_Index1'"):
        bpy.ops.icap.bind_armature()
    _nothing_written(obj)


@pytest.mark.parametrize("wrist", ["RIG", "CAPTURE"])
@pytest.mark.parametrize("scale", [0.8, 1.2])
def test_retargeted_onto_a_smaller_and_a_larger_hand(empty_scene, scale, wrist):
    """The capture (solved on the default hand) plays on a rig 20 % smaller / larger: joint angles by
    joint, the wrist held where the rig has it or on the captured path (scaled); contact is still
    reached on a plate under its index tip."""
    obj = build_armature(bpy.context, "mixamo", "R", prefix="mixamorig:", scale=scale)
    plate, frames, captured = run_pipeline(bpy.context, obj, wrist=wrist)
    assert obj["icap_wrist"] == wrist
    assert rig.hand_model(obj).binding.scale == pytest.approx(scale * 1.0181, rel=1e-3)
    _check_resimulated(obj, plate, frames, captured)


def test_a_skinned_character_keeps_its_skin_out_of_the_plate(empty_scene):
    """Capsules around the finger bones, automatic weights: the proxies are sized from the skin, and
    after Resimulate no vertex of the evaluated skin is more than 1 mm inside the plate at any frame."""
    from bind_rigs import capsule_skin, skin_depth

    ctx = bpy.context
    obj = build_armature(ctx, "unreal", "R", seed=2)
    thick = {"thumb": 0.011, "index": 0.0095, "middle": 0.010, "ring": 0.0093, "pinky": 0.0083}
    skin = capsule_skin(ctx, obj, lambda name: thick.get(name.split("_")[0], 0.009))
    assert len(skin.vertex_groups) > 10 and skin.parent == obj
    plate, frames, captured = run_pipeline(ctx, obj)
    model = rig.hand_model(obj)
    tip = [s.radius for s in model.proxies if s.link == model.index("index_distal.flex")]
    assert tip[0] == pytest.approx(0.0095, abs=1.5e-3)  # from the skin, not the default 7.5 mm
    allf = take_frames(obj)
    depth = skin_depth(skin, plate, allf)
    print(f"\nskin: deepest vertex {depth * 1e3:.3f} mm inside the plate")
    assert depth <= 1e-3
    _check_resimulated(obj, plate, frames, captured)
    # the captured motion itself pushes the skin into the plate (the test can fail)
    obj.animation_data.action = next(iter(ownership.owned(obj, bpy.data.actions, "capture")))
    assert skin_depth(skin, plate, frames[::4]) > 2e-3


def test_unbind_gives_the_armature_back(empty_scene):
    obj = build_armature(bpy.context, "vroid", "L")
    body = obj.animation_data.action
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.icap.bind_armature() == {"FINISHED"}
    assert obj.animation_data.action is None and obj.animation_data.nla_tracks[bind.NLA_TRACK].strips[0].action == body
    assert len([o for o in bpy.data.objects if o.parent == obj]) == len(rig.hand_model(obj).proxies)
    assert bpy.ops.icap.unbind_armature() == {"FINISHED"}
    _nothing_written(obj)
    assert obj.animation_data.action == body and len(obj.animation_data.nla_tracks) == 0


def test_a_generated_rigify_rig_binds_its_fk_controls(empty_scene):
    """Rigify generates headless: the FK controls are bound and keyed, never ORG/DEF/MCH bones."""
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    obj = bpy.data.objects["rig"]
    for o in bpy.context.selected_objects:
        o.select_set(False)
    plate, frames, captured = run_pipeline(bpy.context, obj, side="R")
    b = json.loads(obj[bind.BINDING_PROP])
    assert b["preset"] == "rigify_rig" and b["bone_map"]["palm"] == "hand_fk.R"
    assert obj.pose.bones["upper_arm_parent.R"]["IK_FK"] == 1.0  # the arm switched to FK
    keyed = keyed_bones(obj.animation_data.action)
    assert not [k for k in keyed if k.startswith(("ORG-", "DEF-", "MCH-"))]
    _check_resimulated(obj, plate, frames, captured)


def test_limit_rotation_constraints_become_joint_limits(empty_scene):
    """Rigify's finger bones curl about their own X: a Limit Rotation on X gives that hinge's range."""
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    obj = bpy.context.active_object
    con = obj.pose.bones["f_index.02.R"].constraints.new("LIMIT_ROTATION")
    con.use_limit_x, con.min_x, con.max_x = True, -0.1, 1.5
    assert bpy.ops.icap.bind_armature(side="R") == {"FINISHED"}
    model = rig.hand_model(obj)
    j = model.index("index_middle.flex")
    a = convert.R_FIX.T @ model.axes[j]  # in bone coordinates: snapped onto ±X by the bone's roll
    assert abs(abs(a[0]) - 1) < 1e-9
    expect = (-0.1, 1.5) if a[0] > 0 else (-1.5, 0.1)
    np.testing.assert_allclose(model.limits[j], expect, atol=1e-6)
    other = model.index("middle_middle.flex")
    np.testing.assert_allclose(model.limits[other], solver.default_hand().limits[other])


def test_binding_again_keeps_one_set_of_proxies_and_the_original_animation(empty_scene):
    obj = build_armature(bpy.context, "mpfb", "R")
    body = obj.animation_data.action
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.icap.bind_armature() == {"FINISHED"}
    n = len(rig.hand_model(obj).proxies)
    assert bpy.ops.icap.import_capture(filepath=str(SAMPLE)) == {"FINISHED"}
    assert bpy.ops.icap.bind_armature() == {"FINISHED"}
    assert len([o for o in bpy.data.objects if o.parent == obj and " proxy " in o.name]) == n
    tracks = obj.animation_data.nla_tracks
    assert len(tracks) == 1 and tracks[0].strips[0].action == body
    assert "capture" in obj.animation_data.action.name


def test_a_custom_map_on_a_left_hand_finds_its_side_from_the_rest_pose(empty_scene):
    obj = build_armature(bpy.context, "unreal", "L")
    bpy.context.view_layer.objects.active = obj
    m = preset_names("unreal", "L")
    assert bpy.ops.icap.bind_armature(preset="CUSTOM", bone_map=json.dumps(m)) == {"FINISHED"}
    assert json.loads(obj[bind.BINDING_PROP])["side"] == "L"
    # the right hand's map names, mirrored geometry: the binding says so
    rest = convert.rest_bones(obj, m)
    assert bind._side(rest, "R")[1] and "check the side" in bind._side(rest, "R")[1][0]
