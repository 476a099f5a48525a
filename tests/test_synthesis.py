"""Interaction synthesis against closed forms, Newton's laws, the independent quasi-static generator,
and retargeting runs on new geometry."""

import numpy as np
import pytest
import trimesh

import solver
from solver.contact import CoherentQuery, MeshQuery, closest_points_on_triangles, crease_points, friction_basis
from solver.spatial import make_transform, rotation_about_axis
from solver.synthetic import Plane, plate_mesh, simulate_quasistatic, stroke_take

from helpers import BUNNY, points_near_the_bunny
from support.fingertip import index_over_plate


@pytest.fixture(scope="module")
def hand():
    return solver.default_hand()


@pytest.fixture(scope="module")
def stroke(hand):
    t, theta_r, C, root, plate, proxy = stroke_take(hand)
    sim = simulate_quasistatic(hand, theta_r, C, plate, proxy, mu=0.6, root=root)
    traj = solver.InteractionTrajectory(
        times=t, theta_r=theta_r, compliance=C, root=np.broadcast_to(root, (len(t), 4, 4))
    )
    return dict(t=t, traj=traj, sim=sim, plate=plate, proxy=proxy, root=root)


def force_on(contacts, b):
    """The total contact force (3,) on body b in one frame's contacts: it is pushed with ``force`` where
    it is ``pushed``, and takes −force where it is the ``body`` whose surface is touched."""
    f = contacts["force"]
    return f[contacts["pushed"] == b].sum(axis=0) - f[contacts["body"] == b].sum(axis=0)


# ---------------------------------------------------------------- contact geometry


@pytest.mark.skipif(not BUNNY.exists(), reason=f"shared mesh not found at {BUNNY}")
def test_mesh_query_matches_trimesh_on_the_bunny(rng):
    mesh = trimesh.load(BUNNY, force="mesh", process=False)
    q = MeshQuery(mesh.vertices, mesh.faces, "bunny")
    assert q.closed
    lo, hi = mesh.bounds
    pts = rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), size=(300, 3))
    closest, normal, dist = q.nearest(pts, max_distance=10.0)
    ref_closest, ref_dist, _ = trimesh.proximity.closest_point(mesh, pts)
    np.testing.assert_allclose(np.abs(dist), ref_dist, rtol=1e-9, atol=1e-12)
    inside = mesh.contains(pts)
    np.testing.assert_array_equal(dist < 0, inside)
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0)
    # normals point out of the mesh: a small step from the closest point along it lands outside
    _, _, d2 = q.nearest(closest + 1e-4 * normal, 10.0)
    assert np.mean(d2 > 0) > 0.98 and np.median(d2) > 0.9e-4  # (concave creases may re-enter)
    far = q.nearest(pts + 100.0, max_distance=0.01)[2]
    assert np.all(np.isnan(far))
    # a reach per point: the same answers where it is large enough, nothing where it is not
    reach = np.where(np.arange(len(pts)) % 2 == 0, 10.0, 0.5 * np.abs(dist))
    _, _, d_per = q.nearest(pts, max_distance=reach)
    np.testing.assert_array_equal(d_per[::2], dist[::2])
    assert np.all(np.isnan(d_per[1::2]))


@pytest.mark.skipif(not BUNNY.exists(), reason=f"shared mesh not found at {BUNNY}")
def test_mesh_query_is_exact_near_the_surface_against_all_triangles(rng):
    """Points 0–12 mm off (and 3 mm into) the subdivided bunny, with reaches per point: the nearest
    point agrees with a brute-force pass over every triangle (the pruning bounds lose nothing)."""
    v, f, pts, reach = points_near_the_bunny(rng, 60, seed=5, reach=(0.006, 0.014))
    _, _, dist = MeshQuery(v, f).nearest(pts, reach)
    t = v[f]
    for p, d, r in zip(pts, dist, reach):
        q, _ = closest_points_on_triangles(np.broadcast_to(p, (len(f), 3)), t[:, 0], t[:, 1], t[:, 2])
        brute = np.linalg.norm(q - p, axis=1).min()
        if brute <= r:
            assert abs(abs(d) - brute) <= 1e-12, (d, brute)
        else:
            assert np.isnan(d)


def test_mesh_query_is_exact_on_a_thin_plate_with_duplicated_faces(rng):
    """A 0.4 mm thin plate (two sheets whose triangles share k-d leaves, which the patch builder must
    split), every face duplicated (50 of them flipped): distances agree with a brute-force pass
    over every triangle, on both sides and at the rim."""
    plate = trimesh.creation.box(extents=[0.08, 0.05, 0.0004])
    v, f = trimesh.remesh.subdivide_to_size(plate.vertices, plate.faces, max_edge=0.004)
    f = np.concatenate([f, f[:, ::-1][:50], f])  # duplicates, some flipped
    pts = rng.uniform([-0.05, -0.035, -0.01], [0.05, 0.035, 0.01], size=(300, 3))
    _, _, dist = MeshQuery(v, f).nearest(pts, 0.02)
    t = v[f]
    for p, d in zip(pts, dist):
        q, _ = closest_points_on_triangles(np.broadcast_to(p, (len(f), 3)), t[:, 0], t[:, 1], t[:, 2])
        brute = np.linalg.norm(q - p, axis=1).min()
        if brute <= 0.02:
            assert abs(abs(d) - brute) <= 1e-12, (d, brute)
        else:
            assert np.isnan(d)


@pytest.mark.skipif(not BUNNY.exists(), reason=f"shared mesh not found at {BUNNY}")
def test_mesh_query_finds_points_lying_on_the_surface(rng):
    """Points on the bunny's surface itself (inside triangles, on edges, at vertices) are at distance
    0 from it: found, not lost to the pruning bounds' round-off (which once dropped a body vertex
    resting on a bowl from the contact set and let the body sink 2.7 mm)."""
    v, f, _, _ = points_near_the_bunny(rng, 1, seed=5, reach=(0.006, 0.006))
    tri = rng.integers(0, len(f), 300)
    w = rng.dirichlet(np.ones(3), size=300)
    w[100:200, 0] = 0.0  # on an edge
    w[200:] = np.eye(3)[rng.integers(0, 3, 100)]  # at a vertex
    w /= w.sum(axis=1, keepdims=True)
    pts = np.einsum("kv,kvi->ki", w, v[f[tri]])
    _, _, dist = MeshQuery(v, f).nearest(pts, 0.002)
    assert np.all(np.isfinite(dist)) and np.abs(dist).max() < 1e-12


