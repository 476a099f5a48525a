"""Resimulation that stays plausible where animators put props (issue 16): joint limits in the step's
LCP, a start inside a prop resolved over stated frames, joint damping, and report figures that mean
what they say."""

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

import solver
from solver import placements
from solver.kinematics import HandModel, Pose
from solver.setup import load_take
from solver.spatial import make_transform, transform_points
from solver.synthetic import plate_mesh

SAMPLE = Path(__file__).resolve().parents[1] / "icap_addon" / "data" / "sample_stroke.c3d"
RAMP_FRAMES = 25  # the issue's "first frames": the ramp (20 frames at 500 Hz by default) fits in them


@pytest.fixture(scope="module")
def hand():
    return solver.default_hand()


@pytest.fixture(scope="module")
def sample(hand):
    take = load_take(SAMPLE, hand)
    return solver.estimate_interaction(hand, take.capture.times, take.ik.theta, take.tracks, root=take.ik.root)


def blob(radius=0.03):
    """A closed, non-convex blobby mesh (Suzanne-like lumps: an icosphere with its radius modulated)."""
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    u = m.vertices
    r = 1.0 + 0.18 * np.sin(3 * u[:, 0]) * np.cos(2 * u[:, 1]) + 0.12 * u[:, 2] ** 2
    return trimesh.Trimesh(u * (radius * r / r.max())[:, None], m.faces, process=False)


PROPS = {
    "uv sphere": lambda: trimesh.creation.uv_sphere(radius=0.03),
    "icosphere": lambda: trimesh.creation.icosphere(subdivisions=2, radius=0.03),
    "box": lambda: trimesh.creation.box(extents=(0.06, 0.06, 0.06)),
    "blob": blob,
}


# Where the prop is put: beside the centre of a group of proxies, along an axis of the root frame.
# Below the palm (along its normal), and across the middle finger from the radial side (where the
# solver without limits bent the thumb 327° past its flexion limit).
PLACES = {"below the palm": ("palm", 2, -1.0), "across the middle finger": ("middle", 1, 1.0)}
# Two box placements found beyond those (issue 16), both a box held in the sample's curled fingers: on
# the back of the palm (ended 2.9 mm inside with 24.6°/frame jumps, later stalled 1.9 mm inside), and
# beyond the little finger's distal segment along the fingers (781 failed frames, later stalled 1.5 mm
# inside).  (The bisection of overlapping_pose finds the side of the palm the fingers curl to for both
# "palm" places: the names say which way the search starts, not where the box ends.)
BOX_PLACES = {"on the back of the palm": ("palm", 2, 1.0), "beyond the little finger's tip": ("little_distal", 0, 1.0)}


def overlapping_pose(hand, theta, root, mesh, depth, place="below the palm"):
    """T_world_body that puts ``mesh`` at ``place`` (PLACES) with its deepest proxy ``depth`` m inside
    it (bisection on the offset along the place's axis, trimesh's signed distance)."""
    group, axis, sign = {**PLACES, **BOX_PLACES}[place]
    return placements.pose_along(hand, theta, root, mesh, group, sign * root[:3, axis], depth)


def proxy_depths(hand, theta, root, mesh_world):
    """(P,) how far each proxy sphere is inside the mesh (m, < 0 outside): trimesh's signed distance of
    its centre plus its radius, an independent query."""
    c = transform_points(Pose(hand, theta, root).frames[hand.proxy_links], hand.proxy_centers)
    return hand.proxy_radii + trimesh.proximity.signed_distance(mesh_world, c)


