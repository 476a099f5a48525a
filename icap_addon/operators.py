"""Operators: read properties, call the solver (through :mod:`workflow`), write the result, report.
Each catches :class:`solver.IcapError` once and reports it (CANCELLED); work is done on arrays first,
Blender data written last.  Classes: ICAP_OT_add_hand, ICAP_OT_import_capture, ICAP_OT_estimate,
ICAP_OT_interaction_from_animation, ICAP_OT_resimulate, ICAP_OT_clear, ICAP_FH_capture; menu_import
(File › Import › iCap Capture).
Every poll says why it fails (``poll_message_set``)."""

import sys
import threading
import time

import bpy
from bpy_extras.io_utils import ImportHelper

from . import bind, ownership, rig, skin, workflow
from ._solver import solver
from .workflow import CAPTURE_PROP

BVH_UNITS = {"AUTO": None, "M": 1.0, "CM": 0.01, "MM": 0.001, "IN": 0.0254}  # metres per BVH file unit


_armature_active = rig.armature_active


REPORT_LIMIT = 900  # characters: Blender cuts a report longer than about 1 kB ("... truncated")


def report_long(op, level, text, limit=REPORT_LIMIT):
    """``op.report(level, text)`` in parts of at most ``limit`` characters (and the continuation mark),
    each cut after the last "; " or ", " before the limit (at the limit if there is none), the parts
    after the first marked "iCap (cont.):": nothing of a long issue is lost."""
    while len(text) > limit:
        cut = max(text.rfind("; ", 0, limit), text.rfind(", ", 0, limit))
        cut = cut + 2 if cut > 0 else limit
        op.report(level, text[:cut].rstrip())
        text = "iCap (cont.): " + text[cut:]
    op.report(level, text)


def _icap_hand(cls, context):
    if not _armature_active(cls, context):
        return False
    if rig.HAND_PROP not in context.active_object:
        cls.poll_message_set("The active armature is not an iCap hand (Add iCap Hand, or bind your rig)")
        return False
    return True


PROTOCOL_ITEMS = [
    ("SETUP", "Setup / Default", "The markers of the capture setup JSON beside the file, else the default hand's"),
    *solver.setup.protocol_choices(),  # one per solver.PROTOCOLS, named and described by the solver
]

WRIST_ITEMS = [
    ("RIG", "Rig's Arm", "The wrist where the character's own animation of its arm puts it"),
    ("CAPTURE", "Captured Path", "The wrist on the captured path in the capture's lab (the armature's origin)"),
]


PROP_TYPES = ("MESH", "CURVE", "SURFACE", "FONT", "META")  # objects with a surface (evaluated to a mesh)


def _props(context):
    """The selected objects with a surface (PROP_TYPES: meshes, curves, text, metaballs) to resimulate
    against -> (props, left out): not the active hand's own parts (its proxies and skin) nor a mesh its
    armature deforms (a character's skin; a hand colliding with its own surface has every finger inside
    it), and, said, the selected objects without a surface (an empty, a collection instance).  IcapError
    naming them when nothing else is selected."""
    hand = context.active_object
    mine = ownership.hand_id(hand) if hand is not None and rig.HAND_PROP in hand else None
    deformed = set(skin.skinned_meshes(hand)) if hand is not None and hand.type == "ARMATURE" else set()
    selected = [o for o in context.selected_objects if o.type in PROP_TYPES]
    own = [o for o in selected if (mine is not None and o.get(ownership.OWNER) == mine) or o in deformed]
    props = [o for o in selected if o not in own]
    bare = [
        o
        for o in context.selected_objects
        if o.type not in PROP_TYPES + ("ARMATURE",) and (mine is None or o.get(ownership.OWNER) != mine)
    ]  # not the hand's own empties (its markers, sensors)
    if own and not props:
        raise solver.IcapError(
            f"the selected meshes ({_names(own)}) are the hand's own (its proxies or a "
            f"skin its armature deforms): select the props to resimulate against"
        )
    return props, own + bare


def _names(objs):
    """ "'A', 'B'": the objects' names, quoted."""
    return ", ".join(repr(o.name) for o in objs)


def _left_out(left):
    """The warnings for the selected objects left out of the props (:func:`_props`)."""
    own = [o for o in left if o.type in PROP_TYPES]
    bare = [o for o in left if o.type not in PROP_TYPES]
    out = [f"left out the hand's own meshes {_names(own)} (not props)"] if own else []
    if bare:
        out.append(
            f"left out {_names(bare)}: no surface to collide with (an empty or a collection instance: "
            f"Object › Apply › Make Instances Real gives it its meshes)"
        )
    return out