@pytest.mark.skipif(not BUNNY.exists(), reason=f"shared mesh not found at {BUNNY}")
def test_coherent_query_answers_as_the_query_it_skips(rng):
    """Points wandering near the bunny over 60 calls (steps of up to 2 mm): the coherent query, which
    skips the points that cannot have come within reach, answers exactly as asking every point."""
    mesh = trimesh.load(BUNNY, force="mesh", process=False)
    v = mesh.vertices * (0.12 / np.ptp(mesh.vertices, axis=0).max())
    q = MeshQuery(v, mesh.faces)
    coherent = CoherentQuery(q, slack=0.004)
    m = trimesh.Trimesh(v, mesh.faces, process=False)
    pts, tri = trimesh.sample.sample_surface(m, 40, seed=2)
    pts = pts + m.face_normals[tri] * rng.uniform(0.0, 0.02, size=(40, 1))
    reach = rng.uniform(0.005, 0.01, 40)
    skipped = 0
    for _ in range(60):
        pts = pts + rng.uniform(-1, 1, size=pts.shape) * 0.002 / np.sqrt(3)
        c0, n0, d0 = q.nearest(pts, reach)
        c1, n1, d1 = coherent.nearest(pts, reach)
        np.testing.assert_array_equal(np.isnan(d1), np.isnan(d0))
        np.testing.assert_array_equal(d1[~np.isnan(d0)], d0[~np.isnan(d0)])
        np.testing.assert_array_equal(n1[~np.isnan(d0)], n0[~np.isnan(d0)])
        skipped += int(np.sum(np.linalg.norm(pts - coherent.anchor, axis=1) > 0))
    assert skipped > 100  # points were answered from their bounds, not asked


def test_crease_points_lie_on_a_cubes_edges_and_not_on_its_face_diagonals():
    """crease_points: a cube's 12 edges are creases (90°), its 6 face diagonals are not
    (coplanar faces): 8 points inside each 4 cm edge at spacing 5 mm, every one with two coordinates
    on the cube's faces; an open square sheet has its 4 borders and no crease."""
    box = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    pts = crease_points(box.vertices, box.faces, 0.005)
    assert pts.shape == (96, 3)
    assert np.all(np.sum(np.isclose(np.abs(pts), 0.02, atol=1e-12), axis=1) == 2)
    gaps = np.sort(pts[np.all(np.isclose(pts[:, 1:], 0.02), axis=1), 0])  # the edge along x at y = z = 0.02
    np.testing.assert_allclose(np.diff(np.concatenate([[-0.02], gaps, [0.02]])), 0.04 / 9, atol=1e-12)
    sheet = ([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]])
    assert len(crease_points(*sheet, 0.25)) == 4 * 4  # 0.2 apart on the borders, none on the diagonal


def test_friction_basis_is_a_cone_of_opposite_pairs(rng):
    n = rng.normal(size=(5, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    D = friction_basis(n, 8)
    assert D.shape == (5, 3, 9)
    np.testing.assert_allclose(D[:, :, 0], n)
    np.testing.assert_allclose(np.linalg.norm(D, axis=1), 1.0)
    np.testing.assert_allclose(D[:, :, 1::2], -D[:, :, 2::2])
    np.testing.assert_allclose(np.einsum("ki,kij->kj", n, D[:, :, 1:]), 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="even"):
        friction_basis(n, 7)


@pytest.mark.parametrize(
    "vertices, faces, message",
    [
        (np.zeros((3, 3)), np.zeros((0, 3), int), "no triangle faces"),
        (np.array([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0.0]]), np.array([[0, 1, 2]]), "vertex 2 is not finite"),
        (np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), np.array([[0, 1, 2]]), "triangle 0 is degenerate"),
    ],
)
def test_bad_meshes(vertices, faces, message):
    with pytest.raises(ValueError, match=message):
        solver.Body(vertices, faces, name="m")


# ---------------------------------------------------------------- closed forms


def press_setup(hand, depth, frames=40, drag=None):
    """The index fingertip over a plate, reference posture pressing ``depth`` into it.  The root is
    turned by the index finger's splay so that flexing the finger moves its tip along world x, one
    of the friction cone's directions."""
    theta, root, k, link, _, (V, F), z = index_over_plate(hand, depth)
    T = frames
    theta_r = np.tile(theta, (T, 1))
    if drag is not None:
        theta_r[:, hand.index("index_proximal.flex")] += np.linspace(0, drag, T)
    C = np.tile(np.where(np.array([n.startswith(("index", "palm")) for n in hand.names]), 2.0, 1.0), (T, 1))
    traj = solver.InteractionTrajectory(
        times=np.arange(T) / 500.0, theta_r=theta_r, compliance=C, root=np.broadcast_to(root, (T, 4, 4))
    )
    return traj, V, F, k, link, z


@pytest.mark.parametrize("scale", ["none", "global", "per joint"])
def test_fingertip_pressing_a_plane_matches_the_quasi_static_closed_form(hand, scale):
    """The force that undoes a reference 0.3 mm into a plane, from G = J C Jᵀ (eq. 5, 6), frictionless
    and sticking; with the compliance scaled (the animator's option: one number, or one per joint) the
    closed form takes the scaled C."""
    depth = 3e-4
    factor = {"none": 1.0, "global": 0.5, "per joint": np.linspace(0.5, 2.0, hand.n)}[scale]
    for mu in (0.0, 5.0):  # frictionless, and sticking
        traj, V, F, k, link, z = press_setup(hand, depth)
        res = solver.synthesize(
            hand, traj, solver.Scene([solver.Body(V, F, name="plate")], friction=mu), compliance_scale=factor
        )
        Cs = traj.compliance[0] * factor
        f = res.proxy_forces[-1, k]
        # linear model at the reference: Δu = G f must undo the penetration (eq. 6)
        theta, root = traj.theta_r[0], traj.root[0]
        sph = hand.proxies[k]
        c = solver.transform_points(solver.forward_kinematics(hand, theta, root)[link], sph.center)
        p = c - [0, 0, sph.radius]
        J = solver.point_jacobian(hand, theta, link, p, root)
        G = J @ np.diag(Cs) @ J.T
        n = np.array([0, 0, 1.0])
        expected = depth / (n @ G @ n) * n if mu == 0 else depth * np.linalg.solve(G, n)
        np.testing.assert_allclose(f, expected, rtol=0.03, atol=1e-4 * np.abs(expected).max())
        assert res.penetration[1:].max() <= 1e-4
        # equilibrium, eq. 1 and 2: θ = θr + C Jᵀ f
        np.testing.assert_allclose(res.theta[-1], theta + Cs * (J.T @ f), atol=2e-4)


