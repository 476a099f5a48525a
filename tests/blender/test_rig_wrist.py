"""A bound rig's wrist: from the character's own arm animation (the default) or on the captured path;
the estimate made on the capture's hand carried over onto the rig; Interaction from Animation on a rig
whose hand is connected to its forearm.  Judged by evaluated world matrices of the bones from the
depsgraph, and by the solver's own estimate on the source take, computed here."""

import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bind_rigs import SAMPLE, build_armature, keyed_bones, run_pipeline  # noqa: E402
from test_bind import _check_resimulated  # noqa: E402

import solver  # noqa: E402
from icap_addon import bind, convert, ownership, rig  # noqa: E402

DROP = 0.03  # m: the forearm lowers the wrist this much over the take
TAKE_END = 40  # the sample (1.598 s) ends at scene frame 39.35 at 24 fps


def _key_forearm(obj, drop=DROP, frames=(1, TAKE_END)):
    """Key the rig's forearm (in its own action, Euler XYZ) to turn about its head so that its tail, the
    wrist, is ``drop`` lower at the last frame: what an animator's arm animation does."""
    pb = obj.pose.bones["forearm"]
    pb.rotation_mode = "XYZ"
    b = obj.data.bones["forearm"]
    a = np.arcsin(drop / b.length)
    M_rest = np.array(b.matrix_local)
    k = np.cross(M_rest[:3, 1], [0.0, 0.0, -1.0])  # turns the bone's +Y (head to tail) downwards
    k /= np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R = np.eye(4)
    R[:3, :3] = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K  # Rodrigues
    head = np.eye(4)
    head[:3, 3] = M_rest[:3, 3]
    for f, M in ((frames[0], M_rest), (frames[1], head @ R @ np.linalg.inv(head) @ M_rest)):
        pb.matrix = convert.matrix(M)
        bpy.context.view_layer.update()
        pb.keyframe_insert("rotation_euler", frame=f)
    return obj


def _bone_world(obj, name, frames):
    """(K, 4, 4) evaluated world matrices of pose bone ``name`` at scene ``frames``."""
    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        dg = bpy.context.evaluated_depsgraph_get()
        ev = obj.evaluated_get(dg)
        out.append(np.array(ev.matrix_world) @ np.array(ev.pose.bones[name].matrix))
    return np.array(out)


def _placed_rig(side="R", seed=4):
    obj = build_armature(bpy.context, "mixamo", side, prefix="mixamorig:", seed=seed)
    obj.location = (0.3, -0.2, 0.5)
    obj.rotation_euler = (0.0, 0.0, 0.4)
    bpy.context.view_layer.update()
    return _key_forearm(obj)


@pytest.mark.parametrize("side", ["R", "L"])
def test_the_wrist_follows_the_rigs_own_arm_by_default(empty_scene, side):
    """The forearm lowers the hand 3 cm over the take: after Import (default wrist), Estimate and
    Resimulate, the wrist bone's evaluated world matrix is the rig's own animation at every frame,
    the fingers are keyed, the proxies stay out of the plate and reach it."""
    obj = _placed_rig(side)
    hand = f"mixamorig:{'Right' if side == 'R' else 'Left'}Hand"
    frames = np.arange(1, TAKE_END + 1)
    own = _bone_world(obj, hand, frames)  # the rig's own animation, before iCap
    assert np.linalg.norm(own[-1, :3, 3] - own[0, :3, 3]) > 0.9 * DROP
    plate, contact, captured = run_pipeline(bpy.context, obj)
    after = _bone_world(obj, hand, frames)
    err = np.abs(after[:, :3, 3] - own[:, :3, 3]).max()
    rot = np.abs(after[:, :3, :3] - own[:, :3, :3]).max()
    print(f"\nwrist vs the rig's own animation: {err * 1e3:.4f} mm, rotation {rot:.2e}")
    assert err <= 1e-4 and rot <= 1e-4
    assert obj["icap_wrist"] == "RIG" and bpy.context.scene.frame_end >= frames[-1] - 1
    assert hand not in keyed_bones(obj.animation_data.action)
    _check_resimulated(obj, plate, contact, captured)


def _captured_wrist(place, frames):
    """(K, 3) world positions of the captured wrist at scene ``frames``: the default hand's palm by the
    solver's FK on the source take (the test rig has the default hand's rest), placed by ``place``."""
    source = solver.default_hand()
    take = solver.load_take(SAMPLE, source)
    palm = solver.forward_kinematics(source, take.ik.theta, take.ik.root)[:, 0, :3, 3]  # (T, 3) lab
    t = take.capture.times[0] + (np.asarray(frames) - 1) / 24.0
    expect = np.column_stack([np.interp(t, take.capture.times, palm[:, i]) for i in range(3)])
    return expect @ place[:3, :3].T + place[:3, 3]


