"""The shipped sample capture, through the whole import and estimation pipeline, against its truth."""

from pathlib import Path

import numpy as np
import pytest

import solver
from solver.setup import CaptureSetup, load_capture_setup, load_take, save_capture_setup

SAMPLE = Path(__file__).resolve().parents[1] / "icap_addon" / "data" / "sample_stroke.c3d"


@pytest.fixture(scope="module")
def take():
    return load_take(SAMPLE, solver.default_hand())


def test_sample_files_are_shipped_and_agree():
    for suffix in (".c3d", ".json", ".truth.npz"):
        assert SAMPLE.with_name(SAMPLE.stem + suffix).exists()
    c3d = solver.read_capture(SAMPLE)
    csv = solver.read_capture(SAMPLE.with_name("sample_stroke_markers.csv"))
    ft = solver.read_capture(SAMPLE.with_name("sample_stroke_ft.csv"))
    np.testing.assert_allclose(csv.markers, c3d.markers, atol=1e-7)  # float32 mm in the C3D
    np.testing.assert_allclose(ft.analog, c3d.analog, atol=1e-6)


def test_sample_through_ik_sensor_and_estimation(take):
    hand = solver.default_hand()
    truth = np.load(SAMPLE.with_suffix(".truth.npz"))
    assert take.ik.success
    assert np.degrees(np.sqrt(np.mean((take.ik.theta - truth["theta"]) ** 2))) < 0.2
    (track,) = take.tracks
    assert hand.names[track.link] == "index_distal.flex"
    traj = solver.estimate_interaction(hand, take.capture.times, take.ik.theta, take.tracks, root=take.ik.root)
    (event,) = traj.events
    assert abs(event.frame - int(np.argmax(truth["state"] > 0))) <= 2
    for name in ("palm.flex", "index_proximal.flex", "index_middle.flex", "index_distal.flex"):
        j = hand.index(name)
        assert event.valid[j], (name, event.reason[j])
        assert abs(event.estimate[j] / truth["compliance"][event.frame, j] - 1) < 0.10, name
    assert np.degrees(np.sqrt(np.mean((traj.theta_r - truth["theta_r"]) ** 2))) < 0.2


def test_capture_setup_round_trip_and_errors(tmp_path, take):
    hand = solver.default_hand()
    path = tmp_path / "setup.json"
    save_capture_setup(take.setup, path, hand)
    back = load_capture_setup(path, hand)
    assert back.marker_set.names == take.setup.marker_set.names
    np.testing.assert_array_equal(back.sensors[0].pose, take.setup.sensors[0].pose)
    bad = tmp_path / "bad.json"
    bad.write_text(path.read_text().replace('"index_distal.flex"', '"index_tip.flex"'))
    with pytest.raises(
        ValueError, match=r"bad.json \(marker_set\): markers\[\d+\]: HandModel has no joint named 'index_tip.flex'"
    ):
        load_capture_setup(bad, hand)
    assert isinstance(load_take(SAMPLE, hand, setup=CaptureSetup()).tracks, list)


def test_a_silent_sensor_reports_its_issue_without_changing_the_capture():
    """contact_tracks returns its own issues (a sensor that never reaches the normal force) and
    leaves the capture's issues as they were; load_take gathers both in Take.issues."""
    from solver.capture import Capture

    hand = solver.default_hand()
    T = 40
    theta = np.tile(np.mean(hand.limits, axis=1), (T, 1))
    cap = Capture(
        times=np.arange(T) / 500,
        rate=500.0,
        analog_names=solver.io.FT_CHANNELS,
        analog=np.zeros((T, 6)),
        analog_rate=500.0,
        source="silent",
    )
    before = list(cap.issues)
    tracks = solver.contact_tracks(hand, cap, [solver.ForceSensor("plate", np.eye(4))], theta)
    assert len(tracks) == 1 and np.all(np.isnan(tracks[0].points))
    assert cap.issues == before
    assert len(tracks.issues) == 1 and "'plate' never reaches" in tracks.issues[0]


def test_take_issues_hold_the_capture_issues(take):
    assert take.issues[: len(take.capture.issues)] == take.capture.issues
