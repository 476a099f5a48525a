"""bpy from PyPI with throw-away user folders (set before bpy is imported), the add-on registered.
With ICAP_INSTALLED set (tests/blender/installed_workflow.py --scenes), ``icap_addon`` is the installed
extension (``bl_ext.user_default.icap``), already registered by Blender."""

import os
import tempfile

import pytest

for _var in ("BLENDER_USER_EXTENSIONS", "BLENDER_USER_SCRIPTS", "BLENDER_USER_CONFIG"):
    if not os.environ.get("ICAP_INSTALLED"):
        os.environ[_var] = tempfile.mkdtemp(prefix=f"icap-{_var.lower()}-")

bpy = pytest.importorskip("bpy")


@pytest.fixture(scope="session")
def addon():
    import icap_addon

    if os.environ.get("ICAP_INSTALLED"):
        assert icap_addon.__name__ == "bl_ext.user_default.icap", icap_addon.__name__
        yield icap_addon
        return
    icap_addon.register()
    yield icap_addon
    icap_addon.unregister()


@pytest.fixture
def empty_scene(addon):
    bpy.ops.wm.read_homefile(use_empty=True, app_template="")
    return bpy.context.scene