def test_the_captured_wrist_path_is_kept_as_an_option(empty_scene):
    """wrist 'CAPTURE': the wrist follows the captured root path (the default hand's palm by the solver's
    FK on the source take, placed where the rig is), whatever the arm animation does."""
    obj = _placed_rig()
    place = np.array(obj.matrix_world)
    hand = "mixamorig:RightHand"
    plate, contact, captured = run_pipeline(bpy.context, obj, wrist="CAPTURE")
    frames = np.arange(1, TAKE_END)
    expect = _captured_wrist(place, frames)
    after = _bone_world(obj, hand, frames)[:, :3, 3]
    err = np.abs(after - expect).max()
    print(f"\ncaptured wrist path: {err * 1e3:.4f} mm off")
    assert err <= 2e-4
    bpy.context.scene.frame_set(TAKE_END)  # the arm is still animated underneath (its NLA), iCap's
    assert np.linalg.norm(obj.pose.bones["forearm"].rotation_euler) > 0.1  # keys on the object undo it
    _check_resimulated(obj, plate, contact, captured)


def test_an_unanimated_rig_holds_its_wrist_where_it_is_posed(empty_scene):
    """No arm animation: the rig's current pose is the wrist, held over the take."""
    obj = build_armature(bpy.context, "unreal", "L", seed=1)
    pb = obj.pose.bones["hand_l"]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (0.2, -0.1, 0.3)  # posed, not keyed
    bpy.context.view_layer.update()
    before = _bone_world(obj, "hand_l", [1])[0]
    plate, contact, captured = run_pipeline(bpy.context, obj)
    after = _bone_world(obj, "hand_l", np.arange(1, TAKE_END, 3))
    assert np.abs(after - before).max() <= 1e-5
    assert obj.pose.bones["hand_l"].rotation_mode == "XYZ"
    _check_resimulated(obj, plate, contact, captured)


def _baked(obj, prop, frames):
    """{joint name: (K,) values} of a baked per-hinge property, read from the evaluated pose bones."""
    out = {}
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        for pb in obj.pose.bones:
            if rig.DOFS_PROP in pb and prop in pb:
                v = pb[prop]
                vals = list(v) if hasattr(v, "__len__") else [v]
                for name, x in zip(pb[rig.DOFS_PROP], vals):
                    out.setdefault(name, []).append(float(x))
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("side,scale", [("L", 0.8), ("R", 1.2)])
def test_theta_r_and_compliance_are_carried_over_from_the_capture(empty_scene, side, scale):
    """The rig's baked θr and C are the solver's estimate on the capture's own hand (the source take,
    estimated here), joint by joint, not an estimate on the rig's retargeted data."""
    obj = build_armature(bpy.context, "vroid", side, scale=scale, seed=7)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.icap.bind_armature() == {"FINISHED"}
    assert bpy.ops.icap.import_capture(filepath=str(SAMPLE)) == {"FINISHED"}
    assert bpy.ops.icap.estimate() == {"FINISHED"}
    source = solver.default_hand()
    take = solver.load_take(SAMPLE, source)
    times = take.capture.times
    est = solver.estimate_interaction(source, times, take.ik.theta, take.tracks, root=take.ik.root)
    frames = np.arange(1, TAKE_END - 1, 3)
    t = times[0] + (frames - 1) / 24.0
    model = rig.hand_model(obj)
    C, th = _baked(obj, "icap_compliance", frames), _baked(obj, "icap_theta_r", frames)
    assert set(C) == set(model.names) == set(th)
    for name in model.names:
        j = source.index(name)
        np.testing.assert_allclose(C[name], np.interp(t, times, est.compliance[:, j]), rtol=1e-5, err_msg=name)
        np.testing.assert_allclose(th[name], np.interp(t, times, est.theta_r[:, j]), atol=1e-5, err_msg=name)
    # what estimating again on the rig's own (retargeted) data gives instead: measurably different
    times_r, theta_r, root_r, tracks_r, _ = convert.take_from_idprops(obj["icap_capture"].to_dict(), model.n)
    again = solver.estimate_interaction(model, times_r, theta_r, tracks_r, root=root_r)
    cols = [source.index(n) for n in model.names]
    rel = np.abs(again.compliance - est.compliance[:, cols]).max() / est.compliance.max()
    print(f"\nre-estimated on the rig: C differs by {rel:.1%} of the largest C")
    assert rel > 0.01


