"""Contact onset and release from a track's force (notes §3.3: "the exact moment of contact is easy to
determine from the change in joint torque"; τ = Jᵀf changes exactly when f does, so the force,
which carries no kinematic noise, is what is tested).

Detection: the force less its quiet offset, averaged over a short centred window (``smooth`` s),
is tested against its own noise by the squared Mahalanobis distance

    d²_t = (f̄_t − b)ᵀ Σ̄⁻¹ (f̄_t − b)          ~ χ²(3) on noise alone

with Σ̄ the covariance of the averaged force measured on the quiet frames (so a sensor that filters
its own noise is handled).  The threshold is the χ²(3) quantile exceeded with probability
α = r / (3600 · rate) per frame: by the union bound over frames the expected number of false
exceedances, and so of false events, is at most ``false_alarms_per_hour`` = r per hour of noise.

Timing: each detected span's onset is backdated along the rising edge by fitting a "hockey stick"
to the force along the contact's direction, s_t = a·max(0, t − t₀), over the noise before the
crossing and the rise up to 30 % of the span's peak (at most ``reach`` after the crossing; a rise
sin-shaped or linear is within 1.5 % of a line there); t₀ (searched on a quarter-frame grid,
the LS fit for each) is where the force leaves zero, and the onset frame is the first frame after
it.  The release is found the same way on the time-reversed fall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from .noise import force_noise

__all__ = ["ContactSpan", "alarm_threshold", "detect_contacts", "centred_mean", "away_from"]


@dataclass(frozen=True)
class ContactSpan:
    """One contact of one track: frames [onset, end) (onset: first frame with force; end: first frame
    after release), crossing: first frame the detector fired, t_onset / t_release (frames, sub-frame)."""

    onset: int
    end: int
    crossing: int
    t_onset: float
    t_release: float


def alarm_threshold(rate, false_alarms_per_hour=1.0, dof=3):
    """The χ²(dof) quantile for d² that noise alone exceeds with probability r / (3600 · rate) a frame."""
    return float(chi2.isf(false_alarms_per_hour / (3600.0 * rate), dof))


def centred_mean(x, k):
    """Centred moving average of x (T, ...) over k frames (k odd; edges averaged over what exists)."""
    if k <= 1:
        return np.asarray(x, float)
    c = np.cumsum(np.concatenate([np.zeros((1,) + x.shape[1:]), x]), axis=0)
    T, h = len(x), k // 2
    lo, hi = np.clip(np.arange(T) - h, 0, T), np.clip(np.arange(T) + h + 1, 0, T)
    shape = (-1,) + (1,) * (x.ndim - 1)
    return (c[hi] - c[lo]) / (hi - lo).reshape(shape)


def true_runs(mask):
    """[(start, stop), ...] of the True runs of a bool mask."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _join(runs, min_gap, min_len):
    out = []
    for a, b in runs:
        if out and a - out[-1][1] < min_gap:
            out[-1] = (out[-1][0], b)
        else:
            out.append((a, b))
    return [(int(a), int(b)) for a, b in out if b - a >= min_len]


def _statistic(forces, quiet, k):
    """d²_t (T,) of the k-frame average of the offset-free force against its quiet covariance, the
    offset (3,), the raw covariance (3, 3); None when there are too few quiet frames."""
    cov, offset = force_noise(forces, quiet)
    if cov is None:
        return None, None, None
    avg = centred_mean(forces - offset, k)
    cov_avg, _ = force_noise(avg, quiet)
    inv = np.linalg.pinv(cov_avg + 1e-30 * np.eye(3))
    T, h = len(forces), k // 2
    count = np.minimum(np.arange(T) + h + 1, T) - np.maximum(np.arange(T) - h, 0)  # samples averaged
    return np.einsum("ti,ij,tj->t", avg, inv, avg) * count / k, offset, cov  # edges: fewer samples


def _edge_time(s, crossing, lo, peak_at, reach, ahead):
    """t₀ (sub-frame) where the rise of s (T,) leaves zero: hockey-stick fit over [lo, hi) (see the
    module docstring); None when the edge is not resolved."""
    top = s[crossing : peak_at + 1].max() if peak_at >= crossing else s[crossing]
    above = np.flatnonzero(s[crossing : peak_at + 1] >= 0.3 * top)
    hi = crossing + (int(above[0]) if len(above) else 0) + 1
    hi = max(min(hi, crossing + reach), crossing + 3)
    t = np.arange(lo, min(hi, len(s)), dtype=float)
    y = s[lo : lo + len(t)]
    if len(t) < 6:
        return None
    cand = np.arange(lo, crossing + ahead + 1, 0.25)  # the averaged statistic fires up to `ahead` early
    x = np.clip(t[None, :] - cand[:, None], 0, None)  # (K, W)
    slope = np.einsum("kw,w->k", x, y) / (np.einsum("kw,kw->k", x, x) + 1e-300)
    rss = ((y[None] - slope[:, None] * x) ** 2).sum(axis=1)
    rss[slope <= 0] = np.inf  # the force must rise after t₀
    best = int(np.argmin(rss))
    return float(cand[best]) if np.isfinite(rss[best]) else None


