"""The add-on's steps on Blender data, shared by the operators, the batch and the demo: import a
capture, estimate the interaction, resimulate it.  Each reads Blender data (through :mod:`convert`),
calls the solver and writes Blender data; bad input raises :class:`solver.IcapError` with a message
naming what is wrong (the operators report it) before anything is written, and soft problems come
back as ``issues`` lists.

What the viewport shows is what is simulated: the capture's root motion is keyed on the root bone, in
the armature's space (the lab), so the armature object keeps the placement, parents and scale the
user gives it before or after Import; the solver gets the hand at its evaluated world pose and scale,
props at their evaluated world meshes, in metres (scene unit scale).  Keys go on the scene's frames
(:mod:`timing`), anchored on the capture action; everything made is owned by the hand
(:mod:`ownership`), found again by ownership, not by name.
"""

from __future__ import annotations

import contextlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import bpy
import numpy as np

from . import bake, bind, convert, overlay, ownership, rig, timing, wrist
from ._solver import solver
from .ownership import own

ACTION_PREFIX = "iCap"
CAPTURE_PROP = "icap_capture"
EVENTS_PROP = "icap_events"
SOURCE_PROP = "icap_source_capture"  # on a bound rig: the take on the capture's hand, what Estimate uses
ISSUES_PROP = "icap_import_issues"  # the last import's issues (JSON list of str), listed in the Capture panel
SOURCE_HAND_PROP = "icap_source_hand"  # ... and the hand it is solved on (HandModel JSON)
PRIOR_PROP = "icap_prior_firmness"  # on the hand: the firmness (per capture sample) the prior was baked at
FORCES_PROP = "icap_contact_force"  # on the hand: per proxy, the resimulated contact force (N), keyed
COARSE_VERTEX_SPACING = 0.005  # m: a moving mesh coarser than this is warned about (README, limitations)


class Cancelled(Exception):
    """The user cancelled a long step (Esc); nothing was written."""


def _name(obj, what):
    """An iCap data-block name after the hand: "iCap Hand capture", "iCap R_hand resimulated Box"."""
    return f"{obj.name} {what}" if obj.name.startswith(ACTION_PREFIX) else f"{ACTION_PREFIX} {obj.name} {what}"


def unit(scene) -> float:
    """Metres per Blender unit (the scene's unit scale)."""
    return float(scene.unit_settings.scale_length) or 1.0


@contextlib.contextmanager
def assigned(obj, action):
    """``action`` assigned to ``obj`` for the block (Blender 5.0 writes F-curves only through an
    assigned action), the previous action and slot put back afterwards."""
    ad = obj.animation_data or obj.animation_data_create()
    prev, slot = ad.action, ad.action_slot
    ad.action = action
    try:
        yield action
    finally:
        ad.action = None
        ad.action = prev
        if prev is not None and slot is not None and ad.action_slot != slot:
            ad.action_slot = slot


def capture_setup(path, model, settings, obj=None) -> solver.CaptureSetup:
    """The capture setup of ``path`` (:func:`solver.setup.setup_beside`), with the scene's marker-set
    file and sensor object in place of its own (the sensor object's pose taken into the armature's
    space ``obj``, the lab)."""
    setup = solver.setup.setup_beside(path, model)
    if settings.marker_set_file:
        setup.marker_set = solver.load_marker_set(bpy.path.abspath(settings.marker_set_file), model)
    if settings.sensor_object is not None and setup.sensors:
        M = convert.array(settings.sensor_object.matrix_world)
        if obj is not None:
            M = np.linalg.inv(convert.array(obj.matrix_world)) @ M
        pose, _ = convert.rigid_and_scale(M, f"sensor object {settings.sensor_object.name!r}")
        setup.sensors[0] = replace(setup.sensors[0], pose=pose)
    return setup


def _load_take(
    path,
    model,
    settings,
    obj=None,
    sensor_path=None,
    time_offset=None,
    bvh_scale=None,
    up=None,
    protocol=None,
    marker_height=solver.protocols.MARKER_HEIGHT,
):
    """(take on ``model``, take on the capture's hand or None, that hand or None) of ``path``: a BVH hand
    by joint rotations
    (:func:`_bvh_take`), anything else through :func:`solver.load_take` with the capture setup, a second
    (sensor) file and its time offset, and the marker ``protocol`` (None: the setup's or default marker
    set; a name: the subject's hand fitted, ``take.subject``).  On a bound rig the capture is solved on
    the default hand, or the subject's fitted from it (the second take, kept for Estimate), and
    retargeted (solver.rig_model): the rig keeps its own bones.  A protocol's fit starts from the
    built-in hand, not from the subject an earlier import fitted the add-on's hand to (so the same
    file imports to the same hand, whatever was imported before)."""
    bound = wrist.is_bound(model)
    source = solver.default_hand() if bound or protocol else model
    setup = capture_setup(path, source, settings, obj)
    if time_offset is not None:
        setup = replace(setup, time_offset=float(time_offset))
    try:
        if Path(path).suffix.lower() == ".bvh":
            if protocol:
                raise solver.IcapError(f"{path}: a BVH has joint rotations, not markers: import it without a protocol")
            left = model.binding.side == "L" if bound else solver.side.model_side(model) == "left"
            side = "left" if left else "auto"  # auto: the right hand first, and a side-less file said
            take, solved_on = _bvh_take(path, source, setup, sensor_path, bvh_scale, up, side)
        else:
            take = solver.load_take(
                path,
                source,
                setup=setup,
                sensor_path=sensor_path or None,
                protocol=protocol,
                marker_height=marker_height,
            )
            solved_on = take.subject.model if take.subject is not None else source
    except OSError as e:
        raise solver.IcapError(f"{path}: cannot be read ({e.strerror or e})") from None
    if not bound:
        return _on_this_side(take, solved_on, model), None, None
    out = solver.rig_model.retarget_take(take, solved_on, model, model.binding)
    if take.subject is not None:
        out.issues.append(
            f"the rig's own bones kept (the subject's hand length {take.subject.hand_length * 1e3:.0f} mm is "
            f"used for the IK; its angles retargeted)"
        )
    return out, take, solved_on


def _on_this_side(take, solved_on, model):
    """The take on the add-on's own hand ``model``: a take solved on the other hand's mirror image
    (a left hand's BVH on a right iCap hand) played as its mirror image, said in its issues.  (A
    marker protocol's fit re-makes the hand instead, left or right: :func:`import_capture`.)"""
    side, own = solver.side.model_side(solved_on), solver.side.model_side(model)
    if take.subject is not None or side == own:
        return take
    take, _ = solver.side.mirrored_take(take, solved_on)
    take.issues.append(
        f"a {side} hand, played as its mirror image on this {own} iCap hand (to play it as captured, "
        f"use a {side} rig: Use Armature as iCap Hand, Side {side.title()})"
    )
    return take


