"""Qualisys TSV, TRC and Vicon Nexus CSV: round trips through the writers, files written here line by
line in each exporter's layout, bad input; BVH units and bad motion."""

import numpy as np
import pytest

import solver
from solver.capture import Capture, Event
from solver.errors import IcapError
from solver.io import write_marker_csv, write_nexus_csv, write_trc, write_tsv

from helpers import SHARED_DATA

BVH_DIR = SHARED_DATA / "bvh"


def markers_capture(rng, T=25, m=3, rate=200.0):
    x = np.round(rng.normal(scale=0.3, size=(T, m, 3)) * 2**20) / 2**20
    x[3, 1] = np.nan
    x[10:14, 2] = np.nan
    return Capture(
        times=np.arange(T) / rate,
        rate=rate,
        marker_names=[f"Hand:M{j}" for j in range(m)],
        markers=x,
        source="synthetic",
        events=[Event("grasp", 0.05), Event("release", 0.1)],
    )


def has_issue(cap, *words):
    return any(all(w.lower() in s.lower() for w in words) for s in cap.issues)


@pytest.mark.parametrize("writer, ext", [(write_tsv, "tsv"), (write_trc, "trc"), (write_nexus_csv, "csv")])
def test_round_trips_are_exact(tmp_path, rng, writer, ext):
    cap = markers_capture(rng)
    path = tmp_path / f"take.{ext}"
    writer(path, cap, units="m")
    back = solver.read_capture(path, **({"units": "m"} if ext == "tsv" else {}))  # QTM's TSV states no unit
    assert back.marker_names == cap.marker_names and back.rate == cap.rate
    np.testing.assert_array_equal(back.markers, cap.markers)  # NaN where NaN, bits equal
    np.testing.assert_array_equal(back.times, cap.times)
    writer(path, cap, units="mm")
    mm = solver.read_capture(path)
    np.testing.assert_allclose(mm.markers, cap.markers, rtol=1e-15, atol=0)
    assert not any("(0, 0, 0)" in s for s in back.issues)


def test_tsv_round_trip_keeps_events(tmp_path, rng):
    cap = markers_capture(rng)
    write_tsv(tmp_path / "ev.tsv", cap)
    assert solver.read_capture(tmp_path / "ev.tsv").events == cap.events


def test_nexus_round_trip_with_devices(tmp_path, rng):
    cap = markers_capture(rng, T=10, rate=100.0)
    cap.analog_names = ("Force Plate 1 - Fz", "EMG - Voltage")
    cap.analog_units = ("N", "V")
    cap.analog = np.round(rng.normal(size=(100, 2)) * 1024) / 1024
    cap.analog_rate = 1000.0
    path = tmp_path / "nexus.csv"
    write_nexus_csv(path, cap, units="m")
    back = solver.read_capture(path)
    assert back.analog_names == cap.analog_names and back.analog_units == cap.analog_units
    assert back.analog_rate == 1000.0
    np.testing.assert_array_equal(back.analog, cap.analog)
    np.testing.assert_array_equal(back.markers, cap.markers)


QTM_3D = """NO_OF_FRAMES\t3
NO_OF_CAMERAS\t8
NO_OF_MARKERS\t2
FREQUENCY\t100
NO_OF_ANALOG\t0
ANALOG_FREQUENCY\t0
DESCRIPTION\t--
TIME_STAMP\t2024-03-01, 10:47:07.123\t5061.93
DATA_INCLUDED\t3D
EVENT\tstart\t2\t0.01
MARKER_NAMES\tthumb_tip\tindex_tip
TRAJECTORY_TYPES\tMeasured\tMeasured
Frame\tTime\tthumb_tip X\tthumb_tip Y\tthumb_tip Z\tindex_tip X\tindex_tip Y\tindex_tip Z
1\t0.000\t100.5\t200.0\t300.0\t0.000\t0.000\t0.000
2\t0.010\t101.5\t201.0\t301.0\t10.0\t20.0\t30.0
3\t0.020\t102.5\t202.0\t302.0\t\t\t
"""


