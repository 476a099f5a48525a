"""Robustness survey of the synthesis: the default hand closing on the bunny from random palm placements.

    .venv/bin/python benchmarks/grasps.py [TRIALS [RESPONSE_TIME_S]]     (default 30 trials, τ_r = 0.02 s)

τ_r = 0.02 s, a finger's relaxation time, is not the library's default (0, the capture's own
quasi-static model; see solver.limits): a survey of props the capture never had is where it belongs.

Each trial puts the palm centre 1.5 cm off a random point of the bunny (12 cm long, subdivided to
>= 100 000 triangles), palm facing it, with a random roll; every finger's flexion then ramps to 0.8
of its limit over 0.24 s and holds (compliance 0.3 rad/(N·m) in the fingers, 0.02 at the wrist).
These references drive fingers well into the object, so forces reach tens to hundreds of newtons and
fingers snap from one equilibrium to another: the survey reports, per trial that touched, the most
active contacts, the deepest penetration after the first frame, failed frames, the largest force and
the largest per-frame joint jump (max over joints of |θ(k) − θ(k−1)|, SynthesisResult.joint_step);
the targets: every trial within 0.1 mm, no joint jump > 10° per frame, 0 failed frames.  The
reference's own largest jump is 0.8 θ_max / 120 frames (< 0.75°/frame).
"""

from __future__ import annotations

import _common  # noqa: F401  (first: one BLAS thread)

# isort: split

import sys
import time

import numpy as np

import solver
from solver.kinematics import Pose
from solver.spatial import make_transform, matrix_from_quaternion, rotation_about_axis, transform_points

from _common import pin_one_core, target
from synthesis import bunny_mesh


def palm_placement(hand, query, rng):
    """A root pose with the palm centre 1.5 cm off a random surface point, palm facing it (None if
    some proxy would start within 1 mm of the mesh)."""
    q = rng.normal(size=4)
    R = matrix_from_quaternion(q / np.linalg.norm(q))
    palm = np.array([s.link == 1 for s in hand.proxies])
    i = rng.integers(len(query.faces))
    point, normal = query.centroids[i], query.face_normals[i]
    palm_normal = -R[:, 2]  # the palm faces −z of the root frame
    axis = np.cross(palm_normal, -normal)
    s, c = np.linalg.norm(axis), palm_normal @ -normal
    R = (rotation_about_axis(axis / s, np.arctan2(s, c)) if s > 1e-9 else np.eye(3)) @ R
    centers = transform_points(
        Pose(hand, np.zeros(hand.n), make_transform(R)).frames[hand.proxy_links], hand.proxy_centers
    )
    root = make_transform(R, point + normal * 0.027 - centers[palm].mean(axis=0))
    centers = transform_points(Pose(hand, np.zeros(hand.n), root).frames[hand.proxy_links], hand.proxy_centers)
    _, _, d = query.nearest(centers, 1.0)
    return root if (d - hand.proxy_radii).min() >= 0.001 else None


def main():
    pin_one_core()
    trials = int(sys.argv[1]) if len(sys.argv) > 1 else 30
    response_time = float(sys.argv[2]) if len(sys.argv) > 2 else 0.02
    hand = solver.default_hand()
    body = solver.Body(*bunny_mesh(), name="bunny")
    T = 200
    t = np.arange(T) / 500.0
    flex = np.array([n.endswith(".flex") and not n.startswith("palm") for n in hand.names]) * hand.limits[:, 1]
    theta_r = np.outer(0.8 * np.clip(t / 0.24, 0, 1), flex)
    C = np.tile(np.where([n.startswith("palm") for n in hand.names], 0.02, 0.3), (T, 1))
    rng = np.random.default_rng(0)
    rows = []
    for trial in range(trials):
        root = palm_placement(hand, body.query, rng)
        if root is None:
            continue
        traj = solver.InteractionTrajectory(
            times=t, theta_r=theta_r, compliance=C, root=np.broadcast_to(root, (T, 4, 4))
        )
        t0 = time.perf_counter()
        res = solver.synthesize(hand, traj, solver.Scene([body]), response_time=response_time)
        rate = res.steps / (time.perf_counter() - t0)
        forces = [np.linalg.norm(c["force"], axis=1) for c in res.contacts]
        active = max(int((x > 0).sum()) for x in forces)
        if not active:
            continue
        jump = np.degrees(res.joint_step.max())
        rows.append((res.penetration[1:].max(), len(res.failed_frames), jump))
        print(
            f"trial {trial:2d}: up to {active:2d} active contacts, "
            f"max penetration {res.penetration[1:].max() * 1e3:7.3f} mm, "
            f"{len(res.failed_frames):3d} failed frames, {res.corrections:3d} corrected steps, largest force "
            f"{max(x.max(initial=0) for x in forces):8.1f} N, largest joint jump {jump:5.2f}°/frame, "
            f"{rate:4.0f} steps/s",
            flush=True,
        )
    pen = np.array([r[0] for r in rows])
    jumps = np.array([r[2] for r in rows])
    failed = sum(r[1] for r in rows)
    print(
        f"{len(rows)} trials with contact (response time {response_time * 1e3:g} ms): {np.sum(pen <= 1e-4)} with "
        f"penetration <= 0.1 mm, {np.sum(pen > 1e-3)} beyond 1 mm (deepest {pen.max() * 1e3:.3f} mm); "
        f"{sum(r[1] > 0 for r in rows)} with failed frames ({failed} failed frames); largest joint jump "
        f"{jumps.max():.2f}°/frame"
    )
    target("grasps_within_0.1mm", f"{np.sum(pen <= 1e-4)}/{len(rows)}", "all", np.sum(pen <= 1e-4) == len(rows))
    target("grasps_failed_frames", failed, "0", failed == 0)
    target("grasps_largest_joint_jump_deg", f"{jumps.max():.2f}", "<=10", jumps.max() <= 10)


if __name__ == "__main__":
    main()
