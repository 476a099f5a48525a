"""Compliance estimation speed: a 60 s capture at 500 Hz of the default hand with five fingertip
tracks (a tap every 2 s on each finger, staggered), estimated on one core.

    .venv/bin/python benchmarks/estimation.py

Peer: the same estimation (onsets, noise, torques, events) with the window fit done per joint by
numpy.linalg.lstsq (the textbook ordinary regression) instead of the vectorised errors-in-variables
fit over the Frisch–Waugh–Lovell projection.  Target: under 1 s.
"""

from __future__ import annotations

import numpy as np

import solver
import solver.window_fit as comp

import _common  # noqa: F401  (first: one BLAS thread)
from _common import best_time, pin_one_core, report

RATE, SECONDS = 500.0, 60.0


def capture(hand, rng):
    T = int(RATE * SECONDS)
    t = np.arange(T) / RATE
    lo, hi = hand.limits.T
    theta_r = (lo + hi) / 2 + 0.1 * (hi - lo) * np.sin(2 * np.pi * rng.uniform(0.2, 0.6, hand.n) * t[:, None])
    C = rng.uniform(0.5, 5.0, hand.n)
    tips = solver.fingertips(hand)
    frames = solver.forward_kinematics(hand, theta_r)
    tracks, tau = [], np.zeros((T, hand.n))
    for k, (l, p) in enumerate(tips):
        r = solver.transform_points(frames[:, l], p)
        phase = (t + 0.4 * k) % 2.0
        on = phase < 0.6
        f = np.zeros((T, 3))
        f[:, 2] = np.where(on, 1.5 * np.sin(np.pi * phase / 0.6), 0.0)
        J = solver.point_jacobians(hand, theta_r, [l], r[:, None])[:, 0]
        tau += np.einsum("tin,ti->tn", J, f)
        f += rng.normal(scale=5e-3, size=f.shape)
        tracks.append(solver.ContactTrack(l, np.where(on[:, None], r, np.nan), f, name=f"tip{k}"))
    theta = theta_r + C * tau + rng.normal(scale=1e-3, size=theta_r.shape)
    return t, theta, tracks


def lstsq_window_fit(theta, tau, variance, onset, pre, post, degree, angle_noise=None):
    a, b = max(onset - pre, 0), min(onset + post, len(theta))
    V = np.vander((np.arange(a, b) - onset) / max(post, 1), degree + 1)
    n = theta.shape[1]
    C, se = np.full(n, np.nan), np.full(n, np.nan)
    for j in range(n):
        X = np.column_stack([V, tau[a:b, j]])
        coef, res, rank, _ = np.linalg.lstsq(X, theta[a:b, j], rcond=None)
        if rank == X.shape[1]:
            r = theta[a:b, j] - X @ coef
            C[j] = coef[-1]
            se[j] = np.sqrt(np.linalg.inv(X.T @ X)[-1, -1] * (r @ r) / max(len(r) - X.shape[1], 1))
    return comp.summarize_fit(C, se, tau, variance, a, b, max(b - a - degree - 2, 1), "lstsq")


def main():
    pin_one_core()
    hand = solver.default_hand()
    t, theta, tracks = capture(hand, np.random.default_rng(0))
    run = lambda: solver.estimate_interaction(hand, t, theta, tracks)  # noqa: E731
    traj = run()
    valid = sum(int(e.valid.sum()) for e in traj.events)
    ours = best_time(run, repeat=3)
    print(f"{len(t)} frames, {len(tracks)} tracks: {len(traj.events)} contact events, {valid} valid joint estimates")
    peer = best_time(lambda: solver.estimate_interaction(hand, t, theta, tracks, method=lstsq_window_fit), repeat=3)
    report("estimation time", ours, "per-joint lstsq", peer)
    print(f"target < 1 s: {'met' if ours < 1.0 else 'NOT met'} ({ours:.3f} s)")
    print(
        f"TARGET name=estimation_60s_5_tracks_seconds value={ours:.4g} target=<1 met={'true' if ours < 1 else 'false'}"
    )


if __name__ == "__main__":
    main()
