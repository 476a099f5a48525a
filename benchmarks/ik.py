"""Marker IK throughput and the subject fit, one core.

    .venv/bin/python benchmarks/ik.py

1. ``solver.solve_ik`` with its defaults on the default hand and its 25-marker set, 30 000 frames (a
   minute at 500 Hz), 0.1 mm noise.  Target: >= 20 000 frames/s.  Peer: scipy's ``least_squares``
   (MINPACK "lm", the same analytic Jacobian) frame by frame, each warm-started from the previous one.
2. ``solver.fit_subject`` on a synthetic glove take (13 markers, 6000 frames at 100 Hz, 10 % gaps, a
   swapped label for 30 frames; the generator of tests/support/glove_subjects.py), then ``solve_ik`` on it.
   Target: fit_subject <= 10 s.

Each target is also printed as one line ``TARGET name=... value=... target=... met=true|false``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

import solver
from solver.capture import Capture
from solver.ik import _Problem, full_jacobian
from solver.markerset import marker_positions, place_markers
from solver.spatial import twist_exp

import _common  # noqa: F401  (first: one BLAS thread)
from _common import best_of, pin_one_core, report

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from support.glove_subjects import glove_take

FRAMES, RATE = 30_000, 500.0


def synthetic(hand, ms, rng):
    t = np.arange(FRAMES) / RATE
    lo, hi = hand.limits.T
    theta = (lo + hi) / 2 + 0.3 * (hi - lo) * np.sin(
        2 * np.pi * rng.uniform(0.3, 1.5, hand.n) * t[:, None] + rng.uniform(0, 2 * np.pi, hand.n)
    )
    root = twist_exp(
        np.stack(
            [
                0.3 * np.sin(t),
                0.2 * np.cos(0.7 * t),
                0.1 * np.sin(0.2 * t),
                0.1 * np.sin(t),
                0.05 * np.cos(t),
                0.02 * np.cos(t),
            ],
            1,
        )
    )
    x = marker_positions(hand, ms, theta, root) + rng.normal(scale=1e-4, size=(FRAMES, len(ms.names), 3))
    return theta, Capture(times=t, rate=RATE, marker_names=ms.names, markers=x, source="synthetic")


def scipy_frame_by_frame(hand, ms, cap, theta_start, root_start, frames):
    """The peer: least_squares per frame on (root twist, θ), with the same analytic Jacobian."""
    prob = _Problem.build(hand, ms.links, ms.offsets)
    theta, root = theta_start.copy(), root_start.copy()
    out = []
    for t in range(frames):
        target = cap.markers[t]

        def pose(p, root=root, theta=theta):
            return twist_exp(p[:6]) @ root, theta + p[6:]

        def fun(p, target=target, pose=pose):
            R, th = pose(p)
            return (place_markers(hand, prob.links, ms.offsets, th[None], R[None])[0][..., 0] - target).reshape(-1)

        def jac(p, pose=pose):
            R, th = pose(p)
            x, P, A = place_markers(hand, prob.links, ms.offsets, th[None], R[None])
            return full_jacobian(prob, x, P, A)[0]

        sol = least_squares(fun, np.zeros(6 + hand.n), jac=jac, method="lm")
        root, theta = pose(sol.x)
        out.append(theta)
    return np.array(out)


def target(name, value, goal, smaller_is_better=False):
    met = value <= goal if smaller_is_better else value >= goal
    print(f"TARGET name={name} value={value:.4g} target={goal:g} met={'true' if met else 'false'}", flush=True)


def throughput():
    hand = solver.default_hand()
    ms = solver.default_marker_set(hand)
    truth, cap = synthetic(hand, ms, np.random.default_rng(0))
    res, t_icap = best_of(lambda: solver.solve_ik(hand, ms, cap), repeat=3)
    err = np.degrees(np.sqrt(np.mean((res.theta - truth) ** 2)))
    print(
        f"icap solve_ik: {FRAMES} frames in {t_icap:.2f} s = {FRAMES / t_icap:,.0f} frames/s; joint angle RMS "
        f"error {err:.3f} deg; {res.iterations:.2f} LM iterations a frame; {res.message}"
    )
    n_peer = 300
    t0 = time.perf_counter()
    peer = scipy_frame_by_frame(hand, ms, cap, res.theta[0], res.root[0], n_peer)
    t_peer = time.perf_counter() - t0
    err_peer = np.degrees(np.sqrt(np.mean((peer - truth[:n_peer]) ** 2)))
    print(
        f"scipy least_squares (lm) frame by frame: {n_peer} frames in {t_peer:.2f} s = "
        f"{n_peer / t_peer:,.0f} frames/s; joint angle RMS error {err_peer:.3f} deg"
    )
    report("IK time per frame", 1e6 * t_icap / FRAMES, "scipy", 1e6 * t_peer / n_peer, unit="µs")
    target("ik_frames_per_s", FRAMES / t_icap, 20000)


def subject_fit(frames=6000):
    cap, model, theta, _swapped = glove_take(0.19, 1, frames=frames)
    assignment = solver.marker_protocol("glove", cap.marker_names)
    fit, t_fit = best_of(lambda: solver.fit_subject(cap, assignment), repeat=2)
    t0 = time.perf_counter()
    ik = solver.solve_ik(fit.model, fit.marker_set, cap)
    t_ik = time.perf_counter() - t0
    det = np.array([n not in ik.undetermined for n in model.names])
    err = np.degrees(np.sqrt(np.mean((ik.theta - theta)[:, det] ** 2)))
    print(f"icap fit_subject (glove, {frames} frames, {len(fit.frames)} fitted): {t_fit:.2f} s; {fit.message}")
    print(
        f"icap solve_ik on it: {t_ik:.2f} s = {frames / t_ik:,.0f} frames/s; joint angle RMS error {err:.2f} deg "
        f"over the {int(det.sum())} determined joints; {int(ik.flagged.sum())} frames flagged"
    )
    target("fit_subject_6000_frames_s", t_fit, 10.0, smaller_is_better=True)


def main():
    pin_one_core()
    throughput()
    subject_fit()


if __name__ == "__main__":
    main()
