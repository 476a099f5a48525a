"""C3D reading: every shared sample against an independent raw reading of its own bytes, the quirks
each sample shows, files written byte by byte for what no sample has, and damaged variants."""

import struct

import numpy as np
import pytest

import solver
from solver.errors import IcapError

from helpers import SHARED_DATA
from support.c3d_raw import RawC3D, write_raw_c3d

SAMPLES = SHARED_DATA / "c3d" / "samples"
FILES = sorted(SAMPLES.glob("*.c3d")) + [SHARED_DATA / "c3d" / "markers_analogs.c3d"]
have_samples = pytest.mark.skipif(not SAMPLES.is_dir(), reason=f"shared C3D samples not found at {SAMPLES}")
_UNIT = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "": 1e-3}


def sample(name):
    path = SAMPLES / f"{name}.c3d"
    if not path.exists():
        pytest.skip(f"shared C3D sample not found at {path}")
    return path


def has_issue(cap, *words):
    return any(all(w.lower() in s.lower() for w in words) for s in cap.issues)


def unique(labels):
    """A repeated label gets _2, _3, ... in order of appearance."""
    return [lab if labels[:j].count(lab) == 0 else f"{lab}_{labels[:j].count(lab) + 1}" for j, lab in enumerate(labels)]


@have_samples
@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_sample_matches_its_own_parameters(path):
    raw = RawC3D(path)
    h = raw.header
    cap = solver.read_capture(path)
    T = h["last"] - h["first"] + 1
    assert len(cap.times) == T
    assert cap.rate == pytest.approx(h["rate"], rel=1e-6)
    if raw.get("POINT", "RATE"):
        assert cap.rate == pytest.approx(raw.get("POINT", "RATE")[0], rel=1e-6)
    m = h["points"]
    labels = raw.labels("POINT")[:m]
    names = list(cap.marker_names) + list(cap.model_outputs)
    # every stated label is there (a repeat with _2, _3, ...), markers in the file's order
    expected = unique(labels)
    assert sorted(names) == sorted(expected)
    assert [n for n in expected if n in cap.marker_names] == list(cap.marker_names)
    units = (raw.get("POINT", "UNITS") or [""])[0]
    assert cap.meta["point_units"] == (units.lower() or "mm")
    k = h["analog_words"] // h["apf"] if h["apf"] else 0
    assert cap.analog.shape == (T * h["apf"], k)
    a_labels = unique(raw.labels("ANALOG")[:k])
    assert list(cap.analog_names[: len(a_labels)]) == a_labels
    assert list(cap.analog_units) == ((raw.get("ANALOG", "UNITS") or []) + [""] * k)[:k]
    if k:
        assert cap.analog_rate == pytest.approx(h["apf"] * h["rate"])
        stated = raw.get("ANALOG", "RATE")
        if stated and abs(stated[0] - h["apf"] * h["rate"]) > 1e-3:
            assert has_issue(cap, "ANALOG:RATE")
    stated_frames = raw.get("POINT", "FRAMES")
    if stated_frames and stated_frames[0] != T:
        assert has_issue(cap, "POINT:FRAMES")
    _values_match(raw, cap, T, m, k, units)


