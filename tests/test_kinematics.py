"""solver.kinematics against closed forms and central finite differences of forward kinematics."""

import json

import numpy as np
import pytest

import solver
from solver import spatial as sp

from helpers import random_transform, random_tree


def planar_chain(lengths):
    """n hinges about z, each link of length l_i along x: a planar serial arm."""
    n = len(lengths)
    offsets = [np.eye(4)] + [sp.make_transform(p=(l, 0, 0)) for l in lengths[:-1]]
    return solver.HandModel(
        [f"j{i}" for i in range(n)], list(range(-1, n - 1)), np.array(offsets), np.tile([0, 0, 1.0], (n, 1))
    )


def test_planar_chain_matches_closed_form(rng):
    lengths = np.array([0.045, 0.027, 0.02])
    model = planar_chain(lengths)
    theta = rng.uniform(-1.5, 1.5, size=(64, 3))
    frames = solver.forward_kinematics(model, theta)
    tip_local = np.array([lengths[-1], 0, 0])
    tip = sp.transform_points(frames[:, -1], tip_local)
    cum = np.cumsum(theta, axis=1)
    x = (lengths * np.cos(cum)).sum(1)
    y = (lengths * np.sin(cum)).sum(1)
    np.testing.assert_allclose(tip, np.stack([x, y, 0 * x], 1), atol=1e-14)
    # Closed-form planar Jacobian: ∂x/∂θ_j = -Σ_{k≥j} l_k sin(φ_k), ∂y/∂θ_j = Σ_{k≥j} l_k cos(φ_k)
    Ji = solver.point_jacobian(model, theta, 2, tip)
    for j in range(3):
        np.testing.assert_allclose(Ji[:, 0, j], -(lengths[j:] * np.sin(cum[:, j:])).sum(1), atol=1e-14)
        np.testing.assert_allclose(Ji[:, 1, j], (lengths[j:] * np.cos(cum[:, j:])).sum(1), atol=1e-14)
    np.testing.assert_allclose(Ji[:, 2], 0, atol=1e-15)


def _point_motion_fd(model, theta, root, j, links, local, h=1e-6):
    """∂x/∂θ_j by central differences for points ``local`` (N, 3) fixed on ``links`` (N,) -> (N, 3) world."""
    tp, tm = theta.copy(), theta.copy()
    tp[j] += h
    tm[j] -= h
    return (
        sp.transform_points(solver.forward_kinematics(model, tp, root)[links], local)
        - sp.transform_points(solver.forward_kinematics(model, tm, root)[links], local)
    ) / (2 * h)


def _twist_fd(model, theta, root, j, h=1e-6):
    """World twists of every link for θ̇_j = 1 by central differences: (dT/dθ_j) T⁻¹ -> (n, 6)."""
    tp, tm = theta.copy(), theta.copy()
    tp[j] += h
    tm[j] -= h
    dT = (solver.forward_kinematics(model, tp, root) - solver.forward_kinematics(model, tm, root)) / (2 * h)
    xi = dT @ sp.invert_transform(solver.forward_kinematics(model, theta, root))
    return np.concatenate([sp.unskew(xi[:, :3, :3]), xi[:, :3, 3]], axis=1)


@pytest.mark.parametrize("seed", range(10))
def test_joint_torques_of_point_forces_do_the_virtual_work_of_the_forces(seed):
    """Pose.joint_torques: τ = Σ J_iᵀ f_i, so τ_j = Σ_i f_i · ∂x_i/∂θ_j (virtual work), checked against
    central differences of the points' world positions, several points per link on random trees."""
    from solver.kinematics import Pose

    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 25))
    model = random_tree(rng, n)
    theta = rng.uniform(-np.pi, np.pi, size=n)
    root = random_transform(rng)
    links = rng.integers(0, n, size=12)
    local = rng.normal(scale=0.03, size=(12, 3))
    forces = rng.normal(size=(12, 3))
    frames = solver.forward_kinematics(model, theta, root)
    tau = Pose(model, theta, root).joint_torques(links, sp.transform_points(frames[links], local), forces)
    for j in range(n):
        dx = _point_motion_fd(model, theta, root, j, links, local)
        np.testing.assert_allclose(tau[j], np.sum(forces * dx), atol=1e-8, err_msg=f"seed {seed}, joint {j}")


