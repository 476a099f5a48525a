"""Interaction synthesis (notes §7): the captured interaction trajectory (θr, C) replayed against a new
scene, one linear complementarity problem per step.

A step from k to k+1, in named stages:

1. contacts: every hand proxy near a body mesh, every vertex of a dynamic body near a static one,
   and every vertex of a static body near a dynamic one; per contact the points, the outward normal
   d_i0 (of the side that is pushed back, B), the separation s_i0 and the friction cone D_i, E_i,
   F_i (§7.1.1).
2. assembly: contact i pushes side A (the hand, a dynamic body resting on something, or a static
   body's vertex, which does not move) with f_i and
   side B with −f_i.  Its relative motion over the step is (eq. 10, generalised to any pair)

       Δu = (G + K) f + J (θr(k+1) − θ(k)) + (T_Δ x − x) + Σ_b σ_b h Γ Ad_b φ̄_b,

   G = J C Jᵀ the hand's compliance over the hand contacts (eq. 5), K = Σ_b S_b Γ W_b Γᵀ S_b the
   bodies' mobility (−U_φ of §7.1.2; S_b = ±1 on the rows where body b is side A/B), φ̄_b the
   bodies' free velocities.  Using θ(k) itself rather than θr(k) + C Jᵀ f(k) is eq. 10 with the
   drift θ_err of eq. 7 folded in, so it does not accumulate; T_Δ = T_root(k+1) T_root(k)⁻¹ is the
   captured root's own (kinematic) motion over the step, moving hand points x with it.  With f = D β this gives the LCP of
   §7.1.3, [[Dᵀ(G + K)D, −Eᵀ], [F, 0]] (β, λ) + (s + Dᵀ q₀, 0) ⊥ (β, λ).
   Each polyhedral cone is turned so that one edge lies along the contact's slip direction under
   exact (circular) Coulomb friction at the last step (:func:`_coulomb_slip`): the polyhedral cone
   is exact for a contact that goes on sliding that way, and a sticking contact is unaffected.
3. lcp: Lemke's method, warm-started from the previous step's basis (matched contact by contact);
   a failure is retried cold, then with a slight regularisation; if it still fails the previous
   forces are kept for the contacts that persist and the frame is flagged, never silently zeroed.
4. integration: θ(k+1) = θr(k+1) + C(k+1) Jᵀ f(k+1); every dynamic body takes its Euler step.
5. look-ahead: the contacts where the step ended (which the next step starts from).  The step is
   linear in its contacts; if it ends deeper than a tolerance inside a surface (a contact it did not
   have, e.g. a finger springing free of one contact onto another surface, or the lag of a linearised
   normal on a curved surface), it is solved again with that surface's tangent plane, as seen from the
   step's start, added as a constraint: n·(x_A − c) >= 0 with c and n from where the step ended (from
   the first penetrating point along the way when the step moved a proxy more than the margin).
   If the corrections run out with the step still ending inside (a snap the linearisation at the
   step's start cannot follow), the step is solved again from where it ended, at the same θr and C:
   one more iteration of the quasi-static equilibrium, linearised there (only the last is output).

Results are reported per frame of the trajectory (``substeps`` steps per frame).
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from .compliance import InteractionTrajectory
from .contact import CoherentQuery, crease_points, friction_basis
from .kinematics import Pose
from .lcp import lcp_residual, lemke
from .rigid_body import Body, BodyState, free_velocity, integrate, mobility
from .spatial import adjoint, cross, gamma, invert_transform, transform_points

__all__ = ["Scene", "SynthesisResult", "synthesize"]


@dataclass
class Scene:
    """bodies [Body]; friction μ for contacts whose body gives none; gravity (3,) m/s²."""

    bodies: list
    friction: float = 0.6
    gravity: tuple = (0.0, 0.0, -9.81)

    def __post_init__(self):
        self.bodies = list(self.bodies)
        for b in self.bodies:
            if not isinstance(b, Body):
                raise ValueError(f"Scene: {b!r} is not a solver.Body")
        if not self.friction >= 0:
            raise ValueError(f"Scene: friction {self.friction} must be >= 0")


@dataclass
class SynthesisResult:
    """Per frame: theta (T, n), body_poses (T, n_bodies, 4, 4) T_world_body, proxy_forces
    (T, n_proxies, 3) total contact force on each proxy (on the hand, world), contacts (list of T
    dicts of arrays, one row per contact: proxy (-1 for body–body), pushed (-1 the hand, else the
    body whose point it is), body (the body whose surface it is), point (on ``pushed``), normal (out
    of ``body``), force (world, on ``pushed``; ``body`` takes −force), separation), lcp_status
    (T,) the worst status of the frame's steps, failed_frames, theta_err (T,) max |θ_err| of eq. 7
    (rad), penetration (T,) deepest penetration at the start of the frame's steps (m), timings (s per
    stage), success (no failed frame), status, message, steps, pivots (LCP pivots over the run),
    corrections (steps solved again after the look-ahead found them penetrating: with a surface's
    plane added, or from where they ended)."""

    times: np.ndarray
    theta: np.ndarray
    body_poses: np.ndarray
    proxy_forces: np.ndarray
    contacts: list
    lcp_status: np.ndarray
    failed_frames: list
    theta_err: np.ndarray
    penetration: np.ndarray
    timings: dict = field(default_factory=dict)
    success: bool = True
    status: str = "ok"
    message: str = ""
    steps: int = 0
    pivots: int = 0
    corrections: int = 0


@dataclass
class _Ahead:
    """Where a step ended, the next step's start: the hand's pose, its root T_world_root, the bodies'
    poses T_world_body and the contacts found there."""

    pose: Pose
    root: np.ndarray
    body_poses: list
    contacts: "_Contacts"


@dataclass
class _Contacts:
    """The contact set of one step (K contacts): A is the hand (-1) or a body index, B a body index."""

    key: list
    proxy: np.ndarray
    link: np.ndarray
    side_a: np.ndarray
    side_b: np.ndarray
    point: np.ndarray           # (K, 3) world: the A-side material point (hand surface / body vertex)
    normal: np.ndarray          # (K, 3) world, out of B towards A
    separation: np.ndarray      # (K,)
    mu: np.ndarray              # (K,)

    @classmethod
    def concat(cls, parts):
        """One contact set from parts: dicts of the fields above (key a list, the rest arrays or
        scalars per contact, in the same order)."""
        if not parts:
            return cls([], *(np.zeros((0, 3) if f in ("point", "normal") else (0,), dtype=t)
                             for f, t in _FIELDS))
        return cls([k for p in parts for k in p["key"]],
                   *(np.concatenate([np.asarray(p[f], dtype=t).reshape((-1, 3) if f in ("point", "normal") else -1)
                                     for p in parts]) for f, t in _FIELDS))


_FIELDS = (("proxy", int), ("link", int), ("side_a", int), ("side_b", int), ("point", float),
           ("normal", float), ("separation", float), ("mu", float))


def _rows(key, side_a, side_b, point, normal, separation, mu, proxy=None, link=None):
    """The fields of :class:`_Contacts` for K contacts of one kind: keys (K,), side A (-1 the hand) and
    side B, points, normals (world) and separations; proxy and link -1 where not given."""
    K = len(key)
    return dict(key=key, proxy=np.full(K, -1) if proxy is None else proxy, link=np.full(K, -1) if link is None else link,
                side_a=np.full(K, side_a), side_b=np.full(K, side_b), point=point, normal=normal,
                separation=separation, mu=np.full(K, mu))


def _hand_contacts(model, frames, bodies, poses, margin, mu_scene, queries):
    centers = transform_points(frames[model.proxy_links], model.proxy_centers)       # (P, 3)
    radii = model.proxy_radii
    for b, (body, T_wb) in enumerate(zip(bodies, poses)):
        local = transform_points(invert_transform(T_wb), centers)
        c, n, d = queries[("h", b)].nearest(local, radii + margin)
        sep = d - radii
        hit = np.flatnonzero(np.isfinite(d) & (sep < margin))
        if not len(hit):
            continue
        n_w = n[hit] @ T_wb[:3, :3].T
        yield _rows([("h", int(p), b) for p in hit], -1, b, centers[hit] - radii[hit, None] * n_w, n_w, sep[hit],
                    mu_scene if body.friction is None else body.friction, proxy=hit, link=model.proxy_links[hit])


def _body_contacts(bodies, poses, margin, mu_scene, queries, points):
    """Contacts of every dynamic body a with every static body b, found from both sides: a's points
    against b's mesh (A = a), and b's points within a's bounding sphere against a's mesh (A = b, the
    static side, so that the contact's normal is out of a's surface).  A body's points (``points``,
    :func:`_contact_points`) are its vertices and points along its creases, so that an edge crossing
    an edge is held apart at one of them."""
    for a, (body_a, T_a) in enumerate(zip(bodies, poses)):
        if not body_a.dynamic:
            continue
        local_a, extent = points[a]
        verts = transform_points(T_a, local_a)
        for b, (body_b, T_b) in enumerate(zip(bodies, poses)):
            if b == a or body_b.dynamic:
                continue
            mus = [x for x in (body_a.friction, body_b.friction) if x is not None]
            mu = min(mus) if mus else mu_scene
            c, n, d = queries[(a, b)].nearest(transform_points(invert_transform(T_b), verts), margin)
            hit = np.flatnonzero(np.isfinite(d) & (d < margin))
            if len(hit):
                yield _rows([("b", a, int(v), b) for v in hit], a, b, verts[hit], n[hit] @ T_b[:3, :3].T, d[hit], mu)
            fixed = points[b]
            near = np.asarray(fixed.query_ball_point(T_a[:3, 3], extent + margin), dtype=np.int64)
            if not len(near):
                continue
            c, n, d = body_a.query.nearest(transform_points(invert_transform(T_a), fixed.data[near]), margin)
            hit = np.flatnonzero(np.isfinite(d) & (d < margin))
            if len(hit):
                yield _rows([("s", b, int(v), a) for v in near[hit]], b, a, fixed.data[near[hit]],
                            n[hit] @ T_a[:3, :3].T, d[hit], mu)


def _contact_points(bodies, spacing):
    """Per body, the points at which it touches other bodies: its vertices and points every ``spacing``
    along its creases (:func:`crease_points`); for a moving body in its own frame, with their largest
    distance from its origin ((P, 3), reach), for a static one as a k-d tree in the world."""
    out = {}
    for b, body in enumerate(bodies):
        pts = np.concatenate([body.vertices, crease_points(body.vertices, body.faces, spacing)])
        out[b] = ((pts, float(np.linalg.norm(body.vertices, axis=1).max())) if body.dynamic
                  else cKDTree(transform_points(body.pose, pts)))
    return out


def _find_contacts(model, frames, bodies, poses, margin, mu_scene, queries, points):
    return _Contacts.concat([*_hand_contacts(model, frames, bodies, poses, margin, mu_scene, queries),
                             *_body_contacts(bodies, poses, margin, mu_scene, queries, points)])


def _half_spaces(cs, found, deep, model, pose, moved, bodies, poses, poses_next):
    """``cs`` (the contacts at the step's start) with the contacts ``deep`` of ``found`` (those the
    step's result penetrates) as half-spaces seen from the start: the surface point c and normal n of
    where the step ended, so the constraint n·(x_A − c) >= 0 holds the A-side point x_A out of the
    surface's tangent plane there.  A new contact is added; for one already in ``cs`` the plane is
    added beside its old one (replacing it lets a proxy sliding into a concave corner swing between
    the two planes from one re-solve to the next; for this one step both must hold), unless the two
    are within ~10° of each other, when the old one is moved.

    A hand proxy's plane is offset by what the step's linearisation got wrong: its separation is the
    gap where the step ended less the displacement along n that eq. 10 predicted for it,
    n·(J Δθ + T_Δ x − x) with moved = (Δθ, T_Δ or None), so that a large swing (whose arc the
    linear model underestimates) is held out by the plane as it really moves, not as predicted."""
    rows = [dict(key=[k], **{f: getattr(cs, f)[i] for f, _ in _FIELDS}) for i, k in enumerate(cs.key)]
    for j in deep:
        key, b, n = found.key[j], found.side_b[j], found.normal[j]
        surf = found.point[j] - found.separation[j] * n            # on body b, where the step ended
        if bodies[b].dynamic:                                        # body b back at its start pose
            M = poses[b] @ invert_transform(poses_next[b])
            surf, n = transform_points(M, surf), M[:3, :3] @ n
        if found.side_a[j] < 0:                                      # a hand proxy: its centre now
            p = found.proxy[j]
            link = model.proxy_links[p]
            center = transform_points(pose.frames[link], model.proxy_centers[p])
            dtheta, root_motion = moved
            predicted = pose.jacobians(np.array([link]), center[None])[0] @ dtheta
            if root_motion is not None:
                predicted = predicted + transform_points(root_motion, center) - center
            x_a, s0 = center - model.proxy_radii[p] * n, float(found.separation[j] - n @ predicted)
        else:                                                        # a body's point, back where its body started
            a = found.side_a[j]
            x_a = transform_points(poses[a] @ invert_transform(poses_next[a]), found.point[j])
            s0 = float(n @ (x_a - surf))
        row = dict(key=[key], proxy=found.proxy[j], link=found.link[j], side_a=found.side_a[j], side_b=b,
                   point=x_a, normal=n, separation=s0, mu=found.mu[j])
        # The proxy's planes so far (its contact, earlier corrections): one within ~10° of this one is
        # updated (two nearly parallel rows would make the LCP degenerate); otherwise this is a
        # second plane (a concave corner) and both must hold within this step.
        mine = [r for r in rows if r["key"][0][:len(key)] == key]
        same = [r for r in mine if r["normal"] @ n > 0.985]
        if same:
            same[0].update(row, key=same[0]["key"])
        else:
            if mine:
                row["key"] = [key + ("ahead", len(rows))]
            rows.append(row)
    return _Contacts.concat(rows)


def _look_ahead(model, pose, theta_next, root, contacts_at, margin, tolerance):
    """Where a step ends: its pose, its contacts (the next step's), and the contacts that go deeper
    than ``tolerance`` into a surface together with the contact set they were found in and how far
    along the step (α in (0, 1]).  A step that
    moved some proxy more than ``margin`` is looked at every ``margin`` along the way (θ interpolated),
    so that the first surface it meets gives the constraint, not one it has already gone through.
    contacts_at(frames) finds the contacts of the hand with link frames ``frames``."""
    pose_next = Pose(model, theta_next, root)
    found = contacts_at(pose_next.frames)
    deep = np.flatnonzero(found.separation < -tolerance)
    if not len(deep):
        return pose_next, found, found, deep, 1.0
    travel = np.linalg.norm(transform_points(pose_next.frames[model.proxy_links], model.proxy_centers)
                            - transform_points(pose.frames[model.proxy_links], model.proxy_centers), axis=1).max()
    if travel > margin:
        parts = np.ceil(travel / margin)
        for alpha in np.arange(1, parts) / parts:
            touch = contacts_at(Pose(model, pose.theta + alpha * (theta_next - pose.theta), root).frames)
            early = np.flatnonzero(touch.separation < -tolerance)
            if len(early):
                return pose_next, found, touch, early, alpha
    return pose_next, found, found, deep, 1.0


@dataclass
class _Mobility:
    """The contacts' relative motion over a step as a function of their forces, in factored form:
    Δu = U Σ Uᵀ f + q₀ (eq. 10 with the bodies' −U_φ), f and Δu (3K,) stacked per contact.

    U (3K, r), Σ (r, r) symmetric positive semi-definite: the first n columns of U are the hand's
    point Jacobians J on the hand contacts' rows with Σ = diag(C) there, so that U Σ Uᵀ holds
    G = J C Jᵀ (eq. 5); then six columns per dynamic body b, S_b Γ (σ = +1 on rows where b is side
    A, −1 where it is side B), with Σ_b = h² Ad M⁻¹ Adᵀ (:func:`mobility`).  Uᵀ f is then the
    generalised force of the contacts on every mobile thing: Jᵀ f on the hand's joints, the world
    wrench Σ σ Γᵀ f on each body."""

    U: np.ndarray
    Sigma: np.ndarray
    q0: np.ndarray

    def motion(self, f):
        """Δu (K, 3) for forces f (K, 3) on side A."""
        return (self.U @ (self.Sigma @ (self.U.T @ f.reshape(-1))) + self.q0).reshape(-1, 3)

    def blocks(self, i):
        """Contacts i's own 3 x 3 blocks of U Σ Uᵀ: (S,) -> (S, 3, 3)."""
        Ui = self.U.reshape(-1, 3, self.U.shape[1])[i]
        return Ui @ self.Sigma @ Ui.transpose(0, 2, 1)


def _contact_mobility(cs, pose, th_r, C, root_motion, movers, h):
    """The :class:`_Mobility` of the contacts ``cs`` at ``pose``: q₀ = J (θr(k+1) − θ(k)) + (T_Δ x − x)
    on the hand rows (root_motion T_Δ (4, 4) or None) plus Σ_b σ_b h Γ Ad_b φ̄_b; movers lists the
    dynamic bodies as (index, Body, BodyState, φ̄ (6,)), which gives the order of U's column blocks."""
    K, n = len(cs.key), len(C)
    hand = np.flatnonzero(cs.side_a < 0)
    r = n + 6 * len(movers)
    U = np.zeros((K, 3, r))
    Sigma = np.zeros((r, r))
    Sigma[np.arange(n), np.arange(n)] = C
    q0 = np.zeros((K, 3))
    if len(hand):
        J = pose.jacobians(cs.link[hand], cs.point[hand])                      # (H, 3, n)
        U[hand, :, :n] = J
        q0[hand] = J @ (th_r - pose.theta)
        if root_motion is not None:                                           # the root's own motion
            q0[hand] += transform_points(root_motion, cs.point[hand]) - cs.point[hand]
    if movers and K:
        Gam = gamma(cs.point)                                                 # (K, 3, 6)
        for j, (b, body, state, phibar) in enumerate(movers):
            sig = (cs.side_a == b).astype(float) - (cs.side_b == b)
            cols = slice(n + 6 * j, n + 6 * j + 6)
            U[:, :, cols] = Gam * sig[:, None, None]
            Sigma[cols, cols] = mobility(body, state, h)                       # −U_φ
            q0 += h * U[:, :, cols] @ (adjoint(state.T_world_com) @ phibar)    # σ h Γ Ad φ̄
    return _Mobility(U.reshape(3 * K, r), Sigma, q0.reshape(-1))


def _lcp_matrices(DU, Sigma, q_cone, mu):
    """The LCP of §7.1.3 for K contacts, unknowns (β_1 … β_K, λ_1 … λ_K): with DU (K, c, r) = D_iᵀ U_i
    (the mobility factor seen along each cone's c directions), Σ (r, r), q_cone (K, c) = s_i0 e_0 +
    D_iᵀ q₀_i and μ (K,), M = [[(DU) Σ (DU)ᵀ, −Eᵀ], [F, 0]] (the first block is Dᵀ(G + K)D) and
    q = (q_cone, 0)."""
    K, c, r = DU.shape
    A = DU.reshape(K * c, r)
    M = _lcp_pattern(K, c).copy()
    M[:c * K, :c * K] = A @ Sigma @ A.T
    M[c * K + np.arange(K), c * np.arange(K)] = mu               # F_i = (μ_i, −1, …, −1)
    q = np.zeros(c * K + K)
    q[:c * K] = q_cone.reshape(-1)
    return M, q


def _closing(cs, free_gap):
    """The contacts that would close with no force (free gap s_i0 + n_iᵀ q₀_i < 0) that start the
    working set: all of the hand's; of two bodies', only the deepest and the four that span the
    patch in its plane (a resting face has many coplanar vertices, but a rigid body needs few of them
    to stand on; the working set's growth adds any others that would still close).  (K,) bool."""
    start = free_gap < 0
    bodies = start & (cs.side_a >= 0)
    if not bodies.any():
        return start
    start &= cs.side_a < 0
    pairs = cs.side_a * (cs.side_b.max() + 1) + cs.side_b
    for pair in np.unique(pairs[bodies]).tolist():
        i = np.flatnonzero(bodies & (pairs == pair))
        n = cs.normal[i].mean(axis=0)
        u = np.cross(n, (1.0, 0.0, 0.0) if abs(n[0]) < 0.9 else (0.0, 1.0, 0.0))
        plane = cs.point[i] @ np.stack([u, np.cross(n, u)], axis=1)                  # (m, 2)
        start[i[[*plane.argmin(axis=0), *plane.argmax(axis=0), free_gap[i].argmin()]]] = True
    return start


@functools.lru_cache(maxsize=64)
def _lcp_pattern(K, c):
    """The fixed entries of the LCP matrix for K contacts of c cone directions (read-only): −Eᵀ with
    E_i = (0, −1, …, −1), and the −1s of F_i = (μ_i, −1, …, −1)."""
    i = np.arange(K)
    M = np.zeros((c * K + K, c * K + K))
    tangents = c * i[:, None] + np.arange(1, c)                  # columns of the 2m tangents of contact i
    M[tangents, c * K + i[:, None]] = 1.0
    M[c * K + i[:, None], tangents] = -1.0
    M.setflags(write=False)
    return M


def _working_set_lcp(DU, Sigma, q_cone, mu, work, solve):
    """The LCP of :func:`_lcp_matrices` over all K contacts, solved on a working set of them.

    The contacts outside the set get β_i = 0; with β_i = 0, w_λi = 0, and λ_i = max(0, −min_j w_βij)
    over the tangent rows (which have +λ_i in them) makes every w_βij >= 0 there.  So a solution on the
    set, extended that way, solves the whole LCP exactly when every contact outside keeps its normal
    row w_βi0 = s_i0 + n_iᵀ Δu_i >= 0 under the forces found; any that would not joins the set and it
    is solved again.  The whole w is A Σ A_Sᵀ β_S + q_cone with A = DU: no whole M is formed.

    DU (K, c, r), Σ (r, r), q_cone (K, c), μ (K,) as for :func:`_lcp_matrices`; work (K,) bool the
    starting set; solve(S, M, q) -> an LCPResult for the set's LCP, or None when it failed.
    Returns (S, result, z) with z (cK + K,) the whole LCP's (β, λ), or (S, None, None)."""
    K, c, _ = DU.shape
    tol = 1e-8 * (1.0 + np.abs(q_cone).max(initial=0.0))
    work = np.array(work, dtype=bool)
    while True:
        S = np.flatnonzero(work)
        res = solve(S, *_lcp_matrices(DU[S], Sigma, q_cone[S], mu[S]))
        if res is None:
            return S, None, None
        beta = np.zeros((K, c))
        lam = np.zeros(K)
        beta[S] = res.z[:c * len(S)].reshape(-1, c)
        lam[S] = res.z[c * len(S):]
        w = DU @ (Sigma @ (beta[S].reshape(-1) @ DU[S].reshape(-1, DU.shape[2]))) + q_cone  # (K, c)
        closing = ~work & (w[:, 0] < -tol)
        if not closing.any():
            out = ~work
            lam[out] = np.maximum(0.0, -w[out, 1:].min(axis=1, initial=np.inf))
            return S, res, np.concatenate([beta.reshape(-1), lam])
        work |= closing


def _warm_start(last, keys, c):
    """The basis of an earlier solve, ``last`` = (its contacts' keys, LCPResult.basis), as the warm
    start of an LCP over the contacts ``keys`` (c + 1 unknowns each): contact by contact for those that
    persist, w basic for the new ones (None without an earlier solve)."""
    if last is None:
        return None
    old_keys, basis = last
    if old_keys == keys:
        return basis
    K, K_old = len(keys), len(old_keys)
    warm = np.zeros(c * K + K, bool)
    where = {key: j for j, key in enumerate(old_keys)}
    for i, key in enumerate(keys):
        j = where.get(key)
        if j is not None:
            warm[c * i:c * i + c], warm[c * K + i] = basis[c * j:c * j + c], basis[c * K_old + j]
    return warm


def _coulomb_slip(W, du, f, tangent, mu_fn):
    """The slip direction that exact (circular) Coulomb friction would give each sliding contact, for
    its normal force and the other contacts' forces as solved: with A = μ f_n W_tt (the contact's own
    tangential compliance block, 2 x 2 in a tangent basis) and b the rest of its tangential motion,
    friction −μ f_n ŝ opposes the slip s = b − A ŝ only if b = (A + σ I) ŝ with σ = |s|: σ is the
    root of ‖(A + σ I)⁻¹ b‖ = 1 (decreasing in σ; Newton on the reciprocal, as for trust regions).

    For S sliding contacts: W (S, 3, 3) each one's own 3 x 3 block of the compliance G + K, du (S, 3)
    the solved step's relative motions, f (S, 3) forces, tangent (S, 3, 2) orthonormal tangent pairs,
    mu_fn (S,) μ f_n -> (S, 3) unit slip directions (NaN where b does not reach past the cone: no slip
    needed)."""
    Tt = tangent.transpose(0, 2, 1)                                                    # (S, 2, 3)
    with np.errstate(invalid="ignore", divide="ignore"):         # σ = 0 rows give NaN: set below
        W2 = Tt @ W @ tangent                                                          # (S, 2, 2)
        ft = tangent @ (Tt @ f[:, :, None])                                            # own friction, (S, 3, 1)
        b = (Tt @ (du[:, :, None] - W @ ft))[:, :, 0]                                  # motion without it
        lam, Q = np.linalg.eigh(mu_fn[:, None, None] * W2)                            # A = Q diag(λ) Qᵀ
        lam = np.maximum(lam, 0.0)                                                     # PSD, up to round-off
        c = (b[:, None, :] @ Q)[:, 0]                                                  # Qᵀ b
        # The root lies in [|b| − λ_max, |b| − λ_min]; from its left end, Newton on 1/φ (nearly linear
        # in σ) rises to it monotonically, all contacts at once.  A root at σ <= 0 means the contact
        # need not slip at all; so does b = 0 (no tangential motion), left at σ = 0.
        bn = np.sqrt(b[:, 0] ** 2 + b[:, 1] ** 2)
        floor = 1e-12 * bn
        sigma = np.maximum(bn - lam[:, 1], floor)
        live = bn > 0
        c2 = c * c
        for _ in range(30):
            d = lam + sigma[:, None]
            r2 = c2 / (d * d)
            phi = np.sqrt(r2[:, 0] + r2[:, 1])
            dphi = -(r2[:, 0] / d[:, 0] + r2[:, 1] / d[:, 1]) / phi
            step = np.where(live, (1.0 / phi - 1.0) * phi * phi / dphi, 0.0)
            sigma = np.where(live, np.maximum(sigma + step, floor), sigma)
            live &= (np.abs(step) > 1e-7 * sigma) & (sigma > floor)     # converged, or no slip (σ <= 0)
            if not live.any():
                break
        sigma[~(bn > 0)] = 0.0
        out = (tangent @ (Q @ (c / (lam + sigma[:, None]))[:, :, None]))[:, :, 0]
        out[~(sigma > 1e-9 * bn)] = np.nan
        return out / np.linalg.norm(out, axis=1, keepdims=True)


@dataclass
class _Step:
    """One step's solution for a contact set: forces f (K, 3) on side A, the hand's θ(k+1), the
    dynamic bodies' next states, and the LCP result (None without contacts)."""

    f: np.ndarray
    theta: np.ndarray
    states: list
    outcome: str
    lcp: object


def synthesize(model, traj, scene, friction_directions=8, *, compliance_scale=1.0, frame_range=None,
               substeps=1, margin=0.002, masses=None, on_frame=None, penetration_tolerance=5e-5,
               max_corrections=4, align_cones=True):
    """Replay ``traj`` (an :class:`InteractionTrajectory`: θr, C, root) against ``scene``.

    friction_directions: tangents of the polyhedral friction cone (2m, even).  compliance_scale: a
    scalar or (n,) per joint, multiplying C.  frame_range: (start, stop) frames of the trajectory.
    substeps: steps per frame.  margin (m): contacts are kept up to this separation.  masses: optional
    {body index: mass} overrides (inertia scaled with it).  on_frame(k, T): progress callback.
    penetration_tolerance (m), max_corrections: a step whose result penetrates a surface deeper than
    the tolerance is solved again with that contact's tangent plane at the end of the step (found by
    the look-ahead query that the next step needs anyway), at most ``max_corrections`` times; if it
    still ends inside, it is solved again from where it ended (at most ``max_corrections`` times more).
    align_cones: turn each contact's polyhedral cone so that an edge lies along the slip that exact
    Coulomb friction gave it in the last step (a sliding contact then gets μ f_n against its slip
    instead of the nearest of the 2m fixed directions); False keeps every cone on the world x axis.
    Returns a :class:`SynthesisResult`.  ValueError on mismatched lengths, C <= 0 or bad options.
    """
    if not isinstance(traj, InteractionTrajectory):
        raise ValueError("synthesize: traj must be a solver.InteractionTrajectory")
    T_all, n = traj.theta_r.shape
    if n != model.n:
        raise ValueError(f"synthesize: the trajectory has {n} joints, the hand model {model.n}")
    if not np.all(np.isfinite(traj.theta_r)):
        raise ValueError("synthesize: theta_r contains NaN or inf")
    scale = np.broadcast_to(np.asarray(compliance_scale, float), (n,))
    C_all = traj.compliance * scale
    if not np.all(C_all > 0):
        bad = np.argwhere(~(C_all > 0))[0]
        raise ValueError(f"synthesize: compliance must be positive; joint {model.names[bad[1]]!r} has "
                         f"{C_all[bad[0], bad[1]]} at frame {bad[0]}")
    if substeps < 1 or int(substeps) != substeps:
        raise ValueError(f"synthesize: substeps must be a positive integer, got {substeps}")
    if not penetration_tolerance >= 0 or max_corrections < 0 or int(max_corrections) != max_corrections:
        raise ValueError(f"synthesize: penetration_tolerance must be >= 0 and max_corrections a non-negative "
                         f"integer, got {penetration_tolerance} and {max_corrections}")
    start, stop = (0, T_all) if frame_range is None else frame_range
    if not 0 <= start < stop <= T_all:
        raise ValueError(f"synthesize: frame_range {frame_range} outside 0..{T_all}")
    bodies = list(scene.bodies)                    # mass overrides on copies: the scene is not changed
    for b, m in (masses or {}).items():
        body = bodies[b]
        if body.dynamic:
            bodies[b] = replace(body, mass=float(m), inertia=body.inertia * (m / body.mass))
    times = traj.times[start:stop]
    T = stop - start
    dt = np.diff(traj.times).mean() if T_all > 1 else 1.0 / 500
    h = dt / substeps
    root_all = np.broadcast_to(np.eye(4), (T_all, 4, 4)) if traj.root is None else traj.root

    states = [BodyState.initial(b) for b in bodies]
    # one coherent query per (hand or moving body, body): far points are skipped from step to step
    queries = {("h", b): CoherentQuery(body.query) for b, body in enumerate(bodies)}
    queries.update({(a, b): CoherentQuery(body.query) for a, moving in enumerate(bodies) if moving.dynamic
                    for b, body in enumerate(bodies) if b != a and not body.dynamic})
    # the points at which bodies touch each other (only needed when something moves)
    points = _contact_points(bodies, margin / 2) if any(body.dynamic for body in bodies) else {}
    dynamic = [b for b, body in enumerate(bodies) if body.dynamic]
    theta = traj.theta_r[start].copy()
    P = len(model.proxies)
    out_theta = np.empty((T, n))
    out_poses = np.empty((T, len(bodies), 4, 4))
    out_forces = np.zeros((T, P, 3))
    out_contacts, status, failed = [], np.empty(T, dtype=object), []
    theta_err = np.zeros(T)
    penetration = np.zeros(T)
    timings = dict(contacts=0.0, assembly=0.0, lcp=0.0, cones=0.0, integration=0.0)
    c = friction_directions + 1
    # the last solved LCP (its contacts' keys and basis) and the last step's forces, kept for warm
    # starts and for a step whose LCP fails
    last_lcp, last_forces, slip_line = None, ([], np.zeros((0, 3))), {}
    drift = None                                    # what the drift of the last step needs
    ahead = None                                    # the configuration a step ended in, and its contacts
    # a step must stay cheap when it fails: one covering vector, no restarts, no LP check
    budget = dict(covering_tries=1, restarts=0, classify_rays=False)
    order = {"solved": 0, "regularised": 1, "kept previous forces": 2}

    def measure_drift(pose, last):
        """θ_err of eq. 7 for the last step, at the configuration it reached: J at the moved points."""
        links_d, pts_d, old_frames, f_d, C_d, th_d, k_d = last
        moved = transform_points(pose.frames[links_d] @ invert_transform(old_frames[links_d]), pts_d)  # with their links
        err = pose.theta - th_d - C_d * pose.joint_torques(links_d, moved, f_d)
        theta_err[k_d] = max(theta_err[k_d], float(np.abs(err).max()))

    def solve_step(cs, pose, th_r, C, phibar, root_motion):
        """Eq. 10 and the LCP of §7.1.3 over the contacts ``cs`` at ``pose``, then θ(k+1) and the bodies;
        root_motion T_Δ (4, 4) moves the hand's root kinematically over the step (None: it stays).

        The LCP is posed over a working set of the contacts (:func:`_working_set_lcp`), starting from
        those that carried force in the last step and those that would close with no force at all
        (free gap s_i0 + n_iᵀ q₀_i < 0), each solve warm-started from the one before."""
        nonlocal last_lcp
        t1 = time.perf_counter()
        Kc = len(cs.key)
        f = np.zeros((Kc, 3))
        outcome, res, nit = "solved", None, 0
        mob = _contact_mobility(cs, pose, th_r, C, root_motion,
                                [(b, bodies[b], states[b], phibar[b]) for b in dynamic], h)
        if Kc:
            # each cone turned so that an edge lies along the contact's Coulomb slip of the last step
            # (the polyhedral cone is then exact for a contact that keeps sliding that way)
            ref = np.array([slip_line.get(key, (1.0, 0.0, 0.0)) for key in cs.key]) if align_cones else (1.0, 0.0, 0.0)
            D = friction_basis(cs.normal, friction_directions, reference=ref)          # (K, 3, c)
            DU = D.transpose(0, 2, 1) @ mob.U.reshape(Kc, 3, -1)                         # D_iᵀ U_i (K, c, r)
            q_cone = np.einsum("kac,ka->kc", D, mob.q0.reshape(Kc, 3))
            q_cone[:, 0] += cs.separation                       # column 0: the free gap s_i0 + n_iᵀ q₀_i
            pressed = {key for key, on in zip(last_forces[0], last_forces[1].any(axis=1).tolist()) if on}
            work = _closing(cs, q_cone[:, 0]) | np.array([key in pressed for key in cs.key], dtype=bool)

            solves = [last_lcp]                     # (keys, basis) of the solves so far: the next one's warm start
            tried = []                              # every LCP result, the failed ones too
            lcp_time = [0.0]

            def solve(S, M, q):
                nonlocal outcome, nit
                t2 = time.perf_counter()
                keys = [cs.key[i] for i in S]
                res = lemke(M, q, warm_start=_warm_start(solves[-1], keys, c), **budget)
                if not res.success:
                    eps = 1e-9 * max(1.0, np.abs(M).max())
                    reg = lemke(M + eps * np.eye(len(q)), q, **dict(budget, covering_tries=4))
                    res = replace(reg, nit=res.nit + reg.nit)
                    outcome = ("regularised" if res.success and lcp_residual(M, q, res.z) <= 1e-6 * (1 + np.abs(q).max())
                               else "kept previous forces")
                nit += res.nit
                tried.append(res)
                lcp_time[0] += time.perf_counter() - t2
                if outcome == "kept previous forces":
                    return None
                solves.append((keys, res.basis))
                return res

            S, res, z = _working_set_lcp(DU, mob.Sigma, q_cone, cs.mu, work, solve)
            timings["lcp"] += lcp_time[0]
            timings["assembly"] += time.perf_counter() - t1 - lcp_time[0]
            if outcome == "kept previous forces":
                kept_f = dict(zip(*last_forces))
                f = np.array([kept_f.get(key, np.zeros(3)) for key in cs.key])
            else:
                t_cones = time.perf_counter()
                f = (D @ z[:c * Kc].reshape(Kc, c, 1))[:, :, 0]                             # f = D β
                slide = S[res.z[c * len(S):] > 0]                                         # λ > 0: sliding
                if align_cones and len(slide):
                    du = mob.motion(f)                                                      # Δu of eq. 10
                    mu_fn = cs.mu[slide] * z[c * slide]                                     # μ f_n = μ β_0
                    m = friction_directions // 2                  # columns 1 and 1 + m: tangents 90° apart
                    Ds = D[slide]
                    tangents = (Ds[:, :, [1, 1 + m]] if m % 2 == 0 else
                                np.stack([Ds[:, :, 1], cross(cs.normal[slide], Ds[:, :, 1])], axis=2))
                    line = _coulomb_slip(mob.blocks(slide), du[slide], f[slide], tangents, mu_fn)
                    ok = np.isfinite(line).all(axis=1)
                    for i, s_i in zip(slide[ok].tolist(), line[ok].tolist()):
                        slip_line[cs.key[i]] = tuple(s_i)
                timings["cones"] += time.perf_counter() - t_cones
                last_lcp = solves[-1]
            res = replace(tried[-1], nit=nit)
        else:
            timings["assembly"] += time.perf_counter() - t1
        t3 = time.perf_counter()
        # integration: θ(k+1) = θr(k+1) + C Jᵀ f, bodies by their Euler step; Uᵀ f holds Jᵀ f and
        # every body's world wrench Σ σ Γᵀ f
        g = mob.U.T @ f.reshape(-1)
        theta_new = th_r + C * g[:n]
        new_states = list(states)
        for j, b in enumerate(dynamic):
            w_world = g[n + 6 * j:n + 6 * j + 6]
            phi_new = phibar[b] + h * np.linalg.solve(bodies[b].M, adjoint(states[b].T_world_com).T @ w_world)
            new_states[b] = integrate(states[b], phi_new, h)
        timings["integration"] += time.perf_counter() - t3
        return _Step(f, theta_new, new_states, outcome, res)

    steps = pivots = corrections = 0
    for k in range(T):
        frame = start + k
        worst = "solved"
        prev = frame - 1 if k else frame          # frame 0: settle into the trajectory's first pose
        root = root_all[frame]                      # the root at the end of the frame's first step
        sub = resolves = 0
        while sub < substeps:
            a = (sub + 1) / substeps                # θr and C at the end of this step, between frames
            th_r = (1 - a) * traj.theta_r[prev] + a * traj.theta_r[frame]
            C = (1 - a) * C_all[prev] + a * C_all[frame]
            t0 = time.perf_counter()
            if ahead is not None:                   # where the last step ended: already looked at
                pose, root_start, poses, cs = ahead.pose, ahead.root, ahead.body_poses, ahead.contacts
            else:
                poses = [st.pose(b) for st, b in zip(states, bodies)]
                pose = Pose(model, theta, root)
                cs = _find_contacts(model, pose.frames, bodies, poses, margin, scene.friction, queries, points)
                root_start = root
            # the captured root moves kinematically over the step; its motion enters eq. 10
            root_motion = None if np.array_equal(root_start, root) else root @ invert_transform(root_start)
            if drift is not None:
                measure_drift(pose, drift)
                drift = None
            timings["contacts"] += time.perf_counter() - t0
            if not resolves:                        # (a re-solve starts from a state that is not output)
                penetration[k] = max(penetration[k], float(max(0.0, -cs.separation.min(initial=0.0))))
            phibar = {b: free_velocity(bodies[b], states[b], h, scene.gravity) for b in dynamic}   # φ̄
            # Solve, look where the step ends, and if it ends inside a surface (a contact the step's
            # linearisation missed or under-estimated: a released finger springing onto another
            # surface, a curved surface sliding by) solve again with that surface's tangent plane as
            # seen from the start, a few times at most.
            step_cs, settled = cs, None
            for attempt in range(1 + max_corrections):
                step = solve_step(step_cs, pose, th_r, C, phibar, root_motion)
                pivots += step.lcp.nit if step.lcp is not None else 0
                if step.outcome == "kept previous forces" and settled is not None:
                    # the added planes left no solution (a proxy wedged against a kinematically driven
                    # root): keep the last solved attempt, with the penetration it had
                    step, step_cs, pose_next, poses_next, found = settled
                    break
                t4 = time.perf_counter()
                poses_next = [st.pose(b) for st, b in zip(step.states, bodies)]
                pose_next, found, touch, deep, alpha = _look_ahead(
                    model, pose, step.theta, root,
                    lambda frames: _find_contacts(model, frames, bodies, poses_next, margin, scene.friction, queries,
                                                  points),
                    margin, penetration_tolerance)
                timings["contacts"] += time.perf_counter() - t4
                if not len(deep) or attempt == max_corrections or step.outcome == "kept previous forces":
                    break
                settled = (step, step_cs, pose_next, poses_next, found)
                step_cs = _half_spaces(step_cs, touch, deep, model, pose, (alpha * (step.theta - pose.theta), root_motion),
                                       bodies, poses, poses_next)
                corrections += 1
            cs, f = step_cs, step.f
            hand = cs.side_a < 0
            ahead = _Ahead(pose_next, root, poses_next, found)
            if order[step.outcome] > order[worst]:
                worst = step.outcome
            if hand.any():
                drift = (cs.link[hand], cs.point[hand], pose.frames, f[hand], C, th_r, k)
            theta, states = step.theta, step.states
            last_forces = (cs.key, f)
            steps += 1
            # A step that still ends deeper than the tolerance (a snap that the linearisation at its
            # start could not follow) is solved again from where it ended, at the same θr and C: one
            # more iteration of the quasi-static equilibrium, linearised there.
            if (found.separation.min(initial=0.0) < -penetration_tolerance and resolves < max_corrections
                    and step.outcome != "kept previous forces"):
                resolves += 1
                corrections += 1
                continue
            sub, resolves = sub + 1, 0
        out_theta[k] = theta
        out_poses[k] = poses_next
        np.add.at(out_forces[k], cs.proxy[hand], f[hand])
        out_contacts.append(dict(proxy=cs.proxy, pushed=cs.side_a, body=cs.side_b, point=cs.point, normal=cs.normal,
                                 force=f, separation=cs.separation))
        status[k] = worst
        if worst == "kept previous forces":
            failed.append(frame)
        if on_frame is not None:
            on_frame(k, T)
    if drift is not None:
        measure_drift(ahead.pose, drift)
    end_pen = max(0.0, -float(ahead.contacts.separation.min(initial=0.0))) if ahead is not None else 0.0
    later = max(penetration[1:].max(initial=0.0), end_pen)
    start_note = (f" ({penetration[0] * 1e3:.3f} mm in the first frame, where the trajectory starts)"
                  if penetration[0] > later else "")
    msg = (f"{T} frames ({steps} steps), {len(failed)} failed frames"
           + (f": {', '.join(map(str, failed[:10]))}{' ...' if len(failed) > 10 else ''}" if failed else "")
           + f"; max penetration {later * 1e3:.3f} mm{start_note}, max drift "
           f"{np.degrees(theta_err.max()):.3g}°, {corrections} corrected steps")
    return SynthesisResult(times=times, theta=out_theta, body_poses=out_poses, proxy_forces=out_forces,
                           contacts=out_contacts, lcp_status=status, failed_frames=failed, theta_err=theta_err,
                           penetration=penetration, timings=timings, success=not failed,
                           status="ok" if not failed else "failed frames", message=msg, steps=steps, pivots=pivots,
                           corrections=corrections)