def test_qtm_3d_export(tmp_path):
    path = tmp_path / "glove.tsv"
    path.write_text(QTM_3D)
    cap = solver.read_capture(path)
    assert cap.marker_names == ("thumb_tip", "index_tip") and cap.rate == 100.0
    np.testing.assert_allclose(cap.marker("thumb_tip")[0], [0.1005, 0.2, 0.3])
    np.testing.assert_allclose(cap.markers[1, 1], [0.01, 0.02, 0.03])
    assert np.isnan(cap.markers[0, 1]).all() and np.isnan(cap.markers[2, 1]).all()
    assert has_issue(cap, "glove.tsv", "(0, 0, 0)") and cap.events == [("start", 0.01, "")]
    # the same export saved as .txt is found by its content; an old export without the column header line
    old = "\n".join(
        ln.split("\t", 2)[2] if ln[:1].isdigit() else ln for ln in QTM_3D.splitlines() if not ln.startswith("Frame")
    )
    (tmp_path / "old.txt").write_text(old + "\n")
    back = solver.read_capture(tmp_path / "old.txt")
    np.testing.assert_array_equal(back.markers, cap.markers)
    np.testing.assert_allclose(back.times, [0, 0.01, 0.02])


def test_qtm_6d_export(tmp_path):
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 degrees about z
    rot = "\t".join(str(v) for v in R.T.reshape(-1))  # Rot[0..8] column by column
    text = (
        "NO_OF_FRAMES\t2\nNO_OF_CAMERAS\t8\nNO_OF_BODIES\t1\nFREQUENCY\t50\nNO_OF_ANALOG\t0\n"
        "ANALOG_FREQUENCY\t0\nDESCRIPTION\t--\nDATA_INCLUDED\t6D\nBODY_NAMES\tpalm\n"
        "Frame\tTime\tpalm X\tY\tZ\tRoll\tPitch\tYaw\tResidual\t" + "\t".join(f"Rot[{i}]" for i in range(9)) + "\n"
        f"1\t0.00\t10\t20\t30\t0\t0\t90\t0.5\t{rot}\n"
        f"2\t0.02\t11\t21\t31\t0\t0\t90\t0.7\t{rot}\n"
    )
    path = tmp_path / "body_6d.tsv"
    path.write_text(text)
    cap = solver.read_capture(path)
    np.testing.assert_allclose(cap.marker("palm"), [[0.01, 0.02, 0.03], [0.011, 0.021, 0.031]])
    np.testing.assert_allclose(cap.meta["body_rotations"]["palm"], [R, R])
    np.testing.assert_allclose(cap.meta["body_residuals"]["palm"], [0.5, 0.7])
    assert cap.rate == 50.0


def test_qtm_force_and_analog_exports(tmp_path):
    force = (
        "NO_OF_SAMPLES\t3\nFREQUENCY\t1000\nTIME_STAMP\t2024-03-01, 10:47:07\nFIRST_SAMPLE\t0\n"
        "DESCRIPTION\tForce data in local (force plate) coordinates\nDATA_INCLUDED\tForce\n"
        "FORCE_PLATE_TYPE\tAMTI\nFORCE_PLATE_NAME\tplate1\n"
        "SAMPLE\tTIME\tForce_X\tForce_Y\tForce_Z\tMoment_X\tMoment_Y\tMoment_Z\tCOP_X\tCOP_Y\tCOP_Z\n"
        "1\t0.000\t1\t2\t700\t0.1\t0.2\t0.3\t100\t200\t0\n"
        "2\t0.001\t1\t2\t701\t0.1\t0.2\t0.3\t101\t200\t0\n"
        "3\t0.002\t1\t2\t702\t0.1\t0.2\t0.3\t102\t200\t0\n"
    )
    (tmp_path / "trial_f_1.tsv").write_text(force)
    cap = solver.read_capture(tmp_path / "trial_f_1.tsv")
    assert cap.analog_rate == 1000.0 and cap.analog_names[2] == "Force_Z" and cap.analog_units[6] == "m"
    np.testing.assert_allclose(cap.channel("Force_Z"), [700, 701, 702])
    np.testing.assert_allclose(cap.channel("COP_X"), [0.1, 0.101, 0.102])
    analog = (
        "TOT_NO_OF_CHAN\t2\nNO_OF_SAMPLES\t2\nFREQUENCY\t2000\nDATA_INCLUDED\tAnalog\n"
        "CHANNEL_NAMES\tfsr1\tfsr2\nCHANNEL_NUMBERS\t1\t2\nSAMPLE\tTIME\tfsr1\tfsr2\n"
        "1\t0.0000\t0.5\t-0.25\n2\t0.0005\t0.75\t-0.5\n"
    )
    (tmp_path / "trial_a.tsv").write_text(analog)
    a = solver.read_capture(tmp_path / "trial_a.tsv")
    assert a.analog_names == ("fsr1", "fsr2") and a.analog_rate == 2000.0
    np.testing.assert_allclose(a.analog, [[0.5, -0.25], [0.75, -0.5]])


