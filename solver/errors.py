"""The one error type of the library: every bad input the solver refuses raises :class:`IcapError`.

It is a ValueError, so code written against the earlier ValueErrors keeps working; the Blender
operators catch it once each and report its message (which names the file, field, object or joint).
"""

from __future__ import annotations

__all__ = ["IcapError"]


class IcapError(ValueError):
    """Bad input or an impossible request, with a message naming what is wrong and where."""
