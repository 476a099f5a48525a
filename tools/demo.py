"""The demo on the embedded default: what the pipeline can do so far.

Builds the default hand, poses it in a relaxed grasp, and prints its fingertip positions, their point
Jacobians J_i (eq. 4) and the effective endpoint compliance G = J C Jᵀ (eq. 5) of the five fingertips
for a uniform joint compliance.
"""
from __future__ import annotations

import numpy as np

import solver
from solver import spatial


def relaxed_pose(hand):
    """A relaxed half-closed hand: every flexion at 30 % of its range, abductions at zero."""
    theta = np.zeros(hand.n)
    for i, name in enumerate(hand.names):
        lo, hi = hand.limits[i]
        if name.endswith(".flex") and not name.startswith("palm"):
            theta[i] = lo + 0.3 * (hi - lo)
    return theta


def main():
    np.set_printoptions(precision=4, suppress=True, linewidth=120)
    hand = solver.default_hand()
    print(f"default hand: {hand.n} hinges, {len(hand.proxies)} sphere proxies")
    theta = relaxed_pose(hand)
    frames = solver.forward_kinematics(hand, theta)
    tips = solver.fingertips(hand)
    links = [l for l, _ in tips]
    points = np.array([spatial.transform_points(frames[l], p) for l, p in tips])
    Jq = solver.point_jacobians(hand, theta, links, points)
    print("\nfingertips in the wrist frame (x distal, y radial, z dorsal), metres:")
    for (l, _), r, J in zip(tips, points, Jq):
        used = [hand.names[j] for j in np.flatnonzero(np.abs(J).sum(0) > 0)]
        print(f"  {hand.names[l].split('_')[0]:7s} r = {r}   J_i: 3x{hand.n}, {len(used)} joints")
    print("\nindex fingertip Jacobian J_i (m/rad), non-zero columns:")
    J = Jq[1]
    for j in np.flatnonzero(np.abs(J).sum(0) > 0):
        print(f"  {hand.names[j]:22s} {J[:, j]}")
    C = np.full(hand.n, 2.0)   # rad/(N·m)
    G = solver.effective_compliance(Jq, C)
    print(f"\nG = J C Jᵀ for the 5 fingertips, C = 2 rad/(N·m): {G.shape}, symmetric, "
          f"eigenvalues (mm/N):\n  {1e3 * np.linalg.eigvalsh(G)[::-1]}")
    print(f"index fingertip alone, 3x3 block (mm/N):\n{1e3 * G[3:6, 3:6]}")


if __name__ == "__main__":
    main()
