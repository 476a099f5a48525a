"""The IK's normal equations from marker moments and their block-arrow solve (solver/ik_blocks.py),
against independent formulations: JᵀJ and Jᵀe of a Jacobian taken by central finite differences of
the forward kinematics, and np.linalg.solve (LU) on the assembled dense system."""

import numpy as np
import pytest

import solver
from solver.ik import _Problem
from solver.ik_blocks import BlockLayout, block_solve, normal_equations
from solver.markerset import MarkerSet, place_markers
from solver.spatial import twist_exp


def subsets(hand, ms):
    """The default marker set, and one with only the thumb and index tips (no palm or forearm marker:
    the other fingers' joints move no marker and form a group of their own)."""
    keep = [k for k, n in enumerate(ms.names) if n in ("thumb_nail", "thumb_distal", "index_nail", "index_distal")]
    tips = MarkerSet([ms.names[k] for k in keep], [ms.links[k] for k in keep], ms.offsets[keep])
    return {"default": ms, "tips": tips}


def fd_jacobian(prob, theta, root, h=1e-6):
    """(3m, 6 + n) by central differences: root columns T ← exp(±h e_i) T, joint columns θ ± h e_j."""
    n = prob.model.n

    def x(th, rt):
        return place_markers(prob.model, prob.links, prob.offsets, th[None], rt[None])[0][..., 0].reshape(-1)

    cols = []
    for i in range(6 + n):
        if i < 6:
            d = np.zeros(6)
            d[i] = h
            plus, minus = x(theta, twist_exp(d) @ root), x(theta, twist_exp(-d) @ root)
        else:
            d = np.zeros(n)
            d[i - 6] = h
            plus, minus = x(theta + d, root), x(theta - d, root)
        cols.append((plus - minus) / (2 * h))
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("which", ["default", "tips"])
def test_normal_equations_match_a_finite_difference_jacobian(which):
    """Postures within the limits, the root up to 3 m from the world origin, 20 % of the markers
    unseen: JᵀJ and Jᵀe (rows and columns of unseen markers dropped) agree with Jᵀ_fd J_fd and
    Jᵀ_fd e to the accuracy of the differences; the dummy column N is zero."""
    hand = solver.default_hand()
    ms = subsets(hand, solver.default_marker_set(hand))[which]
    prob = _Problem.build(hand, ms.links, ms.offsets)
    rng = np.random.default_rng(5)
    B, m, N = 6, len(ms.names), 6 + hand.n
    lo, hi = hand.limits.T
    theta = lo + (hi - lo) * rng.uniform(size=(B, hand.n))
    root = twist_exp(rng.normal(size=(B, 6)) * [1, 1, 1, 1.5, 1.5, 1.5])
    seen = rng.uniform(size=(B, m)) > 0.2
    e = rng.normal(scale=0.01, size=(B, m, 3)) * seen[..., None]
    x, P, A = place_markers(hand, prob.links, prob.offsets, theta, root)
    H, g = normal_equations(prob.layout, x, P, A, e, seen)
    assert H.shape == (N + 1, N + 1, B) and g.shape == (N + 1, B)
    assert np.all(H[N] == 0) and np.all(H[:, N] == 0) and np.all(g[N] == 0)
    for t in range(B):
        J = fd_jacobian(prob, theta[t], root[t]) * np.repeat(seen[t], 3)[:, None]
        JTJ, JTe = J.T @ J, J.T @ e[t].reshape(-1)
        scale = np.abs(JTJ).max()
        np.testing.assert_allclose(H[:N, :N, t], JTJ, atol=1e-7 * scale)
        np.testing.assert_allclose(g[:N, t], JTe, atol=1e-7 * np.abs(JTe).max())


def random_block_arrow(layout, K, rng):
    """A random SPD matrix (N + 1, N + 1, K) with the layout's zero pattern (groups' own columns
    uncoupled from each other); the dummy column N zero (the solve adds 1 to its diagonal, as for
    held columns)."""
    N = 6 + layout.n
    cols = [layout.shared] + [c[c < N] for c in layout.private.T]
    H = np.zeros((K, N + 1, N + 1))
    for c in cols[1:]:  # each group with the shared columns: a PSD block
        idx = np.concatenate([layout.shared, c])
        G = rng.normal(size=(K, len(idx) + 2, len(idx)))
        H[:, idx[:, None], idx[None]] += np.swapaxes(G, 1, 2) @ G
    H[:, np.arange(N), np.arange(N)] += 1e-3
    return H


@pytest.mark.parametrize("which", ["default", "tips"])
def test_block_solve_matches_a_dense_lu_solve(which):
    """The block-arrow elimination (Cholesky per group, Schur complement on the shared columns)
    solves the damped system as np.linalg.solve does on the assembled matrix."""
    hand = solver.default_hand()
    ms = subsets(hand, solver.default_marker_set(hand))[which]
    layout = BlockLayout.build(hand, np.array(ms.links), _Problem.build(hand, ms.links, ms.offsets).groups)
    rng = np.random.default_rng(7)
    K, N = 9, 6 + hand.n
    H = random_block_arrow(layout, K, rng)
    g = rng.normal(size=(K, N + 1))
    g[:, N] = 0.0
    add = rng.uniform(0.0, 0.5, size=(K, N + 1))
    add[:, N] = 1.0
    Hd = H + add[:, :, None] * np.eye(N + 1)
    ref = np.linalg.solve(Hd, g[..., None])[..., 0]
    Hl, gl, al = H.transpose(1, 2, 0), g.T, add.T
    s, f = layout.shared, layout.private
    Hff = Hl[f[:, None, :], f[None]]
    before = Hff.copy()
    delta = block_solve(
        layout, Hl[s[:, None], s[None]], Hl[f[:, None, :], s[None, :, None]], Hff, gl[s], gl[f], al[s], al[f]
    )
    np.testing.assert_array_equal(Hff, before)  # inputs left unchanged
    np.testing.assert_allclose(delta.T, ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    assert np.all(delta[N] == 0)