TRC = """PathFileType\t4\t(X/Y/Z)\twalk.trc
DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames
60.00\t60.00\t3\t2\tm\t60.00\t1\t3
Frame#\tTime\tR.ASIS\t\t\tL.ASIS\t\t
\t\tX1\tY1\tZ1\tX2\tY2\tZ2

1\t0.000\t0.1\t0.9\t0.2\t0.1\t0.9\t-0.2
2\t0.01667\t0.11\t0.9\t0.2\t\t\t
3\t0.03333\t0.12\t0.9\t0.2\tNaN\tNaN\tNaN
"""


def test_opensim_trc(tmp_path):
    path = tmp_path / "walk.trc"
    path.write_text(TRC)
    cap = solver.read_capture(path)
    assert cap.marker_names == ("R.ASIS", "L.ASIS") and cap.rate == 60.0
    np.testing.assert_allclose(cap.marker("R.ASIS")[2], [0.12, 0.9, 0.2])
    assert np.isnan(cap.markers[1:, 1]).all() and np.isfinite(cap.markers[0, 1]).all()
    (tmp_path / "walk.txt").write_text(TRC.replace("\t3\t2\tm\t", "\t4\t2\tmm\t"))  # by content; mm; 4 declared
    mm = solver.read_capture(tmp_path / "walk.txt")
    np.testing.assert_allclose(mm.markers, cap.markers * 1e-3)
    assert has_issue(mm, "walk.txt", "NumFrames says 4")


NEXUS = """Devices
1000
,,Force Plate 1 - Force,,,EMG - Voltage
Frame,Sub Frame,Fx,Fy,Fz,EDC
,,N,N,N,V
1,0,1.0,2.0,3.0,0.001
1,1,1.5,2.5,3.5,0.002
2,0,2.0,3.0,4.0,0.003
2,1,2.5,3.5,4.5,0.004

Trajectories
500
,,Sub:IDX3,,,Sub:THB3,,
Frame,Sub Frame,X,Y,Z,X,Y,Z
,,mm,mm,mm,mm,mm,mm
1,0,10,20,30,,,
2,0,11,21,31,40,50,60

Model Outputs
500
,,Sub:RWristAngles,,
Frame,Sub Frame,X,Y,Z
,,deg,deg,deg
1,0,10,5,0
2,0,11,6,1
"""


def test_nexus_csv_export(tmp_path):
    path = tmp_path / "trial01.csv"
    path.write_text(NEXUS)
    cap = solver.read_capture(path)
    assert cap.marker_names == ("Sub:IDX3", "Sub:THB3") and cap.rate == 500.0
    np.testing.assert_allclose(cap.times, [0, 0.002])
    assert cap.analog_start == 0.0
    np.testing.assert_allclose(cap.markers[1], [[0.011, 0.021, 0.031], [0.04, 0.05, 0.06]])
    assert np.isnan(cap.markers[0, 1]).all()
    assert cap.analog_names == (
        "Force Plate 1 - Force - Fx",
        "Force Plate 1 - Force - Fy",
        "Force Plate 1 - Force - Fz",
        "EMG - Voltage - EDC",
    )
    assert cap.analog_rate == 1000.0 and cap.analog.shape == (4, 4) and cap.analog_units[3] == "V"
    np.testing.assert_allclose(cap.analog[:, 2], [3.0, 3.5, 4.0, 4.5])
    wrist = cap.model_outputs["Sub:RWristAngles"]
    assert wrist.unit == "deg" and wrist.values.tolist() == [[10, 5, 0], [11, 6, 1]]
    assert "Sub:RWristAngles" not in cap.marker_names


