"""The subject's hand from a recording: segment lengths, marker offsets and poses fitted together.

``fit_subject(capture, assignment)`` needs only which bone each marker rides on (``assignment``:
marker name → bone name, see :mod:`solver.protocols`); no calibration posture.  Over a set of frames
chosen for posture variety (F frames, ``frames``) it minimises, by Levenberg–Marquardt,

    Σ_f Σ_k s_fk |x_k(θ_f, T_f; ℓ, o_k) − x̂_fk|²  +  Σ_c (w_ℓ (ρ_c − ρ̄))²  +  Σ_k |w_o (o_k − o_k⁰)|²
        +  Σ_g a_g |θ_{g+1} − θ_g|²

over the per-frame poses (θ_f, T_world_root f), the marker offsets o_k (m, 3) in their link frames and
the segment lengths ℓ_c (the last sum ties fitted frames close in time, :func:`_gap_weights`): ℓ_c
for every joint c whose frame sits at a distance from its parent's (``offsets[c, :3, 3] = ℓ_c u_c``,
u_c fixed), i.e. metacarpals, phalanges, thumb and CMC bases
(ρ_c = log(ℓ_c / ℓ_c⁰), ρ̄ their mean: the proportion prior of :func:`_length_prior`).  A
marker on a descendant of joint c moves with ``∂x/∂ℓ_c = R_world_parent(c) u_c`` and with
``∂x/∂o_k = R_world_link(k)``.  Each LM step eliminates the per-frame pose blocks (Schur complement,
batched over frames) and solves the shared block; a step is kept only if it lowers the total cost.
A joint at a limit that the gradient pushes outwards is held for the step (a clipped step stalls LM).

The offsets' prior o_k⁰: where the assignment gives a marker a nominal place (a protocol's
:class:`~solver.protocols.Assignment` ``.places``, scaled with the hand), there, with
``w_o = σ / PLACE_SIGMA`` (a Gaussian prior of 3 mm; σ the data's noise); that pins the
palm's rotation about the flexion axis, which otherwise trades with every MCP flexion.  Finger
markers: mid-bone on the dorsal midline, 2 mm above the skin (their height fixes the gauge of a
single marker turning about its joint's axis).

Stages: choose frames → palm frame and hand scale (rigid palm markers, sphere fits of the markers on
the first phalanges about their MCP joints, a similarity fit to the model's MCP joints; with nominal
places, the palm frame is their rigid fit) → initial offsets and poses → bundle adjustment (placed
markers held 30 × stiffer at first) → outlier observations dropped → the data's noise σ estimated
from the residuals and every prior weighed against it (:func:`_noise_level`) → bundle adjustment
again → the two lengths determined worst started again each side, and any length far from its share
of the hand at its share (:func:`_restart_weak_lengths`; the lowest cost kept) → up to ``n_frames``
frames (:func:`_extend`; σ estimated again) → σ checked at the end, all refitted if it moved
(:func:`_settle_noise`).

Every prior is a Gaussian with its standard deviation in its own units (mm, radians/√s, a fraction
of a length); its weight in the cost is σ / sd.  With σ fixed instead (0.3 mm, the start's value),
priors held 0.2 mm data 2.25 × too firmly and 1 mm data 11 × too loosely.
"""

from __future__ import annotations

from copy import deepcopy
from dataclasses import dataclass, field

import numpy as np

from .errors import IcapError
from .glove import mirror_hand
from .hand import HAND_LENGTH, default_hand
from .ik import _column_groups, _lm, _Problem, _start, full_jacobian, undetermined_issue
from .io.checks import implausible_spread
from .kinematics import HandModel, Sphere, world_poses
from .markerset import MarkerSet, place_markers
from .protocols import MARKER_HEIGHT, PLACE_SIGMA, bone_link
from .side import marker_side, model_side
from .spatial import (
    invert_transform,
    make_transform,
    rigid_fit,
    transform_points,
    twist_exp,
)

__all__ = ["SubjectFit", "fit_subject"]

_NOISE = 3e-4  # m: the noise the priors are weighed against until the fit has estimated it (_noise_level)


@dataclass
class SubjectFit:
    """model (HandModel with the fitted lengths), marker_set (MarkerSet with the fitted offsets),
    residual_mm (F,) RMS per fitted frame, frames (F,) the frames used, theta (F, n), root (F, 4, 4)
    there, hand_length (m, wrist crease to middle fingertip: the built-in hand's scaled by the fitted
    middle finger against its own, whatever hand the fit started from),
    lengths {joint name: ℓ_c (m)}, length_sd {joint name: relative standard deviation of ℓ_c} (the
    Laplace approximation at ``noise_mm`` with the priors, NaN where no marker tells the length;
    typically smaller than the spread over noise draws: a glove thumb's proximal phalanx, 1.3-1.7 %,
    spread 2.8-3.6 % over six draws), noise_mm (the data's
    noise per coordinate estimated from the residuals, the priors' yardstick), side ("right" or
    "left": the fitted model's, :func:`solver.side.model_side`), issues, success, message."""

    model: HandModel
    marker_set: MarkerSet
    residual_mm: np.ndarray
    frames: np.ndarray
    theta: np.ndarray
    root: np.ndarray
    hand_length: float
    lengths: dict
    length_sd: dict = field(default_factory=dict)
    noise_mm: float = float("nan")
    side: str = "right"
    issues: list = field(default_factory=list)
    success: bool = True
    message: str = ""


@dataclass
class _Subject:
    """The fit's state: names (m,), links (m,), the capture's times (T,) (s), targets (F, m, 3) and
    used observations (F, m) of the chosen frames, the current model (its length joints (L,),
    directions u (L, 3), prior lengths (L,)), offsets (m, 3) and their prior (weights w_off (m, 3) in
    units of ``noise``), poses theta (F, n), root (F, 4, 4), the data's noise σ per coordinate (m)
    that every prior is weighed against (:func:`_set_noise`), issues."""

    source: str
    names: tuple
    links: np.ndarray
    all_target: np.ndarray
    times: np.ndarray
    frames: np.ndarray = None
    target: np.ndarray = None
    seen: np.ndarray = None
    model: HandModel = None
    joints: np.ndarray = None
    u: np.ndarray = None
    prior_len: np.ndarray = None
    offsets: np.ndarray = None
    prior_off: np.ndarray = None
    w_off: np.ndarray = None
    theta: np.ndarray = None
    root: np.ndarray = None
    held: np.ndarray = None
    prob_groups: list = None
    places: np.ndarray = None
    height: float = MARKER_HEIGHT
    noise: float = _NOISE
    issues: list = field(default_factory=list)


def _setup(capture, assignment, model):
    """Validate the assignment against the model and capture; targets (T, m, 3), NaN where unseen."""
    if not assignment:
        raise IcapError("fit_subject: the assignment (marker name -> bone name) is empty")
    unit = implausible_spread(capture, typical=True)
    if unit:
        raise IcapError(f"fit_subject: {unit} (the markers must be in metres)")
    names = tuple(assignment)
    cap_names = list(capture.marker_names)
    links = []
    for name in names:
        if name not in cap_names:
            raise IcapError(
                f"{capture.source}: the capture has no marker named {name!r} (assigned to bone {assignment[name]!r})"
            )
        try:
            links.append(bone_link(model, assignment[name]))
        except IcapError as e:
            raise IcapError(f"marker {name!r}: {e}") from None
    target = capture.markers[:, [cap_names.index(n) for n in names]]
    known = getattr(assignment, "places", None) or {}
    places = np.array([known.get(n, (np.nan,) * 3) for n in names], float).reshape(-1, 3)
    if model_side(model) == "left":  # the nominal places are the right hand's: their mirror image
        places[:, 1] *= -1.0
    times = np.asarray(capture.times, float)
    height = getattr(assignment, "marker_height", MARKER_HEIGHT)
    st = _Subject(capture.source, names, np.array(links, np.int64), target, times, places=places, height=height)
    never = [n for n, seen in zip(names, np.isfinite(target).all(axis=-1).any(axis=0)) if not seen]
    if never:
        st.issues.append(
            f"marker(s) {', '.join(map(repr, never))} not seen in any frame: the joints only they tell are held"
        )
    return st


