"""Marker inverse kinematics: joint angles θ(t) and the root pose T_world_root(t) from markers (§3.2).

Per frame, minimise ``Σ_k |x_k(θ, T_world_root) − x̂_k|²`` over the markers seen in that frame by
damped Gauss–Newton (Levenberg–Marquardt) with analytic Jacobians: a marker on link i moves with
``J_i`` (eq. 4) for θ and with ``Γ(x_k)`` for a world-frame twist of the root, updated as
``T_world_root ← exp([δ]^) T_world_root``; joint limits are enforced by projection.

All frames are solved at once, vectorised, in chunks.  Warm start along time is a time pyramid:
frames at stride 64 are solved first from a rigid fit of the rest posture, then strides 16, 4, 1,
each starting from the nearest frame solved at the coarser stride.  A frame is flagged when fewer
than ``min_markers`` markers are seen, or its RMS residual exceeds ``max_residual``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kinematics import _world_poses
from .markerset import marker_positions
from .spatial import rigid_fit, twist_exp

__all__ = ["IKResult", "solve_ik"]


@dataclass
class IKResult:
    """theta (T, n), root (T, 4, 4) T_world_root, residual_mm (T,) RMS over seen markers,
    markers_seen (T,), flagged (T,) bool with ``flagged_frames`` listing them, success (no frame
    flagged), message."""

    theta: np.ndarray
    root: np.ndarray
    residual_mm: np.ndarray
    markers_seen: np.ndarray
    flagged: np.ndarray
    success: bool
    message: str
    iterations: int

    @property
    def flagged_frames(self):
        return np.flatnonzero(self.flagged)


def _column_groups(model, links):
    """Markers grouped by finger chain, with the columns their Jacobian rows can be non-zero in
    (root twist, then θ of the ancestors of their links; J_ik = 0 off the path to the marker).

    A marker group whose columns are a subset of another's joins it (so a finger's markers form one
    group).  Returns ``[(rows, joints, mask (r, q), runs)]`` where ``runs`` are the contiguous column
    ranges of the group as ``(start in JᵀJ, start in the group block, length)``.
    """
    sets = {}
    for l in np.unique(links):
        joints = np.flatnonzero(model.ancestors[l]) if l >= 0 else np.zeros(0, np.int64)
        sets[int(l)] = set(joints.tolist())
    owner = {}
    for l in sorted(sets, key=lambda l: -len(sets[l])):
        owner[l] = next((o for o in owner.values() if o != l and sets[l] <= sets[o]), l)
    groups = []
    for o in dict.fromkeys(owner[l] for l in sets):
        rows = np.flatnonzero(np.isin(links, [l for l in sets if owner[l] == o]))
        joints = np.array(sorted(sets[o]), dtype=np.int64)
        mask = np.array([[links[r] >= 0 and model.ancestors[links[r], j] for j in joints] for r in rows],
                        dtype=float).reshape(len(rows), len(joints))
        cols = np.concatenate([np.arange(6), 6 + joints])
        breaks = np.flatnonzero(np.diff(cols) != 1) + 1
        starts = np.concatenate([[0], breaks])
        lengths = np.diff(np.concatenate([starts, [len(cols)]]))
        runs = [(int(cols[a]), int(a), int(n)) for a, n in zip(starts, lengths)]
        groups.append((rows, joints, mask, runs))
    return groups


def _predict(model, links, offsets, theta, root):
    """Marker positions ``(m, 3, T)`` (frame-last) and the pass's joint origins P and axes A."""
    W, P, A = _world_poses(model, theta, root)
    on_root = links < 0
    li = np.maximum(links, 0)
    R_root = np.ascontiguousarray(root[:, :3, :3].transpose(2, 1, 0))            # [r, c, t] = R[c, r]
    Wm = np.where(on_root[:, None, None, None], R_root[None], W[li])
    Pm = np.where(on_root[:, None, None], root[:, :3, 3].T[None], P[li])
    return np.einsum("krct,kr->kct", Wm, offsets) + Pm, P, A                     # x = R off + p


def _group_jacobian(x, P, A, joints, mask):
    """Jacobian of markers x ``(r, 3, T)`` w.r.t. (root twist, θ of ``joints``): ``(T, 3r, 6 + q)``.
    Root: ẋ = v − x × ω = Γ(x) φ; joint j: a_j × (x − p_j) (eq. 4) where mask (r, q) says j moves
    the marker's link, else 0."""
    r, _, T = x.shape
    q = len(joints)
    J = np.zeros((r, 3, 6 + q, T))
    J[:, 0, 1], J[:, 0, 2] = x[:, 2], -x[:, 1]                                    # −[x]
    J[:, 1, 0], J[:, 1, 2] = -x[:, 2], x[:, 0]
    J[:, 2, 0], J[:, 2, 1] = x[:, 1], -x[:, 0]
    J[:, 0, 3] = J[:, 1, 4] = J[:, 2, 5] = 1.0
    if q:
        a = A[joints][None]                                                       # (1, q, 3, T)
        d = (x[:, None] - P[joints][None]) * mask[:, :, None, None]              # (r, q, 3, T)
        J[:, 0, 6:] = a[:, :, 1] * d[:, :, 2] - a[:, :, 2] * d[:, :, 1]
        J[:, 1, 6:] = a[:, :, 2] * d[:, :, 0] - a[:, :, 0] * d[:, :, 2]
        J[:, 2, 6:] = a[:, :, 0] * d[:, :, 1] - a[:, :, 1] * d[:, :, 0]
    return np.ascontiguousarray(J.transpose(3, 0, 1, 2)).reshape(T, 3 * r, 6 + q)


