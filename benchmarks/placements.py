"""Survey of starts inside: the shipped sample against props placed through its start pose at random.

    .venv/bin/python benchmarks/placements.py [SEEDS [FRAMES]]     (default 100 seeds, 160 frames)

Each seed is a prop of :func:`solver.placements.random_placement` (a box, an ellipsoid or a cylinder,
randomly rotated, 2 cm into a random group of the hand's proxies along a random direction), resimulated
with the library's defaults over the sample's first FRAMES frames.  Judged independently of the
synthesis' report, with trimesh's signed distance of every proxy sphere against the placed mesh: the
frame from which every proxy is out (<= 0.5 mm), joints beyond their limits, the largest per-frame
joint step after that frame; and what the report says (resolved, escape, no way out).  The targets of
issue 16 for props it names: out by frame 25, no joint beyond its limits (0.5°), no step above 10°
a frame after frame 25.  A placement the report says has no way out within the limits (a palm that
only the captured root could carry out) is counted apart.
"""

from __future__ import annotations

import _common  # noqa: F401  (first: one BLAS thread)

# isort: split

import re
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

import solver
from solver.kinematics import Pose
from solver.placements import random_placement
from solver.setup import load_take
from solver.spatial import transform_points

from _common import pin_one_core, target

SAMPLE = Path(__file__).resolve().parents[1] / "icap_addon" / "data" / "sample_stroke.c3d"
OUT_DEPTH = 5e-4  # m: a proxy at most this deep counts as out
BY_FRAME = 25


def depths(hand, theta, root, world):
    """(P,) how deep each proxy sphere is inside the mesh ``world`` (m, < 0 outside)."""
    c = transform_points(Pose(hand, theta, root).frames[hand.proxy_links], hand.proxy_centers)
    return hand.proxy_radii + trimesh.proximity.signed_distance(world, c)


def main():
    pin_one_core()
    seeds = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    F = int(sys.argv[2]) if len(sys.argv) > 2 else 160
    hand = solver.default_hand()
    take = load_take(SAMPLE, hand)
    sample = solver.estimate_interaction(hand, take.capture.times, take.ik.theta, take.tracks, root=take.ik.root)
    lo, hi = hand.limits.T
    rows = []
    for seed in range(seeds):
        mesh, T_wb = random_placement(hand, sample.theta_r[0], sample.root[0], seed)
        t0 = time.perf_counter()
        res = solver.synthesize(
            hand, sample, solver.Scene([solver.Body(mesh.vertices, mesh.faces, pose=T_wb)]), frame_range=(0, F)
        )
        dt = time.perf_counter() - t0
        world = mesh.copy()
        world.apply_transform(T_wb)
        deep = np.array([depths(hand, res.theta[k], sample.root[k], world).max() for k in range(F)])
        inside = np.flatnonzero(deep > OUT_DEPTH)
        out = int(inside.max()) + 1 if len(inside) else 0
        beyond = float(np.degrees(np.maximum(res.theta - hi, lo - res.theta).max()))
        steps = np.degrees(np.abs(np.diff(np.vstack([sample.theta_r[0], res.theta]), axis=0)).max(axis=1))
        after = float(steps[max(out, BY_FRAME) :].max(initial=0.0))
        pinned = any("no way out within the limits of palm" in s for s in res.issues)
        escape = re.search(r"escape in frames (\d+-\d+)", res.message)
        rows.append((out, beyond, after, pinned, len(res.failed_frames)))
        print(
            f"seed {seed:3d}: out from frame {out if out < F else 'never':>5}, deepest at the end "
            f"{deep[-1] * 1e3:6.2f} mm, beyond limits {beyond:5.2f}°, largest step after it {after:5.2f}°/frame, "
            f"{len(res.failed_frames)} failed frames, escape {escape.group(1) if escape else '-':>7}, "
            f"{'palm has no way out, ' if pinned else ''}{dt:5.1f} s",
            flush=True,
        )
    out = np.array([r[0] for r in rows])
    pinned = np.array([r[3] for r in rows])
    by = int(np.sum(out <= BY_FRAME))
    ever = int(np.sum(out < F))
    beyond = max(r[1] for r in rows)
    after = max(r[2] for r in rows)
    failed = sum(r[4] for r in rows)
    print(
        f"{seeds} placements, {F} frames: out by frame {BY_FRAME}: {by}; out by the end: {ever}; never out: "
        f"{seeds - ever} ({int(np.sum(pinned & (out >= F)))} of them a palm the report says has no way out); "
        f"worst beyond limits {beyond:.2f}°; largest step after out {after:.2f}°/frame; {failed} failed frames"
    )
    target("placements_out_by_frame_25", f"{by}/{seeds}", "all", by == seeds)
    target(
        "placements_out_or_reported_pinned",
        f"{int(np.sum((out < F) | pinned))}/{seeds}",
        "all",
        np.all((out < F) | pinned),
    )
    target("placements_beyond_limits_deg", f"{beyond:.2f}", "<=0.5", beyond <= 0.5)
    target("placements_step_after_out_deg", f"{after:.2f}", "<=10", after <= 10)


if __name__ == "__main__":
    main()
