"""An independent generator of pressing captures for validating compliance estimation (issue 15).

Not the project's stroke (``solver.synthetic``, a contact simulation): here the contact force is
prescribed and the hand's posture follows from eq. 1 and 2 directly,

    θ(t) = θr(t) + C(t) J(θ(t), r(t))ᵀ f(t)                          (fixed-point iteration)

so the estimator is tested on exactly its model, over any compliance, force, noise and rate:
a smooth free motion θr (sums of slow sines about a mid-range posture), force bumps
f(t) = F sin(π (t − t₀)/D) along a fixed direction starting at a sub-frame time t₀, contact points
on the fingertips, and Gaussian noise on θ (σθ, every frame), f (σf per axis, every frame) and the
contact point (σr, only where the contact is on; NaN elsewhere).  Compliance may change between
events (in the air, where it is not observable).
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field

import numpy as np

import solver

SIGMA_POINT = 2e-4  # m, the contact point's noise per axis
DEGREE = inspect.signature(solver.estimate_interaction).parameters["degree"].default  # the window polynomial's
FINGER_TIP = {"thumb": 0, "index": 1, "middle": 2, "ring": 3, "little": 4}


@dataclass
class Press:
    """One contact of one or more fingers: onset time (s), duration (s), peak force (N)."""

    onset: float
    duration: float
    peak: float
    fingers: tuple = ("index",)


@dataclass
class PressingTake:
    times: np.ndarray  # (T,)
    theta: np.ndarray  # (T, n) measured (noisy)
    tracks: list  # [solver.ContactTrack] one per finger, noisy
    theta_true: np.ndarray  # (T, n)
    theta_r: np.ndarray  # (T, n)
    compliance: np.ndarray  # (T, n) the truth
    torque: np.ndarray  # (T, n) true contact torque τ = Σ Jᵀ f
    onsets: dict = field(default_factory=dict)  # finger -> [first frame with force > 0, ...]
    press_frames: list = field(default_factory=list)  # per press: its first frame
    fingers: tuple = ()
    force: np.ndarray | None = None  # (T, k, 3) the true force per finger of ``fingers``


def _posture(model):
    """A mid-range posture: every joint at 35 % of its range from the lower limit."""
    lo, hi = model.limits.T
    return lo + 0.35 * (hi - lo)


def _free_motion(model, t, rng, amplitude):
    """θr (T, n): the posture plus two slow sines per joint (0.3–1.2 Hz)."""
    f = rng.uniform(0.3, 1.2, size=(2, model.n))
    ph = rng.uniform(0, 2 * np.pi, size=(2, model.n))
    a = amplitude * rng.uniform(0.5, 1.0, size=(2, model.n))
    wave = sum(a[k] * np.sin(2 * np.pi * f[k] * t[:, None] + ph[k]) for k in range(2))
    return _posture(model) + wave


def _tip_points(model, theta, fingers):
    tips = solver.fingertips(model)
    links = [tips[FINGER_TIP[f]][0] for f in fingers]
    frames = solver.forward_kinematics(model, theta)
    pts = np.stack(
        [solver.transform_points(frames[:, tips[FINGER_TIP[f]][0]], tips[FINGER_TIP[f]][1]) for f in fingers], axis=1
    )  # (T, k, 3)
    return links, pts


def _directions(model, theta_r, press, fingers, rng):
    """Force direction on each finger of a press (k, 3): a pinch pushes the tips apart; a single finger
    is pushed dorsally with a random tangential part (a surface under the pad, friction < 0.5)."""
    links, pts = _tip_points(model, theta_r[None], fingers)
    if len(fingers) == 2:
        d = pts[0, 0] - pts[0, 1]
        d /= np.linalg.norm(d)
        return np.stack([d, -d])
    R = solver.forward_kinematics(model, theta_r)[links[0], :3, :3]
    n = R @ np.array([0.0, 0.0, 1.0])  # into the pad: the link's dorsal axis
    t = R @ np.array([-1.0, 0.0, 0.0])
    d = n + rng.uniform(-0.4, 0.4) * t
    return (d / np.linalg.norm(d))[None]


def pressing_take(
    model,
    presses,
    compliance,
    *,
    rate=500.0,
    duration=None,
    sigma_theta=1e-3,
    sigma_force=5e-3,
    sigma_point=SIGMA_POINT,
    amplitude=0.03,
    seed=0,
):
    """A capture of ``presses`` on ``model`` (root fixed at the world origin).

    compliance: (n,) for the whole take, or a list of (n,) one per press (changing in the air
    between them).  Returns a :class:`PressingTake`; its tracks are one per finger used.
    """
    rng = np.random.default_rng(seed)
    end = max(p.onset + p.duration for p in presses) + 0.3
    T = int(round((duration or end) * rate))
    t = np.arange(T) / rate
    theta_r = _free_motion(model, t, rng, amplitude)
    fingers = tuple(dict.fromkeys(f for p in presses for f in p.fingers))
    C = _compliance_track(model, t, presses, compliance)
    force = np.zeros((T, len(fingers), 3))
    onsets = {f: [] for f in fingers}
    press_frames = []
    for p in presses:
        k0 = int(np.ceil(p.onset * rate - 1e-9))
        s = (t - p.onset) / p.duration
        g = np.where((s > 0) & (s < 1), p.peak * np.sin(np.pi * np.clip(s, 0, 1)), 0.0)
        dirs = _directions(model, theta_r[k0], p, p.fingers, rng)
        for d, f in zip(dirs, p.fingers):
            force[:, fingers.index(f)] += g[:, None] * d
            onsets[f].append(int(np.flatnonzero(g > 0)[0]))
        press_frames.append(int(np.flatnonzero(g > 0)[0]))
    theta, tau, pts, links = _equilibrium(model, theta_r, C, force, fingers)
    on = np.linalg.norm(force, axis=2) > 0  # (T, k)
    noisy_theta = theta + rng.normal(scale=sigma_theta, size=theta.shape)
    tracks = []
    for k, f in enumerate(fingers):
        fk = force[:, k] + rng.normal(scale=sigma_force, size=(T, 3))
        pk = np.where(on[:, k, None], pts[:, k] + rng.normal(scale=sigma_point, size=(T, 3)), np.nan)
        tracks.append(solver.ContactTrack(links[k], pk, fk, name=f))
    return PressingTake(
        times=t,
        theta=noisy_theta,
        tracks=tracks,
        theta_true=theta,
        theta_r=theta_r,
        compliance=C,
        torque=tau,
        onsets=onsets,
        press_frames=press_frames,
        fingers=fingers,
        force=force,
    )


def _compliance_track(model, t, presses, compliance):
    """C (T, n): constant, or one value per press switching halfway through the air between them."""
    if not isinstance(compliance, list | tuple):
        return np.broadcast_to(np.asarray(compliance, float), (len(t), model.n)).copy()
    C = np.empty((len(t), model.n))
    bounds = [-np.inf] + [0.5 * (a.onset + a.duration + b.onset) for a, b in zip(presses, presses[1:])] + [np.inf]
    for c, lo, hi in zip(compliance, bounds, bounds[1:]):
        C[(t >= lo) & (t < hi)] = c
    return C


def _equilibrium(model, theta_r, C, force, fingers, iterations=30):
    """θ = θr + C Σ_k J_k(θ)ᵀ f_k by fixed-point iteration (a contraction: |C J Jᵀ f| ≪ 1)."""
    theta = theta_r.copy()
    for _ in range(iterations):
        links, pts = _tip_points(model, theta, fingers)
        J = solver.point_jacobians(model, theta, links, pts)  # (T, k, 3, n)
        tau = np.einsum("tkin,tki->tn", J, force)
        new = theta_r + C * tau
        step = np.abs(new - theta).max()
        theta = new
        if step < 1e-13:
            break
    links, pts = _tip_points(model, theta, fingers)
    return theta, tau, pts, links


def torque_snr(model, take, sigma_force, start, stop):
    """Per joint (n,): the true torque's range over frames [start, stop) over the torque noise that the
    force noise makes there, σ_τj = sqrt(mean_t Σ_k σf² |J_kj(t)|²) over the frames in contact: the
    issue's "torque signal-to-noise ratio"."""
    links, pts = _tip_points(model, take.theta_true[start:stop], take.fingers)
    J = solver.point_jacobians(model, take.theta_true[start:stop], links, pts)  # (W, k, 3, n)
    on = np.stack([np.all(np.isfinite(tr.points[start:stop]), axis=1) for tr in take.tracks], axis=1)  # (W, k)
    var = sigma_force**2 * np.einsum("wkin,wk->wn", J**2, on.astype(float))
    contact = on.any(axis=1)
    sigma = np.sqrt(var[contact].mean(axis=0)) if contact.any() else np.full(model.n, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.ptp(take.torque[start:stop], axis=0) / sigma


def _torque_noise(model, take, a, b, sigma_force, sigma_point):
    """The true torque noise variance v (W, n) over frames [a, b): σf² |J_j|² from the force and
    σr² |(J_j(r + h e_i) − J_j(r))ᵀ f / h|² summed over i from the contact point (by finite shifts),
    from the generator's truth (not from solver.noise)."""
    T = take.theta_true[a:b]
    links, pts = _tip_points(model, T, take.fingers)
    J = solver.point_jacobians(model, T, links, pts)  # (W, k, 3, n)
    on = np.stack([np.all(np.isfinite(tr.points[a:b]), axis=1) for tr in take.tracks], axis=1).astype(float)
    force = take.force[a:b]  # (W, k, 3) the true force
    v = sigma_force**2 * np.einsum("wkin,wk->wn", J**2, on)
    h = 1e-6
    for i in range(3):
        shifted = pts + h * np.eye(3)[i]
        dJ = (solver.point_jacobians(model, T, links, shifted) - J) / h  # (W, k, 3, n)
        v += sigma_point**2 * np.einsum("wk,wkn->wn", on, np.einsum("wkin,wki->wkn", dJ, force) ** 2)
    return v


def _eiv_relative_sd(X, v, C, sigma_theta):
    """The asymptotic relative sd of C from θ = X [β; C] + e with X's last column a torque measured
    with noise variance v (W,) (Fuller 1987, Thm 1.3.1, with frame weights w = 1 / (σθ² + C² v)):
    var C = 1 / I + Σ w² v σθ² / I², I = 1 / [(Xᵀ W X)⁻¹]_CC.  inf where X is rank deficient."""
    w = 1.0 / (sigma_theta**2 + C**2 * v)
    info = X.T @ (w[:, None] * X)
    if C <= 0 or np.linalg.matrix_rank(info) < X.shape[1]:
        return np.inf
    known = np.linalg.inv(info)[-1, -1]  # 1 / Σ w τ̃²: the bound were τ known
    return np.sqrt(known + known**2 * np.sum(w**2 * v) * sigma_theta**2) / C


def information_bound(model, take, window, onset, degree, sigma_theta, sigma_force, sigma_point):
    """Per joint (n,): the Cramér–Rao bound on the relative standard deviation of C_j from the window
    [a, b) = ``window`` around ``onset``, under the estimator's own model (eq. 1 with θr a polynomial
    of ``degree`` over the window, as compliance.eiv_window_fit assumes) and the generator's noise.

    The functional errors-in-variables model θ_t = Σ_k β_k Q_k(t) + C τ_t + e_t, τ̂_t = τ_t + u_t,
    with e ~ N(0, σθ²) and u ~ N(0, v_t) of known variances and the true τ_t incidental.  Were τ
    known, the information for C would be that of a weighted regression on it, the polynomial's
    coefficients profiled out: I = 1 / [(Xᵀ W X)⁻¹]_CC, X = [Q | τ], W = diag(w_t),
    w_t = 1 / (σθ² + C² v_t).  With τ measured, the maximum-likelihood (weighted Deming) estimate's
    asymptotic variance adds the noise of the regressor against the noise of θ (Fuller 1987,
    Thm 1.3.1, here with frame weights: the score's variance Σ w τ̃² + Σ w² v σθ² over I²):

        var C = 1 / I + Σ_t w_t² v_t σθ² / I².

    No regular consistent estimator of this window model has a smaller spread."""
    a, b = window
    v = _torque_noise(model, take, a, b, sigma_force, sigma_point)
    s = (np.arange(a, b) - onset) / max(b - onset, 1)
    Q = np.vander(s, degree + 1)
    C = take.compliance[onset]
    return np.array(
        [_eiv_relative_sd(np.c_[Q, take.torque[a:b, j]], v[:, j], C[j], sigma_theta) for j in range(model.n)]
    )


def known_reference_bound(model, take, press_frame, sigma_theta, sigma_force, sigma_point):
    """Per joint (n,): the same bound for an oracle that knows θr exactly, over every frame of the
    take, θ_t − θr_t = C τ_t + e_t (X = [τ]): no estimator of any model of θr, with any window, can
    do better, since it knows less.  Frames out of contact carry no information (τ = 0, v = 0);
    with one compliance per press, the frames of the press that starts at ``press_frame`` (to the
    next press's midpoint in the air) are used."""
    C = take.compliance[press_frame]
    same = np.all(take.compliance == C, axis=1)
    a = press_frame - np.argmin(same[press_frame::-1]) + 1 if not same[: press_frame + 1].all() else 0
    b = press_frame + np.argmin(same[press_frame:]) if not same[press_frame:].all() else len(same)
    v = _torque_noise(model, take, a, b, sigma_force, sigma_point)
    return np.array([_eiv_relative_sd(take.torque[a:b, j, None], v[:, j], C[j], sigma_theta) for j in range(model.n)])


def onset_bound(press, rate, sigma_force):
    """The Cramér–Rao bound (frames) on the onset time of ``press``'s force f(t) = F sin(π (t − t₀)/D)
    on [t₀, t₀ + D], sampled at ``rate`` Hz with noise σf along its direction, for an estimator that
    knows the pulse is a sine of unknown t₀, F and D (more than any detector of a general rise
    knows): var t₀ ≥ [(JᵀJ / σf²)⁻¹]_00 with J the derivatives of the samples by central differences."""
    t = np.arange(int(round((press.onset + press.duration + 0.2) * rate))) / rate

    def pulse(t0, F, D):
        x = (t - t0) / D
        return np.where((x > 0) & (x < 1), F * np.sin(np.pi * np.clip(x, 0, 1)), 0.0)

    p = np.array([press.onset, press.peak, press.duration])
    h = np.array([1e-7, 1e-7 * press.peak, 1e-7])
    J = np.stack(
        [(pulse(*(p + h[i] * np.eye(3)[i])) - pulse(*(p - h[i] * np.eye(3)[i]))) / (2 * h[i]) for i in range(3)]
    )
    return float(np.sqrt(np.linalg.inv(J @ J.T / sigma_force**2)[0, 0]) * rate)


# --------------------------------------------------------------------------------------------------
# The validation family (issue 15, item 6)
# --------------------------------------------------------------------------------------------------

INDEX_JOINTS = ("palm.flex", "index_proximal.flex", "index_middle.flex", "index_distal.flex")
PINCH_JOINTS = INDEX_JOINTS + ("thumb_metacarpal.flex", "thumb_proximal.flex", "thumb_distal.flex")


def finger_compliance(model, distal):
    """C (n,) rad/(N·m) with the proportions of a finger (wrist/palm 1/8, MCP and thumb base 3/8, PIP
    5/8 of the distal joint's ``distal``; abduction 1/4), as measured fingers are stiffer proximally."""
    C = np.empty(model.n)
    for i, name in enumerate(model.names):
        C[i] = distal * (
            0.125
            if name.startswith("palm")
            else 0.25
            if name.endswith(".abd")
            else 0.375
            if ("proximal" in name or "metacarpal" in name)
            else 0.625
            if "middle" in name
            else 1.0
        )
    return C


@dataclass
class Trial:
    """One seed of one cell: per joint of ``joints`` the estimate's relative error, flag, 90 % interval
    coverage, the true torque SNR and angle SNR over the fit window, the information bound on the
    relative error's standard deviation (:func:`information_bound`) and the same for an oracle that
    knows θr (:func:`known_reference_bound`); the onset errors (frames)."""

    error: np.ndarray
    flagged: np.ndarray
    covered: np.ndarray
    snr: np.ndarray
    angle_snr: np.ndarray
    onset_error: list
    bound: np.ndarray
    oracle: np.ndarray


def run_trial(model, presses, compliance, joints, *, rate, sigma_force, sigma_theta, seed, method="eiv"):
    """Generate one take, estimate it, and score every press's event on ``joints`` (names)."""
    take = pressing_take(
        model, presses, compliance, rate=rate, sigma_force=sigma_force, sigma_theta=sigma_theta, seed=seed
    )
    traj = solver.estimate_interaction(model, take.times, take.theta, take.tracks, method=method)
    idx = [model.index(j) for j in joints]
    out = []
    for p, first in zip(presses, take.press_frames):
        near = [e for e in traj.events if abs(e.frame - first) <= 0.05 * rate]
        truth = take.compliance[first, idx]
        w = int(round(0.15 * rate))
        snr = torque_snr(model, take, sigma_force, max(first - w, 0), first + w)[idx]
        dtheta = np.ptp(truth * take.torque[first : first + w, idx], axis=0)
        oracle = known_reference_bound(model, take, first, sigma_theta, sigma_force, SIGMA_POINT)[idx]
        onset_err = [
            int(take.onsets[f][sum(1 for q in presses[: presses.index(p)] if f in q.fingers)]) for f in p.fingers
        ]
        if not near:
            nan = np.full(len(idx), np.nan)
            out.append(
                Trial(
                    nan,
                    np.ones(len(idx), bool),
                    np.zeros(len(idx), bool),
                    snr,
                    dtheta / sigma_theta,
                    [None] * len(p.fingers),
                    nan,
                    oracle,
                )
            )
            continue
        e = near[0]
        est = e.estimate[idx]
        out.append(
            Trial(
                error=est / truth - 1,
                flagged=e.flagged[idx],
                covered=(e.interval[idx, 0] <= truth) & (truth <= e.interval[idx, 1]),
                snr=snr,
                angle_snr=dtheta / sigma_theta,
                onset_error=[e.frame - k for k in onset_err],
                bound=information_bound(model, take, e.window, e.frame, DEGREE, sigma_theta, sigma_force, SIGMA_POINT)[
                    idx
                ],
                oracle=oracle,
            )
        )
    return out
