"""Operators: read properties, call the solver (through :mod:`workflow`), write the result, report.
Each catches :class:`solver.IcapError` once and reports it (CANCELLED); work is done on arrays first,
Blender data written last.  Classes: ICAP_OT_add_hand, ICAP_OT_import_capture, ICAP_OT_estimate,
ICAP_OT_resimulate, ICAP_OT_clear, ICAP_FH_capture."""

import bpy
from bpy_extras.io_utils import ImportHelper

from . import rig, workflow
from ._solver import solver
from .workflow import ACTION_PREFIX, CAPTURE_PROP, EVENTS_PROP


def _armature_active(context):
    o = context.active_object
    return o is not None and o.type == "ARMATURE"


def _issues(issues):
    return f"; {'; '.join(issues)}" if issues else ""


class ICAP_OT_add_hand(bpy.types.Operator):
    """Add the built-in adult right hand as an armature with its hinge metadata and collision proxies"""

    bl_idname = "icap.add_hand"
    bl_label = "Add iCap Hand"
    bl_options = {"REGISTER", "UNDO"}

    hand_length: bpy.props.FloatProperty(
        name="Hand Length",
        description="Wrist crease to middle fingertip",
        default=0.19,
        min=0.1,
        max=0.3,
        unit="LENGTH",
    )
    proxies: bpy.props.BoolProperty(
        name="Show Proxies", description="Sphere empties for the collision proxies", default=True
    )
    proxy_meshes: bpy.props.BoolProperty(
        name="Renderable Proxies",
        description="Sphere meshes instead of empties, so that the hand renders",
        default=False,
    )

    @classmethod
    def poll(cls, context):
        return context.mode == "OBJECT"

    def execute(self, context):
        try:
            model = solver.default_hand(hand_length=round(self.hand_length, 6))  # a float32 property
            obj = rig.build_hand(context, model, proxies=self.proxies, proxy_meshes=self.proxy_meshes)
        except solver.IcapError as e:
            self.report({"ERROR"}, f"iCap: could not build the hand: {e}")
            return {"CANCELLED"}
        for o in context.selected_objects:
            o.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report(
            {"INFO"},
            f"iCap: added {obj.name} ({model.n} hinges on {len(obj.data.bones)} bones, {len(model.proxies)} proxies)",
        )
        return {"FINISHED"}


class ICAP_OT_import_capture(bpy.types.Operator, ImportHelper):
    """Import a capture (C3D, BVH or CSV with its setup JSON) onto the active iCap hand: IK motion into a
    new action, the sensors' contact tracks kept for estimation"""

    bl_idname = "icap.import_capture"
    bl_label = "Import Capture"
    bl_options = {"REGISTER", "UNDO"}
    filter_glob: bpy.props.StringProperty(default="*.c3d;*.bvh;*.csv", options={"HIDDEN"})
    markers: bpy.props.BoolProperty(
        name="Marker Empties", description="Show the capture's markers as animated empties", default=True
    )

    def draw(self, context):
        self.layout.prop(self, "markers")

    def invoke(self, context, event):
        if self.filepath:  # dropped on the viewport: no file browser
            return self.execute(context)
        return ImportHelper.invoke(self, context, event)

    @classmethod
    def poll(cls, context):
        return _armature_active(context)

    def execute(self, context):
        wm = context.window_manager
        wm.progress_begin(0, 1)
        try:
            take = workflow.import_capture(context, context.active_object, self.filepath, markers=self.markers)
        except solver.IcapError as e:
            self.report({"ERROR"}, f"iCap: {e}")
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        ik = take.ik
        msg = f"iCap: imported {len(ik.theta)} frames, {len(take.tracks)} contact tracks; IK {ik.message}" + _issues(
            take.issues
        )
        self.report({"WARNING"} if not ik.success or take.issues else {"INFO"}, msg)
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
        try:
            traj = workflow.estimate(context, context.active_object)
        except solver.IcapError as e:
            self.report({"ERROR"}, f"iCap: estimation failed: {e}")
            return {"CANCELLED"}
        flagged = sum(int(e.flagged.sum()) for e in traj.events)
        self.report(
            {"INFO"},
            f"iCap: {len(traj.events)} contact events, {flagged} joint estimates flagged" + _issues(traj.issues),
        )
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
        meshes = [o for o in context.selected_objects if o.type == "MESH"]
        wm = context.window_manager
        wm.progress_begin(0, max(context.scene.frame_end - context.scene.frame_start + 1, 1))
        try:
            run = workflow.resimulate(
                context, context.active_object, meshes, on_frame=lambda k, T: wm.progress_update(k)
            )
        except solver.IcapError as e:
            self.report({"ERROR"}, f"iCap: resimulation failed: {e}")
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        for issue in run.issues:
            self.report({"WARNING"}, f"iCap: {issue}")
        self.report({"WARNING"} if run.result.failed_frames else {"INFO"}, f"iCap: {run.result.message}")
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


classes = (
    ICAP_OT_add_hand,
    ICAP_OT_import_capture,
    ICAP_OT_estimate,
    ICAP_OT_resimulate,
    ICAP_OT_clear,
    ICAP_FH_capture,
)
