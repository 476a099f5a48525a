"""Qualisys Track Manager (QTM) TSV exports: 3D markers, 6DOF bodies, analog and force data.

Each export begins with ``KEY<TAB>value...`` lines, then (QTM 2.x and later) a column header line,
then one line per frame.  What is read:

* 3D (``DATA_INCLUDED 3D``, or ``MARKER_NAMES``): ``NO_OF_FRAMES``, ``FREQUENCY``, ``MARKER_NAMES``;
  columns ``<name> X``, ``<name> Y``, ``<name> Z`` (or, without a column header, X Y Z per marker after
  optional Frame and Time columns); QTM writes millimetres (``units=`` overrides); a gap is an empty
  cell or (0, 0, 0), read as NaN with an issue.  ``EVENT<TAB>label<TAB>frame<TAB>time`` lines become
  ``Capture.events``.
* 6D (``DATA_INCLUDED 6D``, or ``BODY_NAMES``): per body 16 columns ``X Y Z Roll Pitch Yaw Residual
  Rot[0]..Rot[8]``; the body origins become markers named after the bodies, the rotation matrices
  (T, 3, 3) go to ``meta["body_rotations"]`` (Rot[0..8] taken column by column, as QTM's real-time
  protocol stores them), residuals to ``meta["body_residuals"]``.
* Analog (``CHANNEL_NAMES``) and force (``Force_X ... COP_Z`` columns) exports: analog channels at
  ``FREQUENCY``; force in N, moment in N·m (QTM writes N·mm when the header says so), centre of
  pressure converted from mm to m.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..capture import Capture, Event
from ..errors import IcapError
from .checks import (
    check_rate,
    check_times,
    flag_flat_channels,
    flag_missing_markers,
    length_scale,
    parse_numbers,
    read_text,
    zero_gaps,
)

__all__ = ["looks_like_tsv", "read_tsv", "write_tsv"]

_KEYS = (
    "NO_OF_FRAMES",
    "NO_OF_MARKERS",
    "NO_OF_CAMERAS",
    "FREQUENCY",
    "TOT_NO_OF_CHAN",
    "NO_OF_SAMPLES",
    "NO_OF_BODIES",
    "FILE_VERSION",
)
_6D = ("X", "Y", "Z", "Roll", "Pitch", "Yaw", "Residual") + tuple(f"Rot[{i}]" for i in range(9))
_FORCE = ("Force_X", "Force_Y", "Force_Z", "Moment_X", "Moment_Y", "Moment_Z", "COP_X", "COP_Y", "COP_Z")


def looks_like_tsv(text):
    """True when the first line is a QTM header key."""
    first = text.lstrip("\ufeff").split("\n", 1)[0].split("\t")[0].strip()
    return first in _KEYS


def _split(path, text):
    """(header {KEY: [values]}, events, column names or None, data rows, line number of the first row)."""
    lines = text.lstrip("\ufeff").splitlines()
    head, events, i = {}, [], 0
    while i < len(lines):
        cells = lines[i].rstrip("\r").split("\t")
        key = cells[0].strip()
        if not key or not key.isupper() or _is_number(key) or key == "SAMPLE":
            break
        if key == "EVENT" and len(cells) >= 4:
            events.append(Event(cells[1].strip(), float(cells[3]), ""))
        else:
            head.setdefault(key, [c.strip() for c in cells[1:]])
        i += 1
    columns = None
    if i < len(lines) and lines[i].strip() and not _is_number(lines[i].split("\t")[0]):
        columns = [c.strip() for c in lines[i].split("\t")]
        i += 1
    rows = [ln.rstrip("\r").split("\t") for ln in lines[i:]]
    while rows and not any(c.strip() for c in rows[-1]):
        rows.pop()
    if not rows:
        raise IcapError(f"{path}: the TSV export has a header but no data lines")
    return head, events, columns, rows, i + 1


def _is_number(s):
    try:
        float(s)
        return True
    except ValueError:
        return False


def _value(path, head, key, default=None):
    v = head.get(key)
    if not v or not v[0]:
        if default is None:
            raise IcapError(f"{path}: the TSV header has no {key} line")
        return default
    return v[0]


def read_tsv(path, *, units="mm"):
    """Read a QTM TSV export (3D, 6D, analog or force, by its header) into a :class:`Capture`."""
    path = Path(path)
    read_issues = []
    text = read_text(path, read_issues)
    head, events, columns, rows, first = _split(path, text)
    included = _value(path, head, "DATA_INCLUDED", "").upper()
    if included == "6D" or "BODY_NAMES" in head:
        cap = _read_6d(path, head, columns, rows, first, units)
    elif "MARKER_NAMES" in head or included == "3D":
        cap = _read_3d(path, head, columns, rows, first, units)
    elif "CHANNEL_NAMES" in head or (columns and "Force_X" in columns):
        cap = _read_analog(path, head, columns, rows, first)
    else:
        raise IcapError(
            f"{path}: a QTM TSV header without MARKER_NAMES, BODY_NAMES, CHANNEL_NAMES or force "
            f"columns (DATA_INCLUDED {included or 'not stated'})"
        )
    cap.events = sorted(events, key=lambda e: e.time)
    cap.issues[:0] = read_issues
    return flag_flat_channels(flag_missing_markers(cap))


def _times(path, head, columns, data, first, rate):
    if columns and "Time" in columns:
        return check_times(path, data[:, columns.index("Time")], first)
    if columns and "TIME" in columns:
        return check_times(path, data[:, columns.index("TIME")], first)
    return np.arange(len(data)) / rate


def _frame_count(path, head, key, n, issues):
    stated = head.get(key)
    if stated and stated[0] and int(float(stated[0])) != n:
        issues.append(f"{path}: {key} says {stated[0]} but the file holds {n} data lines; {n} are read")


def _xyz_columns(path, columns, names, ncells, lead):
    """(m, 3) column indices of each name's X, Y, Z."""
    if columns:
        idx = {c: j for j, c in enumerate(columns)}
        try:
            return np.array([[idx[f"{n} {a}"] for a in "XYZ"] for n in names])
        except KeyError as e:
            raise IcapError(f"{path}: the column header has no column {e.args[0]!r} for a MARKER_NAMES entry") from None
    if ncells not in (3 * len(names), 3 * len(names) + lead):
        raise IcapError(
            f"{path}: {ncells} values a line for {len(names)} markers (expected {3 * len(names)} or "
            f"{3 * len(names) + lead} with frame and time)"
        )
    start = ncells - 3 * len(names)
    return start + np.arange(3 * len(names)).reshape(-1, 3)


