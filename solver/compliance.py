"""Interaction trajectory estimation (notes §3.3, §3.4, §4.3, eq. 1, 2): contact tracks in, C(t) and
θr(t) = θ − C τ out.

Per contact event: onset from the force signal at a stated false-alarm rate, backdated along the
rising edge (solver.onset), the noise of force, point and angles measured from the capture itself
(solver.noise), then one joint regression over a window around the onset, θ_j = p_j(t) + C_j τ_j
with p_j a low-degree polynomial standing for the smooth reference θr (the notes' fits before and
after contact, done jointly so that the kink of τ at onset separates C from the motion), corrected
for the noise in τ (errors in variables) and given a standard error and a 90 % interval.  Estimates
are checked (§4.3) and invalid joints fall back, flagged.  C(t) is log-linear between events.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.stats import t as student_t

from .errors import IcapError, warn_issues
from .kinematics import HandModel, Pose
from .noise import TrackNoise, angle_noise, point_noise, torque_noise_variance
from .onset import ContactSpan, away_from, centred_mean, detect_contacts
from .trajectory import ContactEvent, InteractionTrajectory, NoiseLevels

__all__ = [
    "ContactTrack",
    "ContactEvent",
    "InteractionTrajectory",
    "estimate_interaction",
    "track_contacts",
    "contact_torques",
    "window_fit",
    "eiv_window_fit",
    "ValidityRule",
    "event_groups",
    "compliance_curve",
]


@dataclass
class ContactTrack:
    """A measured contact on link ``link``: ``forces`` (T, 3) the force ON the hand in world coordinates
    every frame (sensor noise included; never zeroed), ``points`` (T, 3) its world point of
    application, NaN where unknown (no contact, or too little force to locate it)."""

    link: int
    points: np.ndarray
    forces: np.ndarray
    name: str = ""

    def __post_init__(self):
        self.link = int(self.link)
        self.points = np.asarray(self.points, dtype=float)
        self.forces = np.asarray(self.forces, dtype=float)
        label = self.name or f"track on link {self.link}"
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise IcapError(f"ContactTrack {label}: points have shape {self.points.shape}, expected (T, 3)")
        if self.forces.shape != self.points.shape:
            raise IcapError(
                f"ContactTrack {label}: forces have shape {self.forces.shape}, points "
                f"{self.points.shape}; they must match (T, 3)"
            )
        if not np.all(np.isfinite(self.forces)):
            raise IcapError(
                f"ContactTrack {label}: forces contain NaN or inf (frame "
                f"{int(np.flatnonzero(~np.all(np.isfinite(self.forces), axis=1))[0])})"
            )


# --------------------------------------------------------------------------------------------------
# Stage 1: each track's contacts and noise
# --------------------------------------------------------------------------------------------------


@dataclass
class TrackContacts:
    """What stage 1 finds on one track: spans [ContactSpan], noise (TrackNoise or None), threshold
    (the detector's d² threshold)."""

    spans: list
    noise: TrackNoise
    threshold: float


def track_contacts(track, rate, *, false_alarms_per_hour=1.0):
    """Contact spans and noise of one track (solver.onset, solver.noise): the force's noise first
    from the frames where the point is unknown (or the force's lowest third), then from the frames
    away from every span found; the point's from its second differences during contact."""
    located = np.all(np.isfinite(track.points), axis=1)
    quiet = ~located if (~located).sum() >= 20 else None
    spans, threshold, cov, offset, quiet = detect_contacts(
        track.forces, rate, quiet, false_alarms_per_hour=false_alarms_per_hour
    )
    if cov is None:
        return TrackContacts(spans, None, threshold)
    contact = ~away_from(spans, len(located), 0)
    point_cov, point_frames = point_noise(track.points, contact)
    return TrackContacts(spans, TrackNoise(cov, offset, point_cov, int(quiet.sum()), point_frames), threshold)


# --------------------------------------------------------------------------------------------------
# Stage 2: joint torques (eq. 2) and their noise
# --------------------------------------------------------------------------------------------------


def _nearest_known(points):
    """points (W, 3) with NaN rows filled by the nearest (in frames) located row; None if none is."""
    ok = np.all(np.isfinite(points), axis=1)
    if not ok.any():
        return None
    idx = np.flatnonzero(ok)
    frames = np.arange(len(points))
    after = np.clip(np.searchsorted(idx, frames), 0, len(idx) - 1)
    before = np.clip(after - 1, 0, len(idx) - 1)
    pick = np.where(np.abs(idx[before] - frames) <= np.abs(idx[after] - frames), idx[before], idx[after])
    return points[pick]


@dataclass
class ContactTorques:
    """τ (T, n) = Σ_k τ_k the contact torques (eq. 2), per_track (K, T, n), variance (T, n) of their
    noise (solver.noise.torque_noise_variance summed over the tracks in contact; 0 out of contact)."""

    tau: np.ndarray
    per_track: np.ndarray
    variance: np.ndarray


def contact_torques(model, theta, tracks, spans, root=None, *, noise=None, rate=500.0, force_cutoff=None):
    """τ(t) = Σ_i J_i(θ, r_i)ᵀ f_i (eq. 2) over the contact spans of each track, zero outside.

    theta (T, n); spans per track [(onset, end) or ContactSpan, ...]; noise per track [TrackNoise or
    None]: the variance of τ's noise from it (solver.noise.torque_noise_variance; none for None).
    Inside a span a missing point takes the nearest known point of
    that span (at onset the force is too small to locate the contact).  Forces are low-pass filtered
    (``force_cutoff`` Hz) when given, and have the track's quiet offset (its noise's ``force_offset``)
    taken out.  root (4, 4) or (T, 4, 4).  Returns :class:`ContactTorques`.
    """
    T = len(theta)
    root = None if root is None else np.broadcast_to(np.asarray(root, float), (T, 4, 4))
    per = np.zeros((len(tracks), T, model.n))
    var = np.zeros((T, model.n))
    for k, (tr, sp) in enumerate(zip(tracks, spans)):
        f = _lowpass(tr.forces, rate, force_cutoff) if force_cutoff else tr.forces
        tn = noise[k] if noise is not None else None
        if tn is not None:
            f = f - tn.force_offset  # a sensor not zeroed: its quiet reading is not a force on the hand
        for s in sp:
            a, b = (s.onset, s.end) if isinstance(s, ContactSpan) else s
            pts = _nearest_known(tr.points[a:b])
            if pts is None:
                continue
            r = None if root is None else root[a:b]
            pose = Pose(model, theta[a:b], r)
            J = pose.jacobians([tr.link], pts[:, None])[:, 0]  # (W, 3, n)
            per[k, a:b] = np.einsum("win,wi->wn", J, f[a:b])
            if tn is not None:
                loaded = model.ancestors[tr.link]  # only these joints' torques carry this track's noise
                var[a:b] += torque_noise_variance(J, pose.axes * loaded, f[a:b], tn)
    return ContactTorques(per.sum(axis=0), per, var)


def _lowpass(x, rate, cutoff):
    from scipy.signal import butter, sosfiltfilt

    if len(x) < 20 or cutoff >= 0.5 * rate:
        return x
    return sosfiltfilt(butter(2, cutoff, fs=rate, output="sos"), x, axis=0)


# --------------------------------------------------------------------------------------------------
# Stage 3: the window fits
# --------------------------------------------------------------------------------------------------


@dataclass
class WindowFit:
    """One window's fit, per joint (n,): C, stderr, interval (n, 2) at 90 %, torque_range (N·m, of the
    measured τ), torque_noise σ_τ (N·m), torque_span (range of the smoothed τ, N·m), snr (torque_span
    / σ_τ); window (a, b); method."""

    C: np.ndarray
    stderr: np.ndarray
    interval: np.ndarray
    torque_range: np.ndarray
    torque_noise: np.ndarray
    torque_span: np.ndarray
    snr: np.ndarray
    window: tuple
    method: str

    def angle_snr(self, angle_noise):
        """(n,): the deflection the fit explains, |C| · torque_span (rad, eq. 1), over the angle
        noise σθ (n,) rad: how far the compliant motion stands out of the capture's angle noise."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.abs(self.C) * self.torque_span / angle_noise


def _projected(theta, tau, a, b, onset, post, degree):
    """The window's θ and τ with the polynomial of ``degree`` projected out (θ̃, τ̃ (W, n)) and the
    leverages q_t = |Q_t|² (W,) of the orthonormal polynomial basis Q."""
    s = (np.arange(a, b) - onset) / max(post, 1)
    Q, _ = np.linalg.qr(np.vander(s, degree + 1))
    th, ta = theta[a:b], tau[a:b]
    return th - Q @ (Q.T @ th), ta - Q @ (Q.T @ ta), np.einsum("wi,wi->w", Q, Q)


def window_fit(theta, tau, onset, pre, post, degree):
    """Ordinary least squares (the estimator before issue 15, kept for comparison): per joint,
    θ_j(t) = p_j(t) + C_j τ_j(t) over frames [onset − pre, onset + post), p_j a polynomial of ``degree``
    (the smooth θr over the window, eq. 1).  By Frisch–Waugh–Lovell C_j = ⟨τ̃_j, θ̃_j⟩ / ⟨τ̃_j, τ̃_j⟩
    with θ̃, τ̃ the residuals after projecting out the polynomial.  Biased towards zero by
    |τ̃|² / (|τ̃|² + noise) when τ is noisy.  theta, tau (T, n) -> C (n,), stderr (n,), torque range (n,).
    """
    a, b = max(onset - pre, 0), min(onset + post, len(theta))
    th, ta, _ = _projected(theta, tau, a, b, onset, post, degree)
    ss = np.einsum("wj,wj->j", ta, ta)
    with np.errstate(invalid="ignore", divide="ignore"):
        C = np.einsum("wj,wj->j", ta, th) / ss
        resid = th - C * ta
        se = np.sqrt(np.einsum("wj,wj->j", resid, resid) / max(b - a - degree - 2, 1) / ss)
    C[ss <= 0] = np.nan
    return C, se, np.ptp(tau[a:b], axis=0)


def eiv_window_fit(theta, tau, variance, onset, pre, post, degree):
    """Errors-in-variables fit of θ_j = p_j + C_j τ_j over [onset − pre, onset + post) when the
    regressor τ carries noise of known variance v_t (T, n) (measured, solver.noise).

    The corrected normal equation (method of moments; Fuller, *Measurement Error Models*, 1987,
    §1.2): E⟨τ̃̂, τ̃̂⟩ = ⟨τ̃, τ̃⟩ + m with m_j = Σ_t (1 − q_t) v_tj (the noise the polynomial projection
    leaves, q_t its leverages), so

        C_j = ⟨τ̃̂_j, θ̃_j⟩ / (⟨τ̃̂_j, τ̃̂_j⟩ − m_j)

    is consistent (less its second-order bias: with δD the noise of the denominator D and A that of
    the numerator, E[Ĉ] − C ≈ C E[A δD] / D² = C (2Σ τ̃² w + 2Σ w²) / D², estimated by 2 Σ τ̃̂² w / D²
    and divided out, w_t = (1 − q_t) v_t), where ordinary least squares (:func:`window_fit`) shrinks C
    by the signal's share of ⟨τ̃̂, τ̃̂⟩.  Chosen over Deming / total least squares, which need the
    θ-to-τ noise ratio to be constant over the window (the τ noise is not: it is zero before onset and
    grows with the lever), and over instrumental variables, which need an instrument (a second force
    measurement) a capture does not have.  Angle noise sits in θ̃ and needs no correction.

    The standard error is the sandwich of the estimating equation Σ_t g_t = 0,
    g_t = τ̃̂_t r_t + C (1 − q_t) v_t with r_t = θ̃_t − C τ̃̂_t, each term scaled by 1/(1 − h_t) with h_t
    the frame's leverage (HC3, MacKinnon & White 1985: the kink's information sits in few frames):
    var C = Σ g_t² / (⟨τ̃̂, τ̃̂⟩ − m)²; the 90 % interval is C ± t₀.₉₅ · stderr.  A θr the cubic does
    not follow leaves a smooth residual no residual-based error sees (its part along τ̃ is absorbed
    into C): on the validation family (benchmarks/estimation_family.py) the intervals cover 87 % pooled,
    83 % at the wrist.  Joints are solved all at once (each joint's equation is its own, eq. 1 with C
    diagonal; shared joints get the torque of every track through τ).

    theta, tau, variance (T, n) -> :class:`WindowFit`.
    """
    a, b = max(onset - pre, 0), min(onset + post, len(theta))
    th, ta, q = _projected(theta, tau, a, b, onset, post, degree)
    w = (1 - q)[:, None] * variance[a:b]
    denom = np.einsum("wj,wj->j", ta, ta) - w.sum(axis=0)
    dof = max(b - a - degree - 2, 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        C = np.einsum("wj,wj->j", ta, th) / denom
        C = C * (1 - 2 * np.einsum("wj,wj->j", ta * ta, w) / denom**2)  # the ratio's second-order bias
        lev = q[:, None] + ta * ta / np.einsum("wj,wj->j", ta, ta)  # leverage of each frame
        g = (ta * (th - C * ta) + C * w) / (1 - np.minimum(lev, 0.9))
        se = np.sqrt(np.einsum("wj,wj->j", g, g)) / denom
    C[denom <= 0] = np.nan
    se[denom <= 0] = np.nan
    return summarize_fit(C, se, tau, variance, a, b, dof, "eiv")


def summarize_fit(C, se, tau, variance, a, b, dof, method):
    """A :class:`WindowFit` from a fit's C and stderr (n,) over frames [a, b): the 90 % interval (Student t,
    ``dof``), the torque range, its noise σ_τ and SNR."""
    half = student_t.ppf(0.95, dof) * se
    contact = variance[a:b].sum(axis=1) > 0
    sigma = np.sqrt(variance[a:b][contact].mean(axis=0)) if contact.any() else np.zeros(tau.shape[1])
    smooth = centred_mean(tau[a:b], max(3, ((b - a) // 15) | 1))  # ~20 ms at 500 Hz, 300 ms window
    span = np.ptp(smooth, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        snr = span / sigma
    return WindowFit(
        C=C,
        stderr=se,
        interval=np.stack([C - half, C + half], axis=1),
        torque_range=np.ptp(tau[a:b], axis=0),
        torque_noise=sigma,
        torque_span=span,
        snr=snr,
        window=(a, b),
        method=method,
    )


def ols_window_fit(theta, tau, variance, onset, pre, post, degree):
    """:func:`window_fit` as a :class:`WindowFit` (its interval from the OLS standard error)."""
    C, se, _ = window_fit(theta, tau, onset, pre, post, degree)
    a, b = max(onset - pre, 0), min(onset + post, len(theta))
    return summarize_fit(C, se, tau, variance, a, b, max(b - a - degree - 2, 1), "ols")


FITS = {"eiv": eiv_window_fit, "ols": ols_window_fit}


# --------------------------------------------------------------------------------------------------
# Stage 4: events, their validity (§4.3) and fallbacks
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ValidityRule:
    """When an estimate is valid (§4.3): its torque stands out of the force noise (snr >= min_snr and
    range >= min_torque N·m) and the deflection it explains out of the angle noise (angle snr >=
    min_angle_snr, :meth:`WindowFit.angle_snr`), its value is plausible (0 < C < c_max rad/(N·m)) and
    its 90 % interval is within ±max_interval of it.  (The two noise rules are §4.3's first cause:
    "motion capture noise can sometimes hide small joint motions"; on the validation family a joint
    with angle snr below 10 had a median error above 10 % in most cells.)"""

    min_snr: float = 5.0
    min_angle_snr: float = 10.0
    min_torque: float = 0.0
    c_max: float = 50.0
    max_interval: float = 0.25

    def reasons(self, fit, loaded, angle_noise):
        """(n,) str: why each joint's estimate is invalid ("" when valid); angle_noise σθ (n,) rad."""
        n = len(fit.C)
        reason = np.full(n, "", dtype="U64")
        reason[~loaded] = "not loaded by this contact"
        angle_snr = fit.angle_snr(angle_noise)
        with np.errstate(invalid="ignore"):
            weak = loaded & ~((fit.snr >= self.min_snr) & (fit.torque_range >= self.min_torque))
            odd = loaded & ~weak & ~((fit.C > 0) & (fit.C < self.c_max))
            still = loaded & ~weak & ~odd & ~(angle_snr >= self.min_angle_snr)
            half = 0.5 * (fit.interval[:, 1] - fit.interval[:, 0]) / np.abs(fit.C)
            wide = loaded & ~weak & ~odd & ~still & ~(half <= self.max_interval)
        for j in np.flatnonzero(weak):
            reason[j] = f"too little torque for this noise (SNR {fit.snr[j]:.1f} < {self.min_snr:g})"
        reason[odd] = "implausible value"
        for j in np.flatnonzero(still):
            reason[j] = f"too little motion for the angle noise (SNR {angle_snr[j]:.1f} < {self.min_angle_snr:g})"
        for j in np.flatnonzero(wide):
            reason[j] = f"uncertain (90 % interval ±{100 * half[j]:.0f} %)"
        return reason


