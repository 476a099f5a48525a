"""The subject's hand from a glove recording (fit_subject) and IK with its defaults, on synthetic
subjects whose truth the test makes itself: hand lengths 0.16-0.22 m with every segment length varied
by up to ±10 %, glove markers a few mm off their nominal places on the bones (unknown to the fit), 10 %
gaps, 0.2 mm noise, two markers' labels swapped for 30 frames; smooth random finger motion (sums of
sines inside the limits) over 3000 frames at 100 Hz.  Independent checks: the truth of the generator,
and scipy.optimize.least_squares on single frames with a residual written from forward_kinematics."""

import numpy as np
import pytest
from scipy.optimize import least_squares

import solver
from solver.capture import Capture
from solver.errors import IcapError
from solver.markerset import MarkerSet
from solver.spatial import twist_exp

from support.glove_subjects import FRAMES, SWAP, determined, glove_take, jumps, length_errors, swapped_seen

# (hand length m, seed): the first three since the glove work began; the ten after them widen the family
# (seeds 5-14 in order, hand lengths stepped over the range, none left out); the last two, from a
# held-out family (seeds 100-123): 107 ended with the thumb metacarpal 28 % long until told lengths far
# from their share of the hand were restarted there, 115 with an index phalanx 4.2 % short until the
# fit's outlier floor came down from 5 mm to 2 mm (two frames of the swap, bent to 3.2 mm, had stayed);
# 121 with a ring phalanx 3.7 % long until the fitted poses were tied in time (subject._gap_weights);
# 208 (of a second held-out family, seeds 200-223) with the thumb in its mirror branch for 28 frames and
# a 54° step out of it, until IK re-solved such runs from their ends (ik._bridge_limit_runs).
WIDER = (0.16, 0.17, 0.18, 0.19, 0.20, 0.21, 0.22, 0.16, 0.19, 0.22)
HELD_OUT = [(0.168, 107), (0.164, 115), (0.207, 121), (0.193, 208)]
SUBJECTS = [(0.16, 2), (0.19, 1), (0.22, 3)] + list(zip(WIDER, range(5, 15))) + HELD_OUT
# Targets of issue 14 that these subjects do not meet yet (measured; strict: a fix makes them fail loudly).
# The thumb's two markers (proximal and distal phalanx) leave its MCP free to slide along the chain (the
# metacarpal longer, the proximal phalanx shorter).  At 0.2 mm the Cramér–Rao sd of that phalanx's
# length is 1.7 % on subject 13 and 1.6 % on subject 5 (data alone, at the truth): a 3 % target sits
# at 1.8 sd.  Over six noise draws of each it came out −1.3 ± 3.6 % and +1.8 ± 2.8 % (README, "Why the
# thumb is the weak one").
UNMET = {
    ("lengths", 0.19, 13): "thumb proximal phalanx fitted 3.7 % short, the metacarpal long",
    ("lengths", 0.16, 5): "thumb proximal phalanx fitted 4.2 % long",
}


def _check(glove, what, ok, message):
    """Assert a target; one listed in UNMET must still fail (xfail), and fails the test once it is met."""
    who = f"hand {glove['h']} m, seed {glove['seed']}"
    reason = UNMET.get((what, glove["h"], glove["seed"]))
    if reason is None:
        assert ok, message
    elif ok:
        pytest.fail(f"now met for {who} ({message}): remove it from UNMET")
    else:
        pytest.xfail(f"not met yet for {who}: {reason}; {message}")


@pytest.fixture(scope="module", params=SUBJECTS, ids=[f"h{h:.2f}s{seed}" for h, seed in SUBJECTS])
def glove(request):
    h, seed = request.param
    cap, model, theta, swapped = glove_take(h, seed)
    fit = solver.fit_subject(cap, solver.marker_protocol("glove", cap.marker_names))
    ik = solver.solve_ik(fit.model, fit.marker_set, cap)
    det = determined(model, ik)
    return {
        **{"h": h, "seed": seed, "cap": cap, "model": model, "theta": theta, "swapped": swapped},
        **{"fit": fit, "ik": ik, "det": det},
    }


def test_glove_joint_angles_within_3_degrees_rms(glove):
    err = np.degrees(glove["ik"].theta - glove["theta"])[:, glove["det"]]
    rms = np.sqrt(np.mean(err**2))
    _check(glove, "rms", rms < 3.0, f"joint angle RMS error {rms:.2f} deg")


