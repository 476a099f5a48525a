"""Marker inverse kinematics: joint angles θ(t) and the root pose T_world_root(t) from markers (§3.2).

Per frame t, minimise the cost ``c_t(θ, T) = Σ_k s_tk |x_k(θ, T) − x̂_tk|²`` over the markers k seen
(``s_tk = 1``) and not dropped as outliers, by Levenberg–Marquardt with analytic Jacobians: a marker on
link i moves with ``J_i`` (eq. 4) for θ and with ``Γ(x_k)`` for a world-frame twist δ of the root,
``T ← exp([δ]^) T``.  A step solves ``(JᵀJ + λ_t diag(JᵀJ)) δ = Jᵀe`` and is taken only where it lowers
``c_t``; λ_t is per frame (÷3 after a taken step, ×5 after a refused one, which is retried).  Joint
limits (``HandModel.limits``) are kept by projection (clipping), and a joint at a limit that the
gradient pushes outwards is held for that step.

Stages (a chain over one :class:`_State`):

1. **determinacy**: joints whose Jacobian column adds no rank to the root's and the more proximal
   joints' (e.g. the wrist when no marker rides on the forearm, a DIP with no marker beyond it) are
   *undetermined*: held at their rest value clipped to the limits, listed in ``IKResult.undetermined``.
2. **sweep**: the frames are cut into lanes of consecutive frames; each lane's first frame is solved
   from several starts (a rigid fit of the palm markers, the rest and a flexed posture), then every
   following frame from its predecessors extrapolated in time, with a temporal prior
   ``prior² |θ − θ_pred|²`` in its cost; all lanes at once (vectorised over lanes, sequential in
   time, so one branch of the solution is followed).  Two markers each at the other's predicted place
   (labels exchanged by the capture system) are relabelled; a marker far from where the prediction puts
   it (a knock, a wrong label) is dropped before the solve; after it, a marker whose residual is far
   above the frame's median is dropped and the frame re-solved.  Both are listed and flag the frame.
3. **seams**: a lane whose start leaves the extrapolation of the lane before it by more than
   ``seam_tol`` is swept again from that lane's end and kept if it fits as well; where the seam stays,
   the lane before is swept back from it and kept finger by finger where it is smoother and fits as
   well (the lane before had taken another branch).
4. **slides**: where the solution still jumps by more than ``seam_tol`` (it followed another local
   minimum until that one vanished), the frames before the jump are swept backwards from it and kept
   if they fit as well (forward–backward).
   A finger chain that slid into its mirror branch with a joint at a limit (a thumb's IP at its limit
   and its MCP short) fits worse there than over the take: such a run of frames is solved again from
   the chain's joints interpolated between the frames around it, and kept if it fits better.
5. **outlier chains and gaps**: a marker dropped on both sides of a short run of frames
   (``bridge_span``) is dropped in it too; in a frame with a dropped marker the rest of its finger
   chain is set aside too; a joint that moves no used marker in a frame is interpolated in time.
6. **smoothing**: spans where a finger joint accelerates by more than ``smooth_tol`` per frame² (and
   5 × its own median) or steps by more than ``smooth_jump`` in a frame get one Gauss–Newton solve of
   ``Σ_t |e_t|² + smooth Σ_t |Δ²θ_t|²`` per finger chain over the whole span (block-banded normal
   equations), kept span by span where it lowers the cost: a forward–backward pass that carries
   ill-determined frames from both sides.

A frame is flagged when fewer than ``min_markers`` markers are seen, a marker was dropped as an
outlier or relabelled, its RMS residual exceeds ``max_residual``, or a joint there moves no seen
marker in a run longer than ``fill_span``; ``IKResult.issues`` says what and where.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .errors import IcapError
from .ik_blocks import BlockLayout, block_solve, normal_equations
from .markerset import place_markers
from .onset import true_runs
from .spatial import invert_transform, rigid_fit, twist_exp

__all__ = ["IKResult", "solve_ik", "undetermined_joints"]


@dataclass
class IKResult:
    """theta (T, n), root (T, 4, 4) T_world_root, residual_mm (T,) RMS over the markers used,
    markers_seen (T,), flagged (T,) bool with ``flagged_frames`` listing them, success (no frame
    flagged), message, iterations (LM iterations per frame, mean); undetermined: names of the joints
    the markers cannot determine (held at rest); outliers: ``[(frame, marker name)]`` dropped;
    relabelled: ``[(frame, marker a, marker b)]`` where the capture had the two labels exchanged (the
    solve used them exchanged back); issues: human-readable list of soft problems."""

    theta: np.ndarray
    root: np.ndarray
    residual_mm: np.ndarray
    markers_seen: np.ndarray
    flagged: np.ndarray
    success: bool
    message: str
    iterations: float
    undetermined: tuple = ()
    outliers: list = field(default_factory=list)
    issues: list = field(default_factory=list)
    relabelled: list = field(default_factory=list)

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
        mask = np.array(
            [[links[r] >= 0 and model.ancestors[links[r], j] for j in joints] for r in rows], dtype=float
        ).reshape(len(rows), len(joints))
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
    J[:, 0, 1], J[:, 0, 2] = x[:, 2], -x[:, 1]  # −[x]
    J[:, 1, 0], J[:, 1, 2] = -x[:, 2], x[:, 0]
    J[:, 2, 0], J[:, 2, 1] = x[:, 1], -x[:, 0]
    J[:, 0, 3] = J[:, 1, 4] = J[:, 2, 5] = 1.0
    if q:
        a = A[joints][None]  # (1, q, 3, T)
        d = (x[:, None] - P[joints][None]) * mask[:, :, None, None]  # (r, q, 3, T)
        J[:, 0, 6:] = a[:, :, 1] * d[:, :, 2] - a[:, :, 2] * d[:, :, 1]
        J[:, 1, 6:] = a[:, :, 2] * d[:, :, 0] - a[:, :, 0] * d[:, :, 2]
        J[:, 2, 6:] = a[:, :, 0] * d[:, :, 1] - a[:, :, 1] * d[:, :, 0]
    return np.ascontiguousarray(J.transpose(3, 0, 1, 2)).reshape(T, 3 * r, 6 + q)


def full_jacobian(problem, x, P, A):
    """The whole marker Jacobian ``(T, 3m, 6 + n)`` (rows x, y, z per marker; columns root twist
    (ω, v), then θ) at markers x ``(m, 3, T)`` with the forward pass's P, A: for peers and the
    subject fit."""
    T, m = x.shape[-1], len(problem.links)
    J = np.zeros((T, 3 * m, 6 + problem.model.n))
    for rows, joints, mask, _ in problem.groups:
        rr = (3 * rows[:, None] + np.arange(3)).reshape(-1)
        J[:, rr[:, None], np.concatenate([np.arange(6), 6 + joints])[None]] = _group_jacobian(
            x[rows], P, A, joints, mask
        )
    return J


@dataclass
class _Problem:
    """What stays fixed over a solve: model, marker links (m,) and offsets (m, 3) in their link
    frames, the Jacobian groups, the joints held as undetermined (n,) bool and their rest value."""

    model: object
    links: np.ndarray
    offsets: np.ndarray
    groups: list
    held: np.ndarray
    rest: np.ndarray

    @classmethod
    def build(cls, model, links, offsets, present=None):
        """The problem of markers on ``links`` at ``offsets``; ``present`` (m,) bool: the markers the
        capture has at all (default all), of which the undetermined joints are judged."""
        links = np.asarray(links, dtype=np.int64)
        rest = np.clip(np.zeros(model.n), *model.limits.T)
        prob = cls(
            model, links, np.asarray(offsets, float), _column_groups(model, links), np.zeros(model.n, bool), rest
        )
        prob.held = _undetermined(prob, np.ones(len(links), bool) if present is None else present)
        return prob

    @cached_property
    def layout(self):
        """The block-arrow layout of JᵀJ (:class:`ik_blocks.BlockLayout`)."""
        return BlockLayout.build(self.model, self.links, self.groups)

    @cached_property
    def moves(self):
        """(m, n) bool, read-only: joint j moves marker k (j is on the path from the root to k's link)."""
        mv = np.zeros((len(self.links), self.model.n), bool)
        mv[self.links >= 0] = self.model.ancestors[self.links[self.links >= 0]]
        mv.setflags(write=False)
        return mv

    @cached_property
    def moves_float(self):
        """:attr:`moves` as float32, for counting products ``used (T, m) @ moves`` (exact below 2²⁴;
        BLAS does them ~10 × faster than an int32 product, which numpy loops)."""
        return self.moves.astype(np.float32)


_SMALL_RANGE = np.radians(30.0)  # a joint with less range is held first where the markers tell too little


def _undetermined(prob, present, postures=3, tol=1e-4):
    """Joints the markers ``present`` (m,) bool (all seen) cannot determine: adding joint j's Jacobian
    column (after the 6 root columns) does not raise the rank of the marker Jacobian, at every one of a
    few postures within the limits (relative singular-value tolerance ``tol``).  The joints are taken
    proximal to distal, those whose range is under _SMALL_RANGE last: where the markers tell only some
    of a chain's joints, the distal and the nearly still ones are held (a tip marker's ring finger keeps
    its MCP and PIP and holds its DIP and its metacarpal's 10° of flexion, which had been kept with the
    PIP held: the fit then made that hand 1.5 × too large).  -> (n,) bool."""
    model = prob.model
    lo, hi = model.limits.T
    theta = lo + (hi - lo) * np.linspace(0.3, 0.7, postures)[:, None]
    theta = theta + 0.1 * (hi - lo) * np.sin(np.arange(model.n) * 1.7)[None]
    theta = np.clip(theta, lo, hi)
    x, P, A = place_markers(model, prob.links, prob.offsets, theta, np.tile(np.eye(4), (postures, 1, 1)))
    J = full_jacobian(prob, x, P, A) * np.repeat(present, 3)[None, :, None]
    J[:, :, 3:6] *= 0.05  # metres vs radians: a hand-sized lever
    held = np.zeros(model.n, bool)
    cols = list(range(6))
    s_old = np.linalg.svd(J[:, :, cols], compute_uv=False)
    for j in np.argsort(hi - lo < _SMALL_RANGE, kind="stable"):
        new = cols + [6 + j]
        s_new = np.linalg.svd(J[:, :, new], compute_uv=False)
        gain = s_new[:, -1] / np.maximum(s_old[:, 0], 1e-300)
        if np.all(gain < tol) or len(s_new[0]) > J.shape[1]:
            held[j] = True
        else:
            cols, s_old = new, s_new
    return held


def undetermined_joints(model, marker_set):
    """Names of the joints of ``model`` that ``marker_set`` cannot determine (see :func:`solve_ik`)."""
    prob = _Problem.build(model, marker_set.links, marker_set.offsets)
    return tuple(model.names[j] for j in np.flatnonzero(prob.held))


def _evaluate(prob, target, seen, theta, root):
    """Markers x (m, 3, B), P, A, residuals e (B, m, 3) (0 where unseen) and cost (B,) = Σ|e|²."""
    x, P, A = place_markers(prob.model, prob.links, prob.offsets, theta, root)
    e = (target - x.transpose(2, 0, 1)) * seen[..., None]
    return x, P, A, e, np.einsum("tkc,tkc->t", e, e)


@dataclass
class _Fit:
    """A batch's LM state: theta (B, n), root (B, 4, 4), cost (B,), lam (B,), residuals e (B, m, 3),
    the last step's largest joint change (B,), iterations done, and the forward pass at the current
    point (markers x (m, 3, B), joint origins P and axes A (n, 3, B)) for the next linearisation."""

    theta: np.ndarray
    root: np.ndarray
    cost: np.ndarray
    lam: np.ndarray
    e: np.ndarray
    step: np.ndarray
    nit: int = 0
    work: int = 0
    x: np.ndarray = None
    P: np.ndarray = None
    A: np.ndarray = None
    ref: np.ndarray = None
    w2: np.ndarray = None  # (B,) the temporal prior's weight per frame (with ref)


def _hold_mask(prob, theta, diag, g):
    """(N + 1, B) columns held this step (frame-last, as :func:`ik_blocks.normal_equations`):
    undetermined joints, joints with no seen marker (zero column), joints at a limit that the
    gradient pushes outwards, and the dummy column N."""
    lo, hi = prob.model.limits.T
    n = prob.model.n
    gj, dj = g[6 : 6 + n].T, diag[6 : 6 + n].T
    hold = prob.held[None] | (dj < 1e-14)
    hold |= ((theta <= lo + 1e-9) & (gj < 0)) | ((theta >= hi - 1e-9) & (gj > 0))
    out = np.zeros(g.shape, bool)
    out[6 : 6 + n] = hold.T
    out[-1] = True
    return out


@dataclass
class _System:
    """One LM linearisation of a batch of K frames (frame-last, as :mod:`ik_blocks`): JᵀJ (+ prior)
    ``(N + 1, N + 1, K)`` with held columns removed, Jᵀe, its diagonal d and the held columns
    ``unkeep`` ``(N + 1, K)``; :meth:`step` solves ``(JᵀJ + λ diag(d) + 10⁻¹² + unkeep) δ = Jᵀe``."""

    layout: BlockLayout
    H: np.ndarray
    g: np.ndarray
    d: np.ndarray
    unkeep: np.ndarray

    #: Below this many frames the per-call cost of the block elimination exceeds a dense LU solve.
    dense_below = 40

    @classmethod
    def build(cls, prob, fit, idx, seen):
        """At the frames idx of ``fit``, markers seen ``(K, m)``: the temporal prior ``w2 |θ − ref|²``
        adds w2 to the joints' diagonal and ``w2 (ref − θ)`` to their gradient."""
        idx = slice(None) if len(idx) == len(fit.theta) else idx  # every frame: views, no copies
        H, g = normal_equations(prob.layout, fit.x[..., idx], fit.P[..., idx], fit.A[..., idx], fit.e[idx], seen)
        diag = np.einsum("iik->ik", H)
        n = prob.model.n
        if fit.ref is not None:
            g[6 : 6 + n] += fit.w2[idx] * (fit.ref[idx] - fit.theta[idx]).T
            diag[6 : 6 + n] += fit.w2[idx]
        unkeep = _hold_mask(prob, fit.theta[idx], diag, g)
        if unkeep[:-1].any():
            keep = ~unkeep
            H *= keep[:, None] & keep[None]
            g *= keep
        return cls(prob.layout, H, g, diag.copy(), unkeep)

    def step(self, lam, todo=None):
        """δ ``(K', 6 + n)`` (root twist, joints) for damping lam ``(K',)`` at the frames todo (all: None):
        by :func:`ik_blocks.block_solve`, or for fewer than ``dense_below`` frames by LU."""
        sel = slice(None) if todo is None else todo
        H, g = self.H[..., sel], self.g[:, sel]
        add = lam * self.d[:, sel] + 1e-12 + self.unkeep[:, sel]
        if len(lam) < self.dense_below:
            Hd = np.ascontiguousarray(H[:-1, :-1].transpose(2, 0, 1))
            np.einsum("kii->ki", Hd)[...] += add[:-1].T
            return np.linalg.solve(Hd, g[:-1].T[..., None])[..., 0]
        s, f = self.layout.shared, self.layout.private
        blocks = H[s[:, None], s[None]], H[f[:, None, :], s[None, :, None]], H[f[:, None, :], f[None]], g[s], g[f]
        return block_solve(self.layout, *blocks, add[s], add[f])[:-1].T


def _lm(prob, target, seen, fit, iters, tries=3, tol=1e-4, good_cost=None):
    """``iters`` Levenberg–Marquardt iterations on a batch (in place on ``fit``).  A frame whose last
    step changed no joint by more than ``tol`` rad (and the root by less than tol/10 m) is converged
    and skipped, unless its cost is still above ``good_cost`` (B,) (e.g. twice its neighbour's)."""
    active = np.ones(len(fit.theta), bool) if fit.nit == 0 else fit.step > tol
    for _ in range(iters):
        idx = np.flatnonzero(active)
        if not len(idx):
            break
        system = _System.build(prob, fit, idx, seen[idx])
        lam, step = fit.lam[idx], np.zeros(len(idx))
        todo = np.arange(len(idx))
        for _ in range(tries):
            delta = system.step(lam[todo], None if len(todo) == len(idx) else todo)
            ok = _try_step(prob, target, seen, fit, idx[todo], delta, step, todo)
            lam[todo[ok]] = np.maximum(lam[todo[ok]] / 3.0, 1e-7)
            todo = todo[~ok]
            lam[todo] *= 5.0
            if not len(todo):
                break
        step[todo] = np.where(lam[todo] < 1e4, np.inf, 0.0)  # refused throughout: retry unless stiff
        fit.lam[idx], fit.step[idx] = lam, step
        active[idx] = (step > tol) | (False if good_cost is None else fit.cost[idx] > good_cost[idx])
        fit.nit += 1
        fit.work += len(idx)
    return fit


def _try_step(prob, target, seen, fit, f, delta, step, at):
    """Take the step δ ``(K', 6 + n)`` at the frames f ``(K',)`` where it lowers the cost (joints
    clipped to their limits, root ``T ← exp([δ]^) T``): updates ``fit`` there and ``step[at]`` (the
    largest joint change, or 10 × the root's translation); returns where it was taken ``(K',)`` bool."""
    lo, hi = prob.model.limits.T
    th, rt = fit.theta[f], fit.root[f]
    th_new = np.clip(th + delta[:, 6:], lo, hi)
    rt_new = twist_exp(delta[:, :6]) @ rt
    x_new, P_new, A_new, e_new, c_new = _evaluate(prob, target[f], seen[f], th_new, rt_new)
    if fit.ref is not None:
        c_new += fit.w2[f] * np.sum((th_new - fit.ref[f]) ** 2, axis=1)
    ok = c_new < fit.cost[f]
    fg = f[ok]
    step[at[ok]] = np.maximum(
        np.abs(th_new[ok] - th[ok]).max(axis=1, initial=0), 10.0 * np.linalg.norm(delta[ok, 3:6], axis=1)
    )
    fit.theta[fg], fit.root[fg], fit.cost[fg], fit.e[fg] = th_new[ok], rt_new[ok], c_new[ok], e_new[ok]
    fit.x[..., fg], fit.P[..., fg], fit.A[..., fg] = x_new[..., ok], P_new[..., ok], A_new[..., ok]
    return ok


def _start(prob, target, seen, theta, root, lam0=1e-3, ref=None, w2=0.0):
    """A :class:`_Fit` at (theta, root) with its cost evaluated; ``ref`` (B, n), ``w2`` (one or (B,)):
    a prior ``w2 |θ − ref|²`` added to every frame's cost (the temporal prior of the sweep)."""
    x, P, A, e, cost = _evaluate(prob, target, seen, theta, root)
    B = len(theta)
    w2 = np.broadcast_to(np.asarray(w2, float), (B,))
    if ref is not None:
        cost = cost + w2 * np.sum((theta - ref) ** 2, axis=1)
    return _Fit(theta.copy(), root.copy(), cost, np.full(B, lam0), e, np.full(B, np.inf), x=x, P=P, A=A, ref=ref, w2=w2)


@dataclass
class _State:
    """One solve: the problem, the capture's targets (T, m, 3) and which markers are used (T, m)
    (seen and not dropped), the solution so far, lanes (starts (L,), length), options, issues."""

    prob: _Problem
    target: np.ndarray
    seen: np.ndarray
    used: np.ndarray
    theta: np.ndarray
    root: np.ndarray
    cost: np.ndarray
    starts: np.ndarray
    lane_len: int
    opts: dict
    work: float = 0.0
    issues: list = field(default_factory=list)
    dropped: np.ndarray = None
    run: np.ndarray = None
    res: np.ndarray = None
    capture_target: np.ndarray = None  # (T, m, 3) the markers as labelled in the capture
    capture_seen: np.ndarray = None  # (T, m) and which of them the capture has
    partner: np.ndarray = None  # (T, m) the marker each was relabelled with in that frame, −1 none (_relabel)
    filled: np.ndarray = None  # (T,) frames where a joint was interpolated over a long run (_fill_gaps)

    @property
    def T(self):
        return len(self.target)


def _predict(st, idx, prev, prev2):
    """Warm start of frames idx from prev, prev2 (earlier frames, already solved): θ and T extrapolated
    linearly, ``T_pred = T1 T0⁻¹ T1``; a joint keeps its value at prev where it moves no used marker
    in idx, and where it is seen again at prev after prev2 did not see it (extrapolated from its
    stale value there, a finger seen again after a gap started 30° towards its other branch and
    stayed there for 60 frames).  The prediction is also the centre of the sweep's temporal prior
    (:func:`_step`), so the rule changes solutions, not only starts."""
    obs = _observed(st, idx) & ~(_observed(st, prev) & ~_observed(st, prev2))
    th1, th0 = st.theta[prev], st.theta[prev2]
    theta = np.clip(np.where(obs, 2 * th1 - th0, th1), *st.prob.model.limits.T)
    theta[:, st.prob.held] = st.prob.rest[st.prob.held]
    r1 = st.root[prev]
    root = r1 @ invert_transform(st.root[prev2]) @ r1
    R = root[:, :3, :3]
    for _ in range(2):  # back onto SO(3): R ← (3R − R Rᵀ R) / 2 (polar, Newton)
        R = 1.5 * R - 0.5 * R @ np.swapaxes(R, 1, 2) @ R
    root[:, :3, :3] = R
    return theta, root


def _rigid_starts(st, idx):
    """Starting (theta, root) candidates for frames solved from scratch: the rest posture fitted
    rigidly to the base markers (on links no determined joint moves: the palm), the rest and a flexed
    posture fitted rigidly to all markers."""
    prob, model = st.prob, st.prob.model
    lo, hi = model.limits.T
    flexed = np.clip(0.5 * (prob.rest + hi), lo, hi)
    flexed[prob.held] = prob.rest[prob.held]
    base = ~(prob.moves[:, ~prob.held].any(axis=1))
    w = st.used[idx].astype(float)
    out = []
    for theta, weights in ((prob.rest, w * base), (prob.rest, w), (flexed, w)):
        if weights is not w and not np.all((weights > 0).sum(axis=1) >= 3):
            continue
        nominal = place_markers(model, prob.links, prob.offsets, theta[None], np.eye(4)[None])[0][..., 0]
        root = rigid_fit(np.broadcast_to(nominal, (len(idx),) + nominal.shape), st.target[idx], weights)
        out.append((np.tile(theta, (len(idx), 1)), root))
    return out


def _solve_fresh(st, idx, iters=30):
    """Frames idx from the rigid starts, keeping each frame's lowest cost; outliers dropped."""
    best = None
    for theta, root in _rigid_starts(st, idx):
        fit = _lm(
            st.prob, st.target[idx], st.used[idx], _start(st.prob, st.target[idx], st.used[idx], theta, root), iters
        )
        st.work += fit.work
        if best is None:
            best = fit
        else:
            better = fit.cost < best.cost
            for name in ("theta", "root", "cost", "lam", "e"):
                getattr(best, name)[better] = getattr(fit, name)[better]
    _store(st, idx, best)
    _outliers(st, idx, best.theta, best.root, best.e)


def _store(st, idx, fit, rows=slice(None)):
    """The frames idx solved as ``fit`` (its ``rows`` of the batch, one per frame of idx)."""
    e = fit.e[rows]
    d2 = np.einsum("tkc,tkc->tk", e, e)
    st.theta[idx], st.root[idx] = fit.theta[rows], fit.root[rows]
    st.cost[idx], st.res[idx] = d2.sum(axis=1), np.sqrt(d2)


def _nanmedian_rows(a):
    """``np.nanmedian(a, axis=1)`` for a ``(B, m)`` (NaN for a row without a value), by one sort: the
    middle value, or the mean of the two middle values, of each row's non-NaN entries (sorted first)."""
    s = np.sort(a, axis=1)  # NaN last
    k = np.sum(~np.isnan(a), axis=1)
    rows = np.arange(len(a))
    mid = (s[rows, np.maximum(k - 1, 0) // 2] + s[rows, np.minimum(k // 2, a.shape[1] - 1)]) / 2
    return np.where(k > 0, mid, np.nan)


def _outliers(st, idx, theta0, root0, e):
    """Drop, per frame, the worst marker while its residual is above ``outlier_factor`` × the frame's
    median marker residual and above ``outlier_min`` (m), then re-solve those frames from
    (theta0, root0); at most ``max_dropped`` markers a frame."""
    o = st.opts
    for _ in range(o["max_dropped"]):
        d2 = np.einsum("tkc,tkc->tk", e, e)  # (B, m), 0 for markers not used
        worst = np.argmax(d2, axis=1)
        dw = np.sqrt(d2[np.arange(len(idx)), worst])
        cand = np.flatnonzero((dw > o["outlier_min"]) & (st.used[idx].sum(axis=1) > 4))
        if not len(cand):
            return
        level = _nanmedian_rows(np.where(st.used[idx[cand]], np.sqrt(d2[cand]), np.nan))
        cand = cand[dw[cand] > o["outlier_factor"] * level]
        if not len(cand):
            return
        f = idx[cand]
        st.used[f, worst[cand]] = False
        fit = _lm(
            st.prob,
            st.target[f],
            st.used[f],
            _start(st.prob, st.target[f], st.used[f], theta0[cand], root0[cand]),
            o["iterations"] + 4,
        )
        st.work += fit.work
        _store(st, f, fit)
        idx, theta0, root0, e = f, theta0[cand], root0[cand], fit.e


def _sweep(st, lanes, warm=False):
    """Solve lanes (indices into st.starts) frame by frame in time order, all lanes at once: each frame
    warm-started from its predecessor(s), LM, outlier check.  ``warm``: the lane's first frame too
    starts from the frames before it (else it is solved fresh).  A joint that no used marker moved
    since a fresh lane's start (both thumb markers missing in its first frame) is solved afresh where
    it is first observed (:func:`_restart_new_joints`): its warm start carries nothing."""
    s = st.starts[lanes]
    end = np.minimum(s + st.lane_len, st.T)
    known = np.ones((len(s), st.prob.model.n), bool)
    for i in range(st.lane_len):
        alive = s + i < end
        idx = (s + i)[alive]
        if not len(idx):
            break
        if i == 0 and not warm:
            _solve_fresh(st, idx)
            known[alive] = _observed(st, idx) | st.prob.held
            continue
        _step(st, idx, idx - 1, np.maximum(idx - 2, 0) if (warm or i >= 2) else idx - 1)
        new = _observed(st, idx) & ~known[alive]
        rows = np.flatnonzero(new.any(axis=1))
        if len(rows):
            _restart_new_joints(st, idx[rows], new[rows])
        known[alive] |= new


def _observed(st, idx):
    """(F, n): the joints that move a used marker in each of the frames idx."""
    return (st.used[idx].astype(np.float32) @ st.prob.moves_float) > 0


def _restart_new_joints(st, f, new):
    """Frames f in which the joints ``new`` (F, n) are observed for the first time in their lane: solved
    again from starts with those joints at rest and flexed (the rest as solved), each frame keeping the
    lowest cost of those and its solve."""
    prob = st.prob
    lo, hi = prob.model.limits.T
    flexed = np.clip(0.5 * (prob.rest + hi), lo, hi)
    for value in (prob.rest, flexed):
        theta = np.where(new, value, st.theta[f])
        fit = _lm(prob, st.target[f], st.used[f], _start(prob, st.target[f], st.used[f], theta, st.root[f]), 30)
        st.work += fit.work
        better = fit.cost < st.cost[f]
        _store(st, f[better], fit, better)


def _step(st, idx, prev, prev2):
    """Frames idx warm-started from the solved frames prev, prev2 (the neighbours in the direction of
    the sweep): prediction, LM with the temporal prior ``prior² |θ − θ_pred|²``, outlier check."""
    theta0, root0 = _predict(st, idx, prev, prev2)
    w2 = st.opts["prior"] ** 2
    start = _predicted_start(st, idx, theta0, root0, w2)
    if _relabel(st, idx, prev, start.x):  # two markers at each other's predicted places
        start = _predicted_start(st, idx, theta0, root0, w2)
    if _jumped(st, idx, prev, start):  # a marker far from where its neighbours put it
        start = _predicted_start(st, idx, theta0, root0, w2)
    fit = _lm(
        st.prob,
        st.target[idx],
        st.used[idx],
        start,
        st.opts["iterations"],
        tol=st.opts["tol"],
        good_cost=2.0 * st.cost[prev] + st.used[idx].sum(axis=1) * 4e-8,
    )
    st.work += fit.work
    _store(st, idx, fit)
    _outliers(st, idx, theta0, root0, fit.e)


def _predicted_start(st, idx, theta0, root0, w2):
    """The :class:`_Fit` of frames idx at the prediction (theta0, root0) with the temporal prior
    ``w2 |θ − θ0|²``, over the targets and markers used as they stand now (relabelling and dropping
    change them)."""
    return _start(st.prob, st.target[idx], st.used[idx], theta0, root0, ref=theta0, w2=w2)


def _jumped(st, idx, prev, start):
    """Drop markers that jumped: at the prediction ``start`` (a :class:`_Fit`) from the neighbouring
    frames, a residual above twice ``outlier_min`` and ``outlier_factor`` × the frame's median (a
    swapped label, a marker knocked off).  A marker is judged so when it fitted the previous frame
    (residual below ``outlier_min``) or was dropped so there, at most ``max_run`` frames in a row (the
    prediction of the joints it alone observes goes stale).  Returns whether any was dropped."""
    e = start.e
    fitted = st.used[prev] & (st.res[prev] < st.opts["outlier_min"])
    ok = st.used[idx] & (fitted | ((st.run[prev] > 0) & (st.run[prev] < st.opts["max_run"])))
    d = np.where(ok, np.linalg.norm(e, axis=-1), np.nan)
    worst = np.nanmax(np.where(np.isnan(d), -1.0, d), axis=1)
    cand = np.flatnonzero((worst > 2 * st.opts["outlier_min"]) & (st.used[idx].sum(axis=1) > 4))
    if not len(cand):
        return False
    level = _nanmedian_rows(d[cand])
    jump = (d[cand] > 2 * st.opts["outlier_min"]) & (d[cand] > st.opts["outlier_factor"] * level[:, None])
    rank = np.argsort(np.argsort(-np.where(jump, d[cand], -1.0), axis=1), axis=1)
    jump &= rank < st.opts["max_dropped"]  # the worst few
    rows, cols = np.nonzero(jump)
    st.used[idx[cand[rows]], cols] = False
    st.run[idx[cand[rows]], cols] = st.run[prev[cand[rows]], cols] + 1
    return bool(len(rows))


def _relabel(st, idx, prev, x):
    """Marker labels exchanged by the capture system, undone at frames idx from the prediction x
    (m, 3, F) of the neighbouring frames prev.  A pair (a, b), both seen, is relabelled where each sits
    more than ``outlier_min`` from its own predicted place and within ``outlier_min`` of the other's,
    the exchanged pair three times nearer than the pair as labelled; a pair relabelled in the frame
    before or in this frame stays so while the exchanged assignment is the nearer one (over the seen
    markers of the two: one may be missing, its label on the other's position), and through frames
    in which neither is seen.  ``st.partner``
    (T, m) holds the marker each was exchanged with (−1: none); ``st.target`` and ``st.seen`` follow
    it (:func:`_apply_labels`).  Returns whether a frame's assignment changed."""
    raw, vis = st.capture_target[idx], st.capture_seen[idx]  # (F, m, 3), (F, m)
    pred = np.transpose(x, (2, 0, 1))
    D = np.linalg.norm(raw[:, :, None] - pred[:, None], axis=-1)  # D[t, a, b] = |x̂_a − x_b(pred)|
    own = np.diagonal(D, axis1=1, axis2=2)
    va, vb = vis[:, :, None], vis[:, None]
    omin = st.opts["outlier_min"]
    cross = np.where(va, D, 0) + np.where(vb, np.swapaxes(D, 1, 2), 0)
    same = np.where(va, own[:, :, None], 0) + np.where(vb, own[:, None], 0)
    far = (own[:, :, None] > omin) & (own[:, None] > omin)
    new = va & vb & (D < omin) & (np.swapaxes(D, 1, 2) < omin) & far & (3 * cross < same)
    held = np.zeros_like(new)
    for p in (st.partner[prev], st.partner[idx]):
        t, a = np.nonzero(p >= 0)
        held[t, a, p[t, a]] = True
    unseen = ~(va | vb)  # neither of the pair seen: nothing tells against a relabelling held over
    pairs = np.triu(new | (held & ((cross < same) | unseen)), 1)
    partner = np.full(vis.shape, -1)
    for t, a, b in zip(*np.nonzero(pairs)):
        if partner[t, a] < 0 and partner[t, b] < 0:
            partner[t, a], partner[t, b] = b, a
    changed = np.any(partner != st.partner[idx], axis=1)
    if changed.any():
        _apply_labels(st, idx[changed], partner[changed])
    return bool(changed.any())


def _apply_labels(st, f, partner):
    """Frames f relabelled as ``partner`` (F, m) says: targets and what is seen taken from the capture's
    columns so exchanged; the two markers of a changed pair are used where now seen."""
    m = partner.shape[1]
    cols = np.where(partner >= 0, partner, np.arange(m))
    moved = partner != st.partner[f]
    st.partner[f] = partner
    st.target[f] = st.capture_target[f[:, None], cols]
    st.seen[f] = st.capture_seen[f[:, None], cols]
    st.used[f] = np.where(moved, st.seen[f], st.used[f] & st.seen[f])


def _jumps(st, tol):
    """Frames t whose determined joints jump by more than ``tol`` rad from frame t − 1."""
    d = np.abs(np.diff(st.theta[:, ~st.prob.held], axis=0)).max(axis=1, initial=0)
    return np.flatnonzero(d > tol) + 1


def _repair_slides(st, tol, passes=2):
    """Where the solution jumps (a start or lane that followed another local minimum until it slid into
    the one after the jump), sweep backwards from the frame after the jump over up to one lane
    (:func:`_sweep_back`).  All jumps are repaired at once (vectorised over them)."""
    for _ in range(passes):
        jumps = _jumps(st, tol)
        if not len(jumps):
            return
        first, land = _slides(jumps)
        _sweep_back(st, land, np.maximum(np.r_[0, land[:-1]], first - st.lane_len))  # spans do not overlap


def _limit_runs(st, joints, gap=2, min_len=3):
    """Runs ``[a, b)`` of at least ``min_len`` frames in which one of ``joints`` sits at a limit (runs
    at most ``gap`` frames apart joined, as :func:`_slides` joins jumps)."""
    lo, hi = st.prob.model.limits[joints].T
    th = st.theta[:, joints]
    f = np.flatnonzero(((th <= lo + 1e-6) | (th >= hi - 1e-6)).any(axis=1))
    if not len(f):
        return []
    first, last = _slides(f, gap + 1)
    return [(a, b + 1) for a, b in zip(first, last) if b + 1 - a >= min_len]


def _bridge_limit_runs(st, factor=2.0):
    """Stage 4b: a finger chain that slid into its mirror branch (e.g. a thumb's IP at its limit and
    its MCP short, which two markers fit almost as well) stays there by continuity until that branch
    vanishes.  Each run of frames where one of a chain's joints sits at a limit and the chain fits
    worse than ``factor`` × its median over the take (frames with all its markers used) is solved
    again from the chain's joints interpolated linearly between the frames around the run, with the
    temporal prior about that start (it holds the frames whose chain is under-determined); kept where
    the run's cost is lower than before."""
    for rows, joints, _ in _chains(st):
        used = st.used[:, rows]
        full = used.all(axis=1)
        if not full.any():
            continue
        chain = np.sum(st.res[:, rows] ** 2 * used, axis=1)
        typical = np.median(chain[full])
        for a, b in _limit_runs(st, joints):
            inside = full[a:b]
            if inside.any() and chain[a:b][inside].mean() > factor * typical:
                _bridge_run(st, np.arange(a, b), joints)


def _bridge_run(st, f, joints):
    """Re-solve the frames f (a run) from ``joints`` interpolated between the frames around it."""
    around = [t for t in (f[0] - 1, f[-1] + 1) if 0 <= t < st.T]  # one at either end of the take
    if not around:
        return
    before, after = around[0], around[-1]
    w = ((f - before) / (after - before))[:, None] if after > before else 0.0
    start = st.theta[f].copy()
    start[:, joints] = (1 - w) * st.theta[before, joints] + w * st.theta[after, joints]
    target, used = st.target[f], st.used[f]
    fit = _lm(
        st.prob, target, used, _start(st.prob, target, used, start, st.root[f], ref=start, w2=st.opts["prior"] ** 2), 30
    )
    st.work += fit.work
    was = _saved(st, f)
    res = np.linalg.norm(fit.e, axis=-1)
    if _span_cost(res, used, was) < _span_cost(was["res"], was["used"], was):
        _store(st, f, fit)


def _slides(jumps, gap=3):
    """The slides among the jump frames (sorted): runs of jumps at most ``gap`` frames apart, as their
    first and last frames (a solution that slides into the other minimum over several frames is swept
    back from where it has arrived, past where it left)."""
    new = np.r_[True, np.diff(jumps) > gap]
    starts = np.flatnonzero(new)
    ends = np.r_[starts[1:], len(jumps)] - 1
    return jumps[starts], jumps[ends]


def _sweep_back(st, land, lo, per_chain=False):
    """Re-solve the frames ``lo[i] .. land[i] − 1`` of each span backwards in time, warm-started from
    the frames after them, and keep a span where its cost (over the markers both solves used) is at
    most ``seam_cost`` × the old one; ``per_chain``: keep the re-solve finger by finger where it is
    the smoother one (:func:`_keep_smoother_chains`)."""
    spans = [np.arange(a, b) for a, b in zip(lo, land)]
    frames = np.concatenate(spans)
    chains = [(rows, joints) for rows, joints, _ in _chains(st)]
    before = _span_jumps(st, spans, chains) if per_chain else None
    old = _saved(st, frames)
    st.used[frames] = st.seen[frames]
    for i in range(int(np.max(land - lo, initial=0))):
        idx = land - 1 - i
        idx = idx[idx >= lo]
        _step(st, idx, idx + 1, np.minimum(idx + 2, st.T - 1))
    after = _span_jumps(st, spans, chains) if per_chain else None
    at = 0
    for i, f in enumerate(spans):
        sel = slice(at, at + len(f))
        at += len(f)
        was = {k: v[sel] for k, v in old.items()}
        if per_chain:
            _keep_smoother_chains(st, f, was, chains, before[i], after[i])
        elif not _fits_as_well(st, st.res[f], st.used[f], was):
            _restore(st, f, was)


_SAVED = ("theta", "root", "cost", "used", "res")  # what a re-sweep changes, kept to restore


def _saved(st, f):
    """{name in _SAVED: a copy of the frames f of ``st``}, for :func:`_restore`."""
    return {k: getattr(st, k)[f].copy() for k in _SAVED}


def _fits_as_well(st, res, used, was, rows=slice(None)):
    """Whether a re-solve with marker residuals ``res`` (F, m) over ``used`` fits the span as well as the
    old solve ``was`` did: its cost at most ``seam_cost`` × the old one, both over ``rows`` and the
    markers both used (:func:`_span_cost`)."""
    return _span_cost(res, used, was, rows) <= st.opts["seam_cost"] * _span_cost(was["res"], was["used"], was, rows)


def _span_cost(res, used, was, rows=slice(None)):
    """Σ of squared marker residuals ``res`` (F, m) over ``rows``, counting the markers both the solve
    with ``used`` and the old one (``was["used"]``) used (+ a floor of 1e-10 m² a frame)."""
    both = (used & was["used"])[:, rows]
    return float(np.sum(res[:, rows] ** 2 * both)) + 1e-10 * len(res)


def _restore(st, f, was):
    """Put the frames f of ``st`` back as ``was`` ({name in _SAVED: old values}) had them."""
    for k, v in was.items():
        getattr(st, k)[f] = v


def _keep_smoother_chains(st, f, was, chains, before, after):
    """Of the backward re-solve of span f, keep each finger chain's joints where that chain fits as
    well (``seam_cost``), joins the frame after the span within ``seam_tol``, and jumps no more at the
    span's first frame and inside it than before (or within ``seam_tol``); the other chains, the shared
    joints and the root stay as they were, unless every chain is kept.  before/after (C, 3): each
    chain's largest jump inside the span, at its first frame and at the frame after it (rad,
    :func:`_span_jumps`).  The mixture is kept only if the span's whole cost passes ``seam_cost``."""
    tol = st.opts["seam_tol"]
    new_res, new_used = st.res[f].copy(), st.used[f].copy()
    keep = [
        _fits_as_well(st, new_res, new_used, was, rows) and a[2] <= tol and a.max() <= max(b.max(), tol)
        for (rows, _), b, a in zip(chains, before, after)
    ]
    if all(keep):
        if not _fits_as_well(st, new_res, new_used, was):
            _restore(st, f, was)
        return
    theta, used = was["theta"].copy(), was["used"].copy()
    for (rows, joints), k in zip(chains, keep):
        if k:
            theta[:, joints], used[:, rows] = st.theta[f][:, joints], new_used[:, rows]
    _restore(st, f, was)
    if any(keep):
        e = _evaluate(st.prob, st.target[f], used, theta, was["root"])[3]
        d2 = np.einsum("tkc,tkc->tk", e, e)
        if _fits_as_well(st, np.sqrt(d2), used, was):
            st.theta[f], st.used[f], st.cost[f], st.res[f] = theta, used, d2.sum(axis=1), np.sqrt(d2)


def _span_jumps(st, spans, chains):
    """(S, C, 3): per span and finger chain, the chain's largest :func:`_entry_jump` inside the span
    (after its first frame), at its first frame, and at the frame after it."""
    out = np.zeros((len(spans), len(chains), 3))
    for i, f in enumerate(spans):
        inner, first, exit_ = f[1:], f[:1], np.array([min(f[-1] + 1, st.T - 1)])
        for c, (_, joints) in enumerate(chains):
            out[i, c] = (
                _entry_jump(st, inner, joints).max(initial=0.0),
                _entry_jump(st, first, joints)[0],
                _entry_jump(st, exit_, joints)[0],
            )
    return out


def _entry_jump(st, frames, joints=None):
    """(F,) largest change of the determined joints (or of ``joints``) at each of ``frames`` against the
    extrapolation of the two frames before it (rad); 0 where there are not two."""
    cols = ~st.prob.held if joints is None else joints
    out = np.zeros(len(frames))
    ok = frames >= 2
    if ok.any():
        j = frames[ok]
        pred = 2 * st.theta[j - 1][:, cols] - st.theta[j - 2][:, cols]
        out[ok] = np.abs(st.theta[j][:, cols] - pred).max(axis=1, initial=0.0)
    return out


def _seam_jump(st, lanes):
    """(L,) :func:`_entry_jump` at each lane's first frame (lane 0 has none)."""
    return _entry_jump(st, st.starts[lanes])


def _seams(st, passes=4):
    """Re-sweep lanes whose start jumps against the lane before (another branch) from that lane's end;
    keep the re-sweep where its lane cost (over the markers both solves used) is at most ``seam_cost`` ×
    the old one (continuity wins ties).  A seam still left is mended the other way: the lane before is
    swept back from it, finger by finger where smoother (:func:`_keep_smoother_chains`), the latest
    seam first."""
    lanes = np.arange(1, len(st.starts))
    for _ in range(passes):
        bad = lanes[_seam_jump(st, lanes) > st.opts["seam_tol"]]
        if not len(bad):
            return
        spans = [np.arange(st.starts[k], min(st.starts[k] + st.lane_len, st.T)) for k in bad]
        olds = [_saved(st, f) for f in spans]
        st.used[np.concatenate(spans)] = st.seen[np.concatenate(spans)]
        _sweep(st, bad, warm=True)
        for f, was in zip(spans, olds):
            if not _fits_as_well(st, st.res[f], st.used[f], was):
                _restore(st, f, was)
        lanes = bad
    left = lanes[_seam_jump(st, lanes) > st.opts["seam_tol"]]
    if len(left):  # the lane before may be the one on another branch: sweep it back from this one
        for k in left[::-1]:  # the latest first: a lane before is swept back from one already mended
            _sweep_back(st, st.starts[k : k + 1], st.starts[k - 1 : k], per_chain=True)


def _report_seams(st):
    """The issue naming the lane seams that jump by more than ``seam_tol`` in the finished solution."""
    lanes = np.arange(1, len(st.starts))
    left = lanes[_seam_jump(st, lanes) > st.opts["seam_tol"]]
    if len(left):
        st.issues.append(
            f"{len(left)} lane seams jump by more than {np.degrees(st.opts['seam_tol']):.0f} deg "
            f"(frames {', '.join(map(str, st.starts[left][:8]))})"
        )


def _drop_chains(st):
    """In a frame where a marker was dropped as an outlier, the other markers of its chain (those on
    links that the dropped marker's joints move) are set aside too: the solve bent that chain towards
    the bad marker, so its joints are taken from the neighbouring frames instead (:func:`_fill_gaps`);
    the root and the other chains are re-solved from the markers left (the bad marker tilted them too).
    A marker dropped on both sides of a few frames (:func:`_bridge_drops`) is dropped in them too."""
    dropped = _bridge_drops(st.seen & ~st.used, st.seen, st.opts["bridge"])
    st.used &= ~dropped
    st.dropped = dropped
    if not dropped.any():
        return
    own = np.zeros(st.prob.model.n, bool)
    for _, joints, _ in _chains(st):
        own[joints] = True
    moves = st.prob.moves & own[None]
    share = (moves.astype(np.int32) @ moves.T.astype(np.int32)) > 0  # (m, m) markers sharing a joint
    st.used &= ~((dropped.astype(np.int32) @ share.astype(np.int32)) > 0)
    f = np.flatnonzero(dropped.any(axis=1))
    fit = _lm(
        st.prob,
        st.target[f],
        st.used[f],
        _start(st.prob, st.target[f], st.used[f], st.theta[f], st.root[f]),
        st.opts["iterations"] + 4,
    )
    st.work += fit.work
    st.theta[f], st.root[f], st.cost[f] = fit.theta, fit.root, fit.cost


def _bridge_drops(dropped, seen, gap):
    """``dropped`` (T, m) with every run of at most ``gap`` frames between two drops of the same marker
    dropped too (where seen).  A swapped or knocked marker is not caught in every frame it is wrong:
    where it happens to sit near a pose the chain can reach, its residual stays small and the solve
    bends the chain to it (a swapped index/middle label: a 20–40° PIP/MCP swing inside the swap)."""
    if gap <= 0 or not dropped.any():
        return dropped
    T = len(dropped)
    t = np.arange(T)[:, None]
    last = np.maximum.accumulate(np.where(dropped, t, -(gap + 2)), axis=0)  # the latest drop at or before t
    nxt = np.minimum.accumulate(np.where(dropped, t, T + gap + 2)[::-1], axis=0)[::-1]  # the next one at or after
    return dropped | (seen & (nxt - last <= gap + 1))


def _fill_gaps(st):
    """Joints that move no used marker in a frame: interpolated in time from the frames that determine
    them; undetermined joints: their rest value.  Runs longer than ``opts["fill_run"]`` frames are
    guesses, not measurements: their frames are flagged (``st.filled``) and each joint's said."""
    observed = _observed(st, slice(None))
    st.filled = np.zeros(st.T, bool)
    for j in np.flatnonzero(~observed.all(axis=0) & ~st.prob.held):
        ok = observed[:, j]
        if ok.any():
            st.theta[~ok, j] = np.interp(np.flatnonzero(~ok), np.flatnonzero(ok), st.theta[ok, j])
        long = [(a, b) for a, b in true_runs(~ok) if b - a > st.opts.get("fill_run", np.inf)]
        for a, b in long:
            st.filled[a:b] = True
        if long:
            a, b = max(long, key=lambda r: r[1] - r[0])
            st.issues.append(
                f"joint {st.prob.model.names[j]} moves no seen marker in {sum(b - a for a, b in long)} frame(s) "
                f"in {len(long)} run(s) longer than {st.opts['fill_run']} frames (the longest {a}..{b - 1}): "
                f"interpolated in time there, those frames flagged"
            )
    st.theta[:, st.prob.held] = st.prob.rest[st.prob.held]


def _chains(st):
    """Per marker group: its rows and the joints only it depends on that are determined (the finger's
    own joints): ``[(rows, joints)]``; shared joints (the wrist) and the root are not smoothed."""
    owners = np.zeros(st.prob.model.n, int)
    for _, joints, _, _ in st.prob.groups:
        owners[joints] += 1
    out = []
    for rows, joints, mask, _ in st.prob.groups:
        own = joints[(owners[joints] == 1) & ~st.prob.held[joints]]
        if len(own):
            out.append((rows, own, mask[:, np.isin(joints, own)]))
    return out


def _second_difference(lengths):
    """DᵀD for second differences inside each of consecutive spans of the given lengths (none across
    span ends), as its upper band ``(3, Σ lengths)`` for :func:`scipy.linalg.solveh_banded`."""
    n = int(np.sum(lengths))
    ends = np.cumsum(lengths)
    starts = ends - np.asarray(lengths)
    i = np.concatenate([np.arange(a, e - 2) for a, e in zip(starts, ends) if e - a >= 3] or [np.zeros(0, int)])
    band = np.zeros((3, n))
    for k, c in enumerate((1.0, 4.0, 1.0)):
        np.add.at(band[2], i + k, c)
    np.add.at(band[1], i + 1, -2.0)  # (i, i+1) and (i+1, i+2) sit at the later index
    np.add.at(band[1], i + 2, -2.0)
    np.add.at(band[0], i + 2, 1.0)  # (i, i+2)
    return band


def _dtd(band, th):
    """DᵀD θ for θ (T, q) with DᵀD given by its upper band (3, T) (see :func:`_second_difference`)."""
    y = band[2][:, None] * th
    y[:-1] += band[1][1:, None] * th[1:]
    y[1:] += band[1][1:, None] * th[:-1]
    y[:-2] += band[0][2:, None] * th[2:]
    y[2:] += band[0][2:, None] * th[:-2]
    return y


def _rough_spans(st, tol, jump, margin=32):
    """Contiguous spans ``[(a, b)]`` of frames around those where a chain's own joint accelerates by
    more than ``tol`` rad per frame² and 5 × its median (a flip, a wandering fit; not the steady
    jitter of noise) or steps by more than ``jump`` rad in a frame (where the jitter itself is that
    large), ``margin`` frames each side; spans less than ``margin`` apart are joined."""
    bad = np.zeros(st.T, bool)
    for _, joints, _ in _chains(st):
        th = st.theta[:, joints]
        d2 = np.abs(np.diff(th, 2, axis=0))
        bad[1:-1] |= np.any(d2 > np.maximum(tol, 5 * np.median(d2, axis=0)), axis=1)
        step = np.any(np.abs(np.diff(th, axis=0)) > jump, axis=1)
        bad[:-1] |= step
        bad[1:] |= step
    if not bad.any():
        return []
    bad = np.convolve(bad, np.ones(2 * margin + 1), mode="same") > 0
    spans = []
    for a, b in true_runs(bad):
        if spans and a - spans[-1][1] < margin:  # a short stretch between two spans joins them
            spans[-1] = (spans[-1][0], int(b))
        else:
            spans.append((int(a), int(b)))
    return [(a, b) for a, b in spans if b - a >= 5]


def _smooth(st, mu, tol, jump, passes=2):
    """Temporal smoothing (forward–backward in one solve) of each finger's own joints over the spans
    of :func:`_rough_spans`: per chain, a Gauss–Newton step of ``Σ_t |e_t(θ_t)|² + μ Σ_t |θ_{t+1} −
    2θ_t + θ_{t−1}|²`` over the span's frames at once (block-banded normal equations ``(JᵀJ)_t + μ
    DᵀD``), kept per chain and span where it lowers that cost.  It carries solutions through frames where a
    finger's markers leave its joints ill-determined (gaps, near-singular postures) from the frames
    on both sides, and removes jitter and short flips between nearly equal fits."""
    if mu <= 0:
        return
    spans = _rough_spans(st, tol, jump)
    if spans:
        ext = [(max(a - 2, 0), min(b + 2, st.T)) for a, b in spans]  # two pinned frames each side
        f = np.concatenate([np.arange(a, b) for a, b in ext])
        free = np.concatenate([(t >= a) & (t < b) for (a, b), t in zip(spans, (np.arange(*e) for e in ext))])
        _smooth_span(st, f, [b - a for a, b in ext], mu, passes, free)
        st.cost[f] = _evaluate(st.prob, st.target[f], st.used[f], st.theta[f], st.root[f])[-1]


def _smooth_span(st, f, lengths, mu, passes, free):
    """:func:`_smooth` on the frames f: consecutive spans of the given lengths, solved together (no
    coupling across their ends) and each chain's step kept span by span where it lowers that span's
    cost (one span's flip is not held back by another span the step does not help); frames where
    ``free`` is False stay as they are (the span's neighbours, so that its ends join them smoothly).
    Chains share no markers, so all step at once."""
    band = _second_difference(lengths)
    seg = np.repeat(np.arange(len(lengths)), lengths)
    lo, hi = st.prob.model.limits.T
    chains = _chains(st)
    tg, used, root = st.target[f], st.used[f], st.root[f]
    x, P, A, e, _ = _evaluate(st.prob, tg, used, st.theta[f], root)
    for _ in range(passes):
        theta = st.theta[f]
        trial = theta.copy()
        old = []
        for rows, joints, mask in chains:
            delta = _chain_step(theta, used, x, P, A, e, rows, joints, mask, mu, band, free)
            trial[:, joints] = np.clip(theta[:, joints] + delta, lo[joints], hi[joints])
            old.append(_chain_costs(e, rows, theta[:, joints], band, seg, mu))
        en = _evaluate(st.prob, tg, used, trial, root)[3]
        changed = False
        for (rows, joints, _), c_old in zip(chains, old):
            better = (_chain_costs(en, rows, trial[:, joints], band, seg, mu) < c_old)[seg]
            if better.any():
                theta[np.ix_(better, joints)] = trial[np.ix_(better, joints)]
                changed = True
        st.theta[f[free]] = theta[free]
        if not changed:
            break
        x, P, A, e, _ = _evaluate(st.prob, tg, used, theta, root)


def _chain_costs(e, rows, th, band, seg, mu):
    """Per span (S,): one chain's smoothing cost ``Σ_t |e_t|² + μ Σ_t |Δ²θ_t|²`` over its markers
    ``rows`` of the residuals e (T, m, 3) and its joints' angles th (T, q); seg (T,) each frame's
    span (DᵀD has no coupling across span ends, so θᵀ DᵀD θ splits frame by frame into spans)."""
    per_frame = np.sum(e[:, rows] ** 2, axis=(1, 2)) + mu * np.sum(th * _dtd(band, th), axis=1)
    return np.bincount(seg, per_frame, minlength=seg[-1] + 1)


def _chain_step(theta, used, x, P, A, e, rows, joints, mask, mu, band, free):
    """The smoothing Gauss–Newton step δ (T, q) of one chain; δ = 0 on the frames that are not
    ``free`` (their rows of the normal equations are replaced by δ_t = 0)."""
    from scipy.linalg import solveh_banded

    T, q = len(theta), len(joints)
    J = _group_jacobian(x[rows], P, A, joints, mask)[:, :, 6:] * np.repeat(used[:, rows], 3, axis=1)[..., None]
    er = e[:, rows].reshape(T, -1)
    H = np.swapaxes(J, 1, 2) @ J  # (T, q, q)
    th = theta[:, joints]
    grad = _dtd(band, th)  # DᵀD θ
    g = np.einsum("tri,tr->ti", J, er) - mu * grad
    ab = np.zeros((2 * q + 1, T * q))  # upper band, index t q + a
    for a in range(q):
        for b in range(a, q):
            ab[2 * q - (b - a), b + q * np.arange(T)] += H[:, a, b]
    for k in range(3):
        off = 2 - k
        ab[2 * q - off * q, off * q :] += mu * np.repeat(band[k, off:], q)
    pinned = np.repeat(~free, q)
    ab[:, pinned] = 0.0  # column k of the upper band sits at ab[:, k]: zero the pinned rows/columns
    for k in range(1, 2 * q + 1):
        ab[2 * q - k, k:][pinned[:-k]] = 0.0
    ab[2 * q] += np.where(pinned, 1.0, 1e-12)
    g = np.where(pinned.reshape(T, q), 0.0, g)
    return solveh_banded(ab, g.reshape(-1), check_finite=False).reshape(T, q)


def undetermined_issue(names):
    """The issue that says the markers do not determine the joints ``names`` (held at rest)."""
    return f"the markers do not determine joint(s) {', '.join(names)}: held at rest (limit-clamped)"


def _result(st, min_markers, max_residual, names):
    """IKResult from a finished state: residuals, flags, outliers and issues."""
    prob, T = st.prob, st.T
    count = st.used.sum(axis=1)
    rms = np.sqrt(st.cost / np.maximum(count, 1))
    rms[count == 0] = np.nan
    seen_count = st.seen.sum(axis=1)
    dropped = st.seen & ~st.used if st.dropped is None else st.dropped
    outliers = [(int(t), names[k]) for t, k in zip(*np.nonzero(dropped))]
    relabelled = _relabelled(st.partner, st.used, names)
    flagged = (seen_count < min_markers) | ~(rms <= max_residual) | dropped.any(axis=1)
    if st.filled is not None:
        flagged |= st.filled
    flagged[[t for t, _, _ in relabelled]] = True
    held = tuple(prob.model.names[j] for j in np.flatnonzero(prob.held))
    issues = list(st.issues)
    if held:
        issues.append(undetermined_issue(held))
    if outliers:
        per = {}
        for t, k in outliers:
            per.setdefault(k, []).append(t)
        for k, ts in per.items():
            issues.append(f"marker {k!r} dropped as an outlier in {len(ts)} frame(s) (first {ts[0]}, last {ts[-1]})")
    issues += _swap_issues(relabelled)
    k = int(flagged.sum())
    msg = (
        f"solved {T} frames, RMS residual median {np.nanmedian(rms) * 1e3:.3f} mm"
        if k == 0
        else f"{k} of {T} frames flagged (fewer than {min_markers} markers seen, a marker dropped as an outlier "
        "or relabelled, "
        f"or RMS residual above {max_residual * 1e3:g} mm): frames "
        f"{', '.join(map(str, np.flatnonzero(flagged)[:10]))}{' ...' if k > 10 else ''}"
    )
    if k:
        issues.append(msg)
    return IKResult(
        theta=st.theta,
        root=st.root,
        residual_mm=rms * 1e3,
        markers_seen=seen_count,
        flagged=flagged,
        success=k == 0,
        message=msg,
        iterations=st.work / max(T, 1),
        undetermined=held,
        outliers=outliers,
        issues=issues,
        relabelled=relabelled,
    )


def _relabelled(partner, used, names):
    """``[(frame, marker a, marker b)]`` of the pairs relabelled (``partner`` (T, m), :func:`_relabel`)
    where one of them is used."""
    t, a = np.nonzero((partner >= 0) & used)
    return sorted({(int(f), *sorted((names[i], names[j]))) for f, i, j in zip(t, a, partner[t, a])})


def _swap_issues(relabelled):
    """One issue per pair of markers relabelled (:func:`_relabelled`)."""
    pairs = {}
    for t, a, b in relabelled:
        pairs.setdefault((a, b), []).append(t)
    return [
        f"markers {a!r} and {b!r} swap labels in {len(ts)} frame(s) (first {ts[0]}, last {ts[-1]}): relabelled there"
        for (a, b), ts in pairs.items()
    ]


def _initial_state(model, marker_set, capture, lane, opts):
    """The sweep's state before any frame is solved: the targets (T, m, 3) and what is seen, every frame
    at rest, lanes of ``lane`` frames (default ``clip(T // 64, 64, 256)``)."""
    try:
        marker_set.check(model, capture)
    except IcapError:
        raise
    except ValueError as e:
        raise IcapError(str(e)) from None
    target = capture.markers[:, marker_set.indices_in(capture)]  # (T, m, 3)
    seen = np.all(np.isfinite(target), axis=-1)
    target = np.where(seen[..., None], target, 0.0)
    T, m = seen.shape
    prob = _Problem.build(model, marker_set.links, marker_set.offsets, present=seen.any(axis=0))
    lane = int(np.clip(T // 64, 64, 256)) if lane is None else max(1, int(lane))
    return _State(
        prob,
        target,
        seen,
        seen.copy(),
        np.tile(prob.rest, (T, 1)),
        np.tile(np.eye(4), (T, 1, 1)),
        np.zeros(T),
        np.arange(0, T, lane),
        lane,
        opts,
        run=np.zeros((T, m), np.int32),
        res=np.zeros((T, m)),
        capture_target=target.copy(),
        capture_seen=seen.copy(),
        partner=np.full((T, m), -1),
    )


_SMOOTH_JUMP = float(np.radians(5.0))  # rad/frame: solve_ik's default smooth_jump


def solve_ik(
    model,
    marker_set,
    capture,
    *,
    iterations=2,
    lane=None,
    min_markers=None,
    max_residual=0.005,
    outlier_factor=5.0,
    outlier_min=0.005,
    max_dropped=2,
    seam_tol=0.14,
    seam_cost=1.05,
    tol=0.1,
    prior=3e-3,
    smooth=1e-3,
    smooth_tol=0.06,
    smooth_jump=_SMOOTH_JUMP,
    max_jump_span=0.5,
    bridge_span=0.1,
    fill_span=0.1,
) -> IKResult:
    """θ(t) and T_world_root(t) for every frame of ``capture`` from the markers of ``marker_set``.

    Returns an :class:`IKResult`: theta ``(T, n)``, root ``(T, 4, 4)``, flagged ``(T,)``, residual_mm
    ``(T,)``, undetermined joint names, outliers ``[(frame, marker)]`` and issues.

    iterations: LM iterations per frame in the sweep; tol (rad): a frame whose step moved no joint by
    more stops after it, unless its cost is above twice its predecessor's (a GN step from the
    neighbour's solution is then within O(tol²) of the frame's optimum).
    lane: frames per lane (default ``clip(T // 64, 64, 256)``).  min_markers: fewer seen markers flag the
    frame (default ``min(⌈(6 + n_determined) / 3⌉ + 1, m // 2 + 1)``).  max_residual (m): a larger RMS
    residual flags the frame.  A marker whose residual exceeds both ``outlier_factor`` × the frame's
    median and ``outlier_min`` (m) is dropped in that frame (at most ``max_dropped``).  seam_tol (rad):
    a lane start that leaves the extrapolation of the frames before it by more is re-swept from them,
    kept when its cost is at most ``seam_cost`` × the old one; so is a span before a jump (swept
    backwards).  prior (m/rad): weight of the temporal prior ``prior² |θ − θ_pred|²`` of each swept
    frame (0: the per-frame optimum).  smooth (m²/rad²), smooth_tol (rad/frame²), smooth_jump
    (rad/frame): the weight of the second-difference penalty of the smoothing pass, and the
    acceleration or the step that starts a smoothed span (smooth = 0: none; a finger whose markers tell
    a joint weakly jitters by degrees a frame, so its median acceleration hides a 5° step).  With a
    joint's data curvature c (m²/rad², e.g. 6e-5 for a glove's little PIP, its marker 8 mm from the
    joint) the pass passes a motion of ω rad/frame by c / (c + smooth (2 − 2 cos ω)²): half at 8 Hz
    at 100 Hz for that joint with the default 1e-3, 16 Hz for a marker 30 mm out (voluntary finger
    motion has little above 5-8 Hz); 2e-4 (before) let a glove's little finger slide 25° along a
    valley of equal fits and back, 5° a frame.  max_jump_span (s): the longest a
    marker is dropped in a row for being far from its prediction.  bridge_span (s): a marker dropped on
    both sides of at most this long is dropped in between too (0: not).  fill_span (s): a joint that
    moves no seen marker for longer than this (its marker lost for a while) is interpolated in time
    there and those frames flagged, with an issue naming the joint.  With ``prior=0, smooth=0``
    and enough iterations every frame is at its own least-squares optimum; the defaults trade a little
    of it for temporal consistency.
    IcapError naming the marker when the marker set does not fit the model or the capture.
    """
    st = _initial_state(
        model,
        marker_set,
        capture,
        lane,
        opts={
            "iterations": iterations,
            "tol": tol,
            "prior": prior,
            "outlier_factor": outlier_factor,
            "outlier_min": outlier_min,
            "max_dropped": max_dropped,
            "seam_tol": seam_tol,
            "seam_cost": seam_cost,
            "max_run": max(1, round(max_jump_span * capture.rate)) if capture.rate else 50,
            "bridge": round(bridge_span * capture.rate) if capture.rate else 4,
            "fill_run": max(1, round(fill_span * capture.rate)) if capture.rate else 10,
        },
    )
    if min_markers is None:
        min_markers = min(-(-(6 + int((~st.prob.held).sum())) // 3) + 1, len(marker_set.names) // 2 + 1)
    _sweep(st, np.arange(len(st.starts)))
    _seams(st)
    _repair_slides(st, seam_tol)
    _bridge_limit_runs(st)
    _drop_chains(st)
    _fill_gaps(st)
    _smooth(st, smooth, smooth_tol, smooth_jump)
    _report_seams(st)
    return _result(st, min_markers, max_residual, marker_set.names)