def _bvh_take(path, model, setup, sensor_path, scale, up, side) -> tuple:
    """(Take, the hand it is solved on) of a BVH hand (glove, solved skeleton) by joint rotations
    (solver.hand_angles_from_bvh, its name maps, rest compensation), not by markers: the file's
    ``side`` hand ("right"/"left") where it has one, else its other (solved on the mirror image of
    ``model``'s right hand); the unit (metres per file unit) and up axis ("y"/"z") inferred when None.
    With a sensor file, its channels on the BVH's clock (time offset) give the contact tracks."""
    cap = solver.read_capture(path, scale=scale, up=up)
    right = model if solver.side.model_side(model) == "right" else solver.mirror_hand(model)
    try:
        res = solver.hand_angles_from_bvh(cap, right, side=side)
    except solver.IcapError:  # no such hand in the file: its other one
        res = solver.hand_angles_from_bvh(cap, right)
    model = res.model
    issues = list(cap.issues) + list(res.issues)
    sensor_path = sensor_path or setup.sensor_file
    both = None
    if sensor_path and setup.sensors:
        both = solver.combine(cap, solver.read_capture(sensor_path), time_offset=setup.time_offset)
        keep = np.isin(cap.times, both.times)  # combine keeps the frames the sensor covers, as they were
        res = replace(res, theta=res.theta[keep], root=res.root[keep], times=res.times[keep])
        issues += both.issues[len(cap.issues) :]
    T = len(res.times)
    ik = solver.IKResult(
        theta=res.theta,
        root=res.root,
        residual_mm=np.zeros(T),
        markers_seen=np.zeros(T, int),
        flagged=np.zeros(T, bool),
        success=True,
        message=f"BVH by joint rotations ({res.name_map} names, {len(res.mapping)} bones mapped)",
        iterations=0.0,
    )
    tracks = []
    if both is not None:
        tracks = solver.contact_tracks(model, both, setup.sensors, res.theta, res.root)
        issues += list(getattr(tracks, "issues", []))
    capture = cap if both is None else both
    return solver.Take(capture=capture, ik=ik, tracks=list(tracks), setup=setup, issues=issues), model


def _sensor_empties(context, obj, sensors):
    for s in sensors:
        e = own(bpy.data.objects.new(_name(obj, f"sensor {s.name}"), None), obj, "sensor")
        e.empty_display_type = "ARROWS"
        e.empty_display_size = 0.02
        context.collection.objects.link(e)
        e.parent = obj  # the lab is the armature's space
        e.matrix_basis = convert.matrix(s.pose)


def _retire_previous_import(obj):
    """Before a re-import: the hand's own marker and sensor empties (and their actions) go; its old
    capture action stays, owned, as "previous capture" (Clear removes it).  (The hand's timeline
    markers, the previous take's events and failed steps, go too: :func:`import_capture`.)"""
    for o in ownership.owned(obj, bpy.data.objects):
        if o.get(ownership.ROLE) in ("marker", "sensor"):
            bpy.data.objects.remove(o)
    for a in ownership.owned(obj, bpy.data.actions, "marker"):
        bpy.data.actions.remove(a)
    for a in ownership.owned(obj, bpy.data.actions, "capture"):
        a[ownership.ROLE] = "previous capture"


def _remember_hand(obj):
    ad = obj.animation_data
    prev = ad.action if ad is not None else None
    if prev is not None and prev.get(ownership.OWNER) == ownership.hand_id(obj):
        return
    ownership.remember_prop(obj, obj, action=prev.name if prev is not None else "")


def import_capture(
    context,
    obj,
    path,
    markers=True,
    every_sample=None,
    sensor_path=None,
    time_offset=None,
    bvh_scale=None,
    up=None,
    wrist_from=None,
    protocol=None,
    marker_height=solver.protocols.MARKER_HEIGHT,
) -> solver.Take:
    """Read the capture ``path`` onto the hand ``obj``: IK motion (a BVH hand: by joint rotations) into
    a new action keyed on the scene's frames (every capture sample with ``every_sample``, default the
    scene setting), the root motion on the root bone; marker empties (``markers``) and sensor empties as
    children of the hand (replacing its earlier ones), the take kept on the object for estimation; the
    scene's end frame set to the take's, its frame rate never changed.  sensor_path: a second file with
    the force/torque channels (CSV or C3D), ``time_offset`` (s; None: the setup's) after the capture's
    clock.  bvh_scale (metres per file unit), up ("y"/"z"): a BVH's unit and up axis, None inferred.
    wrist_from: on a bound rig, 'RIG' (default: the wrist from the rig's own animation, fingers from
    the capture; the root bone is not keyed) or 'CAPTURE' (the captured wrist path), see :mod:`wrist`;
    the take keeps the captured wrist either way (Resimulate may switch).  On a bound rig the take on
    the capture's hand is kept too (``icap_source_capture``), for Estimate to carry over, and the scene's
    range is never cut short of the rig's own animation; with 'CAPTURE', an issue says when the captured
    wrist starts far from the rig's hand (:func:`wrist.captured_start_issues`).
    protocol: a marker protocol's name (solver.PROTOCOLS; None: the capture setup's or default markers):
    the subject's hand is fitted to the markers (solver.setup.fit_protocol) and, on the add-on's hand,
    the armature re-made to it (:func:`rig.refit_hand`: bones, stored model, proxies, skin), so that the
    marker empties sit on its fingers; a bound rig keeps its bones (the angles are retargeted).
    IcapError when it cannot be read, its markers do not fit or the fit fails; nothing is written then."""
    model = rig.hand_model(obj)
    bones = convert.bone_map(obj, model)
    scene, settings = context.scene, context.scene.icap
    take, source_take, source_hand = _load_take(
        path, model, settings, obj, sensor_path, time_offset, bvh_scale, up, protocol, marker_height
    )
    ik = take.ik
    if ik.flagged.all():
        what = f"the {protocol} protocol's fitted hand" if protocol else "this rig"
        unit = solver.io.checks.implausible_spread(take.capture)
        raise solver.IcapError(
            f"{path}: the capture's markers do not fit {what}: {ik.message}" + (f"; {unit}" if unit else "")
        )
    refit = take.subject is not None and source_take is None  # the add-on's hand becomes the subject's
    model = take.subject.model if refit else model
    every = settings.key_every_sample if every_sample is None else every_sample
    times = take.capture.times
    tm = timing.Timing(float(scene.frame_start), float(times[0]), timing.scene_fps(scene))
    frames = tm.key_frames(times, every)
    mode = wrist.set_mode(obj, model, bones, wrist_from)  # checks the option (writes only on a bound rig)
    if refit:
        rig.refit_hand(context, obj, model, bones)  # the first write on the add-on's hand: refused, nothing written
        take.issues.append(f"{obj.name!r} re-made to the subject's hand: bones, proxies and skin (Undo restores it)")
    take.issues.extend(wrist.captured_start_issues(scene, obj, model, bones, mode, tm, times, ik.root))
    _retire_previous_import(obj)
    ownership.remove_markers(scene, obj)  # the previous take's contact events and failed steps
    _remember_hand(obj)
    _key_take(scene, obj, model, bones, mode, tm, times, ik.theta, ik.root, frames, every)
    if markers:
        prefix = _name(obj, "marker")
        bake.marker_empties(
            context, take.capture, tm, prefix, obj, every, lambda e, a: (own(e, obj, "marker"), own(a, obj, "marker"))
        )
    _sensor_empties(context, obj, take.setup.sensors)
    obj[CAPTURE_PROP] = convert.take_to_idprops(times, ik.theta, ik.root, take.tracks, take.capture.rate)
    if source_take is not None:
        src = source_take.ik
        obj[SOURCE_PROP] = convert.take_to_idprops(times, src.theta, src.root, source_take.tracks, take.capture.rate)
        obj[SOURCE_HAND_PROP] = json.dumps(source_hand.to_dict())  # the fitted subject's, a left BVH's mirror
    else:
        obj.pop(SOURCE_PROP, None)
        obj.pop(SOURCE_HAND_PROP, None)
    obj.pop(PRIOR_PROP, None)
    own_end = wrist.own_animation_end(obj) if wrist.is_bound(model) else None  # the character's range kept
    scene.frame_end = max(int(np.ceil(max(frames[-1], own_end or -np.inf) - 1e-6)), scene.frame_start)
    settings.capture_file = str(path)
    settings.capture_rate = take.capture.rate
    obj[ISSUES_PROP] = json.dumps(list(take.issues))
    return take