def _read_3d(path, head, columns, rows, first, units):
    names = [n for n in head.get("MARKER_NAMES", []) if n]
    rate = check_rate(path, _value(path, head, "FREQUENCY"), "FREQUENCY")
    issues = []
    ncol = len(columns) if columns else max(len(r) for r in rows)
    data = parse_numbers(path, rows, ncol, first, issues)
    cols = _xyz_columns(path, columns, names, ncol, 2)
    xyz = zero_gaps(path, data[:, cols] * length_scale(path, units, "units"), issues)
    _frame_count(path, head, "NO_OF_FRAMES", len(data), issues)
    times = _times(path, head, columns, data, first, rate)
    return Capture(
        times=times,
        rate=rate,
        marker_names=names,
        markers=xyz,
        source=str(path),
        issues=issues,
        meta={"kind": "qtm_3d", "point_units": units, "header": head},
    )


def _read_6d(path, head, columns, rows, first, units):
    names = [n for n in head.get("BODY_NAMES", []) if n]
    rate = check_rate(path, _value(path, head, "FREQUENCY"), "FREQUENCY")
    ncol = len(columns) if columns else max(len(r) for r in rows)
    issues = []
    data = parse_numbers(path, rows, ncol, first, issues)
    starts = []
    for n in names:
        key = f"{n} X"
        if not columns or key not in columns:
            raise IcapError(f"{path}: no column {key!r} for the 6DOF body {n!r}")
        starts.append(columns.index(key))
    if any(s + len(_6D) > ncol for s in starts):
        raise IcapError(f"{path}: a 6DOF body needs {len(_6D)} columns ({' '.join(_6D)})")
    block = np.stack([data[:, s : s + len(_6D)] for s in starts], axis=1)  # (T, bodies, 16)
    pos = block[..., :3] * length_scale(path, units, "units")
    rot = block[..., 7:16].reshape(len(data), len(names), 3, 3).transpose(0, 1, 3, 2)  # column by column
    lost = (block[..., 6] < 0) | np.all(block[..., 7:16] == 0, axis=-1)  # QTM: residual −1 and zeros
    for j in np.flatnonzero(lost.any(axis=0)):
        issues.append(
            f"{path}: 6DOF body {names[j]!r} not tracked in {int(lost[:, j].sum())} frame(s); read as missing"
        )
    pos[lost], rot[lost] = np.nan, np.nan
    _frame_count(path, head, "NO_OF_FRAMES", len(data), issues)
    times = _times(path, head, columns, data, first, rate)
    meta = {
        "kind": "qtm_6d",
        "point_units": units,
        "header": head,
        "body_rotations": {n: rot[:, j] for j, n in enumerate(names)},
        "body_residuals": {n: block[:, j, 6] for j, n in enumerate(names)},
    }
    return Capture(times=times, rate=rate, marker_names=names, markers=pos, source=str(path), issues=issues, meta=meta)


