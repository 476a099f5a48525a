"""Noise levels measured from the capture itself (solver.noise), on a pressing capture of known noise."""

import numpy as np

import solver

from support.pressing import Press, finger_compliance, pressing_take, torque_snr


def test_measured_noise_levels_match_the_capture(hand):
    take = pressing_take(
        hand,
        [Press(0.5, 0.6, 1.0)],
        finger_compliance(hand, 3.0),
        sigma_force=4e-3,
        sigma_theta=1.5e-3,
        sigma_point=3e-4,
        duration=2.0,
        seed=3,
    )
    traj = solver.estimate_interaction(hand, take.times, take.theta, take.tracks)
    tn = traj.noise.tracks[0]
    np.testing.assert_allclose(tn.force_sigma, 4e-3, rtol=0.15)
    np.testing.assert_allclose(np.sqrt(np.diag(tn.point_cov)), 3e-4, rtol=0.3)
    np.testing.assert_allclose(traj.noise.angle, 1.5e-3, rtol=0.15)
    e = traj.events[0]
    j = hand.index("index_proximal.flex")
    truth = torque_snr(hand, take, 4e-3, *e.window)[j]
    assert abs(e.snr[j] / truth - 1) < 0.3, (e.snr[j], truth)  # the flag's SNR is the issue's


def test_a_track_puts_torque_noise_only_on_the_joints_it_loads(hand):
    """The thumb's and the index finger's tracks in one take: each track's noise lands on its own
    finger's joints and the shared wrist, never on the other finger's (their τ from it is exactly 0)."""
    from solver.compliance import contact_torques, track_contacts

    take = pressing_take(hand, [Press(0.35, 0.5, 1.0, fingers=("index", "thumb"))], finger_compliance(hand, 5.0))
    for tr in take.tracks:
        found = track_contacts(tr, 500.0)
        ct = contact_torques(hand, take.theta, [tr], [found.spans], noise=[found.noise])
        unloaded = ~hand.ancestors[tr.link]
        assert ct.variance[:, ~unloaded].max() > 0
        assert np.all(ct.variance[:, unloaded] == 0), [hand.names[j] for j in np.flatnonzero(unloaded)]
