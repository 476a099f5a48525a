"""Capture setups: a take whose markers and forces come from two files, put on one clock (issue 17)."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import solver
from solver.setup import load_capture_setup, load_take, save_capture_setup

SAMPLE = Path(__file__).resolve().parents[1] / "icap_addon" / "data" / "sample_stroke"


def _shifted_ft_csv(tmp_path, offset):
    """The sample's F/T CSV with its clock started ``offset`` s later than the markers' (the sensor
    was started late): a sample at file time t happened at capture time t + offset."""
    lines = (SAMPLE.parent / "sample_stroke_ft.csv").read_text().splitlines()
    out = [lines[0]]
    for line in lines[1:]:
        t, rest = line.split(",", 1)
        out.append(f"{float(t) - offset!r},{rest}")
    path = tmp_path / "ft_late.csv"
    path.write_text("\n".join(out) + "\n")
    return path


@pytest.fixture(scope="module")
def single(hand):
    take = load_take(SAMPLE.with_suffix(".c3d"), hand)
    return solver.estimate_interaction(hand, take.capture.times, take.ik.theta, take.tracks, root=take.ik.root)


def test_markers_and_forces_from_two_files_with_an_offset(tmp_path, hand, single):
    offset = 0.037
    setup = load_capture_setup(SAMPLE.with_suffix(".json"), hand)
    setup = replace(setup, time_offset=offset, sensor_file=str(_shifted_ft_csv(tmp_path, offset)))
    save_capture_setup(setup, tmp_path / "two_files.json", hand)
    take = load_take(SAMPLE.parent / "sample_stroke_markers.csv", hand, setup=tmp_path / "two_files.json")
    traj = solver.estimate_interaction(hand, take.capture.times, take.ik.theta, take.tracks, root=take.ik.root)
    assert len(traj.events) == len(single.events) == 1
    e, ref = traj.events[0], single.events[0]
    assert abs(e.frame - ref.frame) <= 1
    for j in np.flatnonzero(ref.valid):  # within the single-file estimate's own interval
        assert ref.interval[j, 0] <= e.estimate[j] <= ref.interval[j, 1], hand.names[j]
    # without the offset the sensor's clock ends 37 ms before the markers': the take is cut to the
    # frames the sensor has (none made up), said naming them; the frames kept are the full take's
    cut = load_take(SAMPLE.parent / "sample_stroke_markers.csv", hand, setup=replace(setup, time_offset=0.0))
    assert len(cut.capture.times) == 781 and any("cut to frames 0..780" in i for i in cut.issues), cut.issues
    np.testing.assert_array_equal(cut.capture.markers, take.capture.markers[:781])
    assert all(np.isfinite(t.forces).all() for t in cut.tracks)


def test_a_sensor_without_a_force_file_says_where_to_give_it(hand):
    """A setup with a sensor beside a markers-only file and no sensor_file: the error names the sensor
    and says how to give its force/torque file (it said "no analog channel named 'fx' (it has )")."""
    setup = load_capture_setup(SAMPLE.with_suffix(".json"), hand)
    with pytest.raises(solver.IcapError, match="sensor 'plate' needs its channels .* sensor_file"):
        load_take(SAMPLE.parent / "sample_stroke_markers.csv", hand, setup=setup)


def test_a_sensor_file_that_does_not_overlap_is_refused(tmp_path, hand):
    setup = load_capture_setup(SAMPLE.with_suffix(".json"), hand)
    setup = replace(setup, time_offset=5.0, sensor_file=str(SAMPLE.parent / "sample_stroke_ft.csv"))
    with pytest.raises(solver.IcapError, match="do not overlap enough"):
        load_take(SAMPLE.parent / "sample_stroke_markers.csv", hand, setup=setup)


def test_subject_prefixed_labels_match_the_marker_set(tmp_path, hand):
    """Nexus and Vicon C3D labels carry the subject ('Sub01:wrist_radial'): the default marker set
    finds its markers under that prefix, the take is the same as on the bare names, and the prefix is
    said; a label that is neither is still refused by name."""
    take = load_take(SAMPLE.with_suffix(".c3d"), hand)
    cap = take.capture
    prefixed = solver.Capture(
        times=cap.times, rate=cap.rate, marker_names=[f"Sub01:{n}" for n in cap.marker_names], markers=cap.markers
    )
    path, bare = tmp_path / "prefixed.trc", tmp_path / "bare.trc"
    solver.io.write_trc(path, prefixed, units="mm")
    solver.io.write_trc(bare, replace(prefixed, marker_names=cap.marker_names), units="mm")
    back = load_take(path, hand, setup=solver.CaptureSetup())
    np.testing.assert_array_equal(back.ik.theta, load_take(bare, hand, setup=solver.CaptureSetup()).ik.theta)
    assert any("'Sub01'" in i for i in back.issues), back.issues
    names = list(prefixed.marker_names)
    names[0] = "Sub01:somewhere_else"
    solver.io.write_trc(path, replace(prefixed, marker_names=names), units="mm")
    with pytest.raises(solver.IcapError, match=repr(cap.marker_names[0])):
        load_take(path, hand, setup=solver.CaptureSetup())
