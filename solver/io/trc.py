"""TRC marker files (OpenSim, Motion Analysis Cortex/EVaRT), tab separated.

Layout::

    PathFileType  4  (X/Y/Z)  <file name>
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    100.0     100.0       250        12          mm     100.0         1                   250
    Frame#  Time  <marker 1>  (two empty cells)  <marker 2> ...
                  X1  Y1  Z1  X2  Y2  Z2 ...
    (an optional blank line)
    1       0.000  x  y  z  ...

Units from the ``Units`` field (mm, cm, m; ``units=`` overrides), rate from ``DataRate``, times from
the Time column.  Empty or NaN cells are missing samples (NaN); (0, 0, 0) gaps too, with an issue.
A NumFrames or NumMarkers that disagrees with the data is listed in ``Capture.issues``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..capture import Capture
from ..errors import IcapError
from .checks import (
    check_rate,
    check_times,
    ends_whole,
    flag_missing_markers,
    length_scale,
    parse_numbers,
    read_text,
    zero_gaps,
)

__all__ = ["looks_like_trc", "read_trc", "write_trc"]


def looks_like_trc(text):
    """True when the first line starts with ``PathFileType``."""
    return text.lstrip("\ufeff").startswith("PathFileType")


def _header(path, lines):
    if len(lines) < 5:
        raise IcapError(
            f"{path}: a TRC file needs 5 header lines (PathFileType, field names, values, marker "
            f"names, X1 Y1 Z1 ...); it has {len(lines)} lines"
        )
    keys = [k.strip() for k in lines[1].split("\t")]
    vals = [v.strip() for v in lines[2].split("\t")]
    if "DataRate" not in keys:
        raise IcapError(f"{path}: line 2: no DataRate field in the TRC header")
    return dict(zip(keys, vals))


def _is_count(text, n):
    try:
        return int(float(text)) == n
    except ValueError:
        return False


def read_trc(path, *, units=None):
    """Read a TRC file into a :class:`Capture` (markers (T, m, 3) in metres, NaN where missing)."""
    path = Path(path)
    issues = []
    text = read_text(path, issues)
    lines = text.splitlines()
    head = _header(path, lines)
    rate = check_rate(path, head.get("DataRate"), "line 3 (DataRate)")
    unit = units or head.get("Units", "")
    scale = length_scale(path, unit, "line 3 (Units)" if not units else "units")
    cells = lines[3].split("\t")
    if len(cells) < 2 or cells[0].strip() != "Frame#" or cells[1].strip() != "Time":
        raise IcapError(f"{path}: line 4 must start with 'Frame#' and 'Time'")
    comps = lines[4].split("\t")
    x_cols = [j for j, c in enumerate(comps) if c.strip().upper().startswith("X") and j >= 2]
    names = [cells[j].strip() if j < len(cells) else "" for j in x_cols]
    if not names or not all(names):
        raise IcapError(f"{path}: line 4 must name a marker above each X column of line 5 (X1, X2, ...)")
    first = 6
    rows = [ln.split("\t") for ln in lines[5:]]
    while rows and not any(c.strip() for c in rows[0]):
        rows.pop(0)
        first += 1
    while rows and not any(c.strip() for c in rows[-1]):
        rows.pop()
    if not rows:
        raise IcapError(f"{path}: the TRC file has no data lines")
    ncol = max(x_cols) + 3
    stated = head.get("NumFrames")
    whole = len(rows[-1]) < ncol and (len(rows[-1]) - 2) % 3 == 0 and ends_whole(text)
    if whole and stated and _is_count(stated, len(rows)):
        rows[-1] = rows[-1] + [""] * (ncol - len(rows[-1]))  # whole markers left out: a writer's trailing gaps
    data = parse_numbers(path, rows, ncol, first, issues)
    for key, n in (("NumFrames", len(data)), ("NumMarkers", len(names))):
        if head.get(key) and int(float(head[key])) != n:
            issues.append(f"{path}: {key} says {head[key]} but the file holds {n}; {n} are read")
    times = check_times(path, data[:, 1], first)
    cols = np.array(x_cols)[:, None] + np.arange(3)
    xyz = zero_gaps(path, data[:, cols] * scale, issues)
    cap = Capture(
        times=times,
        rate=rate,
        marker_names=names,
        markers=xyz,
        source=str(path),
        issues=issues,
        meta={"kind": "trc", "point_units": unit, "header": head},
    )
    return flag_missing_markers(cap)


def write_trc(path, capture, *, units="mm"):
    """Write markers as an OpenSim TRC file; NaN written as empty cells."""
    path = Path(path)
    s = 1.0 / length_scale(path, units, "units")
    names, T = list(capture.marker_names), len(capture.times)
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{capture.rate!r}\t{capture.rate!r}\t{T}\t{len(names)}\t{units}\t{capture.rate!r}\t1\t{T}",
        "\t".join(["Frame#", "Time"] + [c for n in names for c in (n, "", "")]),
        "\t".join(["", ""] + [f"{a}{j + 1}" for j in range(len(names)) for a in "XYZ"]),
        "",
    ]
    flat = capture.markers.reshape(T, -1) * s
    for i, (t, row) in enumerate(zip(capture.times, flat)):
        lines.append(
            "\t".join([str(i + 1), repr(float(t))] + ["" if not np.isfinite(v) else repr(float(v)) for v in row])
        )
    path.write_text("\n".join(lines) + "\n")