def _span_times(s, run, prev_end, next_start, back, reach, ahead):
    """(t_onset, t_release) of a detected run (a, b) of s (T,), searched back at most ``back`` frames
    (and never into the previous / next span)."""
    a, b = run
    peak = a + int(np.argmax(s[a:b]))
    lo = max(prev_end, a - back, 0)
    t_on = _edge_time(s, a, lo, peak, reach, ahead)
    r = s[::-1]
    T = len(s)
    ra, rpeak = T - b, T - 1 - peak
    rlo = max(T - next_start, ra - back, 0)
    t_off = _edge_time(r, ra, rlo, rpeak, reach, ahead)
    t_on = float(a - 1) if t_on is None else t_on  # unresolved edge: the detector's own run
    t_off = float(b) if t_off is None else T - 1 - t_off
    return t_on, t_off


def away_from(spans, T, guard):
    """(T,) bool: frames at least ``guard`` frames from every span."""
    quiet = np.ones(T, bool)
    for sp in spans:
        quiet[max(sp.onset - guard, 0) : sp.end + guard] = False
    return quiet


def detect_contacts(
    forces,
    rate,
    quiet=None,
    *,
    false_alarms_per_hour=1.0,
    smooth=0.02,
    min_gap=0.03,
    min_duration=0.02,
    max_backdate=0.1,
    reach=0.05,
    guard=0.05,
):
    """Contact spans of one track from its force (T, 3) N at ``rate`` Hz, in two passes: the noise
    first from ``quiet`` (T,) bool, frames known to be without contact (default: the lowest third of
    the force magnitude), then again from the frames at least ``guard`` s from every span found.

    Runs above the threshold closer than ``min_gap`` s are joined, shorter than ``min_duration`` s
    dropped; onsets are backdated at most ``max_backdate`` s, fitting the rise up to 30 % of the peak
    or ``reach`` s after the crossing, whichever comes first.
    Returns ([:class:`ContactSpan`], threshold (d²), force covariance (3, 3) or None, offset (3,) or
    None, the quiet mask (T,) the noise was finally measured on).
    """
    forces = np.asarray(forces, float)
    if quiet is None:
        mag = np.linalg.norm(forces, axis=1)  # not about the median: contact may be most of the take
        quiet = mag <= np.quantile(mag, 1 / 3)
    options = dict(
        false_alarms_per_hour=false_alarms_per_hour,
        smooth=smooth,
        min_gap=min_gap,
        min_duration=min_duration,
        max_backdate=max_backdate,
        reach=reach,
    )
    found = _detect(forces, rate, quiet, **options)
    away = away_from(found[0], len(forces), int(round(guard * rate)))
    if away.sum() >= 20:
        return _detect(forces, rate, away, **options) + (away,)
    return found + (quiet,)


def _detect(forces, rate, quiet, *, false_alarms_per_hour, smooth, min_gap, min_duration, max_backdate, reach):
    """One pass of :func:`detect_contacts` with the noise from the frames ``quiet``."""
    k = max(1, int(round(smooth * rate)) | 1)
    d2, offset, cov = _statistic(forces, quiet, k)
    threshold = alarm_threshold(rate, false_alarms_per_hour)
    if d2 is None:
        return [], threshold, None, None
    runs = _join(true_runs(d2 > threshold), max(1, int(min_gap * rate)), max(1, int(min_duration * rate)))
    f = forces - offset
    spans, back = [], max(3, int(max_backdate * rate))
    for i, (a, b) in enumerate(runs):
        u = f[a:b].sum(axis=0)
        s = f @ (u / (np.linalg.norm(u) + 1e-300))
        prev_end = runs[i - 1][1] if i else 0
        next_start = runs[i + 1][0] if i + 1 < len(runs) else len(f)
        t_on, t_off = _span_times(s, (a, b), prev_end, next_start, back, max(3, int(reach * rate)), k // 2)
        lowest = max(prev_end, spans[-1].end if spans else 0)  # never into the span before
        onset = int(np.clip(np.floor(t_on) + 1, lowest, max(lowest, a + k // 2)))
        end = int(np.clip(np.ceil(t_off), b - k // 2, next_start))
        spans.append(ContactSpan(onset=onset, end=end, crossing=int(a), t_onset=t_on, t_release=t_off))
    return spans, threshold, cov, offset