@pytest.mark.parametrize("seed", range(50))
def test_jacobians_match_finite_differences_on_random_trees(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 31))
    model = random_tree(rng, n)
    theta = rng.uniform(-np.pi, np.pi, size=n)
    root = random_transform(rng)
    J = solver.spatial_jacobian(model, theta, root)
    frames = solver.forward_kinematics(model, theta, root)
    for j in range(n):
        fd = _twist_fd(model, theta, root, j)  # (n links, 6)
        for i in range(n):
            expected = J[:, j] * model.ancestors[i, j]  # (J S_i)[:, j]
            np.testing.assert_allclose(fd[i], expected, atol=1e-7, err_msg=f"tree seed {seed}, link {i}, joint {j}")
    # J_i for a point on each link against the derivative of the point's world position
    for i in range(n):
        r_local = rng.normal(scale=0.03, size=3)
        r = sp.transform_points(frames[i], r_local)
        Ji = solver.point_jacobian(model, theta, i, r, root)
        for j in range(n):
            fd = _point_motion_fd(model, theta, root, j, [i], r_local[None])[0]
            np.testing.assert_allclose(Ji[:, j], fd, atol=1e-8, err_msg=f"seed {seed}, link {i}, joint {j}")
        # eq. 4 literally: J_i = Γ(r) J S_i
        np.testing.assert_allclose(Ji, sp.gamma(r) @ J @ solver.selection(model, i), atol=1e-14)


def test_batch_equals_frame_by_frame(rng):
    model = random_tree(rng, 17)
    theta = rng.uniform(-2, 2, size=(9, 17))
    root = random_transform(rng, 9)
    F = solver.forward_kinematics(model, theta, root)
    J = solver.spatial_jacobian(model, theta, root)
    pts = rng.normal(size=(9, 3))
    Ji = solver.point_jacobian(model, theta, 5, pts, root)
    for t in range(9):
        np.testing.assert_allclose(F[t], solver.forward_kinematics(model, theta[t], root[t]), atol=1e-14)
        np.testing.assert_allclose(J[t], solver.spatial_jacobian(model, theta[t], root[t]), atol=1e-14)
        np.testing.assert_allclose(Ji[t], solver.point_jacobian(model, theta[t], 5, pts[t], root[t]), atol=1e-14)
    # a root pose composes on the left
    np.testing.assert_allclose(F, root[:, None] @ solver.forward_kinematics(model, theta), atol=1e-14)
    # one Pose serves FK and Jacobians alike, batched or single
    pose = solver.Pose(model, theta, root)
    np.testing.assert_array_equal(pose.frames, F)
    np.testing.assert_allclose(pose.jacobians([5], pts[:, None])[:, 0], Ji, atol=1e-15)
    single = solver.Pose(model, theta[2], root[2])
    np.testing.assert_allclose(single.frames, F[2], atol=1e-15)
    np.testing.assert_allclose(single.jacobians([5], pts[2:3])[0], Ji[2], atol=1e-15)


