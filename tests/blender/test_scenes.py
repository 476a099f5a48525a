"""The scenes animators really make (issue 18), each judged by what the viewport shows: world
positions and radii of the proxy spheres from the evaluated scene, frame by frame (tests/blender/
scenes.py), never by the solver's own report.  A prop sits 3 mm above the captured plate under the
index fingertip, so the captured motion goes into it (checked) and the resimulation must not
(proxy spheres never more than 0.5 mm inside)."""

import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes as sc  # noqa: E402
from mathutils import Euler, Matrix  # noqa: E402

from icap_addon import ownership, workflow  # noqa: E402

MM = 1e-3


def _capture_and_resim_depth(hand, judge, scale=1.0):
    """(max depth with the capture action playing, with the resimulated one) over the take's frames."""
    resim = hand.animation_data.action
    capture = ownership.capture_action(hand)
    frames = sc.frames_of(resim)
    d_resim = sc.over_frames(hand, frames, judge).max()
    hand.animation_data.action = capture
    d_capture = sc.over_frames(hand, frames, judge).max()
    hand.animation_data.action = resim
    return d_capture / scale, d_resim / scale


def _resimulate(hand, *props):
    sc.activate(hand, *props)
    assert bpy.ops.icap.resimulate() == {"FINISHED"}


def _assert_stopped(hand, judge, scale=1.0):
    d_cap, d_res = _capture_and_resim_depth(hand, judge, scale)
    assert d_cap > 1.5 * MM, f"the captured motion should go {d_cap / MM:.2f} mm into the prop: misplaced test"
    assert d_res <= 0.5 * MM, f"a proxy sphere is {d_res / MM:.2f} mm inside the prop"
    assert d_res > -1.0 * MM, f"the finger no longer reaches the prop ({-d_res / MM:.2f} mm away)"


@pytest.mark.parametrize("how", ["parented", "moved"])
@pytest.mark.parametrize("when", ["before", "after"])
def test_hand_parented_to_a_moved_rotated_empty(empty_scene, when, how):
    """The hand under an empty moved and turned, or itself moved and turned (before or after Import):
    the prop placed under the fingertip as the viewport shows it stops the finger there."""
    hand = sc.add_hand()
    G = Matrix.Translation((0.3, -0.2, 0.5)) @ Euler((0.3, 0.2, 1.0)).to_matrix().to_4x4()
    parent = bpy.data.objects.new("Rig root", None)
    empty_scene.collection.objects.link(parent)
    parent.matrix_world = G

    def place():
        if how == "parented":
            hand.parent = parent  # matrix_parent_inverse identity: the hand at G
        else:
            hand.matrix_world = G
        bpy.context.view_layer.update()

    if when == "before":
        place()
    sc.import_and_estimate(hand)
    if when == "after":
        place()
    cube = sc.box(0.02, np.array(G))
    _resimulate(hand, cube)
    _assert_stopped(hand, sc.box_depth(cube))


def test_armature_scaled_ten_times(empty_scene):
    hand = sc.add_hand()
    hand.scale = (10, 10, 10)
    sc.import_and_estimate(hand)
    cube = sc.box(0.02, scale=10.0)
    _resimulate(hand, cube)
    _assert_stopped(hand, sc.box_depth(cube), scale=10.0)


def test_24_fps_scene_keeps_its_rate_and_the_take_its_duration(empty_scene):
    """At 24 fps the 1.6 s take is keyed on 24 fps frames (the scene's rate unchanged); the pose at a
    scene time is the one a 500 fps scene shows at that time (sub-frame accurate resampling)."""

    def tip_at(fps, frame):
        bpy.ops.wm.read_homefile(use_empty=True, app_template="")
        bpy.context.scene.render.fps = fps
        hand = sc.add_hand()
        sc.import_and_estimate(hand)
        assert bpy.context.scene.render.fps == fps
        bpy.context.scene.frame_set(frame)
        return hand, sc.spheres(hand)[0]

    hand, at24 = tip_at(24, 13)  # t = 0.5 s
    fr = ownership.capture_action(hand).frame_range
    duration = (fr[1] - fr[0]) / 24
    assert duration == pytest.approx(799 / 500, abs=1 / 24)
    assert bpy.context.scene.frame_end == int(np.ceil(fr[1]))
    cube = sc.box(0.02)
    _resimulate(hand, cube)
    assert bpy.context.scene.render.fps == 24
    _assert_stopped(hand, sc.box_depth(cube))
    _, at500 = tip_at(500, 251)  # t = 0.5 s
    assert np.abs(at24 - at500).max() < 0.05 * MM


