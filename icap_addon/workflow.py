"""The add-on's steps on Blender data, shared by the operators, the batch and the demo: import a
capture, estimate the interaction, resimulate it.  Each reads Blender data (through :mod:`convert`),
calls the solver and writes Blender data; bad input raises :class:`solver.IcapError` with a message
naming what is wrong (the operators report it), and soft problems come back as ``issues`` lists.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import bpy
import numpy as np

from . import bake, convert, rig
from ._solver import solver

ACTION_PREFIX = "iCap"
CAPTURE_PROP = "icap_capture"
EVENTS_PROP = "icap_events"
COARSE_VERTEX_SPACING = 0.005  # m: a moving mesh coarser than this is warned about (README, limitations)


def capture_setup(path, model, settings) -> solver.CaptureSetup:
    """The capture setup of ``path`` (:func:`solver.setup.setup_beside`), with the scene's marker-set
    file and sensor object in place of its own."""
    setup = solver.setup.setup_beside(path, model)
    if settings.marker_set_file:
        setup.marker_set = solver.load_marker_set(bpy.path.abspath(settings.marker_set_file), model)
    if settings.sensor_object is not None and setup.sensors:
        setup.sensors[0] = replace(setup.sensors[0], pose=convert.array(settings.sensor_object.matrix_world))
    return setup


def _load_take(path, model, settings):
    bound = getattr(model, "binding", None) is not None  # a bound rig: solved on the default hand, retargeted
    source = solver.default_hand() if bound else model
    try:
        take = solver.load_take(path, source, setup=capture_setup(path, source, settings))
    except OSError as e:
        raise solver.IcapError(f"{path}: cannot be read ({e.strerror or e})") from None
    return solver.rig_model.retarget_take(take, source, model, model.binding) if bound else take


def _sensor_empties(context, sensors):
    for s in sensors:
        e = bpy.data.objects.new(f"iCap sensor {s.name}", None)
        e.empty_display_type = "ARROWS"
        e.empty_display_size = 0.02
        e.matrix_world = convert.matrix(s.pose)
        context.collection.objects.link(e)


def import_capture(context, obj, path, markers=True) -> solver.Take:
    """Read the capture ``path`` onto the hand ``obj``: IK motion into a new action, marker empties
    (``markers``), sensor empties, the take kept on the object for estimation; the scene's frame range
    and rate set to the capture's.  IcapError when it cannot be read or its markers do not fit."""
    model = rig.hand_model(obj)
    settings = context.scene.icap
    take = _load_take(path, model, settings)
    ik = take.ik
    if ik.flagged.all():
        raise solver.IcapError(f"the capture's markers do not fit this rig: {ik.message}")
    scene = context.scene
    start = scene.frame_start
    action = bake.new_action(obj, f"{ACTION_PREFIX} capture")
    obj["icap_capture_action"] = action.name
    bake.write_pose(action, obj, model, ik.theta, frame_start=start)
    bake.write_object_motion(action, obj, ik.root, frame_start=start)
    bake.refresh(obj)
    if markers:
        bake.marker_empties(context, take.capture, start, f"{ACTION_PREFIX} markers")
    _sensor_empties(context, take.setup.sensors)
    obj[CAPTURE_PROP] = convert.take_to_idprops(take.capture.times, ik.theta, ik.root, take.tracks, take.capture.rate)
    scene.frame_end = start + len(ik.theta) - 1
    scene.render.fps = int(round(take.capture.rate))
    settings.capture_file = str(path)
    settings.capture_rate = take.capture.rate
    return take


def _stored_take(obj, model):
    if CAPTURE_PROP not in obj:
        raise solver.IcapError("no capture imported on this hand (Import Capture, then Estimate)")
    return convert.take_from_idprops(obj[CAPTURE_PROP].to_dict(), model.n)


def estimate(context, obj) -> solver.InteractionTrajectory:
    """Estimate the interaction of the capture imported on ``obj`` (solver.estimate_interaction), bake
    θr and C as animated pose-bone properties, a timeline marker per contact event (" !" when some of
    its joint estimates are flagged) and the events as JSON; returns the solver's trajectory."""
    model = rig.hand_model(obj)
    times, theta, root, tracks, _ = _stored_take(obj, model)
    traj = solver.estimate_interaction(model, times, theta, tracks, root=root)
    start = context.scene.frame_start
    action = bpy.data.actions.get(obj.get("icap_capture_action", "")) or obj.animation_data.action
    bake.write_bone_property(action, obj, model, "icap_theta_r", traj.theta_r, frame_start=start)
    bake.write_bone_property(action, obj, model, "icap_compliance", traj.compliance, frame_start=start)
    bake.refresh(obj)
    markers = context.scene.timeline_markers
    for m in [m for m in markers if m.name.startswith("icap ")]:
        markers.remove(m)
    for e in traj.events:
        markers.new(f"icap {tracks[e.track].name or e.track}{' !' if e.flagged.any() else ''}", frame=start + e.frame)
    obj[EVENTS_PROP] = convert.events_to_json(traj.events, tracks)
    return traj


