"""Capture file readers (no Blender): C3D, BVH, CSV markers, CSV force/torque -> one :class:`Capture`."""
from __future__ import annotations

from pathlib import Path

from .bvh import BVHSkeleton, bvh_local_rotations, read_bvh
from .c3d_file import read_c3d, write_c3d
from .csv_file import FT_CHANNELS, read_csv, write_ft_csv, write_marker_csv

__all__ = [
    "FT_CHANNELS",
    "BVHSkeleton",
    "bvh_local_rotations",
    "read_bvh",
    "read_c3d",
    "read_capture",
    "read_csv",
    "write_c3d",
    "write_ft_csv",
    "write_marker_csv",
]

_READERS = {".c3d": read_c3d, ".bvh": read_bvh, ".csv": read_csv, ".txt": read_csv}


def read_capture(path, **options):
    """Read a capture file (C3D, BVH or CSV, by extension, else by its first bytes) into a Capture.

    Options go to the reader: ``read_bvh(scale=, up=)``, ``read_csv(units=, force_units=,
    torque_units=, rate=)``.  ValueError naming the file when it is missing, empty, of an unknown kind,
    or damaged.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such capture file")
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: the file is empty")
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        head = path.read_bytes()[:512]
        if head.lstrip().startswith(b"HIERARCHY"):
            reader = read_bvh
        elif len(head) > 1 and head[1] == 0x50:          # C3D: byte 2 of the header is 0x50
            reader = read_c3d
        else:
            raise ValueError(f"{path}: not a capture file icap can read (C3D, BVH or CSV)")
    try:
        return reader(path, **options)
    except TypeError as e:
        raise ValueError(f"{path}: bad option for {reader.__name__}: {e}") from None