def _gauss_newton(model, links, offsets, seen, target, theta, root, iters, damping):
    """LM steps on one batch of frames; the normal equations JᵀJ are assembled per marker group on
    the non-zero columns only.  Returns (theta, root, rms)."""
    T, N = len(theta), 6 + model.n
    lo, hi = model.limits[:, 0], model.limits[:, 1]
    reg = np.concatenate([np.full(6, 1e-9), np.full(model.n, 1e-6)])
    groups = _column_groups(model, links)
    w = np.repeat(seen, 3, axis=1).astype(float)                                  # (T, 3m) row weights
    for _ in range(iters):
        x, P, A = _predict(model, links, offsets, theta, root)
        e = np.where(seen[..., None], target - x.transpose(2, 0, 1), 0.0)         # (T, m, 3)
        JTJ = np.zeros((T, N, N))
        g = np.zeros((T, N))
        for rows, joints, mask, runs in groups:
            Jg = _group_jacobian(x[rows], P, A, joints, mask)
            Jw = Jg * w[:, (3 * rows[:, None] + np.arange(3)).reshape(-1), None]
            B = np.swapaxes(Jw, 1, 2) @ Jg
            b = (e[:, rows].reshape(T, 1, -1) @ Jw)[:, 0]
            for ca, ga, na in runs:                     # contiguous column runs: views, no fancy indexing
                g[:, ca:ca + na] += b[:, ga:ga + na]
                for cb, gb, nb in runs:
                    JTJ[:, ca:ca + na, cb:cb + nb] += B[:, ga:ga + na, gb:gb + nb]
        diag = np.einsum("tii->ti", JTJ)
        Amat = JTJ + (damping * diag + reg)[:, :, None] * np.eye(N)
        delta = np.linalg.solve(Amat, g[..., None])[..., 0]
        root = twist_exp(delta[:, :6]) @ root
        theta = np.clip(theta + delta[:, 6:], lo, hi)
    x, _, _ = _predict(model, links, offsets, theta, root)
    d2 = np.where(seen, np.sum((target - x.transpose(2, 0, 1)) ** 2, axis=-1), 0.0)
    rms = np.sqrt(d2.sum(axis=1) / np.maximum(seen.sum(axis=1), 1))
    return theta, root, rms


def solve_ik(model, marker_set, capture, *, theta0=None, iterations=(10, 3, 2, 1), chunk=2048,
             min_markers=None, max_residual=0.005, damping=1e-3):
    """θ(t) and T_world_root(t) for every frame of ``capture`` from the markers of ``marker_set``.

    theta0 ``(n,)``: the starting posture of the coarsest level (default: mid-range flexion 0, i.e.
    zeros clipped to the limits).  iterations: LM steps at strides 64, 16, 4, 1.  min_markers: fewer
    seen markers flag the frame (default: enough for 6 + n unknowns, ⌈(6 + n) / 3⌉ + 1).
    max_residual (m): a larger RMS residual flags the frame.
    """
    marker_set.check(model, capture)
    cols = marker_set.indices_in(capture)
    target_all = capture.markers[:, cols]                                         # (T, m, 3)
    seen_all = np.all(np.isfinite(target_all), axis=-1)
    target_all = np.where(seen_all[..., None], target_all, 0.0)
    T = len(capture.times)
    n = model.n
    links = np.array(marker_set.links)
    offsets = marker_set.offsets
    if min_markers is None:
        min_markers = -(-(6 + n) // 3) + 1
    theta0 = np.clip(np.zeros(n) if theta0 is None else np.asarray(theta0, float), *model.limits.T)
    nominal = marker_positions(model, marker_set, theta0)                          # (m, 3)

    theta = np.tile(theta0, (T, 1))
    root = np.tile(np.eye(4), (T, 1, 1))
    rms = np.full(T, np.nan)
    solved = np.zeros(T, bool)
    total = 0
    strides = (64, 16, 4, 1)
    for stride, iters in zip(strides, iterations):
        idx = np.flatnonzero((np.arange(T) % stride == 0) & ~solved)
        if stride == strides[0]:
            root[idx] = rigid_fit(np.broadcast_to(nominal, (len(idx),) + nominal.shape), target_all[idx],
                                  seen_all[idx].astype(float))
        else:
            src = np.flatnonzero(solved)
            near = src[np.clip(np.searchsorted(src, idx), 0, len(src) - 1)]
            prev = src[np.clip(np.searchsorted(src, idx) - 1, 0, len(src) - 1)]
            near = np.where(np.abs(prev - idx) < np.abs(near - idx), prev, near)
            theta[idx], root[idx] = theta[near], root[near]
        for s in range(0, len(idx), chunk):
            b = idx[s:s + chunk]
            theta[b], root[b], rms[b] = _gauss_newton(model, links, offsets, seen_all[b], target_all[b],
                                                      theta[b], root[b], iters, damping)
        solved[idx] = True
        total += iters
    seen_count = seen_all.sum(axis=1)
    flagged = (seen_count < min_markers) | ~(rms <= max_residual)
    k = int(flagged.sum())
    msg = (f"solved {T} frames, RMS residual median {np.nanmedian(rms) * 1e3:.3f} mm" if k == 0 else
           f"{k} of {T} frames flagged (fewer than {min_markers} markers seen or RMS residual above "
           f"{max_residual * 1e3:g} mm): frames {', '.join(map(str, np.flatnonzero(flagged)[:10]))}"
           f"{' ...' if k > 10 else ''}")
    return IKResult(theta=theta, root=root, residual_mm=rms * 1e3, markers_seen=seen_count, flagged=flagged,
                    success=k == 0, message=msg, iterations=total)