def _key_take(scene, obj, model, bones, mode, tm, times, theta, root_lab, frames, every):
    """The hand's new capture action: θ (T, n) keyed at scene ``frames``; the root as ``mode`` says
    (:mod:`wrist`): not keyed ('RIG'), or the captured root on the object or the root bone."""
    at = tm.times(frames)
    action = own(bake.new_action(obj, _name(obj, "capture")), obj, "capture")
    tm.to_idprops(action)
    action["icap_every_sample"] = bool(every)
    root, place, Q = _root_keys(scene, obj, model, bones, mode, at, times, root_lab, frames)
    bake.write_pose(
        action,
        obj,
        model,
        timing.resample(times, theta, at),
        frames=frames,
        root=root,
        bones=bones,
        placement=place,
        parent_motion=Q,
        key_root=mode != "RIG",
    )
    bake.refresh(obj)
    wrist.settle(obj, mode)
    return action


def _root_keys(scene, obj, model, bones, mode, at, times, root_lab, frames):
    """(root (K, 4, 4) at the key times ``at``, placement, parent motion Q) for bake.write_pose: none
    with the rig's wrist; the captured root, on the object with the arm's motion undone when the root
    bone has a parent (:mod:`wrist`)."""
    if mode == "RIG":
        return None, None, None
    root = timing.resample_poses(times, root_lab, at)
    if not convert.root_on_object(obj, model, bones):
        return root, None, None
    Q = wrist.parent_motion(scene, obj, model, bones, frames)
    return root, convert.placement(obj), Q


def _stored_take(obj, model):
    if CAPTURE_PROP not in obj:
        raise solver.IcapError("no capture imported on this hand (Import Capture, then Estimate)")
    return convert.take_from_idprops(obj[CAPTURE_PROP].to_dict(), model.n)


def _capture_action(obj):
    action = ownership.capture_action(obj)
    if action is None:
        raise solver.IcapError(
            f"hand {obj.name!r} has no capture action of its own (deleted?): import the capture again"
        )
    return action, timing.Timing.from_idprops(action), bool(action.get("icap_every_sample", False))


def firmness(scene, tm, times) -> np.ndarray:
    """(T,) the scene's Firmness (``scene.icap.firmness``, 0 relaxed … 1 firm) at the capture ``times``:
    its F-curve evaluated at their scene frames (the animator's keys), or its value when not keyed."""
    return np.clip(convert.animated_values(scene, "icap.firmness", tm.frames(times)), 0.0, 1.0)


def _interaction(scene, model, times, theta, root, tracks, tm, phi=None):
    """The interaction trajectory of a take: estimated from its contact tracks, or, without a sensor,
    from the compliance prior (solver.interaction_from_prior: θr = θ) at the scene's Firmness (or the
    firmness ``phi`` (T,))."""
    if tracks:
        return solver.estimate_interaction(model, times, theta, tracks, root=root)
    phi = firmness(scene, tm, times) if phi is None else phi
    return solver.interaction_from_prior(model, times, theta, firmness=phi, root=root)


def _estimated(scene, obj, model, times, theta, root, tracks, tm, phi=None):
    """The interaction trajectory of the hand's take (:func:`_interaction`).  On a bound rig whose take
    came from a capture, it is estimated on the capture's hand (the take kept at Import as
    ``icap_source_capture``: the default hand or the subject's fitted by a marker protocol
    (``icap_source_hand``), the lab's root, the sensor's tracks) and carried over joint by joint
    (solver.rig_model.carry_over: θr by joint name, C per joint), never estimated again on the rig's
    retargeted data."""
    if not wrist.is_bound(model) or SOURCE_PROP not in obj:
        return _interaction(scene, model, times, theta, root, tracks, tm, phi)
    source = _source_hand(obj)
    t, th, r, tr, _ = convert.take_from_idprops(obj[SOURCE_PROP].to_dict(), source.n)
    return solver.rig_model.carry_over(_interaction(scene, source, t, th, r, tr, tm, phi), source, model)


def _source_hand(obj):
    """The capture's hand of a bound rig's take, stored at Import (the default hand, a fitted subject's,
    or a left hand's mirror image; the default hand for a take stored before it was)."""
    if SOURCE_HAND_PROP not in obj:
        return solver.default_hand()
    return solver.HandModel.from_dict(json.loads(obj[SOURCE_HAND_PROP]), source=f"{obj.name!r} {SOURCE_HAND_PROP}")


def uses_prior(obj) -> bool:
    """True when the hand's interaction comes from the compliance prior (a take without a sensor)."""
    return PRIOR_PROP in obj


def estimate(context, obj) -> solver.InteractionTrajectory:
    """Estimate the interaction of the capture imported on ``obj`` (solver.estimate_interaction; a take
    without a force sensor: the compliance prior at the scene's Firmness, said in its issues), bake
    θr and C as animated pose-bone properties into the hand's capture action (found by ownership, at
    its own frames: Scene Start may have moved since), a timeline marker per contact event (" !" when
    some of its joint estimates are flagged) and the events as JSON; returns the solver's trajectory.
    On a bound rig, the estimate on the capture's hand carried over (:func:`_estimated`).
    Works in any order with Resimulate (the action playing is left playing)."""
    model = rig.hand_model(obj)
    bones = convert.bone_map(obj, model)
    times, theta, root, tracks, _ = _stored_take(obj, model)
    action, tm, every = _capture_action(obj)
    traj = _estimated(context.scene, obj, model, times, theta, root, tracks, tm)
    if tracks:
        obj.pop(PRIOR_PROP, None)
    else:
        obj[PRIOR_PROP] = firmness(context.scene, tm, times).tolist()
    frames = tm.key_frames(times, every)
    at = tm.times(frames)
    with assigned(obj, action):
        for prop, values in (("icap_theta_r", traj.theta_r), ("icap_compliance", traj.compliance)):
            bake.write_bone_property(
                action, obj, model, prop, timing.resample(times, values, at), frames=frames, bones=bones
            )
    bake.refresh(obj)
    ownership.remove_markers(context.scene, obj, prefix="icap ", but="icap LCP")
    for e in traj.events:
        name = f"icap {tracks[e.track].name or e.track}{' !' if e.flagged.any() else ''}"
        ownership.add_marker(context.scene, obj, name, round(float(tm.frames(times[e.frame]))))
    obj[EVENTS_PROP] = convert.events_to_json(traj.events, tracks)
    _joint_rows(obj, model, traj.events)
    if not tracks:  # the prior's C per joint, its range over the take
        for j, row in enumerate(obj.icap_joints):
            row.compliance = float(np.median(traj.compliance[:, j]))
            row.low, row.high = float(traj.compliance[:, j].min()), float(traj.compliance[:, j].max())
            row.reason = "prior (no force sensor)"
    return traj


def _joint_rows(obj, model, events):
    """The Diagnostics list: per joint its median compliance over the events with the 90 % interval of
    the valid estimate nearest it, flagged or not and why."""
    obj.icap_joints.clear()
    for j, name in enumerate(model.names):
        row = obj.icap_joints.add()
        row.name = name
        c = [float(e.compliance[j]) for e in events if np.isfinite(e.compliance[j])]
        row.compliance = float(np.median(c)) if c else 0.0
        estimated = [e for e in events if e.valid[j]]
        if estimated:  # the interval of the valid estimate nearest the median
            e = min(estimated, key=lambda e: abs(e.estimate[j] - row.compliance))
            row.low, row.high = (float(x) for x in e.interval[j])
        else:
            row.low = row.high = 0.0
        bad = [str(e.reason[j]) for e in events if e.flagged[j]]
        row.flagged = bool(bad)
        row.reason = bad[0] if bad else ""


