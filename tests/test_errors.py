"""One error type and soft problems said as warnings (issue 13, item 5)."""

import numpy as np
import pytest

import solver
from solver.errors import IcapError, IcapWarning


def test_icap_error_is_a_value_error():
    assert issubclass(IcapError, ValueError) and solver.IcapError is IcapError


def test_a_capture_issue_is_listed_and_warned(tmp_path):
    path = tmp_path / "gappy.csv"  # a marker that is missing in every frame
    rows = ["time,a_x [mm],a_y [mm],a_z [mm],b_x [mm],b_y [mm],b_z [mm]"]
    rows += [f"{k / 100},{k},0,0,,," for k in range(20)]
    path.write_text("\n".join(rows) + "\n")
    with pytest.warns(IcapWarning) as said:
        cap = solver.read_capture(path)
    assert cap.issues and [str(w.message) for w in said] == cap.issues


def test_an_estimate_without_contact_warns_what_it_lists(hand):
    T = 300
    rng = np.random.default_rng(0)
    track = solver.ContactTrack(9, np.full((T, 3), np.nan), rng.normal(scale=5e-3, size=(T, 3)), name="tip")
    with pytest.warns(IcapWarning, match="no contact detected"):
        traj = solver.estimate_interaction(hand, np.arange(T) / 500, np.zeros((T, hand.n)), [track])
    assert any("no contact detected" in s for s in traj.issues)
