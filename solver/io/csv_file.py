"""Plain CSV captures, one reader per layout, chosen by the header: wide markers (``name_x, name_y,
name_z`` columns), long markers (``time, marker, x, y, z`` rows) and 6-axis force/torque sensor data
(``time, fx, fy, fz, tx, ty, tz`` in the sensor frame).

Units must be stated, either in the header (``fx [N]``, ``tx [N·mm]``, ``head_x [mm]``, or a first line
``# units: mm``) or given by the caller (``units=``, ``force_units=``, ``torque_units=``); a file that
does neither gets an IcapError rather than a guess.  Times must be strictly increasing.
"""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path

import numpy as np

from ..capture import Capture
from ..errors import IcapError
from .checks import (
    FORCE_UNITS,
    LENGTH_UNITS,
    TIME_UNITS,
    TORQUE_UNITS,
    flag_flat_channels,
    flag_missing_markers,
    parse_numbers,
    read_text,
    unit_key,
)

__all__ = ["FT_CHANNELS", "read_csv", "write_ft_csv", "write_marker_csv"]

FT_CHANNELS = ("fx", "fy", "fz", "tx", "ty", "tz")
_UNIT_IN_HEADER = re.compile(r"^\s*(.*?)\s*[\[(]\s*([^\])]+?)\s*[\])]\s*$")
MAX_ROWS = 10_000_000


def _split_header(cells):
    names, units = [], []
    for c in cells:
        m = _UNIT_IN_HEADER.match(c)
        names.append((m.group(1) if m else c).strip().lower())
        units.append(m.group(2).strip().lower().replace(" ", "") if m else None)
    return names, units


class _Rows(list):
    """The data rows (lists of cells) of a CSV, with ``lines``: the file line of each."""

    lines = ()


def _rows(path, issues):
    """(header cells, data rows (:class:`_Rows`), {comment key: value}): comment lines (``# key: value``)
    and blank lines left out."""
    text = read_text(Path(path), issues)
    comments = {}
    lines, numbers = [], []
    for k, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if s.startswith("#"):
            m = re.match(r"#\s*(\w+)\s*[:=]\s*(.+)", s)
            if m:
                comments[m.group(1).lower()] = m.group(2).strip().lower()
        elif s:
            lines.append(line)
            numbers.append(k)
    if len(lines) > MAX_ROWS:
        raise IcapError(f"{path}: more than {MAX_ROWS} rows")
    rows = list(csv.reader(io.StringIO("\n".join(lines))))
    if len(rows) < 2:
        raise IcapError(f"{path}: a CSV capture needs a header row and at least one data row")
    data = _Rows(rows[1:])
    data.lines = numbers[1:]
    return rows[0], data, comments


def _numbers(path, rows, ncol, issues):
    """:func:`checks.parse_numbers` on the data rows: a cut-off last line dropped, short lines read as
    gaps (both in ``issues``), a cell that is not a finite number an error naming line and column."""
    return parse_numbers(path, rows, ncol, rows.lines, issues)


def _time_scale(path, unit):
    """Seconds per unit of a time column headed ``time [unit]`` (None: s)."""
    if unit is not None and unit_key(unit) not in TIME_UNITS:
        raise IcapError(f"{path}: unknown unit {unit!r} for time (known: {', '.join(TIME_UNITS)})")
    return TIME_UNITS[unit_key(unit or "s")]


def _time_column(path, names, units, data, rate):
    if "time" in names:
        t = data[:, names.index("time")] * _time_scale(path, units[names.index("time")])
    elif "frame" in names and rate:
        t = data[:, names.index("frame")] / rate
    elif rate:
        t = np.arange(len(data)) / rate
    else:
        raise IcapError(f"{path}: no 'time' column; give rate= to read it")
    if np.any(~np.isfinite(t)):
        raise IcapError(f"{path}: time is missing in row {int(np.flatnonzero(~np.isfinite(t))[0]) + 2}")
    d = np.diff(t)
    if np.any(d <= 0):
        k = int(np.flatnonzero(d <= 0)[0])
        raise IcapError(f"{path}: times are not strictly increasing at row {k + 3} ({t[k + 1]} after {t[k]})")
    return t


