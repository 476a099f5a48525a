"""Issue 16's must-show in Blender: the shipped sample resimulated against Suzanne placed so that the
captured start pose is 2 cm inside her.  Judged by what the viewport shows: the joint angles read back
from the evaluated pose bones (convert.pose_to_angles, the inverse of the bake), and the evaluated proxy
spheres against Suzanne's evaluated world mesh (mathutils BVHTree, test_animated_props_blender's judge),
never by the solver's report."""

import re

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes as sc  # noqa: E402
from mathutils import Matrix  # noqa: E402
from test_animated_props_blender import MM, mesh_depth, suzanne  # noqa: E402

from icap_addon import convert, ownership, rig, workflow  # noqa: E402

RAMP_S = 25 / 500  # the "first 25 frames" at 500 Hz, in seconds


def _place_overlapping(monkey, hand, frame, depth, direction=(0.0, 0.0, -1.0)):
    """Move ``monkey`` along ``direction`` from the hand's proxy centroid at ``frame`` until the deepest
    proxy sphere is ``depth`` (m) inside her (bisection on the offset, the viewport judge)."""
    bpy.context.scene.frame_set(frame)
    c, r = sc.spheres(hand)
    base, u = c.mean(axis=0), np.asarray(direction) / np.linalg.norm(direction)
    judge = mesh_depth(monkey)
    lo, hi = 0.0, 0.15
    for _ in range(30):
        d = 0.5 * (lo + hi)
        M = np.array(monkey.matrix_world)
        M[:3, 3] = base + d * u
        monkey.matrix_world = Matrix(M.tolist())
        bpy.context.view_layer.update()
        lo, hi = (d, hi) if judge(c, r).max() > depth else (lo, d)
    return judge(c, r).max()


def _viewport_angles(hand, model, frames):
    """(K, n) joint angles of the evaluated pose at each scene frame, the hand's action playing: the
    pose bones' matrix_basis (workflow._sample_pose) decomposed onto the hinges (convert.pose_to_angles)."""
    groups, bones = convert.bone_groups(model), convert.bone_map(hand, model)
    bases = workflow._sample_pose(bpy.context.scene, hand, bones, hand.animation_data.action, frames)
    rests = {b: np.array(hand.data.bones[bones[b]].matrix_local) for b, _ in groups}
    return convert.pose_to_angles(model, groups, {b: bases[b] for b, _ in groups}, rests)[0]


def test_the_sample_against_suzanne_overlapping_its_start_by_2_cm(empty_scene):
    """Every joint within its limits (0.5°) at every keyed frame; after the first 25 frames of 500 Hz no
    proxy sphere deeper than 0.5 mm inside Suzanne; and the capture itself does go 2 cm into her."""
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    capture = ownership.capture_action(hand)
    start = int(np.floor(capture.frame_range[0]))
    monkey = suzanne(0.08)
    placed = _place_overlapping(monkey, hand, start, 0.02)
    assert abs(placed - 0.02) < 1e-4, placed
    sc.activate(hand, monkey)
    assert bpy.ops.icap.resimulate() == {"FINISHED"}
    resim = hand.animation_data.action
    assert resim is not capture
    frames = sc.frames_of(resim)
    model = rig.hand_model(hand)
    theta = _viewport_angles(hand, model, frames)
    lo, hi = model.limits.T
    beyond = np.degrees(np.maximum(theta - hi, lo - theta)).max()
    fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    after = frames[frames >= start + RAMP_S * fps]
    depths = sc.over_frames(hand, after, mesh_depth(monkey))
    print(
        f"Suzanne 2 cm over the start: joints at most {beyond:.3f} deg beyond a limit over {len(frames)} frames; "
        f"deepest after {RAMP_S * 1e3:.0f} ms {depths.max() / MM:.3f} mm over {len(after)} frames"
    )
    assert beyond <= 0.5
    assert depths.max() <= 0.5 * MM, f"a proxy sphere is {depths.max() / MM:.2f} mm inside Suzanne"


def _resimulate_against(hand, monkey, depenetration_time, capfd):
    bpy.context.scene.icap.depenetration_time = depenetration_time
    sc.activate(hand, monkey)
    capfd.readouterr()
    assert bpy.ops.icap.resimulate() == {"FINISHED"}
    return hand.animation_data.action, capfd.readouterr().out


