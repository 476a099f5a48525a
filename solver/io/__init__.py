"""Capture file readers (no Blender), one module a format, all -> one :class:`~solver.capture.Capture`.

C3D (:mod:`.c3d_file`), Qualisys TSV (:mod:`.tsv`), TRC (:mod:`.trc`), Vicon Nexus CSV
(:mod:`.nexus_csv`), plain marker and force/torque CSV (:mod:`.csv_file`), BVH (:mod:`.bvh`).
"""

from __future__ import annotations

import inspect
from pathlib import Path

from ..capture import Capture
from ..errors import IcapError, warn_issues
from .bvh import BVHSkeleton, bvh_local_rotations, read_bvh
from .c3d_file import read_c3d, write_c3d
from .checks import decode_text, flag_implausible_spread
from .csv_file import FT_CHANNELS, read_csv, write_ft_csv, write_marker_csv
from .nexus_csv import looks_like_nexus, read_nexus_csv, write_nexus_csv
from .trc import looks_like_trc, read_trc, write_trc
from .tsv import looks_like_tsv, read_tsv, write_tsv

__all__ = [
    "FT_CHANNELS",
    "BVHSkeleton",
    "bvh_local_rotations",
    "read_bvh",
    "read_c3d",
    "read_capture",
    "read_csv",
    "read_nexus_csv",
    "read_trc",
    "read_tsv",
    "reader_for",
    "write_c3d",
    "write_ft_csv",
    "write_marker_csv",
    "write_nexus_csv",
    "write_trc",
    "write_tsv",
]

_BY_EXTENSION = {".c3d": read_c3d, ".bvh": read_bvh, ".tsv": read_tsv, ".trc": read_trc}


def reader_for(path):
    """The reader of a file: by extension (.c3d, .bvh, .tsv, .trc), else by content (.csv, .txt and others:
    a Nexus block name, ``PathFileType``, a QTM header key, ``HIERARCHY``, the C3D key byte, else plain CSV)."""
    path = Path(path)
    reader = _BY_EXTENSION.get(path.suffix.lower())
    if reader is not None:
        return reader
    head = path.read_bytes()[:4096]
    if len(head) > 1 and head[1] == 0x50 and path.suffix.lower() not in (".csv", ".txt"):
        return read_c3d
    text, _ = decode_text(head)
    for looks, reader in ((looks_like_nexus, read_nexus_csv), (looks_like_trc, read_trc), (looks_like_tsv, read_tsv)):
        if looks(text):
            return reader
    if text.lstrip().startswith("HIERARCHY"):
        return read_bvh
    if path.suffix.lower() in (".csv", ".txt"):
        return read_csv
    raise IcapError(f"{path}: not a capture file icap can read (C3D, TSV, TRC, BVH or CSV)")


def read_capture(path: str | Path, **options) -> Capture:
    """Read a capture file (see :func:`reader_for` for how its format is chosen) into a Capture.

    Options go to the reader: ``read_bvh(scale=, up=)``, ``read_tsv(units=)``, ``read_trc(units=)``,
    ``read_csv(units=, force_units=, torque_units=, rate=)``.  IcapError naming the file when it is
    missing, empty, of an unknown kind, or damaged, or when an option does not apply to its reader.
    """
    path = Path(path)
    if not path.is_file():
        raise IcapError(f"{path}: no such capture file")
    if path.stat().st_size == 0:
        raise IcapError(f"{path}: the file is empty")
    reader = reader_for(path)
    try:
        inspect.signature(reader).bind(path, **options)
    except TypeError as e:
        raise IcapError(f"{path}: bad option for {reader.__name__}: {e}") from None
    capture = flag_implausible_spread(reader(path, **options))
    warn_issues(capture.issues)
    return capture