def _choose_frames(st, frames, n_frames):
    """The frames to fit: given, or up to ``n_frames`` of the frames with all markers seen (with one
    missing if those are few), spread evenly over the take (a span moving through the recording:
    varied postures, and a mislabelled span contributes only its share)."""
    seen = np.all(np.isfinite(st.all_target), axis=-1)
    if frames is not None:
        idx = np.unique(np.asarray(frames, dtype=np.int64))
        if not len(idx) or idx.min() < 0 or idx.max() >= len(seen):
            raise IcapError(f"fit_subject: frames must lie in 0..{len(seen) - 1}")
    else:
        count = seen.sum(axis=1)
        idx = np.flatnonzero(count == count.max())
        if len(idx) < 4 * n_frames:
            idx = np.flatnonzero(count >= max(count.max() - 1, 3))
        if len(idx) > n_frames:  # spread over the take: postures vary, outliers stay rare
            idx = idx[np.round(np.linspace(0, len(idx) - 1, n_frames)).astype(int)]
    st.frames = idx
    st.seen = seen[idx]
    st.target = np.where(st.seen[..., None], st.all_target[idx], 0.0)


def length_joints(model):
    """Joints whose frame sits at a distance from their parent link's origin (parent ≥ 0): their
    indices (L,), unit directions u (L, 3) in the parent frame and lengths (L,)."""
    p = model.offsets[:, :3, 3]
    ln = np.linalg.norm(p, axis=1)
    joints = np.flatnonzero((model.parents >= 0) & (ln > 1e-9))
    return joints, p[joints] / ln[joints, None], ln[joints]


def _lengths(model, joints):
    """(L,) the lengths ℓ_c (m) of the length joints ``joints`` (L,) in ``model``."""
    return np.linalg.norm(model.offsets[joints, :3, 3], axis=1)


def with_lengths(model, joints, lengths, scale=1.0):
    """``model`` with every translation scaled by ``scale`` (proxies too), then joint ``joints[i]``'s
    translation set to ``lengths[i]`` along its direction; the proxies of a bone whose one child
    joint is re-lengthened move and grow along the bone by the same ratio."""
    offsets = model.offsets.copy()
    offsets[:, :3, 3] *= scale
    centers = model.proxy_centers * scale
    radii = model.proxy_radii * scale
    for c, ell in zip(joints, lengths):
        old = np.linalg.norm(offsets[c, :3, 3])
        offsets[c, :3, 3] *= ell / old
        par = model.parents[c]
        if par >= 0 and len(model.children(par)) == 1:
            on = model.proxy_links == par
            centers[on, 0] *= ell / old
    proxies = [Sphere(int(l), tuple(c), float(r)) for l, c, r in zip(model.proxy_links, centers, radii)]
    return HandModel(model.names, model.parents, offsets, model.axes, proxies=proxies, limits=model.limits)


def _bone_length(model, link):
    """Length of a link's bone: its first child's distance, else the reach of its proxies (m)."""
    kids = model.children(link)
    if kids:
        return float(np.linalg.norm(model.offsets[kids[0], :3, 3]))
    on = model.proxy_links == link
    if on.any():
        return float(np.max(model.proxy_centers[on, 0] + model.proxy_radii[on]))
    return 0.02


def _link_radius(model, link):
    on = model.proxy_links == link
    return float(model.proxy_radii[on].mean()) if on.any() else 0.008


def _sphere_fit(z):
    """Centre (3,) and radius of the sphere through points z (N, 3): 2 zᵀc + (r² − |c|²) = |z|²."""
    A = np.concatenate([2 * z, np.ones((len(z), 1))], axis=1)
    sol, *_ = np.linalg.lstsq(A, np.einsum("ij,ij->i", z, z), rcond=None)
    c = sol[:3]
    return c, float(np.sqrt(max(sol[3] + c @ c, 0.0)))


def _similarity(M, C, w):
    """s, R, t minimising Σ w |s R M + t − C|² (Umeyama), M, C (N, 3), w (N,)."""
    w = w / w.sum()
    mm, mc = w @ M, w @ C
    Mc, Cc = M - mm, C - mc
    U, S, Vt = np.linalg.svd((Cc * w[:, None]).T @ Mc)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / (w @ np.einsum("ij,ij->i", Mc, Mc)))
    return s, R, mc - s * R @ mm


def _palm_markers(st, model):
    """(m,) bool: markers on links no determined joint moves (the palm, the forearm), and the held
    (undetermined) joints of the marker layout."""
    m = len(st.names)
    spread = np.array([[0.02 + 0.01 * (k % 5), 0.01 * ((k % 3) - 1), 0.012] for k in range(m)])
    prob = _Problem.build(model, st.links, spread)
    return ~prob.moves[:, ~prob.held].any(axis=1), prob.held


def _palm_track(st, base):
    """Rigid track of the palm markers: their mean shape ``ref`` (nb, 3) (centred) and per frame
    T_world_ref (F, 4, 4); frames with fewer than three palm markers seen are dropped from the fit."""
    bidx = np.flatnonzero(base)
    keep = st.seen[:, bidx].sum(axis=1) >= 3
    if keep.sum() < 10:
        raise IcapError(
            f"{st.source}: fit_subject needs three markers on the palm (or forearm) seen together "
            f"in at least 10 frames; it has {int(keep.sum())}"
        )
    st.frames, st.seen, st.target = st.frames[keep], st.seen[keep], st.target[keep]
    xb, w = st.target[:, bidx], st.seen[:, bidx].astype(float)
    full = np.flatnonzero(w.all(axis=1))
    ref = xb[full[0] if len(full) else 0] - xb[full[0] if len(full) else 0].mean(axis=0)
    for _ in range(3):
        T = rigid_fit(np.broadcast_to(ref, xb.shape), xb, w)
        aligned = transform_points(invert_transform(T)[:, None], xb)
        ref = np.sum(aligned * w[..., None], axis=0) / np.maximum(w.sum(axis=0), 1)[:, None]
        ref -= ref.mean(axis=0)
    return ref, rigid_fit(np.broadcast_to(ref, xb.shape), xb, w)