@pytest.mark.parametrize("place", list(BOX_PLACES))
def test_box_placements_that_wedged_the_ramp_are_resolved(hand, sample, place):
    """The two boxes held in the sample's fist whose ramp stalled with friction (Lemke ended on a ray step
    after step, the hand left 1.9 and 1.5 mm inside): over the first 200 frames no failed frame, every
    joint within its limits, no joint faster than ω h in the ramp nor 10° a frame after the first 25
    frames, and every proxy out (<= 0.5 mm, trimesh's signed distance) after the first 25 frames (the
    issue's bound; the box on the back of the palm was out only from frame 32 while the ramp scaled
    its steps back along straight lines through a corner of the box)."""
    mesh = PROPS["box"]()
    T_wb = overlapping_pose(hand, sample.theta_r[0], sample.root[0], mesh, 0.02, place)
    scene = solver.Scene([solver.Body(mesh.vertices, mesh.faces, pose=T_wb)])
    res = solver.synthesize(hand, sample, scene, frame_range=(0, 200))
    assert not res.failed_frames and "resolved over" in res.message, res.message
    lo, hi = hand.limits.T
    assert np.degrees(np.maximum(res.theta - hi, lo - res.theta).max()) <= 0.5
    steps = joint_steps(hand, sample.theta_r[0], res.theta)
    assert steps[: res.start_frames].max() <= solver.limits.DEPENETRATION_SPEED / 500 * (1 + 1e-9)
    assert np.degrees(steps[RAMP_FRAMES:]).max() <= 10.0
    world = mesh.copy()
    world.apply_transform(T_wb)
    assert res.start_frames <= 40, res.start_frames
    deepest = max(proxy_depths(hand, res.theta[k], sample.root[k], world).max() for k in range(RAMP_FRAMES, 200))
    assert deepest <= 5e-4, deepest


def test_a_palm_that_no_joint_can_move_out_of_a_box_is_reported_as_such(hand, sample):
    """The wrist's limits pinned at its captured angles and a box on the back of the hand with the palm
    2 cm inside: no joint carries the palm's proxies, so the ramp stalls and ``issues`` says which
    proxies stay inside, how deep (against trimesh's signed distance at the end), from which frame, and
    why (the joints that carry them at their limits); no failed frame, no joint beyond its limits, and
    from the stall on no proxy deeper than it was.  With the wrist free, the same box is resolved."""
    limits = hand.limits.copy()
    wrist = [hand.index("palm.flex"), hand.index("palm.dev")]
    limits[wrist] = sample.theta_r[0, wrist][:, None]
    pinned = HandModel(hand.names, hand.parents, hand.offsets, hand.axes, proxies=hand.proxies, limits=limits)
    mesh = PROPS["box"]()
    T_wb = back_of_hand_pose(hand, sample, mesh, 0.02)
    scene = solver.Scene([solver.Body(mesh.vertices, mesh.faces, pose=T_wb)])
    res = solver.synthesize(pinned, sample, scene, frame_range=(0, 40))
    assert not res.failed_frames and "NOT resolved" in res.message, res.message
    said = re.search(r"max joint step ([\d.]+)°/frame \(in the unresolved ramp\)", res.message)
    assert said and float(said.group(1)) == pytest.approx(np.degrees(res.joint_step.max()), rel=2e-3), res.message
    assert res.joint_step.max() > 0
    (note,) = [s for s in res.issues if "no joint can move them out" in s]
    palm = [p for p, link in enumerate(hand.proxy_links) if hand.names[link].startswith("palm")]
    named = [int(p) for p in re.search(r"^proxies \[([\d, ]+)\]", note).group(1).split(",")]
    assert named == palm and "(palm.flex, palm.dev) is at a limit" in note, note
    stall = int(re.search(r"from frame (\d+)", note).group(1))
    reported = float(re.search(r"up to ([\d.]+) mm inside", note).group(1)) * 1e-3
    world = mesh.copy()
    world.apply_transform(T_wb)
    depths = np.array([proxy_depths(hand, res.theta[k], sample.root[k], world) for k in range(stall, 40)])
    assert depths[-1, palm].max() == pytest.approx(reported, abs=1e-4)
    assert depths.max() <= depths[0].max() + 1e-4
    lo, hi = limits.T
    assert np.degrees(np.maximum(res.theta - hi, lo - res.theta).max()) <= 0.5
    free = solver.synthesize(hand, sample, scene, frame_range=(0, 40))
    assert "resolved over" in free.message and not any("no joint can move" in s for s in free.issues), free.message
    assert proxy_depths(hand, free.theta[-1], sample.root[39], world).max() <= 5e-4


def back_of_hand_pose(hand, sample, mesh, depth):
    """T_world_body that puts ``mesh`` over the back of the hand (along the root's +z from the palm
    proxies' centre, away from the fingers) with its deepest proxy ``depth`` m inside it (bisection on
    the offset, trimesh's signed distance)."""
    root = sample.root[0]
    return placements.pose_along(hand, sample.theta_r[0], root, mesh, "palm", root[:3, 2], depth, span=(0.0, 0.1))