def test_effective_compliance_is_symmetric_psd_and_predicts_displacement(rng):
    """G = J C Jᵀ against the displacement of the contact points when θ = θr + C Jᵀ f (eq. 1, 2, 6)."""
    hand = solver.default_hand()
    tips = solver.fingertips(hand)
    links = [l for l, _ in tips][:3]
    theta_r = np.mean(hand.limits, axis=1)
    C = rng.uniform(0.5, 10, size=hand.n)
    frames = solver.forward_kinematics(hand, theta_r)
    pts = np.array([sp.transform_points(frames[l], p) for l, p in tips[:3]])
    Jq = solver.point_jacobians(hand, theta_r, links, pts)  # (3, 3, n)
    np.testing.assert_allclose(
        solver.point_jacobians(hand, theta_r, links, [p for _, p in tips[:3]], local=True), Jq, atol=1e-15
    )
    G = solver.effective_compliance(Jq, C)
    assert G.shape == (9, 9)
    np.testing.assert_allclose(G, G.T, atol=1e-15)
    assert np.linalg.eigvalsh(G).min() > -1e-12
    np.testing.assert_allclose(solver.effective_compliance(Jq, np.diag(C)), G, atol=1e-15)
    # the fingers share the wrist: contacts couple, off-diagonal blocks are not zero
    assert np.abs(G[:3, 3:6]).max() > 1e-4

    # small forces: displacement of the contact points from FK ≈ G f, with a second-order error
    def displacement(f):
        tau = np.einsum("kin,ki->n", Jq, f.reshape(3, 3))  # τ = Σ J_iᵀ f_i (eq. 2)
        frames2 = solver.forward_kinematics(hand, theta_r + C * tau)  # θ = θr + C τ (eq. 1)
        return np.concatenate([sp.transform_points(frames2[l], p) - pts[k] for k, (l, p) in enumerate(tips[:3])])

    f = rng.normal(scale=1e-3, size=9)
    err1 = np.abs(displacement(f) - G @ f).max()
    err2 = np.abs(displacement(f / 2) - G @ f / 2).max()
    assert err1 < 5e-3 * np.abs(G @ f).max()
    assert 3.0 < err1 / err2 < 5.0
    # batched over frames
    Gb = solver.effective_compliance(np.stack([Jq, Jq]), np.stack([C, 2 * C]))
    np.testing.assert_allclose(Gb[1], 2 * G, atol=1e-14)
    with pytest.raises(ValueError, match="compliance has shape"):
        solver.effective_compliance(Jq, C[:5])


def test_default_hand_joints_reach_and_proxies(hand):
    assert hand.n >= 20
    assert hand.n == 24
    assert len(hand.children(-1)) == 1
    tips = solver.fingertips(hand)
    names = [hand.names[l].split("_")[0] for l, _ in tips]
    assert names == ["thumb", "index", "middle", "ring", "little"]
    frames = solver.forward_kinematics(hand, np.zeros(hand.n))
    reach = {n: np.linalg.norm(sp.transform_points(frames[l], p)) for n, (l, p) in zip(names, tips)}
    # hand length (wrist crease to middle fingertip) is 0.19 m; the middle finger is the longest
    assert 0.18 < reach["middle"] < 0.20
    assert max(reach, key=reach.get) == "middle"
    assert reach["little"] < reach["ring"] < reach["middle"]
    # every link that is a real bone carries proxies; the palm too
    bones = {n.split(".")[0] for n in hand.names}
    bones_with_proxies = {hand.names[s.link].split(".")[0] for s in hand.proxies}
    assert bones - bones_with_proxies <= {"ring_metacarpal", "little_metacarpal"}
    assert "palm" in bones_with_proxies
    # a fist: fully flexed index fingertip ends on the palm side, near the palm
    theta = np.zeros(hand.n)
    for k, name in enumerate(hand.names):
        if name.startswith("index_") and name.endswith(".flex"):
            theta[k] = hand.limits[k, 1]
    l, p = tips[1]
    tip = sp.transform_points(solver.forward_kinematics(hand, theta)[l], p)
    assert tip[2] < -0.01 and tip[0] < 0.1
    # scaling the hand scales the reach
    small = solver.default_hand(hand_length=0.17)
    fs = solver.forward_kinematics(small, np.zeros(small.n))
    l, p = solver.fingertips(small)[2]
    np.testing.assert_allclose(np.linalg.norm(sp.transform_points(fs[l], p)), reach["middle"] * 0.17 / 0.19)


def _args():
    return dict(
        names=["a", "b", "c"],
        parents=[-1, 0, 1],
        offsets=np.tile(np.eye(4), (3, 1, 1)),
        axes=np.tile([0, 0, 1.0], (3, 1)),
    )


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(parents=[-1, 1, 1]), r"joint 1 \('b'\) has parent 1"),
        (dict(parents=[-1, 0, 5]), r"joint 2 \('c'\) has parent 5"),
        (dict(axes=np.array([[0, 0, 1.0], [0, 0, 0], [0, 0, 1]])), r"axis of joint 1 \('b'\)"),
        (dict(axes=np.array([[0, 0, 1.0], [0, 0, 1], [np.nan, 0, 1]])), r"axis of joint 2 \('c'\)"),
        (dict(offsets=np.stack([np.eye(4), np.diag([1, 1, 2.0, 1]), np.eye(4)])), r"offset of joint 1 \('b'\)"),
        (dict(offsets=np.stack([np.eye(4), np.eye(4), np.diag([-1, 1, 1.0, 1])])), r"offset of joint 2 \('c'\)"),
        (dict(offsets=np.tile(np.eye(4), (2, 1, 1))), r"offsets has shape \(2, 4, 4\)"),
        (dict(axes=np.zeros((3, 2))), r"axes has shape"),
        (dict(parents=[-1, 0]), r"parents has shape"),
        (dict(names=["a", "b", "a"]), r"'a' is used by joints 0 and 2"),
    ],
)
def test_bad_models_name_the_joint(change, message):
    args = _args() | change
    with pytest.raises(ValueError, match=message):
        solver.HandModel(**args)


