"""Operators: read properties, call the solver, write the result, report.  Errors become reports and
CANCELLED, with the scene unchanged."""
from __future__ import annotations

import bpy

from . import rig
from ._solver import solver


class ICAP_OT_add_hand(bpy.types.Operator):
    """Add the built-in adult right hand as an armature with its hinge metadata and collision proxies"""

    bl_idname = "icap.add_hand"
    bl_label = "Add iCap Hand"
    bl_options = {"REGISTER", "UNDO"}

    hand_length: bpy.props.FloatProperty(name="Hand Length", description="Wrist crease to middle fingertip",
                                         default=0.19, min=0.1, max=0.3, unit="LENGTH")
    proxies: bpy.props.BoolProperty(name="Show Proxies", description="Sphere empties for the collision proxies",
                                    default=True)

    @classmethod
    def poll(cls, context):
        return context.mode == "OBJECT"

    def execute(self, context):
        try:
            model = solver.default_hand(hand_length=round(self.hand_length, 6))   # a float32 property
            obj = rig.build_hand(context, model, proxies=self.proxies)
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


classes = (ICAP_OT_add_hand,)
