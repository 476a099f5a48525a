"""Spatial algebra of rigid motion (notes §6.1): transforms, adjoints, twists and wrenches.

Conventions (decided once for the whole project; the README repeats them):

==================  ==========================================================================
units               SI: metres, seconds, newtons, radians
spatial velocity    φ = (ω, v), angular first; v is the velocity of the point at the frame origin
wrench              w = (τ, f), torque first; τ is the moment about the frame origin
transforms          ``T_a_b`` maps b coordinates to a coordinates; ``T_a_b @ T_b_c = T_a_c``
quaternions         (w, x, y, z), as Blender
arrays              leading axes are batch axes (time is axis 0); shapes in every docstring
world               z up, as Blender
==================  ==========================================================================

Every function accepts leading batch axes: a point of shape ``(..., 3)`` gives a skew matrix of shape
``(..., 3, 3)``, a transform ``(..., 4, 4)`` gives an adjoint ``(..., 6, 6)``, and so on.

The adjoint of ``T_a_b = [[R, p], [0, 1]]`` is

    Ad(T_a_b) = [[R, 0], [[p] R, R]],

twists (contravariant) transform as ``φ_a = Ad(T_a_b) φ_b`` and wrenches (covariant) so that power is
invariant, ``w_a · φ_a = w_b · φ_b``, which gives ``w_b = Ad(T_a_b)ᵀ w_a`` (the transpose maps the
other way, a to b, as in §7.1.2 where ``Adᵀ`` brings a world wrench into body coordinates).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "cross",
    "skew",
    "unskew",
    "make_transform",
    "invert_transform",
    "rotation_about_axis",
    "adjoint",
    "transform_twist",
    "transform_wrench",
    "gamma",
    "spatial_cross",
    "transform_points",
    "is_rotation",
    "quaternion_from_matrix",
    "matrix_from_quaternion",
    "twist_exp",
    "rigid_fit",
]


_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[[0, 1, 2], [1, 2, 0], [2, 0, 1]] = 1.0
_LEVI_CIVITA[[0, 2, 1], [2, 1, 0], [1, 0, 2]] = -1.0


def cross(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """a × b for stacks of vectors ``(..., 3)``: (a × b)_i = ε_ijk a_j b_k (the same as np.cross, in one
    einsum: several times faster on the small stacks of a simulation step)."""
    return np.einsum("ijk,...j,...k->...i", _LEVI_CIVITA, a, b)


def skew(p: ArrayLike) -> np.ndarray:
    """[p]: the skew-symmetric matrix with ``[p] x = p × x``.  ``(..., 3) -> (..., 3, 3)``."""
    p = np.asarray(p, dtype=float)
    out = np.zeros(p.shape + (3,))
    out[..., 0, 1] = -p[..., 2]
    out[..., 0, 2] = p[..., 1]
    out[..., 1, 0] = p[..., 2]
    out[..., 1, 2] = -p[..., 0]
    out[..., 2, 0] = -p[..., 1]
    out[..., 2, 1] = p[..., 0]
    return out


def unskew(S: ArrayLike) -> np.ndarray:
    """The vector p of a skew matrix [p] (its skew-symmetric part).  ``(..., 3, 3) -> (..., 3)``."""
    S = np.asarray(S, dtype=float)
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]], axis=-1
    )


def make_transform(R: ArrayLike | None = None, p: ArrayLike | None = None) -> np.ndarray:
    """The homogeneous transform ``[[R, p], [0, 1]]``.  R ``(..., 3, 3)``, p ``(..., 3)`` -> ``(..., 4, 4)``.

    Either may be omitted (identity rotation, zero translation); leading axes broadcast.
    """
    R = np.eye(3) if R is None else np.asarray(R, dtype=float)
    p = np.zeros(3) if p is None else np.asarray(p, dtype=float)
    batch = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    T = np.zeros(batch + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def invert_transform(T: ArrayLike) -> np.ndarray:
    """``T_b_a`` from ``T_a_b``: ``[[Rᵀ, -Rᵀ p], [0, 1]]``.  ``(..., 4, 4) -> (..., 4, 4)``."""
    T = np.asarray(T, dtype=float)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def transform_points(T_a_b: ArrayLike, x_b: ArrayLike) -> np.ndarray:
    """Points in a coordinates from b coordinates: ``x_a = R x_b + p``.

    T_a_b ``(..., 4, 4)``, x_b ``(..., 3)`` -> ``(..., 3)`` (leading axes broadcast).
    """
    T_a_b = np.asarray(T_a_b, dtype=float)
    x_b = np.asarray(x_b, dtype=float)
    return np.einsum("...ij,...j->...i", T_a_b[..., :3, :3], x_b) + T_a_b[..., :3, 3]


def rotation_about_axis(axis: ArrayLike, angle: ArrayLike) -> np.ndarray:
    """Rodrigues: the rotation by ``angle`` about the unit ``axis``.

    axis ``(..., 3)`` (normalised here), angle ``(...)`` -> ``(..., 3, 3)``;
    ``R = I + sin θ [a] + (1 - cos θ) [a]²``.
    """
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.asarray(angle, dtype=float)
    K = skew(axis)
    s = np.sin(angle)[..., None, None]
    c = np.cos(angle)[..., None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def adjoint(T_a_b: ArrayLike) -> np.ndarray:
    """Ad(T_a_b) = ``[[R, 0], [[p] R, R]]``, maps twists in b to twists in a.  ``(..., 4, 4) -> (..., 6, 6)``."""
    T_a_b = np.asarray(T_a_b, dtype=float)
    R = T_a_b[..., :3, :3]
    Ad = np.zeros(T_a_b.shape[:-2] + (6, 6))
    Ad[..., :3, :3] = R
    Ad[..., 3:, 3:] = R
    Ad[..., 3:, :3] = skew(T_a_b[..., :3, 3]) @ R
    return Ad


def transform_twist(T_a_b: ArrayLike, phi_b: ArrayLike) -> np.ndarray:
    """φ_a = Ad(T_a_b) φ_b for a spatial velocity φ = (ω, v).  ``(..., 4, 4), (..., 6) -> (..., 6)``.

    Computed without forming Ad: ``ω_a = R ω_b``, ``v_a = R v_b + p × (R ω_b)``.
    """
    T_a_b = np.asarray(T_a_b, dtype=float)
    phi_b = np.asarray(phi_b, dtype=float)
    R, p = T_a_b[..., :3, :3], T_a_b[..., :3, 3]
    w = np.einsum("...ij,...j->...i", R, phi_b[..., :3])
    v = np.einsum("...ij,...j->...i", R, phi_b[..., 3:]) + np.cross(p, w)
    return np.concatenate([w, v], axis=-1)


def transform_wrench(T_a_b: ArrayLike, w_b: ArrayLike) -> np.ndarray:
    """w_a from w_b for a wrench w = (τ, f), keeping power invariant: ``w_a = Ad(T_a_b)⁻ᵀ w_b = Ad(T_b_a)ᵀ w_b``.

    ``(..., 4, 4), (..., 6) -> (..., 6)``: ``f_a = R f_b``, ``τ_a = R τ_b + p × f_a``.
    """
    T_a_b = np.asarray(T_a_b, dtype=float)
    w_b = np.asarray(w_b, dtype=float)
    R, p = T_a_b[..., :3, :3], T_a_b[..., :3, 3]
    f = np.einsum("...ij,...j->...i", R, w_b[..., 3:])
    tau = np.einsum("...ij,...j->...i", R, w_b[..., :3]) + np.cross(p, f)
    return np.concatenate([tau, f], axis=-1)


def gamma(r: ArrayLike) -> np.ndarray:
    """Γ(r) = ``([-r] I)``, a ``3 × 6`` matrix per point: ``ṙ = Γ(r) φ`` and ``w = Γ(r)ᵀ f``.

    ``(..., 3) -> (..., 3, 6)``; r and φ in the same frame, v of φ at that frame's origin.
    """
    r = np.asarray(r, dtype=float)
    G = np.zeros(r.shape[:-1] + (3, 6))
    G[..., :, :3] = -skew(r)
    G[..., :, 3:] = np.eye(3)
    return G


def spatial_cross(phi: ArrayLike) -> np.ndarray:
    """[φ] = ``[[[ω], 0], [[v], [ω]]]``, the spatial cross product of a twist.  ``(..., 6) -> (..., 6, 6)``."""
    phi = np.asarray(phi, dtype=float)
    W = skew(phi[..., :3])
    X = np.zeros(phi.shape[:-1] + (6, 6))
    X[..., :3, :3] = W
    X[..., 3:, 3:] = W
    X[..., 3:, :3] = skew(phi[..., 3:])
    return X


def is_rotation(R: ArrayLike, tol: float = 1e-6) -> bool:
    """Whether each ``(..., 3, 3)`` matrix is orthonormal with determinant +1 (to ``tol``).  -> ``(...)`` bool."""
    R = np.asarray(R, dtype=float)
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-1, -2))
    return (err <= tol) & (np.abs(np.linalg.det(R) - 1.0) <= tol) & np.isfinite(R).all(axis=(-1, -2))


def matrix_from_quaternion(q: ArrayLike) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z) (normalised here).  ``(..., 4) -> (..., 3, 3)``."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return R.reshape(q.shape[:-1] + (3, 3))


def quaternion_from_matrix(R: ArrayLike) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w ≥ 0 of a rotation matrix (Shepperd's method).
    ``(..., 3, 3) -> (..., 4)``."""
    R = np.asarray(R, dtype=float)
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    tr = np.trace(R, axis1=1, axis2=2)
    # Candidate 4|q_k|² for k = w, x, y, z; take the largest for stability.
    d = np.stack([1 + tr, 1 + 2 * R[:, 0, 0] - tr, 1 + 2 * R[:, 1, 1] - tr, 1 + 2 * R[:, 2, 2] - tr], axis=1)
    k = np.argmax(d, axis=1)
    s = 2.0 * np.sqrt(np.maximum(d[np.arange(len(k)), k], 1e-300))
    q = np.empty((len(k), 4))
    # Off-diagonal combinations: 4 w x = R21 - R12, 4 w y = R02 - R20, 4 w z = R10 - R01,
    # 4 x y = R01 + R10, 4 x z = R02 + R20, 4 y z = R12 + R21.
    wx, wy, wz = R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]
    xy, xz, yz = R[:, 0, 1] + R[:, 1, 0], R[:, 0, 2] + R[:, 2, 0], R[:, 1, 2] + R[:, 2, 1]
    rows = {
        0: (lambda m: (s[m] / 4, wx[m] / s[m], wy[m] / s[m], wz[m] / s[m])),
        1: (lambda m: (wx[m] / s[m], s[m] / 4, xy[m] / s[m], xz[m] / s[m])),
        2: (lambda m: (wy[m] / s[m], xy[m] / s[m], s[m] / 4, yz[m] / s[m])),
        3: (lambda m: (wz[m] / s[m], xz[m] / s[m], yz[m] / s[m], s[m] / 4)),
    }
    for key, row in rows.items():
        m = k == key
        if m.any():
            q[m] = np.stack(row(m), axis=1)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(batch + (4,))


