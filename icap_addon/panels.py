"""The iCap tab of the 3D view's sidebar: one panel per stage (Hand, Capture, Estimate, Resimulate,
Diagnostics), the per-joint estimates in a UI list.  Classes: ICAP_UL_joints, ICAP_PT_rig (Hand),
ICAP_PT_capture, ICAP_PT_estimate, ICAP_PT_resimulate, ICAP_PT_diagnostics."""

from __future__ import annotations

import json
import textwrap

import bpy

from . import convert
from .workflow import ISSUES_PROP


def import_issues(obj):
    """The last import's issues on the hand ``obj`` (workflow.ISSUES_PROP), [] when none."""
    return json.loads(obj.get(ISSUES_PROP, "[]"))


def wrapped(text, width=60):
    """``text`` in lines of at most about ``width`` characters, cut at spaces (a panel label does not wrap)."""
    return textwrap.wrap(text, width) or [""]


def _hand(context):
    o = context.active_object
    return o if o is not None and o.type == "ARMATURE" and "icap_hand" in o else None


class _Panel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "iCap"


class ICAP_UL_joints(bpy.types.UIList):
    """Per joint: its compliance (median over the contact events) with its 90 % interval, flagged or
    not, and why."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.label(text=item.name, icon="ERROR" if item.flagged else "CHECKMARK")
        text = f"C {item.compliance:.3g}" if item.compliance > 0 else "C –"
        if item.high > item.low:
            text += f" [{item.low:.3g}, {item.high:.3g}]"
        row.label(text=text + " rad/(N·m)")
        row.label(text=item.reason or "valid")


class ICAP_PT_rig(_Panel, bpy.types.Panel):
    bl_label = "Hand"
    bl_idname = "ICAP_PT_rig"

    def draw(self, context):
        layout = self.layout
        layout.operator("icap.add_hand", icon="ARMATURE_DATA")
        obj = _hand(context)
        if obj is not None:
            layout.label(text=f"{obj.name}: {len(obj.data.bones)} bones", icon="CHECKMARK")
        else:
            layout.label(text="Make an iCap hand active", icon="INFO")


class ICAP_PT_capture(_Panel, bpy.types.Panel):
    bl_label = "Capture"
    bl_idname = "ICAP_PT_capture"

    def draw(self, context):
        layout = self.layout
        s = context.scene.icap
        for prop in ("marker_set_file", "sensor_object", "key_every_sample"):
            layout.prop(s, prop)
        layout.operator("icap.import_capture", icon="IMPORT")
        if s.capture_file:
            fps = context.scene.render.fps / context.scene.render.fps_base
            layout.label(text=f"{bpy.path.basename(s.capture_file)}: {s.capture_rate:g} Hz, keyed at {fps:g} fps")
        obj = _hand(context)
        issues = import_issues(obj) if obj is not None else []
        if issues:
            box = layout.box()
            box.label(text=f"{len(issues)} issue(s) of the last import", icon="ERROR")
            for issue in issues:
                for k, line in enumerate(wrapped(issue)):
                    box.label(text=line, icon="DOT" if k == 0 else "BLANK1")


class ICAP_PT_estimate(_Panel, bpy.types.Panel):
    bl_label = "Estimate"
    bl_idname = "ICAP_PT_estimate"

    def draw(self, context):
        layout = self.layout
        layout.operator("icap.estimate", icon="GRAPH")
        layout.operator("icap.interaction_from_animation", icon="ACTION")
        layout.prop(context.scene.icap, "firmness")
        obj = _hand(context)
        if obj is not None and "icap_prior_firmness" in obj:
            phi = list(obj["icap_prior_firmness"]) or [0.0]
            layout.label(text="No force sensor: compliance from the prior", icon="INFO")
            layout.label(text=f"Firmness {min(phi):.2f}..{max(phi):.2f} (key Firmness to change it)")
        if obj is not None and "icap_events" in obj:
            for e in convert.events_from_json(obj["icap_events"]):
                bad = e["flagged"]
                layout.label(
                    text=f"frame {e['frame']}: {e['name']}, {bad} flagged", icon="ERROR" if bad else "CHECKMARK"
                )


class ICAP_PT_resimulate(_Panel, bpy.types.Panel):
    bl_label = "Resimulate"
    bl_idname = "ICAP_PT_resimulate"

    def draw(self, context):
        layout = self.layout
        s = context.scene.icap
        for prop in (
            "friction",
            "friction_directions",
            "compliance_scale",
            "substeps",
            "response_time",
            "depenetration_time",
            "frame_start",
            "frame_end",
        ):
            layout.prop(s, prop)
        layout.operator("icap.resimulate", icon="PHYSICS")
        layout.operator("icap.clear", icon="TRASH")


class ICAP_PT_diagnostics(_Panel, bpy.types.Panel):
    bl_label = "Diagnostics"
    bl_idname = "ICAP_PT_diagnostics"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        obj = _hand(context)
        if obj is None:
            layout.label(text="Make an iCap hand active", icon="INFO")
            return
        layout.template_list("ICAP_UL_joints", "", obj, "icap_joints", context.scene.icap, "active_joint", rows=6)
        failed = list(obj.get("icap_failed_frames", []))
        layout.label(
            text=f"{len(failed)} frames where the contact LCP failed (timeline markers)"
            if failed
            else "No LCP failure",
            icon="ERROR" if failed else "CHECKMARK",
        )
        if "icap_contact_force" in obj:
            layout.label(text="Contact force per proxy: icap_contact_force (Graph Editor)", icon="FORCE_FORCE")
        layout.prop(context.scene.icap, "show_overlay")


classes = (ICAP_UL_joints, ICAP_PT_rig, ICAP_PT_capture, ICAP_PT_estimate, ICAP_PT_resimulate, ICAP_PT_diagnostics)
