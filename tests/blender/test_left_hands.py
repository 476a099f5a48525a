"""Left hands (a left hand's glove markers, a left hand's BVH) imported onto the add-on's hand and onto
character rigs bound as left or right hands.  Judged from the evaluated scene: the joints' world
positions against the generator's truth, and, on a Rigify metarig, the angles between the evaluated
finger bones, which the same motion on the right hand and its mirror image on the left must show alike
(a left hand's take read as a right one turns the fingers 20-30° off)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

bpy = pytest.importorskip("bpy")

import scenes as sc  # noqa: E402

import solver  # noqa: E402
from icap_addon import convert, rig, workflow  # noqa: E402
from solver.capture import Capture  # noqa: E402
from solver.io import write_tsv  # noqa: E402
from solver.kinematics import world_poses  # noqa: E402

from support.glove_subjects import glove_markers, glove_take, motion, subject  # noqa: E402

FRAMES = 600
W = np.array([1.0, -1.0, 1.0])  # the world's mirror y -> −y


def _mirrored(cap):
    return Capture(times=cap.times, rate=cap.rate, marker_names=cap.marker_names, markers=cap.markers * W)


def _glove_files(tmp_path, h=0.19, seed=1):
    """(right file, left file: its mirror image, true model, true θ, true root)."""
    cap, model, theta, _ = glove_take(h, seed, swap=None, frames=FRAMES)
    rng = np.random.default_rng(seed)
    glove_markers(subject(h, rng), rng)
    root = motion(model, rng, FRAMES)[2]
    right, left = tmp_path / "right.tsv", tmp_path / "left.tsv"
    write_tsv(right, cap)
    write_tsv(left, _mirrored(cap))
    return right, left, model, theta, root


def _finger_angles(obj, side, frames):
    """(F, 14) the angles (deg) between consecutive evaluated finger bones of a Rigify metarig side."""
    chains = [[f"f_{f}.0{i}.{side}" for i in (1, 2, 3)] for f in ("index", "middle", "ring", "pinky")]
    chains.append([f"thumb.0{i}.{side}" for i in (1, 2, 3)])
    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        row = []
        for chain in chains:
            d = [np.array(ev.pose.bones[b].vector) / ev.pose.bones[b].length for b in chain]
            row += [np.degrees(np.arccos(np.clip(d[i] @ d[i + 1], -1, 1))) for i in range(len(d) - 1)]
        out.append(row)
    return np.array(out)


def _metarig(scene, side):
    scene.render.fps = 100
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    meta = bpy.context.active_object
    sc.activate(meta)
    assert bpy.ops.icap.bind_armature(side=side) == {"FINISHED"}
    return meta


def test_a_left_gloves_markers_remake_the_hand_as_a_left_hand(empty_scene, tmp_path):
    """The mirror image of a glove subject's markers onto Add Hand: the hand is re-made as the
    subject's left hand, and its evaluated joints sit where the generator's mirrored joints are."""
    _, left, model, theta, root = _glove_files(tmp_path)
    empty_scene.render.fps = 100
    hand = sc.add_hand()
    assert bpy.ops.icap.import_capture(filepath=str(left), marker_protocol="glove") == {"FINISHED"}
    fitted = rig.hand_model(hand)
    assert solver.model_side(fitted) == "left"
    _, P, _ = world_poses(model, theta, root)  # (n, 3, T), the right hand's joints
    watch = [j for j, n in enumerate(fitted.names) if n.split("_")[0] != "palm" and not n.endswith("distal.flex")]
    groups = convert.bone_groups(fitted)
    err = []
    for k in range(0, FRAMES, 10):
        empty_scene.frame_set(k + 1)
        ev = hand.evaluated_get(bpy.context.evaluated_depsgraph_get())
        M = np.array(ev.matrix_world)
        link = {j: M @ np.array(ev.pose.bones[b].matrix) @ convert.T_FIX.T for b, js in groups for j in js}
        err += [np.linalg.norm(link[j][:3, 3] - P[model.index(fitted.names[j]), :, k] * W) for j in watch]
    err = np.array(err) * 1e3
    assert np.median(err) < 1.0 and np.percentile(err, 95) < 3.0, (np.median(err), np.percentile(err, 95))


def test_a_left_glove_on_a_left_rig_moves_as_the_right_one_on_a_right_rig(empty_scene, tmp_path):
    """A Rigify metarig bound right with the right hand's take, then bound left with its mirror image:
    the viewport's finger angles agree frame by frame (a left take fitted as a right hand had them
    20-30° apart)."""
    right, left, *_ = _glove_files(tmp_path)
    angles = {}
    for side, path in (("R", right), ("L", left)):
        bpy.ops.wm.read_homefile(use_empty=True, app_template="")
        meta = _metarig(bpy.context.scene, side)
        assert bpy.ops.icap.import_capture(filepath=str(path), marker_protocol="glove") == {"FINISHED"}
        angles[side] = _finger_angles(meta, side, range(1, FRAMES, 25))
    assert np.ptp(angles["R"]) > 30.0  # the fingers do move
    np.testing.assert_allclose(angles["L"], angles["R"], atol=0.5)


def test_a_left_hands_bvh_plays_on_a_left_rig_and_mirrored_on_the_right_hand(empty_scene, tmp_path, capfd):
    """A Mixamo BVH of a left hand: on a metarig bound left its finger angles are those of the same
    angles written as a right hand's BVH on the metarig bound right (it had been refused: 'a left
    hand; this iCap hand is a right hand'); on the add-on's right hand it plays as its mirror image,
    the report says so, and the bones turn by the written angles."""
    from test_glove import A_LEFT, A_RIGHT, mixamo_names, random_theta, write_hand_bvh

    model = solver.default_hand()
    theta = random_theta(model, np.random.default_rng(5), 40, held=("ring_metacarpal", "little_metacarpal"))
    paths = {}
    for side, A, word in (("R", A_RIGHT, "Right"), ("L", A_LEFT, "Left")):
        names, forearm = mixamo_names(side=word)
        paths[side] = tmp_path / f"{word}.bvh"
        write_hand_bvh(paths[side], model, theta, names, forearm, A, unit=0.01, up="y")
    angles = {}
    for side in ("R", "L"):
        bpy.ops.wm.read_homefile(use_empty=True, app_template="")
        meta = _metarig(bpy.context.scene, side)
        assert bpy.ops.icap.import_capture(filepath=str(paths[side]), markers=False) == {"FINISHED"}
        angles[side] = _finger_angles(meta, side, range(1, 40, 3))
        # Estimate works on the hand the take was solved on: the left file's on the left hand
        assert solver.model_side(workflow._source_hand(meta)) == {"R": "right", "L": "left"}[side]
    assert np.ptp(angles["R"]) > 30.0
    np.testing.assert_allclose(angles["L"], angles["R"], atol=0.5)
    bpy.ops.wm.read_homefile(use_empty=True, app_template="")
    hand = sc.add_hand()
    capfd.readouterr()
    assert bpy.ops.icap.import_capture(filepath=str(paths["L"]), markers=False, every_sample=True) == {"FINISHED"}
    assert "played as its mirror image on this right iCap hand" in capfd.readouterr().out
    frames = np.array([k.co[0] for k in next(sc.fcurves(hand.animation_data.action)).keyframe_points])
    assert len(frames) == len(theta)
    j = model.index("index_middle.flex")
    a = model.axes[j] / np.linalg.norm(model.axes[j])
    got = []
    for f in frames:
        bpy.context.scene.frame_set(int(np.floor(f)), subframe=float(f - np.floor(f)))
        R = convert.R_FIX @ np.array(hand.pose.bones["index_middle"].matrix_basis)[:3, :3] @ convert.R_FIX.T
        got.append(Rotation.from_matrix(R).as_rotvec() @ a)
    np.testing.assert_allclose(got, theta[:, j], atol=np.radians(0.5))