def baked_trajectory(obj, model, times, root, traj=None, bones=None):
    """The interaction trajectory as baked on the pose bones, edits of the animator included, or None
    when nothing is baked.  The keys are on scene frames, coarser than the capture: with the solver's
    own estimate ``traj`` (full rate), the animator's edits are applied to it (θr offsets, C ratios, each
    as keyed minus/over the estimate at the key frames), so an unedited bake gives back ``traj``."""
    try:
        capture, tm, every = _capture_action(obj)
    except solver.IcapError:
        return None
    frames = tm.key_frames(times, every)
    theta_r = bake.read_bone_property(capture, obj, model, "icap_theta_r", frames, bones)
    C = bake.read_bone_property(capture, obj, model, "icap_compliance", frames, bones)
    if theta_r is None or C is None:
        return None
    at = tm.times(frames)
    if traj is None:
        return solver.InteractionTrajectory(
            times=times,
            theta_r=timing.resample(at, theta_r, times),
            compliance=timing.resample(at, C, times),
            root=root,
        )
    d_theta = theta_r - timing.resample(times, traj.theta_r, at)
    ratio = C / np.maximum(timing.resample(times, traj.compliance, at), 1e-300)
    d_theta[np.abs(d_theta) < 1e-6] = 0.0  # float32 keys: an unedited bake is the estimate itself
    ratio[np.abs(ratio - 1) < 1e-5] = 1.0
    return solver.InteractionTrajectory(
        times=times,
        theta_r=traj.theta_r + timing.resample(at, d_theta, times),
        compliance=traj.compliance * timing.resample(at, ratio, times),
        root=root,
    )


def _animation_source(obj):
    """The hand animation to take as θ: the action playing, or, when that is one of this hand's own
    and its capture was taken from the animator's action, that action; on a bound rig with no action
    playing, the one bind moved to the NLA (:func:`bind.kept_action`)."""
    ad = obj.animation_data
    action = ad.action if ad is not None else None
    if action is not None and action.get(ownership.OWNER) == ownership.hand_id(obj):
        capture = ownership.capture_action(obj)
        name = capture.get("icap_source_action", "") if capture is not None else ""
        action = bpy.data.actions.get(name, action) if name else action
    action = action or bind.kept_action(obj)
    if action is None:
        raise solver.IcapError(
            f"hand {obj.name!r} has no animation of its own to take (keyframe its bones, then Interaction "
            f"from Animation)"
        )
    return action


def _sample_pose(scene, obj, bones, action, frames):
    """{model bone: (K, 4, 4) matrix_basis} of the hand's bones at scene ``frames``, ``action`` playing."""
    out = {b: [] for b in bones}
    cur = scene.frame_current
    with assigned(obj, action):
        try:
            for f in frames:
                scene.frame_set(int(f))
                for b, name in bones.items():
                    out[b].append(convert.array(obj.pose.bones[name].matrix_basis))
        finally:
            scene.frame_set(cur)
    return {b: np.array(v) for b, v in out.items()}


def interaction_from_animation(context, obj) -> solver.InteractionTrajectory:
    """Take the hand animation already on ``obj`` (keyframed by the animator, frames Start..End of the
    scene) as θ, with the compliance prior at the scene's Firmness (θr = θ, no capture, no sensor):
    stored as the hand's take, θr and C baked as by Estimate into a capture action of its own (a copy
    of the pose at each frame), so Resimulate works on it; the animator's action stays playing and is
    never changed.  On a bound rig the wrist is the rig's own ('RIG', :mod:`wrist`: the evaluated root
    bone with its parents, the same rule Resimulate then uses) and the animator's action also plays
    from the NLA (bind.keep_animation), under iCap's actions.  IcapError when the hand has no animation
    or the range is shorter than 2 frames."""
    model = rig.hand_model(obj)
    bones = convert.bone_map(obj, model)
    scene = context.scene
    source = _animation_source(obj)
    frames = np.arange(scene.frame_start, scene.frame_end + 1, dtype=float)
    if len(frames) < 2:
        raise solver.IcapError(f"scene frames {scene.frame_start}..{scene.frame_end}: need at least 2 frames")
    tm = timing.Timing(float(frames[0]), 0.0, timing.scene_fps(scene))
    times = tm.times(frames)
    theta, root, mode = _animated_take(scene, obj, model, bones, source, frames, tm)
    _retire_previous_import(obj)
    ownership.remove_markers(scene, obj)  # the previous take's contact events and failed steps
    _remember_hand(obj)
    ad = obj.animation_data
    slot, playing = ad.action_slot, ad.action is not None
    action = own(bake.new_action(obj, _name(obj, "capture")), obj, "capture")
    try:
        tm.to_idprops(action)
        action["icap_every_sample"] = False
        action["icap_source_action"] = source.name
        bake.write_pose(
            action,
            obj,
            model,
            theta,
            frames=frames,
            root=root if mode != "RIG" else None,
            bones=bones,
            key_root=mode != "RIG",
        )
        wrist.settle(obj, mode)
    finally:
        ad.action = source if playing else None  # None: it plays from the NLA, as before
        if playing and slot is not None and ad.action_slot != slot:
            ad.action_slot = slot
    obj[CAPTURE_PROP] = convert.take_to_idprops(times, theta, root, [], tm.fps)
    obj.pop(SOURCE_PROP, None)
    obj.pop(SOURCE_HAND_PROP, None)
    return estimate(context, obj)


def _animated_take(scene, obj, model, bones, source, frames, tm):
    """(θ (K, n), root (K, 4, 4) armature space, wrist mode) of the animation ``source`` at ``frames``:
    joint angles from the pose bones (convert.pose_to_angles); on a bound rig the root from its
    evaluated root bone (:func:`wrist.rig_wrist`, the wrist hinges at 0), with ``source`` put on the NLA
    so that it keeps driving the arm under iCap's actions."""
    groups = convert.bone_groups(model)
    bases = _sample_pose(scene, obj, bones, source, frames)
    rests = {b: convert.array(obj.data.bones[bones[b]].matrix_local) for b, _ in groups}
    theta, root, _ = convert.pose_to_angles(model, groups, bases, rests)
    if not wrist.is_bound(model):
        return theta, root, "CAPTURE"
    mode = wrist.set_mode(obj, model, bones, "RIG")
    bind.keep_animation(obj, source)
    with assigned(obj, source):
        root = wrist.rig_wrist(scene, obj, model, bones, tm, tm.times(frames))[1]
    theta[:, wrist.root_bone(model, bones)[1]] = 0.0
    return theta, root, mode


@dataclass
class Resimulation:
    """What :func:`resimulate` did: the solver's result, the bodies it collided with, the sample range
    (s0, s1) of the trajectory, its scene frames, issues (the result's, meshes cleaned, props made
    Animated, coarse moving meshes), and the run's frame figures on the scene's clock (the solver's
    message counts capture samples: :func:`scene_note`)."""

    result: solver.SynthesisResult
    bodies: list
    frames: tuple
    issues: list = field(default_factory=list)
    key_frames: np.ndarray = None
    scene_note: str = ""


