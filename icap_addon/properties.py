"""Scene settings of the add-on (``scene.icap``)."""
from __future__ import annotations

import bpy


class ICapSettings(bpy.types.PropertyGroup):
    friction: bpy.props.FloatProperty(name="Friction", description="Coulomb friction where a mesh has no Rigid Body friction",
                                      default=0.6, min=0.0, max=5.0)
    friction_directions: bpy.props.IntProperty(name="Friction Directions", description="Tangents of the friction cone (even)",
                                               default=8, min=2, max=64, step=2)
    compliance_scale: bpy.props.FloatProperty(name="Compliance Scale", description="Multiplies the estimated compliance",
                                              default=1.0, min=0.01, max=100.0)
    substeps: bpy.props.IntProperty(name="Substeps", description="Simulation steps per frame", default=1, min=1, max=50)


classes = (ICapSettings,)


def register():
    bpy.types.Scene.icap = bpy.props.PointerProperty(type=ICapSettings)


def unregister():
    del bpy.types.Scene.icap
