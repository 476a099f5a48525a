"""The hand rig in Blender against the solver's own kinematics."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes as sc  # noqa: E402

import solver  # noqa: E402
from icap_addon import bake, convert, ownership, rig  # noqa: E402

from helpers import SHARED_DATA  # noqa: E402


def test_register_and_unregister_twice():
    import icap_addon

    was = hasattr(bpy.types.Scene, "icap")  # the session's registration (conftest), if a test made it
    if was:
        icap_addon.unregister()
    try:
        for _ in range(2):
            icap_addon.register()
            assert hasattr(bpy.ops.icap, "add_hand")
            icap_addon.unregister()
        assert "ICAP_OT_add_hand" not in dir(bpy.types)
        assert not hasattr(bpy.types.Scene, "icap")
    finally:
        if was:
            icap_addon.register()


def test_add_hand_builds_the_default_hand(empty_scene):
    assert bpy.ops.icap.add_hand() == {"FINISHED"}
    obj = bpy.context.active_object
    model = solver.default_hand()
    groups = convert.bone_groups(model)
    assert obj.type == "ARMATURE" and len(obj.data.bones) == len(groups) == 18
    back = rig.hand_model(obj)
    assert back.names == model.names
    np.testing.assert_allclose(back.offsets, model.offsets, atol=1e-12)
    assert list(obj.pose.bones["index_proximal"][rig.DOFS_PROP]) == ["index_proximal.abd", "index_proximal.flex"]
    # abduction about link z = bone z; flexion about link y = bone −x (bone X is −link y)
    np.testing.assert_allclose(list(obj.pose.bones["index_proximal"][rig.AXES_PROP]), [0, 0, 1, -1, 0, 0], atol=1e-12)
    assert len(obj.pose.bones["index_distal"][rig.RADII_PROP]) == 2
    children = [o for o in bpy.data.objects if o.parent == obj and o.type == "MESH"]  # renderable by default
    proxies = [o for o in children if o.get("icap_role") == "proxy"]
    assert [o.get("icap_role") for o in children if o not in proxies] == ["skin"]  # and a skinned surface
    assert len(proxies) == len(model.proxies)
    # the proxies sit where the solver puts them
    frames = solver.forward_kinematics(model, np.zeros(model.n))
    for k, s in enumerate(model.proxies):
        e = bpy.data.objects[f"{obj.name} proxy {k:02d}"]
        np.testing.assert_allclose(
            np.array(e.matrix_world.translation), solver.transform_points(frames[s.link], s.center), atol=1e-6
        )


def test_add_hand_with_sphere_empties_puts_them_on_the_proxies_at_any_pose(empty_scene, rng):
    assert bpy.ops.icap.add_hand(proxy_meshes=False) == {"FINISHED"}
    obj = bpy.context.active_object
    model = solver.default_hand()
    theta, _ = sc.pose_randomly(obj, model, rng)
    frames = solver.forward_kinematics(model, theta)
    for k, s in enumerate(model.proxies):
        e = bpy.data.objects[f"{obj.name} proxy {k:02d}"]
        assert e.type == "EMPTY" and e.empty_display_size == pytest.approx(s.radius)
        np.testing.assert_allclose(
            np.array(e.matrix_world.translation), solver.transform_points(frames[s.link], s.center), atol=1e-6
        )


def test_posed_rig_matches_solver_forward_kinematics(empty_scene, rng):
    bpy.ops.icap.add_hand()
    obj = bpy.context.active_object
    model = rig.hand_model(obj)
    theta, groups = sc.pose_randomly(obj, model, rng)
    mats = {b: np.array(obj.pose.bones[b].matrix) for b, _ in groups}
    frames = solver.forward_kinematics(model, theta)
    for link, T in convert.link_frames_from_bones(model, groups, mats).items():
        np.testing.assert_allclose(T, frames[link], atol=1e-5, err_msg=model.names[link])


def test_an_armature_without_icap_metadata_is_refused(empty_scene):
    data = bpy.data.armatures.new("plain")
    obj = bpy.data.objects.new("plain", data)
    with pytest.raises(ValueError, match="'plain' is not an iCap hand armature"):
        rig.hand_model(obj)


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def test_baked_pose_action_plays_back_the_solver_pose(empty_scene, rng):
    from icap_addon import bake

    bpy.ops.icap.add_hand()
    obj = bpy.context.active_object
    model = rig.hand_model(obj)
    T = 50
    theta = rng.uniform(model.limits[:, 0], model.limits[:, 1], size=(T, model.n))
    action = bake.new_action(obj, "test pose")
    bake.write_pose(action, obj, model, theta, frame_start=1)
    bake.write_bone_property(
        action, obj, model, "icap_compliance", np.tile(np.arange(model.n, dtype=float), (T, 1)) + np.arange(T)[:, None]
    )
    groups = convert.bone_groups(model)
    for k in (0, 17, 49):
        bpy.context.scene.frame_set(k + 1)
        mats = {b: np.array(obj.pose.bones[b].matrix) for b, _ in groups}
        frames = solver.forward_kinematics(model, theta[k])
        for link, Tm in convert.link_frames_from_bones(model, groups, mats).items():
            np.testing.assert_allclose(Tm, frames[link], atol=1e-5)
        j = model.index("index_proximal.flex")
        assert obj.pose.bones["index_proximal"]["icap_compliance"][1] == pytest.approx(j + k)


SAMPLE = __import__("pathlib").Path(__file__).resolve().parents[2] / "icap_addon" / "data" / "sample_stroke.c3d"


def test_workflow_on_the_shipped_sample(empty_scene, tmp_path):
    empty_scene.render.fps = 500  # one scene frame per capture sample
    bpy.ops.icap.add_hand()
    hand = bpy.context.active_object
    assert bpy.ops.icap.import_capture(filepath=str(SAMPLE)) == {"FINISHED"}
    original = hand.animation_data.action
    assert original.name == "iCap Hand capture"
    assert bpy.ops.icap.estimate() == {"FINISHED"}
    scene = bpy.context.scene

    def sample(bone, prop, frame):
        scene.frame_set(frame)
        return np.array(hand.pose.bones[bone][prop]).ravel()

    # baked, animated, and varying: θr follows the motion; C is positive
    assert (
        np.abs(
            sample("index_middle", "icap_theta_r", scene.frame_start + 100)
            - sample("index_middle", "icap_theta_r", scene.frame_start + 500)
        ).max()
        > 0.05
    )
    assert np.all(sample("index_proximal", "icap_compliance", scene.frame_start + 400) > 0)
    assert any(m.name.startswith("icap ") for m in scene.timeline_markers)
    # resimulate against a UV sphere under the stroke
    truth = np.load(SAMPLE.with_suffix(".truth.npz"))
    where = np.nanmean(truth["point"], axis=0)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.03, location=(where[0], where[1], where[2] - 0.025))
    sphere = bpy.context.active_object
    sphere.select_set(True)
    hand.select_set(True)
    bpy.context.view_layer.objects.active = hand
    assert bpy.ops.icap.resimulate() == {"FINISHED"}
    new = hand.animation_data.action
    assert new != original and new.name.startswith("iCap Hand resimulated")
    scene.frame_set(scene.frame_start + 100)
    q1 = np.array(hand.pose.bones["index_middle"].rotation_quaternion)
    scene.frame_set(scene.frame_start + 500)
    q2 = np.array(hand.pose.bones["index_middle"].rotation_quaternion)
    assert np.abs(q1 - q2).max() > 0.01  # the new action moves the hand
    assert original.name in bpy.data.actions  # the capture's action is kept
    # save, reload: properties, events and both actions are still there
    path = tmp_path / "take.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    hand = bpy.data.objects["iCap Hand"]
    assert "icap_events" in hand and "icap_capture" in hand
    assert {a.name.split(".")[0] for a in bpy.data.actions} >= {"iCap Hand capture", "iCap Hand resimulated"}


def test_resimulate_moves_a_rigid_body_mesh_with_an_action_of_its_own(empty_scene):
    """A mesh with an active Rigid Body is a dynamic body: the resimulation writes it an action of its
    own, in which it rests on the floor under it (falling freely it would drop 8 mm in 20 frames), and
    the run goes through the coarse-mesh warning (a cube's 8 vertices are 35 mm apart)."""
    empty_scene.render.fps = 500  # one scene frame per capture sample
    bpy.ops.icap.add_hand()
    hand = bpy.context.active_object
    assert bpy.ops.icap.import_capture(filepath=str(SAMPLE)) == {"FINISHED"}
    assert bpy.ops.icap.estimate() == {"FINISHED"}
    truth = np.load(SAMPLE.with_suffix(".truth.npz"))
    where = np.nanmean(truth["point"], axis=0)
    bpy.ops.mesh.primitive_cube_add(size=0.04, location=(where[0], where[1], where[2] - 0.02))
    cube = bpy.context.active_object
    bpy.ops.rigidbody.object_add()
    cube.rigid_body.type = "ACTIVE"
    cube.rigid_body.mass = 0.05
    bpy.ops.mesh.primitive_plane_add(size=0.5, location=(where[0], where[1], where[2] - 0.04))
    floor = bpy.context.active_object
    for o in (cube, floor, hand):
        o.select_set(True)
    bpy.context.view_layer.objects.active = hand
    assert bpy.ops.icap.resimulate() == {"FINISHED"}
    assert cube.animation_data.action.name.startswith("iCap Hand resimulated Cube")
    scene = bpy.context.scene
    scene.frame_set(scene.frame_start)
    start = np.array(cube.matrix_world.translation)
    scene.frame_set(scene.frame_start + 20)
    assert np.array(cube.matrix_world.translation)[2] == pytest.approx(start[2], abs=1e-3)  # resting on the floor


def test_resimulate_without_a_mesh_is_refused(empty_scene):
    bpy.ops.icap.add_hand()
    with pytest.raises(RuntimeError, match="Select the mesh objects to resimulate against"):
        bpy.ops.icap.resimulate()


def test_importing_a_non_capture_file_is_refused(empty_scene, tmp_path):
    bpy.ops.icap.add_hand()
    junk = tmp_path / "notes.csv"
    junk.write_text("hello\nworld\n")
    before = set(bpy.data.actions.keys())
    with pytest.raises(RuntimeError, match="not a capture CSV"):
        bpy.ops.icap.import_capture(filepath=str(junk))
    assert set(bpy.data.actions.keys()) == before


def test_markers_that_do_not_fit_the_rig_are_refused(empty_scene):
    vicon = SHARED_DATA / "c3d" / "markers_analogs.c3d"
    if not vicon.exists():
        pytest.skip(f"shared C3D not found at {vicon}")
    bpy.ops.icap.add_hand()
    with pytest.raises(RuntimeError, match="has no marker named 'wrist_radial'"):
        bpy.ops.icap.import_capture(filepath=str(vicon))


def test_a_damaged_stored_capture_is_reported_not_raised(empty_scene):
    """A take stored on the hand that lacks a field (an edited or old file) is an error report naming
    the field, through each operator that reads it, not a KeyError traceback."""
    bpy.ops.icap.add_hand()
    hand = bpy.context.active_object
    hand["icap_capture"] = {"times": [0.0, 0.002], "rate": 500.0}
    with pytest.raises(RuntimeError, match="has no field 'theta'"):
        bpy.ops.icap.estimate()
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.active_object
    bpy.context.view_layer.objects.active = hand
    hand.select_set(True)
    cube.select_set(True)
    with pytest.raises(RuntimeError, match="has no field 'theta'"):
        bpy.ops.icap.resimulate()


def test_an_armature_without_dof_metadata_cannot_resimulate(empty_scene):
    data = bpy.data.armatures.new("plain")
    obj = bpy.data.objects.new("plain", data)
    bpy.context.collection.objects.link(obj)
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.active_object
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    cube.select_set(True)
    with pytest.raises(RuntimeError, match="'plain' is not an iCap hand armature"):
        bpy.ops.icap.resimulate()


def test_import_shows_markers_and_sensor_and_clear_removes_them(empty_scene):
    bpy.ops.icap.add_hand()
    bpy.ops.icap.import_capture(filepath=str(SAMPLE))
    names = set(bpy.data.objects.keys())
    assert "iCap Hand sensor plate" in names and sum(n.startswith("iCap Hand marker ") for n in names) == 25
    bpy.ops.icap.estimate()
    assert bpy.ops.icap.clear() == {"FINISHED"}
    hand = bpy.data.objects["iCap Hand"]
    assert "icap_capture" not in hand and "icap_theta_r" not in hand.pose.bones["index_middle"]
    assert not any(n.startswith(("iCap Hand marker ", "iCap Hand sensor ")) for n in bpy.data.objects.keys())
    assert not any(a.name.startswith("iCap") for a in bpy.data.actions)
    assert "iCap Hand" in bpy.data.objects  # the rig itself stays


def test_scene_settings_drive_import_and_the_resimulated_frame_range(empty_scene):
    empty_scene.render.fps = 500  # one scene frame per capture sample
    bpy.ops.icap.add_hand()
    hand = bpy.context.active_object
    bpy.ops.icap.import_capture(filepath=str(SAMPLE), markers=False)
    s = bpy.context.scene.icap
    assert s.capture_file.endswith("sample_stroke.c3d") and s.capture_rate == pytest.approx(500.0)
    bpy.ops.icap.estimate()
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.03, location=(0.14, 0.03, -0.04))
    bpy.context.active_object.select_set(True)
    hand.select_set(True)
    bpy.context.view_layer.objects.active = hand
    s.frame_start, s.frame_end = 300, 400
    assert bpy.ops.icap.resimulate() == {"FINISHED"}
    act, capture = hand.animation_data.action, ownership.capture_action(hand)
    assert tuple(act.frame_range) == tuple(capture.frame_range)  # the capture's keys around the range
    mine, theirs = bake._fcurves(act), bake._fcurves(capture)
    changed = set()
    for key, fc in mine.items():
        if key not in theirs:  # the contact forces: the resimulation's own
            continue
        f, v = bake._keys(fc)
        g, w = bake._keys(theirs[key])
        out = (f < 300) | (f > 400)
        np.testing.assert_array_equal(f[out], g[(g < 300) | (g > 400)])
        np.testing.assert_allclose(v[out], w[(g < 300) | (g > 400)])
        inside = (f >= 300) & (f <= 400)
        assert np.array_equal(f[inside], np.arange(300, 401)), key
        if np.abs(v[inside] - np.interp(f[inside], g, w)).max() > 1e-6:
            changed.add(key[0])
    assert changed  # the range resimulated against the sphere


