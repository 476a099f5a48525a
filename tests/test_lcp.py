"""solver.lemke on every problem in ../shared/data/lcp, judged by the residual against the original data."""

import json

import numpy as np
import pytest
from scipy.optimize import minimize

import solver
from solver.lcp import MAX_DENSE_SIZE, lcp_residual

from helpers import SHARED_DATA
from support.lcp_files import fc2d_to_lcp, read_dart_lcps, read_siconos_fc2d, read_siconos_lcp
from support.lcp_sequences import perturbed_sequence

LCP = SHARED_DATA / "lcp"
needs_data = pytest.mark.skipif(not LCP.exists(), reason=f"shared LCP data not found at {LCP}")


def bound(q):
    return 1e-8 * (1 + np.abs(q).max())


def assert_solved(M, q, res, name):
    # the residual is recomputed here, independently of the solver's own number
    r = np.abs(np.minimum(res.z, M @ res.z + q)).max()
    assert res.success, f"{name}: {res.status}: {res.message}"
    assert r <= bound(q), f"{name}: residual {r:.3g}"
    np.testing.assert_allclose(res.w, M @ res.z + q, atol=bound(q))


SICONOS_INFEASIBLE = {"lcp_Pang_isolated_sol_perturbed.dat"}


@needs_data
@pytest.mark.parametrize("path", sorted((LCP / "siconos" / "lcp").glob("*.dat")), ids=lambda p: p.name)
def test_siconos_lcp_collection(path):
    M, q = read_siconos_lcp(path)
    res = solver.lemke(M, q)
    if path.name in SICONOS_INFEASIBLE:
        assert not res.success
        assert res.status == "infeasible"
        assert lcp_residual(M, q, res.z) > bound(q)
        return
    assert_solved(M, q, res, path.name)
    ref = json.loads((LCP / "siconos" / "reference_solutions_computed.json").read_text()).get(path.name, {})
    if ref.get("P_matrix"):  # unique solution: it must be the enumerated one
        np.testing.assert_allclose(res.z, ref["solutions"][0], atol=1e-8 * (1 + np.abs(q).max()))


@needs_data
def test_murty_exponential_example():
    M, q = read_siconos_lcp(LCP / "siconos" / "lcp" / "lcp_exp_murty2.dat")
    res = solver.lemke(M, q)
    assert_solved(M, q, res, "murty2")
    np.testing.assert_allclose(res.z, [0, 0, 0, 0, 0, 64], atol=1e-9)
    assert res.nit >= 2 ** len(q) - 1  # the exponential path, walked to its end


@needs_data
@pytest.mark.parametrize(
    "problem",
    json.loads((LCP / "small_known" / "problems.json").read_text()) if LCP.exists() else [],
    ids=lambda p: p["name"],
)
def test_small_known_problems(problem):
    M, q = np.array(problem["M"], float), np.array(problem["q"], float)
    res = solver.lemke(M, q)
    if problem["z_known"] is None:
        assert not res.success and res.status in ("infeasible", "ray")
        return
    assert_solved(M, q, res, problem["name"])
    if problem["name"] in ("floudas_10_2_1_n16", "drake_cycling", "drake_trivial_diag9"):
        np.testing.assert_allclose(res.z, problem["z_known"], atol=1e-9)


@needs_data
@pytest.mark.parametrize("contacts", [1, 2, 3])
def test_all_dart_contact_lcps(contacts):
    problems = read_dart_lcps(LCP / "dart" / f"ct{contacts}A.txt", LCP / "dart" / f"ct{contacts}b.txt")
    assert len(problems) == 100
    for k, (M, q) in enumerate(problems):
        assert_solved(M, q, solver.lemke(M, q), f"ct{contacts}[{k}]")


FC2D = sorted((LCP / "siconos" / "fc2d").glob("*.dat")) if LCP.exists() else []


def _fc2d_params():
    for p in FC2D:
        big = p.stat().st_size > 150_000
        yield pytest.param(p, id=p.name, marks=[pytest.mark.slow] if big else [])


@needs_data
@pytest.mark.parametrize("path", list(_fc2d_params()))
def test_fc2d_problems_as_lcps(path):
    M, q = fc2d_to_lcp(*read_siconos_fc2d(path))
    n = len(q)
    if n > MAX_DENSE_SIZE:
        # the two large granular problems: a clear answer at once, not an hour of pivoting
        with pytest.raises(ValueError, match=f"n = {n} is beyond the dense method's limit"):
            solver.lemke(M, q)
        return
    M = M.toarray() if hasattr(M, "toarray") else M
    assert_solved(M, q, solver.lemke(M, q), path.name)


def test_fc2d_construction_matches_the_friction_conditions():
    """The fc2d LCP of one contact against 2-D Coulomb friction worked by hand: a block pressed
    down (q_N < 0) with a tangential push below the friction limit sticks, above it slides."""
    W = np.array([[1.0, 0.0], [0.0, 1.0]])
    mu = np.array([0.5])
    for push, slides in ((0.3, False), (0.8, True)):
        M, q = fc2d_to_lcp(W, np.array([-1.0, -push]), mu)
        res = solver.lemke(M, q)
        assert res.success
        # unknowns per contact: (r_N, r_T + μ r_N, ...) in Siconos' construction; recover r from z
        r_N = res.z[0]
        r_T = res.z[1] - mu[0] * r_N
        u = W @ np.array([r_N, r_T]) + np.array([-1.0, -push])
        assert r_N > 0 and abs(u[0]) < 1e-12  # in contact
        if slides:
            assert abs(abs(r_T) - mu[0] * r_N) < 1e-12 and abs(u[1]) > 1e-6
        else:
            assert abs(r_T) < mu[0] * r_N and abs(u[1]) < 1e-12


