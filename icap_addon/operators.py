"""Operators: read properties, call the solver, write the result, report.  Errors become reports and
CANCELLED, with the scene unchanged (work is done on arrays first, Blender data written last)."""
import json
from dataclasses import replace
from pathlib import Path

import bpy
import numpy as np
from bpy_extras.io_utils import ImportHelper
from mathutils import Matrix

from . import bake, convert, rig
from ._solver import solver

ACTION_PREFIX = "iCap"
CAPTURE_PROP = "icap_capture"
EVENTS_PROP = "icap_events"
COARSE_VERTEX_SPACING = 0.005    # m: a moving mesh coarser than this is warned about (README, limitations)


def _hand(context):
    return rig.hand_model(context.active_object)


def _armature_active(context):
    o = context.active_object
    return o is not None and o.type == "ARMATURE"


def _baked_trajectory(obj, model, times, root, frame_start):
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


def _setup(path, model, settings):
    """The capture setup: <capture>.json beside the file (if any), with the scene's marker-set file
    and sensor object in place of its own."""
    side = Path(path).with_suffix(".json")
    setup = solver.setup.load_capture_setup(side, model) if side.exists() else solver.CaptureSetup()
    if settings.marker_set_file:
        setup.marker_set = solver.load_marker_set(bpy.path.abspath(settings.marker_set_file), model)
    if settings.sensor_object is not None and setup.sensors:
        setup.sensors[0] = replace(setup.sensors[0], pose=np.array(settings.sensor_object.matrix_world))
    return setup


class ICAP_OT_add_hand(bpy.types.Operator):
    """Add the built-in adult right hand as an armature with its hinge metadata and collision proxies"""

    bl_idname = "icap.add_hand"
    bl_label = "Add iCap Hand"
    bl_options = {"REGISTER", "UNDO"}

    hand_length: bpy.props.FloatProperty(name="Hand Length", description="Wrist crease to middle fingertip",
                                         default=0.19, min=0.1, max=0.3, unit="LENGTH")
    proxies: bpy.props.BoolProperty(name="Show Proxies", description="Sphere empties for the collision proxies",
                                    default=True)
    proxy_meshes: bpy.props.BoolProperty(name="Renderable Proxies",
                                         description="Sphere meshes instead of empties, so that the hand renders",
                                         default=False)

    @classmethod
    def poll(cls, context):
        return context.mode == "OBJECT"

    def execute(self, context):
        try:
            model = solver.default_hand(hand_length=round(self.hand_length, 6))   # a float32 property
            obj = rig.build_hand(context, model, proxies=self.proxies, proxy_meshes=self.proxy_meshes)
        except (ValueError, RuntimeError) as e:
            self.report({"ERROR"}, f"iCap: could not build the hand: {e}")
            return {"CANCELLED"}
        for o in context.selected_objects:
            o.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report({"INFO"}, f"iCap: added {obj.name} ({model.n} hinges on {len(obj.data.bones)} bones, "
                              f"{len(model.proxies)} proxies)")
        return {"FINISHED"}


class ICAP_OT_import_capture(bpy.types.Operator, ImportHelper):
    """Import a capture (C3D, BVH or CSV with its setup JSON) onto the active iCap hand: IK motion into a
    new action, the sensors' contact tracks kept for estimation"""

    bl_idname = "icap.import_capture"
    bl_label = "Import Capture"
    bl_options = {"REGISTER", "UNDO"}
    filter_glob: bpy.props.StringProperty(default="*.c3d;*.bvh;*.csv", options={"HIDDEN"})
    markers: bpy.props.BoolProperty(name="Marker Empties", description="Show the capture's markers as animated empties",
                                    default=True)

    def draw(self, context):
        self.layout.prop(self, "markers")

    def invoke(self, context, event):
        if self.filepath:                     # dropped on the viewport: no file browser
            return self.execute(context)
        return ImportHelper.invoke(self, context, event)

    @classmethod
    def poll(cls, context):
        return _armature_active(context)

    def execute(self, context):
        obj = context.active_object
        try:
            model = _hand(context)
            settings = context.scene.icap
            setup = _setup(self.filepath, model, settings)
            take = solver.load_take(self.filepath, model, setup=setup)
        except (ValueError, OSError) as e:
            self.report({"ERROR"}, f"iCap: {e}")
            return {"CANCELLED"}
        ik = take.ik
        if ik.flagged.all():
            self.report({"ERROR"}, f"iCap: the capture's markers do not fit this rig: {ik.message}")
            return {"CANCELLED"}
        scene = context.scene
        start = scene.frame_start
        wm = context.window_manager
        wm.progress_begin(0, 3)
        action = bake.new_action(obj, f"{ACTION_PREFIX} capture")
        obj["icap_capture_action"] = action.name
        bake.write_pose(action, obj, model, ik.theta, frame_start=start)
        bake.write_object_motion(action, obj, ik.root, frame_start=start)
        bake.refresh(obj)
        wm.progress_update(1)
        if self.markers:
            bake.marker_empties(context, take.capture, start, f"{ACTION_PREFIX} markers")
        wm.progress_update(2)
        for s in take.setup.sensors:
            e = bpy.data.objects.new(f"iCap sensor {s.name}", None)
            e.empty_display_type = "ARROWS"
            e.empty_display_size = 0.02
            e.matrix_world = Matrix(np.asarray(s.pose).tolist())
            context.collection.objects.link(e)
        wm.progress_end()
        obj[CAPTURE_PROP] = convert.take_to_idprops(take.capture.times, ik.theta, ik.root, take.tracks,
                                                    take.capture.rate)
        scene.frame_end = start + len(ik.theta) - 1
        scene.render.fps = int(round(take.capture.rate))
        settings.capture_file = self.filepath
        settings.capture_rate = take.capture.rate
        msg = f"iCap: imported {len(ik.theta)} frames, {len(take.tracks)} contact tracks; IK {ik.message}"
        self.report({"WARNING"} if not ik.success else {"INFO"}, msg)
        return {"FINISHED"}


