"""The iCap tab of the 3D view's sidebar."""
from __future__ import annotations

import bpy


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


classes = (ICAP_PT_rig,)