@dataclass
class ResimJob:
    """Everything a resimulation needs, read from Blender by :func:`prepare_resimulation`; the solver
    run (:func:`run_resimulation`) touches no Blender data, so it can run in a thread."""

    obj: object
    model: object  # the hand at its world scale
    lab_model: object
    bones: dict
    times: np.ndarray
    root_lab: np.ndarray  # (T, 4, 4)
    traj: object  # θr, C at the capture rate, root in the world (metres)
    meshes: list
    bodies: list
    worlds: list  # (4, 4) each mesh's world matrix at the start (Blender units)
    timing: object
    every: bool
    unit: float
    span: tuple  # (s0, s1) samples
    settings: dict
    issues: list = field(default_factory=list)
    wrist: str = "CAPTURE"  # where the root comes from (:mod:`wrist`)
    parent_motion: np.ndarray = None  # (K, 4, 4) Q at the key frames, for a captured root on the object
    scene_range: tuple = None  # (start, end) the scene frames asked for (the panel's Start and End)
    key_frames: np.ndarray = None  # (K,) the scene frames the run keys (:func:`_range_key_frames`)


ESTIMATED_NOW = "no estimate baked on this hand (Estimate not run): estimated now, not baked"


def _current_trajectory(scene, obj, lab, bones, times, theta, root_lab, tracks, tm):
    """θr, C to resimulate: as baked (the animator's edits applied to the estimate), or estimated afresh.
    A prior take follows the Firmness as keyed now: C baked at the firmness of Estimate is rescaled by
    the prior's ratio C(φ now) / C(φ baked) (P2), so keys edited on the bones are kept as ratios."""
    est = _estimated(scene, obj, lab, times, theta, root_lab, tracks, tm)
    if tracks or PRIOR_PROP not in obj:
        baked = baked_trajectory(obj, lab, times, root_lab, est, bones)
        if baked is None and tracks:  # said: Resimulate ran before Estimate
            est.issues = [ESTIMATED_NOW, *est.issues]
        return baked or est
    phi = np.asarray(obj[PRIOR_PROP], float)
    if phi.shape != times.shape:
        return est
    then = _estimated(scene, obj, lab, times, theta, root_lab, tracks, tm, phi)
    baked = baked_trajectory(obj, lab, times, root_lab, then, bones)
    if baked is None:
        return est
    baked.compliance = baked.compliance * est.compliance / then.compliance
    baked.issues = est.issues
    return baked


def _scene_range(scene, settings):
    """(start, end) scene frames to resimulate: the panel's Start and End, 0 meaning the scene's."""
    start = settings.frame_start or scene.frame_start
    end = settings.frame_end or scene.frame_end
    if end < start:
        raise solver.IcapError(f"frame range {start}..{end}: End is before Start")
    return start, end


def _sample_range(scene_range, tm, times):
    """(s0, s1): the capture samples that cover the scene frames ``scene_range`` (start, end), from the
    last sample at or before Start to the first at or after End, so that both end frames are keyed (a
    range of one frame too), or to the capture's end on a side where the range takes in its first or
    last whole frame; IcapError when the range misses the capture."""
    start, end = scene_range
    f = tm.frames(times)
    if end < f[0] - 1e-6 or start > f[-1] + 1e-6:
        raise solver.IcapError(f"frame range {start}..{end} is outside the capture (frames {f[0]:.1f}..{f[-1]:.1f})")
    s0, s1 = 0, len(f)
    if start > np.ceil(f[0] - 1e-6):
        s0 = max(int(np.searchsorted(f, start + 1e-6, side="right")) - 1, 0)
    if end < np.floor(f[-1] + 1e-6):
        s1 = min(int(np.searchsorted(f, end - 1e-6, side="left")), len(f) - 1) + 1
    s1 = max(s1, s0 + 2)  # 2 samples at least
    if s1 > len(f):
        s0, s1 = max(len(f) - 2, 0), len(f)
    return s0, s1


def _range_key_frames(tm, times, span, every, scene_range):
    """The scene frames a resimulation of the samples ``span`` keys: those of ``tm.key_frames`` within
    ``scene_range`` (start, end)."""
    frames = tm.key_frames(times[span[0] : span[1]], every)
    return frames[(frames >= scene_range[0] - 1e-6) & (frames <= scene_range[1] + 1e-6)]


def _coarse_meshes(bodies):
    return [
        f"{b.name!r} moves with its vertices {b.vertex_spacing * 1e3:.0f} mm apart; edges of static meshes "
        f"can cut into its faces between them (contacts are found at its vertices): subdivide it"
        for b in bodies
        if b.dynamic and b.vertex_spacing > COARSE_VERTEX_SPACING
    ]


def _world_matrices(scene, objs, frames):
    """{object name: (K, 4, 4)} evaluated world matrices at scene ``frames`` (K,) (fractional allowed);
    the current frame is put back."""
    cur, sub = scene.frame_current, scene.frame_subframe
    out = {o.name: [] for o in objs}
    try:
        for f in frames:
            scene.frame_set(int(np.floor(f)), subframe=float(f - np.floor(f)))
            for o in objs:
                out[o.name].append(convert.array(o.matrix_world))
    finally:
        scene.frame_set(cur, subframe=sub)
    return {k: np.array(v) for k, v in out.items()}


def _placed_world(scene, obj, tm, times):
    """T_world_arm (4, 4) or (T, 4, 4) of an armature whose root motion iCap keys on the object: its
    parent's evaluated world (if any) · matrix_parent_inverse · the placement stored at Import
    (convert.placement), so the solver's root is placement·root_lab as written, not read back from
    whichever action is assigned."""
    P = convert.placement(obj)
    if obj.parent is None:
        return P
    return _hand_world(scene, obj.parent, tm, times) @ convert.array(obj.matrix_parent_inverse) @ P


def _hand_world(scene, obj, tm, times):
    """T_world_arm at the capture times (T, 4, 4), or (4, 4) when the armature does not move."""
    ends = tm.frames(times[[0, -1]])
    W = _world_matrices(scene, [obj], ends)[obj.name]
    if np.allclose(W[0], W[1], atol=1e-9):
        return W[0]
    frames = np.arange(np.floor(ends[0]), np.ceil(ends[1]) + 1)
    W = _world_matrices(scene, [obj], frames)[obj.name]
    return timing.resample(tm.times(frames), W, times)


def _prop_state(m, obj):
    """A prop's world matrix and dynamic flag as they were before this hand changed it, or None."""
    if ownership.PROP_STATE not in m:
        return None
    state = __import__("json").loads(m[ownership.PROP_STATE])
    if state.get("owner") != ownership.hand_id(obj) or "world" not in state:
        return None
    return np.array(state["world"], float).reshape(4, 4), not state.get("kinematic", False)


def _bodies(context, obj, meshes, frame, end_frame, u):
    """Solver bodies of ``meshes`` at scene ``frame`` (evaluated), their world matrices, and issues."""
    scene = context.scene
    cur, sub = scene.frame_current, scene.frame_subframe
    bodies, worlds, issues = [], [], []
    try:
        scene.frame_set(int(frame))
        depsgraph = context.evaluated_depsgraph_get()
        for m in meshes:
            before = _prop_state(m, obj)
            M = convert.array(m.matrix_world) if before is None else before[0]
            rb = m.rigid_body
            dyn = None if before is None else bool(rb is not None and rb.type == "ACTIVE" and before[1])
            b, cleaned = convert.mesh_body(m, depsgraph, u, world=M, dynamic=dyn)
            bodies.append(b)
            worlds.append(M)
            issues += cleaned
    finally:
        scene.frame_set(cur, subframe=sub)
    return bodies, worlds, issues


_SHAPE_SAMPLES = 6  # scene frames over the simulated span at which a prop that may deform is compared


def _may_deform(m):
    """Whether the prop ``m``'s evaluated surface can change in its own frame over time: shape keys,
    modifiers, an armature or lattice parent, animated object data, or not a mesh (a curve's or text's)."""
    data = getattr(m, "data", None)
    return bool(
        m.type != "MESH"
        or m.modifiers
        or (data is not None and (getattr(data, "shape_keys", None) or data.animation_data))
        or m.parent_type in ("ARMATURE", "LATTICE")
    )


