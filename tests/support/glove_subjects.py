"""Synthetic glove subjects with their truth (issue 14): hand lengths 0.16-0.22 m with every segment
length varied by up to ±10 %, glove markers a few mm off their nominal places on the bones, 10 % gaps,
0.2 mm noise, two markers' labels swapped for 30 frames; smooth random finger motion (sums of sines
inside the limits) at 100 Hz.  Used by tests/test_subject.py and benchmarks/ik.py."""

import numpy as np

import solver
from solver.capture import Capture
from solver.kinematics import HandModel
from solver.markerset import MarkerSet, marker_positions
from solver.spatial import twist_exp

RATE, FRAMES, SWAP_AT, SWAP = 100.0, 3000, 1200, ("index_middle", "middle_middle")
# the lengths a glove determines: thumb metacarpal and proximal phalanx, the fingers' proximal phalanges
DETERMINED_LENGTHS = (
    "thumb_proximal.flex",
    "thumb_distal.flex",
    "index_middle.flex",
    "middle_middle.flex",
    "ring_middle.flex",
    "little_middle.flex",
)


def subject(hand_length, rng):
    """default_hand(hand_length) with every joint-to-joint distance scaled by U(0.9, 1.1)."""
    base = solver.default_hand(hand_length)
    off = base.offsets.copy()
    ln = np.linalg.norm(off[:, :3, 3], axis=1)
    vary = (base.parents >= 0) & (ln > 1e-9)
    off[:, :3, 3] *= np.where(vary, rng.uniform(0.9, 1.1, base.n), 1.0)[:, None]
    return HandModel(base.names, base.parents, off, base.axes, proxies=base.proxies, limits=base.limits)


def glove_markers(model, rng):
    """The glove: three on the back of the hand, proximal + middle phalanx of each finger, proximal +
    distal phalanx of the thumb; each at mid-bone on the dorsal midline, then moved by up to 3 mm along
    the bone, 2 mm sideways and 1-3 mm above the skin."""
    size = model.offsets[model.index("index_proximal.abd"), 0, 3] / 0.0713
    names, links, offs = [], [], []
    palm = model.index("palm.dev")
    for n, p in (
        ("hand_radial", (0.065, 0.022, 0.018)),
        ("hand_ulnar", (0.06, -0.028, 0.016)),
        ("hand_proximal", (0.02, 0.0, 0.02)),
    ):
        names.append(n)
        links.append(palm)
        offs.append(np.array(p) * size + rng.uniform(-0.003, 0.003, 3))
    for f in ("thumb", "index", "middle", "ring", "little"):
        for seg in ("proximal", "distal") if f == "thumb" else ("proximal", "middle"):
            link = model.index(f"{f}_{seg}.flex")
            kids, on = model.children(link), model.proxy_links == link
            length = (
                np.linalg.norm(model.offsets[kids[0], :3, 3])
                if kids
                else np.max(model.proxy_centers[on, 0] + model.proxy_radii[on])
            )
            names.append(f"{f}_{seg}")
            links.append(link)
            offs.append(
                np.array([0.55 * length, 0.0, model.proxy_radii[on].mean()])
                + rng.uniform([-0.003, -0.002, 0.001], [0.003, 0.002, 0.003])
            )
    return MarkerSet(names, links, np.array(offs))


def motion(model, rng, frames=FRAMES):
    """θ(t): mid-range plus 0.4 × range × (a sum of three sines of 0.1-0.8 Hz) / 3, inside the limits;
    the hand turns and drifts."""
    t = np.arange(frames) / RATE
    lo, hi = model.limits.T
    s = (
        sum(
            np.sin(2 * np.pi * rng.uniform(0.1, 0.8, model.n) * t[:, None] + rng.uniform(0, 2 * np.pi, model.n))
            for _ in range(3)
        )
        / 3
    )
    root = twist_exp(
        np.stack(
            [
                0.4 * np.sin(0.3 * t),
                0.3 * np.cos(0.2 * t),
                0.2 * np.sin(0.1 * t),
                0.1 * np.sin(0.5 * t),
                0.05 * np.cos(0.3 * t),
                0.8 + 0.02 * np.cos(t),
            ],
            1,
        )
    )
    return t, (lo + hi) / 2 + 0.4 * (hi - lo) * s, root


def glove_take(hand_length, seed, swap=SWAP, frames=FRAMES, noise=2e-4):
    """(capture, true model, true θ (T, n), swapped frames) of a synthetic glove subject."""
    rng = np.random.default_rng(seed)
    model = subject(hand_length, rng)
    ms = glove_markers(model, rng)
    t, theta, root = motion(model, rng, frames)
    x = marker_positions(model, ms, theta, root) + rng.normal(scale=noise, size=(frames, len(ms.names), 3))
    x[rng.random(x.shape[:2]) < 0.10] = np.nan
    swapped = np.arange(SWAP_AT, SWAP_AT + 30)
    if swap:
        a, b = ms.names.index(swap[0]), ms.names.index(swap[1])
        x[swapped, a], x[swapped, b] = x[swapped, b].copy(), x[swapped, a].copy()
    cap = Capture(times=t, rate=RATE, marker_names=ms.names, markers=x, source=f"glove{seed}")
    return cap, model, theta, swapped


# The judging of issue 14's glove targets against the truth (tests/test_subject.py, benchmarks/glove_family.py).


def determined(model, ik):
    """(n,) bool: the joints the IK does not report as undetermined."""
    return np.array([name not in ik.undetermined for name in model.names])


def length_errors(model, fit):
    """{length joint name: fitted / true − 1} over DETERMINED_LENGTHS."""
    return {n: fit.lengths[n] / np.linalg.norm(model.offsets[model.index(n), :3, 3]) - 1 for n in DETERMINED_LENGTHS}


def jumps(theta, true, det):
    """Frame-to-frame steps (T − 1, d) of the determined joints ``det`` (deg), estimated and their excess
    over max(the truth's step, 5°)."""
    est = np.degrees(np.abs(np.diff(theta[:, det], axis=0)))
    return est, est - np.maximum(np.degrees(np.abs(np.diff(true[:, det], axis=0))), 5.0)


def swapped_seen(cap, swapped):
    """The frames of the swap in which a swapped label carries a position."""
    cols = [cap.marker_names.index(n) for n in SWAP]
    return swapped[np.isfinite(cap.markers[swapped][:, cols, 0]).any(axis=1)]
