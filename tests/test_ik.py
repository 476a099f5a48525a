"""Marker IK, marker sets and calibration, and contacts from force/torque data, on synthetic captures
made with the solver's own forward kinematics (an independent path: FK is checked against finite
differences and closed forms in test_kinematics)."""

import numpy as np
import pytest

import solver
from solver.capture import Capture
from solver.markerset import marker_positions
from solver.sensor import centre_of_pressure
from solver.spatial import make_transform, rotation_about_axis, twist_exp


def smooth_motion(hand, T, rate, rng):
    t = np.arange(T) / rate
    lo, hi = hand.limits.T
    ph = rng.uniform(0, 2 * np.pi, hand.n)
    fr = rng.uniform(0.3, 1.5, hand.n)
    theta = (lo + hi) / 2 + 0.3 * (hi - lo) * np.sin(2 * np.pi * fr * t[:, None] + ph)
    root = twist_exp(
        np.stack([0.3 * np.sin(t), 0.2 * np.cos(0.7 * t), 0.1 * t, 0.1 * np.sin(t), 0.05 * t, 0.02 * np.cos(t)], 1)
    )
    return t, theta, root


@pytest.fixture(scope="module")
def setup():
    hand = solver.default_hand()
    ms = solver.default_marker_set(hand)
    rng = np.random.default_rng(3)
    t, theta, root = smooth_motion(hand, 1500, 500.0, rng)
    clean = marker_positions(hand, ms, theta, root)
    return hand, ms, rng, t, theta, root, clean


def test_default_marker_set_has_25_markers_on_the_hand(setup):
    hand, ms, *_ = setup
    assert len(ms.names) == 25
    ms.check(hand)


def test_ik_recovers_joint_angles_within_half_a_degree(setup):
    hand, ms, rng, t, theta, root, clean = setup
    noisy = clean + rng.normal(scale=1e-4, size=clean.shape)  # 0.1 mm
    cap = Capture(times=t, rate=500.0, marker_names=ms.names, markers=noisy, source="synthetic")
    res = solver.solve_ik(hand, ms, cap)
    assert res.success, res.message
    rms_deg = np.degrees(np.sqrt(np.mean((res.theta - theta) ** 2)))
    assert rms_deg < 0.5, rms_deg
    assert np.median(res.residual_mm) < 0.2
    np.testing.assert_allclose(res.root[:, :3, 3], root[:, :3, 3], atol=2e-3)


def test_ik_with_missing_markers_solves_or_flags_every_frame(setup):
    hand, ms, rng, t, theta, _root, clean = setup
    x = clean + rng.normal(scale=1e-4, size=clean.shape)
    x[rng.random(x.shape[:2]) < 0.10] = np.nan  # 10 % of samples
    gone = ms.names.index("index_distal")
    x[200:700, gone] = np.nan  # one marker for a second
    x[900:905, :20] = np.nan  # too few markers: flagged
    cap = Capture(times=t, rate=500.0, marker_names=ms.names, markers=x, source="gappy")
    res = solver.solve_ik(hand, ms, cap)
    assert np.all(np.isfinite(res.theta)) and np.all(np.isfinite(res.root))
    assert set(range(900, 905)) <= set(res.flagged_frames.tolist())
    assert "frames flagged" in res.message and "900" in res.message
    ok = ~res.flagged
    err = np.degrees(np.sqrt(np.mean((res.theta[ok] - theta[ok]) ** 2)))
    assert err < 1.0, err
    # every frame is either within residual or flagged
    assert np.all(res.flagged | (res.residual_mm <= 5.0))