class ICAP_OT_estimate(bpy.types.Operator):
    """Estimate joint compliance and the reference trajectory of the imported capture; bake them as
    animated properties icap_theta_r and icap_compliance on the pose bones, contact events as markers"""

    bl_idname = "icap.estimate"
    bl_label = "Estimate Interaction"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _armature_active(context) and CAPTURE_PROP in context.active_object

    def execute(self, context):
        obj = context.active_object
        try:
            model = _hand(context)
            times, theta, root, tracks, _ = convert.take_from_idprops(obj[CAPTURE_PROP].to_dict(), model.n)
            traj = solver.estimate_interaction(model, times, theta, tracks, root=root)
        except (ValueError, KeyError) as e:
            self.report({"ERROR"}, f"iCap: estimation failed: {e}")
            return {"CANCELLED"}
        start = context.scene.frame_start
        action = bpy.data.actions.get(obj.get("icap_capture_action", "")) or obj.animation_data.action
        bake.write_bone_property(action, obj, model, "icap_theta_r", traj.theta_r, frame_start=start)
        bake.write_bone_property(action, obj, model, "icap_compliance", traj.compliance, frame_start=start)
        bake.refresh(obj)
        markers = context.scene.timeline_markers
        for m in [m for m in markers if m.name.startswith("icap ")]:
            markers.remove(m)
        events = []
        for e in traj.events:
            bad = int((~e.valid & np.isfinite(e.estimate)).sum())          # estimated, but not valid
            markers.new(f"icap {tracks[e.track].name or e.track}{' !' if bad else ''}", frame=start + e.frame)
            events.append({"frame": int(e.frame), "end": int(e.end), "track": int(e.track),
                           "valid": [bool(v) for v in e.valid], "flagged": bad,
                           "compliance": [float(x) if np.isfinite(x) else -1.0 for x in e.compliance],
                           "reason": [str(r) for r in e.reason]})
        obj[EVENTS_PROP] = json.dumps(events)
        flagged = sum(e["flagged"] for e in events)
        self.report({"INFO"}, f"iCap: {len(traj.events)} contact events, {flagged} joint estimates flagged"
                              + (f"; {'; '.join(traj.issues)}" if traj.issues else ""))
        return {"FINISHED"}