def test_the_working_set_solution_solves_the_whole_contact_lcp(hand, rng):
    """The step's LCP solved on a working set (started from one contact), with the contacts left out
    extended by β = 0 and their λ from the slip, is a solution of the LCP over all contacts: checked
    against the whole M and q of §7.1.3 on random hand poses, contact normals and gaps, where the
    contacts couple through the shared joints (so the set has to grow from its start)."""
    from solver.kinematics import Pose
    from solver.lcp import lcp_residual
    from solver.synthesis import contact_lcp_matrices, working_set_lcp

    solvable = grew = left_out = 0
    for trial in range(40):
        K = 8
        theta = rng.uniform(0.2, 0.6, hand.n) * hand.limits[:, 1]
        pose = Pose(hand, theta)
        proxies = rng.choice(len(hand.proxies), K, replace=False)
        links = hand.proxy_links[proxies]
        points = (
            np.einsum("kij,kj->ki", pose.frames[links][:, :3, :3], hand.proxy_centers[proxies])
            + pose.frames[links][:, :3, 3]
        )
        U = pose.jacobians(links, points)  # (K, 3, n)
        normal = rng.normal(size=(K, 3))
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        D = friction_basis(normal, 8)
        DU = np.einsum("kac,kar->kcr", D, U)
        Sigma = np.diag(np.full(hand.n, 0.3))
        q0 = U @ rng.normal(scale=0.02, size=hand.n)  # J Δθr, (K, 3)
        q_cone = np.einsum("kac,ka->kc", D, q0)
        q_cone[:, 0] += rng.uniform(-0.002, 0.004, K)
        mu = rng.uniform(0.2, 1.0, K)
        start = np.zeros(K, bool)
        start[np.argmin(q_cone[:, 0])] = True
        M, q = contact_lcp_matrices(DU, Sigma, q_cone, mu)
        if not solver.lemke(M, q).success:  # random normals can wedge the hand: no solution
            continue
        solvable += 1
        S, res, z = working_set_lcp(DU, Sigma, q_cone, mu, start, lambda S, M, q: solver.lemke(M, q))
        assert res is not None and res.success, trial
        assert lcp_residual(M, q, z) <= 1e-8 * (1 + np.abs(q).max()), trial
        grew += len(S) > 1
        left_out += len(S) < K
    assert solvable >= 20 and grew >= 5 and left_out >= 5, (solvable, grew, left_out)