def _rate_of(path, t, rate):
    if rate:
        return float(rate)
    if len(t) < 2:
        raise IcapError(f"{path}: one row gives no rate; give rate=")
    d = np.diff(t)
    r = 1.0 / np.median(d)
    if np.max(np.abs(d * r - 1)) > 0.01:
        raise IcapError(f"{path}: samples are not evenly spaced in time (steps {d.min():g} to {d.max():g} s)")
    return r


def _unit(path, what, stated, given, table):
    u = given if given is not None else stated
    if u is None:
        raise IcapError(
            f"{path}: the units of {what} are not stated in the file; give them (e.g. "
            f"{'units' if table is LENGTH_UNITS else what.split()[0] + '_units'}=...)"
        )
    key = unit_key(u)
    if key not in table:
        raise IcapError(f"{path}: unknown unit {u!r} for {what} (known: {', '.join(sorted(table))})")
    return table[key]


def read_csv(path, *, units=None, force_units=None, torque_units=None, rate=None):
    """Read a plain CSV capture into a :class:`Capture`: force/torque columns (``fx ... tz``), long
    markers (``marker, x, y, z`` rows) or wide markers (``name_x, name_y, name_z``), by the header."""
    path = Path(path)
    read_issues = []
    header, rows, comments = _rows(path, read_issues)
    names, col_units = _split_header(header)
    if set(FT_CHANNELS) <= set(names):
        cap = read_ft_rows(path, names, col_units, rows, comments, force_units, torque_units, rate)
    elif {"marker", "x", "y", "z"} <= set(names):
        cap = read_long_rows(path, names, col_units, rows, comments, units, rate)
    else:
        cap = read_wide_rows(path, header, names, col_units, rows, comments, units, rate)
    cap.issues[:0] = read_issues
    return cap


def read_ft_rows(path, names, col_units, rows, comments, force_units, torque_units, rate):
    """Force/torque CSV: ``time, fx, fy, fz, tx, ty, tz`` (sensor frame) -> analog channels in N and N·m."""
    issues = []
    data = _numbers(path, rows, len(names), issues)
    t = _time_column(path, names, col_units, data, rate)
    stated = [col_units[names.index(c)] for c in FT_CHANNELS]
    f_scale = _unit(
        path, "force", next((u for u in stated[:3] if u), comments.get("force_units")), force_units, FORCE_UNITS
    )
    t_scale = _unit(
        path, "torque", next((u for u in stated[3:] if u), comments.get("torque_units")), torque_units, TORQUE_UNITS
    )
    ft = np.stack([data[:, names.index(c)] for c in FT_CHANNELS], axis=1)
    if np.any(~np.isfinite(ft)):
        i, j = np.argwhere(~np.isfinite(ft))[0]
        raise IcapError(f"{path}: {FT_CHANNELS[j]} is missing in line {rows.lines[i]}")
    ft[:, :3] *= f_scale
    ft[:, 3:] *= t_scale
    r = _rate_of(path, t, rate)
    cap = Capture(
        times=t,
        rate=r,
        analog_names=FT_CHANNELS,
        analog=ft,
        analog_rate=r,
        analog_units=("N",) * 3 + ("N·m",) * 3,
        analog_start=float(t[0]),
        source=str(path),
        issues=issues,
        meta={"kind": "force_torque"},
    )
    return flag_flat_channels(cap)


