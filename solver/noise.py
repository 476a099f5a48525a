"""Noise levels measured from the capture itself (issue 15, item 1): the force sensor's, the contact
point's and the joint angles', and the joint-torque noise they make through eq. 2.

Every figure here is a robust estimate (median absolute deviations, so that a contact or a glitch in
the frames used does not inflate it):

- force: the covariance Σ_f (3, 3) and the offset b (3,) of a track's force over its quiet frames
  (no contact: before each onset and after each release);
- contact point: Σ_r (3, 3) from the high-pass residual of the located points during contact (second
  differences: for white noise var(x_{t+1} − 2x_t + x_{t−1}) = 6σ²);
- angles: σθ (n,) from the same second differences of θ;
- torque: with τ_j = J_jᵀ f = (f × a_j)·r + … (J_j = a_j × (r − p_j), eq. 4, a_j the joint's world
  axis), a force error δf and a point error δr give δτ_j = J_jᵀ δf + (f × a_j)ᵀ δr, so per frame

      var(δτ_j) = J_jᵀ Σ_f J_j + (f × a_j)ᵀ Σ_r (f × a_j)                          (frames in contact)

  and zero out of contact (the estimator sets τ = 0 there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "TrackNoise",
    "angle_noise",
    "force_noise",
    "point_noise",
    "torque_noise_variance",
    "robust_sigma",
]

MAD_TO_SIGMA = 1.4826  # σ = 1.4826 · MAD for a Gaussian


def robust_sigma(x, axis=0):
    """Robust standard deviation 1.4826 · median |x − median x| along ``axis``."""
    x = np.asarray(x, float)
    med = np.median(x, axis=axis, keepdims=True)
    return MAD_TO_SIGMA * np.median(np.abs(x - med), axis=axis)


@dataclass
class TrackNoise:
    """One track's measured noise: force_cov (3, 3) N², force_offset (3,) N (the quiet frames' median:
    a sensor not zeroed), point_cov (3, 3) m², quiet_frames (how many frames the force figures rest
    on), point_frames (likewise for the point)."""

    force_cov: np.ndarray
    force_offset: np.ndarray
    point_cov: np.ndarray
    quiet_frames: int
    point_frames: int

    @property
    def force_sigma(self):
        """(3,) N: the force noise's standard deviation per world axis."""
        return np.sqrt(np.diag(self.force_cov))


def _robust_cov(x):
    """(3, 3) covariance of x (N, 3) from its median-centred samples, with the diagonal from MADs and
    the correlations from the samples within 4 robust σ of the median (a contact left in the
    'quiet' frames does not inflate it)."""
    med = np.median(x, axis=0)
    sigma = robust_sigma(x) + 1e-300
    keep = np.all(np.abs(x - med) <= 4 * sigma, axis=1)
    y = (x[keep] - med) / sigma
    with np.errstate(invalid="ignore", divide="ignore"):  # an axis without noise
        corr = np.corrcoef(y.T) if keep.sum() > 3 else np.eye(3)
    corr = np.nan_to_num(corr, nan=0.0)
    np.fill_diagonal(corr, 1.0)
    return corr * np.outer(sigma, sigma), med


def force_noise(forces, quiet):
    """Σ_f (3, 3) and offset (3,) of forces (T, 3) over the frames of the bool mask ``quiet`` (T,)."""
    x = forces[quiet]
    if len(x) < 10:
        return None, None
    return _robust_cov(x)


def point_noise(points, contact):
    """Σ_r (3, 3) of the contact point from the second differences of points (T, 3) over runs of
    ``contact`` (T,) frames where it is located; (zeros, 0) when fewer than 10 such differences."""
    ok = contact & np.all(np.isfinite(points), axis=1)
    triple = ok[:-2] & ok[1:-1] & ok[2:]
    d2 = (points[2:] - 2 * points[1:-1] + points[:-2])[triple]
    if len(d2) < 10:
        return np.zeros((3, 3)), 0
    cov, _ = _robust_cov(d2)
    return cov / 6.0, len(d2)


def angle_noise(theta):
    """σθ (n,) rad: robust σ of the second differences of θ (T, n) over √6 (white noise; at capture
    rates the smooth motion's own second difference is far below it)."""
    if len(theta) < 3:
        return np.zeros(theta.shape[1])
    return robust_sigma(theta[2:] - 2 * theta[1:-1] + theta[:-2]) / np.sqrt(6.0)


def torque_noise_variance(J, axes, forces, noise):
    """var(δτ) (W, n) per frame of one track's contact: J (W, 3, n) its point Jacobian (eq. 4),
    axes (W, 3, n) the joints' world axes, forces (W, 3) the force on the hand, ``noise`` its
    :class:`TrackNoise` (see the module docstring for the formula)."""
    from_force = np.einsum("win,ij,wjn->wn", J, noise.force_cov, J)
    lever = np.cross(forces[:, :, None], axes, axis=1)  # (W, 3, n): f × a_j
    from_point = np.einsum("win,ij,wjn->wn", lever, noise.point_cov, lever)
    return from_force + from_point
