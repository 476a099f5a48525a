"""The marker IK's normal equations (§3.2): assembled from marker moments, solved in block-arrow form.

Every column X of the marker Jacobian J is a twist ξ_X = (ω_X, v_X) moving a marker k at y_k (about a
frame's centre o, y = x − o) with ``c_kX = ω_X × y_k + v_X``: a root rotation about world axis e_a
(``ẋ = v − x × ω``: rows ``Γ(x) = [−[x]  I]``) is (e_a, e_a × o), a root translation (0, e_a), joint j
(eq. 4: axis a_j through the origin p_j, ``c_kj = a_j × (x_k − p_j)``) is (a_j, (p_j − o) × a_j).
Over the markers X moves (all for the root; those beyond joint j) with weights w (1 when seen) and
moments ``m0 = Σ w``, ``m1 = Σ w y``, ``M2 = Σ w y yᵀ``, ``E = Σ e``, ``F = Σ y × e``:

* ``C_X = Σ c_kX = ω × m1 + m0 v`` and ``Y_X = Σ y × c_kX = ω tr M2 − M2 ω + m1 × v``;
* ``(JᵀJ)_XY = ξ_X · (Y_Y, C_Y)`` for Y moving a subset of X's markers (X a root column, or a joint
  on the path to Y's link), since u·(ω × y) = ω·(y × u); 0 for joints on different branches;
* ``(Jᵀe)_X = ω_X·F + v_X·E``.

The moments of all marker sets are one product ``sets (1 + n, m) @ moments (m, 16 B)``.  Arrays are
frame-last (``(..., B)``, contiguous over frames).

``JᵀJ`` is a block arrow: the columns a single marker group (a finger) depends on alone are coupled
only to themselves and to the shared columns (root twist, wrist).  The damped system is solved by
eliminating each group's own columns (a Cholesky factor per group, all groups and frames at once),
then the Schur complement on the shared columns, then back-substitution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BlockLayout", "normal_equations", "block_solve"]


@dataclass(frozen=True)
class BlockLayout:
    """Where the non-zeros of JᵀJ are, for a model and its markers (N = 6 + n columns; column N is a
    dummy, zero in JᵀJ, that pads the groups): sets (1 + n, m) float, the markers each column moves
    (row 0: all, for the root; row 1 + j: those beyond joint j) and ``col_set`` (N,) the row of each
    column; pairs (p,) ``pair_x``, ``pair_y`` of columns with Y's markers among X's; shared (S,)
    columns (root twist, joints of more than one group); private (q, G) each group's own columns
    (the columns no group depends on form groups of their own) padded with N."""

    n: int
    sets: np.ndarray
    col_set: np.ndarray
    pair_x: np.ndarray
    pair_y: np.ndarray
    shared: np.ndarray
    private: np.ndarray

    @classmethod
    def build(cls, model, links, groups):
        """From the marker links (m,) and the groups of ``ik._column_groups``."""
        n = model.n
        links = np.asarray(links)
        sets = np.ones((1 + n, len(links)))
        sets[1:] = 0.0
        sets[1:, links >= 0] = model.ancestors[links[links >= 0]].T
        count = np.zeros(n, int)
        for _, joints, _, _ in groups:
            count[joints] += 1
        own = [o for o in (joints[count[joints] == 1] for _, joints, _, _ in groups) if len(o)]
        q = max((len(o) for o in own), default=1)
        free = np.flatnonzero(count == 0)  # columns no marker moves: decoupled, in groups of at most q
        own += [free[i : i + q] for i in range(0, len(free), q)]
        q = max((len(o) for o in own), default=0)
        private = np.full((q, len(own)), 6 + n, dtype=np.int64)
        for g, o in enumerate(own):
            private[: len(o), g] = 6 + o
        moving = sets[1:].sum(axis=1) > 0
        rx, ry = np.triu_indices(6)
        l_, j_ = np.nonzero(model.ancestors & moving[:, None])  # j on the path to l
        root_joint = np.stack(np.meshgrid(np.arange(6), 6 + np.flatnonzero(moving), indexing="ij")).reshape(2, -1)
        pair_x = np.concatenate([rx, root_joint[0], 6 + j_])
        pair_y = np.concatenate([ry, root_joint[1], 6 + l_])
        col_set = np.concatenate([np.zeros(6, np.int64), 1 + np.arange(n)])
        shared = np.concatenate([np.arange(6), 6 + np.flatnonzero(count > 1)])
        return cls(n, sets, col_set, pair_x, pair_y, shared, private)


def _cross(a, b, out=None):
    """a × b over the component axis of frame-last arrays ``(..., 3, B)``."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape)) if out is None else out
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        np.multiply(a[..., j, :], b[..., k, :], out=out[..., i, :])
        out[..., i, :] -= a[..., k, :] * b[..., j, :]
    return out