def test_resimulation_uses_the_baked_and_edited_compliance(empty_scene):
    empty_scene.render.fps = 500  # one scene frame per capture sample
    bpy.ops.icap.add_hand()
    hand = bpy.context.active_object
    bpy.ops.icap.import_capture(filepath=str(SAMPLE), markers=False)
    bpy.ops.icap.estimate()
    truth = np.load(SAMPLE.with_suffix(".truth.npz"))
    top = truth["plate_point"][2] + 0.003  # 3 mm above the captured plate
    bpy.ops.mesh.primitive_cube_add(size=0.02, location=(0.15, 0.033, top - 0.01))  # under the index only
    cube = bpy.context.active_object

    def resim():
        cube.select_set(True)
        hand.select_set(True)
        bpy.context.view_layer.objects.active = hand
        bpy.ops.icap.resimulate()
        out = []
        for f in range(300, 800, 50):
            bpy.context.scene.frame_set(bpy.context.scene.frame_start + f)
            out.append([np.array(pb.rotation_quaternion) for pb in hand.pose.bones])
        return np.array(out)

    soft = resim()
    capture = bpy.data.actions["iCap Hand capture"]
    bag = capture.layers[0].strips[0].channelbag(capture.slots[0])
    # the animator stiffens the fingertip joint only (a uniform scale of C would change the forces
    # but not the posture: the contact fixes where the fingertip is)
    for fc in bag.fcurves:
        if fc.data_path == 'pose.bones["index_distal"]["icap_compliance"]':
            co = np.empty(2 * len(fc.keyframe_points))
            fc.keyframe_points.foreach_get("co", co)
            co[1::2] *= 0.05
            fc.keyframe_points.foreach_set("co", co)
    stiff = resim()
    assert np.abs(soft - stiff).max() > 1e-3


def test_bvh_query_agrees_with_the_solver_query_near_the_bunny(rng):
    """Blender's BVHTree finds the nearest triangle; the sign and normal come from the pseudo-normals,
    so points just outside an edge or a vertex are not reported inside (a face normal alone got 2 of
    200 wrong here, which threw fingers through the mesh in the resimulation)."""
    from helpers import BUNNY, points_near_the_bunny

    if not BUNNY.exists():
        pytest.skip(f"shared mesh not found at {BUNNY}")
    v, f, pts, reach = points_near_the_bunny(rng, 400, seed=3)
    c0, n0, d0 = solver.contact.MeshQuery(v, f).nearest(pts, reach)
    c1, n1, d1 = convert.BVHQuery(v, f).nearest(pts, reach)
    np.testing.assert_array_equal(np.isnan(d1), np.isnan(d0))
    ok = ~np.isnan(d0)
    assert ok.sum() > 300
    np.testing.assert_allclose(d1[ok], d0[ok], atol=1e-8)
    np.testing.assert_allclose(n1[ok], n0[ok], atol=1e-3)
