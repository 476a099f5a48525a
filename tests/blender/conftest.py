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


@pytest.fixture(scope="session")
def linux_zip(tmp_path_factory):
    """The extension zip for linux-x64, built once per session by tools/build_extension.py (Blender's
    own builder and validator inside): (zip path, the builder's output)."""
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path_factory.mktemp("dist")
    root = Path(__file__).resolve().parents[2]
    build = subprocess.run(
        [sys.executable, str(root / "tools" / "build_extension.py"), "--out", str(out), "--platforms", "linux-x64"],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-2000:]
    (zip_path,) = out.glob("icap-*-linux_x64.zip")
    return zip_path, build.stdout + build.stderr
