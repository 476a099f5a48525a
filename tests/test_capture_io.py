"""Capture readers: round trips through real file formats, the real Vicon file, resampling, bad input."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import solver
from solver.capture import Capture, combine, lowpass, resample_analog
from solver.io import read_bvh, read_csv, write_c3d, write_ft_csv, write_marker_csv
from solver.io.bvh import bvh_local_rotations

from helpers import SHARED_DATA

VICON = SHARED_DATA / "c3d" / "markers_analogs.c3d"


def float32_exact(rng, shape, scale):
    """Values whose millimetre form is exactly representable in float32 (C3D stores float32)."""
    return np.round(rng.normal(scale=scale, size=shape) * 1e3 * 64) / 64 / 1e3


def sample_capture(rng, T=40, m=4, k=3, apf=4):
    x = float32_exact(rng, (T, m, 3), 0.1)
    x[5, 1] = np.nan
    x[6:9, 2] = np.nan
    analog = np.round(rng.normal(size=(T * apf, k)) * 256) / 256
    return Capture(
        times=np.arange(T) / 100.0,
        rate=100.0,
        marker_names=[f"m{j}" for j in range(m)],
        markers=x,
        analog_names=["fx", "fy", "fz"][:k],
        analog=analog,
        analog_rate=100.0 * apf,
        analog_units=["N"] * k,
        source="sample",
    )


def test_c3d_round_trip_is_exact(tmp_path, rng):
    cap = sample_capture(rng)
    path = tmp_path / "take.c3d"
    write_c3d(path, cap)
    back = solver.read_capture(path)
    assert back.marker_names == cap.marker_names and back.analog_names == cap.analog_names
    assert back.rate == 100.0 and back.analog_rate == 400.0
    np.testing.assert_array_equal(np.isnan(back.markers), np.isnan(cap.markers))
    np.testing.assert_allclose(back.markers, cap.markers, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(back.analog, cap.analog)
    assert back.analog_units == ("N", "N", "N")
    np.testing.assert_allclose(back.analog_times[:5], np.arange(5) / 400.0)


def test_marker_csv_round_trip_is_exact(tmp_path, rng):
    cap = sample_capture(rng)
    path = tmp_path / "markers.csv"
    write_marker_csv(path, cap)
    back = read_csv(path)
    assert back.marker_names == cap.marker_names
    np.testing.assert_allclose(back.markers, cap.markers, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(back.times, cap.times)


def test_long_format_csv_and_stated_units(tmp_path):
    path = tmp_path / "long.csv"
    path.write_text("# units: cm\nframe,marker,x,y,z\n0,a,1,2,3\n0,b,4,5,6\n1,a,1.5,2,3\n")
    cap = read_csv(path, rate=50)
    assert cap.marker_names == ("a", "b")
    np.testing.assert_allclose(cap.markers[0], [[0.01, 0.02, 0.03], [0.04, 0.05, 0.06]])
    assert np.all(np.isnan(cap.markers[1, 1]))  # b missing in frame 1
    np.testing.assert_allclose(cap.times, [0, 0.02])


def test_force_torque_csv_units(tmp_path, rng):
    t = np.arange(50) / 1000.0
    w = rng.normal(size=(50, 6))
    path = tmp_path / "ft.csv"
    write_ft_csv(path, t, w, torque_units="N·mm")
    cap = read_csv(path)
    np.testing.assert_allclose(cap.analog, w, rtol=1e-12)  # N·mm read back as N·m
    assert cap.analog_rate == pytest.approx(1000.0)
    unstated = tmp_path / "nounits.csv"
    unstated.write_text("time,fx,fy,fz,tx,ty,tz\n0,1,2,3,4,5,6\n0.001,1,2,3,4,5,6\n")
    with pytest.raises(ValueError, match="nounits.csv: the units of force are not stated"):
        read_csv(unstated)
    assert read_csv(unstated, force_units="N", torque_units="N·mm").analog[0, 3] == pytest.approx(0.004)


def write_bvh(path, T, rng):
    """A 3-joint BVH (root with 6 channels, two rotating joints, an end site), angles in degrees."""
    angles = rng.uniform(-60, 60, size=(T, 3, 3))
    root_pos = rng.normal(scale=5, size=(T, 3))
    lines = [
        "HIERARCHY",
        "ROOT Hips",
        "{",
        "  OFFSET 0 0 0",
        "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
        "  JOINT Arm",
        "  {",
        "    OFFSET 0 10 0",
        "    CHANNELS 3 Zrotation Yrotation Xrotation",
        "    JOINT Hand",
        "    {",
        "      OFFSET 5 0 0",
        "      CHANNELS 3 Xrotation Zrotation Yrotation",
        "      End Site",
        "      {",
        "        OFFSET 0 0 2",
        "      }",
        "    }",
        "  }",
        "}",
        "MOTION",
        f"Frames: {T}",
        "Frame Time: 0.01",
    ]
    for t in range(T):
        vals = list(root_pos[t]) + list(angles[t, 0]) + list(angles[t, 1]) + list(angles[t, 2])
        lines.append(" ".join(f"{v:.6f}" for v in vals))
    path.write_text("\n".join(lines) + "\n")
    return np.round(root_pos, 6), np.round(angles, 6)


def test_bvh_hierarchy_and_angles(tmp_path, rng):
    path = tmp_path / "take.bvh"
    root_pos, angles = write_bvh(path, 20, rng)
    cap = read_bvh(path, scale=0.01, up="z")
    sk = cap.skeleton
    assert sk.names == ("Hips", "Arm", "Hand") and sk.parents.tolist() == [-1, 0, 1]
    np.testing.assert_allclose(sk.offsets, [[0, 0, 0], [0, 0.1, 0], [0.05, 0, 0]])
    assert sk.channels[1] == ("Zrotation", "Yrotation", "Xrotation")
    np.testing.assert_allclose(cap.channels[:, 6:9], angles[:, 1])
    assert cap.rate == pytest.approx(100.0)
    # Independent: scipy's intrinsic Euler rotations in each joint's channel order
    R = bvh_local_rotations(sk, cap.channels)
    for j, order in enumerate(("ZXY", "ZYX", "XZY")):
        np.testing.assert_allclose(
            R[:, j], Rotation.from_euler(order, angles[:, j], degrees=True).as_matrix(), atol=1e-12
        )
    R0, R1, R2 = (
        Rotation.from_euler(o, angles[:, j], degrees=True).as_matrix() for j, o in enumerate(("ZXY", "ZYX", "XZY"))
    )
    p_hand = root_pos * 0.01 + R0 @ [0, 0.1, 0] + (R0 @ R1) @ [0.05, 0, 0]
    p_end = p_hand + (R0 @ R1 @ R2) @ [0, 0, 0.02]
    np.testing.assert_allclose(cap.marker("Hand"), p_hand, atol=1e-12)
    np.testing.assert_allclose(cap.marker("Hand_end"), p_end, atol=1e-12)
    # y-up files turn into the z-up world: BVH (x, y, z) -> (x, -z, y)
    up = read_bvh(path, scale=0.01)
    np.testing.assert_allclose(up.marker("Hand"), p_hand[:, [0, 2, 1]] * [1, -1, 1], atol=1e-12)


@pytest.mark.skipif(not VICON.exists(), reason=f"shared C3D not found at {VICON}")
def test_real_vicon_file():
    cap = solver.read_capture(VICON)
    assert cap.rate == 100.0 and cap.markers.shape == (580, 51, 3)
    assert cap.analog_rate == 2000.0 and cap.analog.shape == (11600, 38)
    assert "Daphnee:WRIST" in cap.marker_names and cap.analog_names[0] == "Voltage.1"
    assert cap.meta["point_units"] == "mm" and cap.analog_units[0] == "V"
    wrist = cap.marker("Daphnee:WRIST")
    assert 0.1 < np.nanmedian(np.linalg.norm(wrist, axis=1)) < 3.0  # metres, not millimetres
    on_clock = resample_analog(cap)
    assert on_clock.shape == (580, 38) and np.all(np.isfinite(on_clock))
    # each resampled value is close to the mean of the analog samples around its frame (slow signals)
    ch = cap.analog[:, 0]
    window_means = np.array([ch[max(0, 20 * t - 10) : 20 * t + 10].mean() for t in range(580)])
    assert np.median(np.abs(on_clock[:, 0] - window_means)) < 0.05 * np.std(ch) + 1e-9


def test_resampling_keeps_slow_signals_and_removes_aliases():
    T, apf = 200, 20
    ta = np.arange(T * apf) / 2000.0
    slow = np.sin(2 * np.pi * 2.0 * ta)
    fast = np.sin(2 * np.pi * 730.0 * ta)  # far above 50 Hz Nyquist
    cap = Capture(
        times=np.arange(T) / 100.0,
        rate=100.0,
        analog_names=["slow", "fast"],
        analog=np.stack([slow, fast], 1),
        analog_rate=2000.0,
        source="tones",
    )
    out = resample_analog(cap)
    np.testing.assert_allclose(out[5:-5, 0], np.sin(2 * np.pi * 2.0 * cap.times[5:-5]), atol=2e-3)
    assert np.abs(out[5:-5, 1]).max() < 0.01


def test_lowpass_keeps_slow_signals_and_cuts_noise_as_its_response_says(rng):
    """A 1 Hz tone under white noise at 100 Hz through the 6 Hz low-pass: the tone passes (−6 dB at
    6 Hz, so 1 Hz loses < 0.1 %), and the noise's variance falls by the filter's power gain, the
    mean of |H(f)|² over 0..Nyquist of the same sections from scipy's frequency response (run
    forward and back: |H|⁴ of one pass); at or above Nyquist, and for fewer than 20 samples, the
    signal comes back as it was."""
    from scipy.signal import butter, sosfreqz

    T, rate, cutoff = 20_000, 100.0, 6.0
    tone = 0.01 * np.sin(2 * np.pi * 1.0 * np.arange(T) / rate)[:, None] * np.ones((1, 3))
    noise = rng.normal(scale=2e-4, size=(T, 3))
    np.testing.assert_allclose(lowpass(tone, rate, cutoff)[200:-200], tone[200:-200], atol=1e-5)
    _, h = sosfreqz(butter(2, cutoff, fs=rate, output="sos"), worN=8192, fs=rate)
    ratio = lowpass(noise, rate, cutoff)[200:-200].var() / noise[200:-200].var()
    assert abs(ratio / np.mean(np.abs(h) ** 4) - 1) < 0.08, ratio
    assert lowpass(noise, rate, 50.0) is noise
    np.testing.assert_array_equal(lowpass(noise[:19], rate, cutoff), noise[:19])


def test_combine_with_offset_and_mismatched_spans(rng):
    motion = Capture(
        times=np.arange(100) / 100.0,
        rate=100.0,
        marker_names=["a"],
        markers=rng.normal(size=(100, 1, 3)),
        source="motion.c3d",
    )
    sensor = Capture(
        times=np.arange(400) / 400.0,
        rate=400.0,
        analog_names=["fz"],
        analog=rng.normal(size=(400, 1)),
        analog_rate=400.0,
        source="ft.csv",
    )
    both = combine(motion, sensor, time_offset=0.05)
    assert both.analog_start == pytest.approx(0.05)
    # the motion frames before the sensor starts (0.00-0.04 s) are cut, and said; the rest keep theirs
    np.testing.assert_allclose(both.times, motion.times[5:])
    np.testing.assert_array_equal(both.markers, motion.markers[5:])
    assert any("cut to frames 5..99" in i for i in both.issues), both.issues
    assert np.isfinite(resample_analog(both)).all()
    with pytest.raises(ValueError, match="ft.csv .* and motion.c3d .* do not overlap"):
        combine(motion, sensor, time_offset=5.0)


def _zero_param(buf, name):
    """Zero the data of a C3D parameter in place: int8 name length, int8 group, name, int16 offset,
    int8 type, int8 ndims, dims, then the data."""
    at = bytes(buf).find(name, 512)
    if at < 0 or buf[at - 2] != len(name):
        return
    p = at + len(name) + 2
    size, ndims = abs(np.int8(buf[p]).item()), buf[p + 1]
    dims = list(buf[p + 2 : p + 2 + ndims])
    p += 2 + ndims
    count = int(np.prod(dims)) if dims else 1
    buf[p : p + size * count] = bytes(size * count)


def test_bad_files_give_clear_errors(tmp_path, rng):
    good = tmp_path / "good.c3d"
    write_c3d(good, sample_capture(rng))
    data = good.read_bytes()
    truncated = tmp_path / "truncated.c3d"
    truncated.write_bytes(data[: len(data) // 2 + 100])
    with pytest.raises(ValueError, match="truncated.c3d: .*(truncated|damaged)"):
        solver.read_capture(truncated)
    corrupt = tmp_path / "corrupt.c3d"
    corrupt.write_bytes(bytes(rng.integers(0, 256, size=3000, dtype=np.uint8)))
    with pytest.raises(ValueError, match="corrupt.c3d"):
        solver.read_capture(corrupt)
    zero = bytearray(data)
    first = int.from_bytes(zero[6:8], "little")
    zero[8:10] = (first - 1).to_bytes(2, "little")  # last frame before the first
    for name in (b"ACTUAL_END_FIELD", b"FRAMES"):  # and the parameters that agree
        _zero_param(zero, name)
    (tmp_path / "zero.c3d").write_bytes(bytes(zero))
    with pytest.raises(ValueError, match="zero.c3d: .*zero frames"):
        solver.read_capture(tmp_path / "zero.c3d")
    huge = bytearray(data)
    huge[8:10] = (60000).to_bytes(2, "little")  # declares far more than it holds
    (tmp_path / "huge.c3d").write_bytes(bytes(huge))
    with pytest.raises(ValueError, match="huge.c3d: .*(declares|truncated)"):
        solver.read_capture(tmp_path / "huge.c3d")
    back = tmp_path / "back.csv"
    back.write_text("time,a_x,a_y,a_z\n0,1,2,3\n0.02,1,2,3\n0.01,1,2,3\n")
    with pytest.raises(ValueError, match="back.csv: times are not strictly increasing at row 4"):
        read_csv(back, units="mm")
    text = tmp_path / "notes.txt"
    text.write_text("hello\nworld\n")
    with pytest.raises(ValueError, match="notes.txt: .*not a capture CSV"):
        solver.read_capture(text)
    with pytest.raises(ValueError, match="missing.c3d: no such capture file"):
        solver.read_capture(tmp_path / "missing.c3d")
    bvh = tmp_path / "short.bvh"
    write_bvh(bvh, 10, rng)
    bvh.write_text(bvh.read_text().replace("Frames: 10", "Frames: 5000"))
    with pytest.raises(ValueError, match="short.bvh: declares 5000 frames but holds 10"):
        solver.read_capture(bvh)


def test_flat_lined_sensor_channel_is_flagged(tmp_path, rng):
    cap = sample_capture(rng, T=100, apf=10)
    cap.analog[200:500, 2] = cap.analog[:, 2].max()  # saturated for 0.3 s
    path = tmp_path / "sat.c3d"
    write_c3d(path, cap)
    back = solver.read_capture(path)
    assert any("'fz' is saturated" in s and "sat.c3d" in s for s in back.issues), back.issues
    assert not any("'fx'" in s for s in back.issues)


@pytest.mark.parametrize("analog_rate", [1200.0, 1500.0, 2000.0, 2500.0])
def test_analog_resampled_to_the_motion_clock_to_its_last_frame(analog_rate):
    """A 7 Hz sine sampled at 1200-2500 Hz over exactly the motion's span (0-1.598 s at 500 Hz) comes
    out on every motion frame as the sine there, the last one too (its time within a clock's round-off
    of the last analog sample's), whether the rates' ratio is whole (4) or not (2.4, 3, 5)."""
    t = np.arange(800) / 500.0
    n = int(round(t[-1] * analog_rate)) + 1
    ta = np.arange(n) / analog_rate
    cap = Capture(
        times=t,
        rate=500.0,
        analog_names=["x"],
        analog=np.sin(2 * np.pi * 7 * ta)[:, None],
        analog_rate=analog_rate,
        source="sine",
    )
    got = resample_analog(cap)[:, 0]
    assert np.isfinite(got).all()
    want = np.sin(2 * np.pi * 7 * t)
    np.testing.assert_allclose(got[2:-2], want[2:-2], atol=2e-3)
    np.testing.assert_allclose(got, want, atol=1e-2)  # the filter's ends: the signal extended along a line
