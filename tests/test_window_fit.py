"""The window fits of solver.window_fit on a window whose truth is known in closed form: θ = a cubic +
C τ with τ a hockey stick (zero, then rising at onset), white angle noise σθ and τ noise whose variance
grows with τ (as a sensor's through the lever) — independent of the hand and of the generators."""

import numpy as np
import pytest

from solver.noise import angle_noise
from solver.window_fit import FITS, eiv_window_fit, ml_window_fit, ols_window_fit, window_fit

W, ONSET, C_TRUE = 300, 150, 2.0


def _window(rng, sigma_theta=1e-3, tau_noise=0.0, slope=2e-5, smoothing=1):
    """One window; ``smoothing`` k > 1 makes the angle noise a k-frame moving sum of white noise (as
    from a temporally smoothed IK), still of sd σθ, whose second differences understate it."""
    t = np.arange(W)
    tau = np.clip(t - ONSET, 0, None) * slope  # N·m, 3 mN·m at the end for the default slope
    theta_r = 0.3 + 1e-3 * (t / W) - 2e-3 * (t / W) ** 2 + 1e-3 * (t / W) ** 3
    variance = np.where(t >= ONSET, (tau_noise * (0.2 + tau / tau.max())) ** 2, 0.0)
    white = rng.normal(scale=sigma_theta / np.sqrt(smoothing), size=W + smoothing - 1)
    theta = theta_r + C_TRUE * tau + np.convolve(white, np.ones(smoothing), mode="valid")
    tau_hat = tau + rng.normal(size=W) * np.sqrt(variance)
    col = lambda x: x[:, None]  # noqa: E731  (one joint)
    return col(theta), col(tau_hat), col(variance), np.array([sigma_theta])


@pytest.mark.parametrize("name", sorted(FITS))
def test_every_fit_is_exact_on_noise_free_data(name):
    theta, tau, var, _ = _window(np.random.default_rng(0), sigma_theta=0.0)
    fit = FITS[name](theta, tau, var, ONSET, ONSET, W - ONSET, 3, np.array([1e-6]))
    np.testing.assert_allclose(fit.C, [C_TRUE], rtol=1e-7)


def test_without_torque_noise_ml_and_eiv_are_least_squares():
    """v = 0: the weights are uniform and the correction is zero, so both are the OLS slope."""
    theta, tau, var, s = _window(np.random.default_rng(1))
    ols, _, _ = window_fit(theta, tau, ONSET, ONSET, W - ONSET, 3)
    for fit in (ml_window_fit, eiv_window_fit):
        np.testing.assert_allclose(fit(theta, tau, var, ONSET, ONSET, W - ONSET, 3, s).C, ols, rtol=1e-6)


@pytest.fixture(scope="module")
def noisy_draws():
    """400 draws with τ noise comparable to the signal's own spread in the window (OLS halves C)."""
    rng = np.random.default_rng(2)
    out = {name: [] for name in ("ml", "eiv", "unweighted", "ols", "ml_se")}
    for _ in range(400):
        theta, tau, var, s = _window(rng, sigma_theta=5e-4, tau_noise=2e-4)
        ml = ml_window_fit(theta, tau, var, ONSET, ONSET, W - ONSET, 3, s)
        out["ml"].append(ml.C[0])
        out["ml_se"].append(ml.stderr[0])
        out["eiv"].append(eiv_window_fit(theta, tau, var, ONSET, ONSET, W - ONSET, 3, s).C[0])
        out["unweighted"].append(eiv_window_fit(theta, tau, var, ONSET, ONSET, W - ONSET, 3).C[0])
        out["ols"].append(ols_window_fit(theta, tau, var, ONSET, ONSET, W - ONSET, 3).C[0])
    return {k: np.array(v) for k, v in out.items()}


def test_maximum_likelihood_is_unbiased_where_least_squares_is_attenuated(noisy_draws):
    ml, ols = noisy_draws["ml"], noisy_draws["ols"]
    assert abs(ml.mean() - C_TRUE) < 3 * ml.std() / np.sqrt(len(ml)), (ml.mean(), ml.std())
    assert ols.mean() < C_TRUE - 5 * ols.std() / np.sqrt(len(ols)), ols.mean()


def test_maximum_likelihood_standard_error_matches_its_spread(noisy_draws):
    spread, se = noisy_draws["ml"].std(), np.median(noisy_draws["ml_se"])
    assert 0.8 < se / spread < 1.25, (se, spread)
    mad = {k: np.median(np.abs(noisy_draws[k] - C_TRUE)) for k in ("ml", "eiv")}
    assert mad["ml"] <= mad["eiv"], mad  # no less precise than the moments


def test_weighted_moments_stay_unbiased_where_the_angle_noise_is_not_white():
    """Angle noise smoothed over 9 frames (sd 1 mrad; its second differences say 0.26 mrad), σθ measured
    from the window as the estimation does: the likelihood, which trusts that σθ and the whiteness,
    comes out biased; the weighted method of moments, whose weights only set its efficiency, does not."""
    rng = np.random.default_rng(5)
    est = {"ml": [], "eiv": []}
    for _ in range(300):
        theta, tau, var, _ = _window(rng, sigma_theta=1e-3, tau_noise=2e-4, slope=6e-5, smoothing=9)
        s = angle_noise(theta)
        est["ml"].append(ml_window_fit(theta, tau, var, ONSET, ONSET, W - ONSET, 3, s).C[0])
        est["eiv"].append(eiv_window_fit(theta, tau, var, ONSET, ONSET, W - ONSET, 3, s).C[0])
    se = {k: np.std(v) / np.sqrt(len(v)) for k, v in est.items()}
    off = {k: np.mean(v) - C_TRUE for k, v in est.items()}
    assert abs(off["eiv"]) < 3 * se["eiv"], (off, se)
    assert off["ml"] > 5 * se["ml"], (off, se)


def test_weighting_is_more_precise_where_the_torque_noise_dominates(noisy_draws):
    """The same draws with every frame weighing the same: the weights (inverse residual variance at a
    first estimate) gain precision where τ's noise dominates the residual (measured: 17 % less median
    error)."""
    mad = {k: np.median(np.abs(noisy_draws[k] - C_TRUE)) for k in ("eiv", "unweighted")}
    assert mad["eiv"] <= 0.9 * mad["unweighted"], mad
