"""Issue 17's must-show scenes in Blender: a sensorless take and a keyframed hand resimulated against
Suzanne, and a keyframed hand on an animated cup (keyframed lift and turn).  Judged by what the viewport
shows: the evaluated proxy spheres' world centres and radii, frame by frame, against an exact
point–mesh signed distance on the prop's evaluated world mesh (mathutils BVHTree nearest point, signed
by the nearest face's normal), never by the solver's report."""

import shutil

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes as sc  # noqa: E402
from mathutils import Matrix, Vector  # noqa: E402
from mathutils.bvhtree import BVHTree  # noqa: E402
from test_sensorless import _keyframed_index  # noqa: E402

from icap_addon import ownership  # noqa: E402

MM = 1e-3


def mesh_depth(obj):
    """judge: how deep (world units) each sphere is inside the mesh ``obj`` at the current frame: radius
    minus the signed distance of its centre to the evaluated world mesh (nearest point; inside when the
    centre is behind the nearest face).  (P,) — negative: a gap."""

    def judge(c, r):
        dg = bpy.context.evaluated_depsgraph_get()
        ev = obj.evaluated_get(dg)
        me = ev.to_mesh()
        try:
            M = ev.matrix_world
            verts = [M @ v.co for v in me.vertices]
            tree = BVHTree.FromPolygons(verts, [tuple(p.vertices) for p in me.polygons])
        finally:
            ev.to_mesh_clear()
        out = []
        for p, rad in zip(c, r):
            q, n, _i, d = tree.find_nearest(Vector(p))
            s = 1.0 if (Vector(p) - q).dot(n) >= 0 else -1.0
            out.append(rad - s * d)
        return np.array(out)

    return judge


def _depths(hand, judge, action, frames):
    hand.animation_data.action = action
    return sc.over_frames(hand, frames, judge)  # (K, P)


def _resimulated(hand, *props):
    sc.activate(hand, *props)
    assert bpy.ops.icap.resimulate() == {"FINISHED"}
    return hand.animation_data.action


def _assert_stopped_and_touching(d_before, d_resim):
    """d_*: (K, P) depths.  The input goes > 1.5 mm in; the resimulation never > 0.5 mm in, and within
    1 mm of the surface at some frame (contact reached)."""
    deep, worst = d_before.max(), d_resim.max()
    assert deep > 1.5 * MM, f"the input motion should go {deep / MM:.2f} mm into the prop: misplaced test"
    assert worst <= 0.5 * MM, f"a proxy sphere is {worst / MM:.2f} mm inside the prop"
    assert worst >= -1.0 * MM, f"the finger never reaches the prop ({-worst / MM:.2f} mm away)"


def suzanne(size=0.06):
    """Suzanne scaled to ``size`` (about her width), face up."""
    bpy.ops.mesh.primitive_monkey_add(size=size)
    monkey = bpy.context.active_object
    monkey.name = "Suzanne"
    return monkey


def _place_top_at(obj, xy, z):
    """Translate ``obj`` so that its highest world vertex near ``xy`` lies at (xy, z)."""
    bpy.context.view_layer.update()
    M = np.array(obj.matrix_world)
    v = np.array([M[:3, :3] @ np.array(p.co) + M[:3, 3] for p in obj.data.vertices])
    top = v[np.argmax(v[:, 2])]
    M[:3, 3] += np.r_[np.asarray(xy) - top[:2], z - top[2]]
    obj.matrix_world = Matrix(M.tolist())
    bpy.context.view_layer.update()


def _index_tip_low(hand, frame):
    """(xy of the index tip's lowest proxy, its lowest point's z) at ``frame``."""
    bpy.context.scene.frame_set(frame)
    c, r = sc.spheres(hand)
    index = [k for k, o in enumerate(sc.proxies(hand)) if o.parent_bone.startswith("index_distal")]
    low = min(index, key=lambda k: c[k, 2] - r[k])
    return c[low, :2].copy(), float(c[low, 2] - r[low]), low