def test_marker_set_json_and_calibration(tmp_path, setup):
    hand, ms, rng, *_ = setup
    path = tmp_path / "markers.json"
    solver.save_marker_set(ms, path, model=hand)
    back = solver.load_marker_set(path, model=hand)
    assert back.names == ms.names and back.links == ms.links
    np.testing.assert_array_equal(back.offsets, ms.offsets)
    # a static span in the design posture; the marker set's offsets are off by a few mm
    T_true = make_transform(rotation_about_axis([0.2, 1, 0.3], 0.7), [0.1, -0.2, 0.9])
    static = marker_positions(hand, ms, np.zeros((30, hand.n)), np.broadcast_to(T_true, (30, 4, 4)))
    static = static + rng.normal(scale=1e-4, size=static.shape)
    cap = Capture(times=np.arange(30) / 500, rate=500.0, marker_names=ms.names, markers=static, source="static")
    rough = solver.MarkerSet(ms.names, ms.links, ms.offsets + rng.normal(scale=0.003, size=ms.offsets.shape))
    calibrated, T_fit = solver.calibrate_marker_set(hand, rough, cap, frames=slice(0, 30))
    # the offsets are recovered up to the rigid ambiguity fixed by the rough set's fit: positions match
    pred = marker_positions(hand, calibrated, np.zeros(hand.n), T_fit)
    np.testing.assert_allclose(pred, static.mean(axis=0), atol=1e-9)
    assert np.abs(calibrated.offsets - ms.offsets).max() < 0.01


def test_marker_set_errors(tmp_path, setup):
    hand, ms, *_ = setup
    cap = Capture(times=[0.0], rate=100.0, marker_names=["a", "b"], source="other.c3d")
    with pytest.raises(ValueError, match="other.c3d: the capture has no marker named 'wrist_radial'"):
        solver.solve_ik(hand, ms, cap)
    bad = tmp_path / "v9.json"
    bad.write_text('{"format": "icap.MarkerSet", "version": 9, "markers": []}')
    with pytest.raises(ValueError, match="v9.json: marker set version 9 is not supported"):
        solver.load_marker_set(bad)


def test_centre_of_pressure_of_a_point_force(rng):
    h = 0.012
    p = np.array([0.0123, -0.0071, h])
    f = np.array([[0.3, -0.2, -1.5], [1.0, 0.5, -4.0], [0.0, 0.0, -0.02]])
    w = np.concatenate([f, np.cross(p, f)], axis=1)
    w[:, 3:] += rng.normal(scale=1e-6, size=(3, 3))  # sensor torque noise
    cop = centre_of_pressure(w, h, min_normal_force=0.05)
    np.testing.assert_allclose(cop[:2], [p, p], atol=5e-4)
    assert np.all(np.isnan(cop[2]))  # 0.02 N: not located


def test_contact_tracks_from_a_sensor_under_the_index_fingertip():
    hand = solver.default_hand()
    T = 60
    theta = np.tile(np.mean(hand.limits, axis=1), (T, 1))
    frames = solver.forward_kinematics(hand, theta[0])
    link, tip = solver.fingertips(hand)[1]
    r_tip = solver.transform_points(frames[link], tip)
    # a sensor 8 mm below the fingertip, tilted; its top plate passes through the fingertip point
    R = rotation_about_axis([1, 0.3, 0], 0.2)
    h = 0.008
    pose = make_transform(R, r_tip - R @ [0.002, -0.001, h])
    p_s = np.array([0.002, -0.001, h])
    f_s = np.zeros((T, 3))
    f_s[20:] = [0.1, 0.05, -1.2]  # finger presses down
    wrench = np.concatenate([f_s, np.cross(p_s, f_s)], axis=1)
    cap = Capture(
        times=np.arange(T) / 500,
        rate=500.0,
        analog_names=solver.io.FT_CHANNELS,
        analog=wrench,
        analog_rate=500.0,
        source="ft",
    )
    (track,) = solver.contact_tracks(hand, cap, [solver.ForceSensor("plate", pose, plate_height=h)], theta)
    assert hand.names[track.link] == hand.names[link]
    np.testing.assert_allclose(track.forces[25], -(R @ f_s[25]), atol=1e-12)  # force ON the hand
    np.testing.assert_allclose(track.points[25], r_tip, atol=1e-9)
    assert np.all(np.isnan(track.points[:20]))