def joint_steps(hand, theta_r0, theta):
    """(T,) max_j |θ_j(k) − θ_j(k − 1)| (rad), θ(−1) = θr(0), the pose the run starts from: from the
    result's θ itself, not its report."""
    return np.abs(np.diff(np.vstack([theta_r0, theta]), axis=0)).max(axis=1)


@pytest.mark.parametrize("place", list(PLACES))
@pytest.mark.parametrize("prop", list(PROPS))
def test_the_sample_against_a_prop_its_start_overlaps_by_2_cm(hand, sample, prop, place):
    """Every joint within its limits (<= 0.5°), no joint faster than 10° per 500 Hz frame after the first
    25 frames, no proxy > 0.5 mm inside after them (trimesh's signed distance); the start reported."""
    mesh = PROPS[prop]()
    T_wb = overlapping_pose(hand, sample.theta_r[0], sample.root[0], mesh, 0.02, place)
    res = solver.synthesize(hand, sample, solver.Scene([solver.Body(mesh.vertices, mesh.faces, pose=T_wb)]))
    assert_plausible(hand, sample, res, mesh, T_wb)


def assert_plausible(hand, sample, res, mesh, T_wb):
    """The issue's bounds on a run of the sample against ``mesh`` at T_wb that its start overlaps by 2 cm;
    no failed frame, no joint faster than the ramp's bound in its frames."""
    assert not res.failed_frames, res.message
    steps = joint_steps(hand, sample.theta_r[0], res.theta)
    assert steps[: res.start_frames].max() <= solver.limits.DEPENETRATION_SPEED / 500 * (1 + 1e-9)
    assert np.degrees(steps[RAMP_FRAMES:]).max() <= 10.0
    lo, hi = hand.limits.T
    beyond = np.maximum(res.theta - hi, lo - res.theta).max()
    assert np.degrees(beyond) <= 0.5, np.degrees(beyond)
    world = mesh.copy()
    world.apply_transform(T_wb)
    deepest = max(
        proxy_depths(hand, res.theta[k], sample.root[k], world).max() for k in range(RAMP_FRAMES, len(res.theta), 4)
    )
    assert deepest <= 5e-4, deepest
    assert res.start_overlap == pytest.approx(0.02, abs=1e-3) and res.start_frames <= RAMP_FRAMES
    assert any("starts 20.0" in s or "starts 19.9" in s or "starts 20.1" in s for s in res.issues), res.issues
    # the report's deviation is the largest |θ − θr| of a joint, not an accumulated sum
    np.testing.assert_allclose(res.deviation, np.abs(res.theta - sample.theta_r[: len(res.theta)]).max(axis=0))
    assert f"max deviation {np.degrees(res.deviation.max()):.3g}°" in res.message


def test_the_ramp_turns_no_joint_faster_than_its_bound_and_waits_for_them(hand, sample):
    """The box across the middle finger: without a bound (depenetration_speed=inf) the ramp turns a joint
    faster than 40 rad/s (more than 1.2 ω h in one 500 Hz frame); with the default bound none turns
    faster than ω h in the ramp's frames (from θ itself), the ramp takes at least as many frames, the overlap is
    still gone after them (trimesh's signed distance) and the message states the bound."""
    mesh = PROPS["box"]()
    T_wb = overlapping_pose(hand, sample.theta_r[0], sample.root[0], mesh, 0.02, "across the middle finger")
    scene = solver.Scene([solver.Body(mesh.vertices, mesh.faces, pose=T_wb)])
    free = solver.synthesize(hand, sample, scene, frame_range=(0, 40), depenetration_speed=np.inf)
    bounded = solver.synthesize(hand, sample, scene, frame_range=(0, 40))
    bound = solver.limits.DEPENETRATION_SPEED / 500.0
    assert joint_steps(hand, sample.theta_r[0], free.theta)[: free.start_frames].max() > 1.2 * bound
    assert joint_steps(hand, sample.theta_r[0], bounded.theta)[: bounded.start_frames].max() <= bound * (1 + 1e-9)
    assert free.start_frames <= bounded.start_frames <= RAMP_FRAMES, (free.start_frames, bounded.start_frames)
    world = mesh.copy()
    world.apply_transform(T_wb)
    assert proxy_depths(hand, bounded.theta[-1], sample.root[39], world).max() <= 5e-4
    assert "no joint faster than 40 rad/s" in bounded.message and not bounded.failed_frames, bounded.message
    with pytest.raises(ValueError, match="depenetration_speed must be > 0"):
        solver.synthesize(hand, sample, scene, depenetration_speed=0.0)