def test_key_every_sample_gives_sub_frame_keys(empty_scene):
    empty_scene.render.fps = 24
    hand = sc.add_hand()
    sc.activate(hand)
    assert bpy.ops.icap.import_capture(filepath=str(sc.SAMPLE), every_sample=True) == {"FINISHED"}
    bpy.context.scene.frame_set(13)
    a = sc.spheres(hand)[0]
    act = ownership.capture_action(hand)
    bag = act.layers[0].strips[0].channelbag(act.slots[0])
    fc = bag.fcurves[0]
    assert len(fc.keyframe_points) == 800
    co = np.empty(1600)
    fc.keyframe_points.foreach_get("co", co)
    np.testing.assert_allclose(np.diff(co[0::2]), 24 / 500, rtol=1e-4)
    bpy.ops.wm.read_homefile(use_empty=True, app_template="")
    bpy.context.scene.render.fps = 500
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    bpy.context.scene.frame_set(251)
    assert np.abs(a - sc.spheres(hand)[0]).max() < 0.01 * MM


def test_scene_unit_scale(empty_scene):
    """With unit scale 0.01 (1 unit = 1 cm) the hand is 19 units long and the take moves in the same
    places, in metres, as at unit scale 1."""
    empty_scene.render.fps = 500
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    bpy.context.scene.frame_set(300)
    metres = sc.spheres(hand)
    bpy.ops.wm.read_homefile(use_empty=True, app_template="")
    bpy.context.scene.render.fps = 500
    bpy.context.scene.unit_settings.scale_length = 0.01
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    bpy.context.scene.frame_set(300)
    cm = sc.spheres(hand)
    np.testing.assert_allclose(cm[0] * 0.01, metres[0], atol=1e-6)
    np.testing.assert_allclose(cm[1] * 0.01, metres[1], atol=1e-7)
    cube = sc.box(0.02, scale=100.0)
    _resimulate(hand, cube)
    _assert_stopped(hand, sc.box_depth(cube), scale=100.0)


def test_scene_start_moved_between_steps(empty_scene):
    hand = sc.add_hand()
    sc.activate(hand)
    assert bpy.ops.icap.import_capture(filepath=str(sc.SAMPLE)) == {"FINISHED"}
    empty_scene.frame_start = 200
    assert bpy.ops.icap.estimate() == {"FINISHED"}
    capture = ownership.capture_action(hand)
    bag = capture.layers[0].strips[0].channelbag(capture.slots[0])
    starts = {fc.data_path.split("]")[-1]: fc.keyframe_points[0].co[0] for fc in bag.fcurves}
    assert set(starts.values()) == {1.0}, starts  # θr, C and the rotations start together
    events = [m.frame for m in empty_scene.timeline_markers if m.name.startswith("icap ")]
    assert events and max(events) < 60
    cube = sc.box(0.02)
    empty_scene.frame_start = 5
    _resimulate(hand, cube)
    assert hand.animation_data.action.frame_range[0] == pytest.approx(1.0)  # on the capture, not Scene Start
    _assert_stopped(hand, sc.box_depth(cube))