def test_lm_steps_only_lower_the_cost_and_reach_scipys_optimum(setup):
    """Levenberg–Marquardt from the rest posture: every frame's cost never rises from one iteration
    to the next (step acceptance), and after 40 the cost is that of least_squares (trf, bounds = the
    joint limits) from the same start, with a residual written independently from forward_kinematics."""
    from scipy.optimize import least_squares

    from solver.ik import _lm, _Problem, _start
    from solver.spatial import rigid_fit

    hand, ms, rng, _t, theta, _root, clean = setup
    frames = np.array([10, 400, 900, 1300])
    x = clean[frames] + rng.normal(scale=1e-4, size=clean[frames].shape)
    prob = _Problem.build(hand, ms.links, ms.offsets)
    rest = np.tile(prob.rest, (len(frames), 1))
    nominal = marker_positions(hand, ms, prob.rest)
    root0 = rigid_fit(np.broadcast_to(nominal, x.shape), x)
    seen = np.ones(x.shape[:2], bool)
    fit = _start(prob, x, seen, rest, root0)
    costs = [fit.cost.copy()]
    for _ in range(40):
        fit.step[:] = np.inf
        _lm(prob, x, seen, fit, 1)
        costs.append(fit.cost.copy())
    costs = np.array(costs)
    assert np.all(np.diff(costs, axis=0) <= 1e-18)
    links = np.array(ms.links)
    lo, hi = hand.limits.T
    for k, f in enumerate(frames):

        def fun(p, k=k):
            T = twist_exp(p[:6]) @ root0[k]
            fr = solver.forward_kinematics(hand, p[6:], T)
            on = np.where(links[:, None, None] >= 0, fr[np.maximum(links, 0)], T[None])
            return (np.einsum("kij,kj->ki", on[:, :3, :3], ms.offsets) + on[:, :3, 3] - x[k]).ravel()

        sol = least_squares(
            fun,
            np.r_[np.zeros(6), prob.rest],
            bounds=(np.r_[np.full(6, -np.inf), lo], np.r_[np.full(6, np.inf), hi]),
            xtol=1e-12,
            ftol=1e-12,
        )
        assert costs[-1, k] <= 1.01 * np.sum(sol.fun**2) + 1e-12, (f, costs[-1, k], np.sum(sol.fun**2))
        assert np.degrees(np.abs(fit.theta[k] - theta[f]).max()) < 2.0


def test_a_jumping_marker_is_dropped_listed_and_its_frames_flagged(setup):
    hand, ms, rng, t, theta, _root, clean = setup
    x = clean + rng.normal(scale=1e-4, size=clean.shape)
    k = ms.names.index("index_middle")
    x[600:620, k] += (0.0, 0.03, 0.0)  # knocked 3 cm sideways
    cap = Capture(times=t, rate=500.0, marker_names=ms.names, markers=x, source="bumped")
    res = solver.solve_ik(hand, ms, cap)
    assert res.flagged[600:620].all() and res.flagged.sum() <= 30
    assert {f for f, name in res.outliers if name == "index_middle"} >= set(range(600, 620))
    assert any("'index_middle' dropped as an outlier in" in s for s in res.issues)
    err = np.degrees(np.abs(res.theta[595:625] - theta[595:625]).max())
    assert err < 3.0, err
    step = np.degrees(np.abs(np.diff(res.theta[590:630], axis=0)).max())
    assert step < 3.0, step


@pytest.mark.parametrize("both_gone", [0, 3], ids=["one missing", "both missing, then one"])
def test_two_exchanged_labels_are_relabelled_listed_and_flagged(setup, both_gone):
    """Two markers on neighbouring fingers with their labels exchanged for 40 frames (one of them
    missing for five, after ``both_gone`` frames with neither seen): solved with them exchanged back,
    as if the labels had been right."""
    hand, ms, rng, t, theta, _root, clean = setup
    x = clean + rng.normal(scale=1e-4, size=clean.shape)
    a, b = ms.names.index("index_middle"), ms.names.index("middle_middle")
    x[600:640, [a, b]] = x[600:640, [b, a]]
    x[615 - both_gone : 620, a] = np.nan
    x[615 - both_gone : 615, b] = np.nan
    cap = Capture(times=t, rate=500.0, marker_names=ms.names, markers=x, source="swapped")
    res = solver.solve_ik(hand, ms, cap)
    seen = set(range(600, 640)) - set(range(615 - both_gone, 615))  # frames with a swapped label seen
    assert {f for f, *pair in res.relabelled if pair == ["index_middle", "middle_middle"]} == seen
    assert res.flagged[sorted(seen)].all() and res.flagged.sum() <= 45
    assert any(f"'index_middle' and 'middle_middle' swap labels in {len(seen)} frame(s)" in s for s in res.issues)
    err = np.degrees(np.abs(res.theta[590:650] - theta[590:650]).max())
    assert err < 3.0, err