def pip_press(hand, depth, pip_lower, pip_compliance=2.0, index_compliance=2.0):
    """The index fingertip over a plate with its reference ``depth`` m into it, its PIP
    (index_middle.flex) at 0.6 rad with a lower limit ``pip_lower`` and compliance ``pip_compliance``
    (rad/(N·m); ``index_compliance`` in the index finger's other joints and the wrist, 1 elsewhere): the hand with that
    limit, the trajectory, the plate, the tip proxy and its link."""
    theta = np.zeros(hand.n)
    for name, v in (("index_proximal.flex", 0.5), ("index_middle.flex", 0.6), ("index_distal.flex", 0.3)):
        theta[hand.index(name)] = v
    for i, name in enumerate(hand.names):
        if name.endswith(".flex") and not name.startswith(("index", "palm")):
            theta[i] = 0.7 * hand.limits[i, 1]
    limits = hand.limits.copy()
    limits[hand.index("index_middle.flex"), 0] = pip_lower
    model = HandModel(hand.names, hand.parents, hand.offsets, hand.axes, proxies=hand.proxies, limits=limits)
    link, _ = solver.fingertips(model)[1]
    k = max((k for k, p in enumerate(model.proxies) if p.link == link), key=lambda k: model.proxies[k].center[0])
    c = transform_points(solver.forward_kinematics(model, theta)[link], model.proxies[k].center)
    z = c[2] - model.proxies[k].radius + depth
    T = 30
    index = np.array([n.startswith(("index", "palm")) for n in hand.names])
    C = np.tile(np.where(index, index_compliance, 1.0), (T, 1))
    C[:, hand.index("index_middle.flex")] = pip_compliance
    traj = solver.InteractionTrajectory(times=np.arange(T) / 500.0, theta_r=np.tile(theta, (T, 1)), compliance=C)
    V, F = plate_mesh(z, ((c[0] - 0.03, c[0] + 0.03), (c[1] - 0.015, c[1] + 0.015)))
    return model, traj, solver.Body(V, F), k, link


def test_a_finger_pressed_until_its_pip_reaches_its_limit_stops_there_and_presses_harder(hand):
    """Frictionless press, PIP stopped at its limit: the normal force from the closed form with the PIP
    rigid (n J C' Jᵀ n f = depth − (n J)_pip Δθ_pip, C' the other joints'), the limit's reaction
    τ = Δθ_pip / C_pip − (Jᵀ f)_pip >= 0 (J at the result); without the limit the PIP passes it and
    the force is smaller."""
    depth = 0.004
    pip = hand.index("index_middle.flex")
    model, traj, plate, k, link = pip_press(hand, depth, pip_lower=0.57, pip_compliance=40.0, index_compliance=0.3)
    res = solver.synthesize(model, traj, solver.Scene([plate], friction=0.0))
    free = solver.synthesize(model, traj, solver.Scene([plate], friction=0.0), joint_limits=False)
    theta, theta_r, C = res.theta[-1], traj.theta_r[-1], traj.compliance[-1]
    assert abs(theta[pip] - 0.57) < 1e-9  # at its limit
    assert free.theta[-1, pip] < 0.57 - 0.01  # which it passes without the limit row
    point = res.contacts[-1]["point"][res.contacts[-1]["proxy"] == k][0]
    nJ = np.array([0, 0, 1.0]) @ solver.point_jacobian(model, theta, link, point)
    others = np.arange(model.n) != pip
    f_n = (depth - nJ[pip] * (0.57 - theta_r[pip])) / (C[others] * nJ[others] ** 2).sum()
    f = res.proxy_forces[-1, k]
    np.testing.assert_allclose(f, (0, 0, f_n), rtol=0.03, atol=1e-3 * f_n)
    reaction = (0.57 - theta_r[pip]) / C[pip] - nJ[pip] * f_n
    assert reaction > 0  # the limit pushes the joint back up, as a contact pushes
    f_free = free.proxy_forces[-1, k, 2]
    assert f_n > 1.5 * f_free, (f_n, f_free)  # the limit stiffens the finger: the force rises
    # eq. 7's drift counts the limit's torque as part of the equilibrium: C_pip τ = 0.57 − θr − C Jᵀf
    # is 0.57 − θr_pip away from θr's own pull, not an error of the linearisation
    assert np.degrees(res.theta_err[1:].max()) < 0.05, np.degrees(res.theta_err).max()
    assert np.degrees(reaction * C[pip]) > 5


