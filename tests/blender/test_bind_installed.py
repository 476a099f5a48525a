"""icap.bind_armature from the installed extension zip (a fresh process): a Rigify metarig, both hands."""

import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.slow
def test_installed_zip_binds_a_rigify_metarig_and_resimulates(tmp_path, linux_zip):
    zip_path, _ = linux_zip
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
