"""Run in a fresh process: install the built extension zip into empty user folders and run the
workflow from the installed copy (argv: zip path [--scenes]).  With --scenes, tests/blender/
test_scenes.py, the character-rig tests (test_bind, test_bind_list, test_rig_wrist) and the import by
marker protocol (test_protocol_import) then run against the installed copy (``icap_addon`` is it).
Prints OK lines; exits non-zero on failure."""

import os
import sys
import tempfile

for _var in ("BLENDER_USER_EXTENSIONS", "BLENDER_USER_SCRIPTS", "BLENDER_USER_CONFIG"):
    os.environ[_var] = tempfile.mkdtemp()

import bpy  # noqa: E402

zip_path = sys.argv[1]
bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
import addon_utils  # noqa: E402

assert any(m.__name__.endswith(".icap") for m in addon_utils.modules()), "extension not listed"
mod = sys.modules["bl_ext.user_default.icap"]
print("OK installed", mod.__file__)
assert mod.solver.__name__ == "bl_ext.user_default.icap.solver", mod.solver.__name__
print("OK vendored solver", mod.solver.__file__)
sample = os.path.join(os.path.dirname(mod.__file__), "data", "sample_stroke.c3d")
bpy.ops.wm.read_homefile(use_empty=True, app_template="")
assert bpy.ops.icap.add_hand() == {"FINISHED"}
hand = bpy.context.active_object
assert bpy.ops.icap.import_capture(filepath=sample) == {"FINISHED"}
assert bpy.ops.icap.estimate() == {"FINISHED"}
bpy.ops.mesh.primitive_cube_add(size=0.05, location=(0.14, 0.03, -0.045))
bpy.context.active_object.select_set(True)
hand.select_set(True)
bpy.context.view_layer.objects.active = hand
assert bpy.ops.icap.resimulate() == {"FINISHED"}
assert hand.animation_data.action.name.startswith("iCap Hand resimulated")
print("OK workflow from the installed extension")
INSTALLED_TESTS = ("test_scenes", "test_bind", "test_bind_list", "test_rig_wrist", "test_protocol_import")
if "--scenes" in sys.argv:
    from pathlib import Path

    import pytest

    root = Path(__file__).resolve().parents[2]
    sys.modules["icap_addon"] = mod  # the tests' `icap_addon` is the installed extension
    os.environ["ICAP_INSTALLED"] = "1"
    sys.path.insert(0, str(root))  # tests/conftest.py's imports; the extension keeps its vendored solver
    files = [str(Path(__file__).with_name(f"{name}.py")) for name in INSTALLED_TESTS]
    code = int(pytest.main([*files, "-q", "-p", "no:cacheprovider"]))
    print("OK scenes on the installed extension" if code == 0 else f"FAILED scenes on the installed extension ({code})")
    sys.exit(code)
