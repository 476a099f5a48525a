"""C3D files (markers + analog channels) through the ``c3d`` package; nothing in the file is evaluated.

Markers: POINT:UNITS (mm, cm or m) scaled to metres, invalid samples (negative residual) as NaN.
Analog: ANALOG:SCALE, OFFSET and GEN_SCALE applied by ``c3d``; ANALOG:UNITS kept per channel.
FORCE_PLATFORM parameters, where present, go to ``Capture.meta["force_platforms"]``.
"""
from __future__ import annotations

import os
import struct
import warnings
from pathlib import Path

import numpy as np

from ..capture import Capture
from .checks import flag_flat_channels

__all__ = ["read_c3d", "write_c3d"]

_UNIT_SCALE = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "": 1e-3}


def _param(reader, name, kind):
    p = reader.get(name)
    if p is None:
        return None
    try:
        return getattr(p, kind)
    except (ValueError, struct.error, IndexError, AttributeError, TypeError):
        return None


def _strings(reader, name, count):
    v = _param(reader, name, "string_array")
    if v is None:
        return [""] * count
    v = [str(s).strip() for s in np.atleast_1d(v)]
    return (v + [""] * count)[:count]


def read_c3d(path, *, max_bytes_per_frame=None):
    """Read a C3D file into a :class:`Capture`.

    ValueError naming the file on a truncated or corrupt file, zero frames, or a header that declares
    more data than the file holds (so a damaged size field cannot make the reader allocate without bound).
    """
    import c3d

    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as fh, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            reader = c3d.Reader(fh)
        except Exception as e:       # the c3d package raises assorted errors on damaged headers
            raise ValueError(f"{path}: not a readable C3D file ({type(e).__name__}: {e})") from None
        T = int(reader.frame_count)
        m = int(reader.point_used)
        k = int(reader.analog_used)
        apf = int(reader.analog_per_frame) if k else 0
        if T <= 0:
            raise ValueError(f"{path}: the C3D file has zero frames")
        rate = float(reader.point_rate)
        if not (np.isfinite(rate) and rate > 0):
            raise ValueError(f"{path}: C3D point rate {rate} is not a positive number")
        word = 4 if reader.point_scale < 0 else 2
        declared = T * (m * 4 * word + k * apf * word)
        data_start = 512 * (int(reader.header.data_block) - 1)
        if declared > max(0, size - data_start) + 512:
            raise ValueError(f"{path}: the header declares {T} frames of {m} markers and {k} analog channels "
                             f"({declared} bytes) but the file holds only {size - data_start} bytes of data "
                             f"(truncated or corrupt)")
        points = np.empty((T, m, 5), dtype=float)
        analog = np.empty((T * apf, k), dtype=float)
        n = 0
        try:
            for i, (_, pts, ana) in enumerate(reader.read_frames(copy=False)):
                if i >= T:
                    break
                points[i] = pts
                if k:
                    analog[i * apf:(i + 1) * apf] = ana.T
                n = i + 1
        except Exception as e:
            raise ValueError(f"{path}: C3D data is damaged at frame {n + 1} of {T} ({type(e).__name__}: {e})") from None
        if n < T:
            raise ValueError(f"{path}: C3D file is truncated: {n} of {T} frames could be read")
        units = (_param(reader, "POINT:UNITS", "string_value") or "mm").strip().lower()
        if units not in _UNIT_SCALE:
            raise ValueError(f"{path}: unknown POINT:UNITS {units!r} (expected mm, cm or m)")
        xyz = points[..., :3] * _UNIT_SCALE[units]
        xyz[points[..., 3] < 0] = np.nan
        names = [str(s).strip() for s in reader.point_labels][:m]
        names += [f"marker{j}" for j in range(len(names), m)]
        a_names = [str(s).strip() for s in reader.analog_labels][:k]
        a_names += [f"analog{j}" for j in range(len(a_names), k)]
        meta = {"point_units": units, "first_frame": int(reader.first_frame),
                "reader_warnings": sorted({str(w.message).split(",")[0].strip() for w in caught})}
        used = _param(reader, "FORCE_PLATFORM:USED", "int16_value")
        if used:
            fp = {}
            for key in ("TYPE", "CORNERS", "ORIGIN", "CHANNEL", "CAL_MATRIX"):
                for kind in ("float_array", "int_array"):
                    v = _param(reader, f"FORCE_PLATFORM:{key}", kind)
                    if v is not None:
                        fp[key.lower()] = np.asarray(v).tolist()
                        break
            meta["force_platforms"] = dict(used=int(used), **fp)
        t0 = (int(reader.first_frame) - 1) / rate
        cap = Capture(times=t0 + np.arange(T) / rate, rate=rate, marker_names=names, markers=xyz,
                      analog_names=a_names, analog=analog, analog_rate=float(reader.analog_rate) if k else 0.0,
                      analog_units=_strings(reader, "ANALOG:UNITS", k), analog_start=t0, source=str(path),
                      meta=meta)
    flag_flat_channels(cap)
    return cap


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
        apf = int(round(ratio))
        if abs(ratio - apf) > 1e-9 or len(capture.analog) != T * apf:
            raise ValueError(f"write_c3d: {len(capture.analog)} analog samples at {capture.analog_rate} Hz do "
                             f"not fit {T} frames at {capture.rate} Hz")
    scale = 1.0 / _UNIT_SCALE[units]
    w = c3d.Writer(point_rate=float(capture.rate), analog_rate=float(capture.rate * apf) if k else 0.0,
                   point_scale=-1.0, point_units=f"{units:<4s}"[:4])
    frames = []
    for t in range(T):
        pts = np.zeros((m, 5), dtype=np.float32)
        xyz = capture.markers[t]
        ok = np.all(np.isfinite(xyz), axis=1)
        pts[ok, :3] = xyz[ok] * scale
        pts[~ok, 3] = -1.0
        pts[~ok, 4] = -1.0
        ana = capture.analog[t * apf:(t + 1) * apf].T.astype(np.float32) if k else np.zeros((0, 0), np.float32)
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