def event_groups(spans, w_post):
    """Spans of all tracks grouped into events: tracks whose onsets fall within ``w_post`` frames of a
    group's first onset are fitted together.  spans: per track [ContactSpan] -> [(onset, end, window
    end, tracks), ...] sorted by onset; window end = max over members of min(onset + w_post, end)."""
    flat = sorted((s.onset, s.end, k) for k, sp in enumerate(spans) for s in sp)
    groups = []
    for onset, end, k in flat:
        if groups and onset - groups[-1][0] < w_post:
            g = groups[-1]
            groups[-1] = (g[0], max(g[1], end), max(g[2], min(onset + w_post, end)), g[3] + (k,))
        else:
            groups.append((onset, end, min(onset + w_post, end), (k,)))
    return groups


def _event(model, tracks, group, fit, rule, angle_noise):
    onset, end, _, members = group
    loaded = np.any([model.ancestors[tracks[k].link] for k in members], axis=0)
    reason = rule.reasons(fit, loaded, angle_noise)
    valid = loaded & (reason == "")
    return ContactEvent(
        frame=onset,
        end=end,
        track=members[0],
        tracks=tuple(dict.fromkeys(members)),
        estimate=np.where(loaded, fit.C, np.nan),
        valid=valid,
        compliance=np.where(valid, fit.C, np.nan),
        source=np.where(valid, "estimate", np.where(loaded, "", "unloaded")).astype("U16"),
        reason=reason,
        stderr=fit.stderr,
        torque_range=fit.torque_range,
        interval=fit.interval,
        torque_noise=fit.torque_noise,
        snr=fit.snr,
        angle_snr=fit.angle_snr(angle_noise),
        window=fit.window,
        method=fit.method,
    )


