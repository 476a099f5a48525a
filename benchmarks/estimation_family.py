"""Compliance estimation over the validation family of issue 15 (not a speed benchmark: accuracy).

    .venv/bin/python benchmarks/estimation_family.py [--seeds 20] [--method eiv|ml|ols]

The family (tests/support/pressing.py): one index finger pressing (0.5 s sine bump from 0.35 s),
distal compliance 0.5 / 3 / 10 rad/(N·m) (the finger's proportions elsewhere), peak force 0.05 /
0.5 / 3 N (C·F <= 10), σf 1 / 10 mN, σθ 0.5 / 2 mrad, 200 / 1000 Hz.  Per cell and joint of the
index finger and wrist: the true torque SNR (range / σ_τ over ±150 ms) and angle SNR (range of C τ
over σθ), the information bound (the Cramér–Rao sd of the relative error under the window model,
support.pressing.information_bound), the error's mean, median |.|, p90 |.| over all seeds and over
the unflagged ones, the flag rate and the 90 % interval's coverage; then the issue's targets as
TARGET lines, and the bounds over the cell-joints whose information allows them.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

import _common  # noqa: F401  (first: one BLAS thread)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import solver  # noqa: E402

from support.pressing import INDEX_JOINTS, Press, finger_compliance, onset_bound, run_trial  # noqa: E402

CELLS = [
    c
    for c in itertools.product((0.5, 3.0, 10.0), (0.05, 0.5, 3.0), (1e-3, 1e-2), (5e-4, 2e-3), (200.0, 1000.0))
    if c[0] * c[1] <= 10
]


def survey(hand, seeds, method):
    rows = []
    for Cd, F, sf, st, rate in CELLS:
        press = Press(0.35, 0.5, F)
        trials = [
            run_trial(
                hand,
                [press],
                finger_compliance(hand, Cd),
                INDEX_JOINTS,
                rate=rate,
                sigma_force=sf,
                sigma_theta=st,
                seed=s,
                method=method,
            )[0]
            for s in range(seeds)
        ]
        onset = np.array([t.onset_error[0] if t.onset_error[0] is not None else 10**6 for t in trials])
        for j, name in enumerate(INDEX_JOINTS):
            rows.append(
                dict(
                    cell=(Cd, F, sf, st, rate),
                    joint=name,
                    error=np.array([t.error[j] for t in trials]),
                    flagged=np.array([t.flagged[j] for t in trials]),
                    covered=np.array([t.covered[j] for t in trials]),
                    snr=float(np.median([t.snr[j] for t in trials])),
                    angle_snr=float(np.median([t.angle_snr[j] for t in trials])),
                    bound=float(np.mean([t.bound[j] for t in trials])),
                    oracle=float(np.mean([t.oracle[j] for t in trials])),
                    compliance=float(finger_compliance(hand, Cd)[hand.index(name)]),
                    onset=onset,
                    force_snr=F / sf,
                    onset_bound=onset_bound(press, rate, sf),
                )
            )
    return rows


# The largest spread at which an unbiased, Gaussian estimate can meet the bounds: median |e| = 0.674 sd
# <= 0.10 and p90 |e| = 1.645 sd <= 0.25.  A cell-joint whose information bound (the Cramér–Rao sd of
# the window model, support.pressing.information_bound) is above it cannot meet them with any unbiased
# estimator of that model: "beyond the information".
RESOLVABLE_SD = min(0.10 / 0.674, 0.25 / 1.645)
# Likewise for onsets: within ±3 frames in 95 % of seeds needs an sd <= 3 / 1.96 frames.
RESOLVABLE_ONSET = 3 / 1.96


def meets(mean, med, p90):
    """The issue's bounds on the relative error over the seeds of a cell-joint (arrays broadcast)."""
    return (np.abs(mean) <= 0.03) & (med <= 0.10) & (p90 <= 0.25)


def bounds(e):
    e = e[np.isfinite(e)]
    if len(e) == 0:
        return np.nan, np.nan, np.nan, False
    mean, med, p90 = np.mean(e), np.median(np.abs(e)), np.quantile(np.abs(e), 0.9)
    return mean, med, p90, bool(meets(mean, med, p90))


def oracle_met(sd, seeds, draws=2000):
    """The peer: an unbiased Gaussian estimate whose spread is the information bound ``sd`` (K,) per
    cell-joint, scored on ``seeds`` draws as ours is -> (mean, 5 %, 95 %) of how many of the K meet
    the bounds: what the best estimator of the window model would show by chance at this many seeds."""
    e = np.random.default_rng(0).normal(size=(draws, len(sd), seeds)) * np.asarray(sd)[None, :, None]
    a = np.abs(e)
    n = meets(e.mean(-1), np.median(a, -1), np.quantile(a, 0.9, axis=-1)).sum(axis=1)
    return n.mean(), np.percentile(n, 5), np.percentile(n, 95)