def test_glove_segment_lengths_within_3_percent(glove):
    rel = length_errors(glove["model"], glove["fit"])
    worst = max(rel, key=lambda n: abs(rel[n]))
    _check(glove, "lengths", abs(rel[worst]) < 0.03, f"{worst} off by {100 * rel[worst]:+.1f} %")


def test_glove_no_jump_the_truth_does_not_have(glove):
    det = glove["det"]
    est, excess = jumps(glove["ik"].theta, glove["theta"], det)
    t, j = np.unravel_index(np.argmax(excess), excess.shape)
    _check(
        glove,
        "jumps",
        excess.max() <= 0,
        f"frame {t + 1}: joint {np.array(glove['model'].names)[det][j]} jumps {est[t, j]:.1f} deg",
    )


def test_glove_mislabelled_frames_flagged_and_listed(glove):
    """Every frame of the swap in which a swapped label carries a position is flagged, and there the
    pair is relabelled or one of them dropped, and said so."""
    ik = glove["ik"]
    wrong = swapped_seen(glove["cap"], glove["swapped"])
    assert ik.flagged[wrong].all(), wrong[~ik.flagged[wrong]]
    handled = {t for t, a, b in ik.relabelled if {a, b} == set(SWAP)} | {t for t, n in ik.outliers if n in SWAP}
    assert set(wrong) <= handled, sorted(set(wrong) - handled)
    assert any("swap labels" in s and all(n in s for n in SWAP) for s in ik.issues), ik.issues


def test_glove_reports_what_the_markers_cannot_determine(glove):
    ik, fit = glove["ik"], glove["fit"]
    expected = {"palm.flex", "palm.dev"} | {f"{f}_distal.flex" for f in ("index", "middle", "ring", "little")}
    assert set(ik.undetermined) == expected
    rest = np.clip(0.0, *glove["model"].limits[~glove["det"]].T)
    np.testing.assert_allclose(ik.theta[:, ~glove["det"]], np.broadcast_to(rest, (FRAMES, len(rest))))
    assert any("do not determine" in s and "palm.flex" in s for s in ik.issues + fit.issues)
    assert 0.15 < np.median(fit.residual_mm) < 0.6  # ~ the 0.2 mm/axis noise


def test_glove_noise_is_estimated_from_the_residuals(glove):
    """fit.noise_mm, the yardstick every prior of the fit is weighed against, is the generator's 0.2 mm
    per coordinate: the residuals' sum of squares over the degrees of freedom the fit leaves (the RMS
    residual alone, with ~23 pose unknowns a frame taking their share of 39 coordinates, is ~0.6 σ)."""
    fit = glove["fit"]
    assert fit.noise_mm == pytest.approx(0.2, rel=0.05)
    assert np.median(fit.residual_mm) / np.sqrt(3) < 0.8 * fit.noise_mm  # the correction matters


@pytest.fixture(scope="module")
def noise_fits():
    """fit_subject on one subject at 0.05 and 0.6 mm of noise (1/4 and 3 × the tests' subjects)."""
    fits = {}
    for noise in (5e-5, 6e-4):
        cap, _, _, _ = glove_take(0.19, 1, swap=None, frames=800, noise=noise)
        fits[noise] = solver.fit_subject(cap, solver.marker_protocol("glove", cap.marker_names), n_frames=400)
    return fits


def test_noise_estimate_follows_the_data(noise_fits):
    """The noise estimate is the generator's at both levels, and a length the markers tell well (the
    index middle phalanx: the proportion prior's 6 % barely weighs) has its sd in proportion, 12 ×."""
    for noise, fit in noise_fits.items():
        assert fit.noise_mm == pytest.approx(noise * 1e3, rel=0.08)
    ratio = noise_fits[6e-4].length_sd["index_middle.flex"] / noise_fits[5e-5].length_sd["index_middle.flex"]
    assert ratio == pytest.approx(12.0, rel=0.3)


