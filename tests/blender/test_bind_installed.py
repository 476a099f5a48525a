"""icap.bind_armature from the installed extension zip (a fresh process): a Rigify metarig, both hands."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_installed_zip_binds_a_rigify_metarig_and_resimulates(tmp_path):
    build = subprocess.run(
        [
            sys.executable,
            str(ROOT / "tools" / "build_extension.py"),
            "--out",
            str(tmp_path),
            "--platforms",
            "linux-x64",
        ],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-2000:]
    (zip_path,) = tmp_path.glob("icap-*-linux_x64.zip")
    run = subprocess.run(
        [sys.executable, str(Path(__file__).with_name("installed_bind.py")), str(zip_path)],
        capture_output=True,
        text=True,
        timeout=1200,
        cwd=tmp_path,
    )
    out = run.stdout + run.stderr
    assert run.returncode == 0, out[-3000:]
    assert "OK installed bind R" in out and "OK installed bind L" in out
