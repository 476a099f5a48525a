"""iCap: interaction capture and synthesis for hands (Kry & Pai 2006) as a Blender extension.

Thin glue around the ``solver`` package: each UI module lists its classes; ``convert`` does all the
Blender <-> numpy conversion; ``workflow`` the steps the operators, the batch and the demo share.
Operators: icap.add_hand, icap.import_capture, icap.estimate, icap.resimulate, icap.clear.
"""

from __future__ import annotations

import bpy

from . import bind, operators, overlay, panels, properties

_classes = (*properties.classes, *operators.classes, *bind.classes, *panels.classes)


def register():
    for cls in _classes:
        bpy.utils.register_class(cls)
    properties.register()
    bpy.types.TOPBAR_MT_file_import.append(operators.menu_import)
    overlay.register()


def unregister():
    overlay.unregister()
    bpy.types.TOPBAR_MT_file_import.remove(operators.menu_import)
    properties.unregister()
    for cls in reversed(_classes):
        bpy.utils.unregister_class(cls)
