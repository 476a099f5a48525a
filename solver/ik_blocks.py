"""The marker IK's normal equations (§3.2): assembled from marker moments, solved in block-arrow form.

A marker k at x_k (world) on link i moves with the root twist φ = (ω, v) as ``ẋ = v − x × ω`` (the
root rows ``Γ(x) = [−[x]  I]``) and with joint j (an ancestor of i) as ``c_kj = a_j × (x_k − p_j)``
(eq. 4: axis a_j through the joint origin p_j).  So every entry of ``JᵀJ`` and ``Jᵀe`` is a sum over
markers of low-order polynomials in x_k, and follows from a few weighted moments of the markers that
each joint moves (w = 1 for a marker seen, y = x − o about a frame's centre o):
``m0 = Σ w``, ``m1 = Σ w y``, ``M2 = Σ w y yᵀ``, ``E = Σ e``, ``F = Σ y × e``.  With p = p_j − o:

* ``Σ c_kj = a_j × (m1 − m0 p)`` and ``Σ y × c_kj = a_j (tr M2 − m1·p) − M2 a_j + p (m1·a_j)``;
* for j an ancestor of l (or j = l), over the markers l moves (since u·(a × y) = a·(y × u)):
  ``Σ c_kj·c_kl = a_j·Σ (y × c_kl) + (p_j × a_j)·Σ c_kl``: the joint's screw (a_j, p_j × a_j) against
  those two sums of joint l; joints on different branches share no marker: 0;
* ``Σ c_kj·e_k = a_j·F + (p_j × a_j)·E``.

The subtree sums are one product ``moves (n, m) @ moments (m, 16 B)``.  Arrays are frame-last
(``(..., B)``, contiguous over frames).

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
    dummy, zero in JᵀJ, that pads the groups): moves (n, m) float, 1 where joint j moves marker k;
    pairs (p,) ``pair_j``, ``pair_l`` with j an ancestor of l or j = l, l moving a marker; shared (S,)
    columns (root twist, joints of more than one group); private (q, G) each group's own columns
    (a column no group depends on forms a group of its own) padded with N."""

    n: int
    moves: np.ndarray
    pair_j: np.ndarray
    pair_l: np.ndarray
    shared: np.ndarray
    private: np.ndarray

    @classmethod
    def build(cls, model, links, groups):
        """From the marker links (m,) and the groups of ``ik._column_groups``."""
        n = model.n
        links = np.asarray(links)
        moves = np.zeros((n, len(links)))
        moves[:, links >= 0] = model.ancestors[links[links >= 0]].T
        count = np.zeros(n, int)
        for _, joints, _, _ in groups:
            count[joints] += 1
        own = [joints[count[joints] == 1] for _, joints, _, _ in groups]
        own = [o for o in own if len(o)] + ([np.flatnonzero(count == 0)] if (count == 0).any() else [])
        q = max((len(o) for o in own), default=0)
        private = np.full((q, len(own)), 6 + n, dtype=np.int64)
        for g, o in enumerate(own):
            private[: len(o), g] = 6 + o
        l_, j_ = np.nonzero(model.ancestors & (moves.sum(axis=1) > 0)[:, None])
        shared = np.concatenate([np.arange(6), 6 + np.flatnonzero(count > 1)])
        return cls(n, moves, j_, l_, shared, private)


def _cross(a, b):
    """a × b over the component axis of frame-last arrays ``(..., 3, B)``."""
    a0, a1, a2 = a[..., 0, :], a[..., 1, :], a[..., 2, :]
    b0, b1, b2 = b[..., 0, :], b[..., 1, :], b[..., 2, :]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-2)


def _dot(a, b):
    """a·b over the component axis of frame-last arrays ``(..., 3, B)`` -> ``(..., B)``."""
    return a[..., 0, :] * b[..., 0, :] + a[..., 1, :] * b[..., 1, :] + a[..., 2, :] * b[..., 2, :]


