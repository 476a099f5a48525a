"""The C3D header and parameter section, parsed leniently with numpy (no ``c3d`` package).

Layout (C3D manual, c3d.org): the file is 512-byte blocks.  Header block 1, 16-bit words: word 1 =
parameter block (byte 0) and key 0x50 (byte 1); word 2 points; word 3 analog samples per 3D frame (all
channels); words 4-5 first and last frame; words 7-8 scale (float); word 9 data block; word 10 analog
samples per channel per frame; words 11-12 frame rate (float); word 151 event count, words 153-188
event times, 189-197 display flags, 199-234 four-character labels.  Parameter section: 4 bytes (byte 3 =
processor 84 Intel, 85 DEC, 86 MIPS), then records: int8 name length (negative: locked), int8 group id
(negative: a group, positive: a parameter of that group), name, int16 offset to the next record, then
for a parameter int8 type (-1 char, 1 byte, 2 int16, 4 float), uint8 ndims, dims, data, description.

What the ``c3d`` package refuses is read here with a note in ``issues``: names and strings padded
with NUL bytes, a parameter declared twice (the first kept), a record whose offset runs past the
section (parsing stops there).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import IcapError
from .checks import decode_text

__all__ = ["PROCESSORS", "C3DHeader", "C3DParams", "Param", "parse_header", "parse_params"]

PROCESSORS = {84: "Intel", 85: "DEC", 86: "MIPS"}
MAX_PARAM_BLOCKS = 255


def dec_to_float(raw_u32):
    """IEEE values of DEC (VAX F) floats given as uint32 read little-endian: swap the 16-bit words and
    divide by 4 (exponent bias 128 and hidden bit 0.1f); DEC exponent 0 is 0."""
    raw = np.asarray(raw_u32, dtype=np.uint32)
    swapped = ((raw >> 16) | (raw << 16)).astype(np.uint32)
    out = swapped.view(np.float32).astype(np.float64) / 4.0
    out[(swapped & 0x7F800000) == 0] = 0.0
    return out


@dataclass
class _Codec:
    """How numbers are stored: byte order and float kind, from the processor type."""

    processor: int

    @property
    def order(self):
        return ">" if self.processor == 86 else "<"

    def ints(self, buf, dtype="i2"):
        return np.frombuffer(buf, dtype=self.order + dtype).astype(np.int64)

    def floats(self, buf):
        if self.processor == 85:
            return dec_to_float(np.frombuffer(buf, dtype="<u4"))
        return np.frombuffer(buf, dtype=self.order + "f4").astype(np.float64)


@dataclass
class Param:
    """One parameter: type (-1 char, 1 byte, 2 int16, 4 float), dims (file order, first fastest), raw bytes."""

    name: str
    type: int
    dims: tuple
    data: bytes
    codec: _Codec = field(repr=False)

    @property
    def count(self):
        return int(np.prod(self.dims)) if self.dims else 1

    def numbers(self, unsigned=False):
        """(n,) values as float64 (int16 as signed, or unsigned when asked), whatever the stored type."""
        if self.type == 4:
            return self.codec.floats(self.data[: len(self.data) // 4 * 4])
        if self.type == 2:
            return self.codec.ints(self.data[: len(self.data) // 2 * 2], "u2" if unsigned else "i2").astype(float)
        if self.type == 1:
            return np.frombuffer(self.data, dtype="u1" if unsigned else "i1").astype(float)
        return np.zeros(0)

    def number(self, default=None):
        v = self.numbers()
        return float(v[0]) if len(v) else default

    def strings(self):
        """Character data as a list of strings (one per column of a 2-D char array), NULs and blanks stripped."""
        if self.type != -1:
            return []
        if len(self.dims) <= 1:
            return [_clean(_text(self.data))]
        width = self.dims[0]
        n = int(np.prod(self.dims[1:]))
        return [_clean(_text(self.data[i * width : (i + 1) * width])) for i in range(n)]


def _text(raw):
    """A C3D string: ASCII by the spec; UTF-8 where a writer put it (ezc3d does), else as the text
    readers decode (:func:`checks.decode_text`)."""
    return decode_text(bytes(raw))[0]


def _i8(b):
    """A byte as a signed 8-bit integer."""
    return b - 256 if b > 127 else b


def _clean(s):
    return s.replace("\x00", " ").strip()


@dataclass
class C3DHeader:
    """The header block's fields (1-based frame numbers, scale < 0 means float data)."""

    param_block: int
    points: int
    analog_per_frame_total: int
    first_frame: int
    last_frame: int
    max_gap: int
    scale: float
    data_block: int
    analog_per_frame: int
    rate: float
    events: list


@dataclass
class C3DParams:
    """Groups by name -> {parameter name -> Param}; processor type; what was odd."""

    processor: int
    groups: dict
    issues: list

    def get(self, key):
        g, _, n = key.upper().partition(":")
        return self.groups.get(g, {}).get(n)

    def number(self, key, default=None):
        p = self.get(key)
        return default if p is None else p.number(default)

    def strings(self, key):
        p = self.get(key)
        return [] if p is None else p.strings()

    def string(self, key, default=""):
        s = self.strings(key)
        return " ".join(x for x in s if x) if s else default