def test_renamed_action_and_bone(empty_scene):
    """Renaming the capture action keeps the animator's compliance edits in use; a renamed bone is
    still animated (found by its hinges) and estimated."""
    hand = sc.add_hand()
    hand.pose.bones["index_distal"].name = "F_index.03.R"
    sc.import_and_estimate(hand)
    capture = ownership.capture_action(hand)
    capture.name = "my take"
    scene = bpy.context.scene
    qs = []
    for f in (5, 25):
        scene.frame_set(f)
        qs.append(np.array(hand.pose.bones["F_index.03.R"].rotation_quaternion))
    assert np.abs(qs[0] - qs[1]).max() > 0.01  # animated
    assert "icap_compliance" in hand.pose.bones["F_index.03.R"]
    cube = sc.box(0.02)
    _resimulate(hand, cube)
    soft = sc.over_frames(hand, range(1, 39), lambda c, r: c)
    bag = capture.layers[0].strips[0].channelbag(capture.slots[0])
    for fc in bag.fcurves:
        if fc.data_path == 'pose.bones["F_index.03.R"]["icap_compliance"]':
            co = np.empty(2 * len(fc.keyframe_points))
            fc.keyframe_points.foreach_get("co", co)
            co[1::2] *= 0.05
            fc.keyframe_points.foreach_set("co", co)
    _resimulate(hand, cube)
    stiff = sc.over_frames(hand, range(1, 39), lambda c, r: c)
    assert np.abs(soft - stiff).max() > 0.1 * MM  # the edit was used, not re-estimated away


def test_a_bone_without_its_hinges_is_an_error_before_anything_is_written(empty_scene):
    hand = sc.add_hand()
    del hand.pose.bones["index_distal"]["icap_dofs"]
    hand.pose.bones["index_distal"].name = "renamed"
    before = sc.snapshot()
    with pytest.raises(RuntimeError, match="no bone carrying the hinges of 'index_distal'"):
        bpy.ops.icap.import_capture(filepath=str(sc.SAMPLE))
    assert sc.snapshot() == before


def test_estimate_after_resimulate_and_after_reload(empty_scene, tmp_path):
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    cube = sc.box(0.02)
    _resimulate(hand, cube)
    assert bpy.ops.icap.estimate() == {"FINISHED"}
    assert hand.animation_data.action.get("icap_role") == "resimulated"  # the playing action stays
    _resimulate(hand, cube)
    path = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    hand, cube = bpy.data.objects["iCap Hand"], bpy.data.objects["Box"]
    sc.activate(hand)
    assert bpy.ops.icap.estimate() == {"FINISHED"}
    _resimulate(hand, cube)
    assert bpy.ops.icap.estimate() == {"FINISHED"}
    _assert_stopped(hand, sc.box_depth(cube))


def test_clear_removes_only_what_the_active_hand_owns(empty_scene):
    a = sc.add_hand("Hand A")
    mine = bpy.data.actions.new("my pose")  # the animator's own action on hand A, before iCap
    a.animation_data_create().action = mine
    sc.import_and_estimate(a)
    b = sc.add_hand("Hand B")
    b.location = (0, 0.3, 0)
    sc.import_and_estimate(b)
    bpy.ops.mesh.primitive_cube_add(size=0.04, location=(0.15, 0.333, sc.TOP - 0.02))
    box = bpy.context.active_object
    box.rotation_mode = "XYZ"
    bpy.ops.rigidbody.object_add()
    box.rigid_body.type = "ACTIVE"
    bpy.ops.mesh.primitive_plane_add(size=0.5, location=(0.15, 0.333, sc.TOP - 0.04))
    floor = bpy.context.active_object
    _resimulate(b, box, floor)
    user = bpy.data.actions.new("iCapture_walk_v3")
    user.use_fake_user = True
    empty_scene.timeline_markers.new("icap review", frame=3)
    b_things = sc.snapshot()
    sc.activate(a)
    assert bpy.ops.icap.clear() == {"FINISHED"}
    after = sc.snapshot()
    assert "iCapture_walk_v3" in after["actions"] and ("icap review", 3) in after["markers"]
    a_id = a["icap_id"]
    assert not [n for n, v in b_things["actions"].items() if v[0].get("icap_owner") == a_id and n in after["actions"]]
    for n, v in b_things["actions"].items():
        if v[0].get("icap_owner") != a_id:
            assert after["actions"][n] == v, n  # B's actions (the box's too) untouched
    b_markers = [tuple(x) for x in json.loads(b["icap_markers"])]
    assert b_markers and set(b_markers) <= set(after["markers"])
    assert len([m for m in b_things["markers"] if m[0].startswith("icap plate")]) == 2  # A's and B's
    assert len([m for m in after["markers"] if m[0].startswith("icap plate")]) == 1  # B's only
    assert [o for o in after["objects"] if o.startswith("iCap Hand B marker")]
    assert not [o for o in after["objects"] if o.startswith(("iCap Hand A marker", "iCap Hand A sensor"))]
    assert "icap_capture" not in a and "icap_capture" in b
    assert a.animation_data.action == mine  # put back
    assert box.rigid_body.kinematic  # B's resimulation still plays on the box
    sc.activate(b)
    assert bpy.ops.icap.clear() == {"FINISHED"}
    assert not box.rigid_body.kinematic  # put back as the user had it
    assert box.rotation_mode == "XYZ" and box.animation_data.action is None
    assert np.allclose(np.array(box.matrix_world.translation), (0.15, 0.333, sc.TOP - 0.02), atol=1e-6)
    assert "iCapture_walk_v3" in bpy.data.actions