def test_bad_proxy_and_theta():
    with pytest.raises(ValueError, match="proxy 0 is on link 'z'"):
        solver.HandModel(**_args(), proxies=[("z", (0, 0, 0), 0.01)])
    with pytest.raises(ValueError, match="radius"):
        solver.HandModel(**_args(), proxies=[("a", (0, 0, 0), -0.01)])
    m = solver.HandModel(**_args())
    with pytest.raises(ValueError, match=r"theta has shape \(4,\)"):
        solver.forward_kinematics(m, np.zeros(4))
    with pytest.raises(ValueError, match="root has shape"):
        solver.forward_kinematics(m, np.zeros((5, 3)), root=np.eye(4)[None].repeat(4, 0))
    with pytest.raises(ValueError, match="no joint named 'q'"):
        solver.point_jacobian(m, np.zeros(3), "q", np.zeros(3))


def test_json_round_trip(tmp_path, hand, rng):
    path = tmp_path / "hand.json"
    solver.save_hand_model(hand, path)
    back = solver.load_hand_model(path)
    assert back.names == hand.names
    theta = rng.uniform(-1, 1, size=(5, hand.n))
    np.testing.assert_array_equal(solver.forward_kinematics(back, theta), solver.forward_kinematics(hand, theta))
    assert back.proxies == hand.proxies
    np.testing.assert_array_equal(back.limits, hand.limits)


def test_json_errors_name_the_file_and_field(tmp_path, hand):
    d = hand.to_dict()
    bad_version = tmp_path / "v2.json"
    bad_version.write_text(json.dumps(d | {"version": 2}))
    with pytest.raises(ValueError, match=r"v2.json: HandModel file version 2 is not supported"):
        solver.load_hand_model(bad_version)
    missing = tmp_path / "missing.json"
    missing.write_text(json.dumps({k: v for k, v in d.items() if k != "axes"}))
    with pytest.raises(ValueError, match=r"missing.json: missing field 'axes'"):
        solver.load_hand_model(missing)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"format": "something else", "version": 1}))
    with pytest.raises(ValueError, match="field 'format'"):
        solver.load_hand_model(other)
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps(d)[:-40])
    with pytest.raises(ValueError, match="broken.json: not valid JSON"):
        solver.load_hand_model(broken)
    wrong_parent = tmp_path / "parent.json"
    wrong_parent.write_text(json.dumps(d | {"parents": [0] + d["parents"][1:]}))
    with pytest.raises(ValueError, match=r"parent.json: .*joint 0 \('palm.flex'\) has parent 0"):
        solver.load_hand_model(wrong_parent)


@pytest.mark.parametrize("seed", range(5))
def test_fast_paths_match_the_plain_reference_loop(seed):
    """forward_kinematics (batched and one frame), Pose (the level-batched one-configuration pass),
    spatial_jacobian and point_jacobian against a plain joint-by-joint loop written from the
    definitions (tests/support/reference_kinematics.py), on random trees and roots."""
    from support.reference_kinematics import reference_frames, reference_point_jacobian, reference_spatial_jacobian

    rng = np.random.default_rng(seed)
    model = random_tree(rng, 12)
    theta = rng.uniform(-np.pi, np.pi, size=(4, model.n))
    root = random_transform(rng, 4)
    batch = solver.forward_kinematics(model, theta, root)
    J_batch = solver.spatial_jacobian(model, theta, root)
    for t in range(4):
        ref = reference_frames(model, theta[t], root[t])
        np.testing.assert_allclose(batch[t], ref, atol=1e-12)
        np.testing.assert_allclose(solver.forward_kinematics(model, theta[t], root[t]), ref, atol=1e-12)
        np.testing.assert_allclose(solver.Pose(model, theta[t], root[t]).frames, ref, atol=1e-12)
        np.testing.assert_allclose(J_batch[t], reference_spatial_jacobian(model, theta[t], root[t]), atol=1e-12)
        link = int(rng.integers(model.n))
        point = sp.transform_points(ref[link], rng.normal(scale=0.02, size=3))
        np.testing.assert_allclose(
            solver.point_jacobian(model, theta[t], link, point, root[t]),
            reference_point_jacobian(model, theta[t], link, point, root[t]),
            atol=1e-12,
        )


