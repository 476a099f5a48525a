"""The demo on the embedded default: the shipped sample stroke, from capture file to interaction trajectory.

    python3.11 tools/bootstrap.py demo

Reads icap_addon/data/sample_stroke.c3d (an index finger of the default hand stroking a plate:
markers and a six-axis plate sensor at 500 Hz), solves the marker IK, turns the sensor's wrench into
a contact track, estimates the compliance at contact onset and the reference trajectory θr = θ − Cτ,
prints the estimates against the truth the sample was simulated with, and writes
out/sample_stroke.icap.npz.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

import solver
from solver.setup import load_take

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "icap_addon" / "data" / "sample_stroke.c3d"


def main():
    hand = solver.default_hand()
    take = load_take(SAMPLE, hand)
    cap, ik = take.capture, take.ik
    print(f"{SAMPLE.name}: {len(cap.times)} frames at {cap.rate:g} Hz, {len(cap.marker_names)} markers, "
          f"{len(cap.analog_names)} analog channels")
    print(f"IK: {ik.message}")
    for tr in take.tracks:
        located = np.isfinite(tr.points[:, 0])
        print(f"contact track {tr.name!r} on {hand.names[tr.link]}: peak force {np.linalg.norm(tr.forces, axis=1).max():.2f} N, "
              f"located in {located.sum()} frames")
    traj = solver.estimate_interaction(hand, cap.times, ik.theta, take.tracks, root=ik.root)
    truth = np.load(SAMPLE.with_suffix(".truth.npz"))
    for issue in traj.issues:
        print("issue:", issue)
    for e in traj.events:
        true_onset = int(np.argmax(truth["state"] > 0))
        print(f"\ncontact event at frame {e.frame} (t = {cap.times[e.frame]:.3f} s; simulated onset frame "
              f"{true_onset}), released at frame {e.end}")
        print(f"  {'joint':22s} {'estimated':>10s} {'true':>8s} {'error':>7s}  status   (compliance in rad/(N·m))")
        for j in np.flatnonzero(hand.ancestors[take.tracks[e.track].link]):
            est, true = e.estimate[j], truth["compliance"][e.frame, j]
            status = "valid" if e.valid[j] else f"flagged: {e.reason[j]} -> {e.source[j]} {e.compliance[j]:.3g}"
            print(f"  {hand.names[j]:22s} {est:10.3f} {true:8.3f} {100 * (est / true - 1):+6.1f}%  {status}")
    err = np.degrees(np.sqrt(np.mean((traj.theta_r - truth["theta_r"]) ** 2)))
    print(f"\nreference trajectory θr: {err:.3f}° RMS from the true θr over all joints and frames")
    out = ROOT / "out"
    out.mkdir(exist_ok=True)
    traj.save(out / "sample_stroke.icap.npz")
    print(f"wrote {out / 'sample_stroke.icap.npz'}")


if __name__ == "__main__":
    main()