def fit_events(model, theta, tracks, spans, torques, window, degree, fit, rule, angle_noise):
    """Stage 3 and 4 for every event (:func:`event_groups`): the window fit ``fit`` over
    (pre, post) = ``window`` frames around the event's onset, its validity by ``rule`` given the
    angle noise σθ (n,) -> [:class:`ContactEvent`] in onset order."""
    pre, post = window
    events = []
    for group in event_groups(spans, post):
        onset, _, stop, _ = group
        result = fit(theta, torques.tau, torques.variance, onset, pre, stop - onset, degree)
        events.append(_event(model, tracks, group, result, rule, angle_noise))
    return events


def apply_fallbacks(events, prior):
    """Invalid loaded joints take the nearest event's (in frames) valid value for that joint, else
    the prior (source "neighbour" / "prior"); unloaded joints' compliance is NaN.  In place on the
    events this stage made."""
    if not events:
        return
    frames = np.array([e.frame for e in events])
    valid = np.array([e.valid for e in events])  # (E, n)
    value = np.array([e.compliance for e in events])
    apart = np.where(valid.T[:, None, :], np.abs(frames[:, None] - frames[None, :])[None], np.inf)  # (n, E, E)
    nearest = np.argmin(apart, axis=2)
    has = valid.any(axis=0)
    for k, e in enumerate(events):
        for j in np.flatnonzero(e.source == ""):
            if has[j]:
                e.compliance[j], e.source[j] = value[nearest[j, k], j], "neighbour"
            else:
                e.compliance[j], e.source[j] = prior[j], "prior"
        e.compliance = np.where(e.source == "unloaded", np.nan, e.compliance)


