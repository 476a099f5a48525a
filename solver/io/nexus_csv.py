"""Vicon Nexus CSV exports: blocks of ``Devices``, ``Trajectories``, ``Model Outputs`` (and others).

Each block::

    Trajectories                      <- block name
    100                               <- its rate (Hz)
    ,,Sub:LASI,,,Sub:RASI,,,          <- names, each over its components
    Frame,Sub Frame,X,Y,Z,X,Y,Z       <- components
    ,,mm,mm,mm,mm,mm,mm               <- units
    1,0,12.5,...                      <- data; an empty cell is a missing sample
    (a blank line ends the block)

Trajectories become markers (X, Y, Z in the stated unit, to metres); Model Outputs become
``Capture.model_outputs`` (their own units); Devices become analog channels named
``<device> - <component>`` at the block's rate, one line per analog sample (``Sub Frame`` counts
samples within a frame).  Frame f (1-based) is at time (f - 1) / rate, for markers and devices alike.
Other blocks (Segments, Joints) are skipped with an issue.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from ..capture import Capture, ModelOutput
from ..errors import IcapError
from .checks import (
    check_rate,
    flag_flat_channels,
    flag_missing_markers,
    length_scale,
    parse_numbers,
    read_text,
    zero_gaps,
)

__all__ = ["BLOCKS", "looks_like_nexus", "read_nexus_csv", "write_nexus_csv"]

BLOCKS = ("Trajectories", "Devices", "Model Outputs", "Segments", "Joints")


def looks_like_nexus(text):
    """True when the first non-blank line is a Nexus block name."""
    for line in text.lstrip("\ufeff").splitlines():
        if line.strip(", \t"):
            return line.strip(", \t") in BLOCKS
    return False


def _blocks(path, text):
    """[(name, first line number, rows)] where rows are the csv cells of the block's lines."""
    rows = list(csv.reader(io.StringIO(text)))
    out, i = [], 0
    while i < len(rows):
        if not any(c.strip() for c in rows[i]):
            i += 1
            continue
        name = rows[i][0].strip()
        if name not in BLOCKS and out and not out[-1][2]:
            raise IcapError(f"{path}: line {out[-1][1] + 1}: the {out[-1][0]} block's rate line is empty")
        if name not in BLOCKS:
            raise IcapError(f"{path}: line {i + 1}: {name!r} is not a Nexus block name ({', '.join(BLOCKS)})")
        j = i + 1
        while j < len(rows) and any(c.strip() for c in rows[j]):
            j += 1
        out.append((name, i + 1, rows[i + 1 : j]))
        i = j
    return out


def _parse_block(path, name, line, rows, issues):
    """(rate, [(label, [component column])], components, units, data (n, ncol)) of one block; empty
    columns after the last named component (a spreadsheet's re-save adds them) are not columns."""
    if len(rows) < 4:
        raise IcapError(f"{path}: line {line}: the {name} block needs rate, names, components and units lines")
    rate = check_rate(path, rows[0][0] if rows[0] else "", f"line {line + 1} ({name} rate)")
    names_row, comps, units = rows[1], [c.strip() for c in rows[2]], rows[3]
    while comps and not any(len(r) >= len(comps) and r[len(comps) - 1].strip() for r in rows[1:]):
        comps.pop()  # a column empty in every line (names, components, units, data): not a column
    if comps[:2] != ["Frame", "Sub Frame"]:
        raise IcapError(f"{path}: line {line + 3}: the {name} components must start with 'Frame,Sub Frame'")
    groups, current = [], None
    for j in range(2, len(comps)):
        label = names_row[j].strip() if j < len(names_row) else ""
        if label:
            current = (label, [])
            groups.append(current)
        if current is None:
            raise IcapError(f"{path}: line {line + 2}: column {j + 1} of {name} has no name above it")
        current[1].append(j)
    units = [u.strip() for u in units] + [""] * len(comps)
    data = parse_numbers(path, rows[4:], len(comps), line + 5, issues)
    return rate, groups, comps, units[: len(comps)], data


def read_nexus_csv(path):
    """Read a Nexus CSV export into a :class:`Capture` (markers in metres, devices as analog channels)."""
    path = Path(path)
    parts = {"issues": []}
    text = read_text(path, parts["issues"])
    for name, line, rows in _blocks(path, text):
        if name in ("Segments", "Joints"):
            parts["issues"].append(f"{path}: line {line}: the {name} block is not read")
            continue
        if name in parts:
            raise IcapError(f"{path}: line {line}: a second {name} block")
        parts[name] = _parse_block(path, name, line, rows, parts["issues"])
    if "Trajectories" not in parts and "Devices" not in parts:
        raise IcapError(f"{path}: a Nexus CSV with neither a Trajectories nor a Devices block")
    return _capture(path, parts)