def test_a_longer_depenetration_time_brings_the_hand_out_over_scene_frames(empty_scene, capfd):
    """At 24 fps the default 40 ms ramp is under one scene frame: the hand pops out between two frames.
    With Depenetration Time 0.25 s (six frames) the report names the scene frame by which the hand is out
    (the first at or after the ramp's end), the viewport shows it out there (<= 0.5 mm) and still inside
    one or two frames before, and the largest
    joint turn between two scene frames while it comes out is under half the pop's.  The report's
    "largest joint turn between two scene frames" is the viewport's, figure and joint."""
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    start = int(np.floor(ownership.capture_action(hand).frame_range[0]))
    monkey = suzanne(0.08)
    _place_overlapping(monkey, hand, start, 0.02)
    model = rig.hand_model(hand)
    judge = mesh_depth(monkey)
    turns, seen = {}, []
    for ramp in (0.04, 0.25):
        action, report = _resimulate_against(hand, monkey, ramp, capfd)
        said = re.search(r"in the scene \(24 fps\): the start inside is resolved by scene frame (\d+)", report)
        assert said, report
        out = int(said.group(1))
        assert ("raise Depenetration Time" in report) == (ramp * 24 < 2), report
        frames = np.arange(start, out + 1)
        depths = sc.over_frames(hand, frames, judge).max(axis=1)
        # out at the frame named (the first at or after the ramp's end), inside one or two frames before
        assert depths[-1] <= 0.5 * MM and (depths[-3:-1] > 0.5 * MM).any(), (ramp, depths / MM)
        turns[ramp] = np.degrees(np.abs(np.diff(_viewport_angles(hand, model, frames), axis=0)).max())
        # the report's largest turn between two scene frames is the viewport's over every keyed frame
        stated = re.search(r"the largest joint turn between two scene frames is ([\d.]+)° \((\S+), frames", report)
        assert stated, report
        keyed = sc.frames_of(action)
        shown = np.degrees(np.abs(np.diff(_viewport_angles(hand, model, keyed), axis=0)))
        assert float(stated.group(1)) == pytest.approx(shown.max(), rel=2e-3, abs=0.01), (stated.group(0), shown.max())
        assert stated.group(2) == model.names[int(shown.max(axis=0).argmax())], stated.group(0)
        seen.append(
            f"Depenetration Time {ramp} s: out from scene frame {out}, largest turn {turns[ramp]:.1f} deg a frame"
        )
    print("; ".join(seen))
    assert out >= start + 5
    assert turns[0.25] < 0.5 * turns[0.04], turns


def test_a_scene_rate_changed_after_import_is_said(empty_scene, capfd):
    """Keys stay on their frames when the scene's rate changes after Import (timing's anchor): 24 -> 60
    fps plays the take 2.5 times as fast, and Resimulate says so with the figure."""
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = 60, 1.0
    monkey = suzanne(0.08)
    monkey.location = (1.0, 1.0, 1.0)  # far from the hand: no contact, a quick run
    _, report = _resimulate_against(hand, monkey, 0.04, capfd)
    assert "the scene runs at 60 fps but the take was keyed at 24 fps" in report and "2.5x as fast" in report, report


def test_a_second_import_takes_the_first_takes_timeline_markers_away(empty_scene):
    """Estimate marks the take's contact events on the timeline; importing another take onto the hand
    removes the hand's markers of the first (the user's own markers stay), and Estimate marks the new."""
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    empty_scene.timeline_markers.new("my note", frame=3)
    first = sorted(m.name for m in empty_scene.timeline_markers if m.name.startswith("icap "))
    assert first
    sc.activate(hand)
    assert bpy.ops.icap.import_capture(filepath=str(sc.SAMPLE)) == {"FINISHED"}
    names = [m.name for m in empty_scene.timeline_markers]
    assert not [n for n in names if n.startswith("icap ")] and "my note" in names, names
    assert bpy.ops.icap.estimate() == {"FINISHED"}
    assert sorted(m.name for m in empty_scene.timeline_markers if m.name.startswith("icap ")) == first


def test_a_start_no_joint_can_leave_is_said_on_the_last_keyed_frame(empty_scene, capfd):
    """A box through the palm (solver.placements.random_placement 21 at the sample's first frame, placed
    in the scene): no wrist angle takes the palm out and the captured root carries it, so the start is
    not resolved.  The scene note says so on the last keyed scene frame (it named the frame the last
    capture sample rounds to, which has no key), and the eq. 7 error is a figure of degrees, not the
    ~1e7 of frames the ramp only held."""
    import solver
    from solver.placements import random_placement
    from solver.setup import load_take

    model = solver.default_hand()
    take = load_take(sc.SAMPLE, model)
    traj = solver.estimate_interaction(model, take.capture.times, take.ik.theta, take.tracks, root=take.ik.root)
    mesh, T_wb = random_placement(model, traj.theta_r[0], traj.root[0], 21)
    empty_scene.render.fps, empty_scene.render.fps_base = 30, 1.0  # the last sample at frame 48.94: no key on 49
    hand = sc.add_hand()
    sc.import_and_estimate(hand)
    data = bpy.data.meshes.new("Palm Box")
    data.from_pydata(mesh.vertices.tolist(), [], mesh.faces.tolist())
    box = bpy.data.objects.new("Palm Box", data)
    bpy.context.scene.collection.objects.link(box)
    box.matrix_world = Matrix(T_wb.tolist())
    sc.activate(hand, box)
    capfd.readouterr()
    assert bpy.ops.icap.resimulate() == {"FINISHED"}
    report = capfd.readouterr().out
    last = int(sc.frames_of(hand.animation_data.action)[-1])
    assert f"the start inside is NOT resolved by scene frame {last}, the range's last" in report, report
    err = re.search(r"eq\. 7 error ([\d.e+]+)°", report)
    assert err and float(err.group(1)) < 90.0, report
