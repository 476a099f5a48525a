"""Data checks shared by the readers: problems are listed in ``Capture.issues``, naming file and channel."""

from __future__ import annotations

import math

import numpy as np

from ..errors import IcapError

__all__ = [
    "LENGTH_UNITS",
    "check_rate",
    "FORCE_UNITS",
    "TIME_UNITS",
    "TORQUE_UNITS",
    "check_times",
    "decode_text",
    "ends_whole",
    "flag_flat_channels",
    "flag_implausible_spread",
    "flag_missing_markers",
    "implausible_spread",
    "length_scale",
    "longest_flat_run",
    "parse_numbers",
    "read_text",
    "unit_key",
    "zero_gaps",
]

_BOMS = ((b"\xef\xbb\xbf", "utf-8-sig"), (b"\xff\xfe", "utf-16"), (b"\xfe\xff", "utf-16"))


def decode_text(raw):
    """(text, codec) of the bytes ``raw`` as :func:`read_text` decodes them."""
    for bom, codec in _BOMS:
        if raw.startswith(bom):
            return raw.decode(codec, errors="replace"), codec
    try:
        return raw.decode("utf-8"), "utf-8"
    except UnicodeDecodeError:
        try:
            return raw.decode("cp1252"), "cp1252"
        except UnicodeDecodeError:
            return raw.decode("latin-1"), "cp1252"


def read_text(path, issues=None):
    """The text of a capture file: UTF-8, or UTF-16 with its byte-order mark (Windows "Unicode text"),
    else Windows-1252 (an exporter on Windows; latin-1 for the five bytes it leaves undefined), said in
    ``issues``.  A file that does not end with a line break may have its last line cut off (mid-number
    the value is wrong with nothing else to show it): said in ``issues`` (None: not checked)."""
    text, codec = decode_text(path.read_bytes())
    if codec == "cp1252" and issues is not None:
        issues.append(f"{path}: not UTF-8 text; read as Windows-1252")
    if "\x00" in text:
        raise IcapError(f"{path}: binary data (NUL bytes) in a text capture file: UTF-16 without a byte-order mark?")
    if issues is not None and text.strip() and not ends_whole(text):
        n = len(text.rstrip(_TRAILING).splitlines())
        issues.append(f"{path}: the file does not end with a line break: its last line ({n}) may be cut off")
    return text


_TRAILING = " \t\x1a"  # blanks and a DOS end-of-file mark after a text's last line break


def ends_whole(text):
    """Whether ``text`` ends with a line break (blanks and a DOS end-of-file mark after it aside): else
    its last line may have been cut off."""
    return text.rstrip(_TRAILING).endswith(("\n", "\r"))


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
            capture.issues.append(
                f"{capture.source}: analog channel {name!r} is {kind} at {value:g} for "
                f"{run / capture.analog_rate:.3f} s"
            )
    return capture


def flag_missing_markers(capture):
    """List in ``capture.issues`` a capture whose every marker sample is missing, or the markers that
    are never seen (NaN in every frame); the data stay NaN."""
    if not capture.markers.size:
        return capture
    seen = np.any(np.isfinite(capture.markers[..., 0]), axis=0)
    if not seen.any():
        capture.issues.append(
            f"{capture.source}: every marker sample is missing or flagged invalid "
            f"({len(capture.marker_names)} markers, {len(capture.times)} frames)"
        )
    elif not seen.all():
        never = [n for n, s in zip(capture.marker_names, seen) if not s]
        capture.issues.append(
            f"{capture.source}: {len(never)} markers are missing in every frame "
            f"({', '.join(never[:6])}{', ...' if len(never) > 6 else ''})"
        )
    return capture


SPREAD_RANGE = (0.01, 10.0)  # m: the markers of a hand or a body (or two) span more than 1 cm, less than 10 m


def implausible_spread(capture, typical=False):
    """The issue (str) when the markers, in metres, span (the largest extent over frames of the seen
    markers; ``typical``: the median over frames of each frame's largest, which a stray marker in a
    few frames does not move) less or more than any hand or body does (SPREAD_RANGE): the file's
    length unit is likely wrong (a take written in metres read as millimetres comes out 1000x too
    small); else None."""
    x = capture.markers
    if x is None or x.ndim != 3 or x.shape[1] < 2 or not np.isfinite(x).any():
        return None
    extent = np.fmax.reduce(x, axis=1) - np.fmin.reduce(x, axis=1)  # (T, 3), NaN in frames seeing none
    per_frame = np.fmax.reduce(extent, axis=1)
    spread = float(np.nanmedian(per_frame) if typical else np.fmax.reduce(per_frame))
    lo, hi = SPREAD_RANGE
    if lo <= spread <= hi:
        return None
    return (
        f"{capture.source}: the markers span {spread * 1e3:.3g} mm at most, "
        f"{'less' if spread < lo else 'more'} than a hand or a body does: is the length unit right?"
    )


def flag_implausible_spread(capture):
    """:func:`implausible_spread`'s issue added to ``capture.issues``; returns ``capture``."""
    issue = implausible_spread(capture)
    if issue:
        capture.issues.append(issue)
    return capture