def edge_slide(hand, response_time, speed=5e-4):
    """The index fingertip pressing 3 mm into the top of a narrow box (under the index finger alone)
    near its edge, the root drawn back along −x at ``speed`` m per frame (0.25 m/s), so the tip slides
    (frictionless) back over the edge and off it; compliance 3 rad/(N·m) in the index finger, 0.02 at
    the wrist, 1 elsewhere."""
    model, traj, _, k, link = pip_press(hand, 0.003, pip_lower=0.0)
    T = 150
    theta = traj.theta_r[0]
    tip = transform_points(solver.forward_kinematics(model, theta)[link], model.proxies[k].center)
    z = tip[2] - model.proxies[k].radius + 0.003
    box = trimesh.creation.box(extents=(0.06, 0.016, 0.02))  # under the index finger only
    pose = make_transform(p=(tip[0] + 0.03 - 0.004, tip[1], z - 0.01))  # its −x edge 4 mm behind the tip
    root = np.stack([make_transform(p=(-speed * i, 0.0, 0.0)) for i in range(T)])
    C = np.ones((T, model.n))
    C[:, [i for i, n in enumerate(model.names) if n.startswith("index")]] = 3.0
    C[:, [i for i, n in enumerate(model.names) if n.startswith("palm")]] = 0.02  # a stiff wrist
    traj = solver.InteractionTrajectory(
        times=np.arange(T) / 500.0, theta_r=np.tile(theta, (T, 1)), compliance=C, root=root
    )
    scene = solver.Scene([solver.Body(box.vertices, box.faces, pose=pose)], friction=0.0)
    return solver.synthesize(model, traj, scene, response_time=response_time), traj, k


def test_a_finger_sliding_off_an_edge_moves_to_its_new_equilibrium_with_the_response_time(hand):
    """After the last frame with contact, θ − θr of the damped finger decays as exp(−t / τ_r) (within 10 %
    of the deflection it had); without damping (τ_r = 0) it is back at θr in the next frame (the pop)."""
    tau = 0.02
    res, traj, k = edge_slide(hand, tau)
    quasi, _, _ = edge_slide(hand, 0.0)
    for r in (res, quasi):
        touching = np.flatnonzero(np.abs(r.proxy_forces).sum(axis=(1, 2)) > 0)
        assert len(touching) > 10 and touching[-1] < len(r.theta) - 60  # it slid off, mid-run
    last = np.flatnonzero(np.abs(res.proxy_forces).sum(axis=(1, 2)) > 0)[-1]
    err0 = res.theta[last] - traj.theta_r[last]
    assert np.abs(err0).max() > np.radians(1)  # a deflection worth the name
    t = (np.arange(last, last + 60) - last) / 500.0
    expected = err0[None] * np.exp(-t / tau)[:, None]
    got = res.theta[last : last + 60] - traj.theta_r[last : last + 60]
    assert np.abs(got - expected).max() <= 0.1 * np.abs(err0).max()
    q_last = np.flatnonzero(np.abs(quasi.proxy_forces).sum(axis=(1, 2)) > 0)[-1]
    np.testing.assert_allclose(quasi.theta[q_last + 1], traj.theta_r[q_last + 1], atol=1e-12)
    assert np.degrees(res.joint_step.max()) < 0.5 * np.degrees(quasi.joint_step.max())