def test_ik_without_forearm_markers_holds_and_reports_the_wrist(setup):
    hand, ms, rng, t, theta, _root, clean = setup
    keep = [i for i, n in enumerate(ms.names) if not n.startswith(("wrist", "forearm"))]
    sub = solver.MarkerSet([ms.names[i] for i in keep], [ms.links[i] for i in keep], ms.offsets[keep])
    x = clean[:, keep] + rng.normal(scale=1e-4, size=clean[:, keep].shape)
    cap = Capture(times=t, rate=500.0, marker_names=sub.names, markers=x, source="no forearm")
    res = solver.solve_ik(hand, sub, cap)
    assert res.undetermined == ("palm.flex", "palm.dev")
    assert np.all(res.theta[:, :2] == 0.0)
    assert any("do not determine joint(s) palm.flex, palm.dev" in s for s in res.issues)
    # the fingers relative to the palm are still found
    fingers = np.arange(2, hand.n)
    assert np.degrees(np.sqrt(np.mean((res.theta[:, fingers] - theta[:, fingers]) ** 2))) < 1.0


def test_row_nanmedian_is_numpys():
    """The outlier checks' row median of the non-NaN entries equals np.nanmedian (odd and even
    counts, ties, rows without a value)."""
    import warnings

    from solver.ik import _nanmedian_rows

    rng = np.random.default_rng(11)
    for m in (1, 2, 5, 25):
        a = np.round(rng.uniform(size=(60, m)), 1)
        a[rng.uniform(size=a.shape) < 0.3] = np.nan
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ref = np.nanmedian(a, axis=1)
        np.testing.assert_array_equal(_nanmedian_rows(a), ref)


def test_a_marker_dropped_around_a_short_run_is_dropped_in_it_too():
    """_bridge_drops against a frame-by-frame reading of its rule: a seen frame is dropped when the same
    marker is dropped at most gap + 1 frames before and after it (runs longer than gap stay)."""
    from solver.ik import _bridge_drops

    rng = np.random.default_rng(3)
    dropped = rng.random((400, 5)) < 0.15
    seen = rng.random((400, 5)) < 0.9
    dropped &= seen
    gap = 3
    want = dropped.copy()
    for k in range(5):
        at = np.flatnonzero(dropped[:, k])
        for a, b in zip(at[:-1], at[1:]):
            if b - a - 1 <= gap:
                want[a:b, k] |= seen[a:b, k]
    got = _bridge_drops(dropped, seen, gap)
    assert np.array_equal(got, want)
    assert got.sum() > dropped.sum()  # the rule did bridge some runs here
    assert np.array_equal(_bridge_drops(dropped, seen, 0), dropped)