@pytest.mark.parametrize(
    "name, text, match",
    [
        ("bad.tsv", QTM_3D.replace("101.5", "1o1.5"), "line 15, column 3: '1o1.5' is not a number"),
        ("rate.tsv", QTM_3D.replace("FREQUENCY\t100", "FREQUENCY\t0"), "FREQUENCY: the rate '0'"),
        ("names.tsv", QTM_3D.replace("index_tip X", "index X"), "the column header has no column 'index_tip X'"),
        ("bad.trc", TRC.replace("0.11\t", "x\t"), "line 8, column 3: 'x' is not a number"),
        ("units.trc", TRC.replace("\tm\t60.00", "\tfeet\t60.00"), "line 3 \\(Units\\): unknown length unit 'feet'"),
        ("back.trc", TRC.replace("0.03333", "0.01"), "line 9: times are not strictly increasing"),
        ("bad.csv", NEXUS.replace("2,0,11,21", "2,0,1x,21"), "line 17, column 3: '1x' is not a number"),
        ("rate.csv", NEXUS.replace("Trajectories\n500", "Trajectories\nfast"), "line 12 \\(Trajectories rate\\)"),
        ("block.csv", NEXUS.replace("Model Outputs", "Gait Cycles"), "line 19: 'Gait Cycles' is not a Nexus block"),
    ],
)
def test_bad_files_name_file_and_line(tmp_path, name, text, match):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(IcapError, match=f"{name}: {match}"):
        solver.read_capture(path)


# ---- BVH ----------------------------------------------------------------------------------------


@pytest.mark.skipif(not BVH_DIR.is_dir(), reason=f"shared BVH files not found at {BVH_DIR}")
@pytest.mark.parametrize("name", ["makehuman_tpose", "makehuman_walk1"])
def test_shared_bvh_skeletons_read_at_body_size(name):
    cap = solver.read_capture(BVH_DIR / f"{name}.bvh")
    height = np.ptp(cap.markers[0, :, 2])  # z up after conversion
    assert 1.5 < height < 2.0, height
    assert has_issue(cap, "states no unit") and has_issue(cap, "z-up")
    raw = solver.read_capture(BVH_DIR / f"{name}.bvh", scale=1.0)  # the override is obeyed
    np.testing.assert_allclose(raw.markers, cap.markers * 1 / cap.meta["scale"], rtol=1e-12, atol=1e-12)


def hand_bvh(path, unit_scale, frame_time="0.01", rows=None):
    """A wrist and a three-joint finger, 0.19 m long, in a unit of ``unit_scale`` metres."""
    s = 1.0 / unit_scale
    lines = [
        "HIERARCHY",
        "ROOT Wrist",
        "{",
        "  OFFSET 0 0 0",
        ("  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"),
        "  JOINT Index1",
        "  {",
        f"    OFFSET 0 {0.09 * s} 0",
        "    CHANNELS 3 Zrotation Xrotation Yrotation",
        "    JOINT Index2",
        "    {",
        f"      OFFSET 0 {0.05 * s} 0",
        "      CHANNELS 3 Zrotation Xrotation Yrotation",
        "      End Site",
        "      {",
        f"        OFFSET 0 {0.05 * s} 0",
        "      }",
        "    }",
        "  }",
        "}",
        "MOTION",
    ]
    rows = rows or ["0 0 0 0 0 0 10 0 0 5 0 0", "0 0 0 0 0 0 20 0 0 5 0 0"]
    lines += [f"Frames: {len(rows)}", f"Frame Time: {frame_time}"] + rows
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("unit", [1.0, 0.01, 0.001])
def test_hand_bvh_units_inferred(tmp_path, unit):
    path = tmp_path / "hand.bvh"
    hand_bvh(path, unit)
    cap = solver.read_capture(path)
    assert cap.meta["scale"] == pytest.approx(unit)
    length = np.linalg.norm(cap.marker("Index2_end")[0] - cap.marker("Wrist")[0])
    assert length == pytest.approx(0.19, rel=0.05)


