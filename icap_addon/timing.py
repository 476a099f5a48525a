"""Scene time of a take: the capture keeps its own rate for the solver; keys go on scene frames.

A take is anchored on its capture action: sample time t (s, the capture's clock) is at scene frame

    f(t) = frame0 + (t − t0) · fps                                                  (scene frames)

with frame0, t0 and fps stored on the action when it was imported (``icap_frame0``, ``icap_t0``,
``icap_fps``), so that moving Scene Start or changing the scene's rate later shifts nothing.  Keys go
on the scene's whole frames inside the take (values resampled, linearly, at those frames' times), or
on every capture sample at its fractional frame (``every_sample``).  Arrays: time on axis 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._solver import solver


@dataclass(frozen=True)
class Timing:
    """The anchor of a take in scene time: frame0 (scene frame of t0), t0 (s), fps (scene frames/s)."""

    frame0: float
    t0: float
    fps: float

    def frames(self, times):
        """Scene frames (fractional) of capture times (T,) -> (T,)."""
        return self.frame0 + (np.asarray(times, float) - self.t0) * self.fps

    def times(self, frames):
        """Capture times of scene frames (K,) -> (K,)."""
        return self.t0 + (np.asarray(frames, float) - self.frame0) / self.fps

    def key_frames(self, times, every_sample=False):
        """The frames to key a quantity sampled at ``times`` (T,) on: the whole scene frames inside
        [times[0], times[-1]] (at least one), or every sample's fractional frame."""
        f = self.frames(times)
        if every_sample:
            return f
        lo, hi = np.ceil(f[0] - 1e-6), np.floor(f[-1] + 1e-6)
        return np.arange(lo, max(hi, lo) + 1.0)

    def to_idprops(self, idblock):
        idblock["icap_frame0"], idblock["icap_t0"], idblock["icap_fps"] = self.frame0, self.t0, self.fps

    @classmethod
    def from_idprops(cls, idblock):
        try:
            return cls(float(idblock["icap_frame0"]), float(idblock["icap_t0"]), float(idblock["icap_fps"]))
        except KeyError:
            raise solver.IcapError(
                f"action {idblock.name!r} has no scene-time anchor (imported by an older iCap: import it again)"
            ) from None


def scene_fps(scene) -> float:
    """The scene's frame rate (frames/s), fps / fps_base."""
    return scene.render.fps / scene.render.fps_base


def resample(times, values, at):
    """Values (T, ...) sampled at ``times`` (T,), linearly interpolated at ``at`` (K,) -> (K, ...)
    (held at the ends)."""
    v = np.asarray(values, float)
    flat = v.reshape(len(v), -1)
    out = np.empty((len(at), flat.shape[1]))
    for j in range(flat.shape[1]):
        out[:, j] = np.interp(at, times, flat[:, j])
    return out.reshape((len(at),) + v.shape[1:])


def resample_poses(times, T_poses, at):
    """Rigid poses (T, 4, 4) at ``at`` (K,): positions linear, rotations by normalised quaternion
    interpolation (signs made continuous first) -> (K, 4, 4)."""
    T_poses = np.asarray(T_poses, float)
    q = solver.spatial.quaternion_from_matrix(T_poses[:, :3, :3])
    flip = np.cumprod(np.where(np.einsum("ki,ki->k", q[1:], q[:-1]) < 0, -1.0, 1.0))
    q[1:] *= flip[:, None]
    qi = resample(times, q, at)
    qi /= np.linalg.norm(qi, axis=1, keepdims=True)
    out = np.tile(np.eye(4), (len(at), 1, 1))
    out[:, :3, :3] = solver.spatial.matrix_from_quaternion(qi)
    out[:, :3, 3] = resample(times, T_poses[:, :3, 3], at)
    return out
