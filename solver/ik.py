"""Marker inverse kinematics: joint angles θ(t) and the root pose T_world_root(t) from markers (§3.2).

Per frame, minimise ``Σ_k |x_k(θ, T_world_root) − x̂_k|²`` over the markers seen in that frame by
damped Gauss–Newton (Levenberg–Marquardt) with analytic Jacobians: a marker on link i moves with
``J_i`` (eq. 4) for θ and with ``Γ(x_k)`` for a world-frame twist of the root, updated as
``T_world_root ← exp([δ]^) T_world_root``; joint limits are enforced by projection.

All frames are solved at once, vectorised, in chunks.  Warm start along time is a time pyramid: one
anchor frame per 64 (the one with the most markers seen) is solved first from a rigid fit of the rest
posture and from a flexed posture (the better fit is kept), then per 16, 4 and every frame, each
starting from the nearest frame already solved.  A frame that then fits much worse than the median
restarts from its neighbours' solutions (a few passes), which walks good solutions along time.  A joint that moves no marker
seen in a frame is held during that frame's solve and interpolated in time afterwards.  A frame is
flagged when fewer than ``min_markers`` markers are seen, or its RMS residual exceeds ``max_residual``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .markerset import marker_positions, place_markers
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


def _observed_joints(model, links, seen):
    """(T, n) whether joint j moves at least one marker seen in frame t (else θ_j is unobservable)."""
    moves = np.zeros((len(links), model.n), bool)
    moves[links >= 0] = model.ancestors[links[links >= 0]]
    return (seen.astype(np.int32) @ moves.astype(np.int32)) > 0


def _gauss_newton(model, links, offsets, seen, target, theta, root, iters, damping):
    """LM steps on one batch of frames; the normal equations JᵀJ are assembled per marker group on
    the non-zero columns only.  Unobserved joints are held (a stiff prior on their step).
    Returns (theta, root, rms)."""
    T, N = len(theta), 6 + model.n
    lo, hi = model.limits[:, 0], model.limits[:, 1]
    observed = _observed_joints(model, links, seen)
    reg = np.concatenate([np.full((T, 6), 1e-9), np.where(observed, 1e-6, 1e3)], axis=1)
    groups = _column_groups(model, links)
    w = np.repeat(seen, 3, axis=1).astype(float)                                  # (T, 3m) row weights
    weights = [w[:, (3 * rows[:, None] + np.arange(3)).reshape(-1), None] for rows, *_ in groups]
    for _ in range(iters):
        x, P, A = place_markers(model, links, offsets, theta, root)
        e = (target - x.transpose(2, 0, 1)) * seen[..., None]                     # (T, m, 3), 0 if unseen
        JTJ = np.zeros((T, N, N))
        g = np.zeros((T, N))
        for (rows, joints, mask, runs), wg in zip(groups, weights):
            Jg = _group_jacobian(x[rows], P, A, joints, mask)
            Jg *= wg                                                              # unseen rows out
            B = np.swapaxes(Jg, 1, 2) @ Jg
            b = (e[:, rows].reshape(T, 1, -1) @ Jg)[:, 0]
            for ca, ga, na in runs:                     # contiguous column runs: views, no fancy indexing
                g[:, ca:ca + na] += b[:, ga:ga + na]
                for cb, gb, nb in runs:
                    JTJ[:, ca:ca + na, cb:cb + nb] += B[:, ga:ga + na, gb:gb + nb]
        diag = JTJ.reshape(T, -1)[:, ::N + 1]                                     # a view of the diagonals
        diag *= 1.0 + damping
        diag += reg
        delta = np.linalg.solve(JTJ, g[..., None])[..., 0]
        root = twist_exp(delta[:, :6]) @ root
        theta = np.clip(theta + delta[:, 6:], lo, hi)
    x, _, _ = place_markers(model, links, offsets, theta, root)
    d2 = np.where(seen, np.sum((target - x.transpose(2, 0, 1)) ** 2, axis=-1), 0.0)
    rms = np.sqrt(d2.sum(axis=1) / np.maximum(seen.sum(axis=1), 1))
    return theta, root, rms


def solve_ik(model, marker_set, capture, *, theta0=None, iterations=(8, 3, 1, 1), chunk=2048,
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
    seen_count = seen_all.sum(axis=1)

    def solve(idx, iters):
        for s in range(0, len(idx), chunk):
            b = idx[s:s + chunk]
            theta[b], root[b], rms[b] = _gauss_newton(model, links, offsets, seen_all[b], target_all[b],
                                                      theta[b], root[b], iters, damping)

    def nearest_solved(idx):
        src = np.flatnonzero(solved)
        after = src[np.clip(np.searchsorted(src, idx), 0, len(src) - 1)]
        before = src[np.clip(np.searchsorted(src, idx) - 1, 0, len(src) - 1)]
        return np.where(np.abs(before - idx) < np.abs(after - idx), before, after)

    for stride, iters in zip(strides, iterations):
        # one frame per window of `stride` frames: the one with the most markers seen (anchors)
        window = np.arange(T) // stride
        score = np.where(solved, -1, seen_count) + 1e-3 * (np.arange(T) % stride == 0)
        order = np.lexsort((-score, window))
        first = np.concatenate([[True], window[order][1:] != window[order][:-1]])
        idx = np.sort(order[first & ~solved[order]])
        if stride == strides[0]:
            # coarsest level: a rigid fit of the rest posture, and a second start from a flexed one
            root[idx] = rigid_fit(np.broadcast_to(nominal, (len(idx),) + nominal.shape), target_all[idx],
                                  seen_all[idx].astype(float))
            solve(idx, iters)
            keep = (theta[idx].copy(), root[idx].copy(), rms[idx].copy())
            theta[idx] = np.clip(0.5 * (theta0 + model.limits[:, 1]), *model.limits.T)
            solve(idx, iters)
            better = ~(rms[idx] < keep[2])
            theta[idx[better]], root[idx[better]], rms[idx[better]] = (k[better] for k in keep)
        else:
            near = nearest_solved(idx)
            theta[idx], root[idx] = theta[near], root[near]
            solve(idx, iters)
        solved[idx] = True
        total += iters
    # Repair: a frame that fits much worse than its neighbours restarts from each of them.
    for _ in range(3):
        bad = np.flatnonzero(rms > max(3 * np.nanmedian(rms), 1e-3))
        if not len(bad):
            break
        for shift in (-1, 1):
            src = np.clip(bad + shift, 0, T - 1)
            old = theta[bad].copy(), root[bad].copy(), rms[bad].copy()
            theta[bad], root[bad] = theta[src], root[src]
            solve(bad, iterations[-1] + 2)
            worse = ~(rms[bad] < old[2])
            theta[bad[worse]], root[bad[worse]], rms[bad[worse]] = (o[worse] for o in old)
    # Joints no seen marker depends on are not determined by their frame: interpolate them in time.
    observed = _observed_joints(model, links, seen_all)
    for j in np.flatnonzero(~observed.all(axis=0)):
        ok = observed[:, j]
        if ok.any():
            theta[~ok, j] = np.interp(np.flatnonzero(~ok), np.flatnonzero(ok), theta[ok, j])
    flagged = (seen_count < min_markers) | ~(rms <= max_residual)
    k = int(flagged.sum())
    msg = (f"solved {T} frames, RMS residual median {np.nanmedian(rms) * 1e3:.3f} mm" if k == 0 else
           f"{k} of {T} frames flagged (fewer than {min_markers} markers seen or RMS residual above "
           f"{max_residual * 1e3:g} mm): frames {', '.join(map(str, np.flatnonzero(flagged)[:10]))}"
           f"{' ...' if k > 10 else ''}")
    return IKResult(theta=theta, root=root, residual_mm=rms * 1e3, markers_seen=seen_count, flagged=flagged,
                    success=k == 0, message=msg, iterations=total)