def test_symmetric_positive_definite_against_a_bound_constrained_qp(rng):
    """For symmetric PD M the LCP is the optimality condition of min ½zᵀMz + qᵀz, z >= 0."""
    for n in (3, 10, 40):
        A = rng.normal(size=(n, n))
        M = A @ A.T + 0.1 * np.eye(n)
        q = rng.normal(size=n)
        res = solver.lemke(M, q)
        assert_solved(M, q, res, f"spd{n}")
        qp = minimize(
            lambda z: 0.5 * z @ M @ z + q @ z,
            np.zeros(n),
            jac=lambda z: M @ z + q,
            bounds=[(0, None)] * n,
            method="L-BFGS-B",
            options=dict(ftol=1e-15, gtol=1e-12),
        )
        np.testing.assert_allclose(res.z, qp.x, atol=1e-5)


def test_tolerances_scale_with_the_data(rng):
    n = 12
    A = rng.normal(size=(n, n))
    M = A @ A.T + np.eye(n)
    q = rng.normal(size=n)
    z = solver.lemke(M, q).z
    for scale in (1e-6, 1e6):
        res = solver.lemke(scale * M, scale * q)  # same z
        assert_solved(scale * M, scale * q, res, f"scale {scale}")
        np.testing.assert_allclose(res.z, z, rtol=1e-8, atol=1e-12)
        res = solver.lemke(M, scale * q)  # z scales with q
        assert_solved(M, scale * q, res, f"q scale {scale}")
        np.testing.assert_allclose(res.z, scale * z, rtol=1e-8, atol=1e-12 * scale)


def test_iteration_cap_fails_cheaply_and_never_claims_success():
    M, q = read_siconos_lcp(LCP / "siconos" / "lcp" / "lcp_exp_murty2.dat") if LCP.exists() else (None, None)
    if M is None:
        pytest.skip("shared LCP data not found")
    res = solver.lemke(M, q, max_iter=10)
    assert not res.success and res.status == "max_iter"
    assert res.nit <= 10 + 10  # the warm/cold attempts stop at the cap
    assert "10 pivots" in res.message


def test_trivial_solution_with_tolerance():
    M = np.array([[2.0, 1.0], [1.0, 2.0]])
    res = solver.lemke(M, np.array([1.0, -1e-14]))
    assert res.success and res.nit == 0 and np.all(res.z == 0)


@needs_data
@pytest.mark.parametrize("pass_result", [False, True], ids=["basis", "result"])
def test_warm_start_takes_far_fewer_pivots(rng, pass_result):
    problems = read_dart_lcps(LCP / "dart" / "ct3A.txt", LCP / "dart" / "ct3b.txt")[:30]
    cold_pivots = warm_pivots = reused = 0
    for M0, q0 in problems:
        prev = solver.lemke(M0, q0)
        for M, q in perturbed_sequence(M0, q0, rng, steps=5, size=1e-3):
            cold = solver.lemke(M, q)
            warm = solver.lemke(M, q, warm_start=prev if pass_result else prev.basis)
            assert_solved(M, q, cold, "cold")
            assert_solved(M, q, warm, "warm")
            assert warm.warm_started
            cold_pivots += cold.nit
            warm_pivots += warm.nit
            reused += warm.nit == 0
            prev = warm
    assert warm_pivots < 0.2 * cold_pivots, (warm_pivots, cold_pivots)
    assert reused > 0


def test_complementary_basis_inverse_from_the_z_block_is_the_inverse(rng):
    """B⁻¹ of a complementary basis assembled from M_ZZ⁻¹ alone equals the inverse of the whole basis
    matrix (column i = e_i where w_i is basic, −M[:, i] where z_i is), for every size of Z."""
    from solver.lcp import complementary_basis_inverse, complementary_basis_matrix

    n = 15
    for k in (0, 1, 7, 15):
        M = rng.normal(size=(n, n)) + 3 * np.eye(n)
        zmask = np.zeros(n, bool)
        zmask[rng.choice(n, k, replace=False)] = True
        B = complementary_basis_matrix(M, zmask)
        np.testing.assert_allclose(complementary_basis_inverse(M, zmask) @ B, np.eye(n), atol=1e-10)


def test_warm_start_falls_back_when_the_basis_is_singular():
    M = np.array([[0.0, 1.0], [1.0, 0.0]]) * 0 + np.array([[0.0, 0.0], [0.0, 1.0]])
    q = np.array([1.0, -1.0])
    res = solver.lemke(M, q, warm_start=np.array([True, True]))  # z1 basic: column −M[:, 0] = 0
    assert res.success and not res.warm_started
    assert any("singular" in a for a in res.attempts)


@pytest.mark.parametrize(
    "M, q, message",
    [
        (np.zeros((2, 3)), np.zeros(2), "square"),
        (np.eye(2), np.zeros(3), r"q has shape \(3,\)"),
        (np.array([[np.nan, 0], [0, 1]]), np.zeros(2), "M contains NaN"),
        (np.eye(2), np.array([np.inf, 0]), "q contains NaN or inf"),
    ],
)
def test_bad_input(M, q, message):
    with pytest.raises(ValueError, match=message):
        solver.lemke(M, q)
    with pytest.raises(ValueError, match="warm_start has 3 entries"):
        solver.lemke(np.eye(2), -np.ones(2), warm_start=[True, False, True])
