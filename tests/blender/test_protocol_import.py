"""Import by marker protocol (issue 14): a synthetic glove recording (tests/support/glove_subjects.py,
written as a Qualisys TSV) imported with the glove protocol onto an Add Hand armature.  Judged from the
evaluated scene: the marker empties on the points of the bones they are assigned to (the point from
the fitted MarkerSet offsets and the evaluated pose bones, not the solver's residuals), the armature's
bone lengths those of the subject's hand fitted by the test itself (fit_subject on the file read back),
the bones' rotations near the generator's truth, proxies and skin on the re-made hand.  Refusals write
nothing; undo restores the hand; a bound character rig keeps its bones."""

import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bind_rigs import build_armature  # noqa: E402

import solver  # noqa: E402
from icap_addon import bind, convert, operators, ownership, rig, workflow  # noqa: E402
from solver.io import write_tsv  # noqa: E402

from support.glove_subjects import DETERMINED_LENGTHS, glove_take  # noqa: E402

FRAMES = 1000  # 10 s at 100 Hz (no label swap: it starts at frame 1200)
SUBJECTS = {"h0.19": (0.19, 1), "h0.22": (0.22, 3)}
MARKER_TO_BONE = 3e-3  # m: 95th percentile of an empty's distance to its bone point
ANGLE_RMS = 5.0  # deg: the bones' rotations against the truth (issue 14's solver target is 3 deg)


def _glove_file(tmp_path_factory, key, drop=()):
    h, seed = SUBJECTS[key]
    cap, model, theta, _ = glove_take(h, seed, swap=None, frames=FRAMES)
    if drop:
        keep = [k for k, n in enumerate(cap.marker_names) if n not in drop]
        from dataclasses import replace

        cap = replace(cap, marker_names=[cap.marker_names[k] for k in keep], markers=cap.markers[:, keep])
    path = tmp_path_factory.mktemp("glove") / f"glove_{key}{'_less' if drop else ''}.tsv"
    write_tsv(path, cap)
    return path, model, theta


@pytest.fixture(scope="module", params=list(SUBJECTS))
def glove(request, tmp_path_factory):
    """(file, true model, true θ (T, n), true root (T, 4, 4), the test's own fit on the file read back)."""
    path, model, theta = _glove_file(tmp_path_factory, request.param)
    cap = solver.read_capture(path)
    fit = solver.fit_subject(cap, solver.marker_protocol("glove", cap.marker_names), model=solver.default_hand())
    return {"key": request.param, "path": path, "model": model, "theta": theta, "cap": cap, "fit": fit}


def _true_root(key):
    """The generator's root poses (T, 4, 4) (glove_subjects.motion draws them after the subject and
    its markers, from the same generator)."""
    from support.glove_subjects import glove_markers, motion, subject

    h, seed = SUBJECTS[key]
    rng = np.random.default_rng(seed)
    m = subject(h, rng)
    glove_markers(m, rng)
    return motion(m, rng, FRAMES)[2]


def _add_hand(scene):
    scene.render.fps = 100  # one scene frame per capture sample
    scene.frame_start = 1
    assert bpy.ops.icap.add_hand() == {"FINISHED"}
    return bpy.context.active_object


def _evaluated(obj, frame):
    """{bone: (4, 4) evaluated world matrix} and {object name: (4, 4) evaluated world} at ``frame``."""
    bpy.context.scene.frame_set(int(frame))
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    W = np.array(ev.matrix_world)
    bones = {pb.name: W @ np.array(pb.matrix) for pb in ev.pose.bones}
    objs = {o.name: np.array(o.evaluated_get(dg).matrix_world) for o in bpy.data.objects}
    return bones, objs, dg


def _link_worlds(model, bones_world):
    """{link: (4, 4) world frame} of each bone's last hinge from evaluated bone matrices (link = bone · T_FIXᵀ)."""
    return {js[-1]: bones_world[b] @ convert.T_FIX.T for b, js in convert.bone_groups(model)}


def _rest_heads(obj):
    return {b.name: np.array(b.head_local) for b in obj.data.bones}


def _state(obj):
    """What a refusal or an undo must leave as it was: the stored model, the bones' rest heads and
    lengths, the proxies' rest places, the actions and objects."""
    return {
        "model": obj[rig.HAND_PROP],
        "heads": {k: v.round(9).tolist() for k, v in _rest_heads(obj).items()},
        "lengths": {b.name: round(b.length, 9) for b in obj.data.bones},
        "proxies": sorted(
            (o.name, np.array(o.matrix_basis).round(9).tolist())
            for o in ownership.owned(obj, bpy.data.objects, "proxy")
        ),
        "actions": sorted(bpy.data.actions.keys()),
        "objects": sorted(bpy.data.objects.keys()),
        "capture": "icap_capture" in obj,
    }


