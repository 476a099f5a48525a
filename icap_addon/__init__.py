"""iCap: interaction capture and synthesis for hands (Kry & Pai 2006) as a Blender extension.

Thin glue around the ``solver`` package: each UI module lists its classes; ``convert`` does all the
Blender <-> numpy conversion.  So far: the hand rig (``icap.add_hand``) and the sidebar tab.
"""
from __future__ import annotations

import bpy

from . import operators, panels

_classes = (*operators.classes, *panels.classes)


def register():
    for cls in _classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(_classes):
        bpy.utils.unregister_class(cls)