@pytest.mark.parametrize("frame_time", ["inf", "0", "-0.01", "nan"])
def test_bvh_bad_frame_time(tmp_path, frame_time):
    path = tmp_path / "ft.bvh"
    hand_bvh(path, 0.01, frame_time=frame_time)
    with pytest.raises(IcapError, match=f"ft.bvh: 'Frame Time: {frame_time}' is not a positive, finite number"):
        solver.read_capture(path)


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_bvh_non_finite_motion_names_the_frame(tmp_path, bad):
    path = tmp_path / "nan.bvh"
    hand_bvh(path, 0.01, rows=["0 0 0 0 0 0 10 0 0 5 0 0", f"0 0 0 0 0 0 20 0 {bad} 5 0 0"])
    with pytest.raises(IcapError, match=f"nan.bvh: frame 2 has a non-finite value \\('{bad}' in column 9\\)"):
        solver.read_capture(path)


def _chain_bvh(path, names_and_lengths, unit_scale):
    """A BVH of one chain of joints along +y, each offset its length (m) in units of ``unit_scale`` m."""
    s = 1.0 / unit_scale
    lines, depth = ["HIERARCHY"], 0
    for i, (name, length) in enumerate(names_and_lengths):
        pad = "  " * depth
        lines += [f"{pad}{'ROOT' if i == 0 else 'JOINT'} {name}", f"{pad}{{", f"{pad}  OFFSET 0 {length * s} 0"]
        lines.append(
            f"{pad}  CHANNELS {6 if i == 0 else 3} "
            + ("Xposition Yposition Zposition " if i == 0 else "")
            + "Zrotation Xrotation Yrotation"
        )
        depth += 1
    pad = "  " * depth
    lines += [f"{pad}End Site", f"{pad}{{", f"{pad}  OFFSET 0 {0.02 * s} 0", f"{pad}}}"]
    for d in range(depth - 1, -1, -1):
        lines.append("  " * d + "}")
    ncol = 6 + 3 * (len(names_and_lengths) - 1)
    lines += ["MOTION", "Frames: 2", "Frame Time: 0.01", " ".join(["0"] * ncol), " ".join(["0"] * ncol)]
    path.write_text("\n".join(lines) + "\n")


def test_an_arm_chain_in_cm_is_measured_by_its_hand(tmp_path):
    """Shoulder to fingertip, 0.85 m long in cm: measured whole as a body part it came out in inches
    (2.54 x too big); measured by its hand (wrist to fingertip, 0.19 m) it is read in cm."""
    chain = [("RightShoulder", 0.0), ("RightArm", 0.15), ("RightForeArm", 0.3), ("RightHand", 0.25)]
    chain += [("RightHandMiddle1", 0.09), ("RightHandMiddle2", 0.045), ("RightHandMiddle3", 0.03)]
    path = tmp_path / "arm.bvh"
    _chain_bvh(path, chain, 0.01)
    cap = solver.read_capture(path)
    assert cap.meta["scale"] == pytest.approx(0.01)
    assert has_issue(cap, "in cm")


def _written(tmp_path, rng, writer, ext):
    """A take written by ``writer`` (mm) and its text lines, with the capture it holds."""
    cap = markers_capture(rng)
    path = tmp_path / f"take.{ext}"
    writer(path, cap, units="mm")
    return path, path.read_text().splitlines(), cap


WRITERS = [
    (write_tsv, "tsv", "\t"),
    (write_trc, "trc", "\t"),
    (write_nexus_csv, "csv", ","),
    (write_marker_csv, "csv", ","),
]


