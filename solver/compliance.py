"""Interaction trajectory estimation (notes §3.3, §3.4, §4.3, eq. 1, 2): contact tracks in, C(t) and
θr(t) = θ − C τ out.  This module starts with the measured contact: a track per sensor or finger."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ContactTrack"]


@dataclass
class ContactTrack:
    """A measured contact on link ``link``: ``forces`` (T, 3) the force ON the hand in world coordinates
    every frame (sensor noise included; never zeroed), ``points`` (T, 3) its world point of
    application, NaN where unknown (no contact, or too little force to locate it)."""

    link: int
    points: np.ndarray
    forces: np.ndarray
    name: str = ""

    def __post_init__(self):
        self.link = int(self.link)
        self.points = np.asarray(self.points, dtype=float)
        self.forces = np.asarray(self.forces, dtype=float)
        label = self.name or f"track on link {self.link}"
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ValueError(f"ContactTrack {label}: points have shape {self.points.shape}, expected (T, 3)")
        if self.forces.shape != self.points.shape:
            raise ValueError(f"ContactTrack {label}: forces have shape {self.forces.shape}, points "
                             f"{self.points.shape}; they must match (T, 3)")
        if not np.all(np.isfinite(self.forces)):
            raise ValueError(f"ContactTrack {label}: forces contain NaN or inf (frame "
                             f"{int(np.flatnonzero(~np.all(np.isfinite(self.forces), axis=1))[0])})")