def test_loosely_determined_lengths_are_listed(noise_fits):
    """At 0.6 mm the thumb's proximal phalanx is told worse than 3 % (1 sd) and an issue lists it with
    its sd; at 0.05 mm no length is listed."""
    loud, quiet = noise_fits[6e-4], noise_fits[5e-5]
    sd = loud.length_sd["thumb_distal.flex"]
    assert sd > 0.03
    said = [s for s in loud.issues if "determine loosely" in s]
    assert len(said) == 1 and f"thumb_distal.flex ±{100 * sd:.1f} %" in said[0], loud.issues
    assert not any("determine loosely" in s for s in quiet.issues)
    assert max(v for v in quiet.length_sd.values() if np.isfinite(v)) < 0.03


def test_every_prior_is_weighed_against_the_estimated_noise():
    """After the fit every prior weighs σ̂ / sd in the cost: the marker offsets' weights times their sds
    (the protocol's places PLACE_SIGMA, finger markers _SD_FINGER) are σ̂, the temporal prior's gap
    weights are (σ̂ / q)² / Δt, and the proportion prior's weight is σ̂ / _LEN_SIGMA."""
    from solver import subject as S
    from solver.protocols import PLACE_SIGMA

    st = _fit_state_on(range(100, 200), 10, noise=4e-4)
    assert st.noise == pytest.approx(4e-4, rel=0.15)
    placed = ~np.isnan(st.places[:, 0])
    np.testing.assert_allclose(st.w_off[placed] * PLACE_SIGMA, st.noise)
    np.testing.assert_allclose(st.w_off[~placed] * np.array(S._SD_FINGER), st.noise)
    a = S._gap_weights(st)
    dt = np.diff(st.times[st.frames])
    np.testing.assert_allclose(a[a > 0], (st.noise / S._TIME_Q) ** 2 / dt[a > 0])
    lengths = S._lengths(st.model, st.joints)
    r, _ = S._length_prior(st, lengths)
    np.testing.assert_allclose(r, st.noise / S._LEN_SIGMA * S._off_share(st, lengths))


def test_noise_not_estimable_keeps_the_priors_yardstick_and_says_so(monkeypatch):
    """Where the fit leaves too few coordinates free to estimate the noise (here forced: the least free
    fraction raised to 99 %), the priors stay weighed against the starting 0.3 mm and an issue says so
    once; the fit still ends."""
    from solver import subject as S

    monkeypatch.setattr(S, "_MIN_DOF", 0.99)
    cap, _, _, _ = glove_take(0.19, 1, swap=None, frames=400)
    fit = solver.fit_subject(cap, solver.marker_protocol("glove", cap.marker_names), n_frames=300)  # 3 stages
    assert fit.noise_mm == pytest.approx(S._NOISE * 1e3)
    said = [i for i in fit.issues if "noise is not estimable" in i]
    assert len(said) == 1 and "0.30 mm" in said[0], fit.issues
    assert np.median(fit.residual_mm) < 1.0


def test_hand_length_does_not_depend_on_the_hand_the_fit_starts_from():
    """fit.hand_length is the built-in hand's length scaled by the fitted middle finger against the
    built-in hand's, also when the fit starts from another hand (a rig already fitted, as a second
    import onto it does): it reported 190 mm for a 158 mm fit once the armature carried the fit."""
    cap, model, _, _ = glove_take(0.19, 1, swap=None, frames=400)
    protocol = solver.marker_protocol("glove", cap.marker_names)
    fits = [solver.fit_subject(cap, protocol, model=m, n_frames=300) for m in (None, solver.default_hand(0.23))]
    true = 0.19 * _middle_ray(model) / _middle_ray(solver.default_hand())  # the subject's, ±10 % a segment
    for fit in fits:
        assert fit.hand_length == pytest.approx(true, rel=0.02)


def _middle_ray(model):
    """The middle finger's metacarpal + proximal + middle phalanx (m)."""
    names = ("middle_proximal.abd", "middle_middle.flex", "middle_distal.flex")
    return np.linalg.norm(model.offsets[[model.index(n) for n in names], :3, 3], axis=1).sum()


def _fit_state_on(frames, iterations, noise=2e-4):
    """subject._fit_state on the given frames of a 400-frame take of subject (0.19 m, seed 1), no swap."""
    from solver import subject as S

    cap, _, _, _ = glove_take(0.19, 1, swap=None, frames=400, noise=noise)
    return S._fit_state(
        cap, solver.marker_protocol("glove", cap.marker_names), solver.default_hand(), frames, 0, iterations
    )