def test_warm_start_does_not_extrapolate_a_joint_just_seen_again():
    """solver.ik._predict: a joint seen in the previous frame but not in the one before keeps its value
    of the previous frame (extrapolated, it would start from its stale value: a glove subject's ring
    finger, unseen in frames 0-1, was started in frame 3 at 2 × 31° − 0° of PIP flexion and fell into
    its other branch for 60 frames).  Joints observed throughout are extrapolated linearly."""
    from types import SimpleNamespace

    from solver import ik as IK

    model = solver.default_hand()
    ms = solver.default_marker_set(model)
    prob = IK._Problem.build(model, ms.links, ms.offsets)
    ring = prob.moves[[k for k, n in enumerate(ms.names) if n.startswith("ring")]].any(axis=0)
    index = prob.moves[[k for k, n in enumerate(ms.names) if n.startswith("index")]].any(axis=0)
    ring_only = ring & ~index & ~prob.held
    used = np.ones((3, len(ms.names)), bool)
    used[0, [k for k, n in enumerate(ms.names) if n.startswith("ring")]] = False  # the ring unseen in frame 0
    theta = np.tile(np.mean(model.limits, axis=1), (3, 1))
    theta[0] -= 0.1
    root = np.tile(np.eye(4), (3, 1, 1))
    st = SimpleNamespace(prob=prob, used=used, theta=theta, root=root)
    pred, _ = IK._predict(st, np.array([2]), np.array([1]), np.array([0]))
    np.testing.assert_allclose(pred[0, ring_only], theta[1, ring_only])
    free = index & ~ring & ~prob.held
    assert free.any() and ring_only.any()
    np.testing.assert_allclose(pred[0, free], np.clip(theta[1, free] + 0.1, *model.limits[free].T))


def test_limit_runs_are_the_runs_of_frames_with_a_joint_at_its_limit():
    """solver.ik._limit_runs against the runs read off by hand: runs at most 2 frames apart join, runs
    shorter than 3 frames drop, either limit counts, a joint of another chain does not."""
    from types import SimpleNamespace

    from solver import ik as IK

    model = solver.default_hand()
    j, other = model.index("thumb_distal.flex"), model.index("index_middle.flex")
    lo, hi = model.limits[j]
    theta = np.tile(np.mean(model.limits, axis=1), (40, 1))
    theta[[3, 4, 5, 8, 9], j] = hi  # 3-5 and 8-9: 2 frames apart, one run 3..10
    theta[[20, 21], j] = lo  # too short
    theta[30:34, j] = lo  # 30..34
    theta[12:20, other] = model.limits[other, 0]  # another chain's joint
    st = SimpleNamespace(prob=SimpleNamespace(model=model), theta=theta)
    assert IK._limit_runs(st, np.array([j])) == [(3, 10), (30, 34)]


def test_chain_costs_split_the_smoothing_cost_by_span():
    """solver.ik._chain_costs (a chain's smoothing cost span by span, by which the smoothing pass keeps
    its step) against the cost written densely: each span's squared residuals plus μ |D θ|² with D
    that span's own second-difference matrix."""
    from solver import ik as IK

    rng = np.random.default_rng(3)
    lengths, mu, rows = [6, 9, 5], 0.3, [1, 3]
    T = sum(lengths)
    e, th = rng.normal(size=(T, 5, 3)), rng.normal(size=(T, 2))
    seg = np.repeat(np.arange(len(lengths)), lengths)
    got = IK._chain_costs(e, rows, th, IK._second_difference(lengths), seg, mu)
    want, start = [], 0
    for n in lengths:
        D = np.diff(np.eye(n), 2, axis=0)  # (n − 2, n): θ_{t−1} − 2θ_t + θ_{t+1}
        part = slice(start, start + n)
        want.append(np.sum(e[part][:, rows] ** 2) + mu * np.sum((D @ th[part]) ** 2))
        start += n
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_a_step_hidden_in_a_chains_jitter_starts_a_smoothed_span(setup):
    """A finger joint that jitters by 3° a frame (a joint its markers tell weakly) has a median
    acceleration of 6° per frame², so the acceleration rule (5 × the median) misses a 10° one-frame
    spike there; the step rule (``smooth_jump``) starts a span around it, and the smoothing pass,
    on markers placed at the true poses, takes the spike out.  Without the step rule it stays."""
    from solver import ik as IK

    hand, ms, _rng, t, theta, root, clean = setup
    T = 300
    cap = Capture(times=t[:T], rate=500.0, marker_names=ms.names, markers=clean[:T], source="synthetic")
    j = hand.index("index_middle.flex")
    wrong = theta[:T].copy()
    wrong[:, j] += np.radians(1.5) * (-1.0) ** np.arange(T)  # ±1.5°: 3° steps, |Δ²θ| = 6°
    wrong[150, j] += np.radians(10.0)
    errors = {}
    for jump in (np.inf, np.radians(5.0)):
        st = IK._initial_state(hand, ms, cap, None, opts={})
        st.theta, st.root = wrong.copy(), root[:T].copy()
        spans = IK._rough_spans(st, 0.06, jump)
        assert any(a <= 150 < b for a, b in spans) == np.isfinite(jump), spans
        IK._smooth(st, 1e-3, 0.06, jump)
        errors[jump] = abs(np.degrees(st.theta[150, j] - theta[150, j]))
    assert errors[np.inf] > 9.0 and errors[np.radians(5.0)] < 1.0, errors


