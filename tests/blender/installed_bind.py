"""Run in a fresh process: install the built extension zip into empty user folders, then bind a Rigify
metarig (right and left hands) from the installed copy and run the workflow on it (argv: zip path).
Prints OK lines; exits non-zero on failure."""

import os
import sys
import tempfile

for _var in ("BLENDER_USER_EXTENSIONS", "BLENDER_USER_SCRIPTS", "BLENDER_USER_CONFIG"):
    os.environ[_var] = tempfile.mkdtemp()

import bpy  # noqa: E402

bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="user_default", enable_on_install=True)
mod = sys.modules["bl_ext.user_default.icap"]
assert mod.bind.__name__ == "bl_ext.user_default.icap.bind", mod.bind.__name__
sample = os.path.join(os.path.dirname(mod.__file__), "data", "sample_stroke.c3d")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bind_rigs  # noqa: E402

bind_rigs.bind = mod.bind  # judge with the installed copy's binding property names
bind_rigs.SAMPLE = sample
for side in ("R", "L"):
    bpy.ops.wm.read_homefile(use_empty=True, app_template="")
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    obj = bpy.context.active_object
    plate, frames, captured = bind_rigs.run_pipeline(bpy.context, obj, side=side)
    depth, gap = bind_rigs.judge(obj, plate, frames)
    assert captured[0] > 2e-3 and depth <= 0.5e-3 and gap <= 1e-3, (captured, depth, gap)
    assert bind_rigs.keyed_bones(obj.animation_data.action) <= {
        b.name for b in obj.data.bones if "hand" in b.name or b.name.startswith(("f_", "thumb", "palm"))
    }
    print(f"OK installed bind {side}: proxies {depth * 1e3:.3f} mm inside at worst, tip gap {gap * 1e3:.3f} mm")