class ICAP_OT_resimulate(bpy.types.Operator):
    """Resimulate the estimated interaction of the active iCap hand against the selected meshes; writes
    new actions (the hand, and each dynamic mesh) and never changes the original"""

    bl_idname = "icap.resimulate"
    bl_label = "Resimulate"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _armature_active(context)

    def execute(self, context):
        obj = context.active_object
        meshes = [o for o in context.selected_objects if o.type == "MESH"]
        if not meshes:
            self.report({"ERROR"}, "iCap: select one or more mesh objects to resimulate against")
            return {"CANCELLED"}
        settings = context.scene.icap
        try:
            model = _hand(context)
            if CAPTURE_PROP not in obj:
                raise ValueError("no capture imported on this hand (Import Capture, then Estimate)")
            times, theta, root, tracks, _ = convert.take_from_idprops(obj[CAPTURE_PROP].to_dict(), model.n)
            traj = _baked_trajectory(obj, model, times, root, context.scene.frame_start)
            if traj is None:                     # nothing baked (or deleted): estimate afresh
                traj = solver.estimate_interaction(model, times, theta, tracks, root=root)
            depsgraph = context.evaluated_depsgraph_get()
            bodies = [convert.mesh_body(m, depsgraph, settings.friction) for m in meshes]
            for b in bodies:
                if b.dynamic and b.vertex_spacing > COARSE_VERTEX_SPACING:
                    self.report({"WARNING"}, f"iCap: {b.name!r} moves with its vertices {b.vertex_spacing * 1e3:.0f} mm "
                                             f"apart; edges of static meshes can cut into its faces between "
                                             f"them (contacts are found at its vertices): subdivide it")
            scene = solver.Scene(bodies, friction=settings.friction)
            wm = context.window_manager
            wm.progress_begin(0, len(times))
            try:
                s0 = max(settings.frame_start - context.scene.frame_start, 0) if settings.frame_start else 0
                s1 = (min(settings.frame_end - context.scene.frame_start + 1, len(times)) if settings.frame_end
                      else len(times))
                if not 0 <= s0 < s1:
                    raise ValueError(f"frame range {settings.frame_start}..{settings.frame_end} is empty or outside "
                                     f"the capture")
                res = solver.synthesize(model, traj, scene, settings.friction_directions,
                                        compliance_scale=settings.compliance_scale, substeps=settings.substeps,
                                        frame_range=(s0, s1), on_frame=lambda k, T: wm.progress_update(k))
            finally:
                wm.progress_end()
        except ValueError as e:
            self.report({"ERROR"}, f"iCap: resimulation failed: {e}")
            return {"CANCELLED"}
        start = context.scene.frame_start + s0
        action = bake.new_action(obj, f"{ACTION_PREFIX} resimulated")
        bake.write_pose(action, obj, model, res.theta, frame_start=start)
        bake.write_object_motion(action, obj, traj.root[s0:s1], frame_start=start)
        bake.refresh(obj)
        for m, b, poses in zip(meshes, bodies, np.moveaxis(res.body_poses, 1, 0)):
            if b.dynamic:
                act = bake.new_action(m, f"{ACTION_PREFIX} resimulated {m.name}")
                scale = np.linalg.norm(np.array(m.matrix_world)[:3, :3], axis=0)
                bake.write_object_motion(act, m, poses, frame_start=start, scale=scale)
                bake.refresh(m)
        obj["icap_failed_frames"] = [int(f) for f in res.failed_frames]
        level = {"WARNING"} if res.failed_frames else {"INFO"}
        self.report(level, f"iCap: {res.message}")
        return {"FINISHED"}


class ICAP_OT_clear(bpy.types.Operator):
    """Remove what iCap baked on the active hand (its actions, properties and markers), nothing else"""

    bl_idname = "icap.clear"
    bl_label = "Clear iCap Data"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _armature_active(context) and rig.HAND_PROP in context.active_object

    def execute(self, context):
        obj = context.active_object
        for key in (CAPTURE_PROP, EVENTS_PROP, "icap_failed_frames", "icap_capture_action"):
            if key in obj:
                del obj[key]
        for pb in obj.pose.bones:
            for key in ("icap_theta_r", "icap_compliance"):
                if key in pb:
                    del pb[key]
        for a in [a for a in bpy.data.actions if a.name.startswith(ACTION_PREFIX)]:
            bpy.data.actions.remove(a)
        for o in [o for o in bpy.data.objects if o.name.startswith(("iCap marker ", "iCap sensor "))]:
            bpy.data.objects.remove(o)
        markers = context.scene.timeline_markers
        for m in [m for m in markers if m.name.startswith("icap ")]:
            markers.remove(m)
        self.report({"INFO"}, "iCap: cleared")
        return {"FINISHED"}


class ICAP_FH_capture(bpy.types.FileHandler):
    """Drag and drop of capture files onto the 3D view."""

    bl_idname = "ICAP_FH_capture"
    bl_label = "iCap capture"
    bl_import_operator = "icap.import_capture"
    bl_file_extensions = ".c3d;.bvh;.csv"

    @classmethod
    def poll_drop(cls, context):
        return context.area is not None and context.area.type == "VIEW_3D"


classes = (ICAP_OT_add_hand, ICAP_OT_import_capture, ICAP_OT_estimate, ICAP_OT_resimulate, ICAP_OT_clear,
           ICAP_FH_capture)