def _check_rigid(context, meshes, f0, f1, u):
    """IcapError naming the prop and the frame when a prop's evaluated surface, in its own coordinates,
    moves over the simulated frames f0..f1 (sampled at _SHAPE_SAMPLES frames) by more than 1e-5 of its
    size: the solver's props are rigid, and the surface at f0 would be simulated all through."""
    scene = context.scene
    frames = np.unique(np.round(np.linspace(f0, f1, _SHAPE_SAMPLES)).astype(int))
    suspects = [m for m in meshes if _may_deform(m)]
    if not suspects or len(frames) < 2:
        return
    cur, sub = scene.frame_current, scene.frame_subframe
    shapes = {m.name: [] for m in suspects}
    try:
        for f in frames:
            scene.frame_set(int(f))
            dg = context.evaluated_depsgraph_get()
            for m in suspects:
                shapes[m.name].append(convert.evaluated_vertices(m, dg))
    finally:
        scene.frame_set(cur, subframe=sub)
    for m in suspects:
        first, scale = shapes[m.name][0], convert.object_scale(m).mean() * u
        size = np.ptp(first, axis=0).max() if len(first) else 0.0
        for f, V in zip(frames[1:], shapes[m.name][1:]):
            moved = np.inf if V.shape != first.shape else (np.abs(V - first).max() if len(V) else 0.0)
            if moved > 1e-5 * max(size, 1e-9):
                how = "its vertex count changes" if V.shape != first.shape else f"by {moved * scale * 1e3:.3g} mm"
                raise solver.IcapError(
                    f"{m.name!r} changes its shape during the take ({how} from frame {frames[0]} to frame {f}: "
                    f"shape keys, an armature, animated modifiers or physics): a prop is rigid; apply or bake "
                    f"its deformation away, or resimulate against a still copy"
                )


def _prop_paths(scene, meshes, bodies, worlds, tm, times, u):
    """The static bodies whose evaluated world moves over the take (their own animation, a parent, a
    constraint) as kinematic bodies following it: pose (T, 4, 4) = W(t)·W₀⁻¹ (metres) at the capture
    times, W₀ the world their vertices were taken at.  -> (bodies, issues)."""
    ends = tm.frames(times[[0, -1]])
    frames = np.arange(np.floor(ends[0]), np.ceil(ends[1]) + 1)
    moving = [(k, m) for k, (m, b) in enumerate(zip(meshes, bodies)) if not b.dynamic]
    if not moving:
        return bodies, []
    W = _world_matrices(scene, [m for _, m in moving], frames)
    out, issues = list(bodies), []
    for k, m in moving:
        if np.allclose(W[m.name], W[m.name][0], atol=1e-7):
            continue
        rel = W[m.name] @ np.linalg.inv(worlds[k])
        stretch = convert.scale_drift(W[m.name], worlds[k])  # (K,) its scale's change
        if stretch.max() > convert.SCALE_TOL:
            f = frames[int(np.argmax(stretch))]
            raise solver.IcapError(
                f"{m.name!r} changes its scale during the take (by {100 * stretch.max():.3g} % at frame "
                f"{f:g}, its parents' included): a prop keeps its shape; key its location and rotation only"
            )
        rel[:, :3, :3] /= np.linalg.norm(rel[:, :3, :3], axis=1, keepdims=True)
        rel[:, :3, 3] *= u
        out[k] = replace(bodies[k], pose=timing.resample_poses(tm.times(frames), rel, times))
        issues.append(f"{m.name!r} moves during the take: simulated as an animated (kinematic) prop")
    return out, issues


def _rate_changed(scene, tm) -> list:
    """The issue (a list of one str, or none) when the scene's frame rate is no longer the one the take
    was keyed at: its keys stay on their frames (:mod:`timing`), so the take and its resimulation play
    faster or slower than captured."""
    fps = timing.scene_fps(scene)
    if abs(fps - tm.fps) <= 1e-6 * tm.fps:
        return []
    return [
        f"the scene runs at {fps:g} fps but the take was keyed at {tm.fps:g} fps: its keys (and the "
        f"resimulation's) stay on their frames and play {fps / tm.fps:.3g}x as fast as captured; import it "
        f"again to key it at {fps:g} fps"
    ]


def prepare_resimulation(context, obj, meshes, wrist_from=None) -> ResimJob:
    """Read what a resimulation of ``obj`` against ``meshes`` needs from the scene: the trajectory
    (baked, with the animator's edits, or estimated afresh), the hand's world pose and scale over the
    take (its wrist as :mod:`wrist` says), the props' evaluated world meshes (cleaned) at the first
    simulated frame.  Nothing is written but, with ``wrist_from`` ('RIG' or 'CAPTURE' on a bound rig),
    the hand's wrist option (:func:`wrist.set_mode`), before anything is read."""
    if not meshes:
        raise solver.IcapError("select one or more mesh objects to resimulate against")
    scene, settings = context.scene, context.scene.icap
    lab = rig.hand_model(obj)
    bones = convert.bone_map(obj, lab)
    if wrist_from:
        wrist.set_mode(obj, lab, bones, wrist_from)
    times, theta, root_lab, tracks, _ = _stored_take(obj, lab)
    _, tm, every = _capture_action(obj)
    traj = _current_trajectory(context.scene, obj, lab, bones, times, theta, root_lab, tracks, tm)
    frames_wanted = _scene_range(scene, settings)
    s0, s1 = _sample_range(frames_wanted, tm, times)
    keys = _range_key_frames(tm, times, (s0, s1), every, frames_wanted)
    u = unit(scene)
    mode = wrist.mode(obj, lab)
    arm, root_lab, Q = _hand_root(scene, obj, lab, bones, mode, tm, times, root_lab, keys)
    if mode == "RIG":
        theta_r, C = wrist.kinematic_wrist(lab, bones, traj.theta_r, traj.compliance)
        traj = replace(traj, theta_r=theta_r, compliance=C)
    root, k = convert.solver_root(arm, u, root_lab, f"armature {obj.name!r}")
    f0, f1 = tm.frames(times[[s0, s1 - 1]])
    bodies, worlds, issues = _bodies(context, obj, meshes, round(float(f0)), round(float(f1)), u)
    _check_rigid(context, meshes, round(float(f0)), round(float(f1)), u)
    bodies, moved = _prop_paths(scene, meshes, bodies, worlds, tm, times, u)
    issues += moved
    first = traj.issues[:1]  # the prior, or that the estimate was made now: said plainly
    issues = (first if (not tracks or first == [ESTIMATED_NOW]) else []) + issues
    issues += wrist.captured_start_issues(scene, obj, lab, bones, mode, tm, times, root_lab)
    issues += _rate_changed(scene, tm)
    traj = solver.InteractionTrajectory(times=times, theta_r=traj.theta_r, compliance=traj.compliance, root=root)
    opts = {
        "friction_directions": settings.friction_directions,
        "compliance_scale": settings.compliance_scale,
        "substeps": settings.substeps,
        "friction": settings.friction,
        "response_time": settings.response_time,
        "depenetration_time": settings.depenetration_time,
    }
    job = ResimJob(
        obj,
        convert.scaled_model(lab, k),
        lab,
        bones,
        times,
        root_lab,
        traj,
        list(meshes),
        bodies,
        worlds,
        tm,
        every,
        u,
        (s0, s1),
        opts,
        issues,
        mode,
        Q,
        frames_wanted,
        keys,
    )
    return job