def _issues(issues):
    """ "; "-joined issues for a report, each said once (a capture's note may reach it by two paths)."""
    return f"; {'; '.join(dict.fromkeys(issues))}" if issues else ""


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
        default=True,
    )

    @classmethod
    def poll(cls, context):
        if context.mode != "OBJECT":
            cls.poll_message_set("Switch to Object Mode")
            return False
        return True

    def execute(self, context):
        try:
            model = solver.default_hand(hand_length=round(self.hand_length, 6))  # a float32 property
            obj = rig.build_hand(context, model, proxies=self.proxies, proxy_meshes=self.proxy_meshes)
        except solver.IcapError as e:
            report_long(self, {"ERROR"}, f"iCap: could not build the hand: {e}")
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
    """File › Import › iCap Capture, the panel button and drag and drop (tooltip: bl_description)."""

    bl_description = (
        "Import a capture (C3D, TSV, TRC, BVH or CSV with its setup JSON, or by a marker protocol) onto the "
        "active iCap hand: IK motion into a new action, the sensors' contact tracks kept for estimation"
    )

    bl_idname = "icap.import_capture"
    bl_label = "Import Capture"
    bl_options = {"REGISTER", "UNDO"}
    filter_glob: bpy.props.StringProperty(default="*.c3d;*.bvh;*.csv;*.tsv;*.trc", options={"HIDDEN"})
    marker_protocol: bpy.props.EnumProperty(
        name="Marker Protocol",
        description="Which bones the capture's markers are on: a protocol fits the subject's hand to them first "
        "(the iCap hand is re-made to it; a bound rig keeps its bones)",
        items=PROTOCOL_ITEMS,
        default="SETUP",
    )
    marker_height: bpy.props.FloatProperty(
        name="Marker Height (mm)",
        description="With a protocol: how far the finger markers' centres stand above the skin, in mm (a "
        "marker stuck on: about 2; clusters on posts: 10-20); the last marked joint of each finger takes "
        "its zero angle from it",
        default=solver.protocols.MARKER_HEIGHT * 1e3,
        min=0.0,
        max=49.0,
    )
    markers: bpy.props.BoolProperty(
        name="Marker Empties", description="Show the capture's markers as animated empties", default=True
    )
    every_sample: bpy.props.BoolProperty(
        name="Key Every Sample",
        description="A key per capture sample (sub-frame) instead of one per scene frame",
        default=False,
    )
    bvh_unit: bpy.props.EnumProperty(
        name="BVH Unit",
        description="Length unit of a BVH file (Auto: from the skeleton's size)",
        items=[(k, k.title() if k == "AUTO" else k.lower(), "") for k in BVH_UNITS],
        default="AUTO",
    )
    up_axis: bpy.props.EnumProperty(
        name="BVH Up",
        description="Up axis of a BVH file (Auto: inferred from the skeleton)",
        items=[("AUTO", "Auto", ""), ("Y", "Y", "Y up (most BVH exports)"), ("Z", "Z", "Z up")],
        default="AUTO",
    )
    sensor_file: bpy.props.StringProperty(
        name="Sensor File",
        description="A second file with the force/torque channels (CSV or C3D); empty: the capture's or its setup's",
        subtype="FILE_PATH",
    )
    time_offset: bpy.props.FloatProperty(
        name="Sensor Offset",
        description="A sensor sample at time t of its file was recorded at capture time t + offset (s)",
        default=0.0,
        unit="TIME_ABSOLUTE",
    )
    wrist: bpy.props.EnumProperty(
        name="Wrist",
        description="On a bound rig: where the hand's wrist comes from (the fingers always from the capture)",
        items=WRIST_ITEMS,
        default="RIG",
    )

    def draw(self, context):
        for prop in (
            "marker_protocol",
            "marker_height",
            "markers",
            "every_sample",
            "bvh_unit",
            "up_axis",
            "sensor_file",
            "time_offset",
            "wrist",
        ):
            self.layout.prop(self, prop)

    def invoke(self, context, event):
        if self.filepath:  # dropped on the viewport: the options (Marker Protocol ...) in a popup, no browser
            if context.window is None or bpy.app.background:
                return self.execute(context)
            return self.invoke_popup(context)
        return ImportHelper.invoke(self, context, event)

    @classmethod
    def poll(cls, context):
        return _icap_hand(cls, context)

    def execute(self, context):
        wm = context.window_manager
        wm.progress_begin(0, 1)
        try:
            sensor = bpy.path.abspath(self.sensor_file) if self.sensor_file else None
            offset = round(self.time_offset, 6)  # a float32 property: to the microsecond it was typed
            take = workflow.import_capture(
                context,
                context.active_object,
                self.filepath,
                markers=self.markers,
                every_sample=self.every_sample or context.scene.icap.key_every_sample,
                sensor_path=sensor,
                time_offset=offset if sensor or self.properties.is_property_set("time_offset") else None,
                bvh_scale=BVH_UNITS[self.bvh_unit],
                up=None if self.up_axis == "AUTO" else self.up_axis.lower(),
                wrist_from=self.wrist if bind.BINDING_PROP in context.active_object else None,
                protocol=None if self.marker_protocol == "SETUP" else self.marker_protocol,
                marker_height=self.marker_height * 1e-3,
            )
        except solver.IcapError as e:
            report_long(self, {"ERROR"}, f"iCap: {e}")
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        ik = take.ik
        msg = f"iCap: imported {len(ik.theta)} frames, {len(take.tracks)} contact tracks; IK {ik.message}" + _issues(
            [s for s in take.issues if s != ik.message]
        )
        report_long(self, {"WARNING"} if not ik.success or take.issues else {"INFO"}, msg)
        return {"FINISHED"}