def _mcp_centres(st, model, base, held, z):
    """Centres (in ref coordinates) of the joints that the markers on first phalanges turn about,
    from sphere fits, with the matching joints' rest positions in the root frame:
    ``(C (N, 3), M (N, 3))``."""
    lo, hi = model.limits.T
    rest_P = place_markers(
        model, np.zeros(0, np.int64), np.zeros((0, 3)), np.clip(np.zeros((1, model.n)), lo, hi), np.eye(4)[None]
    )[1][..., 0]
    translated = np.linalg.norm(model.offsets[:, :3, 3], axis=1) > 1e-9
    found, axes = {}, {}
    for k in np.flatnonzero(~base):
        anc = np.flatnonzero(model.ancestors[st.links[k]] & ~held)
        moved = anc[translated[anc]]
        if not len(moved):
            continue
        c, before = moved[-1], anc[anc < moved[-1]]
        if np.sum(hi[before] - lo[before]) > 0.45 or st.seen[:, k].sum() < 20:
            continue
        centre, r = _sphere_fit(z[st.seen[:, k], k])
        if 0.003 < r < 0.06:
            found.setdefault(int(c), []).append(centre)
            v = z[st.seen[:, k], k] - centre
            radial = v.mean(axis=0) / np.linalg.norm(v.mean(axis=0))
            sweep = np.linalg.svd(v - v.mean(axis=0), full_matrices=False)[2][0]
            axes.setdefault(int(c), []).append(np.cross(radial, sweep))
    joints = sorted(found)
    flex = [np.sum(axes[c], axis=0) for c in joints]
    return (
        np.array([np.mean(found[c], axis=0) for c in joints]).reshape(-1, 3),
        rest_P[joints].reshape(-1, 3),
        np.array(flex).reshape(-1, 3),
    )


def _initial_palm(st, model):
    """Hand scale s and the root (palm) frame in the palm markers' frame from the MCP sphere centres
    (similarity fit, a weak pseudo-point for the palm markers' centroid on the back of the hand);
    with fewer than two centres, axes from the markers' spread.  Sets st.model (scaled), the palm
    markers' offsets and the roots; returns the offsets (m, 3) with NaN for the finger markers."""
    base, held = _palm_markers(st, model)
    ref, T = _palm_track(st, base)
    z = transform_points(invert_transform(T)[:, None], st.target)  # (F, m, 3) ref coords
    C, M, flex = _mcp_centres(st, model, base, held, z)
    if len(C) >= 2:
        pseudo = np.array([0.6 * M[:, 0].mean(), M[:, 1].mean(), 0.25 * M[:, 0].mean()])
        s, R, t = _similarity(np.vstack([M, pseudo]), np.vstack([C, np.zeros(3)]), np.r_[np.ones(len(C)), 0.3])
        # the MCP flexion axes (normal to each first phalanx marker's sweep) give the palm's y axis;
        # the markers on the back of the hand lie roughly parallel to the palm: their plane's
        # normal (dorsal: away from the MCP joints) gives z
        y_m = C[np.argmax(M[:, 1])] - C[np.argmin(M[:, 1])]
        axis = np.sum(flex * np.sign(flex @ y_m)[:, None], axis=0)
        y = axis / np.linalg.norm(axis)
        n = np.linalg.svd(ref - ref.mean(axis=0))[2][2] if len(ref) >= 3 else R[:, 2]
        n = -n if n @ (C.mean(axis=0) - ref.mean(axis=0)) > 0 else n
        zz = n - (n @ y) * y
        zz /= np.linalg.norm(zz)
        R = np.column_stack([np.cross(y, zz), y, zz])
        t = C.mean(axis=0) - s * R @ M.mean(axis=0)
        placed = base & ~np.isnan(st.places[:, 0])
        if placed.sum() >= 3:  # the layout's nominal places of the palm markers fix the palm frame
            T_pr = rigid_fit(s * _hand_scale(model) * st.places[placed], ref[placed[base]])
            R, t = T_pr[:3, :3], T_pr[:3, 3]
    else:
        st.issues.append(
            "fewer than two finger markers turn about a fixed joint (e.g. tip-only): the palm "
            "frame and hand scale start from the markers' spread"
        )
        zf = np.nanmean(np.where(st.seen[..., None], z, np.nan)[:, ~base], axis=(0, 1))
        n = np.linalg.svd(ref)[2][2]
        n = -n if n @ zf > 0 else n
        x = zf - (zf @ n) * n
        x /= np.linalg.norm(x)
        R, s = np.column_stack([x, np.cross(n, x), n]), 1.0
        t = -R @ np.array([0.045, 0.0, 0.02]) * s
    st.model = with_lengths(model, [], [], scale=s)
    T_ref_palm = make_transform(R, t)
    st.root = T @ T_ref_palm
    offsets = np.full((len(st.names), 3), np.nan)
    offsets[base] = transform_points(invert_transform(T_ref_palm), ref)
    return offsets


def _initial_offsets(st, offsets):
    """Finger markers start at half their bone's length on its dorsal midline, ``st.height`` above the
    skin (the assignment's ``marker_height``); that is also their prior (standard deviations
    ``_SD_FINGER`` along, across and up the link frame).  A single marker on a bone is otherwise free
    to turn about the joint's axis with the joint angle absorbing it (the joint's zero is not in the
    data): the prior on the marker's height and side fixes that gauge (:func:`_gauge_joints`).  Palm
    markers: a weak isotropic prior (sd ``_SD_PALM``) at their start.  A marker with a nominal place
    (``st.places``, scaled by the hand scale): prior there, sd PLACE_SIGMA.  Weights w_off = st.noise
    / sd (the cost's units, see :func:`_set_noise`)."""
    sd = np.full(offsets.shape, _SD_PALM)
    for k in np.flatnonzero(np.isnan(offsets[:, 0])):
        link = st.links[k]
        offsets[k] = (0.5 * _bone_length(st.model, link), 0.0, _link_radius(st.model, link) + st.height)
        sd[k] = _SD_FINGER
    st.offsets = offsets
    st.prior_off = offsets.copy()
    placed = ~np.isnan(st.places[:, 0])
    st.prior_off[placed] = st.places[placed] * _hand_scale(st.model)
    sd[placed] = PLACE_SIGMA
    st.w_off = st.noise / sd
    st.joints, st.u, st.prior_len = length_joints(st.model)


def _hand_scale(model):
    """The model's size against the built-in hand's: the ratio of their middle-finger ray lengths
    (metacarpal + proximal + middle phalanx), 1 where the model has no middle finger."""
    ref = default_hand()
    names = [n for n in ("middle_proximal.abd", "middle_middle.flex", "middle_distal.flex") if n in model.names]
    if not names:
        return 1.0
    size = [np.linalg.norm(m.offsets[[m.index(n) for n in names], :3, 3], axis=1).sum() for m in (model, ref)]
    return float(size[0] / size[1])


_STIFF = 30.0
_RESEED_ITERS = 30
_FIRST_FRAMES = 200  # frames of the first stages; the last one takes up to ``n_frames`` (_extend)


def _best_flexion_zero(st0, offsets, angles=(-10, 0, 10), iters=6):
    """The palm frame's rotation about its flexion (y) axis is what the markers tell least (it trades
    with every MCP flexion); try a few, each with initial poses and a short bundle adjustment, and
    keep the lowest cost.  Returns the chosen state."""
    from dataclasses import replace

    from .spatial import rotation_about_axis

    best = None
    for a in angles:
        R = make_transform(rotation_about_axis(np.array([0.0, 1.0, 0.0]), np.radians(a)))
        st = replace(st0, root=st0.root @ R, issues=list(st0.issues), seen=st0.seen.copy())
        off = offsets.copy()
        known = ~np.isnan(off[:, 0])
        off[known] = off[known] @ R[:3, :3]  # o' = Rᵀ o (row vectors)
        _initial_offsets(st, off)
        st.theta = None
        _initial_poses(st, 15)
        _trim(st, quiet=True)
        cost = _bundle_adjust(st, iters)
        if best is None or cost < best[0]:
            best = (cost, st)
    return best[1]