def _markers(path, block, issues):
    rate, groups, comps, units, data = block
    derived = set()
    for i, (label, cols) in enumerate(groups):
        xyz = [c for c in cols if comps[c] in ("X", "Y", "Z")]
        rest = [comps[c] for c in cols if c not in xyz]
        if [comps[c] for c in xyz] != ["X", "Y", "Z"] or not all(r.rstrip("'") in ("X", "Y", "Z") for r in rest):
            raise IcapError(f"{path}: trajectory {label!r} has components {[comps[c] for c in cols]}, expected X, Y, Z")
        derived.update(rest)
        groups[i] = (label, xyz)
    if derived:
        issues.append(f"{path}: the trajectories' derivatives ({', '.join(sorted(derived))}) are not read")
    scale = np.array(
        [length_scale(path, units[c] or "mm", f"units of {label}") for label, cols in groups for c in cols]
    )
    cols = [c for _, cs in groups for c in cs]
    xyz = zero_gaps(path, (data[:, cols] * scale).reshape(len(data), len(groups), 3), issues)
    frames = data[:, 0]
    return rate, frames, [g[0] for g in groups], xyz


def _capture(path, parts):
    issues = parts["issues"]
    meta = {"kind": "nexus_csv"}
    kw = {}
    if "Trajectories" in parts:
        rate, frames, names, xyz = _markers(path, parts["Trajectories"], issues)
        kw.update(rate=rate, times=(frames - 1) / rate, marker_names=names, markers=xyz)
        if "Model Outputs" in parts:
            kw["model_outputs"] = _model_outputs(parts["Model Outputs"])
    if "Devices" in parts:
        d_rate, groups, comps, units, data = parts["Devices"]
        cols = [c for _, cs in groups for c in cs]
        per = int(np.nanmax(data[:, 1])) + 1
        rate = kw.get("rate", d_rate / per)
        kw.update(
            analog_names=[f"{label} - {comps[c]}" if comps[c] else label for label, cs in groups for c in cs],
            analog=data[:, cols],
            analog_rate=d_rate,
            analog_units=[units[c] for c in cols],
            analog_start=(data[0, 0] - 1) / rate + data[0, 1] / d_rate,
        )
        if "times" not in kw:
            kw.update(rate=rate, times=(data[::per, 0] - 1) / rate)
    cap = Capture(source=str(path), issues=issues, meta=meta, **kw)
    return flag_flat_channels(flag_missing_markers(cap))


def _model_outputs(block):
    _rate, groups, _comps, units, data = block
    return {
        label: ModelOutput(data[:, cols[:3]] if len(cols) >= 3 else data[:, cols], "", units[cols[0]])
        for label, cols in groups
    }


def write_nexus_csv(path, capture, *, units="mm"):
    """Write a Trajectories block (and a Devices block when the capture has analog channels, its rate an
    integer multiple of the frame rate) in Nexus's CSV layout; NaN as empty cells."""
    path = Path(path)
    s = 1.0 / length_scale(path, units, "units")
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    T, k = len(capture.times), len(capture.analog_names)
    if k:
        per = round(capture.analog_rate / capture.rate)
        split = [n.rsplit(" - ", 1) if " - " in n else (n, "") for n in capture.analog_names]
        w.writerows(
            [
                ["Devices"],
                [repr(capture.analog_rate)],
                ["", ""] + [a for a, _ in split],
                ["Frame", "Sub Frame"] + [b for _, b in split],
                ["", ""] + list(capture.analog_units),
            ]
        )
        for i, row in enumerate(capture.analog):
            w.writerow([i // per + 1, i % per] + [_cell(v) for v in row])
        w.writerow([])
    names = list(capture.marker_names)
    w.writerows(
        [
            ["Trajectories"],
            [repr(capture.rate)],
            ["", ""] + [c for n in names for c in (n, "", "")],
            ["Frame", "Sub Frame"] + ["X", "Y", "Z"] * len(names),
            ["", ""] + [units] * (3 * len(names)),
        ]
    )
    for i, row in enumerate(capture.markers.reshape(T, -1) * s):
        w.writerow([i + 1, 0] + [_cell(v) for v in row])
    path.write_text(out.getvalue())


def _cell(v):
    return "" if not np.isfinite(v) else repr(float(v))
