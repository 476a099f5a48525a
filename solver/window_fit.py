"""Stage 3 of the estimation (notes §3.3, eq. 1): C per joint from one window around a contact onset.

Per joint θ_j(t) = p_j(t) + C_j τ_j(t) + noise over frames [onset − pre, onset + post), p_j a
polynomial standing for the smooth reference θr (the notes' low-degree fits before and after
contact, done jointly, so that the kink of τ at onset separates C from the motion).  Three fits of
one signature ``fit(theta, tau, variance, onset, pre, post, degree, angle_noise) -> WindowFit``:

* :func:`eiv_window_fit` (the default): the method-of-moments correction of the normal equations
  (Fuller 1987), its frames weighted by their residual's variance; unbiased with the τ noise alone
  (the angle noise sets its weights, so its whiteness costs precision, never bias);
* :func:`ml_window_fit`: maximum likelihood of the errors-in-variables model with the measured noise
  of both θ and τ (weighted Deming): more precise where τ's noise dominates, if the angle noise is
  white of the measured σθ;
* :func:`ols_window_fit`: ordinary least squares, attenuated by the noise in τ (for comparison).

theta, tau, variance: (T, n) the whole take's angles, contact torques and the torques' noise
variance per frame; angle_noise σθ (n,) rad.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.stats import t as student_t

from .onset import centred_mean

__all__ = ["WindowFit", "window_fit", "eiv_window_fit", "ml_window_fit", "ols_window_fit", "FITS"]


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


def eiv_window_fit(theta, tau, variance, onset, pre, post, degree, angle_noise=None):
    """Errors-in-variables fit of θ_j = p_j + C_j τ_j over [onset − pre, onset + post) when the
    regressor τ carries noise of known variance v_t (T, n) (measured, solver.noise): the corrected
    normal equation of :func:`_moments`, weighted.

    With the angle noise σθ (n,) the frames are weighted by w_t = 1 / (σθ² + C₀² v_t), the inverse
    variance of the residual θ − p − C τ̂ at a first, unweighted estimate C₀: the frames before the
    onset (v = 0) then fix the polynomial, and the noisy ones at the peak of a long lever count for
    what they hold.  The weights enter only the efficiency, never the consistency (the correction is
    exact for any weights that do not depend on the noise): an angle noise that is not white, or of
    another σθ than measured, costs precision, not bias, which is why this is the default and not the
    likelihood of :func:`ml_window_fit`, which relies on both.  On the validation family the
    weighting brings the wrist's spread from 4× the information bound to 1.6× (σf = 10 mN, σθ =
    0.5 mrad, 1 kHz) and is no worse on the shipped sample (+0.3 / +1.3 / −1.1 / +0.3 % at wrist / MCP /
    PIP / DIP, unweighted +0.9 / +1.6 / −1.0 / +0.2 %).  Without ``angle_noise`` every frame weighs
    the same (the estimator of before).  Chosen over Deming / total least squares, which need the
    θ-to-τ noise ratio to be constant over the window (the τ noise is not: it is zero before onset and
    grows with the lever), and over instrumental variables, which need an instrument (a second force
    measurement) a capture does not have.  Joints are solved all at once (each joint's equation is
    its own, eq. 1 with C diagonal; shared joints get the torque of every track through τ).

    theta, tau, variance (T, n), angle_noise (n,) rad or None -> :class:`WindowFit`.
    """
    win = _window(theta, tau, variance, onset, pre, post, degree, angle_noise)
    C, se = _moments(win, None)
    if angle_noise is not None:
        c0 = np.where(np.isfinite(C), np.abs(C), 0.0)
        w = 1.0 / (win.s2 + c0**2 * win.v)
        C, se = _moments(win, w / w.max(axis=0))
    return summarize_fit(C, se, tau, variance, win.a, win.b, max(win.b - win.a - degree - 2, 1), "eiv")


def _moments(win, w):
    """The method-of-moments estimate of C (Fuller, *Measurement Error Models*, 1987, §1.2) with frame
    weights w (W, n), or None for equal ones -> C, stderr (n,).

    With M the w-weighted projection off the polynomial (τ̃ = M τ̂, θ̃ = M θ) and h_t its leverages,
    E⟨τ̃, τ̃⟩_w = ⟨M τ, M τ⟩_w + m with m_j = Σ_t w_t (1 − h_t) v_tj (the noise the projection
    leaves), so

        C_j = ⟨τ̃_j, θ̃_j⟩_w / (⟨τ̃_j, τ̃_j⟩_w − m_j)

    is consistent (less its second-order bias: with δD the noise of the denominator D and A that of
    the numerator, E[Ĉ] − C ≈ C E[A δD] / D², estimated by 2 Σ w_t² τ̃_t² (1 − h_t) v_t / D² and
    divided out), where ordinary least squares (:func:`window_fit`) shrinks C by the signal's share
    of ⟨τ̃, τ̃⟩.  Angle noise sits in θ̃ and needs no correction.

    The standard error is the sandwich of the estimating equation Σ_t g_t = 0,
    g_t = w_t (τ̃_t r_t + C (1 − h_t) v_t) with r_t = θ̃_t − C τ̃_t, each term scaled by 1/(1 − ℓ_t)
    with ℓ_t the frame's leverage (HC3, MacKinnon & White 1985: the kink's information sits in few
    frames): var C = Σ g_t² / D².  A θr the cubic does not follow leaves a smooth residual no
    residual-based error sees (its part along τ̃ is absorbed into C): on the validation family
    (benchmarks/estimation_family.py) the intervals cover 85–90 % pooled, less at the wrist."""
    Q, v = win.Q, win.v
    if w is None:  # every frame the same: Q is orthonormal, its projection plain
        w, h = np.ones_like(v), np.einsum("wp,wp->w", Q, Q)[:, None]
        th, ta = (y - Q @ (Q.T @ y) for y in (win.theta, win.tau))
    else:
        h = ((Q @ np.linalg.inv(_gram(Q, w))) * Q).sum(axis=-1).T * w  # leverages Q_t G⁻¹ Q_tᵀ w_t
        th, ta = _weighted_residual(Q, np.broadcast_to(w, (2, *w.shape)), np.stack([win.theta, win.tau]))
    m = np.einsum("wn,wn->n", w * (1 - h), v)
    wtt = np.einsum("wn,wn->n", w * ta, ta)
    denom = wtt - m
    with np.errstate(invalid="ignore", divide="ignore"):
        C = np.einsum("wn,wn->n", w * ta, th) / denom
        C = C * (1 - 2 * np.einsum("wn,wn->n", (w * ta) ** 2, (1 - h) * v) / denom**2)
        lev = h + w * ta * ta / wtt
        g = w * (ta * (th - C * ta) + C * (1 - h) * v) / (1 - np.minimum(lev, 0.9))
        se = np.sqrt(np.einsum("wn,wn->n", g, g)) / denom
    bad = ~(denom > 0)
    C[bad], se[bad] = np.nan, np.nan
    return C, se


@functools.lru_cache(maxsize=64)
def _t95(dof):
    """Student t's 95 % point at ``dof`` degrees of freedom (a window's dof repeats over its events)."""
    return float(student_t.ppf(0.95, dof))


def summarize_fit(C, se, tau, variance, a, b, dof, method):
    """A :class:`WindowFit` from a fit's C and stderr (n,) over frames [a, b): the 90 % interval (Student t,
    ``dof``), the torque range, its noise σ_τ and SNR."""
    half = _t95(dof) * se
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


def ols_window_fit(theta, tau, variance, onset, pre, post, degree, angle_noise=None):
    """:func:`window_fit` as a :class:`WindowFit` (its interval from the OLS standard error;
    ``angle_noise`` is not used)."""
    C, se, _ = window_fit(theta, tau, onset, pre, post, degree)
    a, b = max(onset - pre, 0), min(onset + post, len(theta))
    return summarize_fit(C, se, tau, variance, a, b, max(b - a - degree - 2, 1), "ols")


@dataclass
class _Window:
    """The data of one window for :func:`ml_window_fit`: θ, τ̂ and the τ noise variance v (W, n) over
    frames [a, b), the orthonormal polynomial basis Q (W, p) and σθ² (n,)."""

    theta: np.ndarray
    tau: np.ndarray
    v: np.ndarray
    Q: np.ndarray
    s2: np.ndarray
    a: int
    b: int


@dataclass
class _Profile:
    """The weighted residuals at trial values C (K, n): the profile objective S (K, n), residuals r
    and weights w (K, W, n)."""

    S: np.ndarray
    r: np.ndarray
    w: np.ndarray


def _window(theta, tau, variance, onset, pre, post, degree, angle_noise):
    a, b = max(onset - pre, 0), min(onset + post, len(theta))
    s = (np.arange(a, b) - onset) / max(post, 1)
    Q, _ = np.linalg.qr(np.vander(s, degree + 1))
    n = theta.shape[1]
    s2 = np.ones(n) if angle_noise is None else np.maximum(np.asarray(angle_noise, float) ** 2, 1e-12)  # (1 µrad)²
    return _Window(theta[a:b], tau[a:b], variance[a:b], Q, s2, a, b)


def _gram(Q, w):
    """The weighted Gram matrices Qᵀ diag(w) Q (..., n, p, p) of the basis Q (W, p), w (..., W, n)."""
    W, p = Q.shape
    QQ = (Q[:, :, None] * Q[:, None, :]).reshape(W, p * p)
    return np.moveaxis(np.tensordot(QQ.T, w, axes=(1, -2)), 0, -1).reshape(*w.shape[:-2], w.shape[-1], p, p)


def _weighted_residual(Q, w, y):
    """y (K, W, n) less its w-weighted least-squares fit by the polynomial basis Q (W, p), per k, n."""
    b = np.swapaxes(Q.T @ (w * y), -1, -2)  # (K, n, p)
    beta = np.linalg.solve(_gram(Q, w), b[..., None])[..., 0]
    return y - Q @ np.swapaxes(beta, -1, -2)


def _profile(win, C):
    """S_j(C) = Σ_t w_t r_t², w_t = 1 / (σθ² + C² v_t), r = θ − C τ̂ − p with p the w-weighted
    least-squares polynomial (the θr of eq. 1 profiled out).  C (K, n) -> :class:`_Profile`."""
    w = 1.0 / (win.s2 + C[:, None, :] ** 2 * win.v[None])
    r = _weighted_residual(win.Q, w, win.theta[None] - C[:, None, :] * win.tau[None])
    return _Profile(np.einsum("kwn,kwn->kn", w, r * r), r, w)


def _minimize_profile(win, start, scale, grid=41, iterations=40):
    """argmin_C S_j(C) per joint (n,): the best of a grid over start ± 2·scale, then golden-section
    search between its neighbours (S is smooth and, away from C = 0, unimodal there)."""
    n = len(start)
    C = start[None] + scale[None] * np.linspace(-2.0, 2.0, grid)[:, None]
    k = np.argmin(_profile(win, C).S, axis=0)
    lo, hi = C[np.maximum(k - 1, 0), np.arange(n)], C[np.minimum(k + 1, grid - 1), np.arange(n)]
    g = (np.sqrt(5.0) - 1.0) / 2.0
    for _ in range(iterations):
        x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
        S = _profile(win, np.stack([x1, x2])).S
        left = S[0] < S[1]
        hi, lo = np.where(left, x2, hi), np.where(left, lo, x1)
    return 0.5 * (lo + hi)


def _ml_stderr(win, C):
    """The sandwich standard error (n,) of the ML estimate: per frame the score
    g_t = −½ ∂S_t/∂C = w_t r_t τ̃_t + C v_t w_t² r_t² (τ̃: τ̂ less its w-weighted polynomial), each
    scaled by 1/(1 − h_t) (HC3, as in :func:`eiv_window_fit`); var C = Σ g_t² / (½ S'')² with S''
    by a central difference."""
    at = _profile(win, C[None])
    r, w = at.r[0], at.w[0]
    tt = _weighted_residual(win.Q, w[None], win.tau[None])[0]
    g = w * r * tt + C * win.v * (w * r) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        lev = np.einsum("wp,wp->w", win.Q, win.Q)[:, None] + tt * tt * w / np.einsum("wn,wn->n", tt * tt, w)
        g = g / (1 - np.minimum(lev, 0.9))
        h = 1e-4 * np.maximum(np.abs(C), 1e-3)
        S = _profile(win, np.stack([C - h, C, C + h])).S
        half_curvature = (S[0] - 2 * S[1] + S[2]) / (2 * h**2)
        return np.sqrt(np.einsum("wn,wn->n", g, g)) / half_curvature


def ml_window_fit(theta, tau, variance, onset, pre, post, degree, angle_noise):
    """Maximum likelihood of C_j in the functional errors-in-variables model of the window,

        θ_t = p(t) + C τ_t + e_t,   τ̂_t = τ_t + u_t,   e ~ N(0, σθ²),  u ~ N(0, v_t),

    with the true τ_t incidental and σθ (``angle_noise``, measured: solver.noise) and v_t (the τ
    noise variance, measured) known: the profile likelihood is minus half of

        S(C) = Σ_t (θ_t − p(t) − C τ̂_t)² / (σθ² + C² v_t)

    over the polynomial p and C (Deming regression, Fuller 1987 §1.3, with a noise ratio that varies
    over the window: v_t is 0 before onset and grows with the lever).  Its score is unbiased (E[r τ̂] =
    −C v, E[r²] = σθ² + C² v) and it weights each frame by its own noise: on the validation family's
    soft finger the error's RMS is 0.8–1.2× the information bound (the weighted moments of
    :func:`eiv_window_fit`, its start here unweighted, 0.9–1.2×; tests/test_estimation_family.py),
    and less at a wrist whose τ noise dominates.  But it relies on the angle noise being white with the
    measured σθ (weights and score): with angle noise smoothed over 9 frames it comes out 25 % too
    soft where the moments stay unbiased (tests/test_window_fit.py), and angles from a temporally
    smoothed IK are not white, which is why it is not the default; on the shipped sample (IK angles)
    its estimates are +1.0 / +1.6 / +0.9 / +2.7 % off at wrist / MCP / PIP / DIP against the weighted
    moments' +0.3 / +1.3 / −1.1 / +0.3 %.  The standard error is the sandwich
    of the score (:func:`_ml_stderr`), the 90 % interval Student t.  The search starts from the moments'
    estimate (from OLS where the moments' corrected denominator is not positive: more τ noise than
    signal, where this fit still has an answer).  theta, tau, variance (T, n),
    angle_noise (n,) -> :class:`WindowFit`."""
    start = eiv_window_fit(theta, tau, variance, onset, pre, post, degree)
    ols, ols_se, _ = window_fit(theta, tau, onset, pre, post, degree)
    win = _window(theta, tau, variance, onset, pre, post, degree, angle_noise)
    ok = np.isfinite(ols)  # some torque in the window (the moments may still fail: noise > signal)
    moments = np.isfinite(start.C)
    c0 = np.where(moments, start.C, np.where(ok, ols, 0.0))
    se0 = np.where(moments, start.stderr, ols_se)
    scale = np.maximum(np.abs(c0), np.where(np.isfinite(se0), 3 * se0, 0.0))
    C = _minimize_profile(win, c0, np.maximum(scale, 1e-3))
    se = _ml_stderr(win, C)
    C[~ok], se[~ok] = np.nan, np.nan
    return summarize_fit(C, se, tau, variance, win.a, win.b, max(win.b - win.a - degree - 2, 1), "ml")


FITS = {"ml": ml_window_fit, "eiv": eiv_window_fit, "ols": ols_window_fit}