def _initial_poses(st, iters=30, frames=None, fracs=(0.0, 0.25, 0.5, 0.75)):
    """Per-frame LM from postures at 0, 25, 50 and 75 % of each joint's range beyond rest (undetermined
    joints at rest), at the current roots; the best per frame kept.  ``frames``: only those (indices
    into the fitted frames), each kept only where it lowers that frame's cost."""
    prob = _Problem.build(st.model, st.links, st.offsets, present=st.seen.any(axis=0))
    st.held = prob.held
    hi = st.model.limits[:, 1]
    f = np.arange(len(st.frames)) if frames is None else np.asarray(frames)
    if frames is None:
        best_cost = np.full(len(f), np.inf)
    else:
        best_cost = _start(prob, st.target[f], st.seen[f], st.theta[f], st.root[f]).cost
    for frac in fracs:
        theta = np.where(prob.held, prob.rest, prob.rest + frac * (hi - prob.rest))
        root = st.root[f].copy()
        fit = _lm(
            prob,
            st.target[f],
            st.seen[f],
            _start(prob, st.target[f], st.seen[f], np.tile(theta, (len(f), 1)), root),
            iters,
        )
        better = fit.cost < best_cost
        if st.theta is None:
            st.theta = fit.theta.copy()
        st.theta[f[better]], st.root[f[better]], best_cost[better] = (
            fit.theta[better],
            fit.root[better],
            fit.cost[better],
        )


def _reseed(st):
    """Every fitted frame started again from the rest and partly flexed postures (see
    :func:`_initial_poses`) with the current lengths and offsets, kept where that lowers its cost: a
    frame's poses can sit in another branch (e.g. a little finger's MCP extended and PIP flexed where
    the truth has both half flexed, ~2-5 × the frame's cost), and a few such frames pull the lengths
    by several %.  Returns how many frames moved to a lower branch (cost down by over 5 %)."""
    lengths = _lengths(st.model, st.joints)
    before = _total_cost(st, st.model, st.offsets, st.theta, st.root, lengths)[1]
    _initial_poses(st, _RESEED_ITERS, np.arange(len(st.frames)))
    after = _total_cost(st, st.model, st.offsets, st.theta, st.root, lengths)[1]
    return int(np.sum(after < 0.95 * before))


_LEN_SIGMA = 0.06  # the proportion prior's relative standard deviation (see _length_prior)
_SD_PALM = 0.015  # m: a palm marker without a nominal place, about its start
_SD_FINGER = (0.03, 0.003, 0.002)  # m: a finger marker along, across and up its link frame, about mid-bone
_POSE_ITERS = 3  # per-frame pose iterations after each bundle-adjustment step


def _length_prior(st, lengths):
    """The proportion prior's residuals r (L,) and Jacobian ∂r/∂ℓ (L, L): ``r = w_ℓ (ρ − ρ̄)`` with
    ``ρ_c = log(ℓ_c / ℓ_c⁰)`` and ρ̄ their mean, ``w_ℓ = σ / _LEN_SIGMA`` (σ = st.noise); cost ``|r|²``.

    A Gaussian prior of relative sd _LEN_SIGMA on each segment's share of the hand, not on its
    length: ρ̄ is the (free) log hand scale, so the prior leaves the size to the data and pulls only
    the proportions towards the model's (Buchholz et al. 1992, :mod:`solver.hand`).  A segment's
    share varies between adults by several % (the subjects of tests/support vary every segment by
    U(0.9, 1.1), sd 5.8 %).  Where the markers tell a length poorly (the thumb metacarpal, whose
    length trades with the CMC base and the marker's place along the phalanx) the prior then holds it
    in proportion to the fitted hand, not to the hand scale guessed at the start.  (The former prior,
    ``((ℓ − ℓ⁰) / ℓ⁰)²`` about the start's scaled model with sd 3 %, pulled a segment 10 % off the
    proportions to 4-7 % off on the 0.16 m test subject.)"""
    n, w = len(lengths), st.noise / _LEN_SIGMA
    centre = np.eye(n) - 1.0 / n
    return _off_share(st, lengths, w), w * centre / lengths[None, :]


def _off_share(st, lengths, w=1.0):
    """(L,) w (ρ − ρ̄), ρ_c = log(ℓ_c / ℓ_c⁰): how far each length is from its share of the hand (the
    model's proportions at the fitted hand scale exp(ρ̄)), as a log ratio weighted by w."""
    n = len(lengths)
    return w * (np.eye(n) - 1.0 / n) @ np.log(lengths / st.prior_len)


_TIME_Q = 6.0  # rad/√s: the random walk of the poses' temporal prior (see _gap_weights for the choice)
_TIME_GAP = 0.05  # s: fitted frames further apart than this are not tied


def _gap_weights(st):
    """(F − 1,) the temporal prior's weight a_g = (σ / _TIME_Q)² / Δt_g (σ = st.noise) between consecutive
    fitted frames g, g + 1 that lie Δt_g ≤ _TIME_GAP apart and both have a marker used (else 0).

    The prior is a Gaussian random walk of the joint angles, ``θ_{g+1} − θ_g ~ N(0, q² Δt_g)``, in the
    cost's units (the data weighed as σ per coordinate): ``Σ_g a_g |θ_{g+1} − θ_g|²``.  Each
    frame's pose is otherwise a set of unknowns of its own, and where the markers tell it weakly (a
    thumb's MCP against its IP flexion, two markers on a planar chain of three joints) it follows the
    noise by ±6-10° (5-95 %) where the truth moves smoothly; the lengths then drift with the noise's
    variance (the incidental-parameter bias of Neyman & Scott).  The prior is weak: a joint moving at
    3 rad/s costs (3 rad/s)² Δt / q² = 0.0025 of a coordinate's noise variance per 100 Hz frame.
    Still it biases: a prior on joint velocity favours joint centres farther from the markers (the
    same marker arc needs a smaller angle).  At q = 0.3 rad/√s every finger came out short, ring and
    little by 5-22 %, at a lower total cost than at the truth; at 3, two of 24 held-out subjects'
    little phalanges −3.9 and −4.1 %.  On those 24 (benchmarks/glove_family.py, 0.2 mm) lengths were
    within 3 % on 16 without the prior, 15 / 19 / 21 / 17 at q = 2 / 3 / 6 / 12; the ring and little
    phalanges' mean error +1.0 / +1.3 % without, +0.6 / +0.5 % at 6, where only thumbs missed.  (Those
    figures weighed the prior against σ = 0.3 mm on 0.2 mm data; with σ estimated, q = 6 kept: 21 again,
    ring and little +0.7 / +0.9 %.)"""
    dt = np.diff(st.times[st.frames])
    used = st.seen.any(axis=1)
    tied = (dt <= _TIME_GAP + 1e-12) & used[1:] & used[:-1]
    return np.where(tied, (st.noise / _TIME_Q) ** 2 / dt, 0.0)


def _time_cost(st, theta):
    """The temporal prior's cost ``Σ_g a_g |θ_{g+1} − θ_g|²`` of the poses theta (F, n)."""
    return float(_gap_weights(st) @ np.sum(np.diff(theta, axis=0) ** 2, axis=1))


