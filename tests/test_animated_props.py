"""Animated (kinematic) props (issue 17.4): ``solver.Body(pose=(T, 4, 4))`` follows its own path, and
its motion enters the contact LCP, so a moving surface pushes and drags what rests on it, as
Coulomb's law says: a ball resting on a plate that accelerates or tilts sticks to it while the
friction it needs is inside the cone, and slides with the acceleration the cone's edge leaves it
when it is not."""

import numpy as np
import pytest
import trimesh

import solver
from solver.spatial import make_transform, rotation_about_axis

G = 9.81
H = 1 / 500


@pytest.fixture(scope="module")
def hand():
    return solver.default_hand()


def far_hand(hand, T):
    """A trajectory that keeps the hand a metre away from the props."""
    return solver.InteractionTrajectory(
        times=np.arange(T) * H,
        theta_r=np.zeros((T, hand.n)),
        compliance=np.ones((T, hand.n)),
        root=np.broadcast_to(make_transform(p=(0, 0, 1.0)), (T, 4, 4)),
    )


def resting_ball(radius=0.02):
    """A subdivided icosahedron (80 faces) turned so that one face lies flat at the bottom: vertices
    (V, 3) about its centre, faces, the height of its centre above that face (m) and the angle (rad) at
    which it would tip over that face's nearest edge."""
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=radius)
    n = mesh.face_normals
    i = int(np.argmin(n[:, 2]))
    axis = np.cross(n[i], (0, 0, -1.0))
    s, c = np.linalg.norm(axis), -n[i, 2]
    R = rotation_about_axis(axis / s, np.arctan2(s, c)) if s > 1e-12 else np.eye(3)
    v = mesh.vertices @ R.T
    tri = v[mesh.faces[i]]
    height = -tri[:, 2].mean()
    centre = tri.mean(axis=0)
    edge_dist = min(
        np.linalg.norm(np.cross(tri[(j + 1) % 3] - tri[j], centre - tri[j])) / np.linalg.norm(tri[(j + 1) % 3] - tri[j])
        for j in range(3)
    )
    return v, mesh.faces, height, np.arctan2(edge_dist, height)


def run(hand, plate_path, mu, height, v, f):
    T = len(plate_path)
    plate = trimesh.creation.box(extents=(0.4, 0.4, 0.02))
    plate_v = plate.vertices - (0, 0, 0.01)  # top face at z = 0 of the plate's frame
    scene = solver.Scene(
        [
            solver.Body(plate_v, plate.faces, pose=plate_path, name="plate"),
            solver.Body(v, f, pose=plate_path[0] @ make_transform(p=(0, 0, height)), dynamic=True, mass=0.1),
        ],
        friction=mu,
    )
    res = solver.synthesize(hand, far_hand(hand, T), scene)
    assert res.success, res.message
    return res


@pytest.mark.parametrize("mu, sticks", [(0.5, True), (0.05, False)])
def test_a_ball_on_an_accelerating_plate_sticks_or_slides_as_coulomb_says(hand, mu, sticks):
    """The plate accelerates along x at a = 1 m/s² from rest: with μ g > a the ball is carried (x_ball
    = x_plate = a t² / 2); with μ g < a it slides, the friction μ m g accelerating it at μ g."""
    v, f, height, tip = resting_ball()
    a, T = 1.0, 120
    assert np.tan(tip) > a / G  # the face does not tip over: the ball can only stick or slide
    t = np.arange(T) * H
    path = np.stack([make_transform(p=(0.5 * a * tk**2, 0.0, 0.0)) for tk in t])
    res = run(hand, path, mu, height, v, f)
    x = res.body_poses[:, 1, 0, 3] - res.body_poses[0, 1, 0, 3]
    z = res.body_poses[:, 1, 2, 3]
    assert np.abs(z - height).max() < 2e-4  # it stays on the plate
    late = slice(20, None)
    if sticks:
        np.testing.assert_allclose(x[late], path[late, 0, 3], rtol=0.02, atol=5e-5)
    else:
        fit = np.polyfit(t[late], x[late], 2)
        np.testing.assert_allclose(2 * fit[0], mu * G, rtol=0.05)
        assert x[-1] < 0.75 * path[-1, 0, 3]  # left behind


@pytest.mark.parametrize("mu, sticks", [(0.5, True), (0.1, False)])
def test_a_ball_on_a_tilting_plate_sticks_or_slides_down_as_coulomb_says(hand, mu, sticks):
    """The plate tilts about y (through the ball's contact) to α = 8° along a half-cosine over 0.2 s
    (slowly: a fast tilt that stops sets the ball rocking on its face's edge, as it should) and holds:
    with tan α < μ the ball stays where it is on the plate; with tan α > μ it slides down the slope,
    once the plate is still, at g (sin α − μ cos α)."""
    v, f, height, tip = resting_ball()
    alpha, ramp, T = np.radians(8.0), 100, 200
    assert tip > alpha
    angles = alpha * 0.5 * (1 - np.cos(np.pi * np.clip(np.arange(T) / ramp, 0, 1)))
    path = np.stack([make_transform(rotation_about_axis((0, 1.0, 0), a)) for a in angles])
    res = run(hand, path, mu, height, v, f)
    # the ball's centre in the plate's frame, x along the slope
    local = np.einsum("tij,tj->ti", np.linalg.inv(path), res.body_poses[:, 1, :, 3])
    s = local[:, 0] - local[0, 0]
    assert np.abs(local[:, 2] - height).max() < 2e-4  # on the plate
    hold = slice(ramp + 5, None)
    t = np.arange(T) * H
    if sticks:
        assert np.abs(s).max() < 1e-4
    else:
        # gravity's component along the plate's x axis: g·(R ex) with g = (0, 0, −G): downhill is
        # the sign of −R[2, 0]
        downhill = np.sign(-path[-1, 2, 0])
        fit = np.polyfit(t[hold], downhill * s[hold], 2)
        np.testing.assert_allclose(2 * fit[0], G * (np.sin(alpha) - mu * np.cos(alpha)), rtol=0.05)


def test_a_path_must_fit_the_trajectory_and_a_dynamic_body_has_no_path(hand):
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    path = np.broadcast_to(np.eye(4), (5, 4, 4))
    with pytest.raises(ValueError, match="'mover' has a path of 5 poses, the trajectory 10 frames"):
        mover = solver.Body(box.vertices, box.faces, pose=path, name="mover")
        solver.synthesize(hand, far_hand(hand, 10), solver.Scene([mover]))
    with pytest.raises(ValueError, match="path needs a static"):
        solver.Body(box.vertices, box.faces, pose=path, dynamic=True, name="mover")
