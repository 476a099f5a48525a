"""The iCap tab of the 3D view's sidebar."""

from __future__ import annotations

import bpy

from . import convert


class ICAP_PT_rig(bpy.types.Panel):
    bl_label = "Rig"
    bl_idname = "ICAP_PT_rig"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "iCap"

    def draw(self, context):
        layout = self.layout
        layout.operator("icap.add_hand", icon="ARMATURE_DATA")
        obj = context.active_object
        if obj is not None and obj.type == "ARMATURE" and "icap_hand" in obj:
            layout.label(text=f"{obj.name}: {len(obj.data.bones)} bones", icon="CHECKMARK")
        layout.separator()
        layout.label(text="Capture")
        s = context.scene.icap
        for prop in ("marker_set_file", "sensor_object"):
            layout.prop(s, prop)
        layout.operator("icap.import_capture", icon="IMPORT")
        if s.capture_file:
            layout.label(text=f"{bpy.path.basename(s.capture_file)} at {s.capture_rate:g} Hz")
        layout.label(text="Estimate")
        layout.operator("icap.estimate", icon="GRAPH")
        if obj is not None and "icap_events" in obj:
            for e in convert.events_from_json(obj["icap_events"]):
                bad = e["flagged"]  # ContactEvent.flagged, counted when it was baked
                layout.label(
                    text=f"frame {e['frame']}: track {e['track']}, {bad} flagged", icon="ERROR" if bad else "CHECKMARK"
                )
        layout.label(text="Resimulate")
        for prop in ("friction", "friction_directions", "compliance_scale", "substeps", "frame_start", "frame_end"):
            layout.prop(s, prop)
        layout.operator("icap.resimulate", icon="PHYSICS")
        layout.operator("icap.clear", icon="TRASH")


classes = (ICAP_PT_rig,)