def test_coulomb_slip_direction_makes_friction_oppose_the_slip_it_causes(rng):
    """For random contacts (tangential compliance blocks, forces, motions), the direction found from
    the secular equation is consistent: friction −μ f_n ŝ against it leaves the contact slipping
    exactly along +ŝ (s = b + W_tt f_t = σ ŝ with σ > 0), which is Coulomb's maximal dissipation
    for the exact circular cone."""
    from solver.synthesis import coulomb_slip

    K = 6
    A = rng.normal(size=(3 * K, 3 * K))
    Wc = A @ A.T * 1e-3
    normal = rng.normal(size=(K, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    u = np.cross(normal, [0.3, 0.5, 0.8])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    tangents = np.stack([u, np.cross(normal, u)], axis=2)
    f = rng.normal(size=(K, 3))
    du = (Wc @ f.reshape(-1)).reshape(K, 3) + rng.normal(size=(K, 3)) * 0.05
    mu_fn = np.full(K, 0.5)
    own = Wc.reshape(K, 3, K, 3)[np.arange(K), :, np.arange(K), :]  # each contact's own block
    s_hat = coulomb_slip(own, du, f, tangents, mu_fn)
    for i in range(K):
        if not np.all(np.isfinite(s_hat[i])):
            continue
        T = tangents[i]
        W2 = T.T @ Wc[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] @ T
        b = T.T @ du[i] - W2 @ (T.T @ f[i])
        s2 = T.T @ s_hat[i]
        slip = b - mu_fn[i] * W2 @ s2
        assert abs(np.linalg.norm(s_hat[i]) - 1) < 1e-12 and abs(normal[i] @ s_hat[i]) < 1e-12
        assert slip @ s2 > 0 and abs(slip[0] * s2[1] - slip[1] * s2[0]) <= 1e-6 * np.linalg.norm(slip)


def test_coulomb_slip_of_a_contact_without_tangential_motion_is_none():
    """A contact whose tangential motion is zero (and whose compliance block is singular, as for a
    contact no joint can move sideways) has no slip direction: NaN, not a division by zero."""
    from solver.synthesis import coulomb_slip

    tangents = np.eye(3)[None, :, :2]  # normal z
    W = np.zeros((1, 3, 3))
    out = coulomb_slip(W, np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), tangents, np.array([0.5]))
    assert out.shape == (1, 3) and np.isnan(out).all()


def test_a_reference_jumping_through_the_surface_is_stopped_at_it(hand):
    """θr jumps in one frame from 10 mm above the plate to 6 mm into it (as a finger springing free of
    another contact does).  The contacts at the step's start see nothing; the look-ahead at its end
    finds the tip inside and re-solves with the plate's plane: no penetration.  Without corrections
    the tip ends 6 mm deep, which shows what the look-ahead prevents."""
    traj, V, F, k, link, z = press_setup(hand, 6e-3, frames=30)
    theta_r = traj.theta_r.copy()
    theta_r[:10, hand.index("index_proximal.flex")] -= 0.25
    traj = solver.InteractionTrajectory(times=traj.times, theta_r=theta_r, compliance=traj.compliance, root=traj.root)
    scene = solver.Scene([solver.Body(V, F, name="plate")], friction=0.6)
    sph = hand.proxies[k]

    def tip_heights(res):
        return (
            np.array(
                [
                    solver.transform_points(solver.forward_kinematics(hand, th, traj.root[0])[link], sph.center)[2]
                    for th in res.theta
                ]
            )
            - sph.radius
            - z
        )

    res = solver.synthesize(hand, traj, scene)
    assert res.success and res.corrections >= 1
    assert tip_heights(res)[9] > 0.009  # well above before the jump
    assert tip_heights(res).min() > -1e-4 and res.penetration.max() <= 1e-4
    bare = solver.synthesize(hand, traj, scene, max_corrections=0)
    assert tip_heights(bare).min() < -5e-3


@pytest.mark.parametrize("jump, inset", [(0.7, 0.004), (0.8, 0.003)])
def test_a_reference_jumping_into_a_corner_is_stopped_at_both_faces(hand, jump, inset):
    """θr jumps in one frame so that the fingertip sweeps ~2.5 cm, down into the plate and sideways
    into a wall standing on it.  Each correction adds the plane of the face the last attempt ended in,
    and the attempts run out with the tip still in the other face (0.45-1 mm deep before); the step
    is then solved again from where it ended, linearised there: the tip stays out of both."""
    traj, V, F, k, link, z = press_setup(hand, 6e-3, frames=30)
    theta_r = traj.theta_r.copy()
    theta_r[:10, hand.index("index_proximal.flex")] -= jump
    traj = solver.InteractionTrajectory(times=traj.times, theta_r=theta_r, compliance=traj.compliance, root=traj.root)
    sph = hand.proxies[k]
    start, end = (
        solver.transform_points(solver.forward_kinematics(hand, th, traj.root[0])[link], sph.center)
        for th in (theta_r[0], theta_r[-1])
    )
    side = np.sign(end[0] - start[0])
    wall = trimesh.creation.box(extents=[0.004, 0.06, 0.06])
    wall.apply_translation([end[0] + side * (sph.radius - inset + 0.002), end[1], z + 0.03])
    scene = solver.Scene(
        [solver.Body(V, F, name="plate"), solver.Body(wall.vertices, wall.faces, name="wall")], friction=0.6
    )
    res = solver.synthesize(hand, traj, scene)
    assert res.success and res.corrections >= 2
    assert res.penetration.max() <= 1e-4, res.penetration.max()


def test_a_moving_root_enters_the_step_and_does_not_push_into_the_surface(hand):
    """The captured root lowers the pressing fingertip 0.1 mm per frame: its motion is part of each
    step's Δu (eq. 10), so the steps start on the surface rather than a root step inside it, and the
    force grows as the compliant finger is pressed harder."""
    traj, V, F, k, link, z = press_setup(hand, 1e-3, frames=40)
    roots = traj.root.copy()
    roots[:, 2, 3] -= 1e-4 * np.clip(np.arange(40) - 10, 0, None)  # 3 mm down over 30 frames
    traj = solver.InteractionTrajectory(times=traj.times, theta_r=traj.theta_r, compliance=traj.compliance, root=roots)
    res = solver.synthesize(hand, traj, solver.Scene([solver.Body(V, F)], friction=0.6))
    assert res.success, res.message
    assert res.penetration[1:].max() <= 1e-5, res.penetration.max()
    fz = res.proxy_forces[:, k, 2]
    assert fz[-1] > 2 * fz[10] > 0


def test_sliding_has_friction_mu_times_normal_and_sticking_stays_inside(hand):
    mu = 0.4
    for drag, slides in ((0.15, True), (0.0005, False)):
        traj, V, F, k, link, z = press_setup(hand, 3e-3, frames=60, drag=drag)
        res = solver.synthesize(hand, traj, solver.Scene([solver.Body(V, F)], friction=mu), friction_directions=8)
        f = res.proxy_forces[10:, k]
        fn, ft = f[:, 2], np.linalg.norm(f[:, :2], axis=1)
        assert np.all(fn > 0)
        if slides:
            np.testing.assert_allclose(ft[-20:], mu * fn[-20:], rtol=1e-6)
            pts = np.array([c["point"][c["proxy"] == k][0] for c in res.contacts[-20:]])
            slip = pts[-1] - pts[0]
            assert slip[0] < -1e-4  # flexion draws the tip back (−x)
            assert np.all(f[-20:, 0] > 0)  # friction on the hand opposes it
        else:
            assert np.all(ft < mu * fn * 0.99)
            pts = np.array([c["point"][c["proxy"] == k][0] for c in res.contacts[10:]])
            assert np.ptp(pts[:, :2], axis=0).max() < 2e-5  # the contact point holds


@pytest.mark.parametrize("drag, mu", [(0.15, 0.4), (0.3, 0.4)])
def test_sliding_matches_exact_coulomb_friction_with_turned_cones(hand, drag, mu):
    """The fingertip dragged over the plate against the independent quasi-static solution with the
    exact (circular) Coulomb cone (solver.synthetic): the 8-direction cones turned to the slip stay
    within 1.5 % of the peak force; cones fixed to the world axes are off by the direction of the slip
    (5.7° from x here), about twice as much."""
    traj, V, F, k, link, z = press_setup(hand, 3e-3, frames=60, drag=drag)
    truth = simulate_quasistatic(
        hand, traj.theta_r, traj.compliance, Plane(point=(0, 0, z), normal=(0, 0, 1)), k, mu=mu, root=traj.root[0]
    )
    on = truth.state > 0
    assert (truth.state == 2).sum() > 40  # mostly sliding
    peak = np.abs(truth.force).max()
    errors = {}
    for align in (True, False):
        res = solver.synthesize(hand, traj, solver.Scene([solver.Body(V, F)], friction=mu), align_cones=align)
        diff = res.proxy_forces[on, k] - truth.force[on]
        errors[align] = np.sqrt(np.mean(np.sum(diff**2, axis=1))) / peak
    assert errors[True] < 0.015, errors
    assert errors[True] < 0.6 * errors[False], errors


def test_contact_breaks_when_the_reference_lifts_away(hand):
    traj, V, F, k, link, z = press_setup(hand, 2e-3, frames=80)
    lift = hand.index("index_proximal.flex")
    traj.theta_r[40:, lift] -= np.linspace(0, 0.3, 40)  # extend: the fingertip rises
    res = solver.synthesize(hand, traj, solver.Scene([solver.Body(V, F)]))
    fz = res.proxy_forces[:, k, 2]
    assert fz[20] > 0.05
    assert np.all(fz[-20:] == 0)  # no velcro force once apart
    assert np.all(res.proxy_forces[:, :, 2] >= -1e-12)  # never pulling
    np.testing.assert_allclose(res.theta[-1], traj.theta_r[-1])  # free: θ = θr


def test_vertex_spacing_of_a_cube_and_of_its_subdivision():
    """Body.vertex_spacing = sqrt(area / V): a 4 cm cube's 8 vertices give sqrt(6 (4 cm)² / 8), and
    subdividing it to 5 mm edges brings it under 5 mm (what the add-on warns about)."""
    box = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    coarse = solver.Body(box.vertices, box.faces)
    assert coarse.vertex_spacing == pytest.approx(np.sqrt(6 * 0.04**2 / 8), rel=1e-12)
    v, f = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=0.005)
    assert solver.Body(v, f).vertex_spacing < 0.005