def test_response_time_zero_is_the_quasi_static_step_and_bad_options_are_named(hand, sample):
    plate = trimesh.creation.box(extents=(0.3, 0.3, 0.01))
    body = solver.Body(plate.vertices, plate.faces, pose=make_transform(p=(0, 0, -0.2)))
    a = solver.synthesize(hand, sample, solver.Scene([body]), frame_range=(0, 40))
    b = solver.synthesize(hand, sample, solver.Scene([body]), frame_range=(0, 40), response_time=0.0)
    np.testing.assert_array_equal(a.theta, b.theta)
    with pytest.raises(ValueError, match="response_time and depenetration_time must be >= 0"):
        solver.synthesize(hand, sample, solver.Scene([body]), response_time=-1.0)


def random_placement(hand, sample, seed):
    """:func:`solver.placements.random_placement` at the sample's first frame, 2 cm in."""
    return placements.random_placement(hand, sample.theta_r[0], sample.root[0], seed, 0.02)


def test_random_placements_put_the_deepest_proxy_at_the_stated_depth(hand, sample):
    """Every one of 40 seeds (boxes, ellipsoids, cylinders): the deepest proxy sphere is 2 cm inside
    the placed prop, by trimesh's signed distance at the sample's first frame (a quarter of the seeds
    were out of their prop when the offset was bisected over a span with the prop on both sides)."""
    c = transform_points(Pose(hand, sample.theta_r[0], sample.root[0]).frames[hand.proxy_links], hand.proxy_centers)
    for seed in range(40):
        mesh, T_wb = random_placement(hand, sample, seed)
        world = mesh.copy()
        world.apply_transform(T_wb)
        deepest = (hand.proxy_radii + trimesh.proximity.signed_distance(world, c)).max()
        assert abs(deepest - 0.02) < 1e-5, (seed, deepest)


def test_a_fingertip_wedged_at_a_box_edge_keeps_the_shallower_re_solve(hand, sample):
    """:func:`random_placement` 39 (a box through the little finger): after the ramp the little fingertip
    sits at the box's edge, and the re-solves of a step swung it from one side of the edge to the other
    (60-90 N on the tip, 1-3 mm inside after all four corrections, the next step back again), 0.56 mm
    inside at frame 160 with 13.7° a frame.  Keeping the shallowest re-solve: no joint faster than 10° a
    frame after the first 25 frames, every proxy out (<= 0.5 mm, trimesh's signed distance) from frame
    100 to the end, and the same result twice."""
    mesh, T_wb = random_placement(hand, sample, 39)
    scene = solver.Scene([solver.Body(mesh.vertices, mesh.faces, pose=T_wb)])
    res = solver.synthesize(hand, sample, scene, frame_range=(0, 160))
    again = solver.synthesize(hand, sample, scene, frame_range=(0, 160))
    np.testing.assert_array_equal(res.theta, again.theta)
    steps = np.degrees(joint_steps(hand, sample.theta_r[0], res.theta))
    assert steps[RAMP_FRAMES:].max() <= 10.0, steps[RAMP_FRAMES:].max()
    world = mesh.copy()
    world.apply_transform(T_wb)
    deepest = max(proxy_depths(hand, res.theta[k], sample.root[k], world).max() for k in range(100, 160))
    assert deepest <= 5e-4, deepest


def test_a_step_whose_lcp_with_friction_has_no_solution_is_solved_frictionless(hand, sample):
    """The palm against a box's edge (:func:`random_placement` 12: the ramp bends the wrist 63° to take
    the palm out of a box placed through the little finger, and the palm then rests on its edge, where
    the step's LCP with friction has no solution in one frame of three): where it has none
    the step is solved with the hand's contacts frictionless and said so (lcp_status, issues), not by
    keeping the last forces (which left 52 failed frames and swung the wrist from limit to limit, 150° in
    one frame); every joint within its limits, none faster than 10° a frame after the ramp, every proxy
    out after it."""
    mesh, T_wb = random_placement(hand, sample, 12)
    res = solver.synthesize(
        hand, sample, solver.Scene([solver.Body(mesh.vertices, mesh.faces, pose=T_wb)]), frame_range=(0, 120)
    )
    assert not res.failed_frames and "resolved over" in res.message, res.message
    frictionless = np.flatnonzero(res.lcp_status == "frictionless")
    assert len(frictionless) > 0
    (said,) = [s for s in res.issues if "frictionless" in s]
    assert said.startswith(f"{len(frictionless)} frames") and f": {frictionless[0]}, " in said, said
    lo, hi = hand.limits.T
    assert np.degrees(np.maximum(res.theta - hi, lo - res.theta).max()) <= 0.5
    assert np.degrees(joint_steps(hand, sample.theta_r[0], res.theta)[RAMP_FRAMES:]).max() <= 10.0
    world = mesh.copy()
    world.apply_transform(T_wb)
    deepest = max(proxy_depths(hand, res.theta[k], sample.root[k], world).max() for k in range(RAMP_FRAMES, 120))
    assert deepest <= 5e-4, deepest