def test_active_rigid_body_prop_plays_back_icaps_motion(empty_scene):
    empty_scene.render.fps = 500
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    bpy.ops.mesh.primitive_cube_add(size=0.04, location=(0.15, 0.033, sc.TOP - 0.02))
    box = bpy.context.active_object
    bpy.ops.rigidbody.object_add()
    box.rigid_body.type = "ACTIVE"
    box.rigid_body.mass = 0.05
    sc.activate(hand, box)  # no floor: it falls, unless iCap's keys are not what plays
    run = workflow.resimulate(bpy.context, hand, [box])
    assert box.rigid_body.kinematic and any("set to Animated" in i for i in run.issues)
    scene = bpy.context.scene
    start = box.matrix_world.translation.copy()
    drops = []
    for k in (0, 100, 300, 600):
        scene.frame_set(1 + k)
        P = run.result.body_poses[k, 0]
        drops.append(start.z - box.matrix_world.translation.z)
        expect = P[:3, :3] @ np.array(start) + P[:3, 3]
        np.testing.assert_allclose(np.array(box.matrix_world.translation), expect, atol=1e-5)
    assert drops[-1] > 0.1  # it fell as iCap computed (free fall: 1.6 m in 0.6 s... held by the finger less)


@pytest.mark.parametrize("kind", ["two-sided", "facing down"])
def test_sheets(empty_scene, kind):
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    s = sc.sheet(0.03, flipped_copy=kind == "two-sided", facing_down=kind == "facing down")
    sc.activate(hand, s)
    run = workflow.resimulate(bpy.context, hand, [s])
    assert any("'Sheet'" in i and "open surface" in i for i in run.issues), run.issues
    if kind == "two-sided":
        assert any("'Sheet' cleaned" in i and "flipped duplicate" in i for i in run.issues), run.issues
    assert len(s.data.polygons) == (2 if kind == "two-sided" else 1)  # the user's mesh untouched
    _assert_stopped(hand, sc.sheet_depth(s))


def test_a_mirrored_prop_is_solid_as_shown(empty_scene):
    """A prop mirrored by a negative scale: its triangles' winding turns with the mirror, so its
    normals point out as drawn (no 'inward' warning, which would send the user to recalculate a mesh
    that is fine), and the hand stops on it."""
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    cube = sc.box(0.02, name="Mirrored")
    cube.scale = (-1.0, 1.0, 1.0)
    bpy.context.view_layer.update()
    run = workflow.resimulate(bpy.context, hand, [cube])
    assert not any("inward" in i for i in run.issues), run.issues
    _assert_stopped(hand, sc.box_depth(cube))


def _refused(match):
    """Resimulate refused with ``match`` in its error, and nothing in the scene changed."""
    before = sc.snapshot()
    with pytest.raises(RuntimeError, match=match):
        bpy.ops.icap.resimulate()
    assert sc.snapshot() == before


def test_a_hand_whose_scale_changes_during_the_take_is_refused(empty_scene):
    """The hand keyed from scale 1 to 1.3 over the take: the solver's hand has one size, so Resimulate
    refuses, naming the armature and where (it had divided every frame by the first frame's scale:
    fingers 50 mm off in a frame)."""
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    cube = sc.box(0.02)
    for frame, k in ((1, 1.0), (39, 1.3)):
        hand.scale = (k,) * 3
        hand.keyframe_insert("scale", frame=frame)
    sc.activate(hand, cube)
    _refused(f"armature {hand.name!r}: its world scale changes over the take")