def _scipy_frame(model, ms, x_meas, theta0, root0, free):
    """least_squares over (root twist, θ[free]) within the limits; residual from forward_kinematics."""
    ok = np.all(np.isfinite(x_meas), axis=1)
    lo, hi = model.limits[free].T

    def fun(p):
        th = theta0.copy()
        th[free] = p[6:]
        T = twist_exp(p[:6]) @ root0
        frames = solver.forward_kinematics(model, th, T)
        x = (
            np.einsum("kij,kj->ki", frames[np.array(ms.links)][:, :3, :3], ms.offsets)
            + frames[np.array(ms.links)][:, :3, 3]
        )
        return (x - x_meas)[ok].ravel()

    p0 = np.r_[np.zeros(6), theta0[free]]
    sol = least_squares(
        fun,
        p0,
        bounds=(np.r_[np.full(6, -np.inf), lo], np.r_[np.full(6, np.inf), hi]),
        x_scale="jac",
        xtol=1e-12,
        ftol=1e-12,
    )
    return np.sum(sol.fun**2)


def test_ik_frames_sit_at_the_optimum_scipy_finds(glove):
    """The per-frame solver without its temporal terms (prior, smoothing): on a few fully seen frames,
    least_squares started from the IK solution and from it perturbed by 10 deg finds no lower cost.
    (The defaults trade some of the per-frame fit for smoothness: they sit at or above the best optimum
    found, also from their own solution, which can lie in a lower basin.)  One subject."""
    if (glove["h"], glove["seed"]) != (0.19, 1):
        pytest.skip("the per-frame optimum is checked on the 0.19 m subject")
    fit, cap = glove["fit"], glove["cap"]
    ik = solver.solve_ik(fit.model, fit.marker_set, cap, prior=0.0, smooth=0.0, iterations=10, tol=1e-4)
    free = np.flatnonzero([n not in ik.undetermined for n in fit.model.names])
    rng = np.random.default_rng(0)
    frames = rng.choice(np.flatnonzero(~ik.flagged & (ik.markers_seen == len(fit.marker_set.names))), 4, replace=False)
    default = glove["ik"]
    for t in frames:
        ours = (ik.residual_mm[t] * 1e-3) ** 2 * ik.markers_seen[t]
        best = min(
            _scipy_frame(fit.model, fit.marker_set, cap.markers[t], th, ik.root[t], free)
            for th in (
                ik.theta[t],
                np.clip(ik.theta[t] + np.radians(10) * rng.choice([-1, 1], fit.model.n), *fit.model.limits.T),
            )
        )
        assert ours <= 1.02 * best + 13 * (1e-5) ** 2, (t, ours, best)
        if not default.flagged[t]:  # solved from every marker: at or above the best optimum found
            mine = (default.residual_mm[t] * 1e-3) ** 2 * default.markers_seen[t]
            near = _scipy_frame(fit.model, fit.marker_set, cap.markers[t], default.theta[t], default.root[t], free)
            assert mine >= 0.98 * min(best, near), (t, mine, best, near)


def test_fit_subject_errors_name_the_marker_and_bone():
    cap, *_ = glove_take(0.19, 5, swap=None)
    assignment = solver.marker_protocol("glove", cap.marker_names)
    with pytest.raises(IcapError, match="marker 'index_middle': the hand has no bone 'index_middel'"):
        solver.fit_subject(cap, {**assignment, "index_middle": "index_middel"})
    with pytest.raises(IcapError, match="no marker named 'wrist'"):
        solver.fit_subject(cap, {**assignment, "wrist": "palm"})
    with pytest.raises(IcapError, match="three markers on the palm"):
        solver.fit_subject(cap, {k: v for k, v in assignment.items() if v != "palm"})


def test_marker_protocols_by_name():
    glove = solver.marker_protocol("glove")
    assert len(glove) == 13 and sum(b == "palm" for b in glove.values()) == 3
    assert solver.marker_protocol("Dorsal clusters")["ring_middle"] == "ring_middle"
    assert len(solver.marker_protocol("tip-only")) == 8
    names = [f"RH:{n.title()}" for n in glove]  # a lab's prefixes and case
    assert solver.marker_protocol("glove", names)["RH:Index_Middle"] == "index_middle"
    with pytest.raises(IcapError, match="unknown marker protocol 'mitten'"):
        solver.marker_protocol("mitten")
    with pytest.raises(IcapError, match="no marker for thumb_distal"):
        solver.marker_protocol("glove", [n for n in names if "Thumb_Distal" not in n])
    hand = solver.default_hand()
    for name in ("glove", "dorsal_clusters", "tip_only"):
        for bone in solver.marker_protocol(name).values():
            assert solver.bone_link(hand, bone) >= 0