def twist_exp(phi: ArrayLike) -> np.ndarray:
    """exp([φ]^) for twists φ = (ω, v): the rigid motion of unit time at that spatial velocity.

    ``(..., 6) -> (..., 4, 4)``; rotation by Rodrigues, translation ``V v`` with
    ``V = I + (1 − cos θ)/θ² [ω] + (θ − sin θ)/θ³ [ω]²``, θ = |ω| (series near θ = 0).
    """
    phi = np.asarray(phi, dtype=float)
    w, v = phi[..., :3], phi[..., 3:]
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = skew(w)
    K2 = K @ K
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th**2 / 6, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th**2 / 24, (1 - np.cos(ths)) / ths**2)
    c = np.where(small, 1.0 / 6 - th**2 / 120, (ths - np.sin(ths)) / ths**3)
    R = np.eye(3) + a * K + b * K2
    V = np.eye(3) + b * K + c * K2
    return make_transform(R, np.einsum("...ij,...j->...i", V, v))


def rigid_fit(x_b: ArrayLike, x_a: ArrayLike, weights: ArrayLike | None = None) -> np.ndarray:
    """T_a_b minimising Σ w |T_a_b x_b − x_a|² (Kabsch / Horn, SVD), batched.

    x_b, x_a ``(..., m, 3)`` corresponding points; weights ``(..., m)`` (0 for missing points; NaN
    points count as missing) -> ``(..., 4, 4)``.  Needs three non-collinear points with weight.
    """
    x_b = np.asarray(x_b, dtype=float)
    x_a = np.asarray(x_a, dtype=float)
    ok = np.all(np.isfinite(x_b), axis=-1) & np.all(np.isfinite(x_a), axis=-1)
    w = ok.astype(float) if weights is None else np.where(ok, weights, 0.0)
    xb, xa = np.where(ok[..., None], x_b, 0.0), np.where(ok[..., None], x_a, 0.0)
    wsum = np.maximum(w.sum(axis=-1, keepdims=True), 1e-300)[..., None]
    cb = (w[..., None] * xb).sum(axis=-2, keepdims=True) / wsum
    ca = (w[..., None] * xa).sum(axis=-2, keepdims=True) / wsum
    H = np.einsum("...m,...mi,...mj->...ij", w, xb - cb, xa - ca)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    p = ca[..., 0, :] - np.einsum("...ij,...j->...i", R, cb[..., 0, :])
    return make_transform(R, p)