@pytest.mark.parametrize("mass", [None, 0.2])
def test_free_box_accelerates_as_newton_says(hand, mass):
    """a = f / m from the frames, for the body's own 50 g and for the animator's override to 200 g
    (``masses``: the scene's body is left as it was)."""
    traj, V, F, k, link, z = press_setup(hand, 0.0, frames=60, drag=None)
    # a 50 g box in free space (no gravity) just below the fingertip; the finger presses down into it
    box = trimesh.creation.box(extents=(0.03, 0.03, 0.02))
    top = z
    traj.theta_r[:, hand.index("index_proximal.flex")] += np.linspace(0, 0.2, 60)
    body = solver.Body(
        box.vertices, box.faces, pose=make_transform(p=(0.0, 0.0, top - 0.01)), dynamic=True, mass=0.05, name="box"
    )
    tip = solver.transform_points(
        solver.forward_kinematics(hand, traj.theta_r[0], traj.root[0])[link], hand.proxies[k].center
    )
    body.pose = make_transform(p=(tip[0], tip[1], top - 0.01))
    res = solver.synthesize(
        hand, traj, solver.Scene([body], gravity=(0, 0, 0)), substeps=1, masses=None if mass is None else {0: mass}
    )
    assert body.mass == 0.05
    m = 0.05 if mass is None else mass
    com = res.body_poses[:, 0, :3, 3]
    h = 1 / 500
    acc = (com[2:] - 2 * com[1:-1] + com[:-2]) / h**2  # (T-2, 3)
    force_on_box = -res.proxy_forces.sum(axis=1)  # all hand contacts push the box
    pushing = np.linalg.norm(force_on_box[2:], axis=1) > 0.05
    assert pushing.sum() > 10
    # semi-implicit Euler: x(k+1) − 2x(k) + x(k−1) = h² f(k)/m
    np.testing.assert_allclose(acc[pushing], force_on_box[2:][pushing] / m, rtol=0.05, atol=0.05)


@pytest.mark.parametrize("substeps", [1, 4])
def test_ball_dropped_on_a_plate_falls_at_g_and_comes_to_rest(hand, substeps):
    """Free fall at g read from the frames (exact for the Euler steps at any number of sub-steps per
    frame), then at rest on the plate, carried by m g."""
    T = 400
    theta = np.zeros(hand.n)
    traj = solver.InteractionTrajectory(
        times=np.arange(T) / 500.0,
        theta_r=np.tile(theta, (T, 1)),
        compliance=np.ones((T, hand.n)),
        root=np.broadcast_to(make_transform(p=(0, 0, 1.0)), (T, 4, 4)),
    )
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.02)
    plate = trimesh.creation.box(extents=(0.3, 0.3, 0.02))
    drop = 0.05
    scene = solver.Scene(
        [
            solver.Body(plate.vertices, plate.faces, pose=make_transform(p=(0, 0, -0.01)), name="plate"),
            solver.Body(
                ball.vertices,
                ball.faces,
                pose=make_transform(p=(0, 0, 0.02 + drop)),
                dynamic=True,
                mass=0.1,
                name="ball",
            ),
        ],
        friction=0.5,
    )
    res = solver.synthesize(hand, traj, scene, substeps=substeps)
    assert res.success and res.steps == substeps * T, res.message
    z = res.body_poses[:, 1, 2, 3]
    h = 1 / 500
    free = z > 0.02 + 0.003  # before touching
    acc = (z[2:] - 2 * z[1:-1] + z[:-2]) / h**2
    np.testing.assert_allclose(acc[free[1:-1] & free[2:] & free[:-2]], -9.81, rtol=1e-6)
    # at rest on the plate: still, no deeper than 0.1 mm, carried by m g
    assert abs(z[-1] - 0.02) < 2e-4
    assert np.abs(np.diff(z[-50:])).max() < 1e-6
    np.testing.assert_allclose(force_on(res.contacts[-1], 1)[2], 0.1 * 9.81, rtol=0.02)


@pytest.mark.parametrize("overhang", [-0.005, 0.005])
def test_a_box_at_a_table_edge_stays_if_its_centre_is_over_the_table_and_tips_over_it_if_not(hand, overhang):
    """A 4 cm box (8 vertices) on a table modelled as a plain box, its centre of mass ``overhang``
    beyond the table's edge: static if the centre is over the table (5 mm inside), tipped over the
    edge and falling if not (5 mm beyond), the balance a rigid body on a support must keep.  The
    table's edge has no vertices under the box: it is held out of the box's bottom by the points
    along the table's creases (it went 11 mm in before), checked with the box's own query."""
    T = 200
    traj = solver.InteractionTrajectory(
        times=np.arange(T) / 500.0,
        theta_r=np.zeros((T, hand.n)),
        compliance=np.ones((T, hand.n)),
        root=np.broadcast_to(make_transform(p=(0, 0, 1.0)), (T, 4, 4)),
    )
    table = trimesh.creation.box(extents=(0.3, 0.3, 0.02))  # top at z = 0, edge at x = 0.15
    box = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    scene = solver.Scene(
        [
            solver.Body(table.vertices, table.faces, pose=make_transform(p=(0, 0, -0.01)), name="table"),
            solver.Body(
                box.vertices,
                box.faces,
                pose=make_transform(p=(0.15 + overhang, 0, 0.02)),
                dynamic=True,
                mass=0.2,
                name="box",
            ),
        ],
        friction=0.5,
    )
    res = solver.synthesize(hand, traj, scene)
    assert res.success, res.message
    edge = np.stack([np.full(81, 0.15), np.linspace(-0.02, 0.02, 81), np.zeros(81)], axis=1)
    inside = MeshQuery(box.vertices, box.faces)
    depth = [
        -np.nanmin(inside.nearest(solver.transform_points(solver.invert_transform(P[1]), edge), 0.05)[2], initial=0.0)
        for P in res.body_poses
    ]
    assert max(depth) <= 1e-4, max(depth)
    tilt = np.degrees(np.arccos(np.clip(res.body_poses[:, 1, 2, 2], -1, 1)))
    if overhang < 0:
        assert tilt.max() < 0.01 and abs(res.body_poses[-1, 1, 2, 3] - 0.02) < 1e-4
    else:
        assert tilt[-1] > 45 and res.body_poses[-1, 1, 2, 3] < -0.05