def test_fingers_the_ramp_cannot_push_out_escape_along_a_searched_path(hand, sample):
    """:func:`random_placement` 81 (a box entered obliquely through the thumb): no push within the limits
    moves the hand further out (before the escape search the run ended 20.4 mm inside).  The escape
    takes the stuck groups out within their limits at the speed bound, and the run is resolved: the
    report says so and names the escape's frames; every proxy out (trimesh's signed distance,
    <= 0.5 mm) from the frame it says the start is resolved by (the groups with no way out of their own
    are pushed out by the ramp after the escape, within 25 frames of it); every joint within its
    limits; no joint faster than ω h during the ramp and 10° a frame after it (the first step after an
    escape snapped a finger 19.4° before the ramp went on)."""
    mesh, T_wb = random_placement(hand, sample, 81)
    res = solver.synthesize(
        hand, sample, solver.Scene([solver.Body(mesh.vertices, mesh.faces, pose=T_wb)]), frame_range=(0, 160)
    )
    assert not res.failed_frames and "resolved over" in res.message, res.message
    frames = re.search(r"part of it by an escape in frames (\d+)-(\d+)", res.message)
    assert frames, res.message
    first, last = map(int, frames.groups())
    assert any(f"from frame {first} no push moved the hand further out" in s for s in res.issues), res.issues
    world = mesh.copy()
    world.apply_transform(T_wb)
    depth = np.array([proxy_depths(hand, res.theta[k], sample.root[k], world).max() for k in range(160)])
    assert depth[first - 1] > 1e-3  # still inside when the escape starts
    resolved = int(re.search(r"resolved over (\d+) frames", res.message).group(1))
    assert last < resolved <= last + RAMP_FRAMES, (last, resolved)
    assert depth[resolved:].max() <= 5e-4, (resolved, depth[resolved:].max())
    lo, hi = hand.limits.T
    assert np.degrees(np.maximum(res.theta - hi, lo - res.theta).max()) <= 0.5
    steps = joint_steps(hand, sample.theta_r[0], res.theta)
    assert steps[: res.start_frames].max() <= solver.limits.DEPENETRATION_SPEED / 500 * (1 + 1e-9)
    assert np.degrees(steps[res.start_frames :]).max() <= 10.0


def test_a_longer_ramp_slows_the_escape_in_proportion(hand, sample):
    """:func:`random_placement` 81 again, with a ramp of 0.2 s instead of the default 0.04 s: the escape's
    joints turn at ω · 0.04 / 0.2 instead of ω, so the escape lasts about five times as long (29 frames
    against 6 measured; at least four times asserted), and the run is still resolved."""
    mesh, T_wb = random_placement(hand, sample, 81)
    scene = solver.Scene([solver.Body(mesh.vertices, mesh.faces, pose=T_wb)])
    spans = {}
    for ramp in (0.04, 0.2):
        res = solver.synthesize(hand, sample, scene, frame_range=(0, 220), depenetration_time=ramp)
        assert not res.failed_frames and "resolved over" in res.message, res.message
        first, last = map(int, re.search(r"escape in frames (\d+)-(\d+)", res.message).groups())
        spans[ramp] = last - first + 1
    assert spans[0.2] >= 4 * spans[0.04], spans


