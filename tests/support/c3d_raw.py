"""An independent, minimal C3D reader for tests, written from the C3D manual with ``struct`` only.

It is deliberately separate from ``solver.io`` (no shared code): it reads the header words, the
parameter records and single samples, so that tests can compare the solver's Capture against what
the file's own bytes state.

C3D layout used: 512-byte blocks; header word 1 = parameter block number (low byte) and 0x50; word 2
points; word 3 analog words per frame; words 4/5 first/last frame; words 7-8 float scale; word 9 data
block; word 10 analog samples per channel per frame; words 11-12 float frame rate.  The parameter
section starts with 4 bytes (byte 3: 84 Intel, 85 DEC, 86 MIPS); each record: signed name length,
signed group id (negative for a group), name, int16 offset to the next record (0 ends), then for a
parameter: type (-1 char, 1 byte, 2 int16, 4 float), ndims, dims, data.
"""

from __future__ import annotations

import struct

PROCESSOR_INTEL, PROCESSOR_DEC, PROCESSOR_MIPS = 84, 85, 86


def _float(raw4, proc):
    if proc == PROCESSOR_MIPS:
        return struct.unpack(">f", raw4)[0]
    if proc == PROCESSOR_DEC:
        if raw4[1] & 0x7F == 0 and raw4[0] & 0x80 == 0:  # DEC exponent zero: value 0
            return 0.0
        return struct.unpack("<f", raw4[2:4] + raw4[0:2])[0] / 4.0
    return struct.unpack("<f", raw4)[0]


def _int16(raw2, proc):
    return struct.unpack(">h" if proc == PROCESSOR_MIPS else "<h", raw2)[0]


class RawC3D:
    """header: dict of the header words; params: {(GROUP, NAME): (type, dims, values)} where values is a
    list of numbers or (for char data) a list of strings right-stripped of blanks and NULs."""

    def __init__(self, path):
        self.path = path
        with open(path, "rb") as fh:
            self.data = fh.read()
        d = self.data
        self.param_start = 512 * (d[0] - 1)
        self.proc = d[self.param_start + 3]
        p = self.proc
        h = {}
        h["points"] = struct.unpack(">H" if p == PROCESSOR_MIPS else "<H", d[2:4])[0]
        h["analog_words"] = struct.unpack(">H" if p == PROCESSOR_MIPS else "<H", d[4:6])[0]
        h["first"] = struct.unpack(">H" if p == PROCESSOR_MIPS else "<H", d[6:8])[0]
        h["last"] = struct.unpack(">H" if p == PROCESSOR_MIPS else "<H", d[8:10])[0]
        h["scale"] = _float(d[12:16], p)
        h["data_block"] = struct.unpack(">H" if p == PROCESSOR_MIPS else "<H", d[16:18])[0]
        h["apf"] = struct.unpack(">H" if p == PROCESSOR_MIPS else "<H", d[18:20])[0]
        h["rate"] = _float(d[20:24], p)
        self.header = h
        self.params = self._parse_params()

    def _parse_params(self):
        d, p = self.data, self.proc
        end = 512 * (self.header["data_block"] - 1)  # the section may run past its block count
        groups, out, pos = {}, {}, self.param_start + 4
        records = []
        while pos < end:
            nlen = abs(struct.unpack("b", d[pos : pos + 1])[0])
            gid = struct.unpack("b", d[pos + 1 : pos + 2])[0]
            if nlen == 0:
                break
            name = d[pos + 2 : pos + 2 + nlen].decode("latin-1").upper()
            q = pos + 2 + nlen
            offset = _int16(d[q : q + 2], p)
            if gid < 0:
                groups[-gid] = name
            else:
                records.append((gid, name, q + 2))
            if offset == 0:
                break
            pos = q + offset
        for gid, name, q in records:
            key = (groups.get(gid, "?"), name)
            if key in out:
                continue  # declared twice: the first counts
            typ = struct.unpack("b", d[q : q + 1])[0]
            ndims = d[q + 1]
            dims = list(d[q + 2 : q + 2 + ndims])
            q += 2 + ndims
            n = 1
            for x in dims:
                n *= x
            if typ == -1:
                text = d[q : q + n].decode("latin-1")
                if len(dims) <= 1:
                    vals = [text.replace("\x00", " ").strip()]
                else:
                    w = dims[0]
                    vals = [text[i : i + w].replace("\x00", " ").strip() for i in range(0, n, w)]
            elif typ == 1:
                vals = list(struct.unpack(f"{n}b", d[q : q + n]))
            elif typ == 2:
                vals = [_int16(d[q + 2 * i : q + 2 * i + 2], p) for i in range(n)]
            elif typ == 4:
                vals = [_float(d[q + 4 * i : q + 4 * i + 4], p) for i in range(n)]
            else:
                continue
            out[key] = (typ, dims, vals)
        return out

    def get(self, group, name, default=None):
        v = self.params.get((group, name))
        return default if v is None else v[2]

    def labels(self, group):
        """GROUP:LABELS followed by LABELS2, LABELS3, ..."""
        out = list(self.get(group, "LABELS", []))
        i = 2
        while (group, f"LABELS{i}") in self.params:
            out += self.get(group, f"LABELS{i}")
            i += 1
        return out

    @property
    def is_float(self):
        return self.header["scale"] < 0

    def point_sample(self, frame, point):
        """(x, y, z, word4) of one point in one frame (0-based), in the file's units (scale applied)."""
        h = self.header
        w = 4 if self.is_float else 2
        frame_bytes = (4 * h["points"] + h["analog_words"]) * w
        at = 512 * (h["data_block"] - 1) + frame * frame_bytes + point * 4 * w
        raw = self.data[at : at + 4 * w]
        if self.is_float:
            return tuple(_float(raw[4 * i : 4 * i + 4], self.proc) for i in range(4))
        scale = abs(self.get("POINT", "SCALE", [h["scale"]])[0])
        v = [_int16(raw[2 * i : 2 * i + 2], self.proc) for i in range(4)]
        return v[0] * scale, v[1] * scale, v[2] * scale, v[3]

    def analog_raw(self, frame, sample, channel):
        """The stored value of one analog sample (signed int16 or float), before offset and scale."""
        h = self.header
        w = 4 if self.is_float else 2
        frame_bytes = (4 * h["points"] + h["analog_words"]) * w
        k = h["analog_words"] // h["apf"]
        at = 512 * (h["data_block"] - 1) + frame * frame_bytes + 4 * h["points"] * w + (sample * k + channel) * w
        raw = self.data[at : at + w]
        return _float(raw, self.proc) if self.is_float else _int16(raw, self.proc)