@pytest.mark.parametrize("gone", ["ring_distal", "little_distal"])
def test_a_marker_never_seen_leaves_its_joints_undetermined_and_named(setup, gone):
    """A marker the capture never has tells nothing: the joints only it determined are held at rest
    and named, the same joints as for the marker set without that marker (undetermined_joints)."""
    from solver.markerset import MarkerSet

    hand, ms, rng, t, theta, root, clean = setup
    k = ms.names.index(gone)
    x = clean[:300] + rng.normal(scale=1e-4, size=clean[:300].shape)
    x[:, k] = np.nan
    cap = Capture(times=t[:300], rate=500.0, marker_names=ms.names, markers=x, source="synthetic")
    res = solver.solve_ik(hand, ms, cap)
    keep = [i for i in range(len(ms.names)) if i != k]
    fewer = MarkerSet([ms.names[i] for i in keep], np.asarray(ms.links)[keep], np.asarray(ms.offsets)[keep])
    want = solver.undetermined_joints(hand, fewer)
    assert set(want) - set(solver.undetermined_joints(hand, ms)), "the marker should matter"
    assert res.undetermined == want
    held = [hand.index(n) for n in want]
    np.testing.assert_allclose(res.theta[:, held], np.clip(0.0, *hand.limits[held].T)[None].repeat(300, 0))
    assert any(all(n in i for n in want) for i in res.issues), res.issues


def test_a_joint_whose_only_marker_is_lost_for_a_while_is_flagged_there(setup):
    """The ring fingertip's marker (the only one on the ring's distal phalanx) lost for 0.4 s: its DIP
    is interpolated in time there, a guess, so those frames are flagged and the joint named; a gap of a
    few frames (10 ms) is interpolated without a flag."""
    hand, ms, rng, t, theta, root, clean = setup
    k = ms.names.index("ring_distal")
    x = clean[:600] + rng.normal(scale=1e-4, size=clean[:600].shape)
    x[100:105, k] = np.nan
    x[300:500, k] = np.nan
    cap = Capture(times=t[:600], rate=500.0, marker_names=ms.names, markers=x, source="synthetic")
    res = solver.solve_ik(hand, ms, cap)
    np.testing.assert_array_equal(np.flatnonzero(res.flagged), np.arange(300, 500))
    assert any("ring_distal.flex moves no seen marker in 200 frame(s)" in i for i in res.issues), res.issues


def test_a_tip_marker_holds_the_nearly_still_joints_of_its_finger():
    """One marker per fingertip tells two flexions of each finger: the PIPs are kept and the DIPs and the
    ring and little metacarpals' flexion (10° and 20° of range) held; held the other way round, the
    fitted hand had come out 1.5 × too large on a tip-only take."""
    from solver.markerset import MarkerSet

    hand = solver.default_hand()
    back = solver.protocols.PLACES["tip_only"]
    tips = solver.fingertips(hand)
    names = list(back) + [f"tip{k}" for k in range(len(tips))]
    links = [solver.bone_link(hand, "palm")] * len(back) + [link for link, _ in tips]
    offsets = [np.asarray(p, float) for p in back.values()] + [np.asarray(p, float) for _, p in tips]
    ms = MarkerSet(names, links, np.array(offsets))
    held = set(solver.undetermined_joints(hand, ms))
    assert {"ring_metacarpal.flex", "little_metacarpal.flex", "ring_distal.flex", "index_distal.flex"} <= held
    assert not held & {"ring_middle.flex", "little_middle.flex", "index_middle.flex", "ring_proximal.flex"}