def test_a_box_edge_across_a_smooth_rod_rests_on_it(hand):
    """An edge of a moving body against a static face between the vertices of both: a coarse 4 cm box
    dropped edge-down across a 64-sided rod (1 cm radius, its facets meeting at 5.6°, so no crease and
    no vertex of the rod under the box).  The box's corners hang in the air beyond the rod; only
    points along the box's own creases can hold it up.  Checked with the box's edges sampled every
    0.25 mm against the rod's query at every frame: none gets 0.1 mm in (it went 9.8 mm in, and the box
    fell through the rod, before; every other frame checked), and the box stays on the rod."""
    T = 100
    traj = solver.InteractionTrajectory(
        times=np.arange(T) / 500.0,
        theta_r=np.zeros((T, hand.n)),
        compliance=np.ones((T, hand.n)),
        root=np.broadcast_to(make_transform(p=(0, 0, 1.0)), (T, 4, 4)),
    )
    rod = trimesh.creation.cylinder(radius=0.01, height=0.2, sections=64)
    rod.apply_transform(make_transform(rotation_about_axis([1, 0, 0], np.pi / 2)))  # along y, top at z = 0.01
    box = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    pose = make_transform(rotation_about_axis([1, 0, 0], np.pi / 4), (0.0, 0.0, 0.011 + 0.02 * np.sqrt(2)))
    scene = solver.Scene(
        [
            solver.Body(rod.vertices, rod.faces, name="rod"),
            solver.Body(box.vertices, box.faces, pose=pose, dynamic=True, mass=0.1, name="box"),
        ],
        friction=0.8,
    )
    res = solver.synthesize(hand, traj, scene)
    assert res.success, res.message
    s = np.linspace(0, 1, 161)[None, :, None]
    e = box.edges_unique
    edge_points = (box.vertices[e[:, 0]][:, None] * (1 - s) + box.vertices[e[:, 1]][:, None] * s).reshape(-1, 3)
    inside = MeshQuery(rod.vertices, rod.faces)
    depth = [
        -np.nanmin(inside.nearest(solver.transform_points(P[1], edge_points), 0.003)[2], initial=0.0)
        for P in res.body_poses[::2]
    ]
    assert max(depth) <= 1e-4, max(depth)
    assert res.body_poses[-1, 1, 2, 3] > 0.03  # on the rod: its centre 2.8 cm over the top


def test_a_box_dropped_on_a_spike_rests_on_its_tip(hand):
    """A static mesh's vertex against a moving body's face: a coarse 4 cm box (8 vertices) dropped on
    a 12 mm spike standing on the floor under its bottom face.  Found only from the box's vertices,
    the spike went 12 mm into the box, which landed flat on the floor; with the static vertices
    against the box's faces no vertex of the ground gets 0.1 mm inside it (checked with the box's own
    query at every frame), and the box comes to rest tipped over onto the spike."""
    T = 150
    traj = solver.InteractionTrajectory(
        times=np.arange(T) / 500.0,
        theta_r=np.zeros((T, hand.n)),
        compliance=np.ones((T, hand.n)),
        root=np.broadcast_to(make_transform(p=(0, 0, 1.0)), (T, 4, 4)),
    )
    floor = trimesh.creation.box(extents=(0.3, 0.3, 0.02))
    floor.apply_translation((0, 0, -0.01))
    ground = trimesh.util.concatenate([floor, trimesh.creation.cone(radius=0.004, height=0.012, sections=8)])
    box = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    scene = solver.Scene(
        [
            solver.Body(ground.vertices, ground.faces, name="ground"),
            solver.Body(
                box.vertices,
                box.faces,
                pose=make_transform(p=(0.004, 0.002, 0.036)),
                dynamic=True,
                mass=0.1,
                name="box",
            ),
        ],
        friction=0.5,
    )
    res = solver.synthesize(hand, traj, scene)
    assert res.success, res.message
    inside = MeshQuery(box.vertices, box.faces)
    depth = [
        -np.nanmin(
            inside.nearest(solver.transform_points(solver.invert_transform(P[1]), ground.vertices), 0.05)[2],
            initial=0.0,
        )
        for P in res.body_poses
    ]
    assert max(depth) <= 1e-4, max(depth)
    assert res.body_poses[-1, 1, 2, 3] > 0.024  # held up by the spike (flat on the floor: 0.02)
    assert np.abs(np.diff(res.body_poses[-20:, 1, :3, 3], axis=0)).max() < 1e-6