def read_long_rows(path, names, col_units, rows, comments, units, rate):
    """Long marker CSV: one row per (time or frame, marker) with ``x, y, z``; absent rows are NaN."""
    stated = next((col_units[names.index(c)] for c in "xyz" if col_units[names.index(c)]), comments.get("units"))
    scale = _unit(path, "marker coordinates", stated, units, LENGTH_UNITS)
    mi = names.index("marker")
    labels = [row[mi].strip() if len(row) > mi else "" for row in rows]
    numeric = _Rows([c for j, c in enumerate(row) if j != mi] for row in rows)
    numeric.lines = rows.lines
    rest = [n for j, n in enumerate(names) if j != mi]
    issues = []
    data = _numbers(path, numeric, len(rest), issues)
    labels = labels[: len(data)]  # a cut-off last line is not read
    key = "time" if "time" in rest else "frame" if "frame" in rest else None
    if key is None:
        raise IcapError(f"{path}: long-format marker CSV needs a 'time' or 'frame' column")
    if key == "frame" and not rate:
        raise IcapError(f"{path}: frames without times; give rate=")
    stamps = data[:, rest.index(key)] * (_time_scale(path, col_units[names.index("time")]) if key == "time" else 1.0)
    uniq = np.unique(stamps)
    marker_names = list(dict.fromkeys(labels))
    xyz = np.full((len(uniq), len(marker_names), 3), np.nan)
    column = {n: j for j, n in enumerate(marker_names)}
    xyz[np.searchsorted(uniq, stamps), [column[n] for n in labels]] = data[:, [rest.index(c) for c in "xyz"]] * scale
    t = uniq / rate if key == "frame" else uniq
    cap = Capture(
        times=t,
        rate=_rate_of(path, t, rate),
        marker_names=marker_names,
        markers=xyz,
        source=str(path),
        issues=issues,
        meta={"kind": "markers", "point_units": stated or units},
    )
    return flag_missing_markers(cap)


def read_wide_rows(path, header, names, col_units, rows, comments, units, rate):
    """Wide marker CSV: ``time, name_x, name_y, name_z, ...`` (empty cells missing)."""
    marker_names, cols = [], []
    for j, n in enumerate(names):
        if n.endswith("_x") and n[:-2] + "_y" in names and n[:-2] + "_z" in names:
            marker_names.append(header[j].strip().rsplit("_", 1)[0].split("[")[0].strip())
            cols.append([j, names.index(n[:-2] + "_y"), names.index(n[:-2] + "_z")])
    if not marker_names:
        raise IcapError(
            f"{path}: not a capture CSV: no 'name_x, name_y, name_z' marker columns, no "
            f"'marker, x, y, z' columns and no 'fx ... tz' force/torque columns"
        )
    stated = next((col_units[c[0]] for c in cols if col_units[c[0]]), comments.get("units"))
    scale = _unit(path, "marker coordinates", stated, units, LENGTH_UNITS)
    issues = []
    data = _numbers(path, rows, len(names), issues)
    t = _time_column(path, names, col_units, data, rate)
    cap = Capture(
        times=t,
        rate=_rate_of(path, t, rate),
        marker_names=marker_names,
        markers=data[:, np.array(cols)] * scale,
        source=str(path),
        issues=issues,
        meta={"kind": "markers", "point_units": stated or units},
    )
    return flag_missing_markers(cap)


def _fmt(x):
    return "" if not np.isfinite(x) else repr(float(x))


def write_marker_csv(path, capture, *, units="mm"):
    """Wide marker CSV: ``time, name_x [mm], name_y [mm], name_z [mm], ...``; NaN written as empty."""
    s = 1.0 / LENGTH_UNITS[units]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time"] + [f"{n}_{a} [{units}]" for n in capture.marker_names for a in "xyz"])
        for t, row in zip(capture.times, capture.markers.reshape(len(capture.times), -1) * s):
            w.writerow([repr(float(t))] + [_fmt(v) for v in row])


def write_ft_csv(path, times, wrench, *, force_units="N", torque_units="N·m"):
    """Force/torque CSV: ``time, fx [N], fy, fz, tx [N·m], ty, tz``; wrench (T, 6) in N and N·m."""
    fs, ts = 1.0 / FORCE_UNITS[unit_key(force_units)], 1.0 / TORQUE_UNITS[unit_key(torque_units)]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            ["time"]
            + [f"{c} [{force_units}]" for c in FT_CHANNELS[:3]]
            + [f"{c} [{torque_units}]" for c in FT_CHANNELS[3:]]
        )
        for t, f in zip(times, wrench):
            w.writerow([repr(float(t))] + [repr(float(v * fs)) for v in f[:3]] + [repr(float(v * ts)) for v in f[3:]])
