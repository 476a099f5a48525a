"""Interactions without a force sensor in Blender (issue 17): a sensorless take and a keyframed hand with
the compliance prior and an animatable Firmness, BVH hands by joint rotations through the import dialog,
and markers + forces from two files.  Penetration is judged by what the viewport shows (proxy sphere
world positions from the evaluated scene, tests/blender/scenes.py), never by the solver's report."""

import shutil

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes as sc  # noqa: E402
from mathutils import Matrix  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

import solver  # noqa: E402
from icap_addon import convert, ownership, rig  # noqa: E402
from solver.prior import FIRM_RATIO  # noqa: E402

MM = 1e-3
SAMPLE_DIR = sc.SAMPLE.parent


def _depths(hand, judge, action, frames):
    hand.animation_data.action = action
    return sc.over_frames(hand, frames, judge)


def _resimulated(hand, *props):
    sc.activate(hand, *props)
    assert bpy.ops.icap.resimulate() == {"FINISHED"}
    return hand.animation_data.action


def _assert_stopped(d_before, d_resim):
    assert d_before > 1.5 * MM, f"the animation should go {d_before / MM:.2f} mm into the prop: misplaced test"
    assert d_resim <= 0.5 * MM, f"a proxy sphere is {d_resim / MM:.2f} mm inside the prop"
    assert d_resim > -1.0 * MM, f"the finger no longer reaches the prop ({-d_resim / MM:.2f} mm away)"


def _key_firmness(scene, f0, f1):
    scene.icap.firmness = 0.0
    scene.keyframe_insert(data_path="icap.firmness", frame=f0)
    scene.icap.firmness = 1.0
    scene.keyframe_insert(data_path="icap.firmness", frame=f1)


# ---------------------------------------------------------------- a sensorless take


def test_sensorless_take_uses_the_prior_and_is_stopped_by_a_box(empty_scene, tmp_path):
    """The sample's markers alone (no setup, no sensor): Estimate says the prior is used and bakes its
    C; Resimulate against a box 3 mm above the captured plate keeps every proxy out of it."""
    path = tmp_path / "markers_only.csv"
    shutil.copy(SAMPLE_DIR / "sample_stroke_markers.csv", path)
    hand = sc.add_hand()
    sc.activate(hand)
    assert bpy.ops.icap.import_capture(filepath=str(path), markers=False) == {"FINISHED"}
    assert bpy.ops.icap.estimate() == {"FINISHED"}
    assert "icap_prior_firmness" in hand
    assert {r.reason for r in hand.icap_joints} == {"prior (no force sensor)"}
    i = [r.name for r in hand.icap_joints].index("index_proximal.flex")
    assert hand.icap_joints[i].compliance == pytest.approx(
        solver.prior_compliance(rig.hand_model(hand), 0.5)[7], rel=1e-6
    )
    capture = ownership.capture_action(hand)
    cube = sc.box(0.03)
    resim = _resimulated(hand, cube)
    frames = sc.frames_of(resim)
    d_resim = _depths(hand, sc.box_depth(cube), resim, frames).max()
    d_capture = _depths(hand, sc.box_depth(cube), capture, frames).max()
    _assert_stopped(d_capture, d_resim)


def test_estimate_reports_the_prior_plainly(empty_scene, tmp_path, capsys):
    path = tmp_path / "markers_only.csv"
    shutil.copy(SAMPLE_DIR / "sample_stroke_markers.csv", path)
    hand = sc.add_hand()
    sc.activate(hand)
    bpy.ops.icap.import_capture(filepath=str(path), markers=False)
    bpy.ops.icap.estimate()
    out = capsys.readouterr()
    text = out.out + out.err
    assert "no force sensor: compliance from the prior" in text, text[-2000:]


# ---------------------------------------------------------------- a keyframed hand


def _keyframed_index(hand, f0=1, f1=40, hold=20):
    """The animator's keys: the index finger flexing from straight (frame f0) to bent (f1), held to
    f1 + hold; the other fingers curled.  -> the action."""
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = f0, f1 + hold
    bent = {"index_proximal": 0.7, "index_middle": 0.8, "index_distal": 0.4}
    for name in ("middle", "ring", "little"):
        for ph in ("proximal", "middle", "distal"):
            bent[f"{name}_{ph}"] = 1.2
    for frame, amount in ((f0, 0.0), (f1, 1.0), (f1 + hold, 1.0)):
        for bone, a in bent.items():
            pb = hand.pose.bones[bone]
            pb.rotation_mode = "QUATERNION"
            k = amount if bone.startswith("index") else 1.0
            # a flexion hinge: link z is bone z (convert.R_FIX), flexion about the hinge axis
            pb.rotation_quaternion = _flexion(hand, bone, a * k)
            pb.keyframe_insert("rotation_quaternion", frame=frame)
    return hand.animation_data.action