def parse_header(path, head, processor):
    """The 512-byte header in the byte order of ``processor``; IcapError naming the file when it is not C3D."""
    if len(head) < 512:
        raise IcapError(f"{path}: not a C3D file (shorter than its 512-byte header)")
    if head[1] != 0x50:
        raise IcapError(f"{path}: not a C3D file (byte 2 of the header is {head[1]}, expected 80)")
    c = _Codec(processor)
    w = c.ints(head[:24], "u2")
    f = c.floats(head[:24])
    key, n_events = (int(v) for v in c.ints(head[298:302], "i2"))
    events = []
    if key == 12345 and 0 < n_events <= 18:  # word 150: 12345 when the header holds events
        times = c.floats(head[304:376])
        labels = head[396:468].decode("latin-1")
        for i in range(n_events):
            events.append((_clean(labels[4 * i : 4 * i + 4]), float(times[i]), ""))
    return C3DHeader(
        param_block=head[0],
        points=int(w[1]),
        analog_per_frame_total=int(w[2]),
        first_frame=int(w[3]),
        last_frame=int(w[4]),
        max_gap=int(w[5]),
        scale=float(f[3]),
        data_block=int(w[8]),
        analog_per_frame=int(w[9]),
        rate=float(f[5]),
        events=events,
    )


def parse_params(path, buf, start, data_start=0):
    """Parse the parameter section that begins at byte ``start`` of ``buf`` (the whole file).

    The section ends where its block count says or, when a writer undercounts, at ``data_start``
    (the first data byte), whichever is later."""
    if start < 512 or start + 4 > len(buf):
        raise IcapError(
            f"{path}: the header points the parameter section at byte {start}, outside the file "
            f"({len(buf)} bytes; damaged header)"
        )
    processor = buf[start + 3]
    if processor not in PROCESSORS:
        raise IcapError(
            f"{path}: unknown processor type {processor} in the parameter section (expected 84 Intel, "
            f"85 DEC or 86 MIPS; damaged file)"
        )
    codec = _Codec(processor)
    nblocks = buf[start + 2] or 1
    end = min(len(buf), max(start + 512 * nblocks, data_start))
    issues, names, groups = [], {}, {}
    pos = start + 4
    pending = []
    while pos + 2 <= end:
        nlen = abs(_i8(buf[pos]))
        gid = _i8(buf[pos + 1])
        if nlen == 0 or gid == 0:
            break
        rec = _record(buf, pos, nlen, end, codec)
        if rec is None:
            issues.append(
                f"{path}: a parameter record at byte {pos} runs past the parameter section; "
                f"the parameters after it are ignored"
            )
            break
        name, nxt, body = rec
        if gid < 0:
            names[-gid] = name
            groups.setdefault(name, {})
        else:
            pending.append((gid, name, body))
        if nxt == 0:
            break
        pos = nxt
    twice, orphans = [], []
    for gid, name, body in pending:
        group = names.get(gid)
        if group is None:
            orphans.append(name)
        elif name in groups[group]:
            twice.append(f"{group}:{name}")
        elif body is not None:
            groups[group][name] = body
    if twice:
        issues.append(
            f"{path}: {len(twice)} parameters are declared twice ({', '.join(sorted(set(twice))[:4])}"
            f"{', ...' if len(set(twice)) > 4 else ''}); the first declaration of each is used"
        )
    if orphans:
        issues.append(
            f"{path}: {len(orphans)} parameters belong to no declared group ({', '.join(orphans[:4])}); ignored"
        )
    return C3DParams(processor, groups, issues)


def _record(buf, pos, nlen, end, codec):
    """(name, next position or 0, Param or None for a group) of the record at ``pos``; None if it overflows."""
    name_end = pos + 2 + nlen
    if name_end + 2 > end:
        return None
    raw_name = bytes(buf[pos + 2 : name_end])
    name = _clean(raw_name.decode("latin-1")).upper()
    off = int(codec.ints(buf[name_end : name_end + 2], "i2")[0])
    nxt = name_end + off if off > 0 else 0
    if _i8(buf[pos + 1]) < 0:
        return name, nxt, None
    p = name_end + 2
    if p + 2 > end:
        return None
    ptype = _i8(buf[p])
    ndims = buf[p + 1]
    if ptype not in (-1, 1, 2, 4) or p + 2 + ndims > end:
        return name, nxt, None
    dims = tuple(int(d) for d in buf[p + 2 : p + 2 + ndims])
    size = abs(ptype) * (int(np.prod(dims)) if dims else 1)
    d0 = p + 2 + ndims
    if d0 + size > end:
        return None
    return name, nxt, Param(name, ptype, dims, bytes(buf[d0 : d0 + size]), codec)