def _read_analog(path, head, columns, rows, first):
    rate = check_rate(path, _value(path, head, "FREQUENCY"), "FREQUENCY")
    if columns is None:
        raise IcapError(f"{path}: an analog/force TSV needs its column header line")
    issues = []
    data = parse_numbers(path, rows, len(columns), first, issues)
    _frame_count(path, head, "NO_OF_SAMPLES", len(data), issues)
    if "Force_X" in columns:
        names = [c for c in _FORCE if c in columns]
        torque = 1e-3 if "mm" in " ".join(head.get("MOMENT_UNIT", [])).lower() else 1.0
        factor = {"Force": 1.0, "Moment": torque, "COP": 1e-3}
        unit = {"Force": "N", "Moment": "N·m", "COP": "m"}
        values = np.stack([data[:, columns.index(c)] * factor[c.split("_")[0]] for c in names], axis=1)
        units = [unit[c.split("_")[0]] for c in names]
    else:
        names = [n for n in head["CHANNEL_NAMES"] if n]
        missing = [n for n in names if n not in columns]
        if missing:
            raise IcapError(f"{path}: CHANNEL_NAMES lists {missing[0]!r} but the column header has no such column")
        values = np.stack([data[:, columns.index(n)] for n in names], axis=1)
        units = [""] * len(names)
    times = _times(path, head, columns, data, first, rate)
    return Capture(
        times=times,
        rate=rate,
        analog_names=names,
        analog=values,
        analog_rate=rate,
        analog_units=units,
        analog_start=float(times[0]),
        source=str(path),
        issues=issues,
        meta={"kind": "qtm_force" if "Force_X" in columns else "qtm_analog", "header": head},
    )


def write_tsv(path, capture, *, units="mm"):
    """Write markers as a QTM 3D TSV export (header keys, ``Frame Time <name> X ...`` columns); NaN as empty."""
    path = Path(path)
    s = 1.0 / length_scale(path, units, "units")
    names = list(capture.marker_names)
    lines = [
        f"NO_OF_FRAMES\t{len(capture.times)}",
        "NO_OF_CAMERAS\t0",
        f"NO_OF_MARKERS\t{len(names)}",
        f"FREQUENCY\t{capture.rate!r}",
        "NO_OF_ANALOG\t0",
        "ANALOG_FREQUENCY\t0",
        "DESCRIPTION\t--",
        "DATA_INCLUDED\t3D",
        "MARKER_NAMES\t" + "\t".join(names),
        "\t".join(["Frame", "Time"] + [f"{n} {a}" for n in names for a in "XYZ"]),
    ]
    for e in capture.events:
        lines.insert(8, f"EVENT\t{e.label}\t{round(e.time * capture.rate) + 1}\t{e.time!r}")
    flat = capture.markers.reshape(len(capture.times), -1) * s
    for i, (t, row) in enumerate(zip(capture.times, flat)):
        lines.append(
            "\t".join([str(i + 1), repr(float(t))] + ["" if not np.isfinite(v) else repr(float(v)) for v in row])
        )
    path.write_text("\n".join(lines) + "\n")
