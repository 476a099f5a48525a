"""solver.rig_model: a HandModel from a rig's rest bones, against independent answers."""

import numpy as np
import pytest

import solver
from solver import rig_model as rm
from solver.spatial import rotation_about_axis

R_FIX = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def _rolled(rest, rng):
    """The same bones with random rolls about their own axes (no bone axes given: no roll snap)."""
    frames = {}
    for b, F in rest.frames.items():
        G = F.copy()
        G[:3, :3] = F[:3, :3] @ rotation_about_axis(np.array([1.0, 0, 0]), rng.uniform(-np.pi, np.pi))
        frames[b] = G
    return rm.BoneRest(frames, dict(rest.lengths))


def _mirror(rest):
    return rm._mirrored(rest)


@pytest.fixture
def rng():
    return np.random.default_rng(11)


def test_rest_frames_are_the_bones_and_the_default_hand_comes_back(rng):
    default = solver.default_hand()
    rest = rm.default_rest()
    model = rm.build_rig_model(rest, "R").model
    assert model.names == default.names
    F = solver.forward_kinematics(model, np.zeros(model.n))
    Fd = solver.forward_kinematics(default, np.zeros(default.n))
    np.testing.assert_allclose(F, Fd, atol=1e-12)
    theta = rng.uniform(default.limits[:, 0], default.limits[:, 1], (20, default.n))
    # every hinge of the default hand is found again from its geometry (bar the palm arch, ≤ 15° off)
    arch = [default.index(n) for n in ("ring_metacarpal.flex", "little_metacarpal.flex")]
    keep = np.setdiff1d(np.arange(default.n), arch)
    world = np.einsum("nij,nj->ni", F[:, :3, :3], model.axes)
    world_d = np.einsum("nij,nj->ni", Fd[:, :3, :3], default.axes)
    np.testing.assert_allclose(world[keep], world_d[keep], atol=1e-9)
    assert np.all(np.einsum("ni,ni->n", world[arch], world_d[arch]) > np.cos(np.radians(15)))
    theta[:, arch] = 0.0
    np.testing.assert_allclose(
        solver.forward_kinematics(model, theta)[..., :3, 3],
        solver.forward_kinematics(default, theta)[..., :3, 3],
        atol=1e-9,
    )


def test_bone_roll_does_not_change_the_motion(rng):
    rest = rm.default_rest()
    a = rm.build_rig_model(rm.BoneRest(rest.frames, rest.lengths), "R").model
    b = rm.build_rig_model(_rolled(rest, rng), "R").model
    theta = rng.uniform(a.limits[:, 0], a.limits[:, 1], (10, a.n))
    np.testing.assert_allclose(
        solver.forward_kinematics(a, theta)[..., :3, 3], solver.forward_kinematics(b, theta)[..., :3, 3], atol=1e-6
    )


def test_left_hand_is_the_mirror_image_for_the_same_angles(rng):
    rest = rm.default_rest()
    right = rm.build_rig_model(rm.BoneRest(rest.frames, rest.lengths), "R").model
    left = rm.build_rig_model(_mirror(_rolled(rest, rng)), "L").model
    theta = rng.uniform(right.limits[:, 0], right.limits[:, 1], (10, right.n))
    p_r = solver.forward_kinematics(right, theta)[..., :3, 3]
    p_l = solver.forward_kinematics(left, theta)[..., :3, 3]
    np.testing.assert_allclose(p_l, p_r * [-1, 1, 1], atol=1e-6)
    np.testing.assert_allclose(left.limits, right.limits)


def test_flexion_curls_every_finger_to_the_palm():
    model = rm.build_rig_model(rm.default_rest(), "R").model
    F0 = solver.forward_kinematics(model, np.zeros(model.n))
    palmar = -F0[model.index("palm.dev"), :3, 2]
    for f in ("index", "middle", "ring", "little"):
        j = model.index(f"{f}_proximal.flex")
        theta = np.zeros(model.n)
        theta[j] = 0.5
        tip = model.index(f"{f}_distal.flex")
        d = solver.forward_kinematics(model, theta)[tip, :3, 3] - F0[tip, :3, 3]
        assert d @ palmar > 0.01, f