def target(name, value, goal, met):
    print(f"TARGET name={name} value={value:.4g} target={goal} met={'true' if met else 'false'}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--method", default="eiv")
    args = ap.parse_args()
    rows = survey(solver.default_hand(), args.seeds, args.method)
    print(
        f"{'cell (C_dist, F, σf, σθ, rate)':40s} {'joint':20s}  snr  a-snr  bound oracle   mean    med    p90  | "
        f"unflagged: mean    med    p90   n | flag  cover"
    )
    for r in rows:
        m, md, p, _ = bounds(r["error"])
        keep = ~r["flagged"]
        um, umd, up, _ = bounds(r["error"][keep])
        print(
            f"{str(r['cell']):40s} {r['joint']:20s} {r['snr']:5.0f} {r['angle_snr']:5.0f} {r['bound']:6.3f} "
            f"{r['oracle']:6.3f} "
            f"{m:+6.3f} {md:6.3f} {p:6.3f} |            {um:+6.3f} {umd:6.3f} {up:6.3f} {keep.sum():3d} | "
            f"{r['flagged'].mean():4.2f}  {r['covered'].mean():4.2f}"
        )
    strong = [r for r in rows if r["snr"] >= 5]
    weak = [r for r in rows if r["snr"] < 5]
    met_all = sum(bounds(r["error"])[3] for r in strong)
    met_unflagged = sum(bounds(r["error"][~r["flagged"]])[3] or (~r["flagged"]).sum() == 0 for r in strong)
    flagged_weak = sum(r["flagged"].mean() >= 0.9 for r in weak)
    able = [r for r in strong if r["bound"] <= RESOLVABLE_SD]
    beyond = [r for r in strong if r["bound"] > RESOLVABLE_SD]
    met_able = sum(bounds(r["error"])[3] for r in able)
    flagged_beyond = np.mean([r["flagged"].mean() for r in beyond]) if beyond else 1.0
    cover = np.mean([r["covered"].mean() for r in strong if r["angle_snr"] >= 5])
    shown = np.concatenate([np.abs(r["error"][~r["flagged"]]) for r in rows])  # what a user is given as valid
    print(f"\n{len(CELLS)} cells x {len(INDEX_JOINTS)} joints, {args.seeds} seeds, method {args.method}")
    print(
        f"torque SNR >= 5: {len(strong)} cell-joints; bounds over all seeds met in {met_all}, over the unflagged "
        f"seeds in {met_unflagged}"
    )
    print(f"torque SNR < 5: {len(weak)} cell-joints, flagged in >= 90 % of seeds in {flagged_weak}")
    print(
        f"torque SNR >= 5 and information bound sd <= {RESOLVABLE_SD:.3f}: {len(able)} cell-joints, bounds over all "
        f"seeds met in {met_able}; beyond the information: {len(beyond)}, flagged in {100 * flagged_beyond:.0f} % of "
        f"their seeds"
    )
    impossible = [r for r in strong if r["oracle"] > RESOLVABLE_SD]
    in_range = [r for r in impossible if 0.5 <= r["compliance"] <= 10]
    print(
        f"torque SNR >= 5 and beyond even an oracle that knows θr (support.pressing.known_reference_bound, sd > "
        f"{RESOLVABLE_SD:.3f}): {len(impossible)} cell-joints, {len(in_range)} of them with the joint's compliance "
        f"in the issue's 0.5-10 rad/(N·m)"
    )
    for r in impossible:
        print(
            f"  beyond any estimator: {str(r['cell']):36s} {r['joint']:20s} C {r['compliance']:.3g} oracle sd "
            f"{r['oracle']:.3f} (window model {r['bound']:.3f}), flagged in {100 * r['flagged'].mean():.0f} %"
        )
    target("bounds_all_seeds_snr5_fraction", met_all / max(len(strong), 1), 1.0, met_all == len(strong))
    target("bounds_unflagged_snr5_fraction", met_unflagged / max(len(strong), 1), 1.0, met_unflagged == len(strong))
    target("flagged_below_snr5_fraction", flagged_weak / max(len(weak), 1), 1.0, flagged_weak == len(weak))
    target("bounds_within_information_fraction", met_able / max(len(able), 1), 1.0, met_able == len(able))
    peer, lo, hi = oracle_met([r["bound"] for r in able], args.seeds)
    print(
        f"peer: an unbiased estimate at the information bound, {args.seeds} seeds, meets them in {peer:.1f} of "
        f"{len(able)} (5-95 %: {lo:.0f}-{hi:.0f}); ours {met_able}, ratio {met_able / peer:.3f}"
    )
    target("interval_coverage", cover, "0.85-0.95", 0.85 <= cover <= 0.95)
    print(
        f"unflagged estimates over every cell and seed: {len(shown)}; |error| > 25 %: {np.sum(shown > 0.25)} "
        f"({100 * np.mean(shown > 0.25):.1f} %), > 40 %: {np.sum(shown > 0.40)} ({100 * np.mean(shown > 0.40):.1f} %)"
    )
    onsets = [np.abs(r["onset"]) <= 3 for r in rows[:: len(INDEX_JOINTS)]]
    clear = [np.abs(r["onset"]) <= 3 for r in rows[:: len(INDEX_JOINTS)] if r["force_snr"] >= 50]
    target("onsets_within_3_frames", np.mean(np.concatenate(onsets)), ">=0.95", np.mean(np.concatenate(onsets)) >= 0.95)
    target(
        "onsets_within_3_frames_force_snr50",
        np.mean(np.concatenate(clear)),
        ">=0.95",
        np.mean(np.concatenate(clear)) >= 0.95,
    )
    per_cell = rows[:: len(INDEX_JOINTS)]
    able = [np.abs(r["onset"]) <= 3 for r in per_cell if r["onset_bound"] <= RESOLVABLE_ONSET]
    beyond = [
        (r["cell"], r["onset_bound"], np.mean(np.abs(r["onset"]) <= 3))
        for r in per_cell
        if r["onset_bound"] > RESOLVABLE_ONSET
    ]
    for cell, sd, hit in beyond:
        print(f"onsets beyond the information: {cell}: bound sd {sd:.2f} frames, within ±3 frames in {100 * hit:.0f} %")
    within = np.mean(np.concatenate(able)) if able else 1.0
    target("onsets_within_3_frames_within_information", within, ">=0.95", within >= 0.95)


if __name__ == "__main__":
    main()