@pytest.mark.parametrize("writer, ext, sep", WRITERS)
def test_a_file_cut_in_its_last_line_loses_that_line_and_says_so(tmp_path, rng, writer, ext, sep):
    """The file ends in the middle of its last line (a copy that stopped): that line's values are not
    read (its last number may itself be cut: 1.001 read as 0.1), an issue names it, and every other
    frame reads as written."""
    path, lines, cap = _written(tmp_path, rng, writer, ext)
    last = lines[-1].rstrip(sep).split(sep)
    path.write_text("\n".join(lines[:-1] + [sep.join(last[: len(last) // 2])]))
    back = solver.read_capture(path)
    assert len(back.times) == len(cap.times) - 1
    np.testing.assert_allclose(back.markers, cap.markers[:-1], rtol=1e-12)
    assert has_issue(back, f"line {len(lines)}, the last", "cut off"), back.issues


@pytest.mark.parametrize("writer, ext, sep", WRITERS)
def test_short_lines_are_gaps_and_said(tmp_path, rng, writer, ext, sep):
    path, lines, cap = _written(tmp_path, rng, writer, ext)
    k = len(lines) - 5  # a frame in the middle loses its last marker's cells
    cells = lines[k].split(sep)
    lines[k] = sep.join(cells[:-3])
    path.write_text("\n".join(lines) + "\n")
    back = solver.read_capture(path)
    assert np.isnan(back.markers[-5, -1]).all() and np.isfinite(back.markers[-5, 0]).all()
    assert has_issue(back, "1 line(s) have fewer values", f"line {k + 1}"), back.issues


@pytest.mark.parametrize("writer, ext, sep", WRITERS)
@pytest.mark.parametrize("bad", ["inf", "-inf", "Infinity"])
def test_a_non_finite_cell_is_an_error_naming_line_and_column(tmp_path, rng, writer, ext, sep, bad):
    path, lines, _ = _written(tmp_path, rng, writer, ext)
    cells = lines[-2].split(sep)
    cells[-1] = bad
    lines[-2] = sep.join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(IcapError, match=f"line {len(lines) - 1}, column {len(cells)}: '{bad}' is not a finite number"):
        solver.read_capture(path)


def test_nexus_with_the_empty_columns_a_spreadsheet_adds(tmp_path, rng):
    """Re-saved from a spreadsheet, every line of a Nexus CSV ends in empty cells: the same capture."""
    path, lines, cap = _written(tmp_path, rng, write_nexus_csv, "csv")
    path.write_text("\n".join(ln + ",,," for ln in lines) + "\n")
    back = solver.read_capture(path)
    np.testing.assert_allclose(back.markers, cap.markers, rtol=1e-12)
    assert back.marker_names == cap.marker_names


def test_a_take_read_in_the_wrong_length_unit_is_said(tmp_path, rng):
    """A TSV written in metres (QTM states no unit) and read as millimetres: 1000 x too small, said."""
    cap = markers_capture(rng)
    path = tmp_path / "m.tsv"
    write_tsv(path, cap, units="m")
    assert not has_issue(solver.read_capture(path, units="m"), "is the length unit right")
    small = solver.read_capture(path, units="mm")
    assert has_issue(small, "less than a hand or a body does", "is the length unit right"), small.issues


def test_a_qtm_6dof_body_lost_in_a_frame_is_missing_not_at_the_origin(tmp_path):
    """QTM writes a body it lost as residual −1 and zeros (position and rotation matrix): read as NaN,
    with an issue naming the body, not as a pose at the origin with a zero 'rotation'."""
    R = np.eye(3)
    rot = "\t".join(str(v) for v in R.T.reshape(-1))
    lost = "\t".join(["0.000"] * 6 + ["-1.000"] + ["0.000"] * 9)
    text = (
        "NO_OF_FRAMES\t3\nNO_OF_BODIES\t1\nFREQUENCY\t100\nDATA_INCLUDED\t6D\nBODY_NAMES\tpalm\n"
        "Frame\tTime\tpalm X\tY\tZ\tRoll\tPitch\tYaw\tResidual\t" + "\t".join(f"Rot[{i}]" for i in range(9)) + "\n"
        f"1\t0.00\t10\t20\t30\t0\t0\t0\t0.5\t{rot}\n2\t0.01\t{lost}\n3\t0.02\t11\t21\t31\t0\t0\t0\t0.6\t{rot}\n"
    )
    path = tmp_path / "body_6d.tsv"
    path.write_text(text)
    cap = solver.read_capture(path)
    assert np.isnan(cap.marker("palm")[1]).all() and np.isnan(cap.meta["body_rotations"]["palm"][1]).all()
    np.testing.assert_allclose(cap.marker("palm")[[0, 2]], [[0.01, 0.02, 0.03], [0.011, 0.021, 0.031]])
    assert has_issue(cap, "'palm'", "1 frame"), cap.issues


@pytest.mark.parametrize("writer, ext, sep", WRITERS)
@pytest.mark.parametrize("codec", ["utf-16", "cp1252"])
def test_windows_encodings_read_back_exactly(tmp_path, rng, writer, ext, sep, codec):
    """A file saved as Windows "Unicode text" (UTF-16 with its byte-order mark) or by a Windows exporter
    in its code page (a marker named 'Daumen_äußen'): the same names and values as written; the code
    page is said in the issues (UTF-8 would have read 'Daumen_�u�en')."""
    cap = markers_capture(rng)
    cap = Capture(
        times=cap.times, rate=cap.rate, marker_names=["Daumen_äußen", *cap.marker_names[1:]], markers=cap.markers
    )
    path = tmp_path / f"take.{ext}"
    writer(path, cap, units="mm")
    path.write_bytes(path.read_text(encoding="utf-8").encode(codec))
    back = solver.read_capture(path)
    assert back.marker_names == cap.marker_names
    np.testing.assert_allclose(back.markers, cap.markers, rtol=1e-12)
    assert has_issue(back, "Windows-1252") == (codec == "cp1252"), back.issues


@pytest.mark.parametrize("writer, ext, sep", WRITERS)
def test_a_file_without_its_last_line_break_is_read_and_said(tmp_path, rng, writer, ext, sep):
    """Without a final line break the last line may be cut inside a number (300.25 read as 3) with
    nothing else to show it: every frame is read as written, and an issue names that line."""
    path, lines, cap = _written(tmp_path, rng, writer, ext)
    path.write_text("\n".join(lines))
    back = solver.read_capture(path)
    np.testing.assert_allclose(back.markers, cap.markers, rtol=1e-12)
    assert has_issue(back, f"last line ({len(lines)})", "cut off"), back.issues
    path.write_text("\n".join(lines) + "\n")
    assert not has_issue(solver.read_capture(path), "cut off")


def test_nexus_trajectories_with_velocities_read_their_positions(tmp_path, rng):
    """A Nexus export with each trajectory's velocities and accelerations (X' Y' Z' X'' Y'' Z''
    columns): the positions as written, the derivatives left out and said."""
    path, lines, cap = _written(tmp_path, rng, write_nexus_csv, "csv")
    rows = [ln.split(",") for ln in lines]
    at = next(i for i, r in enumerate(rows) if r[:2] == ["Frame", "Sub Frame"])
    out = []
    for i, r in enumerate(rows):
        if i < at - 1 or i > at + 1 + len(cap.times) or len(r) < 5:
            out.append(r)
            continue
        head, cells = r[:2], r[2:]
        new = list(head)
        for k in range(0, len(cells), 3):
            xyz = cells[k : k + 3]
            if i == at - 1:
                extra = [""] * 6
            elif i == at:
                extra = ["X'", "Y'", "Z'", "X''", "Y''", "Z''"]
            elif i == at + 1:
                extra = ["mm/s"] * 3 + ["mm/s^2"] * 3
            else:
                extra = ["1.5"] * 6
            new += xyz + extra
        out.append(new)
    path.write_text("\n".join(",".join(r) for r in out) + "\n")
    back = solver.read_capture(path)
    assert back.marker_names == cap.marker_names
    np.testing.assert_allclose(back.markers, cap.markers, rtol=1e-12)
    assert has_issue(back, "derivatives", "X''"), back.issues


def test_a_trc_writer_that_strips_trailing_gaps_keeps_its_last_frame(tmp_path, rng):
    """Some TRC writers leave out the empty cells of missing markers at a line's end; with the file
    complete (line break, NumFrames counting it) the last frame is read, its last marker a gap."""
    path, lines, cap = _written(tmp_path, rng, write_trc, "trc")
    cells = lines[-1].split("\t")
    lines[-1] = "\t".join(cells[:-3])
    path.write_text("\n".join(lines) + "\n")
    back = solver.read_capture(path)
    assert len(back.times) == len(cap.times)
    assert np.isnan(back.markers[-1, -1]).all()
    np.testing.assert_allclose(back.markers[:, :-1], cap.markers[:, :-1], rtol=1e-12)


def test_force_plate_moments_in_n_mm_become_n_m_and_volts_need_a_calibration(tmp_path):
    """A Nexus Devices block keeps the units it states (forces N, moments N·mm, as Vicon writes a
    plate): the sensor's wrench is in N and N·m all the same (the centre of pressure 1000 × off
    otherwise); channels in volts with no calibration matrix are refused by name."""
    T, f = 20, np.array([0.3, -0.2, 5.0])
    p = np.array([0.01, 0.02, 0.0])
    tau = np.cross(p, f)  # N·m about the sensor origin: a point force at p on the plate (height 0)
    comps = ["Fx", "Fy", "Fz", "Mx", "My", "Mz"]
    rows = ["Devices", "100", ",,Plate,,,,,", "Frame,Sub Frame," + ",".join(comps), ",,N,N,N,N.mm,N.mm,N.mm"]
    rows += [f"{i + 1},0," + ",".join(repr(v) for v in np.r_[f, tau * 1e3]) for i in range(T)]
    path = tmp_path / "plate.csv"
    path.write_text("\n".join(rows) + "\n")
    cap = solver.read_capture(path)
    channels = tuple(f"Plate - {c}" for c in comps)
    sensor = solver.ForceSensor("plate", np.eye(4), channels=channels)
    wrench = solver.sensor.sensor_wrench(cap, sensor)
    np.testing.assert_allclose(wrench[5:-5], np.tile(np.r_[f, tau], (T - 10, 1)), rtol=1e-9)
    np.testing.assert_allclose(solver.sensor.centre_of_pressure(wrench, 0.0, 0.2)[10, :2], p[:2], rtol=1e-9)
    path.write_text("\n".join(rows[:4] + [",,V,V,V,V,V,V"] + rows[5:]) + "\n")
    with pytest.raises(IcapError, match="'Plate - Fx' is in 'V'.*calibration"):
        solver.sensor.sensor_wrench(solver.read_capture(path), sensor)


def test_plain_csv_units_of_time_and_torque_are_read(tmp_path):
    """A plain F/T CSV with ``time [ms]`` and torques in N·cm: times in seconds (the rate 500 Hz, not
    0.5 Hz), torques in N·m, by the one unit table the sensors use too; a cell reading inf is an error
    naming its line and column."""
    t = np.arange(50) / 500.0
    wrench = np.tile([0.1, -0.2, 3.0, 0.01, 0.02, -0.03], (50, 1))
    lines = ["time [ms],fx [N],fy [N],fz [N],tx [N.cm],ty [N.cm],tz [N.cm]"]
    lines += [",".join(repr(v) for v in np.r_[1e3 * ti, w[:3], 100 * w[3:]]) for ti, w in zip(t, wrench)]
    path = tmp_path / "ft.csv"
    path.write_text("\n".join(lines) + "\n")
    cap = solver.read_capture(path)
    assert cap.rate == pytest.approx(500.0)
    np.testing.assert_allclose(cap.times, t, atol=1e-12)
    np.testing.assert_allclose(cap.analog, wrench, rtol=1e-12)
    lines[7] = lines[7].replace("3.0", "inf", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(IcapError, match="line 8, column 4: 'inf' is not a finite number"):
        solver.read_capture(path)


def test_plain_csv_errors_name_the_files_own_line(tmp_path):
    """Comment and blank lines among the data do not shift the line an error names."""
    lines = ["# units: mm", "time,a_x,a_y,a_z", "0.00,1,2,3", "# a note", "", "0.01,1,2,3", "0.02,1,x,3"]
    path = tmp_path / "m.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(IcapError, match="line 7, column 3: 'x' is not a number"):
        solver.read_capture(path)