def test_the_mesh_judge_agrees_with_the_box_formula(empty_scene):
    """mesh_depth on a turned, moved cube equals the closed-form box depth (tests/blender/scenes.py) for
    spheres inside, outside and across its faces (to 0.1 µm: mathutils works in float32)."""
    bpy.ops.mesh.primitive_cube_add(size=0.02, location=(0.1, -0.05, 0.2), rotation=(0.3, -0.2, 0.7))
    cube = bpy.context.active_object
    bpy.context.view_layer.update()
    rng = np.random.default_rng(5)
    c = np.array(cube.matrix_world.translation) + rng.uniform(-0.02, 0.02, (200, 3))
    r = rng.uniform(0.001, 0.008, 200)
    np.testing.assert_allclose(mesh_depth(cube)(c, r), sc.box_depth(cube)(c, r), atol=1e-7)  # mathutils is float32


# ---------------------------------------------------------------- Suzanne


def test_sensorless_take_against_suzanne(empty_scene, tmp_path):
    """The sample's markers CSV alone (Estimate uses the prior), Suzanne's head 3 mm above the captured
    plate under the stroking index tip: the capture goes into her, the resimulation touches and stays out."""
    path = tmp_path / "markers_only.csv"
    shutil.copy(sc.SAMPLE.parent / "sample_stroke_markers.csv", path)
    hand = sc.add_hand()
    sc.activate(hand)
    assert bpy.ops.icap.import_capture(filepath=str(path), markers=False) == {"FINISHED"}
    assert bpy.ops.icap.estimate() == {"FINISHED"}
    assert "icap_prior_firmness" in hand
    monkey = suzanne()
    _place_top_at(monkey, sc.WHERE[:2], sc.TOP)
    capture = ownership.capture_action(hand)
    resim = _resimulated(hand, monkey)
    frames = sc.frames_of(resim)
    judge = mesh_depth(monkey)
    d_capture, d_resim = _depths(hand, judge, capture, frames), _depths(hand, judge, resim, frames)
    print(f"sensorless on Suzanne: capture {d_capture.max() / MM:.3f} mm in, resimulated {d_resim.max() / MM:.3f} mm")
    _assert_stopped_and_touching(d_capture, d_resim)


def test_keyframed_hand_against_suzanne(empty_scene):
    """A keyframed index finger (Interaction from Animation, the prior) closing on Suzanne's head,
    its keys 3 mm into her at the end of the closing: touches, never > 0.5 mm in."""
    hand = sc.add_hand()
    keys = _keyframed_index(hand, f1=40, hold=20)
    xy, low, _ = _index_tip_low(hand, 40)
    monkey = suzanne()
    _place_top_at(monkey, xy, low + 0.003)
    sc.activate(hand)
    assert bpy.ops.icap.interaction_from_animation() == {"FINISHED"}
    resim = _resimulated(hand, monkey)
    frames = sc.frames_of(resim)
    judge = mesh_depth(monkey)
    d_keys, d_resim = _depths(hand, judge, keys, frames), _depths(hand, judge, resim, frames)
    print(f"keyframed on Suzanne: keys {d_keys.max() / MM:.3f} mm in, resimulated {d_resim.max() / MM:.3f} mm")
    _assert_stopped_and_touching(d_keys, d_resim)


# ---------------------------------------------------------------- an animated cup


def cup(radius=0.035, height=0.06, name="Cup"):
    """A closed cylinder (the cup, its lid closed), origin on its axis at the bottom."""
    bpy.ops.mesh.primitive_cylinder_add(vertices=64, radius=radius, depth=height, end_fill_type="NGON")
    obj = bpy.context.active_object
    obj.name = name
    for v in obj.data.vertices:
        v.co.z += height / 2
    obj.data.update()
    return obj


LIFT, TURN = 0.015, np.radians(15.0)
MOVING, STOP = 45, 70  # the frames the cup and the carrier lift and turn over


