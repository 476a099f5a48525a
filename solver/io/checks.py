"""Data checks shared by the readers: problems are listed in ``Capture.issues``, naming file and channel."""
from __future__ import annotations

import numpy as np

__all__ = ["flag_flat_channels", "flag_missing_markers", "longest_flat_run"]


def longest_flat_run(x):
    """Length of the longest run of identical consecutive samples and the value it holds."""
    x = np.asarray(x)
    if len(x) < 2:
        return len(x), (x[0] if len(x) else np.nan)
    change = np.flatnonzero(np.diff(x) != 0)
    edges = np.concatenate([[-1], change, [len(x) - 1]])
    runs = np.diff(edges)
    j = int(np.argmax(runs))
    return int(runs[j]), x[edges[j] + 1]


def flag_flat_channels(capture, min_seconds=0.05):
    """Flag analog channels that sit at one value (saturated or disconnected) for ``min_seconds`` or more
    while the channel varies elsewhere; adds a line per channel to ``capture.issues``."""
    if not len(capture.analog):
        return capture
    min_run = max(5, int(min_seconds * capture.analog_rate))
    for j, name in enumerate(capture.analog_names):
        x = capture.analog[:, j]
        run, value = longest_flat_run(x)
        if run >= min_run and np.ptp(x) > 0:
            kind = "saturated" if value in (x.max(), x.min()) else "flat-lined"
            capture.issues.append(f"{capture.source}: analog channel {name!r} is {kind} at {value:g} for "
                                  f"{run / capture.analog_rate:.3f} s")
    return capture


def flag_missing_markers(capture):
    """List in ``capture.issues`` a capture whose every marker sample is missing, or the markers that
    are never seen (NaN in every frame); the data stay NaN."""
    if not capture.markers.size:
        return capture
    seen = np.any(np.isfinite(capture.markers[..., 0]), axis=0)
    if not seen.any():
        capture.issues.append(f"{capture.source}: every marker sample is missing or flagged invalid "
                              f"({len(capture.marker_names)} markers, {len(capture.times)} frames)")
    elif not seen.all():
        never = [n for n, s in zip(capture.marker_names, seen) if not s]
        capture.issues.append(f"{capture.source}: {len(never)} markers are missing in every frame "
                              f"({', '.join(never[:6])}{', ...' if len(never) > 6 else ''})")
    return capture