def _time_pull(st, theta):
    """Each frame's share of the temporal prior with its neighbours held: ``w2_f |θ_f − ref_f|²`` +
    const, ``w2_f = a_{f−1} + a_f`` (F,) and ``ref_f`` (F, n) the neighbours' a-weighted mean (their
    linear interpolation at frame f).  Its gradient in θ_f is the prior's exactly; its Hessian the
    prior's block diagonal (the pose blocks stay uncoupled)."""
    a = _gap_weights(st)
    before, after = np.r_[0.0, a], np.r_[a, 0.0]
    w2 = before + after
    prev, nxt = np.r_[theta[:1], theta[:-1]], np.r_[theta[1:], theta[-1:]]
    ref = (before[:, None] * prev + after[:, None] * nxt) / np.maximum(w2, 1e-300)[:, None]
    return np.where(w2[:, None] > 0, ref, theta), w2


def _shared_jacobian(st, W, P, links):
    """∂x/∂(offsets, lengths): ``(F, 3m, 3m + L)``.  W (n, 3, 3, F) frame-last rotations (R[c, r] =
    W[i, r, c]), root rotations for markers on the root frame."""
    F, m, L = W.shape[-1], len(links), len(st.joints)
    B = np.zeros((F, 3 * m, 3 * m + L))
    R_link = np.where(
        (links < 0)[:, None, None, None], np.swapaxes(st.root[:, :3, :3], 0, 2)[None], W[np.maximum(links, 0)]
    )  # (m, 3r, 3c, F)
    for k in range(m):
        B[:, 3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = R_link[k].transpose(2, 1, 0)
    model = st.model
    for i, (c, u) in enumerate(zip(st.joints, st.u)):
        par = model.parents[c]
        d = np.einsum("rct,r->tc", W[par], u)  # (F, 3) R_world_par u
        rows = np.flatnonzero((links >= 0) & model.ancestors[np.maximum(links, 0), c])
        for k in rows:
            B[:, 3 * k : 3 * k + 3, 3 * m + i] = d
    return B


def _total_cost(st, model, offsets, theta, root, lengths):
    """Total cost (data, priors and the poses' temporal prior), per-frame data costs (F,), residuals
    (F, m, 3)."""
    x, *_ = place_markers(model, st.links, offsets, theta, root)
    e = (st.target - x.transpose(2, 0, 1)) * st.seen[..., None]
    per = np.einsum("fkc,fkc->f", e, e)
    prior = np.sum(_length_prior(st, lengths)[0] ** 2) + np.sum((st.w_off * (offsets - st.prior_off)) ** 2)
    return per.sum() + prior + _time_cost(st, theta), per, e


@dataclass
class _Normal:
    """The Gauss–Newton normal equations of all unknowns at the current state (priors included, no
    damping): per-frame pose blocks Hpp (F, p, p) of the data with the held columns' diagonals 1
    (their rows and columns zero), Hps (F, p, S), the shared block Hss (S, S) (S = 3m offsets + L
    lengths), gradients gp (F, p) (with the temporal prior's) and gs (S,) (the step's right-hand
    sides), the live shared columns (S,) bool (those some seen marker depends on), tie (F, p) the
    diagonal each frame's share of the temporal prior adds to its pose block (:func:`_time_pull`;
    not in Hpp, see :func:`_ba_step`), hold (F, p) bool, the pose columns held, and ssr, the data's
    sum of squared residuals."""

    Hpp: np.ndarray
    Hps: np.ndarray
    Hss: np.ndarray
    gp: np.ndarray
    gs: np.ndarray
    live: np.ndarray
    tie: np.ndarray
    hold: np.ndarray
    ssr: float

    def blocks(self, lam=0.0, tied=False, eps=1e-12):
        """The pose blocks (F, p, p), with the temporal prior's diagonal if ``tied``, LM damping λ and
        ``eps`` on their diagonals (a safeguard)."""
        Hpp = self.Hpp + (self.tie[:, :, None] * np.eye(self.Hpp.shape[1]) if tied else 0.0)
        diag = np.einsum("fii->fi", Hpp)
        diag += lam * diag + eps
        return Hpp

    def reduced(self, lam=0.0, exact=False):
        """The Schur complement on the shared block with LM damping λ on every diagonal (S, S), the
        pose blocks without the temporal prior.  ``exact`` solves the blocks by pseudo-inverse (rcond
        1e-12, no safeguard), so that a pose direction the markers do not tell drops out rather than
        being regularised."""
        Hpp = self.blocks(lam, eps=0.0 if exact else 1e-12)
        X = np.linalg.pinv(Hpp, rcond=1e-12, hermitian=True) @ self.Hps if exact else np.linalg.solve(Hpp, self.Hps)
        Hss = self.Hss.copy()
        Hss[np.diag_indices(len(Hss))] *= 1 + lam
        S = Hss.shape[0]
        return Hss - self.Hps.reshape(-1, S).T @ X.reshape(-1, S)


def _normal_equations(st):
    """:class:`_Normal` at the state: data Jacobians of the poses (root twist, θ) and of the shared
    unknowns (:func:`_shared_jacobian`), the offsets' and the proportion prior's terms; a joint at a
    limit that the gradient pushes outwards is held (a clipped step stalls LM)."""
    model, F, m = st.model, len(st.frames), len(st.names)
    lengths = _lengths(model, st.joints)
    prob = _Problem(model, st.links, st.offsets, st.prob_groups, st.held, np.zeros(model.n))
    W, P, A = world_poses(model, st.theta, st.root)
    x, _, _ = place_markers(model, st.links, st.offsets, st.theta, st.root)
    e = ((st.target - x.transpose(2, 0, 1)) * st.seen[..., None]).reshape(F, -1)
    w = np.repeat(st.seen, 3, axis=1)[..., None]
    Jp = full_jacobian(prob, x, P, A) * w
    Js = _shared_jacobian(st, W, P, st.links) * w
    lo, hi = model.limits.T
    g_th = np.einsum("fri,fr->fi", Jp[:, :, 6:], e)
    at_limit = ((st.theta <= lo + 1e-9) & (g_th < 0)) | ((st.theta >= hi - 1e-9) & (g_th > 0))
    hold = st.held[None] | (np.abs(Jp[:, :, 6:]).sum(axis=1) < 1e-12) | at_limit
    hold = np.concatenate([np.zeros((F, 6), bool), hold], 1)
    Jp *= ~hold[:, None, :]
    Hpp = np.swapaxes(Jp, 1, 2) @ Jp
    Hpp[:, np.arange(Hpp.shape[1]), np.arange(Hpp.shape[1])] += hold
    ref, w2 = _time_pull(st, st.theta)
    tie = np.where(hold, 0.0, np.c_[np.zeros((F, 6)), np.repeat(w2[:, None], model.n, axis=1)])
    gp = np.einsum("fri,fr->fi", Jp, e)
    gp[:, 6:] += tie[:, 6:] * (ref - st.theta)
    S = Js.shape[2]
    r_len, J_len = _length_prior(st, lengths)
    Js2 = Js.reshape(-1, S)
    Hss = Js2.T @ Js2
    live = np.abs(Js2).sum(axis=0) > 0
    Hss[np.diag_indices(3 * m)] += st.w_off.reshape(-1) ** 2
    Hss[3 * m :, 3 * m :] += J_len.T @ J_len
    gs = np.einsum("fri,fr->i", Js, e)
    gs[: 3 * m] += (st.w_off**2 * (st.prior_off - st.offsets)).reshape(-1)
    gs[3 * m :] -= J_len.T @ r_len
    ssr = float(np.einsum("fr,fr->f", e, e).sum())  # as _total_cost sums it
    return _Normal(Hpp, np.swapaxes(Jp, 1, 2) @ Js, Hss, gp, gs, live, tie, hold, ssr)


def _ba_step(st, lam):
    """One damped Gauss–Newton step of all unknowns (Schur complement on the per-frame pose blocks of
    :func:`_normal_equations`): the proposed (model, offsets, theta, root, lengths).

    The shared step eliminates the pose blocks without the temporal prior: the poses' answer to a
    change of lengths or offsets is smooth in time, which the prior does not resist (held to its
    neighbours' present poses, each frame would answer as if they stayed, far too stiffly).  The
    poses' own right-hand side and step are solved with each frame's share of the prior
    (:func:`_time_pull`): without it a frame's weakly told direction would take the prior's pull
    divided by the data's small curvature there."""
    model, m = st.model, len(st.names)
    lengths = _lengths(model, st.joints)
    ne = _normal_equations(st)
    schur = ne.reduced(lam)
    Hpp = ne.blocks(lam, tied=True)
    xg = np.linalg.solve(Hpp, ne.gp[..., None])[..., 0]
    ds = np.linalg.solve(schur, ne.gs - np.einsum("fpi,fp->i", ne.Hps, xg))
    dp = xg - np.linalg.solve(Hpp, (ne.Hps @ ds)[..., None])[..., 0]
    offsets = st.offsets + ds[: 3 * m].reshape(m, 3)
    new_len = np.maximum(lengths + ds[3 * m :], 0.2 * st.prior_len)
    lo, hi = model.limits.T
    return (
        with_lengths(model, st.joints, new_len),
        offsets,
        np.clip(st.theta + dp[:, 6:], lo, hi),
        twist_exp(dp[:, :6]) @ st.root,
        new_len,
    )


def _length_sd(st):
    """Each fitted length's relative standard deviation sqrt(diag(Schur⁻¹)) σ / ℓ (L,), and whether
    some seen marker depends on it (L,) bool: the Laplace approximation of the posterior (the cost is
    the data's weighed as σ = st.noise per coordinate plus the priors), over the shared block's Schur
    complement of :func:`_normal_equations` (a length no marker tells keeps the proportion prior's sd,
    about _LEN_SIGMA, and through the prior's coupling widens the others').  The pose blocks are
    taken without the temporal prior (see :func:`_ba_step`)."""
    m = len(st.names)
    ne = _normal_equations(st)
    schur = ne.reduced(exact=True)
    var = np.diag(np.linalg.inv(schur)) * st.noise**2
    return np.sqrt(var[3 * m :]) / _lengths(st.model, st.joints), ne.live[3 * m :]


_NOISE_FLOOR = 2e-5  # m: the least noise the priors are weighed against (the best optical systems, ~20 µm)


def _noise_level(st):
    """σ̂ (m), the data's noise per coordinate from the residuals: ``σ̂² = SSR / (n − ν)`` with n the
    seen coordinates and ν the fit's effective number of parameters, nearly the trace of its hat matrix:
    per frame ``tr((H_f + D_f)⁻¹ H_f)`` over the pose block H_f of :func:`_normal_equations` and the
    temporal prior's share D_f, plus the shared columns some marker depends on.  A glove frame's ~23
    pose unknowns take most of its 39 coordinates' freedom: the plain RMS residual understates σ by
    about 40 %.  (Against the dense hat matrix of all unknowns, with the temporal prior's coupling,
    the priors' shrinkage of the shared columns and the gauges, ν is 0.1-0.5 % high: σ̂ to 0.5 %.)
    At least _NOISE_FLOOR; None where the fit leaves fewer than _MIN_DOF of the coordinates free
    (the residuals then tell little about the noise)."""
    ne = _normal_equations(st)
    data = ne.Hpp * ~(ne.hold[:, :, None] | ne.hold[:, None, :])  # without the held columns' unit diagonal
    dof = np.einsum("fii->", np.linalg.solve(ne.blocks(tied=True), data)) + ne.live.sum()
    n = 3 * st.seen.sum()
    if n - dof < _MIN_DOF * n:
        return None
    return max(float(np.sqrt(ne.ssr / (n - dof))), _NOISE_FLOOR)


_MIN_DOF = 0.05  # the least fraction of the coordinates the fit must leave free to estimate the noise


def _set_noise(st, sigma):
    """Weigh every prior against the data's noise σ (m; None: not estimable, kept as it is and said):
    each prior keeps its standard deviation (in metres, radians or proportions) and its weight in the
    cost's units becomes σ / sd (the offsets' w_off are rescaled; the proportion and temporal priors
    read st.noise)."""
    if sigma is None:
        said = "the markers' noise is not estimable"
        if not any(said in i for i in st.issues):
            st.issues.append(
                f"{said} (the fit leaves under {_MIN_DOF:.0%} of the coordinates free): the priors are "
                f"weighed against {st.noise * 1e3:.2f} mm"
            )
        return
    st.w_off = st.w_off * (sigma / st.noise)
    st.noise = sigma


# the lengths restarted: on a glove at 200 frames the worst determined are a ring metacarpal (4.5 % sd),
# the thumb's proximal phalanx (3.3 %), CMC base and metacarpal (3.0 %); four did no better on 4 subjects
_WEAK_LENGTHS = 2
_FAR_SHARE = 2.0  # prior sds from its share beyond which a told length is also restarted there


def _restart_weak_lengths(st, iterations):
    """Restarts of the lengths the first stage may have left in another minimum, each with the poses
    re-solved and re-seeded, then everything adjusted; the state with the lowest total cost is kept
    (returned).  Started again: the lengths the markers determine worst (the _WEAK_LENGTHS with the
    largest :func:`_length_sd` among those some marker depends on), one prior sd (_LEN_SIGMA) shorter
    and longer; and any told length more than _FAR_SHARE prior sds from its share of the hand
    (:func:`_off_share`), at its share.  Their cost has several minima along such a
    length, each with some frames' poses in another branch: on one glove subject the thumb's
    metacarpal and proximal phalanx ended +4.1 % / +7.9 % in the minimum the first stage reached,
    +1.4 % / −1.2 % in one a ±sd restart found; on another the metacarpal ended +22 % (a restart at its
    share: −0.4 %, at a lower cost)."""
    sd, told = _length_sd(st)
    lengths = _lengths(st.model, st.joints)
    best = (_total_cost(st, st.model, st.offsets, st.theta, st.root, lengths)[0], st)
    weakest = [i for i in np.argsort(-sd) if told[i]][:_WEAK_LENGTHS]
    off = _off_share(st, lengths)
    far = np.flatnonzero(told & (np.abs(off) > _FAR_SHARE * _LEN_SIGMA))
    starts = [(i, lengths[i] * f) for i in weakest for f in (1 - _LEN_SIGMA, 1 + _LEN_SIGMA)]
    for i, start in starts + [(i, lengths[i] * np.exp(-off[i])) for i in far]:
        trial = deepcopy(st)
        moved = lengths.copy()
        moved[i] = start
        trial.model = with_lengths(st.model, st.joints, moved)
        trial.theta, trial.root = _refine_poses(trial, trial.model, trial.offsets, trial.theta, trial.root, 10)
        _reseed(trial)
        cost = _bundle_adjust(trial, iterations)
        if cost < best[0]:
            best = (cost, trial)
    return best[1]


def _refine_poses(st, model, offsets, theta, root, iters=_POSE_ITERS, tied=True):
    """Per-frame LM on the poses alone (θ_f, T_f) with the shared unknowns (lengths, offsets) fixed:
    the poses (F, n), (F, 4, 4) that follow a step of the shared ones (see :func:`_bundle_adjust`);
    ``tied``: with each frame's share of the temporal prior about its neighbours' start
    (:func:`_time_pull`)."""
    rest = np.clip(np.zeros(model.n), *model.limits.T)
    prob = _Problem(model, st.links, offsets, st.prob_groups, st.held, rest)
    ref, w2 = _time_pull(st, theta) if tied else (None, 0.0)
    fit = _lm(prob, st.target, st.seen, _start(prob, st.target, st.seen, theta, root, ref=ref, w2=w2), iters)
    return fit.theta, fit.root


def _bundle_adjust(st, iters, rtol=1e-4):
    """LM on all unknowns with embedded pose iterations: each damped Gauss–Newton step of all
    unknowns (:func:`_ba_step`) is followed by ``_POSE_ITERS`` per-frame LM iterations of the poses
    at the stepped lengths and offsets, and kept only if that lowers the total cost.  (The poses
    follow the shared unknowns along curved paths, e.g. the palm frame turning about its flexion
    axis with every MCP flexion counter-turning; the linearised pose update of the step leaves such a
    valley at once, and plain LM then crawls along it with λ bouncing, 10⁻⁴ of the cost per step.
    Re-solving the poses before the test is the "embedded point iterations" of bundle adjustment,
    Jeong et al., "Pushing the envelope of modern methods for bundle adjustment", IEEE PAMI 34(8),
    2012.)"""
    st.prob_groups = _column_groups(st.model, st.links)
    lengths = _lengths(st.model, st.joints)
    cost, *_ = _total_cost(st, st.model, st.offsets, st.theta, st.root, lengths)
    lam = 1e-3
    for _ in range(iters):
        model, offsets, theta, root, new_len = _ba_step(st, lam)
        theta, root = _refine_poses(st, model, offsets, theta, root)
        new, *_ = _total_cost(st, model, offsets, theta, root, new_len)
        if new < cost:
            done = cost - new < rtol * cost
            st.model, st.offsets, st.theta, st.root, cost = model, offsets, theta, root, new
            lam = max(lam / 3, 1e-9)
            if done:
                break
        else:
            lam *= 5
            if lam > 1e6:
                break
    return cost


_GAUGE_Q = 0.03  # the fraction of fitted frames each side that may leave the limits (misfits)


def _fix_gauges(st, steps=721):
    """Exact gauge moves.  Markers on a link whose descendants carry none can turn about that link's
    hinge axis a with the hinge angle taking up the turn: ``o' = Rot(a, −φ) o``, ``θ' = θ + φ`` leaves
    every marker where it is.  The data cannot choose φ, only the offset prior can, and a damped
    solver drifts along such a direction very slowly; so φ is set here directly: the φ minimising the
    prior ``Σ |w (o' − o⁰)|²`` with θ + φ inside the limits on all but the ``_GAUGE_Q`` fraction of
    fitted frames at either end (frames that sit at a limit in a wrong fit must not block the move;
    they are clipped and refitted)."""
    from .spatial import rotation_about_axis

    model, lo, hi = st.model, st.model.limits[:, 0], st.model.limits[:, 1]
    has = np.zeros(model.n, bool)
    has[st.links[st.links >= 0]] = True
    phis = np.linspace(-np.pi, np.pi, steps)
    for link in np.flatnonzero(has & ~st.held):
        below = model.ancestors[:, link].copy()
        below[link] = False
        if has[below].any():
            continue
        ks = np.flatnonzero(st.links == link)
        th = np.quantile(st.theta[:, link], [_GAUGE_Q, 1 - _GAUGE_Q])
        ok = (th[0] + phis >= lo[link] - 1e-9) & (th[1] + phis <= hi[link] + 1e-9)
        if not ok.any():
            continue
        cost = np.full(steps, np.inf)
        for i in np.flatnonzero(ok):
            R = rotation_about_axis(model.axes[link], -phis[i])
            cost[i] = np.sum((st.w_off[ks] * (st.offsets[ks] @ R.T - st.prior_off[ks])) ** 2)
        best = int(np.argmin(cost))
        R = rotation_about_axis(model.axes[link], -phis[best])
        st.offsets[ks] = st.offsets[ks] @ R.T
        st.theta[:, link] = np.clip(st.theta[:, link] + phis[best], lo[link], hi[link])


def _trim(st, factor=5.0, floor=0.002, quiet=False):
    """Drop the frames where a marker's residual exceeds ``factor`` × the median and ``floor`` (m): a
    mislabelled or jumping marker also bends the fit of its neighbours, so the whole frame goes;
    listed in st.issues per marker (unless ``quiet``).  (5 × the median is 7.7 σ of Gaussian noise;
    the floor, for clean data, was 5 mm until two frames of a swap, bent to 3.2 mm, pulled an index
    phalanx 4.2 % short.)"""
    lengths = _lengths(st.model, st.joints)
    _, _, e = _total_cost(st, st.model, st.offsets, st.theta, st.root, lengths)
    d = np.linalg.norm(e, axis=-1)
    limit = max(floor, factor * np.median(d[st.seen]))
    bad = st.seen & (d > limit)
    for k in np.flatnonzero(bad.any(axis=0) if not quiet else []):
        st.issues.append(
            f"marker {st.names[k]!r}: off by more than {limit * 1e3:.1f} mm in {int(bad[:, k].sum())} "
            f"of {len(st.frames)} fitted frames (dropped from the fit)"
        )
    drop = bad.any(axis=1)
    st.seen = st.seen & ~drop[:, None]
    return int(drop.sum())


_LOOSE_SD = 0.03  # a told length whose relative sd exceeds this is listed as loosely determined


def _gauge_joints(st):
    """Names of the joints whose zero the data leave to the marker prior: the hinge of a bone with one
    marker and no marker further out (the marker may turn about that hinge with the angle absorbing it;
    :func:`_initial_offsets`)."""
    count = np.bincount(st.links[st.links >= 0], minlength=st.model.n)
    marked = np.flatnonzero(count)
    out = []
    for link in np.flatnonzero(count == 1):
        further = [k for k in marked if k != link and st.model.ancestors[k, link]]
        if not further and not st.held[link]:
            out.append(st.model.names[link])
    return out


def _subject_result(st):
    """The fitted model, marker set, per-frame residuals, the lengths' sds and the noise; issues for
    lengths far from the start and for told lengths determined worse than _LOOSE_SD."""
    lengths = _lengths(st.model, st.joints)
    _, per, _ = _total_cost(st, st.model, st.offsets, st.theta, st.root, lengths)
    rms = np.sqrt(per / np.maximum(st.seen.sum(axis=1), 1)) * 1e3
    names = [st.model.names[c] for c in st.joints]
    far = [f"{n} ({l / p:.2f}x)" for n, l, p in zip(names, lengths, st.prior_len) if abs(l / p - 1) > 0.25]
    if far:
        st.issues.append(f"segment lengths far from the scaled model: {', '.join(far)}")
    sd, told = _length_sd(st)
    sd = np.where(told, sd, np.nan)
    loose = [f"{n} ±{100 * d:.1f} %" for n, d in zip(names, sd) if d > _LOOSE_SD]
    if loose:
        st.issues.append(
            f"segment lengths the markers determine loosely (1 sd at {st.noise * 1e3:.2f} mm of noise): "
            + ", ".join(loose)
        )
    gauged = _gauge_joints(st)
    if gauged:
        st.issues.append(
            f"the zero angle of joint(s) {', '.join(gauged)} rests on where the one marker of its bone sits "
            f"(its centre {st.height * 1e3:.1f} mm above the skin, the assignment's marker_height): markers "
            f"standing higher bend those joints back by about atan(extra height / their distance out)"
        )
    held = [st.model.names[j] for j in np.flatnonzero(st.held)]
    if held:
        st.issues.append(undetermined_issue(held))
    med = float(np.median(rms))
    msg = f"fitted {len(st.frames)} frames, RMS residual median {med:.2f} mm, noise {st.noise * 1e3:.2f} mm"
    return SubjectFit(
        model=st.model,
        marker_set=MarkerSet(st.names, st.links, st.offsets),
        residual_mm=rms,
        frames=st.frames,
        theta=st.theta,
        root=st.root,
        hand_length=HAND_LENGTH * _hand_scale(st.model),
        lengths=dict(zip(names, lengths.tolist())),
        length_sd=dict(zip(names, sd.tolist())),
        noise_mm=st.noise * 1e3,
        side=model_side(st.model),
        issues=st.issues,
        success=med < 2.0,
        message=msg,
    )


def fit_subject(capture, assignment, model=None, frames=None, *, n_frames=2000, iterations=40) -> SubjectFit:
    """Fit the subject's hand to ``capture``: segment lengths, marker offsets and poses together.

    capture: a :class:`solver.Capture`; assignment: ``{marker name: bone name}`` (bone = the part of
    the joint names before the dot, e.g. "index_distal", "palm"; "forearm" for the root frame), e.g.
    ``solver.marker_protocol("glove", capture.marker_names)``; model: the hand to fit (default
    :func:`solver.default_hand`), its structure, axes and limits are kept, mirrored
    (:func:`solver.mirror_hand`, said in the issues) when the markers are the other hand's
    (:func:`solver.marker_side`, which needs a protocol's nominal places: with a plain dict the side
    is not checked; ``SubjectFit.side``); frames: the frames to fit
    (default: up to ``n_frames`` varied postures among the best-seen frames).  Returns a
    :class:`SubjectFit` (``.model``, ``.marker_set``, ``.residual_mm`` (F,), ``.issues``); feed
    ``fit.model, fit.marker_set`` to :func:`solver.solve_ik`.  IcapError naming the marker or bone
    when the assignment does not fit the model or the capture.

    Each frame's pose is a set of unknowns of its own, and where the markers tell one weakly (a ring
    or little finger's metacarpal flexion against its MCP and PIP) it absorbs noise; the lengths then
    drift with the noise's variance (the incidental-parameter bias of Neyman & Scott, Econometrica
    16, 1948): on a glove subject the little finger's proximal phalanx came out +4.7 % at 0.2 mm of
    noise and +14 % at 0.4 mm, within 1 % without noise.  The fitted frames' joint angles are tied
    in time by a weak random-walk prior (:func:`_gap_weights`), which took that subject's to +0.4 %
    at 0.2 mm.  (Low-passing the markers instead shrinks a swinging marker's arc: at 3 × the test
    subjects' finger speeds a 6 Hz low-pass put lengths −7.7 to +10.1 % off.)
    """
    base_model, said = _hand_of_the_markers(capture, assignment, default_hand() if model is None else model)
    st = _fit_state(capture, assignment, base_model, frames, n_frames, iterations)
    st.issues[:0] = said
    return _subject_result(st)


def _hand_of_the_markers(capture, assignment, model):
    """(the model, or its mirror image when the markers are the other hand's; issues):
    :func:`solver.side.marker_side`."""
    side, height = marker_side(capture, assignment)
    own = model_side(model)
    if side is None:
        if np.isfinite(height):
            return model, [
                f"{capture.source}: the markers do not tell a right from a left hand (its thumb's markers, "
                f"else its fingers', lie {height:+.1f} mm off the hand's back): fitted as a {own} hand"
            ]
        return model, []
    if side == own:
        return model, []
    return mirror_hand(model), [
        f"{capture.source}: the markers are a {side} hand's (its thumb's markers, else its fingers', lie "
        f"{abs(height):.0f} mm to the palm side of the hand's back): fitted on the mirror image of the {own} model"
    ]


def _extend(st, n_frames, iterations):
    """The last stage: the fit moved to up to ``n_frames`` frames, chosen as in :func:`_choose_frames`
    (more postures: a length that one marker each side of a joint determines has a standard error
    ∝ 1/√F, from the reduced Hessian at 0.2 mm noise about 2.5 % for the thumb's at 200 frames, 1.5 %
    at 600).  Each frame's poses start from the nearest frame fitted so far and are solved per frame,
    then re-seeded (:func:`_reseed`), outliers trimmed and all unknowns adjusted together."""
    old, theta, root = st.frames, st.theta, st.root
    _choose_frames(st, None, n_frames)
    base, _ = _palm_markers(st, st.model)
    keep = st.seen[:, base].sum(axis=1) >= 3
    st.frames, st.seen, st.target = st.frames[keep], st.seen[keep], st.target[keep]
    i = np.clip(np.searchsorted(old, st.frames), 1, len(old) - 1)
    near = np.where(st.frames - old[i - 1] < old[i] - st.frames, i - 1, i)
    st.theta, st.root = _refine_poses(st, st.model, st.offsets, theta[near], root[near], 30, tied=False)
    _reseed(st)
    _trim(st)
    _set_noise(st, _noise_level(st))
    _bundle_adjust(st, iterations)


def _fit_state(capture, assignment, base_model, frames, n_frames, iterations):
    """The stages of :func:`fit_subject` (module docstring); returns the fitted :class:`_Subject`."""
    st = _setup(capture, assignment, base_model)
    _choose_frames(st, frames, min(n_frames, _FIRST_FRAMES))
    offsets = _initial_palm(st, base_model)
    placed = ~np.isnan(st.places[:, 0])
    if placed.sum() >= 3:
        st = _best_flexion_zero(st, offsets, angles=(0,))
        w = st.w_off[placed].copy()
        st.w_off[placed] = w * _STIFF
        _bundle_adjust(st, iterations // 2)
        st.w_off[placed] = w
    else:
        st = _best_flexion_zero(st, offsets)
    _bundle_adjust(st, iterations // 2)
    _fix_gauges(st)
    if _reseed(st):
        _bundle_adjust(st, iterations // 2)
    _trim(st, quiet=frames is None)
    _set_noise(st, _noise_level(st))
    _bundle_adjust(st, iterations // 2)
    st = _restart_weak_lengths(st, iterations // 2)
    if frames is None and n_frames > _FIRST_FRAMES:
        _extend(st, n_frames, iterations // 2)
    elif _reseed(st):
        _bundle_adjust(st, iterations // 2)
    _settle_noise(st, iterations // 2)
    _fix_gauges(st)
    return st


_NOISE_RTOL = 0.03  # the noise estimate's relative change at the fitted state that refits


def _settle_noise(st, iterations):
    """The last stage: σ estimated again at the fitted state; where it moved by more than
    _NOISE_RTOL from the σ the fit was weighed against, every prior weighed anew and all unknowns
    adjusted again.  (σ̂ taken at a state fitted with another σ is off: with ``frames`` given, the
    only estimate, at the start's 0.3 mm, read 0.232 mm on 0.2 mm data; after one refit 0.212.)"""
    sigma = _noise_level(st)
    if sigma is not None and abs(sigma / st.noise - 1) > _NOISE_RTOL:
        _set_noise(st, sigma)
        _bundle_adjust(st, iterations)