def _record(name, gid, body):
    name = name.encode("latin-1")
    return struct.pack("<bb", len(name), gid) + name + struct.pack("<h", len(body) + 2) + body


def _param_body(typ, dims, values):
    if typ == -1:
        if len(dims) == 1:
            data = values[0].encode("latin-1").ljust(dims[0], b" ")
        else:
            data = b"".join(v.encode("latin-1").ljust(dims[0], b" ")[: dims[0]] for v in values)
    else:
        fmt = {1: "b", 2: "h", 4: "f"}[typ]
        data = struct.pack(f"<{len(values)}{fmt}", *values)
    return struct.pack("<bB", typ, len(dims)) + bytes(dims) + data + b"\x00"


def write_raw_c3d(path, points, analog, params, *, scale, rate, apf=1, first=1):
    """Write an Intel C3D byte by byte: ``points`` (T, m, 4) stored words (x, y, z, residual word;
    int16 when scale > 0, float32 when scale < 0), ``analog`` (T * apf, k) stored samples (int16 or,
    with ``unsigned`` in params, uint16; float32 for float files), ``params`` {(GROUP, NAME): (type,
    dims, values)}.  Nothing is derived: the caller states every parameter the test needs."""
    T, m = len(points), len(points[0]) if len(points) else 0
    k = len(analog[0]) if len(analog) else 0
    groups = sorted({g for g, _ in params})
    gid = {g: i + 1 for i, g in enumerate(groups)}
    recs = b"".join(_record(g, -gid[g], b"\x00") for g in groups)
    recs += b"".join(_record(n, gid[g], _param_body(*v)) for (g, n), v in params.items())
    recs += b"\x00\x00"
    nblocks = (4 + len(recs) + 511) // 512
    section = (bytes([1, 0x50, nblocks, PROCESSOR_INTEL]) + recs).ljust(512 * nblocks, b"\x00")
    data_block = 2 + nblocks
    head = bytearray(512)
    head[0], head[1] = 2, 0x50
    struct.pack_into("<HHHHHfHHf", head, 2, m, k * apf, first, first + T - 1, 0, scale, data_block, apf, rate)
    is_float = scale < 0
    unsigned = params.get(("ANALOG", "FORMAT"), (None, None, [""]))[2][0].upper() == "UNSIGNED"
    body = bytearray()
    for t in range(T):
        for row in points[t]:  # a row given as bytes is written as it is
            body += row if isinstance(row, bytes) else struct.pack("<4f" if is_float else "<4h", *row)
        for s in range(apf):
            vals = analog[t * apf + s] if k else []
            body += struct.pack(f"<{k}{'f' if is_float else 'H' if unsigned else 'h'}", *vals)
    with open(path, "wb") as fh:
        fh.write(bytes(head) + section + bytes(body).ljust((len(body) + 511) // 512 * 512, b"\x00"))