def test_pose_axes_are_the_spatial_jacobians_angular_rows(rng):
    model = random_tree(rng, 9)
    theta = rng.normal(size=(4, model.n))
    root = random_transform(rng, 4)
    J = solver.spatial_jacobian(model, theta, root)
    np.testing.assert_allclose(solver.Pose(model, theta, root).axes, J[:, :3, :], atol=1e-14)
    np.testing.assert_allclose(solver.Pose(model, theta[1], root[1]).axes, J[1, :3, :], atol=1e-14)


def test_a_mirrored_take_is_the_same_motion_seen_in_a_mirror(rng):
    """solver.mirrored_take: on the mirror image of the hand, with root W·root·M, every point of every
    link is where the world's mirror W (y -> −y) puts the original's (FK of both, independently);
    contact points and forces go through W; twice is the take itself."""
    from solver.compliance import ContactTrack
    from solver.ik import IKResult

    hand = solver.default_hand()
    T = 5
    theta = rng.uniform(*hand.limits.T, size=(T, hand.n))
    root = np.stack(
        [
            solver.make_transform(solver.rotation_about_axis(rng.normal(size=3), rng.normal()), rng.normal(size=3))
            for _ in range(T)
        ]
    )
    zero = np.zeros(T)
    ik = IKResult(theta, root, zero, zero.astype(int), zero.astype(bool), success=True, message="", iterations=0.0)
    cap = solver.Capture(times=np.arange(T) / 100.0, rate=100.0, marker_names=["a"], markers=rng.normal(size=(T, 1, 3)))
    track = ContactTrack(3, rng.normal(size=(T, 3)), rng.normal(size=(T, 3)))
    pose = solver.make_transform(solver.rotation_about_axis([1.0, 2.0, 0.5], 0.7), [0.1, 0.2, 0.3])
    setup = solver.CaptureSetup(sensors=[solver.ForceSensor("plate", pose)])
    take = solver.Take(capture=cap, ik=ik, tracks=[track], setup=setup)
    got, left = solver.mirrored_take(take, hand)
    assert solver.model_side(hand) == "right" and solver.model_side(left) == "left"
    W = np.diag([1.0, -1.0, 1.0])
    q = rng.normal(size=3)  # a point of each link, in the right hand's link frame; the mirror's holds W q
    for t in range(T):
        F = solver.forward_kinematics(hand, theta[t], root[t])
        Fm = solver.forward_kinematics(left, got.ik.theta[t], got.ik.root[t])
        np.testing.assert_allclose(
            Fm[:, :3, :3] @ (W @ q) + Fm[:, :3, 3], (F[:, :3, :3] @ q + F[:, :3, 3]) @ W, atol=1e-12
        )
    np.testing.assert_allclose(np.linalg.det(got.ik.root[:, :3, :3]), 1.0)
    np.testing.assert_allclose(got.tracks[0].forces, track.forces @ W)
    np.testing.assert_allclose(got.capture.markers, cap.markers @ W)
    # the sensor's frame seen in the mirror: a point at q in its frame is where the mirror puts it
    mirrored = got.setup.sensors[0].pose
    np.testing.assert_allclose(mirrored[:3, :3] @ (W @ q) + mirrored[:3, 3], W @ (pose[:3, :3] @ q + pose[:3, 3]))
    assert np.linalg.det(mirrored[:3, :3]) == pytest.approx(1.0)
    back, right = solver.mirrored_take(got, left)
    np.testing.assert_allclose(back.ik.root, root, atol=1e-15)
    np.testing.assert_allclose(right.offsets, hand.offsets)
