"""Interaction trajectory estimation (notes §3.3, §3.4, §4.3, eq. 1, 2): contact tracks in, C(t) and
θr(t) = θ − C τ out.

Per contact event: onset from the force signal (a threshold from the measured noise, backdated along
the rising edge), then one joint regression over a window around the onset, θ_j = p_j(t) + C_j τ_j
with p_j a low-degree polynomial standing for the smooth reference θr (the notes' fits before and
after contact, done jointly so that the kink of τ at onset separates C from the motion).  Estimates
are checked (§4.3) and invalid joints fall back, flagged.  C(t) is log-linear between events.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kinematics import point_jacobians

__all__ = ["ContactTrack", "ContactEvent", "InteractionTrajectory", "estimate_interaction", "detect_contacts",
           "contact_torques", "window_fit"]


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
            raise ValueError(f"ContactTrack {label}: points have shape {self.points.shape}, expected (T, 3)")
        if self.forces.shape != self.points.shape:
            raise ValueError(f"ContactTrack {label}: forces have shape {self.forces.shape}, points "
                             f"{self.points.shape}; they must match (T, 3)")
        if not np.all(np.isfinite(self.forces)):
            raise ValueError(f"ContactTrack {label}: forces contain NaN or inf (frame "
                             f"{int(np.flatnonzero(~np.all(np.isfinite(self.forces), axis=1))[0])})")


# --------------------------------------------------------------------------------------------------
# Contact events: onset (backdated) and release, per track
# --------------------------------------------------------------------------------------------------

@dataclass
class ContactEvent:
    """One contact of one track, and the compliance estimated from the window right after its onset.

    frame: onset frame (backdated); end: first frame after release; track: index of the track;
    estimate (n,): the window fit's C per joint (NaN where not estimated: joints the contact does not
    load); valid (n,) bool; compliance (n,): the value used (the estimate where valid, else the
    fallback); source (n,) str: "estimate", "neighbour", "prior" or "unloaded"; reason (n,) str: why
    a joint is invalid ("" when valid); stderr (n,), torque_range (n,) of the fit.
    """

    frame: int
    end: int
    track: int
    estimate: np.ndarray
    valid: np.ndarray
    compliance: np.ndarray
    source: np.ndarray
    reason: np.ndarray
    stderr: np.ndarray
    torque_range: np.ndarray

    @property
    def flagged(self):
        """(n,) bool: joints this contact loads whose estimate was not valid (they took a fallback).
        The one home of the "flagged estimate" rule."""
        return (np.asarray(self.source) != "unloaded") & ~np.asarray(self.valid, bool)


def _noise_level(x):
    """Robust standard deviation (MAD · 1.4826) and median of a 1-D signal."""
    med = np.median(x)
    return 1.4826 * np.median(np.abs(x - med)) + 1e-12, med


def detect_contacts(forces, rate, *, k_sigma=6.0, quiet=None, min_gap=0.03, min_duration=0.02):
    """Contact spans [(onset, end), ...] of one track from its force magnitude.

    The noise level is measured on the quiet frames (``quiet`` mask, default: frames in the lowest
    third of the force magnitude); contact is where the magnitude exceeds its median + ``k_sigma`` σ.
    Each onset is backdated by extrapolating the rising edge (a line through the first samples above
    threshold) down to the noise floor; spans shorter than ``min_duration`` are dropped and gaps
    shorter than ``min_gap`` merged.
    """
    mag = np.linalg.norm(forces, axis=1)
    if quiet is None:
        quiet = mag <= np.quantile(mag, 1 / 3)
    sigma, floor = _noise_level(mag[quiet]) if quiet.any() else _noise_level(mag)
    threshold = floor + k_sigma * sigma
    # runs of frames above threshold, joined across gaps of fewer than min_gap · rate frames
    idx = np.flatnonzero(mag > threshold)
    cut = np.flatnonzero(np.diff(idx) > max(1, int(min_gap * rate)))
    spans = [(int(a), int(b) + 1) for a, b in zip(idx[np.r_[0, cut + 1]], idx[np.r_[cut, len(idx) - 1]])] \
        if len(idx) else []
    spans = [s for s in spans if s[1] - s[0] >= min_duration * rate]
    out = []
    for start, end in spans:
        m = min(8, end - start)
        if m >= 3:
            idx = np.arange(start, start + m)
            slope, icpt = np.polyfit(idx, mag[idx], 1)
            t0 = (floor - icpt) / slope if slope > 0 else start
            onset = int(np.clip(np.ceil(t0 - 1e-9), max(start - int(0.05 * rate), 0), start))
        else:
            onset = start
        out.append((onset, end))
    return out, threshold, sigma


# --------------------------------------------------------------------------------------------------
# Joint torques and the window regression
# --------------------------------------------------------------------------------------------------

def _lowpass(x, rate, cutoff):
    from scipy.signal import butter, sosfiltfilt
    if len(x) < 20 or cutoff >= 0.5 * rate:
        return x
    return sosfiltfilt(butter(2, cutoff, fs=rate, output="sos"), x, axis=0)


def contact_torques(model, theta, tracks, spans, root=None, *, rate=500.0, force_cutoff=None):
    """τ(t) = Σ_i J_i(θ, r_i)ᵀ f_i (eq. 2) over the contact spans of each track, zero outside.

    theta (T, n); spans per track [(onset, end), ...].  Inside a span a missing point takes the
    nearest known point of that span (at onset the force is too small to locate the contact).
    Forces are low-pass filtered (``force_cutoff`` Hz) when given.  Returns τ (T, n) and the
    per-track torques (tracks, T, n).
    """
    T = len(theta)
    per = np.zeros((len(tracks), T, model.n))
    for k, (tr, sp) in enumerate(zip(tracks, spans)):
        f = _lowpass(tr.forces, rate, force_cutoff) if force_cutoff else tr.forces
        for a, b in sp:
            pts = tr.points[a:b].copy()
            ok = np.all(np.isfinite(pts), axis=1)
            if not ok.any():
                continue
            idx = np.flatnonzero(ok)
            near = idx[np.clip(np.searchsorted(idx, np.arange(b - a)), 0, len(idx) - 1)]
            pts[~ok] = pts[near[~ok]]
            J = point_jacobians(model, theta[a:b], [tr.link], pts[:, None], None if root is None else root[a:b])
            per[k, a:b] = np.einsum("tin,ti->tn", J[:, 0], f[a:b])
    return per.sum(axis=0), per


def window_fit(theta, tau, onset, pre, post, degree):
    """Per joint, least squares of θ_j(t) = p_j(t) + C_j τ_j(t) over frames [onset − pre, onset + post):
    p_j a polynomial of ``degree`` (the smooth reference θr over the window, eq. 1), C_j the compliance.

    By the Frisch–Waugh–Lovell theorem C_j = ⟨τ̃_j, θ̃_j⟩ / ⟨τ̃_j, τ̃_j⟩ with θ̃, τ̃ the residuals of θ_j,
    τ_j after projecting out the polynomial, so all joints are fitted at once.
    theta, tau (T, n) -> C (n,), its standard error (n,), the torque range over the window (n,).
    """
    a, b = max(onset - pre, 0), min(onset + post, len(theta))
    s = (np.arange(a, b) - onset) / max(post, 1)
    Q, _ = np.linalg.qr(np.vander(s, degree + 1))                # orthonormal basis of the polynomials
    th, ta = theta[a:b], tau[a:b]
    th_r = th - Q @ (Q.T @ th)
    ta_r = ta - Q @ (Q.T @ ta)
    ss = np.einsum("wj,wj->j", ta_r, ta_r)
    with np.errstate(invalid="ignore", divide="ignore"):
        C = np.einsum("wj,wj->j", ta_r, th_r) / ss
        resid = th_r - C * ta_r
        dof = max(len(s) - degree - 2, 1)
        se = np.sqrt(np.einsum("wj,wj->j", resid, resid) / dof / ss)
    C[ss <= 0] = np.nan
    return C, se, np.ptp(ta, axis=0)


# --------------------------------------------------------------------------------------------------
# The interaction trajectory
# --------------------------------------------------------------------------------------------------

TRAJECTORY_FORMAT = "icap.InteractionTrajectory"
TRAJECTORY_VERSION = 1


@dataclass
class InteractionTrajectory:
    """θr(t) and C(t) (§3.5): times (T,), theta_r (T, n), compliance (T, n) rad/(N·m), root (T, 4, 4)
    or None, events (list of :class:`ContactEvent`), torque (T, n) the contact torques used, or None."""

    times: np.ndarray
    theta_r: np.ndarray
    compliance: np.ndarray
    root: np.ndarray = None
    events: list = None
    torque: np.ndarray = None
    issues: list = None

    def __post_init__(self):
        self.times = np.asarray(self.times, float)
        self.theta_r = np.asarray(self.theta_r, float)
        self.compliance = np.asarray(self.compliance, float)
        T = len(self.times)
        if self.theta_r.ndim != 2 or len(self.theta_r) != T:
            raise ValueError(f"InteractionTrajectory: theta_r has shape {self.theta_r.shape}, expected ({T}, n)")
        if self.compliance.shape != self.theta_r.shape:
            raise ValueError(f"InteractionTrajectory: compliance has shape {self.compliance.shape}, theta_r "
                             f"{self.theta_r.shape}; they must match")
        if self.root is not None:
            self.root = np.asarray(self.root, float)
            if self.root.shape != (T, 4, 4):
                raise ValueError(f"InteractionTrajectory: root has shape {self.root.shape}, expected ({T}, 4, 4)")
        self.events = list(self.events or [])
        self.issues = list(self.issues or [])

    def save(self, path):
        """Write a versioned .npz (no pickled objects)."""
        ev = self.events
        n = self.theta_r.shape[1]
        arrays = dict(
            format=np.array(TRAJECTORY_FORMAT), version=np.array(TRAJECTORY_VERSION),
            times=self.times, theta_r=self.theta_r, compliance=self.compliance,
            has_root=np.array(self.root is not None),
            root=self.root if self.root is not None else np.zeros((0, 4, 4)),
            torque=self.torque if self.torque is not None else np.zeros((0, n)),
            ev_int=np.array([[e.frame, e.end, e.track] for e in ev], dtype=np.int64).reshape(-1, 3),
            ev_float=np.array([[e.estimate, e.compliance, e.stderr, e.torque_range] for e in ev]).reshape(-1, 4, n),
            ev_valid=np.array([e.valid for e in ev], dtype=bool).reshape(-1, n),
            ev_source=np.array([e.source for e in ev], dtype="U16").reshape(-1, n),
            ev_reason=np.array([e.reason for e in ev], dtype="U64").reshape(-1, n),
            issues=np.array(self.issues, dtype=str),
        )
        with open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    @classmethod
    def load(cls, path):
        """Read a file written by :meth:`save`; ValueError naming the file when it is another version,
        another kind of file, or damaged."""
        try:
            with np.load(path, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
        except Exception as e:                      # zipfile, OSError, ValueError on damaged files
            raise ValueError(f"{path}: not a readable interaction trajectory ({type(e).__name__}: {e})") from None
        if str(d.get("format", "")) != TRAJECTORY_FORMAT:
            raise ValueError(f"{path}: not an icap interaction trajectory (format {str(d.get('format', ''))!r})")
        if int(d["version"]) != TRAJECTORY_VERSION:
            raise ValueError(f"{path}: interaction trajectory version {int(d['version'])} is not supported "
                             f"(this icap reads version {TRAJECTORY_VERSION})")
        missing = {"times", "theta_r", "compliance", "ev_int"} - d.keys()
        if missing:
            raise ValueError(f"{path}: missing field(s) {', '.join(sorted(missing))}")
        events = [ContactEvent(int(i[0]), int(i[1]), int(i[2]), f[0], v, f[1], s, r, f[2], f[3])
                  for i, f, v, s, r in zip(d["ev_int"], d["ev_float"], d["ev_valid"], d["ev_source"], d["ev_reason"])]
        try:
            return cls(times=d["times"], theta_r=d["theta_r"], compliance=d["compliance"],
                       root=d["root"] if bool(d["has_root"]) else None, events=events,
                       torque=d["torque"] if len(d["torque"]) else None,
                       issues=[str(x) for x in d.get("issues", [])])
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None


def _interpolate_log(times, event_times, values, default):
    """C(t) for one joint: log-linear between events, constant beyond the first and last."""
    if len(event_times) == 0:
        return np.full(len(times), default)
    order = np.argsort(event_times)
    return np.exp(np.interp(times, np.asarray(event_times)[order], np.log(np.asarray(values)[order])))


def estimate_interaction(model, times, theta, tracks, root=None, *, pre=0.15, post=0.15, degree=3,
                         k_sigma=6.0, force_cutoff=None, prior=None, c_max=50.0, min_torque=2e-3,
                         max_rel_se=0.25):
    """The interaction trajectory of a capture (§3.3, §3.4): compliance C per contact event from the
    window right after onset, C(t) between events, θr = θ − C τ (eq. 1).

    times (T,), theta (T, n) joint angles, tracks [:class:`ContactTrack`], root (T, 4, 4) or None.
    pre, post (s): the window before and after each onset; degree: of the polynomial standing for θr
    in the window.  The defaults (150 ms each side, cubic) are what the noise demands: over the first
    40 ms the force is only 0.05–0.2 N and the torque's kink at onset is too small against 0.001 rad
    of angle noise (errors of 25–50 %, measured on the synthetic stroke); compliance changes slowly,
    so the longer window costs little; k_sigma: onset threshold in noise σ; force_cutoff (Hz): low-pass on the forces
    before they enter τ (None: raw); prior (n,): C where no event gives a valid value (default 1
    rad/(N·m)); a joint's estimate is invalid when C <= 0 or C > c_max, its torque varies less than
    min_torque (N·m) over the window (straight finger, singular posture) or its relative standard
    error exceeds max_rel_se.  Invalid joints take the nearest valid event's value or the prior and
    are flagged in the events.
    """
    times = np.asarray(times, float)
    theta = np.asarray(theta, float)
    T, n = theta.shape
    if len(times) != T:
        raise ValueError(f"estimate_interaction: {len(times)} times for {T} frames of theta")
    for k, tr in enumerate(tracks):
        if len(tr.forces) != T:
            raise ValueError(f"estimate_interaction: track {k} ({tr.name or tr.link}) has {len(tr.forces)} "
                             f"frames, theta has {T}")
        model.index(tr.link)
    rate = 1.0 / np.median(np.diff(times)) if T > 1 else 1.0
    prior = np.full(n, 1.0) if prior is None else np.broadcast_to(np.asarray(prior, float), (n,))
    spans, issues = [], []
    for k, tr in enumerate(tracks):
        located = np.all(np.isfinite(tr.points), axis=1)
        quiet = ~located if (~located).sum() >= 20 else None
        sp, threshold, _ = detect_contacts(tr.forces, rate, k_sigma=k_sigma, quiet=quiet)
        spans.append(sp)
        if not sp:
            issues.append(f"track {k} ({tr.name or model.names[tr.link]}): no contact detected (the force never "
                          f"exceeds {threshold:.3g} N, {k_sigma:g} σ above its noise): no compliance estimated")
        elif not located[np.concatenate([np.arange(a, b) for a, b in sp])].any():
            issues.append(f"track {k} ({tr.name or model.names[tr.link]}): contact detected but its point is "
                          f"never known: no compliance estimated")
    tau, _ = contact_torques(model, theta, tracks, spans, root, rate=rate, force_cutoff=force_cutoff)
    w_pre, w_post = int(round(pre * rate)), int(round(post * rate))
    events = []
    for k, (tr, sp) in enumerate(zip(tracks, spans)):
        loaded = model.ancestors[tr.link]
        for a, b in sp:
            C, se, trange = window_fit(theta, tau, a, w_pre, min(w_post, b - a), degree)
            reason = np.full(n, "", dtype="U64")
            reason[~loaded] = "not loaded by this contact"
            bad_torque = loaded & (trange < min_torque)
            reason[bad_torque] = f"too little torque ({min_torque:g} N·m)"
            bad_value = loaded & ~bad_torque & ~((C > 0) & (C < c_max))
            reason[bad_value] = "implausible value"
            bad_fit = loaded & ~bad_torque & ~bad_value & ~(se <= max_rel_se * np.abs(C))
            reason[bad_fit] = "poor fit"
            valid = loaded & (reason == "")
            events.append(ContactEvent(frame=a, end=b, track=k, estimate=np.where(loaded, C, np.nan), valid=valid,
                                       compliance=np.where(valid, C, np.nan),
                                       source=np.where(valid, "estimate", np.where(loaded, "", "unloaded")).astype("U16"),
                                       reason=reason, stderr=se, torque_range=trange))
    events.sort(key=lambda e: e.frame)
    # fallbacks: the nearest event (in frames) with a valid value for that joint, else the prior
    if events:
        frames = np.array([e.frame for e in events])
        valid = np.array([e.valid for e in events])                                   # (E, n)
        value = np.array([e.compliance for e in events])
        apart = np.where(valid.T[:, None, :], np.abs(frames[:, None] - frames[None, :])[None], np.inf)  # (n, E, E)
        nearest = np.argmin(apart, axis=2)                                          # (n, E): first of the nearest
        has = valid.any(axis=0)
    for k, e in enumerate(events):
        for j in np.flatnonzero((e.source == "")):
            if has[j]:
                e.compliance[j], e.source[j] = value[nearest[j, k], j], "neighbour"
            else:
                e.compliance[j], e.source[j] = prior[j], "prior"
        e.compliance = np.where(e.source == "unloaded", np.nan, e.compliance)
    compliance = np.empty((T, n))
    for j in range(n):
        ev = [e for e in events if e.valid[j]]
        compliance[:, j] = _interpolate_log(times, [times[e.frame] for e in ev], [e.estimate[j] for e in ev], prior[j])
    theta_r = theta - compliance * tau
    return InteractionTrajectory(times=times, theta_r=theta_r, compliance=compliance,
                                 root=None if root is None else np.broadcast_to(root, (T, 4, 4)).copy(),
                                 events=events, torque=tau, issues=issues)