def baked_trajectory(obj, model, times, root, frame_start):
    """The interaction trajectory as baked on the pose bones (edits of the animator included), or None."""
    capture = bpy.data.actions.get(obj.get("icap_capture_action", ""))
    if capture is None:
        return None
    frames = frame_start + np.arange(len(times), dtype=float)
    theta_r = bake.read_bone_property(capture, obj, model, "icap_theta_r", frames)
    C = bake.read_bone_property(capture, obj, model, "icap_compliance", frames)
    if theta_r is None or C is None:
        return None
    return solver.InteractionTrajectory(times=times, theta_r=theta_r, compliance=C, root=root)


@dataclass
class Resimulation:
    """What :func:`resimulate` did: the solver's result, the bodies it collided with, the frame range
    (s0, s1) of the trajectory, and issues (the result's and warnings about coarse moving meshes)."""

    result: solver.SynthesisResult
    bodies: list
    frames: tuple
    issues: list = field(default_factory=list)


def _frame_range(settings, scene_start, T):
    s0 = max(settings.frame_start - scene_start, 0) if settings.frame_start else 0
    s1 = min(settings.frame_end - scene_start + 1, T) if settings.frame_end else T
    if not 0 <= s0 < s1:
        raise solver.IcapError(
            f"frame range {settings.frame_start}..{settings.frame_end} is empty or outside the capture"
        )
    return s0, s1


def _coarse_meshes(bodies):
    return [
        f"{b.name!r} moves with its vertices {b.vertex_spacing * 1e3:.0f} mm apart; edges of static meshes "
        f"can cut into its faces between them (contacts are found at its vertices): subdivide it"
        for b in bodies
        if b.dynamic and b.vertex_spacing > COARSE_VERTEX_SPACING
    ]


def _write_resimulation(obj, model, meshes, run, root, start):
    res = run.result
    action = bake.new_action(obj, f"{ACTION_PREFIX} resimulated")
    bake.write_pose(action, obj, model, res.theta, frame_start=start)
    bake.write_object_motion(action, obj, root, frame_start=start)
    bake.refresh(obj)
    for m, b, poses in zip(meshes, run.bodies, np.moveaxis(res.body_poses, 1, 0)):
        if b.dynamic:
            act = bake.new_action(m, f"{ACTION_PREFIX} resimulated {m.name}")
            bake.write_object_motion(act, m, poses, frame_start=start, scale=convert.object_scale(m))
            bake.refresh(m)
    obj["icap_failed_frames"] = [int(f) for f in res.failed_frames]


def resimulate(context, obj, meshes, on_frame=None) -> Resimulation:
    """Resimulate the interaction of ``obj`` (as baked, or estimated afresh if nothing is) against the
    mesh objects ``meshes`` with the scene's settings (solver.synthesize); writes new actions for the
    hand and each dynamic mesh (the original animation is not touched).  on_frame(k, T): progress."""
    if not meshes:
        raise solver.IcapError("select one or more mesh objects to resimulate against")
    settings = context.scene.icap
    model = rig.hand_model(obj)
    times, theta, root, tracks, _ = _stored_take(obj, model)
    traj = baked_trajectory(obj, model, times, root, context.scene.frame_start)
    if traj is None:  # nothing baked (or deleted): estimate afresh
        traj = solver.estimate_interaction(model, times, theta, tracks, root=root)
    depsgraph = context.evaluated_depsgraph_get()
    bodies = [convert.mesh_body(m, depsgraph) for m in meshes]
    s0, s1 = _frame_range(settings, context.scene.frame_start, len(times))
    res = solver.synthesize(
        model,
        traj,
        solver.Scene(bodies, friction=settings.friction),
        settings.friction_directions,
        compliance_scale=settings.compliance_scale,
        substeps=settings.substeps,
        frame_range=(s0, s1),
        on_frame=on_frame,
    )
    run = Resimulation(res, bodies, (s0, s1), issues=_coarse_meshes(bodies) + list(res.issues))
    _write_resimulation(obj, model, meshes, run, traj.root[s0:s1], context.scene.frame_start + s0)
    return run


def mesh_object(path, scale=None, at=None, up=None):
    """A Blender mesh object from a mesh file (trimesh), linked to the active collection.  OBJ files are
    y-up unless ``up`` says otherwise (Blender's OBJ importer assumes the same): y-up is turned to the
    z-up world.  scale: the size (m) of its largest side; at: where its top centre goes (m)."""
    import trimesh

    mesh = trimesh.load(path, force="mesh", process=False)
    v = np.asarray(mesh.vertices, float)
    if (up or ("y" if Path(path).suffix.lower() == ".obj" else "z")) == "y":
        v = v[:, [0, 2, 1]] * [1, -1, 1]  # (x, y, z)_y-up -> (x, -z, y)
    if scale:
        v = v * (scale / np.ptp(v, axis=0).max())
    if at is not None:
        v = v - [v[:, 0].mean(), v[:, 1].mean(), v[:, 2].max()] + np.asarray(at)
    data = bpy.data.meshes.new(Path(path).stem)
    data.from_pydata(v.tolist(), [], np.asarray(mesh.faces).tolist())
    obj = bpy.data.objects.new(Path(path).stem, data)
    bpy.context.collection.objects.link(obj)
    return obj