def test_protocol_places_sit_on_the_back_of_the_hand():
    """The nominal places travel with the capture's names, and each lies over the palm's proxies (the
    built-in hand's back): above their dorsal surface by a marker's height, within their extent."""
    names = [f"RH:{n.title()}" for n in solver.marker_protocol("glove")]
    assignment = solver.marker_protocol("glove", names)
    assert set(assignment.places) == {"RH:Hand_Radial", "RH:Hand_Ulnar", "RH:Hand_Proximal"}
    assert {k: v for k, v in assignment.items()} == dict(assignment)  # still a plain mapping
    hand = solver.default_hand()
    on = hand.proxy_links == hand.index("palm.dev")
    c, r = hand.proxy_centers[on], hand.proxy_radii[on]
    top = np.max(c[:, 2] + r)
    for name, place in assignment.places.items():
        assert assignment[name] == "palm"
        x, y, z = place
        assert top + 0.004 < z < top + 0.02, (name, z, top)
        assert (c[:, 0] - r).min() <= x <= (c[:, 0] + r).max() + 0.01, name
        assert (c[:, 1] - r).min() - 0.01 <= y <= (c[:, 1] + r).max() + 0.01, name
    assert solver.marker_protocol("glove").places.keys() <= solver.marker_protocol("glove").keys()


def test_undetermined_joints_of_the_layouts():
    hand = solver.default_hand()
    ms = solver.default_marker_set(hand)
    assert solver.undetermined_joints(hand, ms) == ()  # forearm markers: the wrist is seen
    no_forearm = MarkerSet(ms.names[3:], ms.links[3:], ms.offsets[3:])
    assert set(solver.undetermined_joints(hand, no_forearm)) == {"palm.flex", "palm.dev"}
    tips = solver.marker_protocol("tip_only")
    links = [solver.bone_link(hand, b) for b in tips.values()]
    offsets = [(0.01 * (1 + k % 3), 0.005 * (k % 2), 0.01) for k in range(len(links))]
    und = set(solver.undetermined_joints(hand, MarkerSet(list(tips), links, offsets)))
    assert {"palm.flex", "palm.dev", "index_distal.flex", "thumb_distal.flex"} <= und
    assert "index_proximal.flex" not in und


def test_each_frames_share_of_the_temporal_prior_has_the_priors_gradient():
    """subject._time_pull (each frame's ``w2_f |θ_f − ref_f|²`` with its neighbours held, which the
    fit's per-frame pose solves use) against central differences of the whole prior
    subject._time_cost: the gradient in every frame's θ_f must be ``2 w2_f (θ_f − ref_f)``.  Frames at
    irregular gaps, one gap beyond _TIME_GAP and one across a jump of the capture's clock (untied),
    and one frame with no marker used (untied)."""
    from solver import subject as S

    rng = np.random.default_rng(4)
    frames = np.array([0, 1, 3, 4, 6, 30, 31, 33, 34, 35])
    seen = np.ones((len(frames), 4), bool)
    seen[7] = False
    times = np.arange(40) / 100.0
    times[31:] += 1.0  # the capture's clock jumps between frames 30 and 31: they are far apart in time
    st = S._Subject("test", (), np.zeros(0, np.int64), None, times, frames=frames, seen=seen)
    theta = rng.normal(size=(len(frames), 5))
    a = S._gap_weights(st)
    assert (a[[4, 5, 6, 7]] == 0).all() and (a[[0, 1, 2, 3, 8]] > 0).all()
    ref, w2 = S._time_pull(st, theta)
    numeric = np.zeros_like(theta)
    for f, j in np.ndindex(*theta.shape):
        d = np.zeros_like(theta)
        d[f, j] = 1e-6
        numeric[f, j] = (S._time_cost(st, theta + d) - S._time_cost(st, theta - d)) / 2e-6
    np.testing.assert_allclose(2 * w2[:, None] * (theta - ref), numeric, rtol=1e-6, atol=1e-9 * w2.max())
    assert w2[7] == 0 and np.array_equal(ref[7], theta[7])