def test_glove_import_puts_the_markers_on_the_subjects_bones(empty_scene, glove, capfd):
    obj = _add_hand(empty_scene)
    capfd.readouterr()
    assert bpy.ops.icap.import_capture(filepath=str(glove["path"]), marker_protocol="glove") == {"FINISHED"}
    fit, true_model = glove["fit"], glove["model"]
    # the report (Blender prints it headless): the fit's figures with the IK's, and what was re-made
    report = capfd.readouterr().out
    med = float(np.median(fit.residual_mm))
    ik = solver.solve_ik(fit.model, fit.marker_set, glove["cap"])
    for said in (f"IK {ik.message}", f"hand length {fit.hand_length * 1e3:.0f} mm", f"residual median {med:.2f} mm"):
        assert said in report, report
    assert "re-made to the subject's hand" in report and "do not determine joint(s)" in report
    stored = rig.hand_model(obj)
    np.testing.assert_allclose(stored.offsets, fit.model.offsets, atol=1e-9)  # the test's own fit is the hand's
    # the armature's rest bones: each bone's head where its first hinge is, i.e. |head(child) − head(parent)|
    # is the fitted segment length (the joint's translation in its parent link)
    heads = _rest_heads(obj)
    groups = convert.bone_groups(fit.model)
    owner = {j: b for b, js in groups for j in js}
    worst, vs_truth = 0.0, {}
    for b, js in groups:
        c, par = js[0], fit.model.parents[js[0]]
        if par < 0:
            continue
        length = np.linalg.norm(heads[b] - heads[owner[par]])
        want = np.linalg.norm(fit.model.offsets[c, :3, 3])
        worst = max(worst, abs(length - want))
        if fit.model.names[c] in DETERMINED_LENGTHS:  # the segments a glove's markers measure
            vs_truth[fit.model.names[c]] = length / np.linalg.norm(true_model.offsets[c, :3, 3]) - 1
    assert worst < 1e-6, f"a bone is {worst * 1e3:.4f} mm off the fitted length"
    T = len(glove["theta"])
    ms = fit.marker_set
    cap = glove["cap"]
    col = [list(cap.marker_names).index(n) for n in ms.names]
    dist, ang, palm = [], [], []
    true_root = _true_root(glove["key"])
    F_true = solver.forward_kinematics(true_model, glove["theta"], true_root)  # (T, n, 4, 4)
    for k in range(0, T, 25):
        bones_w, objs, dg = _evaluated(obj, 1 + k)
        links = _link_worlds(fit.model, bones_w)
        for i, name in enumerate(ms.names):
            x = cap.markers[k, col[i]]
            if not np.all(np.isfinite(x)):
                continue
            empty = objs[f"{workflow._name(obj, 'marker')} {name}"][:3, 3]
            point = solver.transform_points(links[int(ms.links[i])], ms.offsets[i])
            dist.append(np.linalg.norm(empty - point))
        # the bones' rotations relative to their parent bone against the truth's (rest rotations are the
        # same in both hands: only lengths differ), for the joints the glove determines
        for b, js in groups:
            par = fit.model.parents[js[0]]
            if any(fit.model.names[j].endswith("_distal.flex") and not b.startswith("thumb") for j in js):
                continue  # a glove's markers do not move the finger tips' joints (held)
            if par < 0:
                R = links[js[-1]][:3, :3]
                R_true = F_true[k, js[-1], :3, :3]
                palm.append(_angle(R.T @ R_true))
                continue
            R = links[par][:3, :3].T @ links[js[-1]][:3, :3]
            R_true = F_true[k, par, :3, :3].T @ F_true[k, js[-1], :3, :3]
            ang.append(_angle(R.T @ R_true))
    dist, ang = np.array(dist), np.array(ang)
    rms = float(np.sqrt(np.mean(ang**2)))
    print(
        f"\n{glove['key']}: marker to bone point median {np.median(dist) * 1e3:.2f} mm, 95% "
        f"{np.percentile(dist, 95) * 1e3:.2f} mm, max {dist.max() * 1e3:.2f} mm over {len(dist)}; "
        f"bone rotation RMS {rms:.2f} deg; palm world rotation median {np.median(palm):.2f} deg; "
        f"fitted hand {fit.hand_length * 1e3:.1f} mm; bones off the fitted lengths by {worst * 1e3:.1e} mm at most; "
        f"measured segments vs truth worst "
        f"{max(vs_truth.values(), key=abs) * 100:+.1f} % ({max(vs_truth, key=lambda n: abs(vs_truth[n]))})"
    )
    assert np.percentile(dist, 95) < MARKER_TO_BONE, f"95% of marker-to-bone {np.percentile(dist, 95) * 1e3:.2f} mm"
    assert rms < ANGLE_RMS, f"bone rotations {rms:.2f} deg RMS off the truth"
    assert np.median(palm) < ANGLE_RMS
    # the proxies and the skin follow the re-made hand at a posed frame
    bones_w, objs, dg = _evaluated(obj, 1 + T // 2)
    links = _link_worlds(fit.model, bones_w)
    proxies = ownership.owned(obj, bpy.data.objects, "proxy")
    assert len(proxies) == len(fit.model.proxies)
    centers = []
    for p in proxies:
        s = fit.model.proxies[int(p["icap_proxy"])]
        W = objs[p.name]
        want = solver.transform_points(links[s.link], s.center)
        np.testing.assert_allclose(W[:3, 3], want, atol=1e-5, err_msg=p.name)
        assert np.linalg.norm(W[:3, :3], axis=0) == pytest.approx([s.radius] * 3, rel=1e-4)
        centers.append((want, s.radius))
    (skin,) = ownership.owned(obj, bpy.data.objects, "skin")
    ev = skin.evaluated_get(dg)
    me = ev.to_mesh()
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    ev.to_mesh_clear()
    P = co.reshape(-1, 3) @ np.array(ev.matrix_world)[:3, :3].T + np.array(ev.matrix_world)[:3, 3]
    C = np.array([c for c, _ in centers])
    r = np.array([r for _, r in centers])
    outside = (np.linalg.norm(P[:, None] - C[None], axis=2) - r).min(axis=1)  # > 0: outside every proxy
    assert outside.max() < 2e-4, f"a skin vertex {outside.max() * 1e3:.2f} mm outside the proxies"


def test_the_same_glove_capture_without_a_protocol_is_refused_and_nothing_written(empty_scene, tmp_path_factory):
    path, _, _ = _glove_file(tmp_path_factory, "h0.19")
    obj = _add_hand(empty_scene)
    before = _state(obj)
    with pytest.raises(RuntimeError) as err:
        bpy.ops.icap.import_capture(filepath=str(path))  # "Setup / Default"
    msg = str(err.value)
    assert path.name in msg and "has no marker named" in msg and "Marker Protocol" in msg, msg
    assert _state(obj) == before
    # the dialog's choices: Setup / Default first, then one per solver protocol, described by the solver
    items = operators.ICAP_OT_import_capture.__annotations__["marker_protocol"].keywords["items"]
    assert [i[0] for i in items] == ["SETUP", *solver.PROTOCOLS]


def test_a_capture_without_the_protocols_markers_is_refused_and_nothing_written(empty_scene, tmp_path_factory):
    path, _, _ = _glove_file(tmp_path_factory, "h0.19", drop=("index_middle", "hand_ulnar"))
    obj = _add_hand(empty_scene)
    before = _state(obj)
    with pytest.raises(RuntimeError) as err:
        bpy.ops.icap.import_capture(filepath=str(path), marker_protocol="glove")
    msg = str(err.value)
    assert path.name in msg and "'glove'" in msg and "index_middle" in msg and "hand_ulnar" in msg, msg
    assert _state(obj) == before


def _undo_context():
    w = bpy.context.window_manager.windows[0]
    area = next(a for a in w.screen.areas if a.type == "VIEW_3D")
    return bpy.context.temp_override(window=w, screen=w.screen, area=area)


def test_undo_restores_the_hand(empty_scene, tmp_path_factory):
    """Headless bpy pushes no undo step for an operator called from Python, and ``ed.undo`` polls only
    in a window's 3D view: the steps are pushed around the import as the UI does for an UNDO operator."""
    assert "UNDO" in operators.ICAP_OT_import_capture.bl_options
    path, _, _ = _glove_file(tmp_path_factory, "h0.22")
    obj = _add_hand(empty_scene)
    before = _state(obj)
    name = obj.name
    with _undo_context():
        bpy.ops.ed.undo_push(message="before import")
        assert bpy.ops.icap.import_capture(filepath=str(path), marker_protocol="glove") == {"FINISHED"}
        bpy.ops.ed.undo_push(message="Import Capture")
        after = _state(bpy.data.objects[name])
        assert after["lengths"] != before["lengths"] and after["model"] != before["model"]
        assert bpy.ops.ed.undo() == {"FINISHED"}
    assert _state(bpy.data.objects[name]) == before


def test_importing_the_same_file_again_gives_the_same_hand(empty_scene, tmp_path_factory):
    """A second import of the same glove file onto the hand the first re-made: the fit starts from the
    built-in hand again, not from the first fit (whose proportions would centre the prior), so the
    bones and the pose come out as the first time (they had moved by up to 2.5 mm)."""
    path, _, _ = _glove_file(tmp_path_factory, "h0.19")
    obj = _add_hand(empty_scene)
    seen = []
    for _ in range(2):
        assert bpy.ops.icap.import_capture(filepath=str(path), marker_protocol="glove") == {"FINISHED"}
        bones, _, _ = _evaluated(obj, 400)
        seen.append((_rest_heads(obj), {b: m[:3, 3] for b, m in bones.items()}))
    for first, again in zip(*seen):
        assert max(np.abs(first[b] - again[b]).max() for b in first) < 1e-6


def test_a_bound_rig_keeps_its_bones_and_takes_the_angles(empty_scene, tmp_path_factory):
    path, _, theta = _glove_file(tmp_path_factory, "h0.22")
    ctx = bpy.context
    empty_scene.render.fps = 100
    obj = build_armature(ctx, "mixamo", "R", prefix="mixamorig:", seed=3)
    ctx.view_layer.objects.active = obj
    obj.select_set(True)
    assert bpy.ops.icap.bind_armature() == {"FINISHED"}
    lengths = {b.name: b.length for b in obj.data.bones}
    heads = _rest_heads(obj)
    assert bpy.ops.icap.import_capture(filepath=str(path), marker_protocol="glove") == {"FINISHED"}
    assert {b.name: b.length for b in obj.data.bones} == lengths
    for n, h in _rest_heads(obj).items():
        np.testing.assert_allclose(h, heads[n], atol=1e-9, err_msg=n)
    # the capture's hand was the subject's (stored for Estimate), not the default one
    source = solver.HandModel.from_dict(json.loads(obj[workflow.SOURCE_HAND_PROP]))
    default = solver.default_hand()
    j = source.index("middle_middle.flex")
    assert abs(np.linalg.norm(source.offsets[j, :3, 3]) / np.linalg.norm(default.offsets[j, :3, 3]) - 1) > 0.05
    # the rig's fingers turn as the truth's do: each bone's turn off its rest relative to its parent bone,
    # posed W_p⁻¹ W_c = rest_rel · R_c, so |R_c| = angle(rest_relᵀ W_p⁻¹ W_c), against the truth's turn
    # of that link off its rest offset (a turn's size is the same in the rig's bone axes and the model's)
    true_model, true_root = glove_take(*SUBJECTS["h0.22"], swap=None, frames=FRAMES)[1], _true_root("h0.22")
    F = solver.forward_kinematics(true_model, theta, true_root)
    bmap = json.loads(obj[bind.BINDING_PROP])["bone_map"]
    groups = dict(convert.bone_groups(true_model))
    pairs = [("index_proximal", "palm"), ("middle_proximal", "palm"), ("index_middle", "index_proximal")]
    pairs += [("middle_middle", "middle_proximal")]
    errs = []
    for k in range(0, len(theta), 50):
        bones_w, _, _ = _evaluated(obj, 1 + k)
        for child, parent in pairs:
            rest = np.linalg.solve(
                np.array(obj.data.bones[bmap[parent]].matrix_local)[:3, :3],
                np.array(obj.data.bones[bmap[child]].matrix_local)[:3, :3],
            )
            R = bones_w[bmap[parent]][:3, :3].T @ bones_w[bmap[child]][:3, :3]
            js = groups[child]
            par = true_model.parents[js[0]]
            R_true = true_model.offsets[js[0], :3, :3].T @ F[k, par, :3, :3].T @ F[k, js[-1], :3, :3]
            errs.append(_angle(rest.T @ R) - _angle(R_true))
    err = float(np.sqrt(np.mean(np.square(errs))))
    print(f"\nbound rig: MCP and PIP turns of index and middle off the truth: RMS {err:.2f} deg")
    assert err < ANGLE_RMS
    # Estimate runs on the capture's (fitted) hand and carries over to the rig's bones
    assert bpy.ops.icap.estimate() == {"FINISHED"}
    assert "icap_compliance" in obj.pose.bones[bmap["index_middle"]]


def _angle(R):
    """The rotation angle (deg) of a rotation matrix (3, 3)."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
