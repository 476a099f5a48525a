"""Contact diagnostics in the 3D view: the resimulated contact force on each proxy sphere drawn as a
line from its centre (gpu module, a POST_VIEW draw handler), per frame, from the animated property
``icap_contact_force_vector`` that Resimulate bakes on the hand (N, world, 3 values a proxy).  The
LCP-failed frames are timeline markers and the force magnitudes ``icap_contact_force`` can be graphed
(workflow.write_resimulation).  The segments are computed without the gpu module (testable headless)."""

from __future__ import annotations

import bpy
import numpy as np

VECTOR_PROP = "icap_contact_force_vector"
METRES_PER_NEWTON = 0.02  # drawn length of a force
_handle = None


def force_segments(scene):
    """(K, 2, 3) world segments (Blender units): from each loaded proxy's centre along the force on it
    (METRES_PER_NEWTON m a newton) at the current frame, for every hand with a baked resimulation."""
    unit = float(scene.unit_settings.scale_length) or 1.0
    out = []
    for hand in (o for o in scene.objects if o.type == "ARMATURE" and VECTOR_PROP in o):
        f = np.array(hand[VECTOR_PROP], float).reshape(-1, 3)
        for p in (o for o in hand.children if "icap_proxy" in o):
            k = int(p["icap_proxy"])
            if k < len(f) and np.linalg.norm(f[k]) > 1e-3:
                c = np.array(p.matrix_world.translation)
                out.append([c, c + f[k] * METRES_PER_NEWTON / unit])
    return np.array(out, float).reshape(-1, 2, 3)


def _draw():
    context = bpy.context
    if context.scene is None or not context.scene.icap.show_overlay:
        return
    seg = force_segments(context.scene)
    if not len(seg):
        return
    import gpu
    from gpu_extras.batch import batch_for_shader

    shader = gpu.shader.from_builtin("UNIFORM_COLOR")
    batch = batch_for_shader(shader, "LINES", {"pos": seg.reshape(-1, 3).tolist()})
    gpu.state.line_width_set(3.0)
    shader.uniform_float("color", (1.0, 0.35, 0.1, 1.0))
    batch.draw(shader)
    gpu.state.line_width_set(1.0)


def register():
    global _handle
    if not bpy.app.background and _handle is None:
        _handle = bpy.types.SpaceView3D.draw_handler_add(_draw, (), "WINDOW", "POST_VIEW")


def unregister():
    global _handle
    if _handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_handle, "WINDOW")
        _handle = None