def test_a_prop_whose_scale_changes_during_the_take_is_refused(empty_scene):
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    cube = sc.box(0.02, name="Growing")
    for frame, k in ((1, 1.0), (39, 1.3)):
        cube.scale = (k,) * 3
        cube.keyframe_insert("scale", frame=frame)
    sc.activate(hand, cube)
    _refused("'Growing' changes its scale during the take")


def test_a_prop_that_changes_shape_is_refused(empty_scene):
    """A box whose top a shape key raises 6 mm over frames 10-20: the surface at the first frame would
    have been simulated all through (the finger 6 mm inside the box the viewport shows)."""
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    cube = sc.box(0.02, name="Swelling")
    cube.shape_key_add(name="Basis")
    key = cube.shape_key_add(name="Up")
    for v, kv in zip(cube.data.vertices, key.data):
        if v.co.z > 0:
            kv.co.z += 0.006 / cube.scale.z
    for frame, value in ((10, 0.0), (20, 1.0)):
        key.value = value
        key.keyframe_insert("value", frame=frame)
    sc.activate(hand, cube)
    _refused("'Swelling' changes its shape during the take")


def test_a_text_object_is_a_prop_and_an_empty_is_said_to_be_left_out(empty_scene, capfd):
    """A selected Text object collides as its surface (a text under the fingertip stops it); a selected
    empty (nothing to collide with) is named as left out instead of silently skipped."""
    from icap_addon import operators

    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    bpy.ops.object.text_add()
    text = bpy.context.active_object
    text.data.extrude = 0.02  # a solid slab of letters
    text.data.size = 0.08
    cube = sc.box(0.02)  # where the letters' slab is put: its top where the box's is
    empty = bpy.data.objects.new("Marker", None)
    empty_scene.collection.objects.link(empty)
    sc.activate(hand, text, empty)
    props, left = operators._props(bpy.context)
    assert props == [text] and left == [empty]
    bpy.data.objects.remove(cube)
    capfd.readouterr()
    assert bpy.ops.icap.resimulate() == {"FINISHED"}
    assert "left out 'Marker': no surface to collide with" in capfd.readouterr().out


def test_dirty_mesh_is_cleaned_for_the_solver_with_a_warning(empty_scene):
    """A cube with a zero-area triangle, duplicated vertices, a loose vertex and inward normals."""
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    cube = sc.box(0.02, name="Dirty")
    me = cube.data
    v = [tuple(x.co) for x in me.vertices]
    f = [tuple(p.vertices)[::-1] for p in me.polygons]  # inward
    n = len(v)
    v += [v[0], (0.0, 0.0, 0.0), v[1]]  # a duplicate, a loose one (inside), the second corner again
    f += [(0, 1, n + 2)]  # zero area (two corners coincide)
    dirty = bpy.data.meshes.new("dirty")
    dirty.from_pydata(v, [], f)
    cube.data = dirty
    polys = len(dirty.polygons)
    run = workflow.resimulate(bpy.context, hand, [cube])
    text = " ".join(run.issues)
    assert "'Dirty' cleaned for the solver" in text and "zero-area" in text and "loose" in text
    assert "'Dirty': its normals point inward" in text
    assert len(cube.data.polygons) == polys  # the user's mesh untouched
    bpy.context.view_layer.objects.active = hand
    _assert_stopped(hand, sc.box_depth(cube))


def test_a_failing_operator_leaves_the_scene_as_it_was(empty_scene):
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    cube = sc.box(0.02)
    hand.scale = (1, 2, 1)  # non-uniform: refused
    sc.activate(hand, cube)
    before = sc.snapshot()
    with pytest.raises(RuntimeError, match=f"armature {hand.name!r} is scaled non-uniformly"):
        bpy.ops.icap.resimulate()
    assert sc.snapshot() == before
    hand.scale = (-1, 1, 1)  # mirrored (a right hand made left by a negative scale): refused, not run
    before = sc.snapshot()
    with pytest.raises(RuntimeError, match=f"armature {hand.name!r} is mirrored in the world"):
        bpy.ops.icap.resimulate()
    assert sc.snapshot() == before
    hand.scale = (1, 1, 1)
    ownership.capture_action(hand)["icap_role"] = "user's now"
    before = sc.snapshot()
    with pytest.raises(RuntimeError, match="no capture action of its own"):
        bpy.ops.icap.estimate()
    assert sc.snapshot() == before