def _flexion(hand, bone, angle):
    model = rig.hand_model(hand)
    j = model.index(f"{bone}.flex")
    a = model.axes[j] / np.linalg.norm(model.axes[j])
    R = convert.R_FIX.T @ Rotation.from_rotvec(a * angle).as_matrix() @ convert.R_FIX
    w, x, y, z = Rotation.from_matrix(R).as_quat(scalar_first=True)
    return (w, x, y, z)


def _box_under_index_tip(hand, frame, above=0.003, size=0.012):
    """A small cube whose top is ``above`` the lowest point of the index tip's proxies at ``frame``,
    centred under them (only the index finger reaches it)."""
    scene = bpy.context.scene
    scene.frame_set(frame)
    c, r = sc.spheres(hand)
    names = [o.name for o in sc.proxies(hand)]
    index = [k for k, o in enumerate(sc.proxies(hand)) if o.parent_bone.startswith("index_distal")]
    assert index, names
    low = min(index, key=lambda k: c[k, 2] - r[k])
    top = c[low, 2] - r[low] + above
    bpy.ops.mesh.primitive_cube_add(size=size)
    cube = bpy.context.active_object
    cube.name = "Box"
    cube.matrix_world = Matrix.Translation((c[low, 0], c[low, 1], top - size / 2))
    return cube


def test_keyframed_hand_with_keyed_firmness_presses_as_the_prior_says(empty_scene):
    """Interaction from Animation on a keyframed index finger closing on a box (its keys go 3 mm into
    it), firmness keyed relaxed → firm over the hold: the resimulated hand stays out of the box (evaluated
    proxies), reaches it, the animator's action is untouched and still playing after the operator, and
    the held contact force grows with firmness by the prior's ratio (P1: k ∝ 1 + (R − 1) φ)."""
    scene = bpy.context.scene
    hand = sc.add_hand()
    keys = _keyframed_index(hand, f1=40, hold=20)
    cube = _box_under_index_tip(hand, 40)
    _key_firmness(scene, 40, 60)
    sc.activate(hand)
    assert bpy.ops.icap.interaction_from_animation() == {"FINISHED"}
    assert hand.animation_data.action == keys  # the animator's action still plays
    capture = ownership.capture_action(hand)
    assert capture is not None and capture != keys
    phi = np.array(hand["icap_prior_firmness"])
    assert phi[0] == 0 and phi[-1] == pytest.approx(1.0)
    resim = _resimulated(hand, cube)
    frames = sc.frames_of(resim)
    d_resim = _depths(hand, sc.box_depth(cube), resim, frames).max()
    d_keys = _depths(hand, sc.box_depth(cube), keys, frames).max()
    _assert_stopped(d_keys, d_resim)
    # the held frames: force relaxed (frame 40) → firm (frame 60) by the prior's ratio
    force = np.array([sum(_keyed(hand, resim, "icap_contact_force", f)) for f in (41, 50, 60)])
    assert force[0] > 0, force
    ratio = (1 + (FIRM_RATIO - 1) * phi[60 - 1]) / (1 + (FIRM_RATIO - 1) * phi[41 - 1])  # frame 1 is sample 0
    assert force[2] / force[0] == pytest.approx(ratio, rel=0.1)
    assert force[0] < force[1] < force[2]
    # Firmness re-keyed after the bake (held firm throughout): Resimulate follows it without a new bake
    scene.animation_data.action = None
    scene.icap.firmness = 1.0
    hand.animation_data.action = keys
    again = _resimulated(hand, cube)
    firm = np.array([sum(_keyed(hand, again, "icap_contact_force", f)) for f in (41, 50, 60)])
    np.testing.assert_allclose(firm, force[2], rtol=0.05)
    assert _depths(hand, sc.box_depth(cube), again, frames).max() <= 0.5 * MM


def _keyed(obj, action, prop, frame):
    """The values of an array ID property's F-curves in ``action`` at ``frame``."""
    vals = []
    for layer in action.layers:
        for strip in layer.strips:
            for slot in action.slots:
                bag = strip.channelbag(slot)
                if bag is None:
                    continue
                for fc in bag.fcurves:
                    if fc.data_path == f'["{prop}"]':
                        vals.append(fc.evaluate(frame))
    return vals