def _values_match(raw, cap, T, m, k, units):
    """A marker sample and an analog sample decoded by the raw reader equal the Capture's."""
    scale = _UNIT[units.lower()]
    marker_cols = {n: j for j, n in enumerate(cap.marker_names)}
    labels = raw.labels("POINT")[:m]
    checked = 0
    for j, lab in enumerate(labels):
        if lab not in marker_cols or labels.count(lab) > 1:
            continue
        for t in range(0, T, max(1, T // 7)):
            x, y, z, word = raw.point_sample(t, j)
            word = int(word) - 65536 if raw.is_float and word > 32767 else int(word)
            got = cap.markers[t, marker_cols[lab]]
            if word < 0 or (x, y, z) == (0, 0, 0):
                assert np.all(np.isnan(got))
            else:
                np.testing.assert_allclose(got, np.array([x, y, z]) * scale, rtol=1e-6, atol=1e-9)
                checked += 1
        if checked > 20:
            break
    if k:
        off = (raw.get("ANALOG", "OFFSET") or [0]) * k
        sc = (raw.get("ANALOG", "SCALE") or [1]) + [1] * k
        gen = (raw.get("ANALOG", "GEN_SCALE") or [1])[0]
        for c in range(0, k, max(1, k // 5)):
            v = raw.analog_raw(T // 2, 0, c)
            o = off[c] if len(raw.get("ANALOG", "OFFSET") or []) > 1 else off[0]
            assert cap.analog[(T // 2) * raw.header["apf"], c] == pytest.approx(
                (v - o) * sc[c] * gen, rel=1e-6, abs=1e-9
            )


@have_samples
def test_analog_only_and_marker_only_files():
    emg = solver.read_capture(sample("sample_00_Cometa_Systems_EMG_Data_Cometa"))
    assert emg.markers.shape == (199, 0, 3) and emg.analog.shape == (199 * 200, 24)
    assert emg.analog_rate == 2000.0 and emg.analog_units[0] == "uV"
    dance = solver.read_capture(sample("sample_13_Dance1"))
    assert dance.markers.shape[1] == 40 and np.isfinite(dance.markers).all()
    basket = solver.read_capture(sample("sample_34_Basketball"))  # Xsens: scalar ANALOG:OFFSET, no channels
    assert basket.analog.shape == (0, 0) and basket.markers.shape == (774, 64, 3)


@have_samples
def test_lenient_parsing_reads_with_issues():
    walk = solver.read_capture(sample("sample_06_newwalk"))  # "mm\0\0"
    assert walk.meta["point_units"] == "mm" and 0.3 < np.nanmedian(np.abs(walk.markers)) < 3
    assert has_issue(walk, "labels repeated") and "RKNE_2" in walk.marker_names
    big = solver.read_capture(sample("sample_33_bigparlove"))  # parameters declared twice
    assert has_issue(big, "declared twice") and big.markers.shape[0] == 323
    evart = solver.read_capture(sample("sample_11_evart"))  # header vs ANALOG:RATE
    assert has_issue(evart, "ANALOG:RATE", "1000") and evart.analog_rate == 1020.0
    assert has_issue(evart, "ANALOG:SCALE", "24", "28")
    emg = solver.read_capture(sample("sample_30_emgwl"))
    assert len(emg.times) == 501 and has_issue(emg, "first frame is 0")


@have_samples
def test_gaps_invalid_samples_and_model_outputs():
    qtm = solver.read_capture(sample("sample_26_Capture0002"))
    raw = RawC3D(sample("sample_26_Capture0002"))
    gaps = [(t, j) for t in range(0, 661, 50) for j in range(18) if raw.point_sample(t, j)[:3] == (0, 0, 0)]
    assert gaps and all(np.isnan(qtm.markers[t, j]).all() for t, j in gaps)
    assert np.nanmin(np.linalg.norm(qtm.markers, axis=-1)) > 0.01  # nothing left at the origin
    golf = solver.read_capture(sample("sample_16_golf"))
    assert np.isnan(golf.markers).all() and has_issue(golf, "every marker sample")
    vicon = solver.read_capture(sample("sample_23_Vicon_analysis"))
    angles = RawC3D(sample("sample_23_Vicon_analysis")).get("POINT", "ANGLES")
    assert set(angles) <= set(vicon.model_outputs) and not set(angles) & set(vicon.marker_names)
    knee = vicon.model_outputs["LKneeAngles"]
    assert knee.kind == "ANGLE" and knee.unit == "deg" and knee.values.shape == (694, 3)
    assert 20 < np.nanmax(np.abs(knee.values)) < 180  # degrees, not metres
    assert vicon.model_outputs["LHipForce"].kind == "FORCE"
    assert "C7" in vicon.marker_names and len(vicon.marker_names) + len(vicon.model_outputs) == 89


@have_samples
def test_events_from_the_event_group_and_the_header():
    vicon = solver.read_capture(sample("sample_23_Vicon_analysis"))
    assert len(vicon.events) == 17
    assert vicon.events[0] == ("foot strike", pytest.approx(1.625), "Right")
    assert all(a.time <= b.time for a, b in zip(vicon.events, vicon.events[1:]))
    gait = solver.read_capture(sample("sample_01_Eb015pi"))  # header events only
    assert [e.label for e in gait.events] == ["RIC", "RHS", "RTO"]
    assert gait.events[1].time == pytest.approx(5.4, abs=1e-5)


def _params(m_labels, k=0, extra=None, units="mm", scale=None):
    p = {("POINT", "USED"): (2, [], [len(m_labels)]), ("POINT", "UNITS"): (-1, [len(units)], [units])}
    chunks = [m_labels[i : i + 255] for i in range(0, len(m_labels), 255)] or [[]]
    for i, chunk in enumerate(chunks):
        width = max([8] + [len(s) for s in chunk])
        p[("POINT", "LABELS" if i == 0 else f"LABELS{i + 1}")] = (-1, [width, len(chunk)], chunk)
    if scale is not None:
        p[("POINT", "SCALE")] = (4, [], [scale])
    if k:
        p[("ANALOG", "USED")] = (2, [], [k])
        p[("ANALOG", "LABELS")] = (-1, [4, k], [f"ch{i}" for i in range(k)])
    p.update(extra or {})
    return p


def test_more_than_255_labels_duplicates_and_integer_scale(tmp_path):
    m, T = 300, 3
    labels = [f"m{j}" for j in range(m)]
    labels[7] = "m3"  # a repeated label
    rng = np.random.default_rng(3)
    pts = [[(int(a), int(b), int(c), 5) for a, b, c in rng.integers(-3000, 3000, (m, 3))] for _ in range(T)]
    path = tmp_path / "many.c3d"
    write_raw_c3d(path, pts, [], _params(labels, scale=0.25), scale=0.25, rate=100.0)
    cap = solver.read_capture(path)
    assert len(cap.marker_names) == m and cap.marker_names[299] == "m299" and cap.marker_names[255] == "m255"
    assert cap.marker_names[7] == "m3_2" and has_issue(cap, "repeated", "m3")
    np.testing.assert_allclose(cap.markers[1, 299], np.array(pts[1][299][:3]) * 0.25e-3)


def test_unsigned_analog_with_offset_written_signed(tmp_path):
    # ANALOG:FORMAT UNSIGNED, counts 0..65535 around 32768; OFFSET stored as int16 -32768 (= 32768 unsigned)
    counts = np.array([[32768, 40000], [0, 65535], [32769, 32767]])
    extra = {
        ("ANALOG", "FORMAT"): (-1, [8], ["UNSIGNED"]),
        ("ANALOG", "OFFSET"): (2, [2], [-32768, -32768]),
        ("ANALOG", "SCALE"): (4, [2], [0.001, 0.002]),
        ("ANALOG", "GEN_SCALE"): (4, [], [1.0]),
    }
    path = tmp_path / "unsigned.c3d"
    write_raw_c3d(
        path, [[(1, 2, 3, 0)]] * 3, counts.tolist(), _params(["a"], k=2, extra=extra, scale=1.0), scale=1.0, rate=10.0
    )
    cap = solver.read_capture(path)
    np.testing.assert_allclose(cap.analog, (counts - 32768) * np.array([0.001, 0.002]))


def test_float_residual_words(tmp_path):
    valid = struct.pack("<3ff", 10.0, 20.0, 30.0, 0x0203)  # camera 2, residual 3
    unsigned_invalid = struct.pack("<3ff", 10.0, 20.0, 30.0, 65535.0)  # the word -1 written unsigned
    raw_bytes = struct.pack("<3fhh", 10.0, 20.0, 30.0, 0x0105, 0)  # the word's bytes, not a float
    raw_invalid = struct.pack("<3fhh", 10.0, 20.0, 30.0, -1, -1)
    path = tmp_path / "resid.c3d"
    write_raw_c3d(
        path,
        [[valid, unsigned_invalid, raw_bytes, raw_invalid]] * 2,
        [],
        _params(["a", "b", "c", "d"]),
        scale=-1.0,
        rate=50.0,
    )
    cap = solver.read_capture(path)
    np.testing.assert_allclose(cap.markers[:, 0], [[0.01, 0.02, 0.03]] * 2)
    assert np.isnan(cap.markers[:, 1]).all() and np.isnan(cap.markers[:, 3]).all()
    np.testing.assert_allclose(cap.markers[:, 2], [[0.01, 0.02, 0.03]] * 2)
    assert has_issue(cap, "raw bytes")


def test_event_group_written_byte_by_byte(tmp_path):
    extra = {
        ("EVENT", "USED"): (2, [], [2]),
        ("EVENT", "LABELS"): (-1, [6, 2], ["strike", "off"]),
        ("EVENT", "CONTEXTS"): (-1, [5, 2], ["Left", "Right"]),
        ("EVENT", "TIMES"): (4, [2, 2], [1.0, 2.5, 0.0, 0.25]),
    }
    path = tmp_path / "events.c3d"
    write_raw_c3d(path, [[(1.0, 2.0, 3.0, 0.0)]] * 4, [], _params(["a"], extra=extra), scale=-1.0, rate=10.0)
    cap = solver.read_capture(path)
    assert cap.events == [("off", 0.25, "Right"), ("strike", 62.5, "Left")]


# ---- damaged files: a clear IcapError naming the file, never another exception -------------------------


@pytest.fixture
def good_c3d(tmp_path, rng):
    cap = solver.Capture(
        times=np.arange(30) / 100.0,
        rate=100.0,
        marker_names=["a", "b"],
        markers=rng.normal(size=(30, 2, 3)),
        analog_names=["fz"],
        analog=rng.normal(size=(120, 1)),
        analog_rate=400.0,
        source="good",
    )
    path = tmp_path / "good.c3d"
    solver.io.write_c3d(path, cap)
    return path


def _variant(tmp_path, data, name, edits):
    buf = bytearray(data)
    for at, value in edits:
        buf[at : at + len(value)] = value
    path = tmp_path / name
    path.write_bytes(bytes(buf))
    return path


@pytest.mark.parametrize(
    "name, edits, match",
    [
        ("key.c3d", [(1, b"\x51")], "not a C3D file"),
        ("parblock.c3d", [(0, b"\xf0")], "parameter section|outside the file"),
        ("processor.c3d", [(512 + 3, b"\x99")], "processor type"),
        ("datablock.c3d", [(16, struct.pack("<H", 60000))], "data at block|outside the file"),
        ("points.c3d", [(2, struct.pack("<H", 30000))], "declares .* truncated"),
        ("analog.c3d", [(4, struct.pack("<H", 64000)), (18, struct.pack("<H", 16000))], "declares .* truncated"),
        ("frames.c3d", [(8, struct.pack("<H", 65000))], "declares .* truncated"),
    ],
)
def test_damaged_headers_give_clear_errors(tmp_path, good_c3d, name, edits, match):
    path = _variant(tmp_path, good_c3d.read_bytes(), name, edits)
    with pytest.raises(IcapError, match=f"{name}: .*({match})"):
        solver.read_capture(path)


def test_unusable_header_rate_falls_back_to_point_rate(tmp_path, good_c3d):
    path = _variant(tmp_path, good_c3d.read_bytes(), "rate.c3d", [(20, struct.pack("<f", float("nan")))])
    cap = solver.read_capture(path)
    assert cap.rate == 100.0 and has_issue(cap, "rate.c3d", "frame rate nan is unusable", "POINT:RATE")


@pytest.mark.parametrize("value", [0.0, 1e9, float("inf")])
def test_zero_or_absurd_scale_is_an_error(tmp_path, good_c3d, value):
    data = bytearray(good_c3d.read_bytes())
    at = data.find(b"SCALE", 512)  # POINT:SCALE is the first SCALE (POINT group first)
    p = at + 5 + 2 + 2  # name, offset, type and ndims
    data[p : p + 4] = struct.pack("<f", value)
    data[12:16] = struct.pack("<f", value)
    path = tmp_path / "scale.c3d"
    path.write_bytes(bytes(data))
    with pytest.raises(IcapError, match="scale.c3d: .*scale is"):
        solver.read_capture(path)


def test_truncated_and_one_frame_short(tmp_path, good_c3d):
    data = good_c3d.read_bytes()
    raw = RawC3D(good_c3d)
    start = 512 * (raw.header["data_block"] - 1)
    frame = (4 * 2 + 4) * 4
    short = tmp_path / "short.c3d"
    short.write_bytes(data[: start + 29 * frame + 10])  # the last frame cut
    cap = solver.read_capture(short)
    assert len(cap.times) == 29 and has_issue(cap, "one fewer")
    cut = tmp_path / "cut.c3d"
    cut.write_bytes(data[: start + 10 * frame])
    with pytest.raises(IcapError, match="cut.c3d: .*truncated"):
        solver.read_capture(cut)
    tiny = tmp_path / "tiny.c3d"
    tiny.write_bytes(data[:300])
    with pytest.raises(IcapError, match="tiny.c3d: not a C3D file"):
        solver.read_capture(tiny)


def test_random_damage_never_escapes_as_another_exception(tmp_path, good_c3d, rng):
    data = good_c3d.read_bytes()
    raw = RawC3D(good_c3d)
    end = 512 * (raw.header["data_block"] - 1)
    path = tmp_path / "flipped.c3d"
    for _ in range(300):
        buf = bytearray(data)
        for at in rng.integers(0, end, size=rng.integers(1, 4)):
            buf[at] = rng.integers(0, 256)
        path.write_bytes(bytes(buf))
        try:
            cap = solver.read_capture(path)
        except IcapError as e:
            assert "flipped.c3d" in str(e)
        else:
            assert cap.markers.ndim == 3


def test_scalar_offset_and_model_outputs_without_type_groups(tmp_path):
    extra = {
        ("ANALOG", "OFFSET"): (2, [], [100]),
        ("ANALOG", "SCALE"): (4, [2], [0.5, 2.0]),
        ("POINT", "ANGLES"): (-1, [12, 1], ["RWristAngle"]),
        ("POINT", "ANGLE_UNITS"): (-1, [3], ["deg"]),
    }
    path = tmp_path / "xsens.c3d"
    write_raw_c3d(
        path,
        [[(1.0, 2.0, 3.0, 0.0), (30.0, -5.0, 2.0, 0.0)]] * 2,
        [[110.0, 90.0]] * 2,
        _params(["a", "RWristAngle"], k=2, extra=extra),
        scale=-1.0,
        rate=10.0,
    )
    cap = solver.read_capture(path)
    np.testing.assert_allclose(cap.analog, [[5.0, -20.0]] * 2)
    assert has_issue(cap, "ANALOG:OFFSET has 1 values for 2", "used for all")
    assert cap.marker_names == ("a",) and cap.model_outputs["RWristAngle"].kind == "ANGLE"
    np.testing.assert_allclose(cap.model_outputs["RWristAngle"].values, [[30.0, -5.0, 2.0]] * 2)
    assert cap.model_outputs["RWristAngle"].unit == "deg"


def test_utf8_labels_are_read_as_written(tmp_path, rng):
    """C3D strings are ASCII by the spec, but ezc3d writes labels as UTF-8: 'Zeigefinger_mittä' reads
    as itself (latin-1 would give 'Zeigefinger_mittÃ¤'); a label that is not UTF-8 stays latin-1."""
    cap = solver.Capture(
        times=np.arange(10) / 100.0,
        rate=100.0,
        marker_names=["Zeigefinger_mitte_", "Daumen_aussen"],
        markers=rng.normal(size=(10, 2, 3)),
        source="utf8",
    )
    path = tmp_path / "labels.c3d"
    solver.io.write_c3d(path, cap)
    raw = path.read_bytes()
    for old, new in (
        (b"Zeigefinger_mitte_", "Zeigefinger_mittä".encode()),
        (b"Daumen_aussen", "Daumen_au\xdfen".encode("latin-1")),
    ):
        assert raw.count(old) == 1 and len(new) <= len(old)
        raw = raw.replace(old, new + b" " * (len(old) - len(new)))
    path.write_bytes(raw)
    back = solver.read_capture(path)
    assert list(back.marker_names) == ["Zeigefinger_mittä", "Daumen_außen"]
    np.testing.assert_allclose(back.markers, cap.markers, rtol=1e-6)