def _hand_root(scene, obj, model, bones, mode, tm, times, root_lab, key_frames):
    """(T_world_arm, root_lab, Q) the solver's root is made of (convert.solver_root), the one rule for
    every stage: the rig's evaluated wrist ('RIG', :func:`wrist.rig_wrist`); the captured root on the
    object at the placement it had before the keys, whatever action plays now, with the arm's motion Q
    at ``key_frames`` undone by the keys (:func:`wrist.parent_motion`); or the root bone's captured
    root in the object's evaluated world."""
    if mode == "RIG":
        arm, root_lab = wrist.rig_wrist(scene, obj, model, bones, tm, times)
        return arm, root_lab, None
    if convert.root_on_object(obj, model, bones):
        Q = wrist.parent_motion(scene, obj, model, bones, key_frames)
        return _placed_world(scene, obj, tm, times), root_lab, Q
    return _hand_world(scene, obj, tm, times), root_lab, None


def run_resimulation(job, on_frame=None, cancel=None) -> solver.SynthesisResult:
    """The solver run of a prepared job (no Blender data touched).  on_frame(k, T): progress; cancel():
    True to stop (raises :class:`Cancelled`)."""

    def progress(k, T):
        if on_frame is not None:
            on_frame(k, T)
        if cancel is not None and cancel():
            raise Cancelled(f"cancelled at frame {k + 1} of {T}")

    o = job.settings
    return solver.synthesize(
        job.model,
        job.traj,
        solver.Scene(job.bodies, friction=o["friction"]),
        o["friction_directions"],
        compliance_scale=o["compliance_scale"],
        substeps=o["substeps"],
        response_time=o["response_time"],
        depenetration_time=o["depenetration_time"],
        frame_range=job.span,
        on_frame=progress,
    )


def _write_hand(job, res, frames, at, pose, capture_range):
    """The hand's new action: ``pose`` (K, n) keyed at ``frames`` (K,) (times ``at``), its root unless the
    rig drives it, and the contact forces (0 one frame outside a range within ``capture_range``)."""
    obj = job.obj
    s0, s1 = job.span
    t = job.times[s0:s1]
    action = own(bake.new_action(obj, _name(obj, "resimulated")), obj, "resimulated")
    job.timing.to_idprops(action)
    root = timing.resample_poses(t, job.root_lab[s0:s1], at) if job.wrist != "RIG" else None
    place = convert.placement(obj) if job.parent_motion is not None else None
    bake.write_pose(
        action,
        job.obj,
        job.lab_model,
        pose,
        frames=frames,
        root=root,
        bones=job.bones,
        placement=place,
        parent_motion=job.parent_motion,
        key_root=job.wrist != "RIG",
    )
    wrist.settle(obj, job.wrist)
    force = np.linalg.norm(res.proxy_forces, axis=2)  # (T, P) N
    if force.shape[1]:
        obj[FORCES_PROP] = [0.0] * force.shape[1]
        vec = timing.resample(t, res.proxy_forces.reshape(len(t), -1), at)  # (K, 3P) N, world
        keys, force_k, vec = _zero_beyond(capture_range, frames, timing.resample(t, force, at), vec)
        obj[overlay.VECTOR_PROP] = [0.0] * vec.shape[1]
        for p in range(force.shape[1]):
            bake._write_curve(action, obj, f'["{FORCES_PROP}"]', p, "iCap contact forces", keys, force_k[:, p])
        for i in range(vec.shape[1]):
            bake._write_curve(action, obj, f'["{overlay.VECTOR_PROP}"]', i, "iCap contact forces", keys, vec[:, i])
    bake.refresh(obj)
    return action


def _zero_beyond(capture_range, frames, *values):
    """(frames', values'...): ``frames`` (K,) with a key of 0 one frame before and after them where the
    capture (its action's ``capture_range``) goes on there (a resimulated range), so that the contact
    forces do not hold their range's last values over the capture around it; ``values`` (K, m) each."""
    lo, hi = capture_range
    edges = [f for f in (frames[0] - 1.0, frames[-1] + 1.0) if lo - 1e-6 <= f <= hi + 1e-6]
    if not edges:
        return (frames, *values)
    keys = np.r_[frames, edges]
    order = np.argsort(keys, kind="stable")
    return (keys[order], *(np.vstack([v, np.zeros((len(edges), v.shape[1]))])[order] for v in values))


def _write_prop(job, m, M0, poses, frames, at):
    """A dynamic prop's resimulated motion as an action of its own; an Active Rigid Body made Animated
    (kinematic) so that it plays these keys back, not Blender's simulation (Clear puts it back)."""
    s0, s1 = job.span
    worlds = timing.resample(job.times[s0:s1], convert.body_worlds(M0, poses, job.unit), at)
    parent = convert.array(m.matrix_world) @ np.linalg.inv(convert.array(m.matrix_basis))
    loc, q, scale = convert.decompose(np.linalg.inv(parent) @ worlds)
    rb = m.rigid_body
    prev = m.animation_data.action if m.animation_data is not None else None
    ownership.remember_prop(
        m,
        job.obj,
        action=prev.name if prev is not None and prev.get(ownership.OWNER) is None else "",
        kinematic=bool(rb.kinematic) if rb is not None else False,
        basis=convert.array(m.matrix_basis).ravel().tolist(),
        world=np.asarray(M0).ravel().tolist(),
        rotation_mode=m.rotation_mode,
    )
    act = own(bake.new_action(m, _name(job.obj, f"resimulated {m.name}")), job.obj, "resimulated prop")
    T = np.tile(np.eye(4), (len(loc), 1, 1))
    T[:, :3, :3] = solver.spatial.matrix_from_quaternion(q)
    T[:, :3, 3] = loc
    bake.write_object_motion(act, m, T, frames=frames, scale=scale[0])
    if rb is not None:
        rb.kinematic = True
    bake.refresh(m)


def _failed_markers(scene, obj, job, failed):
    """A timeline marker at the scene frame of the first capture sample of each run of failed ones."""
    ownership.remove_markers(scene, obj, prefix="icap LCP failed")
    failed = sorted(int(f) for f in failed)
    starts = [f for i, f in enumerate(failed) if i == 0 or failed[i - 1] != f - 1]
    for f in starts:
        ownership.add_marker(scene, obj, "icap LCP failed", _scene_frame(job, f))


def _outside_range(scene_range, take_range):
    """The issue (a list of one str, or none) when the resimulated frames ``scene_range`` leave part of
    the take (``take_range``, its action's frames) as captured: there no prop acts on the hand."""
    lo, hi = scene_range
    parts = [f"{a:g}-{b:g}" for a, b in ((take_range[0], lo - 1), (hi + 1, take_range[1])) if b >= a]
    if not parts:
        return []
    return [
        f"frames {' and '.join(parts)}, outside the resimulated range {lo:g}-{hi:g}, keep the captured "
        f"motion: no prop acts there (where the capture went into one, it still does)"
    ]