# ---------------------------------------------------------------- BVH hands through the import dialog


def _bvh_angles_from_pose(hand, model, frames):
    """Per frame, the joint angles read back from the evaluated pose bones: each bone's rotation since
    rest (matrix_basis) in link axes, compared below with the written angles' rotation (scipy)."""
    scene = bpy.context.scene
    out = []
    for f in frames:
        scene.frame_set(int(f))
        out.append({pb.name: np.array(pb.matrix_basis)[:3, :3] for pb in hand.pose.bones})
    return out


@pytest.mark.parametrize("option", ["auto", "given"])
def test_mixamo_bvh_in_cm_y_up_imports_by_joint_rotations(empty_scene, tmp_path, option):
    """A BVH hand written in cm, y up, Mixamo names: through the import operator (unit and up Auto, or
    given) the wrist lands where the file has it in metres (the right size: evaluated bone heads), and
    every bone turns as the written angles say (rotation error per bone, and θ RMS ≤ 0.5°)."""
    from test_glove import A_RIGHT, mixamo_names, random_theta, write_hand_bvh

    bpy.ops.icap.add_hand(hand_length=0.20)
    hand = bpy.context.active_object
    model = rig.hand_model(hand)
    theta = random_theta(model, np.random.default_rng(3), 60, held=("ring_metacarpal", "little_metacarpal"))
    names, forearm = mixamo_names()
    path = tmp_path / "mixamo.bvh"
    root, origins = write_hand_bvh(path, model, theta, names, forearm, A_RIGHT, unit=0.01, up="y")
    kw = {} if option == "auto" else {"bvh_unit": "CM", "up_axis": "Y"}
    sc.activate(hand)
    assert bpy.ops.icap.import_capture(filepath=str(path), markers=False, every_sample=True, **kw) == {"FINISHED"}
    scene = bpy.context.scene
    action = hand.animation_data.action
    frames = np.array([k.co[0] for k in next(sc.fcurves(action)).keyframe_points])
    assert len(frames) == 60
    groups = convert.bone_groups(model)
    err_deg, wrist_mm, th_err = [], [], []
    for t, f in enumerate(frames):
        scene.frame_set(int(np.floor(f)), subframe=float(f - np.floor(f)))
        # the size and place: the palm bone's head (the wrist) in the world, against the file's, metres
        head = np.array(hand.matrix_world @ hand.pose.bones["palm"].head)
        wrist_mm.append(np.linalg.norm(head - origins[t, 0]) * 1e3)
        for b, js in groups:
            Rb = np.array(hand.pose.bones[b].matrix_basis)[:3, :3]
            R = convert.R_FIX @ Rb @ convert.R_FIX.T
            want = np.eye(3)
            for j in js:
                a = model.axes[j] / np.linalg.norm(model.axes[j])
                want = want @ Rotation.from_rotvec(a * theta[t, j]).as_matrix()
            if b != "palm":  # the palm's own pose also carries the root (the forearm): judged by the wrist
                err_deg.append(np.degrees(Rotation.from_matrix(R.T @ want).magnitude()))
                if len(js) == 1:
                    a = model.axes[js[0]] / np.linalg.norm(model.axes[js[0]])
                    rv = Rotation.from_matrix(R).as_rotvec()
                    th_err.append(rv @ a - theta[t, js[0]])
    assert max(wrist_mm) < 1.0, f"wrist {max(wrist_mm):.2f} mm from the file's (unit or up wrong)"
    assert max(err_deg) < 0.5, f"a bone turned {max(err_deg):.3f}° off the written angles"
    rms = np.degrees(np.sqrt(np.mean(np.square(th_err))))
    assert rms <= 0.5, f"theta RMS {rms:.3f}°"


def test_bvh_unit_option_overrides_the_inferred_unit(empty_scene, tmp_path):
    """Given "M" for a file in cm, the hand comes out 100 times too far: the option is applied."""
    from test_glove import A_RIGHT, mixamo_names, random_theta, write_hand_bvh

    bpy.ops.icap.add_hand(hand_length=0.20)
    hand = bpy.context.active_object
    model = rig.hand_model(hand)
    theta = random_theta(model, np.random.default_rng(4), 10, held=("ring_metacarpal", "little_metacarpal"))
    names, forearm = mixamo_names()
    path = tmp_path / "mixamo.bvh"
    write_hand_bvh(path, model, theta, names, forearm, A_RIGHT, unit=0.01, up="y")
    sc.activate(hand)
    bpy.ops.icap.import_capture(filepath=str(path), markers=False, bvh_unit="M")
    stored = hand["icap_capture"].to_dict()
    root = np.array(stored["root"]).reshape(-1, 4, 4)
    assert np.linalg.norm(root[0, :3, 3]) > 10.0  # read as metres: about 100 m away


