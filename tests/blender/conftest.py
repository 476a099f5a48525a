"""bpy from PyPI with throw-away user folders (set before bpy is imported), the add-on registered."""

import os
import tempfile

import pytest

for _var in ("BLENDER_USER_EXTENSIONS", "BLENDER_USER_SCRIPTS", "BLENDER_USER_CONFIG"):
    os.environ[_var] = tempfile.mkdtemp(prefix=f"icap-{_var.lower()}-")

bpy = pytest.importorskip("bpy")


@pytest.fixture(scope="session")
def addon():
    import icap_addon

    icap_addon.register()
    yield icap_addon
    icap_addon.unregister()


@pytest.fixture
def empty_scene(addon):
    bpy.ops.wm.read_homefile(use_empty=True, app_template="")
    return bpy.context.scene
