"""The extension as users get it: staged, validated and built by Blender's own builder, installed
from the zip into fresh user folders, and the workflow run from the installed copy (subprocesses)."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_built_linux_zip_installs_and_runs_the_workflow(tmp_path):
    build = subprocess.run([sys.executable, str(ROOT / "tools" / "build_extension.py"), "--out", str(tmp_path),
                            "--platforms", "linux-x64"], capture_output=True, text=True, timeout=1200)
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-2000:]
    assert "Success parsing TOML" in build.stdout + build.stderr       # Blender's validator ran
    (zip_path,) = tmp_path.glob("icap-*-linux_x64.zip")
    run = subprocess.run([sys.executable, str(Path(__file__).with_name("installed_workflow.py")), str(zip_path)],
                         capture_output=True, text=True, timeout=1200, cwd=tmp_path)
    out = run.stdout + run.stderr
    assert run.returncode == 0, out[-3000:]
    assert "OK vendored solver" in out and "OK workflow from the installed extension" in out