def _rigify_hand_animation(obj, model, frames=(1, 24)):
    """An animator's action on a Rigify metarig: the forearm (connected to the hand) and the hand turn
    in Euler XYZ, the fingers curl about their hinges (keys through the bound ``model``)."""
    ad = obj.animation_data or obj.animation_data_create()
    ad.action = bpy.data.actions.new("animator")
    groups = convert.bone_groups(model)
    curl = np.zeros(model.n)
    for j, n in enumerate(model.names):
        if n.endswith(".flex") and not n.startswith("palm"):
            curl[j] = 0.4 * model.limits[j, 1]  # inside the joint's range (the solver keeps to it)
    for k, f in enumerate(frames):
        for name, rot in (("forearm.R", (0.5 * k, 0.2 * k, 0.0)), ("hand.R", (0.0, 0.0, 0.4 * k))):
            pb = obj.pose.bones[name]
            pb.rotation_mode = "XYZ"
            pb.rotation_euler = rot
            pb.keyframe_insert("rotation_euler", frame=f)
        for bone, q in convert.bone_quaternions(model, groups, (curl * k)[None]).items():
            if bone == "hand.R":
                continue
            obj.pose.bones[bone].rotation_quaternion = q[0]
            obj.pose.bones[bone].keyframe_insert("rotation_quaternion", frame=f)


@pytest.mark.parametrize("animated", ["after binding", "before binding"])
def test_interaction_from_animation_on_a_hand_connected_to_its_forearm(empty_scene, animated):
    """A Rigify metarig animated (forearm, hand, fingers) after it was bound, or before (its action then
    plays from the NLA): after Interaction from Animation and Resimulate (against a plate out of reach)
    every hand bone is where the viewport showed it."""
    scene = bpy.context.scene
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    obj = bpy.context.active_object
    assert obj.data.bones["hand.R"].use_connect and obj.data.bones["hand.R"].parent.name == "forearm.R"
    if animated == "before binding":
        assert bpy.ops.icap.bind_armature(side="R") == {"FINISHED"}  # the model, to key pure hinges
        _rigify_hand_animation(obj, rig.hand_model(obj))
        bind.unbind(obj)
    assert bpy.ops.icap.bind_armature(side="R") == {"FINISHED"}
    model = rig.hand_model(obj)
    if animated == "after binding":
        _rigify_hand_animation(obj, model)
    else:
        assert obj.animation_data.action is None and bind.kept_action(obj).name == "animator"
    scene.frame_start, scene.frame_end = 1, 24
    names = list(json.loads(obj[bind.BINDING_PROP])["bone_map"].values())
    frames = np.arange(1, 25)
    before = {n: _bone_world(obj, n, frames) for n in names}
    assert np.linalg.norm(before["hand.R"][-1, :3, 3] - before["hand.R"][0, :3, 3]) > 0.05
    assert bpy.ops.icap.interaction_from_animation() == {"FINISHED"}
    bpy.ops.mesh.primitive_cube_add(size=0.05, location=(3.0, 3.0, -3.0))  # far from the hand
    plate = bpy.context.active_object
    for o in bpy.context.selected_objects:
        o.select_set(False)
    plate.select_set(True)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.icap.resimulate() == {"FINISHED"}
    assert "resimulated" in obj.animation_data.action.name
    assert ownership.OWNER in obj.animation_data.action
    worst = 0.0
    for n in names:
        after = _bone_world(obj, n, frames)
        worst = max(worst, float(np.abs(after[:, :3, 3] - before[n][:, :3, 3]).max()))
        tail = np.array([0.0, obj.data.bones[n].length, 0.0, 1.0])
        worst = max(worst, float(np.abs(after @ tail - before[n] @ tail).max()))
    print(f"\nhand bones after Interaction from Animation + Resimulate: {worst * 1e3:.4f} mm off")
    assert worst <= 1e-4


def _resimulate(obj, plate, **options):
    for o in bpy.context.selected_objects:
        o.select_set(False)
    plate.select_set(True)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.icap.resimulate(**options) == {"FINISHED"}


def test_the_wrist_can_be_switched_at_resimulate(empty_scene):
    """Imported with the rig's wrist, resimulated on the captured path, then on the rig's again: each
    run's wrist is where that option puts it (the take keeps the captured path either way), and the
    hand bone's own pose (Euler, not keyed) is back after the captured run had keyed it."""
    obj = _placed_rig()
    place = np.array(obj.matrix_world)
    hand = "mixamorig:RightHand"
    pb = obj.pose.bones[hand]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (0.1, 0.2, -0.15)
    frames = np.arange(1, TAKE_END)
    own = _bone_world(obj, hand, frames)[:, :3, 3]
    plate, _, _ = run_pipeline(bpy.context, obj)
    _resimulate(obj, plate, wrist="CAPTURE")
    on_path = np.abs(_bone_world(obj, hand, frames)[:, :3, 3] - _captured_wrist(place, frames)).max()
    assert obj["icap_wrist"] == "CAPTURE"
    _resimulate(obj, plate, wrist="RIG")
    on_arm = np.abs(_bone_world(obj, hand, frames)[:, :3, 3] - own).max()
    assert pb.rotation_mode == "XYZ" and tuple(round(a, 5) for a in pb.rotation_euler) == (0.1, 0.2, -0.15)
    print(f"\nswitched: captured path {on_path * 1e3:.4f} mm off, then the rig's arm {on_arm * 1e3:.4f} mm off")
    assert on_path <= 2e-4 and on_arm <= 1e-4
    assert np.abs(own - _captured_wrist(place, frames)).max() > 0.02  # the two are far apart


