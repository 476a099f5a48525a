"""solver.spatial against independent answers: cross products, scipy rotations, matrix exponentials."""

import numpy as np
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from solver import spatial as sp

from helpers import random_rotation, random_transform


def test_skew_is_the_cross_product(rng):
    p, x = rng.normal(size=(2, 50, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", sp.skew(p), x), np.cross(p, x), atol=1e-14)
    np.testing.assert_allclose(sp.unskew(sp.skew(p)), p, atol=1e-15)
    np.testing.assert_allclose(sp.cross(p, x), np.cross(p, x), atol=1e-14)
    np.testing.assert_allclose(
        sp.cross(p.reshape(5, 10, 3), x.reshape(5, 10, 3)), np.cross(p, x).reshape(5, 10, 3), atol=1e-14
    )


def test_rotation_about_axis_matches_scipy(rng):
    axis = rng.normal(size=(40, 3))
    angle = rng.uniform(-4, 4, size=40)
    unit = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    expected = Rotation.from_rotvec(unit * angle[:, None]).as_matrix()
    np.testing.assert_allclose(sp.rotation_about_axis(axis, angle), expected, atol=1e-12)


def test_inverse_transform(rng):
    T = random_transform(rng, 30)
    np.testing.assert_allclose(T @ sp.invert_transform(T), np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    np.testing.assert_allclose(sp.invert_transform(T), np.linalg.inv(T), atol=1e-12)


def test_adjoint_is_a_homomorphism(rng):
    T1, T2 = random_transform(rng, 25), random_transform(rng, 25)
    np.testing.assert_allclose(sp.adjoint(T1 @ T2), sp.adjoint(T1) @ sp.adjoint(T2), atol=1e-12)
    np.testing.assert_allclose(sp.adjoint(sp.invert_transform(T1)), np.linalg.inv(sp.adjoint(T1)), atol=1e-10)


def test_adjoint_equals_conjugation_of_twists(rng):
    """Ad(T) φ is the twist of T [φ]^ T⁻¹ (the se(3) matrix form), an independent definition."""
    T = random_transform(rng, 20)
    phi = rng.normal(size=(20, 6))
    hat = np.zeros((20, 4, 4))
    hat[:, :3, :3] = sp.skew(phi[:, :3])
    hat[:, :3, 3] = phi[:, 3:]
    conj = T @ hat @ np.linalg.inv(T)
    expected = np.concatenate([sp.unskew(conj[:, :3, :3]), conj[:, :3, 3]], axis=1)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", sp.adjoint(T), phi), expected, atol=1e-12)
    np.testing.assert_allclose(sp.transform_twist(T, phi), expected, atol=1e-12)


def test_wrench_twist_power_is_invariant(rng):
    T_a_b = random_transform(rng, 40)
    phi_b, w_b = rng.normal(size=(2, 40, 6))
    phi_a = sp.transform_twist(T_a_b, phi_b)
    w_a = sp.transform_wrench(T_a_b, w_b)
    np.testing.assert_allclose(np.sum(w_a * phi_a, axis=1), np.sum(w_b * phi_b, axis=1), atol=1e-12)
    # and the covariant rule of §6.1: w_b = Ad(T_a_b)ᵀ w_a
    np.testing.assert_allclose(np.einsum("nji,nj->ni", sp.adjoint(T_a_b), w_a), w_b, atol=1e-12)


def test_wrench_of_a_point_force_is_moment_about_origin(rng):
    """Γ(r)ᵀ f = (r × f, f), and moving it to another frame keeps it the wrench of the same force."""
    r, f = rng.normal(size=(2, 10, 3))
    w = np.einsum("nji,nj->ni", sp.gamma(r), f)
    np.testing.assert_allclose(w, np.concatenate([np.cross(r, f), f], axis=1), atol=1e-14)
    T_a_b = random_transform(rng, 10)
    r_a = sp.transform_points(T_a_b, r)
    f_a = np.einsum("nij,nj->ni", T_a_b[:, :3, :3], f)
    np.testing.assert_allclose(sp.transform_wrench(T_a_b, w), np.concatenate([np.cross(r_a, f_a), f_a], 1), atol=1e-12)


def test_gamma_gives_point_velocity_of_a_rigid_motion(rng):
    """ṙ = Γ(r) φ against a finite difference of exp(t [φ]^) applied to r."""
    phi = rng.normal(size=6)
    r = rng.normal(size=3)
    hat = np.zeros((4, 4))
    hat[:3, :3] = sp.skew(phi[:3])
    hat[:3, 3] = phi[3:]
    h = 1e-6
    fd = (sp.transform_points(expm(h * hat), r) - sp.transform_points(expm(-h * hat), r)) / (2 * h)
    np.testing.assert_allclose(sp.gamma(r) @ phi, fd, atol=1e-8)


def test_spatial_cross_is_the_derivative_of_the_adjoint(rng):
    """[φ] = d/dt Ad(exp(t [φ]^)) at t = 0."""
    phi = rng.normal(size=6)
    hat = np.zeros((4, 4))
    hat[:3, :3] = sp.skew(phi[:3])
    hat[:3, 3] = phi[3:]
    h = 1e-6
    fd = (sp.adjoint(expm(h * hat)) - sp.adjoint(expm(-h * hat))) / (2 * h)
    np.testing.assert_allclose(sp.spatial_cross(phi), fd, atol=1e-8)


def test_quaternions_round_trip_and_match_scipy(rng):
    R = random_rotation(rng, 200)
    q = sp.quaternion_from_matrix(R)
    assert np.all(q[:, 0] >= 0)
    xyzw = Rotation.from_matrix(R).as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    wxyz *= np.sign(wxyz[:, :1])
    np.testing.assert_allclose(q, wxyz, atol=1e-12)
    np.testing.assert_allclose(sp.matrix_from_quaternion(q), R, atol=1e-12)
    # 180° turns, where the trace method alone breaks down
    for axis in np.eye(3):
        Rpi = sp.rotation_about_axis(axis, np.pi)
        np.testing.assert_allclose(sp.matrix_from_quaternion(sp.quaternion_from_matrix(Rpi)), Rpi, atol=1e-12)


def test_is_rotation_rejects_reflections_and_shear(rng):
    R = random_rotation(rng)
    assert sp.is_rotation(R)
    assert not sp.is_rotation(-R)
    S = R.copy()
    S[0, 1] += 1e-3
    assert not sp.is_rotation(S)