def test_a_palm_no_wrist_angle_takes_out_is_reported_after_the_search(hand, sample):
    """:func:`random_placement` 21: a box over the palm, 2 cm in; the wrist moves the palm, the captured
    root carries it, and no wrist posture within the limits takes it out (an independent grid over
    palm.flex × palm.dev with trimesh's signed distance finds none either).  The report says the search
    found no way out for the palm's proxies, naming the wrist joints, and the run keeps them no deeper."""
    mesh, T_wb = random_placement(hand, sample, 21)
    res = solver.synthesize(
        hand, sample, solver.Scene([solver.Body(mesh.vertices, mesh.faces, pose=T_wb)]), frame_range=(0, 80)
    )
    assert "NOT resolved" in res.message and not res.failed_frames, res.message
    (note,) = [s for s in res.issues if "found no way out" in s]
    assert "no way out within the limits of palm.flex, palm.dev for proxies" in note, note
    # eq. 7's error leaves out the frames the ramp held the hand in (it read 4.6e7° in a user's run)
    err = re.search(r"eq\. 7 error ([\d.e+-]+)°", res.message)
    assert err and float(err.group(1)) < 10.0, res.message
    world = mesh.copy()
    world.apply_transform(T_wb)
    wrist = [hand.index("palm.flex"), hand.index("palm.dev")]
    palm = [p for p, link in enumerate(hand.proxy_links) if hand.names[link].startswith("palm")]
    theta = res.theta[-1].copy()
    for a in np.linspace(*hand.limits[wrist[0]], 31):
        for b in np.linspace(*hand.limits[wrist[1]], 15):
            theta[wrist] = a, b
            assert proxy_depths(hand, theta, sample.root[79], world)[palm].max() > 0


def rig_wrist(sample, hand, moving):
    """The sample with a wrist the rig drives (C = 1e-9 on palm.flex and palm.dev, as icap_addon.wrist
    sets it); ``moving``: its θr turning palm.flex 0.2° a frame (100°/s) and holding palm.dev at 25°, beyond the
    hand's 20° (a rig has its own limits)."""
    wrist = [hand.index("palm.flex"), hand.index("palm.dev")]
    C, theta_r = sample.compliance.copy(), sample.theta_r.copy()
    C[:, wrist] = 1e-9
    if moving:
        theta_r[:, wrist[0]] += np.radians(0.2) * np.arange(len(theta_r))
        theta_r[:, wrist[1]] = np.radians(25.0)
    return dataclasses.replace(sample, compliance=C, theta_r=theta_r), wrist


@pytest.mark.parametrize("moving", [False, True], ids=["still", "moving beyond its limit"])
def test_a_wrist_the_rig_drives_is_no_mobility_of_the_contact_solve(hand, sample, moving):
    """A bound rig's wrist follows the rig, here with the box across the middle finger 2 cm in, which
    the hand cannot leave without its wrist.  A stiff joint that the LCP counted as mobile resolved the
    contacts only it could take with forces of the order depth / (C ℓ²): 1.8e7 N on the middle finger
    and an eq. 7 error of 8.6e5° (a Rigify hand under Suzanne: 7.9e8 N).  The wrist now follows θr in
    every frame, also in the ramp's held steps, faster than its speed bound and beyond the hand's
    limits (it lagged up to 19° and was clipped to 20°); the steps only it could resolve have no
    solution (held, reported); no contact force is beyond the hand's scale, no other joint beyond its
    limits."""
    rig, wrist = rig_wrist(sample, hand, moving)
    mesh = PROPS["box"]()
    T_wb = overlapping_pose(hand, rig.theta_r[0], rig.root[0], mesh, 0.02, "across the middle finger")
    scene = solver.Scene([solver.Body(mesh.vertices, mesh.faces, pose=T_wb)])
    res = solver.synthesize(hand, rig, scene, frame_range=(0, 40 if moving else 80))
    T = len(res.theta)
    np.testing.assert_allclose(res.theta[:, wrist], rig.theta_r[:T, wrist], rtol=0, atol=1e-9)
    force = np.linalg.norm(res.proxy_forces, axis=2).max()
    assert force < 1e3, force
    err = re.search(r"eq\. 7 error ([\d.e+-]+)°", res.message)
    assert err and float(err.group(1)) < (1e3 if moving else 10.0), res.message  # a moving root: see below
    lo, hi = hand.limits.T
    rest = np.setdiff1d(np.arange(hand.n), wrist)
    assert np.degrees(np.maximum(res.theta - hi, lo - res.theta)[:, rest].max()) <= 0.5