def _key_lift_and_turn(obj, f0, f1, lift=LIFT, turn=TURN):
    """Keys on ``obj``: still to f0, then lifted ``lift`` and turned ``turn`` about its vertical axis by f1."""
    z0, a0 = obj.location.z, obj.rotation_euler.z
    for frame, k in ((1, 0.0), (f0, 0.0), (f1, 1.0)):
        obj.location.z = z0 + lift * k
        obj.rotation_euler.z = a0 + turn * k
        obj.keyframe_insert("location", index=2, frame=frame)
        obj.keyframe_insert("rotation_euler", index=2, frame=frame)


def _cup_scene(carried=True, lift=LIFT, turn=TURN, offset=(0.0, 0.025), into=0.004):
    """A keyframed hand carried by an animated 'Carrier' empty, its index closing on the lid of a cup
    (its lowest proxy's keys 4 mm under the lid at frame 40, held to 70); from frame 45 to 70 cup and
    carrier lift and turn together about the cup's axis (2.5 cm from the fingertip): the hand carries it."""
    scene = bpy.context.scene
    hand = sc.add_hand()
    keys = _keyframed_index(hand, f1=40, hold=30)
    xy, low, tip = _index_tip_low(hand, 40)
    axis = xy + np.asarray(offset)
    mug = cup()
    mug.location = (axis[0], axis[1], low + into - 0.06)
    _key_lift_and_turn(mug, MOVING, STOP, lift, turn)
    if carried:
        carrier = bpy.data.objects.new("Carrier", None)
        scene.collection.objects.link(carrier)
        carrier.location = mug.location
        bpy.context.view_layer.update()
        hand.parent = carrier
        hand.matrix_parent_inverse = carrier.matrix_world.inverted()
        _key_lift_and_turn(carrier, MOVING, STOP, lift, turn)
    sc.activate(hand)
    assert bpy.ops.icap.interaction_from_animation() == {"FINISHED"}
    return hand, keys, mug, tip


def _slide_on_cup(hand, mug, frames, depth, tip, moving):
    """The index tip's contact point (its proxy centre minus radius along the lid's normal, in the cup's
    frame) over the frames from ``moving`` on where it touches (gap ≤ 0.2 mm): its largest excursion from
    the first (m), and how many frames."""
    scene = bpy.context.scene
    pts = []
    for k, f in enumerate(frames):
        if f < moving or depth[k, tip] < -0.2 * MM:
            continue
        scene.frame_set(int(f))
        c, r = sc.spheres(hand)
        local = np.array(mug.matrix_world.inverted() @ Vector(c[tip]))
        pts.append(local - [0, 0, r[tip]])
    pts = np.array(pts)
    assert len(pts) >= 10, f"only {len(pts)} contact frames"
    return np.linalg.norm(pts - pts[0], axis=1).max(), len(pts)


def test_keyframed_hand_carried_cup_lifts_and_turns(empty_scene):
    """The animated cup (lift 1.5 cm, turn 15°): contact reached, no proxy > 0.5 mm inside at any frame,
    and the fingertip carried by the lid: while the cup moves (frames 45..70) its contact point slides
    ≤ 1 mm in the cup's frame.  (While the keys still close the finger, frames ~32..40, they drag the
    tip across the lid faster than friction holds it: it slips there, as Coulomb says, and that is not
    judged.)  Control: the same take with the cup's keys removed (simulated static where it
    stands) and judged against the moving cup goes > 0.5 mm in, so the test sees a static treatment."""
    hand, keys, mug, tip = _cup_scene()
    resim = _resimulated(hand, mug)
    frames = sc.frames_of(resim)
    judge = mesh_depth(mug)
    d_keys = _depths(hand, judge, keys, frames)
    d_resim = _depths(hand, judge, resim, frames)
    _assert_stopped_and_touching(d_keys, d_resim)
    hand.animation_data.action = resim
    slide, n = _slide_on_cup(hand, mug, frames, d_resim, tip, MOVING)
    print(f"cup: deepest {d_resim.max() / MM:.3f} mm, slide {slide / MM:.3f} mm over {n} contact frames")
    assert slide <= 1.0 * MM, f"the fingertip slid {slide / MM:.2f} mm on the lid"
    # control: the cup treated as static (its keys removed for the run), judged against the moving cup
    cup_keys = mug.animation_data.action
    bpy.context.scene.frame_set(1)
    mug.animation_data.action = None
    hand.animation_data.action = keys
    static = _resimulated(hand, mug)
    mug.animation_data.action = cup_keys
    d_static = _depths(hand, judge, static, frames)
    print(f"cup treated as static: {d_static.max() / MM:.3f} mm inside the moving cup")
    assert d_static.max() > 0.5 * MM


