"""Stage 3 of the estimation (notes §3.3, eq. 1): C per joint from one window around a contact onset.

Per joint θ_j(t) = p_j(t) + C_j τ_j(t) + noise over frames [onset − pre, onset + post), p_j a
polynomial standing for the smooth reference θr (the notes' low-degree fits before and after
contact, done jointly, so that the kink of τ at onset separates C from the motion).  Three fits of
one signature ``fit(theta, tau, variance, onset, pre, post, degree, angle_noise) -> WindowFit``:

* :func:`eiv_window_fit` (the default): the method-of-moments correction of the normal equations
  (Fuller 1987); it needs only the τ noise, and none of the angle noise's whiteness;
* :func:`ml_window_fit`: maximum likelihood of the errors-in-variables model with the measured noise
  of both θ and τ (weighted Deming): more precise where τ's noise dominates, if the angle noise is
  white of the measured σθ;
* :func:`ols_window_fit`: ordinary least squares, attenuated by the noise in τ (for comparison).

theta, tau, variance: (T, n) the whole take's angles, contact torques and the torques' noise
variance per frame; angle_noise σθ (n,) rad.
"""

from __future__ import annotations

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

    theta, tau, variance (T, n) -> :class:`WindowFit` (``angle_noise`` is not used).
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
    s2 = np.maximum(np.asarray(angle_noise, float) ** 2, 1e-12)  # (1 µrad)²: a noise-free θ stays finite
    return _Window(theta[a:b], tau[a:b], variance[a:b], Q, s2, a, b)


def _weighted_residual(Q, w, y):
    """y (K, W, n) less its w-weighted least-squares fit by the polynomial basis Q (W, p), per k, n."""
    G = np.einsum("wp,kwn,wq->knpq", Q, w, Q)
    beta = np.linalg.solve(G, np.einsum("wp,kwn,kwn->knp", Q, w, y)[..., None])[..., 0]
    return y - np.einsum("wp,knp->kwn", Q, beta)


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
    −C v, E[r²] = σθ² + C² v) and it weights each frame by its own noise, so it reaches the
    precision the method of moments (:func:`eiv_window_fit`, its start here) loses to a noisy τ: on
    the validation family's soft finger the error's RMS is 1.0–1.2× the information bound where the
    method of moments spends 1.1–1.5× (tests/test_estimation_family.py).  It relies on the angle
    noise being white with the measured σθ (weights and score); angles from a temporally smoothed IK
    are not, which is why it is not the default: on the shipped sample (IK angles) its estimates
    are +1.0 / +1.6 / +0.9 / +2.7 % off at wrist / MCP / PIP / DIP against the method of moments'
    +0.9 / +1.6 / −1.0 / +0.2 %.  The standard error is the sandwich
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
