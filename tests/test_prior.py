"""Compliance without a sensor: solver.prior (the per-joint prior C(firmness)) and interaction_from_prior.

The pressing test checks the resimulated force against the quasi-static closed form of a fingertip
pressing a plate (eq. 5, 6): with the reference a fixed depth d into the plate, frictionless, the
contact force that holds the tip at the surface is f = d / (nᵀ G n) n, G = J C Jᵀ, with C the prior's
at each frame's firmness; by (P1) the force grows as 1 + (R − 1) φ."""

import numpy as np
import pytest

import solver
from solver.errors import IcapError
from solver.prior import FIRM_RATIO, RELAXED_MCP_STIFFNESS, prior_stiffness

from support.fingertip import index_over_plate


@pytest.fixture(scope="module")
def hand():
    return solver.default_hand()


def test_prior_values_are_the_cited_ones(hand):
    """Relaxed index MCP flexion is 1 / 0.04 rad/(N·m) (PMC7775510, Table 2); firm is R times stiffer;
    halfway is linear in stiffness, not in compliance; finger scales multiply one finger only."""
    i = hand.index("index_proximal.flex")
    assert solver.prior_compliance(hand, 0.0)[i] == pytest.approx(1 / RELAXED_MCP_STIFFNESS)
    assert solver.prior_compliance(hand, 1.0)[i] == pytest.approx(1 / (RELAXED_MCP_STIFFNESS * FIRM_RATIO))
    assert solver.prior_compliance(hand, 0.5)[i] == pytest.approx(1 / (RELAXED_MCP_STIFFNESS * (1 + FIRM_RATIO) / 2))
    C = solver.prior_compliance(hand, 0.3)
    Cs = solver.prior_compliance(hand, 0.3, finger_scale={"index": 2.0})
    idx = [j for j, n in enumerate(hand.names) if n.startswith("index")]
    np.testing.assert_allclose(Cs[idx], 2 * C[idx])
    others = np.setdiff1d(np.arange(hand.n), idx)
    np.testing.assert_allclose(Cs[others], C[others])
    # distal joints softer than proximal ones, the wrist stiffest (the stated assumption)
    c = {n: C[hand.index(n)] for n in ("index_distal.flex", "index_middle.flex", "index_proximal.flex", "palm.flex")}
    assert c["index_distal.flex"] > c["index_middle.flex"] > c["index_proximal.flex"] > c["palm.flex"]
    assert prior_stiffness(hand).issues == []


def test_interaction_from_prior_says_so_and_keeps_theta(hand):
    T = 30
    theta = np.random.default_rng(0).uniform(0, 0.5, (T, hand.n))
    phi = np.linspace(0, 1, T)
    traj = solver.interaction_from_prior(hand, np.arange(T) / 60, theta, firmness=phi)
    np.testing.assert_array_equal(traj.theta_r, theta)
    assert traj.compliance.shape == (T, hand.n) and traj.events == []
    np.testing.assert_allclose(traj.compliance, solver.prior_compliance(hand, phi))
    assert any("prior" in s and "no force sensor" in s for s in traj.issues)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(firmness=1.5), "firmness must lie in"),
        (dict(firmness=np.zeros(3)), "firmness has shape"),
        (dict(finger_scale={"pinky": 2.0}), "unknown finger 'pinky'"),
        (dict(finger_scale={"index": 0.0}), "must be a number > 0"),
    ],
)
def test_bad_prior_input(hand, kwargs, message):
    with pytest.raises(IcapError, match=message):
        solver.interaction_from_prior(hand, np.arange(5) / 60, np.zeros((5, hand.n)), **kwargs)


def test_unknown_joint_names_are_reported():
    m = solver.default_hand()
    names = list(m.names)
    names[7] = "knuckle.flex"
    custom = solver.HandModel(names, m.parents, m.offsets, m.axes, proxies=m.proxies, limits=m.limits)
    p = prior_stiffness(custom)
    assert p.k_relaxed[7] == pytest.approx(RELAXED_MCP_STIFFNESS)
    assert any("knuckle.flex" in s for s in p.issues)


def test_firmness_keyed_relaxed_to_firm_scales_the_pressing_force_as_the_prior_says(hand):
    """θ held 1 mm into a plate, firmness keyed 0 → 1 over the take: each frame's force is the closed
    form d / (nᵀ J C(φ) Jᵀ n) (within 3 %), the tip stays at the surface, and firm over relaxed is R."""
    depth, T = 1e-3, 60
    theta, root, k, link, p, (V, F), _ = index_over_plate(hand, depth)
    phi = np.clip(np.linspace(-0.1, 1.1, T), 0, 1)  # held relaxed, ramped, held firm
    traj = solver.interaction_from_prior(
        hand, np.arange(T) / 100.0, np.tile(theta, (T, 1)), firmness=phi, root=np.broadcast_to(root, (T, 4, 4))
    )
    res = solver.synthesize(hand, traj, solver.Scene([solver.Body(V, F, name="plate")], friction=0.0))
    J = solver.point_jacobian(hand, theta, link, p, root)
    n = np.array([0.0, 0, 1])
    expected = np.array([depth / (n @ J @ np.diag(C) @ J.T @ n) for C in traj.compliance])  # (T,) N
    got = res.proxy_forces[:, k] @ n
    np.testing.assert_allclose(got[1:], expected[1:], rtol=0.03)
    assert res.penetration[1:].max() <= 1e-4
    relaxed, firm = got[phi == 0][1:].mean(), got[phi == 1].mean()
    assert firm / relaxed == pytest.approx(FIRM_RATIO, rel=0.03)
    assert np.all(np.diff(got[1:]) >= -1e-5 * firm)  # firmer never presses less (settling: 1e-7 relative)
