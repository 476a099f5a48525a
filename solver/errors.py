"""The one error type of the library: every bad input the solver refuses raises :class:`IcapError`.

It is a ValueError, so code written against the earlier ValueErrors keeps working; the Blender
operators catch it once each and report its message (which names the file, field, object or joint).
Soft problems are listed in the ``issues`` of the result they concern and said as :class:`IcapWarning`
by the public entry points (read_capture, load_take, estimate_interaction, hand_angles_from_bvh).
"""

from __future__ import annotations

import warnings

__all__ = ["IcapError", "IcapWarning", "warn_issues"]


class IcapError(ValueError):
    """Bad input or an impossible request, with a message naming what is wrong and where."""


class IcapWarning(UserWarning):
    """A soft problem: the result is usable and lists it in its ``issues``, and it is said once as a
    warning too (``warnings.simplefilter("ignore", IcapWarning)`` silences them)."""


def warn_issues(issues, stacklevel=3):
    """Say each of a result's ``issues`` (str) as an :class:`IcapWarning`; returns ``issues``."""
    for message in issues:
        warnings.warn(IcapWarning(message), stacklevel=stacklevel)
    return issues