def _turning_cup(scene, beside=(0.0, -0.01), into=0.004):
    """The hand still in the world, its index tip resting on the lid (keys ``into`` under it); the cup's
    axis ``beside`` the resting tip (found by a first run on the still cup), keyed to turn TURN over
    frames MOVING..STOP.  -> hand, its keys, the cup, the tip proxy, the tip's resting centre."""
    hand, keys, mug, tip = _cup_scene(carried=False, lift=0.0, turn=0.0, into=into)
    _resimulated(hand, mug)
    scene.frame_set(MOVING)
    c, _r = sc.spheres(hand)
    mug.animation_data_clear()
    mug.location = (c[tip, 0] + beside[0], c[tip, 1] + beside[1], mug.location.z)
    _key_lift_and_turn(mug, MOVING, STOP, 0.0, TURN)
    hand.animation_data.action = keys
    return hand, keys, mug, tip, c[tip]


def test_a_turning_cup_drags_the_resting_fingertip(empty_scene):
    """The hand still in the world, its index tip resting on the lid; the cup turns 15° (frames 45..70)
    about its axis 1 cm beside the tip (−y of it: the lid pulls the tip along −x, back towards the palm,
    2.6 mm in the world): friction carries the tip, so in the cup's frame it slides ≤ 1 mm, and no proxy
    is > 0.5 mm inside.  (Turned the other way, pushing the tip out along the finger, the same press
    does not hold it: it slips, friction cone saturated, and is not judged here.)  Control: simulated
    with the cup's keys removed (static), the tip stays where it is and slides > 2 mm on the turning lid."""
    scene = bpy.context.scene
    hand, keys, mug, tip, rest = _turning_cup(scene)
    resim = _resimulated(hand, mug)
    frames = sc.frames_of(resim)
    judge = mesh_depth(mug)
    d_resim = _depths(hand, judge, resim, frames)
    _assert_stopped_and_touching(_depths(hand, judge, keys, frames), d_resim)
    hand.animation_data.action = resim
    slide, n = _slide_on_cup(hand, mug, frames, d_resim, tip, MOVING)
    scene.frame_set(STOP)
    moved = np.linalg.norm(sc.spheres(hand)[0][tip] - rest)
    print(
        f"turning cup: deepest {d_resim.max() / MM:.3f} mm, tip carried {moved / MM:.2f} mm in the world, "
        f"slide {slide / MM:.3f} mm over {n} contact frames"
    )
    assert slide <= 1.0 * MM, f"the fingertip slid {slide / MM:.2f} mm on the turning lid"
    cup_keys = mug.animation_data.action
    scene.frame_set(1)
    mug.animation_data.action = None
    hand.animation_data.action = keys
    static = _resimulated(hand, mug)
    mug.animation_data.action = cup_keys
    d_static = _depths(hand, judge, static, frames)
    slide_static, _ = _slide_on_cup(hand, mug, frames, d_static, tip, MOVING)
    print(f"cup treated as static: slide {slide_static / MM:.3f} mm on the turning lid")
    assert slide_static > 2.0 * MM
