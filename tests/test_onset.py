"""Contact onsets and releases at a stated false-alarm rate (solver.onset)."""

import numpy as np
import pytest

from solver.onset import detect_contacts

from support.pressing import Press, finger_compliance, pressing_take

SEEDS = range(20)


@pytest.mark.parametrize("rate", [200.0, 500.0, 1000.0])
def test_no_event_on_sixty_seconds_of_noise(rate):
    rng = np.random.default_rng(int(rate))
    f = rng.normal(scale=5e-3, size=(int(60 * rate), 3)) + [0.01, -0.02, 0.005]  # an offset too
    spans, *_ = detect_contacts(f, rate)
    assert spans == []


@pytest.mark.parametrize(
    "rate, peak, sigma_force",
    [(200.0, 0.5, 1e-2), (500.0, 0.5, 1e-2), (500.0, 3.0, 1e-3), (1000.0, 0.5, 5e-3), (500.0, 0.05, 1e-3)],
)
def test_onsets_and_releases_within_three_frames(hand, rate, peak, sigma_force):
    on, off = [], []
    for s in SEEDS:
        take = pressing_take(
            hand, [Press(0.35, 0.5, peak)], finger_compliance(hand, 3.0), rate=rate, sigma_force=sigma_force, seed=s
        )
        spans, *_ = detect_contacts(take.tracks[0].forces, rate)
        assert len(spans) == 1
        truth_end = take.onsets["index"][0] + int(np.sum(np.isfinite(take.tracks[0].points[:, 0])))
        on.append(spans[0].onset - take.onsets["index"][0])
        off.append(spans[0].end - truth_end)
    on, off = np.abs(on), np.abs(off)
    assert (on <= 3).mean() >= 0.95, on
    assert (off <= 3).mean() >= 0.95, off


def test_a_contact_over_most_of_the_take_is_found_not_its_complement():
    """Contact from frame 150 to 851 of 1000 (the reviewer's case): the quiet frames are the smallest
    forces, not those nearest the median (which is the contact force here)."""
    rng = np.random.default_rng(4)
    f = rng.normal(scale=5e-3, size=(1000, 3))
    f[150:851, 2] += 0.5
    spans, *_ = detect_contacts(f, 500.0)
    assert [(s.onset, s.end) for s in spans] == [(150, 851)] or (
        len(spans) == 1 and abs(spans[0].onset - 150) <= 1 and abs(spans[0].end - 851) <= 1
    ), spans