def test_pose_gradient_of_the_normal_equations_is_the_total_costs():
    """subject._normal_equations' pose right-hand side gp (Jᵀe with the temporal prior's pull, the
    Gauss–Newton convention H δ = gp) against −½ × central differences of subject._total_cost in each
    free, tied joint angle, on 40 consecutive fitted frames (all tied by the temporal prior)."""
    from solver import subject as S

    st = _fit_state_on(range(100, 140), 4)
    assert (S._gap_weights(st) > 0).sum() >= 20  # most neighbours tied (a few frames are left out)
    ne = S._normal_equations(st)
    lengths = S._lengths(st.model, st.joints)
    rng = np.random.default_rng(0)
    f_idx, j_idx = np.nonzero(ne.tie[:, 6:] > 0)
    picks = rng.choice(len(f_idx), 25, replace=False)
    for f, j in zip(f_idx[picks], j_idx[picks]):
        costs = []
        for h in (1e-6, -1e-6):
            theta = st.theta.copy()
            theta[f, j] += h
            costs.append(S._total_cost(st, st.model, st.offsets, theta, st.root, lengths)[0])
        numeric = -(costs[0] - costs[1]) / 2e-6 / 2
        assert ne.gp[f, 6 + j] == pytest.approx(numeric, rel=1e-4, abs=1e-12), (f, st.model.names[j])


def test_length_sd_is_the_posterior_of_a_dense_finite_difference_hessian():
    """solver.subject._length_sd (the Schur complement of the normal equations, which picks the lengths
    the fit restarts, and which lengths some marker tells) against the Laplace posterior written
    independently: a residual vector over every unknown (each frame's root twist and free joints, the
    marker offsets, the lengths) with the data and both priors, its Jacobian by central differences,
    and the dense inverse of JᵀJ.  The lengths' marginal covariance does not depend on how the poses
    are parametrised."""
    from solver import subject as S
    from solver.markerset import place_markers

    st = _fit_state_on(range(0, 400, 25), 10)
    lo, hi = st.model.limits.T
    free = ~st.held
    inside = ~((st.theta[:, free] <= lo[free] + 1e-9) | (st.theta[:, free] >= hi[free] - 1e-9)).any(axis=1)
    assert inside.sum() >= 5  # frames with a joint at a limit are left out (the fit holds such a joint)
    st.frames, st.seen, st.target, st.theta, st.root = (
        a[inside] for a in (st.frames, st.seen, st.target, st.theta, st.root)
    )
    F, m, L, nf = len(st.frames), len(st.names), len(st.joints), int(free.sum())
    lengths0 = np.linalg.norm(st.model.offsets[st.joints, :3, 3], axis=1)

    def residual(z):
        poses = z[: F * (6 + nf)].reshape(F, 6 + nf)
        offsets = z[F * (6 + nf) : F * (6 + nf) + 3 * m].reshape(m, 3)
        lengths = z[F * (6 + nf) + 3 * m :]
        theta = st.theta.copy()
        theta[:, free] = poses[:, 6:]
        root = twist_exp(poses[:, :6]) @ st.root
        x, _, _ = place_markers(S.with_lengths(st.model, st.joints, lengths), st.links, offsets, theta, root)
        data = ((st.target - x.transpose(2, 0, 1)) * st.seen[..., None]).ravel()
        prior = (st.w_off * (offsets - st.prior_off)).ravel()
        return np.concatenate([data, prior, S._length_prior(st, lengths)[0]])

    z0 = np.concatenate([np.column_stack([np.zeros((F, 6)), st.theta[:, free]]).ravel(), st.offsets.ravel(), lengths0])
    J = np.empty((len(residual(z0)), len(z0)))
    for k in range(len(z0)):
        dz = np.zeros_like(z0)
        dz[k] = 1e-7
        J[:, k] = (residual(z0 + dz) - residual(z0 - dz)) / 2e-7
    live = np.abs(J).sum(axis=0) > 1e-9  # all but a frame's joints that no seen marker moves (no prior)
    cov = np.linalg.inv(J[:, live].T @ J[:, live])
    var = np.full(len(z0), np.inf)
    var[live] = np.diag(cov)
    dense = np.sqrt(var[-L:]) * st.noise / lengths0
    told = np.abs(J[: F * m * 3, -L:]).sum(axis=0) > 1e-9
    sd, said_told = S._length_sd(st)
    np.testing.assert_array_equal(said_told, told)
    assert not told.all() and np.isfinite(dense).all()  # the distal phalanges: the prior's sd alone
    # to 0.5 %: a frame's pose direction that the markers nearly do not tell (curvature below 1e-12 of
    # the frame's largest) is dropped by _length_sd's pseudo-inverse and kept by the dense inverse: 0.3 %
    np.testing.assert_allclose(sd, dense, rtol=5e-3)
    assert 0.001 < sd.min() and sd.max() < 0.5  # a few %, not degenerate


