"""C3D files (markers, model outputs, analog channels, events), read with numpy from the bytes.

The header and parameter section are parsed by :mod:`.c3d_params`; the frames are read here as one
array.  What the C3D manual says and common writers do:

* Layout from the header (points, analog words per frame, data block, float when scale < 0), frame
  count from the header or, for long files, POINT:FRAMES / TRIAL:ACTUAL_END_FIELD; disagreements
  between header and parameters are listed in ``Capture.issues``.  One frame short of the declared
  count is read with an issue; more is a truncated file (IcapError).
* Markers: integer files times POINT:SCALE; POINT:UNITS (mm, cm, m) to metres.  The 4th word of each
  sample is the residual/camera word: negative (int16) means invalid.  In float files it is a float
  holding that word; 65535 (the word written unsigned) is -1, and a value that is not an integer (the
  word's raw bytes written into the float) is decoded from its bytes.  Invalid samples and (0, 0, 0)
  gaps are NaN, each with an issue.
* Model outputs (the labels listed in POINT:ANGLES, FORCES, MOMENTS, POWERS, ... per POINT:TYPE_GROUPS)
  go to ``Capture.model_outputs`` in the file's units, not to ``markers``.
* Analog: ``(raw - ANALOG:OFFSET) * ANALOG:SCALE * ANALOG:GEN_SCALE``; ANALOG:FORMAT 'UNSIGNED' reads
  samples and offsets as uint16.  A scalar or short OFFSET/SCALE is extended with an issue.
* Events from the EVENT group (TIMES as minutes, seconds) or else from the header.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..capture import Capture, Event, ModelOutput
from ..errors import IcapError
from .c3d_params import dec_to_float, parse_header, parse_params
from .checks import flag_flat_channels, flag_missing_markers

__all__ = ["read_c3d", "write_c3d"]

_UNIT_SCALE = {"mm": 1e-3, "millimeters": 1e-3, "millimetres": 1e-3, "cm": 1e-2, "m": 1.0, "meters": 1.0, "metres": 1.0}
_MODEL_TYPES = (
    ("ANGLES", "ANGLE"),
    ("FORCES", "FORCE"),
    ("MOMENTS", "MOMENT"),
    ("POWERS", "POWER"),
    ("SCALARS", "SCALAR"),
    ("REACTIONS", "REACTION"),
)
MAX_SCALE = 1e3  # |POINT:SCALE| beyond this (or below 1/this) is a damaged header, not a unit


@dataclass
class _Layout:
    """Where the frames are and what they hold: T frames of m points (4 words) and k*apf analog words."""

    T: int
    m: int
    k: int
    apf: int
    words: int  # analog words per frame (k * apf, from the header)
    is_float: bool
    scale: float  # POINT:SCALE magnitude for integer files (1 for float files)
    rate: float
    first_frame: int
    data_start: int

    @property
    def frame_bytes(self):
        return (4 * self.m + self.words) * (4 if self.is_float else 2)


def read_c3d(path):
    """Read a C3D file into a :class:`Capture` (see the module docstring for what is read and how).

    IcapError naming the file on a file that is not C3D, truncated, of zero frames, with sizes that do
    not fit the file, or with a zero or absurd POINT:SCALE.
    """
    path = Path(path)
    buf = path.read_bytes()
    try:
        return _read(path, buf)
    except IcapError:
        raise
    except (ValueError, IndexError, KeyError, TypeError, OverflowError, struct.error) as e:
        raise IcapError(f"{path}: damaged C3D file ({type(e).__name__}: {e})") from None


def _read(path, buf):
    if len(buf) < 512 or buf[1] != 0x50:
        raise IcapError(f"{path}: not a C3D file (no 0x50 key in byte 2 of the 512-byte header)")
    pstart = 512 * (buf[0] - 1)
    data_block = int.from_bytes(buf[16:18], "big" if len(buf) > pstart + 3 and buf[pstart + 3] == 86 else "little")
    params = parse_params(path, buf, pstart, 512 * (data_block - 1))
    header = parse_header(path, buf[:512], params.processor)
    issues = list(params.issues)
    lay = _layout(path, header, params, len(buf), issues)
    raw_pts, raw_ana = _frames(buf, lay, params)
    xyz, valid = _points(path, raw_pts, lay, issues)
    cap = _assemble(path, params, header, lay, xyz, valid, raw_ana, issues)
    flag_missing_markers(cap)
    return flag_flat_channels(cap)


def _assemble(path, params, header, lay, xyz, valid, raw_ana, issues):
    """The Capture: markers in metres apart from model outputs, analog in channel units, events."""
    units = params.string("POINT:UNITS").lower()
    if units == "":
        units = "mm"
        if lay.m:
            issues.append(f"{path}: POINT:UNITS is not stated; millimetres assumed")
    if units not in _UNIT_SCALE:
        raise IcapError(f"{path}: unknown POINT:UNITS {units!r} (expected mm, cm or m)")
    names = _labels(path, params, "POINT", lay.m, "marker", issues)
    kinds = _model_kinds(params)
    t0 = max(lay.first_frame - 1, 0) / lay.rate
    times = t0 + np.arange(lay.T) / lay.rate
    markers = [j for j, n in enumerate(names) if n not in kinds]
    outputs = {}
    for j, n in enumerate(names):
        if n in kinds:
            v = np.where(valid[:, j, None], xyz[:, j], np.nan)
            outputs[n] = ModelOutput(v, kinds[n], params.string(f"POINT:{kinds[n]}_UNITS"))
    pts = np.where(valid[:, markers, None], xyz[:, markers] * _UNIT_SCALE[units], np.nan)
    analog, a_names, a_units = _analog(path, params, lay, raw_ana, issues)
    meta = {"point_units": units, "first_frame": lay.first_frame, "processor": params.processor, "parameters": params}
    fp = _force_platforms(params)
    if fp:
        meta["force_platforms"] = fp
    return Capture(
        times=times,
        rate=lay.rate,
        marker_names=[names[j] for j in markers],
        markers=pts,
        analog_names=a_names,
        analog=analog,
        analog_rate=lay.rate * lay.apf if lay.k else 0.0,
        analog_units=a_units,
        analog_start=t0,
        source=str(path),
        meta=meta,
        issues=issues,
        events=_events(params, header),
        model_outputs=outputs,
    )


def _frame_count(path, header, params, issues):
    """Frames the header declares, or POINT:FRAMES / TRIAL:ACTUAL_*_FIELD when they say more (long files)."""
    T = header.last_frame - header.first_frame + 1
    cands = {}
    p = params.get("POINT:FRAMES")
    if p is not None:
        cands["POINT:FRAMES"] = int(p.numbers(unsigned=True)[0]) if p.count else 0
    end, start = params.get("TRIAL:ACTUAL_END_FIELD"), params.get("TRIAL:ACTUAL_START_FIELD")
    if end is not None and start is not None and end.count >= 2 and start.count >= 2:
        e, s = end.numbers(unsigned=True), start.numbers(unsigned=True)
        cands["TRIAL:ACTUAL_END_FIELD"] = int(e[0] + 65536 * e[1] - (s[0] + 65536 * s[1]) + 1)
    for key, n in cands.items():
        if n > T and T in (0, 65535) or n > 65535 > T:
            issues.append(f"{path}: {key} gives {n} frames, beyond what the header's 16-bit fields hold ({T})")
            T = n
        elif n != T and n > 0:
            issues.append(f"{path}: the header declares {T} frames but {key} says {n}; the header is used")
    if header.first_frame == 0:
        issues.append(f"{path}: the header's first frame is 0 (C3D frames are numbered from 1)")
    return T


def _layout(path, header, params, size, issues):
    T = _frame_count(path, header, params, issues)
    if T <= 0:
        raise IcapError(
            f"{path}: the C3D file has zero frames (header frames {header.first_frame} to {header.last_frame})"
        )
    m, words, apf = header.points, header.analog_per_frame_total, header.analog_per_frame
    _agree(path, issues, "POINT:USED", params.number("POINT:USED"), m, "points")
    k = words // apf if apf else 0
    if apf and words % apf:
        raise IcapError(
            f"{path}: the header's {words} analog words a frame are not a multiple of its {apf} "
            f"samples a channel (damaged header)"
        )
    if not apf and words:
        raise IcapError(f"{path}: the header declares {words} analog words a frame but 0 samples a channel")
    _agree(path, issues, "ANALOG:USED", params.number("ANALOG:USED"), k, "analog channels")
    rate = _rate(path, header, params, issues)
    if k:
        _agree(path, issues, "ANALOG:RATE", params.number("ANALOG:RATE"), rate * apf, "Hz analog rate")
    scale = _scale(path, header, params, issues)
    data_start = 512 * (header.data_block - 1)
    lay = _Layout(T, m, k, apf, words, header.scale < 0, abs(scale), rate, header.first_frame, data_start)
    if data_start < 512 or data_start > size:
        raise IcapError(
            f"{path}: the header puts the data at block {header.data_block}, outside the file ({size} bytes)"
        )
    held = (size - data_start) // lay.frame_bytes if lay.frame_bytes else T
    if held < T:
        if held == T - 1 and held > 0:
            issues.append(f"{path}: the file holds {held} frames, one fewer than the {T} it declares; {held} are read")
            lay.T = held
        else:
            raise IcapError(
                f"{path}: the header declares {T} frames of {m} points and {words} analog words "
                f"({T * lay.frame_bytes} bytes) but the file holds {size - data_start} bytes of "
                f"data ({held} frames): truncated or damaged"
            )
    return lay


def _agree(path, issues, key, stated, used, what):
    if stated is not None and abs(stated - used) > 1e-3 * max(1.0, abs(used)):
        issues.append(
            f"{path}: {key} says {stated:g} but the header's data layout has {used:g} {what}; the layout is used"
        )


def _rate(path, header, params, issues):
    rate, stated = header.rate, params.number("POINT:RATE")
    if not (np.isfinite(rate) and 0 < rate < 1e6):
        if stated is None or not (np.isfinite(stated) and 0 < stated < 1e6):
            raise IcapError(
                f"{path}: C3D frame rate {rate:g} (header) / {stated} (POINT:RATE) is not a positive number"
            )
        issues.append(f"{path}: the header's frame rate {rate:g} is unusable; POINT:RATE {stated:g} Hz is used")
        return float(stated)
    if stated is not None and abs(stated - rate) > 1e-4 * rate:
        issues.append(f"{path}: POINT:RATE {stated:g} Hz disagrees with the header's {rate:g} Hz; the header is used")
    return float(rate)


def _scale(path, header, params, issues):
    """POINT:SCALE (or the header's): nonzero, finite, between 1/MAX_SCALE and MAX_SCALE in magnitude."""
    s = params.number("POINT:SCALE", header.scale)
    for which, v in (("POINT:SCALE", s), ("the header's scale", header.scale)):
        if not (np.isfinite(v) and 1.0 / MAX_SCALE <= abs(v) <= MAX_SCALE):
            raise IcapError(
                f"{path}: {which} is {v:g}; a usable scale is between {1 / MAX_SCALE:g} and "
                f"{MAX_SCALE:g} in magnitude (damaged file)"
            )
    if abs(abs(s) - abs(header.scale)) > 1e-4 * abs(header.scale):
        issues.append(f"{path}: POINT:SCALE {s:g} disagrees with the header's {header.scale:g}; POINT:SCALE is used")
    return s


def _frames(buf, lay, params):
    """(T, m, 4) raw point words and (T * apf, k) raw analog samples, as float64 (residual words separate)."""
    order = ">" if params.processor == 86 else "<"
    w = 4 if lay.is_float else 2
    block = np.frombuffer(buf, dtype=np.uint8, count=lay.T * lay.frame_bytes, offset=lay.data_start)
    block = block.reshape(lay.T, lay.frame_bytes)
    pts_b = np.ascontiguousarray(block[:, : 4 * lay.m * w])
    ana_b = np.ascontiguousarray(block[:, 4 * lay.m * w :])
    unsigned = params.string("ANALOG:FORMAT").upper() == "UNSIGNED"
    if lay.is_float:
        pts = _floats(pts_b, params.processor, order).reshape(lay.T, lay.m, 4)
        ana = _floats(ana_b, params.processor, order)
    else:
        pts = pts_b.view(order + "i2").reshape(lay.T, lay.m, 4).astype(float)
        ana = ana_b.view(order + ("u2" if unsigned else "i2")).astype(float)
    residual_bytes = pts_b.view(order + "i4").reshape(lay.T, lay.m, 4)[..., 3] if lay.is_float else None
    return (pts, residual_bytes), ana.reshape(lay.T * lay.apf, lay.k) if lay.k else np.zeros((0, 0))


def _floats(b, processor, order):
    if processor == 85:
        return dec_to_float(b.view("<u4"))
    return b.view(order + "f4").astype(float)


def _points(path, raw, lay, issues):
    """(T, m, 3) coordinates in the file's unit and (T, m) valid, from the residual word (see module doc)."""
    pts, raw_word = raw
    xyz = pts[..., :3] * (1.0 if lay.is_float else lay.scale)
    r = pts[..., 3]
    if lay.is_float:
        integral = np.isfinite(r) & (r == np.round(r)) & (np.abs(r) <= 65535)
        word = np.where(integral, np.where(integral, r, 0), raw_word & 0xFFFF).astype(np.int64)
        if np.any(~integral):
            issues.append(
                f"{path}: {int(np.sum(~integral))} residual words are stored as raw bytes rather than "
                f"as float values; decoded from their bytes"
            )
        word = np.where(word > 32767, word - 65536, word)
        valid = word >= 0
    else:
        valid = r >= 0
    valid &= np.all(np.isfinite(xyz), axis=-1)
    zero = valid & np.all(xyz == 0, axis=-1)
    if np.any(zero):
        issues.append(
            f"{path}: {int(zero.sum())} samples at exactly (0, 0, 0) with a valid residual word "
            f"are gaps; read as missing"
        )
        valid &= ~zero
    return xyz, valid


def _labels(path, params, group, n, prefix, issues):
    """n unique labels from GROUP:LABELS, LABELS2, LABELS3, ...; generated and listed when missing or repeated."""
    got = list(params.strings(f"{group}:LABELS"))
    i = 2
    while params.get(f"{group}:LABELS{i}") is not None:
        got += params.strings(f"{group}:LABELS{i}")
        i += 1
    got = got[:n]
    if len(got) < n:
        issues.append(
            f"{path}: {group}:LABELS names {len(got)} of {n} {prefix}s; the others are called {prefix}{len(got)}..."
        )
    got += [f"{prefix}{j}" for j in range(len(got), n)]
    seen, out, dup = {}, [], []
    for j, name in enumerate(got):
        name = name or f"{prefix}{j}"
        if name in seen:
            seen[name] += 1
            dup.append(name)
            name = f"{name}_{seen[name]}"
        else:
            seen[name] = 1
        out.append(name)
    if dup:
        issues.append(f"{path}: {group} labels repeated ({', '.join(sorted(set(dup)))}); the repeats get _2, _3, ...")
    return out


def _model_kinds(params):
    """{label: kind} for POINT labels listed in the model-output groups (POINT:TYPE_GROUPS or the defaults)."""
    pairs = params.strings("POINT:TYPE_GROUPS")
    groups = list(zip(pairs[0::2], pairs[1::2])) if len(pairs) >= 2 else list(_MODEL_TYPES)
    kinds = {}
    for key, kind in groups:
        for label in params.strings(f"POINT:{key}"):
            if label:
                kinds.setdefault(label, kind.upper())
    return kinds


def _per_channel(path, params, key, k, default, issues, unsigned=False):
    p = params.get(key)
    if p is None or k == 0:
        return np.full(k, default, float)
    v = p.numbers(unsigned=unsigned)
    if len(v) == 1 and k > 1 or len(v) < k:
        issues.append(
            f"{path}: {key} has {len(v)} values for {k} analog channels; "
            f"{'the one value is used for all' if len(v) == 1 else f'{default:g} for the rest'}"
        )
        v = np.full(k, v[0]) if len(v) == 1 else np.concatenate([v, np.full(k - len(v), default)])
    return v[:k]


def _analog(path, params, lay, raw, issues):
    """(T * apf, k) analog values, their labels and units."""
    k = lay.k
    unsigned = params.string("ANALOG:FORMAT").upper() == "UNSIGNED"
    offset = _per_channel(path, params, "ANALOG:OFFSET", k, 0.0, issues, unsigned=unsigned)
    scale = _per_channel(path, params, "ANALOG:SCALE", k, 1.0, issues)
    gen = params.number("ANALOG:GEN_SCALE", 1.0)
    if k and (gen is None or not np.isfinite(gen) or gen == 0):
        issues.append(f"{path}: ANALOG:GEN_SCALE is {gen:g}; 1 is used")
        gen = 1.0
    values = (raw - offset) * (scale * gen) if k else raw
    names = _labels(path, params, "ANALOG", k, "analog", issues)
    units = (params.strings("ANALOG:UNITS") + [""] * k)[:k]
    return values, names, units


def _events(params, header):
    """Events of the EVENT group (TIMES (2, n): minutes, seconds), else the header's, sorted by time."""
    n = int(params.number("EVENT:USED", 0) or 0)
    times = params.get("EVENT:TIMES")
    if n > 0 and times is not None:
        t = times.numbers()
        labels, contexts = params.strings("EVENT:LABELS"), params.strings("EVENT:CONTEXTS")
        n = min(n, len(t) // 2)
        out = [
            Event(
                labels[i] if i < len(labels) else f"event{i}",
                float(60 * t[2 * i] + t[2 * i + 1]),
                contexts[i] if i < len(contexts) else "",
            )
            for i in range(n)
        ]
    else:
        out = [Event(*e) for e in header.events]
    return sorted(out, key=lambda e: e.time)


def _force_platforms(params):
    used = params.number("FORCE_PLATFORM:USED")
    if not used:
        return None
    fp = {"used": int(used)}
    for key in ("TYPE", "CORNERS", "ORIGIN", "CHANNEL", "CAL_MATRIX"):
        p = params.get(f"FORCE_PLATFORM:{key}")
        if p is not None:
            fp[key.lower()] = p.numbers().reshape(p.dims[::-1]).tolist() if p.dims else p.numbers().tolist()
    return fp


def write_c3d(path, capture, *, units="mm"):
    """Write markers and analog channels of ``capture`` as a float C3D file (NaN samples written invalid).

    The analog rate must be an integer multiple of the marker rate; analog values are written as
    floats with scale 1 and offset 0, so they read back exactly.
    """
    import c3d

    T, m = len(capture.times), len(capture.marker_names)
    k = len(capture.analog_names)
    apf = 0
    if k:
        ratio = capture.analog_rate / capture.rate
        apf = round(ratio)
        if abs(ratio - apf) > 1e-9 or len(capture.analog) != T * apf:
            raise IcapError(
                f"write_c3d: {len(capture.analog)} analog samples at {capture.analog_rate} Hz do "
                f"not fit {T} frames at {capture.rate} Hz"
            )
    scale = 1.0 / _UNIT_SCALE[units]
    w = c3d.Writer(
        point_rate=float(capture.rate),
        analog_rate=float(capture.rate * apf) if k else 0.0,
        point_scale=-1.0,
        point_units=f"{units:<4s}"[:4],
    )
    frames = []
    for t in range(T):
        pts = np.zeros((m, 5), dtype=np.float32)
        xyz = capture.markers[t]
        ok = np.all(np.isfinite(xyz), axis=1)
        pts[ok, :3] = xyz[ok] * scale
        pts[~ok, 3] = -1.0
        pts[~ok, 4] = -1.0
        ana = capture.analog[t * apf : (t + 1) * apf].T.astype(np.float32) if k else np.zeros((0, 0), np.float32)
        frames.append((pts, ana))
    w.add_frames(frames)
    w.set_point_labels(list(capture.marker_names))
    if k:
        w.set_analog_labels(list(capture.analog_names))
        w.set_analog_scales(np.ones(k))
        w.set_analog_offsets(np.zeros(k, dtype=np.int16))
        # C3D strings are bytes: units in ASCII ("N·m" -> "N.m"), eight characters a channel
        ascii_units = [u.replace("·", ".").encode("ascii", "replace").decode() for u in capture.analog_units]
        units_param = [f"{u:<8s}"[:8] for u in ascii_units]
        grp = w.get("ANALOG")
        grp.set_str("UNITS", "analog units", "".join(units_param), 8, k)
    tmp = Path(str(path) + ".tmp")
    with open(tmp, "wb") as fh:
        w.write(fh)
    os.replace(tmp, path)