FORCE_UNITS = {"n": 1.0, "kn": 1e3, "mn": 1e-3}  # N per unit, keyed by unit_key
TORQUE_UNITS = {  # N·m per unit, keyed by unit_key
    **{"n.m": 1.0, "nm": 1.0, "n.mm": 1e-3, "nmm": 1e-3, "n.cm": 1e-2, "ncm": 1e-2},
    **{"kn.m": 1e3, "knm": 1e3, "mn.m": 1e-3, "mnm": 1e-3},
}
TIME_UNITS = {"s": 1.0, "sec": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "μs": 1e-6}  # s per unit, keyed by unit_key


def unit_key(unit):
    """A unit as the unit tables key it: lower case, no spaces, '·', '*' and '-' as '.' ("N·mm" -> "n.mm")."""
    return unit.strip().lower().replace(" ", "").replace("·", ".").replace("*", ".").replace("-", ".")


LENGTH_UNITS = {
    "m": 1.0,
    "meters": 1.0,
    "metres": 1.0,
    "cm": 1e-2,
    "mm": 1e-3,
    "millimeters": 1e-3,
    "millimetres": 1e-3,
}
_MISSING = {"", "nan", "-nan", "null", "na", "n/a", "none"}


def length_scale(path, unit, where):
    """Metres per unit of length ``unit`` (m, cm, mm); IcapError naming the file and ``where`` otherwise."""
    key = str(unit).strip().lower()
    if key not in LENGTH_UNITS:
        raise IcapError(f"{path}: {where}: unknown length unit {unit!r} (expected mm, cm or m)")
    return LENGTH_UNITS[key]


def parse_numbers(path, rows, ncol, first_line, issues):
    """(n, ncol) float array from text cells; empty/NaN/NULL cells are NaN (gaps).  A row with fewer
    values than ``ncol`` is padded with NaN and said in ``issues`` (first line, how many rows); a last
    row that is also shorter than the one before it is a cut-off line (a truncated file): dropped, with
    an issue (its last value may itself be cut).  IcapError naming the file, line (``first_line`` is
    the line of rows[0], 1-based, the rows on the lines after it; or a sequence, each row's line) and
    column for a cell that is not a number or not finite (inf), or a row longer than ``ncol``."""
    lines = first_line if np.ndim(first_line) else range(first_line, first_line + len(rows))
    if len(rows) > 1 and len(rows[-1]) < min(ncol, len(rows[-2])):
        issues.append(
            f"{path}: line {lines[len(rows) - 1]}, the last, has {len(rows[-1])} of {ncol} values: "
            f"cut off (a truncated file?), not read"
        )
        rows = rows[:-1]
    data = np.full((len(rows), ncol), np.nan)
    short = []
    for i, row in enumerate(rows):
        if len(row) > ncol and any(c.strip() for c in row[ncol:]):
            raise IcapError(f"{path}: line {lines[i]} has {len(row)} values, the header names {ncol} columns")
        if len(row) < ncol:
            short.append(i)
        for j, cell in enumerate(row[:ncol]):
            c = cell.strip()
            if c.lower() in _MISSING:
                continue
            try:
                v = float(c)
            except ValueError:
                raise IcapError(f"{path}: line {lines[i]}, column {j + 1}: {c!r} is not a number") from None
            if not math.isfinite(v):
                raise IcapError(f"{path}: line {lines[i]}, column {j + 1}: {c!r} is not a finite number")
            data[i, j] = v
    if short:
        issues.append(
            f"{path}: {len(short)} line(s) have fewer values than the {ncol} columns (first: line "
            f"{lines[short[0]]}); their missing cells are read as gaps"
        )
    return data


def check_times(path, times, first_line):
    """IcapError naming the line when times are missing or not strictly increasing."""
    bad = np.flatnonzero(~np.isfinite(times))
    if len(bad):
        raise IcapError(f"{path}: line {first_line + int(bad[0])}: the time is missing")
    d = np.diff(times)
    if np.any(d <= 0):
        k = int(np.flatnonzero(d <= 0)[0])
        raise IcapError(
            f"{path}: line {first_line + k + 1}: times are not strictly increasing ({times[k + 1]} after {times[k]})"
        )
    return times


def check_rate(path, rate, where):
    """A positive finite rate in Hz, or IcapError naming the file and where it was read."""
    try:
        r = float(rate)
    except (TypeError, ValueError):
        raise IcapError(f"{path}: {where}: the rate {rate!r} is not a number") from None
    if not (np.isfinite(r) and 0 < r < 1e7):
        raise IcapError(f"{path}: {where}: the rate {rate!r} is not a positive number")
    return r


def zero_gaps(path, xyz, issues):
    """Samples at exactly (0, 0, 0) set to NaN in place (exporters write gaps so), with an issue."""
    zero = np.all(xyz == 0, axis=-1)
    if np.any(zero):
        xyz[zero] = np.nan
        issues.append(f"{path}: {int(zero.sum())} marker samples at exactly (0, 0, 0) are gaps; read as missing")
    return xyz
