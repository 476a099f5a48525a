"""Marker IK throughput: the default hand, 25 markers, 30 000 frames (a minute at 500 Hz), one core.

    .venv/bin/python benchmarks/ik.py

icap: ``solver.solve_ik`` over the whole capture (vectorised LM, time pyramid).  Peer: scipy's
``least_squares`` (method "lm", MINPACK, with the same analytic Jacobian) frame by frame, each frame
warm-started from the previous one, timed on the first 600 frames.  Target: >= 20 000 frames/s.
"""
from __future__ import annotations

import _common  # noqa: F401  (first: one BLAS thread)

import time

import numpy as np
from scipy.optimize import least_squares

import solver
from solver.capture import Capture
from solver.ik import _column_groups, _group_jacobian
from solver.markerset import place_markers
from solver.markerset import marker_positions
from solver.spatial import twist_exp
from _common import pin_one_core, report

FRAMES, RATE = 30_000, 500.0


def synthetic(hand, ms, rng):
    t = np.arange(FRAMES) / RATE
    lo, hi = hand.limits.T
    theta = (lo + hi) / 2 + 0.3 * (hi - lo) * np.sin(2 * np.pi * rng.uniform(0.3, 1.5, hand.n) * t[:, None]
                                                     + rng.uniform(0, 2 * np.pi, hand.n))
    root = twist_exp(np.stack([0.3 * np.sin(t), 0.2 * np.cos(0.7 * t), 0.1 * np.sin(0.2 * t),
                               0.1 * np.sin(t), 0.05 * np.cos(t), 0.02 * np.cos(t)], 1))
    x = marker_positions(hand, ms, theta, root) + rng.normal(scale=1e-4, size=(FRAMES, len(ms.names), 3))
    return theta, Capture(times=t, rate=RATE, marker_names=ms.names, markers=x, source="synthetic")


def scipy_frame_by_frame(hand, ms, cap, theta_start, root_start, frames):
    """The peer: least_squares per frame on (root twist, θ), with the same analytic Jacobian."""
    links = np.array(ms.links)
    groups = _column_groups(hand, links)
    theta, root = theta_start.copy(), root_start.copy()
    out = []
    for t in range(frames):
        target = cap.markers[t]

        def pose(p):
            return twist_exp(p[:6]) @ root, theta + p[6:]

        def fun(p):
            R, th = pose(p)
            return (place_markers(hand, links, ms.offsets, th[None], R[None])[0][..., 0] - target).reshape(-1)

        def jac(p):
            R, th = pose(p)
            x, P, A = place_markers(hand, links, ms.offsets, th[None], R[None])
            J = np.zeros((len(links) * 3, 6 + hand.n))
            for rows, joints, mask, _ in groups:
                Jg = _group_jacobian(x[rows], P, A, joints, mask)[0]
                rr = (3 * rows[:, None] + np.arange(3)).reshape(-1)
                J[np.ix_(rr, np.concatenate([np.arange(6), 6 + joints]))] = Jg
            return J

        sol = least_squares(fun, np.zeros(6 + hand.n), jac=jac, method="lm")
        root, theta = pose(sol.x)
        out.append(theta)
    return np.array(out)


def main():
    pin_one_core()
    hand = solver.default_hand()
    ms = solver.default_marker_set(hand)
    truth, cap = synthetic(hand, ms, np.random.default_rng(0))
    solver.solve_ik(hand, ms, Capture(times=cap.times[:200], rate=RATE, marker_names=ms.names,
                                      markers=cap.markers[:200], source="warm-up"))
    t0 = time.perf_counter()
    res = solver.solve_ik(hand, ms, cap)
    t_icap = time.perf_counter() - t0
    err = np.degrees(np.sqrt(np.mean((res.theta - truth) ** 2)))
    print(f"icap: {FRAMES} frames in {t_icap:.2f} s = {FRAMES / t_icap:,.0f} frames/s; joint angle RMS error "
          f"{err:.3f} deg; {res.message}")
    n_peer = 600
    t0 = time.perf_counter()
    peer = scipy_frame_by_frame(hand, ms, cap, res.theta[0], res.root[0], n_peer)
    t_peer = time.perf_counter() - t0
    err_peer = np.degrees(np.sqrt(np.mean((peer - truth[:n_peer]) ** 2)))
    print(f"scipy least_squares (lm) frame by frame: {n_peer} frames in {t_peer:.2f} s = "
          f"{n_peer / t_peer:,.0f} frames/s; joint angle RMS error {err_peer:.3f} deg")
    report("IK time per frame", 1e6 * t_icap / FRAMES, "scipy", 1e6 * t_peer / n_peer, unit="µs")
    print(f"target >= 20000 frames/s: {'met' if FRAMES / t_icap >= 20000 else 'NOT met'} ({FRAMES / t_icap:,.0f})")


if __name__ == "__main__":
    main()