class ICAP_OT_estimate(bpy.types.Operator):
    """The Estimate step (tooltip: bl_description)."""

    bl_description = (
        "Estimate joint compliance and the reference trajectory of the imported capture; bake them as "
        "animated properties icap_theta_r and icap_compliance on the pose bones, contact events as markers"
    )

    bl_idname = "icap.estimate"
    bl_label = "Estimate Interaction"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if not _icap_hand(cls, context):
            return False
        if CAPTURE_PROP not in context.active_object:
            cls.poll_message_set("Import a capture onto this hand first")
            return False
        return True

    def execute(self, context):
        try:
            traj = workflow.estimate(context, context.active_object)
        except solver.IcapError as e:
            report_long(self, {"ERROR"}, f"iCap: estimation failed: {e}")
            return {"CANCELLED"}
        if workflow.uses_prior(context.active_object):
            self.report({"INFO"}, f"iCap: {'; '.join(traj.issues)} (baked as icap_theta_r, icap_compliance)")
            return {"FINISHED"}
        flagged = sum(int(e.flagged.sum()) for e in traj.events)
        self.report(
            {"INFO"},
            f"iCap: {len(traj.events)} contact events, {flagged} joint estimates flagged" + _issues(traj.issues),
        )
        if traj.noise is not None:
            self.report({"INFO"}, "iCap: measured " + "; ".join(traj.noise.describe()))
        return {"FINISHED"}


class ICAP_OT_interaction_from_animation(bpy.types.Operator):
    """Interaction from Animation: the hand's own keyframed animation as θ, with the compliance prior."""

    bl_description = (
        "Take the animation already on the active iCap hand (scene Start to End) as the reference motion, with "
        "the compliance prior at the scene's Firmness (no capture, no sensor), so that Resimulate works on it"
    )

    bl_idname = "icap.interaction_from_animation"
    bl_label = "Interaction from Animation"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if not _icap_hand(cls, context):
            return False
        ad = context.active_object.animation_data
        if ad is None or (ad.action is None and bind.kept_action(context.active_object) is None):
            cls.poll_message_set("Keyframe the hand first (it has no action)")
            return False
        return True

    def execute(self, context):
        try:
            traj = workflow.interaction_from_animation(context, context.active_object)
        except solver.IcapError as e:
            report_long(self, {"ERROR"}, f"iCap: interaction from animation failed: {e}")
            return {"CANCELLED"}
        msg = f"iCap: {len(traj.times)} frames of the hand's animation taken; " + "; ".join(traj.issues)
        self.report({"INFO"}, msg)
        return {"FINISHED"}