# ---------------------------------------------------------------- markers and forces from two files


def _shifted_ft_csv(tmp_path, offset):
    """The sample's F/T CSV with its clock started ``offset`` s after the markers' clock."""
    lines = (SAMPLE_DIR / "sample_stroke_ft.csv").read_text().splitlines()
    out = [lines[0]] + [f"{float(t) - offset!r},{rest}" for t, rest in (x.split(",", 1) for x in lines[1:])]
    path = tmp_path / "ft_late.csv"
    path.write_text("\n".join(out) + "\n")
    return path


def _rows(hand):
    return {r.name: (r.compliance, r.low, r.high, r.flagged) for r in hand.icap_joints}


def test_markers_csv_and_ft_csv_with_an_offset_estimate_as_the_single_file(empty_scene, tmp_path, capfd):
    """The sample's markers CSV (its setup beside it, the sensor's pose) and its F/T CSV started 37 ms
    late, imported together through the operator with the offset: every joint's compliance lies within
    the single-file capture's 90 % interval.  Without the offset the sensor's clock ends 37 ms early:
    the take is cut to the frames it covers, and the report says so."""
    hand = sc.add_hand()
    sc.import_and_estimate(hand, markers=False)
    single = _rows(hand)
    n_valid = sum(1 for _c, lo, hi, _bad in single.values() if hi > lo)
    assert n_valid >= 3
    markers = tmp_path / "take.csv"
    shutil.copy(SAMPLE_DIR / "sample_stroke_markers.csv", markers)
    shutil.copy(SAMPLE_DIR / "sample_stroke.json", tmp_path / "take.json")
    ft = _shifted_ft_csv(tmp_path, 0.037)
    other = sc.add_hand("Second")
    sc.activate(other)
    capfd.readouterr()
    assert bpy.ops.icap.import_capture(filepath=str(markers), markers=False, sensor_file=str(ft)) == {"FINISHED"}
    assert "the take is cut to frames 0..780" in capfd.readouterr().out
    ok = bpy.ops.icap.import_capture(filepath=str(markers), markers=False, sensor_file=str(ft), time_offset=0.037)
    assert ok == {"FINISHED"}
    assert bpy.ops.icap.estimate() == {"FINISHED"}
    assert "icap_prior_firmness" not in other
    two = _rows(other)
    for name, (_c, lo, hi, _) in single.items():
        if hi > lo:
            assert lo <= two[name][0] <= hi, (name, two[name][0], lo, hi)


def test_a_bvh_with_a_shorter_force_file_is_cut_to_its_span(empty_scene, tmp_path, capfd):
    """A BVH hand and a force file that covers its first 80 %: the take is the covered frames, with
    the joint angles of those frames (it crashed: the BVH's angles were left at their full length)."""
    from test_glove import A_RIGHT, mixamo_names, random_theta, write_hand_bvh

    model = solver.default_hand()
    theta = random_theta(model, np.random.default_rng(0), 120, held=("ring_metacarpal", "little_metacarpal"))
    names, forearm = mixamo_names()
    path = tmp_path / "take.bvh"
    write_hand_bvh(path, model, theta, names, forearm, A_RIGHT, unit=0.01, up="y")
    times = solver.read_capture(path).times
    t = np.arange(0.0, 0.8 * times[-1], 1e-3)
    wrench = np.zeros((len(t), 6))
    wrench[:, 2] = 0.5
    ft = tmp_path / "take_ft.csv"
    solver.io.write_ft_csv(ft, t, wrench)
    shutil.copy(SAMPLE_DIR / "sample_stroke.json", tmp_path / "take.json")
    hand = sc.add_hand()
    sc.activate(hand)
    capfd.readouterr()
    assert bpy.ops.icap.import_capture(filepath=str(path), markers=False, sensor_file=str(ft)) == {"FINISHED"}
    kept = int(np.sum(times <= t[-1] + 1e-9))
    assert f"the take is cut to frames 0..{kept - 1}" in capfd.readouterr().out
    stored = convert.take_from_idprops(hand["icap_capture"].to_dict(), model.n)
    assert len(stored[0]) == kept