def test_a_glove_marker_never_seen_is_named_and_its_joint_held():
    """A finger marker missing from the whole take (a marker that fell off before the recording): the
    fit names it, and the IK holds and names the joint it alone told (the index PIP, from the marker on
    the middle phalanx) instead of leaving it wherever the damping put it."""
    cap, model, theta, _ = glove_take(0.19, 11, swap=None, frames=600)
    cap.markers[:, cap.marker_names.index("index_middle")] = np.nan
    fit = solver.fit_subject(cap, solver.marker_protocol("glove", cap.marker_names))
    assert any("'index_middle' not seen in any frame" in i for i in fit.issues), fit.issues
    ik = solver.solve_ik(fit.model, fit.marker_set, cap)
    assert "index_middle.flex" in ik.undetermined
    assert "index_proximal.flex" not in ik.undetermined
    assert np.ptp(ik.theta[:, model.index("index_middle.flex")]) == 0.0


def test_a_capture_in_millimetres_is_refused_by_its_unit():
    """Markers given in mm where metres are meant span 1000 × a hand: fit_subject says so (the unit),
    not that a joint's offset is not finite somewhere inside the fit."""
    cap, *_ = glove_take(0.19, 11, swap=None, frames=100)
    mm = Capture(times=cap.times, rate=cap.rate, marker_names=cap.marker_names, markers=cap.markers * 1e3, source="mm")
    with pytest.raises(IcapError, match="length unit"):
        solver.fit_subject(mm, solver.marker_protocol("glove", mm.marker_names))


def test_a_left_hands_glove_is_fitted_as_the_mirror_image_of_the_right():
    """The same subject recorded as a left hand (markers mirrored y -> −y): fit_subject sees the
    side from the markers (solver.marker_side), fits the mirror image of the hand (solver.mirror_hand)
    and says so; by symmetry the lengths are the right hand's fit's, and solve_ik on the fitted left
    hand gives the right hand's joint angles."""
    cap, model, theta, _ = glove_take(0.19, 11, swap=None, frames=600)
    left = Capture(times=cap.times, rate=cap.rate, marker_names=cap.marker_names, markers=cap.markers * [1, -1, 1])
    assignment = solver.marker_protocol("glove", cap.marker_names)
    assert solver.marker_side(cap, assignment)[0] == "right" and solver.marker_side(left, assignment)[0] == "left"
    fits = [solver.fit_subject(c, assignment) for c in (cap, left)]
    assert [f.side for f in fits] == ["right", "left"] and solver.model_side(fits[1].model) == "left"
    assert any("a left hand's" in i and "mirror image" in i for i in fits[1].issues), fits[1].issues
    for n, length in fits[0].lengths.items():
        assert fits[1].lengths[n] == pytest.approx(length, rel=2e-3), n
    iks = [solver.solve_ik(f.model, f.marker_set, c) for f, c in zip(fits, (cap, left))]
    det = determined(model, iks[0])
    assert np.degrees(np.sqrt(np.mean((iks[1].theta - iks[0].theta)[:, det] ** 2))) < 0.1