def test_bone_roll_snaps_the_hinge_onto_the_bone_axis():
    rest = rm.default_rest()
    # roll every bone so that its X is the (negative) flexion axis within 5°: the axis snaps onto it
    model = rm.build_rig_model(rest, "R").model
    for name in ("index_middle.flex", "thumb_distal.flex"):
        a = R_FIX.T @ model.axes[model.index(name)]  # bone coordinates
        np.testing.assert_allclose(np.abs(a), [1, 0, 0], atol=1e-12)


def test_limits_given_override_the_defaults():
    model = rm.build_rig_model(rm.default_rest(), "R", limits={"index_middle.flex": (0.0, 1.0)}).model
    np.testing.assert_allclose(model.limits[model.index("index_middle.flex")], (0.0, 1.0))


def test_missing_bones_are_named():
    rest = rm.default_rest()
    del rest.frames["ring_middle"], rest.frames["thumb_distal"]
    with pytest.raises(solver.IcapError, match="lacks the hand bones thumb_distal, ring_middle"):
        rm.build_rig_model(rest, "R")


def test_a_rig_without_metacarpals_drops_the_palm_arch():
    rest = rm.default_rest()
    for b in rm.OPTIONAL_BONES:
        del rest.frames[b]
    model = rm.build_rig_model(rest, "R").model
    assert model.n == 22 and "ring_metacarpal.flex" not in model.names


def test_proxies_scale_with_the_hand():
    rest = rm.default_rest()
    big = rm.BoneRest({b: F * [[1], [1], [1], [1]] for b, F in rest.frames.items()}, dict(rest.lengths))
    for F in big.frames.values():
        F[:3, 3] *= 1.2
    big.lengths = {b: 1.2 * v for b, v in rest.lengths.items()}
    a, b = rm.build_rig_model(rest, "R"), rm.build_rig_model(big, "R")
    assert b.scale / a.scale == pytest.approx(1.2)
    np.testing.assert_allclose(b.model.proxy_radii, 1.2 * a.model.proxy_radii)


def test_marker_set_carried_onto_a_mirrored_larger_rig_is_the_mirror_image(rng):
    default = solver.default_hand()
    ms = solver.default_marker_set(default)
    rest = rm.default_rest()
    big = rm.BoneRest({b: F.copy() for b, F in rest.frames.items()}, {b: 1.1 * v for b, v in rest.lengths.items()})
    for F in big.frames.values():
        F[:3, 3] *= 1.1
    rigm = rm.build_rig_model(_mirror(_rolled(big, rng)), "L")
    binding = rm.Binding.of(rigm, {})
    adapted = rm.adapt_marker_set(ms, default, rigm.model, binding)
    p = solver.markerset.marker_positions(default, ms, np.zeros(default.n))
    q = solver.markerset.marker_positions(rigm.model, adapted, np.zeros(rigm.model.n))
    np.testing.assert_allclose(q, 1.1 * p * [-1, 1, 1], atol=1e-6)


def test_binding_round_trips_through_json():
    rigm = rm.build_rig_model(rm.default_rest(), "R")
    b = rm.Binding.of(rigm, {"palm": "hand.R"}, "rigify_metarig")
    c = rm.Binding.from_json(b.to_json())
    assert c.bone_map == b.bone_map and c.preset == "rigify_metarig"
    np.testing.assert_allclose(c.canon, b.canon)
    with pytest.raises(solver.IcapError, match="bind the armature again"):
        rm.Binding.from_json('{"bone_map": {}}')


def test_handedness_from_the_rest_pose():
    rest = rm.default_rest()
    side, h = rm.handedness(rest)
    assert side == "R" and h < -0.2
    side, h2 = rm.handedness(rm._mirrored(rest))
    assert side == "L" and h2 == pytest.approx(-h)