def test_cancelling_a_long_resimulate_leaves_the_scene_unchanged(empty_scene):
    empty_scene.render.fps = 500
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    cube = sc.box(0.02)
    sc.activate(hand, cube)
    before = sc.snapshot()
    seen = []
    with pytest.raises(workflow.Cancelled):
        workflow.resimulate(
            bpy.context, hand, [cube], on_frame=lambda k, T: seen.append(k), cancel=lambda: len(seen) > 50
        )
    assert 50 < len(seen) < 800
    assert sc.snapshot() == before


def test_feels_like_blender(empty_scene):
    """File › Import entry, poll messages, one-line tooltips, re-import replacing its own empties, the
    joints list, actions named after hand and prop, the contact forces baked for the graph and the
    overlay (its segments start at the proxy spheres the viewport shows)."""
    from icap_addon import operators, overlay

    draw_funcs = bpy.types.TOPBAR_MT_file_import._dyn_ui_initialize()
    assert any(getattr(f, "__name__", "") == "menu_import" for f in draw_funcs)
    for cls in operators.classes:
        if issubclass(cls, bpy.types.Operator):
            assert "\n" not in (cls.bl_description if hasattr(cls, "bl_description") else cls.__doc__ or ""), cls
    with pytest.raises(RuntimeError, match="Make an armature active"):
        bpy.ops.icap.estimate()
    hand = sc.add_hand()
    with pytest.raises(RuntimeError, match="Import a capture onto this hand first"):
        bpy.ops.icap.estimate()
    sc.import_and_estimate(hand)
    sc.import_and_estimate(hand)  # again: its own empties replaced, not doubled
    assert sum(o.name.startswith("iCap Hand marker ") for o in bpy.data.objects) == 25
    assert sum(o.name.startswith("iCap Hand sensor ") for o in bpy.data.objects) == 1
    rows = {r.name: r for r in hand.icap_joints}
    assert len(rows) == 24 and any(r.flagged and r.reason for r in rows.values())
    mcp = rows["index_proximal.flex"]  # a valid estimate shows its 90 % interval, as the events store it
    assert not mcp.flagged and mcp.low < mcp.compliance < mcp.high
    stored = json.loads(hand["icap_events"])[0]["interval"]
    j = list(rows).index("index_proximal.flex")
    assert np.allclose(stored[2 * j : 2 * j + 2], (mcp.low, mcp.high), rtol=1e-6)
    cube = sc.box(0.02)
    _resimulate(hand, cube)
    assert hand.animation_data.action.name == "iCap Hand resimulated"
    bpy.context.scene.frame_set(20)
    force = np.array(hand["icap_contact_force"])
    vec = np.array(hand[overlay.VECTOR_PROP]).reshape(-1, 3)
    assert force.max() > 0.05  # N: the finger presses on the box
    np.testing.assert_allclose(np.linalg.norm(vec, axis=1), force, rtol=1e-3, atol=1e-4)
    seg = overlay.force_segments(bpy.context.scene)
    centres, _ = sc.spheres(hand)
    assert len(seg) and all(np.min(np.linalg.norm(centres - s[0], axis=1)) < 1e-9 for s in seg)
    assert bpy.ops.icap.clear() == {"FINISHED"}
    assert len(hand.icap_joints) == 0 and "icap_contact_force" not in hand


def test_lcp_failed_frames_are_timeline_markers_of_the_hand(empty_scene):
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    cube = sc.box(0.02)
    sc.activate(hand, cube)
    job = workflow.prepare_resimulation(bpy.context, hand, [cube])
    res = workflow.run_resimulation(job)
    res.failed_frames = [100, 101, 102, 400]  # two runs of failed frames
    workflow.write_resimulation(bpy.context, job, res)
    marks = sorted(m.frame for m in bpy.context.scene.timeline_markers if m.name == "icap LCP failed")
    assert marks == [round(1 + 100 * 24 / 500), round(1 + 400 * 24 / 500)]


