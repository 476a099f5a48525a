"""The glove targets of issue 14 on 24 subjects besides the tests' (seeds 100-123; 107 and 115 later
joined the tests, after they had shown defects that are now fixed).

    .venv/bin/python benchmarks/glove_family.py [SUBJECTS [FIRST_SEED [NOISE_MM]]]   (24 from 100, 0.2 mm)

Subject ``seed`` has hand length 0.16 + 0.06 × frac(0.618 × seed) m, everything else from the
generator of tests/support/glove_subjects.py (segments ±10 %, marker places unknown to the fit, 10 %
gaps, 0.2 mm noise or NOISE_MM, two labels swapped for 30 frames, 3000 frames at 100 Hz).
``fit_subject`` and ``solve_ik`` with their defaults; judged against the generator's truth.  Per
subject one row; then the count of subjects meeting each target (joint angles within 3° RMS, the six
determined lengths within 3 %, no frame-to-frame jump above 5° the truth does not have, every swapped
frame flagged), with the mean and spread of each length's error (a bias shows as a mean away from 0).
"""

from __future__ import annotations

import _common  # noqa: F401  (first: one BLAS thread)

# isort: split

import sys
import time

import numpy as np

import solver

from _common import pin_one_core, target
from support.glove_subjects import DETERMINED_LENGTHS, determined, glove_take, jumps, length_errors, swapped_seen


def hand_length(seed):
    return round(0.16 + 0.06 * ((seed * 0.618) % 1), 3)


def judge(seed, noise):
    """One subject's figures: RMS (deg), length errors (6,) (fraction), jump excess (deg), all flagged."""
    cap, model, theta, swapped = glove_take(hand_length(seed), seed, noise=noise)
    t0 = time.perf_counter()
    fit = solver.fit_subject(cap, solver.marker_protocol("glove", cap.marker_names))
    seconds = time.perf_counter() - t0
    ik = solver.solve_ik(fit.model, fit.marker_set, cap)
    det = determined(model, ik)
    rms = float(np.sqrt(np.mean(np.degrees(ik.theta - theta)[:, det] ** 2)))
    rel = np.array(list(length_errors(model, fit).values()))
    excess = float(jumps(ik.theta, theta, det)[1].max())
    wrong = swapped_seen(cap, swapped)
    return rms, rel, excess, bool(ik.flagged[wrong].all()), seconds


def main(count=24, first=100, noise_mm=0.2):
    pin_one_core()
    short = [n.split(".")[0] for n in DETERMINED_LENGTHS]
    print(f"seed  hand m   RMS deg  {'  '.join(f'{s:>13s}' for s in short)}  jump excess  flagged  fit s")
    rows = []
    for seed in range(first, first + count):
        rms, rel, excess, flagged, seconds = judge(seed, noise_mm * 1e-3)
        rows.append((rms, rel, excess, flagged))
        lengths = "  ".join(f"{100 * r:+12.2f}%" for r in rel)
        tail = f"{excess:+10.1f}  {flagged!s:>7}  {seconds:5.1f}"
        print(f"{seed:4d}  {hand_length(seed):.3f}  {rms:8.2f}  {lengths}  {tail}")
    rms, rel, excess, flagged = (np.array(c) for c in zip(*rows))
    print("length error over the subjects, mean ± sd (%):")
    for name, col in zip(short, rel.T):
        worst = col[np.argmax(np.abs(col))]
        print(f"  {name:16s} {100 * col.mean():+.2f} ± {100 * col.std():.2f}   worst {100 * worst:+.2f}")
    n = len(rows)
    target("glove_family_rms_within_3deg", f"{int(np.sum(rms < 3.0))}/{n}", f"{n}/{n}", bool(np.all(rms < 3.0)))
    ok = np.all(np.abs(rel) < 0.03, axis=1)
    target("glove_family_lengths_within_3pct", f"{int(ok.sum())}/{n}", f"{n}/{n}", bool(ok.all()))
    calm = excess <= 0
    target("glove_family_no_jump_beyond_truth", f"{int(calm.sum())}/{n}", f"{n}/{n}", bool(calm.all()))
    target("glove_family_swap_flagged", f"{int(flagged.sum())}/{n}", f"{n}/{n}", bool(flagged.all()))


if __name__ == "__main__":
    main(*map(int, sys.argv[1:3]), *map(float, sys.argv[3:4]))
