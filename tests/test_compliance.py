"""Compliance estimation against synthetic captures with known C(t) and θr(t) (solver.synthetic)."""

import numpy as np
import pytest

import solver
from solver.compliance import InteractionTrajectory
from solver.synthetic import simulate_quasistatic, stroke_take

from support.pressing import INDEX_JOINTS


@pytest.fixture(scope="module")
def hand():
    return solver.default_hand()


def _take(hand, scale):
    t, theta_r, C, root, plate, proxy = stroke_take(hand, stiffness_scale=scale)
    sim = simulate_quasistatic(hand, theta_r, C, plate, proxy, mu=0.6, root=root)
    assert sim.success, sim.message
    return dict(
        t=t, theta_r=theta_r, C=C, root=np.broadcast_to(root, (len(t), 4, 4)), sim=sim, link=hand.proxies[proxy].link
    )


@pytest.fixture(scope="module")
def soft(hand):
    return _take(hand, 1.0)  # "exploring"


@pytest.fixture(scope="module")
def stiff(hand):
    return _take(hand, 0.5)  # "scratching": half the compliance


def estimate(hand, take, seed=None, s_theta=1e-3, s_force=5e-3, s_point=2e-4):
    sim = take["sim"]
    theta, force, point = sim.theta, sim.force, sim.point
    if seed is not None:
        rng = np.random.default_rng(seed)
        theta = theta + rng.normal(scale=s_theta, size=theta.shape)
        force = force + rng.normal(scale=s_force, size=force.shape)
        point = point + rng.normal(scale=s_point, size=point.shape)
    track = solver.ContactTrack(take["link"], point, force, name="index")
    return solver.estimate_interaction(hand, take["t"], theta, [track], root=take["root"])


def loaded_joints(hand, take):
    """The joints the stroke's contact torque stands out on (the index finger's flexion and the
    wrist's; its abduction and deviation get too little torque for the noise and are flagged)."""
    return np.array([hand.index(j) for j in INDEX_JOINTS])


def test_peak_forces_are_in_the_required_range(soft, stiff):
    assert 0.5 <= soft["sim"].force[:, 2].max() <= 2.0
    assert 0.5 <= stiff["sim"].force[:, 2].max() <= 2.0


def test_clean_capture_compliance_within_2_percent_and_onset_within_2_frames(hand, soft):
    traj = estimate(hand, soft)
    assert len(traj.events) == 1
    e = traj.events[0]
    true_onset = int(np.argmax(soft["sim"].state > 0))
    assert abs(e.frame - true_onset) <= 2
    joints = np.flatnonzero(e.valid)
    assert {hand.names[j] for j in joints} >= {
        "palm.flex",
        "index_proximal.flex",
        "index_middle.flex",
        "index_distal.flex",
    }
    rel = e.estimate[joints] / soft["C"][e.frame, joints] - 1
    assert np.abs(rel).max() < 0.02, dict(zip([hand.names[j] for j in joints], rel))
    # the joints no contact loads are never estimated
    assert np.all(np.isnan(e.estimate[~hand.ancestors[soft["link"]]]))


def test_reference_trajectory_reproduces_the_free_motion(hand, soft):
    traj = estimate(hand, soft)
    err = np.degrees(np.sqrt(np.mean((traj.theta_r - soft["theta_r"]) ** 2)))
    assert err < 0.2, err
    free = soft["sim"].state == 0
    np.testing.assert_allclose(traj.theta_r[free][:100], soft["sim"].theta[free][:100])  # θr = θ out of contact


def test_noisy_captures_over_ten_seeds(hand, soft):
    joints = loaded_joints(hand, soft)
    errs = []
    for seed in range(10):
        e = estimate(hand, soft, seed).events[0]
        errs.append(np.abs(e.estimate[joints] / soft["C"][e.frame, joints] - 1))
        assert np.all(e.valid[joints]), [hand.names[j] for j in joints if not e.valid[j]]
    errs = np.array(errs)
    median, p90 = np.median(errs, axis=0), np.quantile(errs, 0.9, axis=0)
    report = {hand.names[j]: (round(m, 3), round(p, 3)) for j, m, p in zip(joints, median, p90)}
    assert np.all(median <= 0.10) and np.all(p90 <= 0.25), report


def test_task_dependence_orders_stiff_and_soft_takes(hand, soft, stiff):
    joints = loaded_joints(hand, soft)
    right = 0
    for seed in range(10):
        c_soft = estimate(hand, soft, seed).events[0].estimate[joints]
        c_stiff = estimate(hand, stiff, seed + 100).events[0].estimate[joints]
        right += np.all(c_stiff < c_soft)
    assert right >= 10 * 0.95


def test_straight_finger_gives_flags_not_numbers(hand):
    """A straight index finger pushed along its own axis: no joint carries torque (singular posture)."""
    T = 400
    t = np.arange(T) / 500.0
    theta = np.zeros((T, hand.n))
    link, tip = solver.fingertips(hand)[1]
    frames = solver.forward_kinematics(hand, theta[0])
    r = solver.transform_points(frames[link], tip)
    base = frames[hand.index("index_proximal.flex"), :3, 3]
    axis = (r - base) / np.linalg.norm(r - base)
    rng = np.random.default_rng(0)
    force = -np.clip(t - 0.3, 0, None)[:, None] * 5.0 * axis + rng.normal(scale=5e-3, size=(T, 3))
    points = np.where((t > 0.3)[:, None], r, np.nan)
    theta_noisy = theta + rng.normal(scale=1e-3, size=theta.shape)
    traj = solver.estimate_interaction(hand, t, theta_noisy, [solver.ContactTrack(link, points, force)])
    assert len(traj.events) == 1
    e = traj.events[0]
    assert not e.valid.any()
    loaded = hand.ancestors[link]
    assert all(("torque" in s) or ("fit" in s) or ("implausible" in s) for s in e.reason[loaded])
    assert set(e.source[loaded]) == {"prior"}
    np.testing.assert_allclose(traj.compliance, 1.0)  # the prior, not the bad fits


def test_unplugged_sensor_gives_no_valid_estimate(hand, soft):
    rng = np.random.default_rng(5)
    T = len(soft["t"])
    track = solver.ContactTrack(soft["link"], np.full((T, 3), np.nan), rng.normal(scale=5e-3, size=(T, 3)))
    traj = solver.estimate_interaction(hand, soft["t"], soft["sim"].theta, [track], root=soft["root"])
    assert traj.events == []
    assert any("no contact detected" in s for s in traj.issues)
    np.testing.assert_array_equal(traj.theta_r, soft["sim"].theta)


def test_bad_input(hand, soft):
    T = len(soft["t"])
    track = solver.ContactTrack(soft["link"], soft["sim"].point, soft["sim"].force)
    with pytest.raises(ValueError, match="track 0 .* has 800 frames, theta has 10"):
        solver.estimate_interaction(hand, soft["t"][:10], soft["sim"].theta[:10], [track])
    with pytest.raises(ValueError, match="forces contain NaN"):
        solver.ContactTrack(3, np.zeros((5, 3)), np.full((5, 3), np.nan))
    with pytest.raises(ValueError, match="compliance has shape"):
        InteractionTrajectory(times=np.arange(T), theta_r=np.zeros((T, 3)), compliance=np.zeros((T, 4)))
