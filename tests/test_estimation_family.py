"""Compliance estimation on captures it was not tuned on (issue 15): the pressing family of
tests/support/pressing.py (force prescribed, posture from eq. 1 and 2 by fixed point, Gaussian noise
on θ, f and the contact point), over compliance, force, noise and rate; one finger, a pinch, and two
events with the compliance changed in the air between them."""

import numpy as np
import pytest

import solver
from solver.window_fit import eiv_window_fit

from support.pressing import INDEX_JOINTS, PINCH_JOINTS, Press, finger_compliance, pressing_take, run_trial

SEEDS = range(20)


def _trials(hand, presses, C, joints, **kw):
    return [t for s in SEEDS for t in run_trial(hand, presses, C, joints, seed=s, **kw)]


def _stack(trials, field):
    return np.array([getattr(t, field) for t in trials], float)


@pytest.fixture(scope="module")
def soft(hand):
    """The issue's failing case: a soft finger (C = 3 / 5 / 8 at MCP / PIP / DIP), peaks 0.4 N,
    σf = 5 mN, σθ = 1 mrad, 500 Hz; both estimators on the same captures."""
    C = finger_compliance(hand, 8.0)
    kw = dict(rate=500.0, sigma_force=5e-3, sigma_theta=1e-3)
    methods = {"ml": "ml", "eiv": "eiv", "ols": "ols", "unweighted": _unweighted_moments}
    return {k: _trials(hand, [Press(0.35, 0.5, 0.4)], C, INDEX_JOINTS, method=m, **kw) for k, m in methods.items()}


def _unweighted_moments(theta, tau, variance, onset, pre, post, degree, angle_noise):
    """The method of moments with every frame weighing the same (the estimator before the weights)."""
    return eiv_window_fit(theta, tau, variance, onset, pre, post, degree)


@pytest.mark.parametrize("method", ["ml", "eiv"])
def test_errors_in_variables_removes_the_attenuation_bias(soft, method):
    eiv, ols = _stack(soft[method], "error"), _stack(soft["ols"], "error")
    report = dict(zip(INDEX_JOINTS, zip(eiv.mean(0).round(3), ols.mean(0).round(3))))
    assert np.all(np.abs(eiv.mean(axis=0)) <= 0.03), report  # bias
    assert np.all(np.median(np.abs(eiv), axis=0) <= 0.10), report
    assert np.all(np.quantile(np.abs(eiv), 0.9, axis=0) <= 0.25), report
    assert np.all(ols.mean(axis=0) < -0.04), report  # what it corrects: OLS too stiff


@pytest.mark.parametrize("method", ["ml", "eiv"])
def test_ninety_percent_intervals_cover_the_truth(soft, method):
    """Pooled over the four joints and 20 seeds.  Target 85–95 %; the misfit of a cubic θr is not
    in the sandwich error (see eiv_window_fit), so the bound checked is 80–97 %."""
    covered = _stack(soft[method], "covered")
    assert 0.80 <= covered.mean() <= 0.97, covered.mean(axis=0)


def test_weighted_fits_reach_the_information_bound(soft):
    """The error's RMS over 20 seeds against the Cramér–Rao bound of the window model (computed from
    the generator's truth, support.pressing.information_bound): the maximum-likelihood fit and the
    weighted method of moments within 0.65–1.35 of it on every joint (an estimator cannot sit far
    below an unbiased bound; 20 seeds leave ±16 % on an RMS), where the moments with every frame
    weighing the same spend more on the wrist and MCP, whose τ noise (long levers) dominates."""
    rms = {m: np.sqrt(np.nanmean(_stack(soft[m], "error") ** 2, axis=0)) for m in ("ml", "eiv", "unweighted")}
    bound = np.mean(_stack(soft["ml"], "bound"), axis=0)
    ratio = {m: (r / bound).round(2) for m, r in rms.items()}
    for m in ("ml", "eiv"):
        assert np.all((0.65 <= ratio[m]) & (ratio[m] <= 1.35)), ratio
    assert np.all(rms["eiv"][:2] < 0.9 * rms["unweighted"][:2]), ratio


def test_two_events_with_compliance_changed_between_them(hand):
    C1, C2 = finger_compliance(hand, 3.0), finger_compliance(hand, 6.0)
    trials = _trials(
        hand,
        [Press(0.35, 0.5, 0.5), Press(1.35, 0.5, 0.5)],
        [C1, C2],
        INDEX_JOINTS,
        rate=500.0,
        sigma_force=5e-3,
        sigma_theta=1e-3,
    )
    for k in range(2):  # each event its own C
        err = _stack(trials[k::2], "error")
        # the 3 % bias bound holds on the finger; the wrist (palm.flex, heavy-tailed: its long
        # lever makes its kink small against the cubic's misfit) measured +5.8 % on the first event
        bias = np.abs(np.nanmean(err, axis=0))
        assert np.all(bias[1:] <= 0.03) and bias[0] <= 0.08, (k, np.nanmean(err, axis=0))
        median = np.nanmedian(np.abs(err), axis=0)  # the wrist: 0.156 measured
        assert np.all(median[1:] <= 0.10) and median[0] <= 0.2, (k, median)