def _sym(M6, a):
    """M a for symmetric 3 x 3 M given as rows (xx, yy, zz, xy, xz, yz) ``(..., 6, B)``, a ``(..., 3, B)``."""
    out = np.empty(a.shape)
    for i, cols in enumerate(((0, 3, 4), (3, 1, 5), (4, 5, 2))):
        np.multiply(M6[..., cols[0], :], a[..., 0, :], out=out[..., i, :])
        out[..., i, :] += M6[..., cols[1], :] * a[..., 1, :]
        out[..., i, :] += M6[..., cols[2], :] * a[..., 2, :]
    return out


def _marker_moments(x, e, seen):
    """Per marker, about o = the markers' mean (3, B): rows w, w y (3), w y yᵀ (xx, yy, zz, xy, xz,
    yz), e (3), y × e (3) -> ``(m, 16, B)`` and o, for x ``(m, 3, B)``, e ``(B, m, 3)`` (0 where
    unseen), seen ``(B, m)``."""
    o = x.mean(axis=0)
    y = x - o
    q = np.empty((x.shape[0], 16, x.shape[2]))
    q[:, 0] = seen.T
    wy = np.multiply(y, q[:, :1], out=q[:, 1:4])
    np.multiply(wy, y, out=q[:, 4:7])
    np.multiply(wy[:, 0], y[:, 1], out=q[:, 7])
    np.multiply(wy[:, 0], y[:, 2], out=q[:, 8])
    np.multiply(wy[:, 1], y[:, 2], out=q[:, 9])
    et = q[:, 10:13]
    et[...] = e.transpose(1, 2, 0)
    _cross(y, et, out=q[:, 13:16])
    return q, o


def _twists(o, P, A):
    """The columns' twists ξ = (ω, v) ``(N, 6, B)`` about o (3, B): root rotations (e_a, e_a × o), root
    translations (0, e_a), joints (a_j, (p_j − o) × a_j) for joint origins P and axes A ``(n, 3, B)``."""
    n, B = len(P), o.shape[-1]
    xi = np.zeros((6 + n, 6, B))
    for a in range(3):
        xi[a, a] = xi[3 + a, 3 + a] = 1.0
    xi[0, 4], xi[0, 5], xi[1, 5] = -o[2], o[1], -o[0]  # e_a × o
    xi[1, 3], xi[2, 3], xi[2, 4] = o[2], -o[1], o[0]
    xi[6:, :3] = A
    _cross(P - o, A, out=xi[6:, 3:])
    return xi