def test_hand_under_an_animated_parent(empty_scene):
    """The parent lowers the hand 4 mm during the take: the solver follows it frame by frame."""
    hand = sc.add_hand()
    parent = bpy.data.objects.new("Mover", None)
    empty_scene.collection.objects.link(parent)
    hand.parent = parent
    sc.import_and_estimate(hand)
    end = bpy.context.scene.frame_end
    for frame, x in ((1, 0.0), (end, -0.004)):
        parent.location = (0.0, 0.0, x)
        parent.keyframe_insert("location", index=2, frame=frame)
    cube = sc.box(0.02)
    _resimulate(hand, cube)
    _assert_stopped(hand, sc.box_depth(cube))


def test_headless_resimulate_prints_progress_lines(empty_scene, capfd):
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    cube = sc.box(0.02)
    capfd.readouterr()
    _resimulate(hand, cube)
    err = capfd.readouterr().err
    assert "iCap: resimulating frame 1/800" in err and "iCap: resimulating frame 800/800" in err


def test_an_animated_prop_pushes_the_finger_as_it_moves(empty_scene):
    """The box under the fingertip rises 4 mm during the take (its own keys): the solver follows its
    evaluated world frame by frame as a kinematic body, so the finger is pushed up with it (simulated
    where it stood at the first frame, the fingertip ended ~4 mm inside)."""
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    cube = sc.box(0.02)
    end = bpy.context.scene.frame_end
    z0 = cube.location.z
    for frame, dz in ((1, 0.0), (end, 0.004)):
        cube.location.z = z0 + dz
        cube.keyframe_insert("location", index=2, frame=frame)
    _resimulate(hand, cube)
    _assert_stopped(hand, sc.box_depth(cube))
    assert ownership.OWNER not in cube.animation_data.action  # the prop keeps its own animation


def test_resimulate_before_estimate_says_it_estimated_now(empty_scene):
    """Resimulate straight after Import estimates on the fly; its run says so (nothing baked), and after
    Estimate it does not."""
    hand = sc.add_hand()
    sc.activate(hand)
    assert bpy.ops.icap.import_capture(filepath=str(sc.SAMPLE)) == {"FINISHED"}
    cube = sc.box(0.02)
    sc.activate(hand, cube)
    job = workflow.prepare_resimulation(bpy.context, hand, [cube])
    assert workflow.ESTIMATED_NOW in job.issues, job.issues
    sc.activate(hand)
    assert bpy.ops.icap.estimate() == {"FINISHED"}
    sc.activate(hand, cube)
    assert workflow.ESTIMATED_NOW not in workflow.prepare_resimulation(bpy.context, hand, [cube]).issues


def _skin_world(skin):
    dg = bpy.context.evaluated_depsgraph_get()
    ev = skin.evaluated_get(dg)
    me = ev.to_mesh()
    v = np.array([x.co for x in me.vertices])
    ev.to_mesh_clear()
    M = np.array(ev.matrix_world)
    return v @ M[:3, :3].T + M[:3, 3]


def test_the_hand_has_a_skin_that_follows_its_bones_and_stays_out_of_the_prop(empty_scene):
    """Add Hand makes a skinned surface (an Armature modifier, a vertex group a bone); at every frame
    of a resimulation against a box the capture goes into, each evaluated skin vertex lies inside the
    evaluated proxies' union (the weights follow the bones) and none is > 0.5 mm inside the box (judged
    by the box's own signed distance); selected with the box it is not taken as a prop; Clear keeps it."""
    hand = sc.add_hand()
    skins = [o for o in ownership.owned(hand, bpy.data.objects) if o.get(ownership.ROLE) == "skin"]
    assert len(skins) == 1
    skin = skins[0]
    assert skin.modifiers[0].type == "ARMATURE" and skin.modifiers[0].object == hand
    assert {g.name for g in skin.vertex_groups} == {b.name for b in hand.data.bones}
    sc.import_and_estimate(hand)
    cube = sc.box(0.02)
    sc.activate(hand, cube, skin)
    from icap_addon import operators

    props, own = operators._props(bpy.context)
    assert props == [cube] and [o.name for o in own] == ["iCap Hand skin"]  # the hand's skin is not a prop
    _resimulate(hand, cube, skin)
    box = sc.box_depth(cube)
    worst_union, worst_box = -np.inf, -np.inf
    for f in sc.frames_of(hand.animation_data.action)[::2]:
        bpy.context.scene.frame_set(int(f))
        X = _skin_world(skin)
        c, r = sc.spheres(hand)
        outside_union = (np.linalg.norm(X[:, None] - c[None], axis=2) - r[None]).min(axis=1)
        worst_union = max(worst_union, outside_union.max())
        worst_box = max(worst_box, box(X, np.zeros(len(X))).max())
    print(f"\nskin: {worst_union * 1e3:.3f} mm outside the proxies at worst, {worst_box * 1e3:.3f} mm into the box")
    assert worst_union <= 2e-4 and worst_box <= 0.5 * MM
    assert bpy.ops.icap.clear() == {"FINISHED"} and skin.name in bpy.data.objects