def test_markers_that_do_not_tell_the_side_are_said():
    """Finger markers in the plane of the hand's back (a flat hand with no thumb opposition) do not
    tell a right from a left hand: marker_side says None, and the fit says it took the model's side."""
    from solver import subject as S

    cap, *_ = glove_take(0.19, 11, swap=None, frames=200)
    assignment = solver.marker_protocol("glove", cap.marker_names)
    x = cap.markers.copy()
    back = [cap.marker_names.index(n) for n in ("hand_radial", "hand_ulnar", "hand_proximal")]
    centre = np.nanmean(x[:, back], axis=1, keepdims=True)
    others = [k for k in range(len(cap.marker_names)) if k not in back]
    x[:, others] = centre + 0.5 * (x[:, back[:1]] - centre)  # on the hand's back, halfway to its radial marker
    flat = Capture(times=cap.times, rate=cap.rate, marker_names=cap.marker_names, markers=x, source="flat")
    side, height = solver.marker_side(flat, assignment)
    assert side is None and abs(height) < solver.side.SIDE_MIN_MM
    model, said = S._hand_of_the_markers(flat, assignment, solver.default_hand())
    assert solver.model_side(model) == "right" and "do not tell a right from a left hand" in said[0], said


def test_markers_on_posts_are_fitted_at_the_height_they_are_said_to_stand():
    """A bone's one marker can turn about its joint with the angle absorbing it: only the marker's
    nominal height fixes that joint's zero.  The glove subject's finger markers raised 8 mm (on posts):
    read at the default 2 mm their PIPs bend back by 20-28°, every one listed in the fit's issues;
    with marker_height said, within a few degrees (what is left: the generator's 1-3 mm spread of the
    markers' own heights and places, each mm some 4° at a marker 12 mm out)."""
    from support.glove_subjects import glove_markers, motion, subject

    rng = np.random.default_rng(11)
    model = subject(0.19, rng)
    ms = glove_markers(model, rng)
    t, theta, root = motion(model, rng, 600)
    up = np.array([0.0, 0.0, 0.008]) * np.array([[n.split("_")[0] != "hand"] for n in ms.names])
    posts = MarkerSet(ms.names, ms.links, ms.offsets + up)
    x = solver.markerset.marker_positions(model, posts, theta, root) + rng.normal(
        scale=2e-4, size=(600, len(ms.names), 3)
    )
    cap = Capture(times=t, rate=100.0, marker_names=ms.names, markers=x, source="posts")
    pips = [f"{f}_middle.flex" for f in ("index", "middle", "ring", "little")]
    bias = {}
    for height in (solver.protocols.MARKER_HEIGHT, solver.protocols.MARKER_HEIGHT + 0.008):
        fit = solver.fit_subject(cap, solver.marker_protocol("glove", cap.marker_names, marker_height=height))
        ik = solver.solve_ik(fit.model, fit.marker_set, cap)
        bias[height] = [np.degrees(np.mean(ik.theta[:, model.index(j)] - theta[:, model.index(j)])) for j in pips]
        said = next(i for i in fit.issues if i.startswith("the zero angle of joint(s)"))
        assert all(j in said for j in pips + ["thumb_distal.flex"]), said
    low, right = bias.values()
    assert max(low) < -15.0, low
    assert max(np.abs(right)) < 8.0 and np.mean(np.abs(right)) < 5.0, right


def test_a_right_hand_with_its_fingers_bent_back_is_still_a_right_hand():
    """Fingers straight or bent back put their markers up to 20 mm above the hand's back, where a left
    hand's curled fingers would be; the thumb's stay in front of the palm: the side is read from them
    (the fingers' median had called this right hand a left one, and its mirrored fit failed)."""
    from support.glove_subjects import glove_markers, motion, subject

    rng = np.random.default_rng(4)
    model = subject(0.19, rng)
    ms = glove_markers(model, rng)
    t, theta, root = motion(model, rng, 300)
    for f in ("index", "middle", "ring", "little"):
        theta[:, model.index(f"{f}_proximal.flex")] = model.limits[model.index(f"{f}_proximal.flex"), 0]
        theta[:, model.index(f"{f}_middle.flex")] = 0.0
    x = solver.markerset.marker_positions(model, ms, theta, root)
    cap = Capture(times=t, rate=100.0, marker_names=ms.names, markers=x, source="flat")
    assignment = solver.marker_protocol("glove", cap.marker_names)
    assert solver.marker_side(cap, assignment)[0] == "right"
    mirrored = Capture(times=t, rate=100.0, marker_names=ms.names, markers=x * [1, -1, 1], source="flat left")
    assert solver.marker_side(mirrored, assignment)[0] == "left"