@pytest.mark.parametrize("offset", [0.0, 0.015])
def test_ball_dropped_into_a_bowl_stays_in_it_and_comes_to_rest_at_the_bottom(hand, offset):
    """Item 5 against a concave, open mesh: a 2 cm ball (a dynamic body) dropped into a 6 cm
    hemispherical bowl.  None of its vertices ever goes more than 0.1 mm behind the bowl (checked by a
    query of every vertex at every frame, independent of the contact set), it never rises above where
    it was dropped, and dropped at the centre it comes to rest at the bottom, (R − r) below the bowl's
    centre, carried by m g.  (Dropped off centre it rolls to and fro for the whole second.)"""
    T = 500
    traj = solver.InteractionTrajectory(
        times=np.arange(T) / 500.0,
        theta_r=np.zeros((T, hand.n)),
        compliance=np.ones((T, hand.n)),
        root=np.broadcast_to(make_transform(p=(0, 0, 1.0)), (T, 4, 4)),
    )
    shell = trimesh.creation.icosphere(subdivisions=4, radius=0.06)
    bowl_v, bowl_f = shell.vertices, shell.faces[shell.triangles_center[:, 2] < 0][:, ::-1]  # normals inward
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.02)
    scene = solver.Scene(
        [
            solver.Body(bowl_v, bowl_f, name="bowl"),
            solver.Body(
                ball.vertices,
                ball.faces,
                pose=make_transform(p=(offset, 0, -0.01)),
                dynamic=True,
                mass=0.1,
                name="ball",
            ),
        ],
        friction=0.5,
    )
    res = solver.synthesize(hand, traj, scene)
    assert res.success, res.message
    bowl = MeshQuery(bowl_v, bowl_f)
    depth = [-np.nanmin(bowl.nearest(solver.transform_points(P[1], ball.vertices), 0.05)[2]) for P in res.body_poses]
    assert max(depth) <= 1e-4, max(depth)
    centre = res.body_poses[:, 1, :3, 3]
    assert centre[:, 2].max() <= -0.01 + 1e-9
    if offset == 0.0:
        np.testing.assert_allclose(centre[-1], (0, 0, -0.04), atol=1.5e-3)
        assert abs(centre[-1, 2] + 0.04) < 3e-4
        assert np.abs(np.diff(centre[-50:], axis=0)).max() < 1e-6
        np.testing.assert_allclose(force_on(res.contacts[-1], 1), (0, 0, 0.1 * 9.81), atol=0.02 * 0.981)


# ---------------------------------------------------------------- against the independent generator


@pytest.mark.parametrize("substeps", [1, 3])
def test_resynthesis_of_the_captured_plate_reproduces_the_capture(hand, stroke, substeps):
    """With θr and C interpolated between frames for the sub-steps, the frames still reproduce the capture."""
    traj, sim = stroke["traj"], stroke["sim"]
    V, F = plate_mesh(stroke["plate"].point[2])
    res = solver.synthesize(
        hand, traj, solver.Scene([solver.Body(V, F, name="plate")], friction=0.6), substeps=substeps
    )
    assert res.success, res.message  # the default 8-direction cones
    err = np.degrees(np.sqrt(np.mean((res.theta - sim.theta) ** 2)))
    assert err < 0.1, err
    f = res.proxy_forces[:, stroke["proxy"]]
    peak = np.abs(sim.force).max()
    assert np.abs(f - sim.force).max() < 0.03 * peak, np.abs(f - sim.force).max() / peak
    assert res.penetration.max() <= 1e-4
    others = np.delete(np.arange(len(hand.proxies)), stroke["proxy"])
    assert np.abs(res.proxy_forces[:, others]).max() == 0


def test_a_step_whose_lcp_fails_keeps_the_previous_forces_and_is_flagged(hand, stroke):
    """Item 6 of the issue: LCPs that fail (here: every solve in frames 400-402 reports a ray, the
    regularised retry too) do not stop the run and do not zero the forces: those frames keep the
    previous frame's contact force, are listed in failed_frames and flagged in lcp_status, and the run
    goes on solving afterwards."""
    from dataclasses import replace

    traj = stroke["traj"]
    V, F = plate_mesh(stroke["plate"].point[2])
    scene = solver.Scene([solver.Body(V, F, name="plate")], friction=0.6)
    frames = []

    def failing(M, q, **kw):
        res = solver.lemke(M, q, **kw)
        if 400 <= frames[-1] <= 402:
            return replace(res, success=False, status="ray", message="made to fail")
        return res

    frames.append(0)
    res = solver.synthesize(hand, traj, scene, on_frame=lambda k, T: frames.append(k + 1), lcp_solver=failing)
    proxy = stroke["proxy"]
    f = res.proxy_forces[:, proxy]
    assert res.failed_frames == [400, 401, 402] and not res.success and "3 failed frames" in res.message
    assert any("3 frames kept the previous forces" in issue for issue in res.issues), res.issues
    assert all(res.lcp_status[k] == "kept previous forces" for k in (400, 401, 402))
    assert np.linalg.norm(f[399]) > 0.05 * np.abs(stroke["sim"].force).max()  # in contact then
    for k in (400, 401, 402):
        np.testing.assert_array_equal(f[k], f[399])
    assert res.lcp_status[403] == "solved" and not np.array_equal(f[405], f[399])
    assert len(res.theta) == len(traj.times) and np.all(np.isfinite(res.theta))


def test_a_frame_range_replays_those_frames_as_the_whole_run_does(hand, stroke):
    """frame_range (start, stop): frames start..stop-1 only, with their times; starting while the
    finger is still free of the plate (θ = θr there in both runs), the frames, the contact and its
    force are those of the whole run."""
    traj = stroke["traj"]
    V, F = plate_mesh(stroke["plate"].point[2])
    scene = solver.Scene([solver.Body(V, F, name="plate")], friction=0.6)
    whole = solver.synthesize(hand, traj, scene)
    part = solver.synthesize(hand, traj, scene, frame_range=(100, 500))
    assert part.success and len(part.theta) == 400 and part.steps == 400
    np.testing.assert_array_equal(part.times, traj.times[100:500])
    np.testing.assert_allclose(part.theta, whole.theta[100:500], atol=1e-12)
    np.testing.assert_allclose(part.proxy_forces, whole.proxy_forces[100:500], atol=1e-9)
    assert np.abs(part.proxy_forces[:, stroke["proxy"]]).max() > 0.1  # the contact is in the range


# ---------------------------------------------------------------- bad input


def test_bad_synthesis_input(hand, stroke):
    traj = stroke["traj"]
    V, F = plate_mesh(0.0)
    scene = solver.Scene([solver.Body(V, F)])
    with pytest.raises(ValueError, match="compliance must be positive; joint 'palm.flex' has -1"):
        bad = solver.InteractionTrajectory(
            times=traj.times, theta_r=traj.theta_r, compliance=-np.ones_like(traj.compliance)
        )
        solver.synthesize(hand, bad, scene)
    with pytest.raises(ValueError, match="theta_r has shape"):
        solver.InteractionTrajectory(times=traj.times[:10], theta_r=traj.theta_r, compliance=traj.compliance)
    with pytest.raises(ValueError, match="the trajectory has 3 joints, the hand model 24"):
        small = solver.InteractionTrajectory(
            times=traj.times, theta_r=traj.theta_r[:, :3], compliance=traj.compliance[:, :3]
        )
        solver.synthesize(hand, small, scene)
    with pytest.raises(ValueError, match="frame_range"):
        solver.synthesize(hand, traj, scene, frame_range=(10, 5))