class ICAP_OT_resimulate(bpy.types.Operator):
    """The Resimulate step: blocking in execute, modal with a worker thread in invoke."""

    bl_description = (
        "Resimulate the estimated interaction of the active iCap hand against the selected meshes; writes new "
        "actions (the hand, and each dynamic mesh) and never changes the original; Esc cancels"
    )

    bl_idname = "icap.resimulate"
    bl_label = "Resimulate"
    bl_options = {"REGISTER", "UNDO"}

    wrist: bpy.props.EnumProperty(
        name="Wrist",
        description="On a bound rig: where the hand's wrist comes from (Import's choice, or another)",
        items=[("IMPORTED", "As Imported", "The Wrist option chosen at Import"), *WRIST_ITEMS],
        default="IMPORTED",
    )

    def _wrist(self, context):
        bound = bind.BINDING_PROP in context.active_object
        return self.wrist if bound and self.wrist != "IMPORTED" else None

    @classmethod
    def poll(cls, context):
        if not _armature_active(cls, context):
            return False
        if not any(o.type in PROP_TYPES for o in context.selected_objects):
            cls.poll_message_set("Select the mesh objects to resimulate against (and the hand, active)")
            return False
        return True

    def _finish(self, run):
        for issue in _left_out(getattr(self, "_own", [])) + list(run.issues):
            report_long(self, {"WARNING"}, f"iCap: {issue}")
        report_long(
            self, {"WARNING"} if run.result.failed_frames else {"INFO"}, f"iCap: {run.result.message}{run.scene_note}"
        )
        return {"FINISHED"}

    def execute(self, context):
        """Blocking run (headless, scripts): progress lines on stdout in the background."""
        try:
            meshes, self._own = _props(context)
        except solver.IcapError as e:
            report_long(self, {"ERROR"}, f"iCap: resimulation failed: {e}")
            return {"CANCELLED"}
        wm = context.window_manager
        last = [0.0]

        def on_frame(k, T):
            wm.progress_update((k + 1) / T)
            if bpy.app.background and (time.monotonic() - last[0] > 2.0 or k == T - 1):
                last[0] = time.monotonic()
                print(f"iCap: resimulating frame {k + 1}/{T}", file=sys.stderr, flush=True)

        wm.progress_begin(0.0, 1.0)
        try:
            run = workflow.resimulate(
                context, context.active_object, meshes, on_frame=on_frame, wrist_from=self._wrist(context)
            )
        except solver.IcapError as e:
            report_long(self, {"ERROR"}, f"iCap: resimulation failed: {e}")
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        return self._finish(run)

    def invoke(self, context, event):
        """Interactive run: the solver in a thread, progress in the status bar, Esc cancels (nothing
        is written then)."""
        if context.window is None or bpy.app.background:
            return self.execute(context)
        try:
            meshes, self._own = _props(context)
            self._job = workflow.prepare_resimulation(context, context.active_object, meshes, self._wrist(context))
        except solver.IcapError as e:
            report_long(self, {"ERROR"}, f"iCap: resimulation failed: {e}")
            return {"CANCELLED"}
        self._progress, self._cancel, self._out = [0, 1], threading.Event(), {}

        def work():
            try:
                self._out["result"] = workflow.run_resimulation(
                    self._job, lambda k, T: self._progress.__setitem__(slice(0, 2), [k + 1, T]), self._cancel.is_set
                )
            except (solver.IcapError, workflow.Cancelled) as e:
                self._out["error"] = e

        self._thread = threading.Thread(target=work, daemon=True)
        self._thread.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            self._cancel.set()
        if event.type != "TIMER":
            return {"RUNNING_MODAL"}
        k, T = self._progress
        context.workspace.status_text_set(f"iCap: resimulating frame {k}/{T} (Esc to cancel)")
        if self._thread.is_alive():
            return {"RUNNING_MODAL"}
        context.window_manager.event_timer_remove(self._timer)
        context.workspace.status_text_set(None)
        if "error" in self._out:
            e = self._out["error"]
            cancelled = isinstance(e, workflow.Cancelled)
            self.report(
                {"INFO"} if cancelled else {"ERROR"},
                f"iCap: resimulation {'cancelled' if cancelled else 'failed'}: {e}",
            )
            return {"CANCELLED"}
        return self._finish(workflow.write_resimulation(context, self._job, self._out["result"]))


class ICAP_OT_clear(bpy.types.Operator):
    """Clear by ownership, after a confirmation (tooltip: bl_description)."""

    bl_description = (
        "Remove what the active hand owns (its actions, empties, markers and baked properties) and restore "
        "the props it changed; nothing else"
    )

    bl_idname = "icap.clear"
    bl_label = "Clear iCap Data"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _icap_hand(cls, context)

    def invoke(self, context, event):
        return context.window_manager.invoke_confirm(
            self,
            event,
            title="Clear iCap Data",
            message=f"Remove everything iCap made for {context.active_object.name}?",
        )

    def execute(self, context):
        counts = ownership.clear(context.scene, context.active_object)
        restored = counts.pop("props restored", 0)
        said = ", ".join(f"{v} {k}" for k, v in counts.items())
        props = f"{restored} prop(s) put back as they were" if restored else "no prop had been changed"
        self.report({"INFO"}, f"iCap: removed {said}; {props}")
        return {"FINISHED"}


class ICAP_FH_capture(bpy.types.FileHandler):
    """Drag and drop of capture files onto the 3D view."""

    bl_idname = "ICAP_FH_capture"
    bl_label = "iCap capture"
    bl_import_operator = "icap.import_capture"
    bl_file_extensions = ".c3d;.bvh;.csv;.tsv;.trc"

    @classmethod
    def poll_drop(cls, context):
        return context.area is not None and context.area.type == "VIEW_3D"


classes = (
    ICAP_OT_add_hand,
    ICAP_OT_import_capture,
    ICAP_OT_estimate,
    ICAP_OT_interaction_from_animation,
    ICAP_OT_resimulate,
    ICAP_OT_clear,
    ICAP_FH_capture,
)


def menu_import(self, context):
    """File › Import › iCap Capture."""
    self.layout.operator(ICAP_OT_import_capture.bl_idname, text="iCap Capture (.c3d/.bvh/.csv/.tsv/.trc)")