def compliance_curve(times, events, prior):
    """C(t) (T, n): per joint log-linear between its valid estimates, constant beyond the first and
    last, the prior where no event gives one (compliance changes slowly, §3.3)."""
    C = np.empty((len(times), len(prior)))
    for j in range(len(prior)):
        ev = [e for e in events if e.valid[j]]
        if not ev:
            C[:, j] = prior[j]
            continue
        t = np.array([times[e.frame] for e in ev])
        order = np.argsort(t)
        C[:, j] = np.exp(np.interp(times, t[order], np.log([e.estimate[j] for e in ev])[order]))
    return C


# --------------------------------------------------------------------------------------------------
# The whole estimate
# --------------------------------------------------------------------------------------------------


def _check(model, times, theta, tracks):
    times, theta = np.asarray(times, float), np.asarray(theta, float)
    T = len(theta)
    if len(times) != T:
        raise IcapError(f"estimate_interaction: {len(times)} times for {T} frames of theta")
    for k, tr in enumerate(tracks):
        if len(tr.forces) != T:
            raise IcapError(
                f"estimate_interaction: track {k} ({tr.name or tr.link}) has {len(tr.forces)} frames, theta has {T}"
            )
        model.index(tr.link)
    return times, theta, (1.0 / np.median(np.diff(times)) if T > 1 else 1.0)