def write_resimulation(context, job, res) -> Resimulation:
    """Write a finished run: a new action for the hand (named after it) with the pose and the contact
    force on each proxy (``icap_contact_force``, N, keyed), one for each dynamic prop (named after the
    hand and the prop), timeline markers where the LCP failed; the original animation is kept."""
    s0, s1 = job.span
    frames = job.key_frames
    at = job.timing.times(frames)
    issues = list(job.issues)
    capture = ownership.capture_action(job.obj)
    pose = timing.resample(job.times[s0:s1], res.theta, at)
    action = _write_hand(job, res, frames, at, pose, tuple(capture.frame_range))
    bake.keep_outside(action, capture, job.obj, *job.scene_range)
    issues += _outside_range(job.scene_range, tuple(capture.frame_range))
    for i, (m, b, M0) in enumerate(zip(job.meshes, job.bodies, job.worlds)):
        if b.dynamic:
            if m.rigid_body is not None and not m.rigid_body.kinematic:
                issues.append(f"{m.name!r}: Rigid Body set to Animated to play iCap's motion back (Clear restores it)")
            _write_prop(job, m, M0, res.body_poses[:, i], frames, at)
    obj = job.obj
    obj["icap_failed_frames"] = _scene_frames(job, res.failed_frames)
    _failed_markers(context.scene, obj, job, res.failed_frames)
    issues += _coarse_meshes(job.bodies) + list(res.issues)
    note = scene_note(job, res, pose)
    return Resimulation(res, job.bodies, (s0, s1), issues=issues, key_frames=frames, scene_note=note)


def _largest_turn(job, frames, theta):
    """(degrees, joint name, frame a, frame b): the largest |Δθ| of a joint between two consecutive keyed
    scene frames ``frames`` (K,) of the written pose θ (K, n); None for fewer than two frames."""
    if len(frames) < 2:
        return None
    step = np.abs(np.diff(theta, axis=0))  # (K - 1, n)
    k, j = np.unravel_index(int(step.argmax()), step.shape)
    return float(np.degrees(step[k, j])), job.model.names[j], int(round(frames[k])), int(round(frames[k + 1]))


def _scene_frame(job, sample, up=False):
    """The scene frame the capture sample ``sample`` (an index into the take's times) falls on (the
    nearest; ``up``: the first at or after it, where what the sample reached is shown)."""
    frame = float(job.timing.frames(job.times[sample]))
    return int(np.ceil(frame - 1e-6) if up else round(frame))


def _scene_frames(job, samples):
    """The scene frames (sorted, each once) that the capture samples ``samples`` fall on."""
    return sorted({_scene_frame(job, f) for f in samples})


def scene_note(job, res, pose) -> str:
    """The run's frame figures on the scene's clock: where the start-inside ramp ends (the scene frame
    from which the hand is out, with the capture samples and milliseconds it took, or that it is not
    out by the range's last), the scene frames
    of failed steps, and the largest joint turn between two keyed scene frames of the written ``pose``
    (K, n) at ``job.key_frames`` (:func:`_largest_turn`: ramp and escapes included, which the message's
    per-sample figures are not)."""
    s0, s1 = job.span
    parts = []
    n = res.start_frames
    if 0 < n < s1 - s0:
        t = job.times[s0 + n] - job.times[s0]
        frame = _scene_frame(job, s0 + n, up=True)
        took = float(job.timing.frames(job.times[s0 + n]) - job.timing.frames(job.times[s0]))  # scene frames
        pop = ": the hand pops out within two frames, raise Depenetration Time to see it come out" if took < 2 else ""
        parts.append(
            f"the start inside is resolved by scene frame {frame} ({n} capture samples, {t * 1e3:.0f} ms){pop}"
        )
    elif n and res.start_overlap > 0:
        last = int(round(job.key_frames[-1]))
        parts.append(f"the start inside is NOT resolved by scene frame {last}, the range's last")
    if res.failed_frames:
        failed = _scene_frames(job, res.failed_frames)
        parts.append(
            f"failed steps on scene frames {', '.join(map(str, failed[:10]))}{' ...' if len(failed) > 10 else ''}"
        )
    turn = _largest_turn(job, job.key_frames, pose)
    if turn is not None:
        deg, joint, a, b = turn
        parts.append(f"the largest joint turn between two scene frames is {deg:.3g}° ({joint}, frames {a}-{b})")
    if not parts:
        return ""
    return f"; in the scene ({job.timing.fps:g} fps): " + "; ".join(parts)


def resimulate(context, obj, meshes, on_frame=None, cancel=None, wrist_from=None) -> Resimulation:
    """Resimulate the interaction of ``obj`` (as baked, or estimated afresh if nothing is) against the
    mesh objects ``meshes`` with the scene's settings (solver.synthesize): prepare (read), run (solver),
    write (new actions; the original animation is not touched).  on_frame(k, T): progress; cancel():
    True to stop, raising :class:`Cancelled` with nothing written.  wrist_from: 'RIG' or 'CAPTURE' on
    a bound rig (None: as imported), see :func:`prepare_resimulation`."""
    job = prepare_resimulation(context, obj, meshes, wrist_from)
    res = run_resimulation(job, on_frame, cancel)
    return write_resimulation(context, job, res)


def _mesh_parts(path):
    """[(vertices (V, 3), faces (F, 3)), ...] of an OBJ, PLY or STL file by trimesh's format readers
    alone: their UVs, materials and textures are never turned into visuals (which needs Pillow)."""
    from trimesh.exchange import obj, ply, stl

    ext = Path(path).suffix.lower()
    readers = {".obj": obj.load_obj, ".ply": ply.load_ply, ".stl": stl.load_stl}
    if ext not in readers:
        raise solver.IcapError(f"{path}: not a mesh file this reads (OBJ, PLY or STL)")
    with open(path, "rb") as f:
        kw = {"skip_materials": True} if ext != ".stl" else {}
        d = readers[ext](f, **kw)
    parts = d["geometry"].values() if "geometry" in d else [d]
    return [(np.asarray(g["vertices"], float), _triangles(g["faces"])) for g in parts if len(g.get("faces", []))]


def _triangles(faces):
    """Faces (F, k) as triangles (F·(k−2), 3), polygons fanned from their first corner."""
    f = np.asarray(faces, np.int64)
    return np.concatenate([f[:, [0, i, i + 1]] for i in range(1, f.shape[1] - 1)])


def read_mesh_file(path):
    """(vertices (V, 3), faces (F, 3)) of a mesh file, its parts joined; IcapError, one line naming the
    file, when it cannot be read or has no faces."""
    try:
        parts = _mesh_parts(path)
    except solver.IcapError:
        raise
    except OSError as e:
        raise solver.IcapError(f"{path}: cannot be read ({e.strerror or e})") from None
    except Exception as e:  # a format reader's own error, whatever its type
        msg = " ".join(str(e).split()) or type(e).__name__
        raise solver.IcapError(f"{path}: not a readable mesh ({msg})") from None
    if not parts:
        raise solver.IcapError(f"{path}: has no faces")
    offsets = np.cumsum([0] + [len(v) for v, _ in parts])
    return np.concatenate([v for v, _ in parts]), np.concatenate([f + o for (_, f), o in zip(parts, offsets)])


def mesh_object(path, scale=None, at=None, up=None):
    """A Blender mesh object from a mesh file (:func:`read_mesh_file`), linked to the active collection.
    OBJ files are y-up unless ``up`` says otherwise (Blender's OBJ importer assumes the same): y-up is
    turned to the z-up world.  scale: the size (m) of its largest side; at: where its top centre goes (m)."""
    v, faces = read_mesh_file(path)
    if (up or ("y" if Path(path).suffix.lower() == ".obj" else "z")) == "y":
        v = v[:, [0, 2, 1]] * [1, -1, 1]  # (x, y, z)_y-up -> (x, -z, y)
    if scale:
        v = v * (scale / np.ptp(v, axis=0).max())
    if at is not None:
        v = v - [v[:, 0].mean(), v[:, 1].mean(), v[:, 2].max()] + np.asarray(at)
    data = bpy.data.meshes.new(Path(path).stem)
    data.from_pydata(v.tolist(), [], faces.tolist())
    obj = bpy.data.objects.new(Path(path).stem, data)
    bpy.context.collection.objects.link(obj)
    return obj
