"""A plain forward-kinematics loop, one joint and one frame at a time, written from the definitions
only (no precomputed Rodrigues terms, levels or frame-last layouts), for the tests to hold the fast
batched paths of solver.kinematics against.

Link i's frame: T_world_link_i = T_world_parent (T_world_root for parents[i] = -1) @ offsets[i] @
Rot(axes[i], θ_i), Rot by Rodrigues' formula R = I + sin θ [a] + (1 − cos θ) [a]².  The spatial
Jacobian's column j (eq. 2): (a_j, p_j × a_j) in the world with a_j the world hinge axis and p_j the
joint origin; J_i = Γ(r) J S_i (eq. 4).
"""

from __future__ import annotations

import numpy as np


def _rotation(axis, angle):
    a = np.asarray(axis, float)
    A = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(angle) * A + (1.0 - np.cos(angle)) * (A @ A)
    return T


def reference_frames(model, theta, root=None):
    """T_world_link (n, 4, 4) for one configuration theta (n,), root T_world_root (4, 4) or None."""
    root = np.eye(4) if root is None else np.asarray(root, float)
    frames = np.empty((model.n, 4, 4))
    for i in range(model.n):
        parent = root if model.parents[i] < 0 else frames[model.parents[i]]
        frames[i] = parent @ model.offsets[i] @ _rotation(model.axes[i], theta[i])
    return frames


def reference_spatial_jacobian(model, theta, root=None):
    """J (6, n): column j the world twist (ω, v at the world origin) of link j for θ̇_j = 1."""
    frames = reference_frames(model, theta, root)
    J = np.empty((6, model.n))
    for j in range(model.n):
        a = frames[j][:3, :3] @ model.axes[j]  # Rot(a, θ) leaves a fixed
        p = frames[j][:3, 3]
        J[:3, j], J[3:, j] = a, np.cross(p, a)
    return J


def reference_point_jacobian(model, theta, link, point, root=None):
    """J_i (3, n) of the world point ``point`` on link ``link``: columns a_j × (r − p_j) of its ancestors."""
    frames = reference_frames(model, theta, root)
    J = np.zeros((3, model.n))
    j = link
    while j >= 0:
        a = frames[j][:3, :3] @ model.axes[j]
        J[:, j] = np.cross(a, np.asarray(point, float) - frames[j][:3, 3])
        j = model.parents[j]
    return J
