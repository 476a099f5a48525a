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

from .capture import lowpass
from .errors import IcapError, warn_issues
from .kinematics import HandModel, Pose
from .noise import TrackNoise, angle_noise, point_noise, torque_noise_variance
from .onset import ContactSpan, away_from, detect_contacts
from .trajectory import ContactEvent, InteractionTrajectory, NoiseLevels
from .window_fit import FITS, eiv_window_fit, ml_window_fit, window_fit

__all__ = [
    "ContactTrack",
    "ContactEvent",
    "InteractionTrajectory",
    "estimate_interaction",
    "track_contacts",
    "contact_torques",
    "window_fit",
    "eiv_window_fit",
    "ml_window_fit",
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
        f = lowpass(tr.forces, rate, force_cutoff) if force_cutoff else tr.forces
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


# --------------------------------------------------------------------------------------------------
# Stage 3: the window fits are in solver.window_fit
# --------------------------------------------------------------------------------------------------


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
        result = fit(theta, torques.tau, torques.variance, onset, pre, stop - onset, degree, angle_noise)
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
    (:func:`eiv_window_fit`, unbiased under noisy τ), "ml" (:func:`ml_window_fit`, maximum likelihood
    with the angle noise too), "ols" (:func:`ols_window_fit`) or a function of their signature
    (solver.window_fit); (4) validity by ``rule`` (:class:`ValidityRule`) and fallbacks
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