def _lift_bones(obj, dz):
    """Every bone of ``obj`` moved ``dz`` up in armature space (edit mode): a character standing on its
    origin, its hand far above it."""
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for eb in obj.data.edit_bones:
        eb.head.z += dz
        eb.tail.z += dz
    bpy.ops.object.mode_set(mode="OBJECT")


def test_import_keeps_the_rigs_range_and_says_when_the_captured_wrist_is_far(empty_scene):
    """The rig's own animation runs to frame 400 (its body) and its forearm to 60, past the take's ~40
    frames: Import keeps the scene's range over them (it used to cut it to the take).  On a rig whose
    hand sits 1.5 m above the armature's origin the captured wrist (the lab = armature space) starts far
    from the character's hand: with 'CAPTURE' Import's take says so, naming the rig; with the rig's
    wrist it does not."""
    from icap_addon import workflow

    obj = build_armature(bpy.context, "mixamo", "R", prefix="mixamorig:", seed=4)
    _lift_bones(obj, 1.5)
    _key_forearm(obj, frames=(1, 60))
    own_end = obj.animation_data.action.frame_range[1]
    assert own_end > 60
    ctx = bpy.context
    ctx.view_layer.objects.active = obj
    obj.select_set(True)
    assert bpy.ops.icap.bind_armature() == {"FINISHED"}
    take = workflow.import_capture(ctx, obj, SAMPLE, wrist_from="RIG")
    assert ctx.scene.frame_end == int(own_end)
    assert not any("Captured Path" in s for s in take.issues), take.issues
    take = workflow.import_capture(ctx, obj, SAMPLE, wrist_from="CAPTURE")
    said = [s for s in take.issues if "Captured Path" in s]
    print(f"\n{said}")
    assert len(said) == 1 and repr(obj.name) in said[0], take.issues


def _basis(obj, name, frame):
    bpy.context.scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    return np.array(ev.pose.bones[name].matrix_basis)


def _angle(R):
    return float(np.degrees(np.arccos(np.clip((np.trace(R[:3, :3]) - 1) / 2, -1, 1))))


def test_icap_influence_mixes_the_resimulated_fingers_over_the_rigs_own(empty_scene):
    """The rig's own action keys a finger (quaternions) before binding; after Resimulate iCap's action
    plays over it (the NLA) with Blender's action influence, which the Your Rig panel shows: at 1 the
    finger is iCap's, at 0 the rig's own, at 0.5 half-way (the quaternion mix turns by about half the
    angle between the two); other bones are the rig's at any influence."""
    obj = _placed_rig("R")
    finger = "mixamorig:RightHandIndex2"
    pb = obj.pose.bones[finger]
    pb.rotation_mode = "QUATERNION"
    for f, a in ((1, 0.0), (TAKE_END, 0.6)):
        pb.rotation_quaternion = (np.cos(a / 2), np.sin(a / 2), 0.0, 0.0)
        pb.keyframe_insert("rotation_quaternion", frame=f)
    frame = 20
    own = _basis(obj, finger, frame)
    head_own = _basis(obj, "head", frame)
    run_pipeline(bpy.context, obj)
    ad = obj.animation_data
    assert ownership.OWNER in ad.action and ad.action_influence == 1.0
    full = _basis(obj, finger, frame)
    between = _angle(np.linalg.inv(own) @ full)
    assert between > 2.0, between  # iCap's keys differ from the rig's own there
    ad.action_influence = 0.0
    np.testing.assert_allclose(_basis(obj, finger, frame), own, atol=1e-5)
    ad.action_influence = 0.5
    half = _angle(np.linalg.inv(own) @ _basis(obj, finger, frame))
    print(f"\nfinger: {between:.2f} deg between the rig's own and iCap's; at influence 0.5 {half:.2f} deg")
    assert half == pytest.approx(between / 2, abs=0.5)  # keys interpolated between frames are not unit
    np.testing.assert_allclose(_basis(obj, "head", frame), head_own, atol=1e-6)