def _sym(M6, a):
    """M a for symmetric 3 x 3 M given as rows (xx, yy, zz, xy, xz, yz) ``(..., 6, B)``, a ``(..., 3, B)``."""
    xx, yy, zz, xy, xz, yz = (M6[..., i, :] for i in range(6))
    a0, a1, a2 = a[..., 0, :], a[..., 1, :], a[..., 2, :]
    return np.stack([xx * a0 + xy * a1 + xz * a2, xy * a0 + yy * a1 + yz * a2, xz * a0 + yz * a1 + zz * a2], axis=-2)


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
    q[:, 13:16] = _cross(y, et)
    return q, o


def _root_block(t, o):
    """The root twist's 6 x 6 block (6, 6, B) and gradient (6, B) from the moment totals t (16, B) about
    o: ``Σ Γᵀ Γ = [[Σ(|x|² I − x xᵀ), Σ [x]], [−Σ [x], m0 I]]``, ``Σ Γᵀ e = (Σ x × e, Σ e)``."""
    m0, m1, E, F = t[0], t[1:4], t[10:13], t[13:16]
    s = m1 + m0 * o  # Σ w x
    S = {}
    for k, (a, b) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
        S[a, b] = S[b, a] = t[4 + k] + m1[a] * o[b] + o[a] * m1[b] + m0 * o[a] * o[b]  # Σ w x_a x_b
    H = np.zeros((6, 6) + m0.shape)
    for a in range(3):
        for b in range(3):
            H[a, b] = (S[0, 0] + S[1, 1] + S[2, 2] - S[a, a]) if a == b else -S[a, b]
    H[0, 4], H[0, 5], H[1, 5] = -s[2], s[1], -s[0]
    H[1, 3], H[2, 3], H[2, 4] = s[2], -s[1], s[0]
    H[3:, :3] = -H[:3, 3:]
    H[3, 3] = H[4, 4] = H[5, 5] = m0
    return H, np.concatenate([F + _cross(o, E), E])


def normal_equations(layout, x, P, A, e, seen):
    """JᵀJ ``(N + 1, N + 1, B)`` and Jᵀe ``(N + 1, B)`` (N = 6 + n; row and column N zero: the dummy
    of :class:`BlockLayout`) for markers x ``(m, 3, B)``, joint origins P and axes A ``(n, 3, B)``,
    residuals e ``(B, m, 3)`` (0 where unseen), seen ``(B, m)``; the formulas in the module docstring."""
    n, B = layout.n, x.shape[2]
    N = 6 + n
    q, o = _marker_moments(x, e, seen)
    H = np.zeros((N + 1, N + 1, B))
    g = np.zeros((N + 1, B))
    H[:6, :6], g[:6] = _root_block(q.sum(axis=0), o)
    if n == 0:
        return H, g
    M = (layout.moves @ q.reshape(len(q), -1)).reshape(n, 16, B)  # subtree moments of each joint
    m0, m1, M2, E, F = M[:, 0], M[:, 1:4], M[:, 4:10], M[:, 10:13], M[:, 13:16]
    p = P - o
    sc = _cross(A, m1 - m0[:, None] * p)  # C_j = Σ c_kj
    ysc = A * (M2[:, 0] + M2[:, 1] + M2[:, 2] - _dot(m1, p))[:, None] - _sym(M2, A) + p * _dot(m1, A)[:, None]
    H[:3, 6:N] = (ysc + _cross(o, sc)).transpose(1, 0, 2)  # Σ x × c_kj, x = y + o
    H[3:6, 6:N] = sc.transpose(1, 0, 2)
    H[6:N, :6] = H[:6, 6:N].transpose(1, 0, 2)
    screw = np.concatenate([A, _cross(p, A)], axis=1)  # (a_j, p_j × a_j)
    g[6:N] = _dot(screw[:, :3], F) + _dot(screw[:, 3:], E)
    j, l = layout.pair_j, layout.pair_l
    Hjl = np.einsum("pcb,pcb->pb", screw[j], np.concatenate([ysc, sc], axis=1)[l])
    H[6 + j, 6 + l] = Hjl
    H[6 + l, 6 + j] = Hjl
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