def _proxy_centres(hand, frames):
    """(K, P, 3) the evaluated proxy spheres' centres at scene ``frames`` with the action assigned now."""
    return sc.over_frames(hand, frames, lambda c, r: c)


def test_a_frame_range_keys_both_ends_and_keeps_the_capture_around_it(empty_scene):
    """Start/End 10..30 (a box under the fingers): the resimulated action has keys on frames 10 and 30
    and every frame between; before 10 and after 30 the viewport shows the capture exactly (the hand was
    frozen at the range's end poses, and the keys were 11..29).  A range of one frame is resimulated
    (it was refused); Start/End 0 take the scene's range."""
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    capture = ownership.capture_action(hand)
    frames = sc.frames_of(capture)
    captured = _proxy_centres(hand, frames)
    cube = sc.box(0.02)
    settings = empty_scene.icap
    settings.frame_start, settings.frame_end = 10, 30
    sc.activate(hand, cube)
    run = workflow.resimulate(bpy.context, hand, [cube])
    keyed = np.asarray(run.key_frames)
    assert keyed[0] == 10 and keyed[-1] == 30 and len(keyed) == 21, keyed
    resim = _proxy_centres(hand, frames)
    outside = (frames < 10) | (frames > 30)
    assert outside.sum() >= 15
    np.testing.assert_allclose(resim[outside], captured[outside], atol=1e-9)
    assert np.abs(resim[~outside] - captured[~outside]).max() > 1e-4  # the range itself resimulated
    forces = sc.over_frames(hand, frames, lambda c, r: np.array(hand["icap_contact_force"]))
    assert forces[~outside].max() > 0 and not forces[(frames < 9) | (frames > 31)].any()  # none held around it
    first, last = capture.frame_range
    said = f"frames {first:g}-9 and 31-{last:g}, outside the resimulated range 10-30, keep the captured motion"
    assert any(said in i for i in run.issues), run.issues
    settings.frame_start, settings.frame_end = 20, 20
    run = workflow.resimulate(bpy.context, hand, [cube])
    assert list(run.key_frames) == [20.0], run.key_frames
    settings.frame_start = settings.frame_end = 0
    empty_scene.frame_start, empty_scene.frame_end = 5, 20
    run = workflow.resimulate(bpy.context, hand, [cube])
    assert run.key_frames[0] == 5 and run.key_frames[-1] == 20, run.key_frames


def test_the_hands_own_skin_is_not_a_prop(empty_scene, capfd):
    """A mesh the hand's armature deforms (a character's skin) selected as the only prop: refused with
    its name (the fingers would start inside it); beside a real prop it is left out, said, and the run
    goes on against the prop alone."""
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    bpy.ops.mesh.primitive_cube_add(size=0.3, location=(0.1, 0.0, 0.0))
    skin = bpy.context.active_object
    skin.name = "Character Skin"
    skin.modifiers.new("Armature", "ARMATURE").object = hand
    sc.activate(hand, skin)
    with pytest.raises(RuntimeError, match=r"the selected meshes \('Character Skin'\) are the hand's own"):
        bpy.ops.icap.resimulate()
    cube = sc.box(0.02)
    sc.activate(hand, skin, cube)
    capfd.readouterr()
    assert bpy.ops.icap.resimulate() == {"FINISHED"}
    out = capfd.readouterr().out
    assert "left out the hand's own meshes 'Character Skin'" in out, out
    _assert_stopped(hand, sc.box_depth(cube))