# ---------------------------------------------------------------- retargeting the sample stroke


def _retarget_scenes(stroke):
    z = stroke["plate"].point[2]
    where = np.nanmean(stroke["sim"].point, axis=0)  # the stroke's contact region
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    tilted = plate_mesh(0.0, ((-0.06, 0.06), (-0.02, 0.02)))
    tilt = make_transform(rotation_about_axis([0, 1, 0], np.radians(15)), (where[0], where[1], z))
    bunny = trimesh.load(BUNNY, force="mesh", process=False) if BUNNY.exists() else ball
    s = 0.08 / np.ptp(bunny.vertices, axis=0).max()
    bv = bunny.vertices * s
    bv = bv - [bv[:, 0].mean(), bv[:, 1].mean(), bv[:, 2].max()] + [where[0], where[1], z + 0.004]
    table = plate_mesh(z - 0.02, ((0.0, 0.3), (-0.1, 0.15)))
    box = trimesh.creation.box(extents=(0.03, 0.03, 0.02))
    return {
        "sphere": [solver.Body(ball.vertices, ball.faces, pose=make_transform(p=(where[0], where[1], z - 0.025)))],
        "tilted plane": [solver.Body(*tilted, pose=tilt)],
        "plate raised 1 cm": [solver.Body(*plate_mesh(z + 0.01))],
        "bunny": [solver.Body(bv, bunny.faces, name="bunny")],
        "dynamic box on a table": [
            solver.Body(*table, name="table", friction=0.1),
            solver.Body(
                box.vertices,
                box.faces,
                pose=make_transform(p=(where[0] + 0.005, where[1], z - 0.01)),
                dynamic=True,
                mass=0.05,
                name="box",
            ),
        ],
    }


@pytest.mark.parametrize("name", ["sphere", "tilted plane", "plate raised 1 cm", "bunny", "dynamic box on a table"])
def test_retargeting_the_stroke_runs_without_failed_frames(hand, stroke, name):
    bodies = _retarget_scenes(stroke)[name]
    res = solver.synthesize(hand, stroke["traj"], solver.Scene(bodies, friction=0.6))
    assert res.success, res.message
    touched = np.abs(res.proxy_forces).sum(axis=(1, 2)) > 0
    assert touched.sum() > 50, f"{name}: the hand hardly touched ({touched.sum()} frames)"
    assert res.penetration[1:].max() <= 1e-4, f"{name}: {res.message}"  # frame 0: any initial overlap
    if name.startswith("dynamic"):
        moved = np.linalg.norm(res.body_poses[-1, 1, :3, 3] - res.body_poses[0, 1, :3, 3])
        assert moved > 1e-4  # the finger pushed the box
        assert res.body_poses[:, 1, 2, 3].min() > stroke["plate"].point[2] - 0.01 - 2e-4  # it stays on the table


def test_the_step_chain_replays_the_run_and_leaves_its_input_state_alone(hand, stroke):
    """The public stages: build_model, initial_state and step(model, state) chained by hand over the
    first frames of the stroke give synthesize's θ and forces exactly; a step does not change the state
    it was given (stepping the same state twice gives the same next state)."""
    from dataclasses import replace

    from solver.synthesis import Outcome, StepTarget, SynthesisOptions, build_model, initial_state, step

    traj = stroke["traj"]
    V, F = plate_mesh(stroke["plate"].point[2])
    scene = solver.Scene([solver.Body(V, F, name="plate")], friction=0.6)
    frames = 330  # past the first touch (the truth's contact starts earlier)
    assert stroke["sim"].state[:frames].any()
    ref = solver.synthesize(hand, traj, scene, frame_range=(0, frames))
    model = build_model(hand, traj, scene, SynthesisOptions(), traj.compliance)
    state = initial_state(model, 0)
    for k in range(frames):
        target = StepTarget(traj.theta_r[k], traj.compliance[k], model.root[k], frame=k)
        state = replace(state, target=target)
        theta_before, slip_before = state.theta.copy(), dict(state.slip)
        nxt = step(model, state)
        np.testing.assert_array_equal(state.theta, theta_before)
        assert state.slip == slip_before and state.report is not nxt.report
        assert nxt.report.outcome is Outcome.SOLVED
        state = nxt
        hand_rows = state.contacts.side_a < 0
        forces = np.zeros((len(hand.proxies), 3))
        np.add.at(forces, state.contacts.proxy[hand_rows], state.forces[hand_rows])
        np.testing.assert_array_equal(state.theta, ref.theta[k])
        np.testing.assert_array_equal(forces, ref.proxy_forces[k])
    assert np.abs(ref.proxy_forces[frames - 1]).max() > 0  # the chain went through contact


def test_outcomes_contact_ids_and_the_stage_clock():
    """Outcome orders the step results and names them as lcp_status does; a look-ahead plane's id has
    its contact as base; the stage clock counts a nested stage's time once (exclusive)."""
    import time

    from solver.synthesis import ContactId, ContactKind, Outcome, StageClock

    assert max(Outcome.SOLVED, Outcome.KEPT_PREVIOUS_FORCES, Outcome.REGULARISED) is Outcome.KEPT_PREVIOUS_FORCES
    assert [o.label for o in Outcome] == ["solved", "regularised", "frictionless", "kept previous forces"]
    c = ContactId(ContactKind.HAND, 3, -1, 0)
    plane = c._replace(plane=2)
    assert plane != c and plane.base == c and hash(plane.base) == hash(c)
    assert ContactId(ContactKind.BODY, 1, 5, 0) != ContactId(ContactKind.STATIC, 1, 5, 0)
    clock = StageClock()
    t0 = time.perf_counter()
    with clock.stage("assembly"):
        time.sleep(0.02)
        with clock.stage("lcp"):
            time.sleep(0.03)
    wall = time.perf_counter() - t0
    assert clock.seconds["lcp"] >= 0.03 and 0.02 <= clock.seconds["assembly"] < 0.03 + 0.01
    assert sum(clock.seconds.values()) == pytest.approx(wall, abs=2e-3)