def normal_equations(layout, x, P, A, e, seen):
    """JᵀJ ``(N + 1, N + 1, B)`` and Jᵀe ``(N + 1, B)`` (N = 6 + n; row and column N zero: the dummy
    of :class:`BlockLayout`) for markers x ``(m, 3, B)``, joint origins P and axes A ``(n, 3, B)``,
    residuals e ``(B, m, 3)`` (0 where unseen), seen ``(B, m)``; the formulas in the module docstring."""
    N, B = 6 + layout.n, x.shape[2]
    q, o = _marker_moments(x, e, seen)
    M = (layout.sets @ q.reshape(len(q), -1)).reshape(-1, 16, B)[layout.col_set]  # (N, 16, B)
    m0, m1, M2 = M[:, 0], M[:, 1:4], M[:, 4:10]
    xi = _twists(o, P, A)
    w, v = xi[:, :3], xi[:, 3:]
    YC = np.empty((N, 6, B))  # (Y, C) of each column
    Y, C = YC[:, :3], YC[:, 3:]
    _cross(w, m1, out=C)
    C += m0[:, None] * v
    np.multiply(w, (M2[:, 0] + M2[:, 1] + M2[:, 2])[:, None], out=Y)
    Y -= _sym(M2, w)
    Y += _cross(m1, v)
    H = np.zeros((N + 1, N + 1, B))
    g = np.zeros((N + 1, B))
    g[:N] = np.einsum("xcb,xcb->xb", xi, M[:, (13, 14, 15, 10, 11, 12)])  # ξ · (F, E)
    X, Z = layout.pair_x, layout.pair_y
    Hxy = np.einsum("pcb,pcb->pb", xi[X], YC[Z])
    H[X, Z] = Hxy
    H[Z, X] = Hxy
    return H, g


def _cholesky(H):
    """In place: the lower Cholesky factor of SPD matrices H ``(q, q, ...)`` (trailing batch axes);
    only the lower triangle of the result is the factor."""
    for j in range(H.shape[0]):
        np.sqrt(H[j, j], out=H[j, j])
        H[j + 1 :, j] /= H[j, j]
        H[j + 1 :, j + 1 :] -= H[j + 1 :, None, j] * H[None, j + 1 :, j]
    return H


def _forward(L, R):
    """In place: R ← L⁻¹ R for lower L ``(q, q, ...)``, R ``(q, r, ...)``."""
    for j in range(L.shape[0]):
        R[j] /= L[j, j][None]
        R[j + 1 :] -= L[j + 1 :, j][:, None] * R[j][None]
    return R


def _backward(L, y):
    """In place: y ← L⁻ᵀ y for lower L ``(q, q, ...)``, y ``(q, ...)``."""
    for j in reversed(range(L.shape[0])):
        y[j] /= L[j, j]
        y[:j] -= L[j, :j] * y[j]
    return y


def block_solve(layout, Hss, Hfs, Hff, gs, gf, add_s, add_f):
    """δ ``(N + 1, K)`` solving the SPD block-arrow system (frame-last, K frames)

    ``[[Hss + diag(add_s), Hfsᵀ], [Hfs, Hff + diag(add_f)]] [δs; δf] = [gs; gf]`` with the shared block
    Hss (S, S, K), each group's own block Hff (q, q, G, K), their coupling Hfs (q, S, G, K), gs (S, K),
    gf (q, G, K), the diagonal additions add_s (S, K), add_f (q, G, K) (inputs left unchanged):
    ``Hff = L Lᵀ``, ``W = L⁻¹ [Hfs | gf]``, ``(Hss − Σ_g W_sᵀ W_s) δs = gs − Σ_g W_sᵀ W_g``,
    ``δf = L⁻ᵀ (W_g − W_s δs)``."""
    S, (q, G), K = len(Hss), layout.private.shape, Hss.shape[-1]
    L = Hff.copy()
    np.einsum("iigk->igk", L)[...] += add_f
    L = _cholesky(L)
    W = _forward(L, np.concatenate([Hfs, gf[:, None]], axis=1))  # (q, S + 1, G, K)
    Sc = np.concatenate([Hss, gs[:, None]], axis=1)  # (S, S + 1, K)
    np.einsum("iik->ik", Sc[:, :S])[...] += add_s
    Wk = W.transpose(3, 0, 2, 1).reshape(K, q * G, S + 1)  # per frame: the rows of all groups
    Sc -= (np.swapaxes(Wk[:, :, :S], 1, 2) @ Wk).transpose(1, 2, 0)
    Ls = _cholesky(Sc[:, :S])
    ds = _backward(Ls, _forward(Ls, Sc[:, S:])[:, 0])  # (S, K)
    df = _backward(L, W[:, S] - np.einsum("iagk,ak->igk", W[:, :S], ds))
    delta = np.zeros((6 + layout.n + 1, K))
    delta[layout.shared] = ds
    delta[layout.private] = df
    delta[-1] = 0.0
    return delta
