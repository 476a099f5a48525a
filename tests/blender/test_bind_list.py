"""The Custom bone map edited in a list: its property group, Fill from Preset, binding from an edited
list, and wrong lists refused with the bones named and nothing written (headless Blender draws no
panels, so the list is driven through its properties, as the UI list edits them)."""

import json

import pytest

bpy = pytest.importorskip("bpy")

from bind_rigs import build_armature, preset_names  # noqa: E402
from test_bind import _nothing_written  # noqa: E402

from icap_addon import bind, rig  # noqa: E402


def _rows(obj):
    return {r.role: r.bone for r in obj.icap_bone_map}


def _renamed_rig(old="index_02_r", new="Index Mid (R)"):
    obj = build_armature(bpy.context, "unreal", "R", seed=3)
    obj.data.bones[old].name = new
    bpy.context.view_layer.objects.active = obj
    return obj


def test_fill_from_preset_lists_every_hand_bone(empty_scene):
    obj = _renamed_rig()
    assert bpy.ops.icap.fill_bone_map() == {"FINISHED"}
    rows = _rows(obj)
    names = preset_names("unreal", "R")
    assert list(rows) == list(bind.REQUIRED + bind.OPTIONAL)
    for role, bone in rows.items():  # the preset's names, empty where the rig has none
        expect = "" if role == "index_middle" else names.get(role, "")
        assert bone == expect, role
    assert rows["ring_metacarpal"] == "ring_metacarpal_r" and rows["index_middle"] == ""
    # the property group is what the UI list edits: a row is a role and a bone name
    assert type(obj.icap_bone_map[0]).__name__ == "ICapBoneRow"
    assert {p.identifier for p in obj.icap_bone_map[0].bl_rna.properties} >= {"role", "bone"}


def test_binding_with_an_edited_list(empty_scene):
    """One bone renamed in the rig: the preset no longer binds it; the list, edited to the new name,
    does, and the renamed bone carries the hinges."""
    obj = _renamed_rig()
    with pytest.raises(RuntimeError, match="hand bones not found: index_middle"):
        bpy.ops.icap.bind_armature()
    _nothing_written(obj)
    bpy.ops.icap.fill_bone_map()
    row = next(r for r in obj.icap_bone_map if r.role == "index_middle")
    row.bone = "Index Mid (R)"
    assert bpy.ops.icap.bind_armature(preset="CUSTOM") == {"FINISHED"}
    b = json.loads(obj[bind.BINDING_PROP])
    assert b["preset"] == "CUSTOM" and b["side"] == "R"
    assert b["bone_map"]["index_middle"] == "Index Mid (R)"
    assert list(obj.pose.bones["Index Mid (R)"][rig.DOFS_PROP]) == ["index_middle.flex"]
    assert rig.hand_model(obj).n == 24


@pytest.mark.parametrize(
    "edit,message",
    [
        (
            {"ring_proximal": "", "ring_middle": "", "ring_distal": ""},
            "hand bones not found: ring_proximal, ring_middle, ring_distal",
        ),
        ({"middle_distal": "index_03_r"}, "a bone named twice: 'index_03_r' for index_distal and middle_distal"),
        ({"index_distal": "index_tip_r"}, "no such bones: index_distal -> 'index_tip_r'"),
    ],
    ids=["missing finger", "bone twice", "not in the armature"],
)
def test_a_wrong_list_names_the_bones_and_writes_nothing(empty_scene, edit, message):
    obj = _renamed_rig()
    bpy.ops.icap.fill_bone_map()
    next(r for r in obj.icap_bone_map if r.role == "index_middle").bone = "Index Mid (R)"
    for r in obj.icap_bone_map:
        r.bone = edit.get(r.role, r.bone)
    with pytest.raises(RuntimeError, match=message.replace("(", r"\(").replace(")", r"\)")):
        bpy.ops.icap.bind_armature(preset="CUSTOM")
    _nothing_written(obj)


def test_an_empty_list_or_a_row_that_is_no_hand_bone_is_refused(empty_scene):
    obj = _renamed_rig()
    with pytest.raises(RuntimeError, match="the list is empty"):
        bpy.ops.icap.bind_armature(preset="CUSTOM")
    bpy.ops.icap.fill_bone_map()
    obj.icap_bone_map[3].role = "wrist_thing"
    with pytest.raises(RuntimeError, match="not hand bones: 'wrist_thing'"):
        bpy.ops.icap.bind_armature(preset="CUSTOM")
    _nothing_written(obj)


def test_bind_with_a_mesh_active_says_what_to_make_active(empty_scene):
    """The poll names what is missing (it said only Blender's 'poll() failed, context is incorrect')."""
    bpy.ops.mesh.primitive_cube_add()
    for op in (bpy.ops.icap.bind_armature, bpy.ops.icap.fill_bone_map):
        with pytest.raises(RuntimeError, match="Make an armature active"):
            op()