def _track_issues(model, tracks, found, false_alarms_per_hour):
    issues = []
    for k, (tr, tc) in enumerate(zip(tracks, found)):
        label = f"track {k} ({tr.name or model.names[tr.link]})"
        if tc.noise is None:
            issues.append(f"{label}: too few quiet frames to measure the force noise: no contact detected")
        elif not tc.spans:
            issues.append(
                f"{label}: no contact detected (the force never stands out of its noise at "
                f"{false_alarms_per_hour:g} false alarm per hour): no compliance estimated"
            )
        elif not any(np.isfinite(tr.points[s.onset : s.end]).all(axis=1).any() for s in tc.spans):
            issues.append(f"{label}: contact detected but its point is never known: no compliance estimated")
        if tc.noise is not None and np.any(np.abs(tc.noise.force_offset) > 3 * tc.noise.force_sigma):
            off = tc.noise.force_offset * 1e3
            issues.append(
                f"{label}: the sensor reads ({off[0]:.1f}, {off[1]:.1f}, {off[2]:.1f}) mN without "
                f"contact (not zeroed); that offset is taken out of the forces for the estimate"
            )
    return issues


def estimate_interaction(
    model: HandModel,
    times: ArrayLike,
    theta: ArrayLike,
    tracks: Sequence[ContactTrack],
    root: ArrayLike | None = None,
    *,
    pre: float = 0.15,
    post: float = 0.15,
    degree: int = 3,
    method: str | Callable = "eiv",
    false_alarms_per_hour: float = 1.0,
    force_cutoff: float | None = None,
    prior: ArrayLike | None = None,
    rule: ValidityRule = ValidityRule(),
) -> InteractionTrajectory:
    """The interaction trajectory of a capture (§3.3, §3.4): compliance C per contact event from the
    window around its onset, C(t) between events, θr = θ − C τ (eq. 1).

    times (T,), theta (T, n) joint angles, tracks [:class:`ContactTrack`], root (T, 4, 4) or None.
    Stages: (1) each track's contact spans and noise (:func:`track_contacts`: onsets at a stated
    false-alarm rate, backdated; solver.noise); (2) τ = Σ Jᵀf and its noise variance
    (:func:`contact_torques`, from the force and point noise); (3) per event (tracks whose onsets
    fall in one window fitted together, :func:`event_groups`) the window fit, ``method`` "eiv"
    (:func:`eiv_window_fit`, unbiased under noisy τ), "ols" (:func:`ols_window_fit`) or a function
    of the same signature; (4) validity by ``rule`` (:class:`ValidityRule`) and fallbacks
    (:func:`apply_fallbacks`); (5) C(t) (:func:`compliance_curve`) and θr.
    pre, post (s): the window before and after each onset; degree: of the polynomial standing for θr
    in the window (150 ms each side and cubic: over the first 40 ms the force is only 0.05–0.2 N, too
    little against the noise); prior (n,): C where no event gives a valid value (default 1 rad/(N·m)).
    """
    times, theta, rate = _check(model, times, theta, tracks)
    T, n = theta.shape
    prior = np.full(n, 1.0) if prior is None else np.broadcast_to(np.asarray(prior, float), (n,)).copy()
    found = [track_contacts(tr, rate, false_alarms_per_hour=false_alarms_per_hour) for tr in tracks]
    spans = [tc.spans for tc in found]
    torques = contact_torques(
        model,
        theta,
        tracks,
        spans,
        root,
        noise=[tc.noise for tc in found],
        rate=rate,
        force_cutoff=force_cutoff,
    )
    window = (int(round(pre * rate)), int(round(post * rate)))
    fit = FITS[method] if isinstance(method, str) else method
    noise = NoiseLevels(angle=angle_noise(theta), tracks=[tc.noise for tc in found])
    events = fit_events(model, theta, tracks, spans, torques, window, degree, fit, rule, noise.angle)
    apply_fallbacks(events, prior)
    compliance = compliance_curve(times, events, prior)
    issues = warn_issues(_track_issues(model, tracks, found, false_alarms_per_hour))
    return InteractionTrajectory(
        times=times,
        theta_r=theta - compliance * torques.tau,
        compliance=compliance,
        root=None if root is None else np.broadcast_to(root, (T, 4, 4)).copy(),
        events=events,
        torque=torques.tau,
        issues=issues,
        noise=noise,
    )