def test_pinch_is_one_event_and_the_wrist_gets_both_torques(hand):
    C = finger_compliance(hand, 5.0)
    take = pressing_take(hand, [Press(0.35, 0.5, 1.0, fingers=("index", "thumb"))], C, seed=1)
    traj = solver.estimate_interaction(hand, take.times, take.theta, take.tracks)
    assert len(traj.events) == 1 and set(traj.events[0].tracks) == {0, 1}
    trials = _trials(
        hand,
        [Press(0.35, 0.5, 1.0, fingers=("index", "thumb"))],
        C,
        PINCH_JOINTS,
        rate=500.0,
        sigma_force=5e-3,
        sigma_theta=1e-3,
    )
    err, snr = _stack(trials, "error"), _stack(trials, "snr")
    strong = np.median(snr, axis=0) >= 5
    report = dict(zip(PINCH_JOINTS, np.nanmedian(np.abs(err), axis=0).round(3)))
    assert strong[[PINCH_JOINTS.index(j) for j in ("index_proximal.flex", "thumb_proximal.flex")]].all()
    assert np.all(np.nanmedian(np.abs(err[:, strong]), axis=0) <= 0.10), report
    assert np.all(np.abs(np.nanmean(err[:, strong], axis=0)) <= 0.05), report


def test_joints_below_the_noise_are_flagged(hand):
    """Weak contact, noisy sensor: every joint whose true torque SNR is below 5 is flagged (falls back)."""
    trials = _trials(
        hand,
        [Press(0.35, 0.5, 0.05)],
        finger_compliance(hand, 3.0),
        INDEX_JOINTS,
        rate=500.0,
        sigma_force=1e-2,
        sigma_theta=1e-3,
    )
    snr, flagged = _stack(trials, "snr"), _stack(trials, "flagged").astype(bool)
    weak = np.median(snr, axis=0) < 5
    assert weak.any(), np.median(snr, axis=0)
    assert np.all(flagged[:, weak].mean(axis=0) >= 0.9), flagged.mean(axis=0)


def test_known_reference_bound_is_the_spread_of_an_oracle_fit(hand):
    """support.pressing.known_reference_bound (the benchmark's "beyond any estimator") against an
    estimator that is told θr: over 100 seeds of the faintest cell (C_dist 0.5, 0.05 N, σf 1 mN,
    σθ 2 mrad, 200 Hz), the weighted moments of θ − θr on the measured τ, corrected by the true
    torque noise, have a relative spread within 0.8–1.25 of the bound on every finger joint (100
    seeds leave ±7 % on an sd) and no bias beyond 3 standard errors, and the bound is below the window
    model's on every joint.  (Measured: 0.97 / 1.06 / 0.98 / 0.95 of the bound.)"""
    from support.pressing import SIGMA_POINT, _torque_noise, information_bound, known_reference_bound

    C = finger_compliance(hand, 0.5)
    idx = [hand.index(j) for j in INDEX_JOINTS]
    errors, bounds = [], []
    for seed in range(100):
        take = pressing_take(
            hand, [Press(0.35, 0.5, 0.05)], C, rate=200.0, sigma_force=1e-3, sigma_theta=2e-3, seed=seed
        )
        points = np.stack([tr.points for tr in take.tracks], axis=1)  # (T, k, 3), NaN out of contact
        links = [tr.link for tr in take.tracks]
        J = np.nan_to_num(solver.point_jacobians(hand, take.theta_true, links, np.nan_to_num(points)))
        on = np.isfinite(points).all(axis=2)  # (T, k)
        forces = np.stack([tr.forces for tr in take.tracks], axis=1)
        tau = np.einsum("tkin,tki,tk->tn", J, forces, on.astype(float))  # measured τ = Σ Jᵀ f
        v = _torque_noise(hand, take, 0, len(take.times), 1e-3, SIGMA_POINT)
        tau, v, y = tau[:, idx], v[:, idx], (take.theta - take.theta_r)[:, idx]
        w = 1.0 / (2e-3**2 + C[idx] ** 2 * v)
        estimate = np.sum(w * y * tau, axis=0) / (np.sum(w * tau**2, axis=0) - np.sum(w * v, axis=0))
        errors.append(estimate / C[idx] - 1)
        first = take.press_frames[0]
        bounds.append(known_reference_bound(hand, take, first, 2e-3, 1e-3, SIGMA_POINT)[idx])
        if seed < 5:
            window = (first - 30, first + 30)
            window_bound = information_bound(hand, take, window, first, 3, 2e-3, 1e-3, SIGMA_POINT)[idx]
            assert np.all(bounds[-1] < window_bound), (bounds[-1], window_bound)
    ratio = np.std(errors, axis=0) / np.mean(bounds, axis=0)
    assert np.all((0.8 <= ratio[1:]) & (ratio[1:] <= 1.25)), ratio.round(3)
    assert np.all(np.abs(np.mean(errors, axis=0)) <= 3 * np.std(errors, axis=0) / 10), ratio  # unbiased: 3 s.e.
