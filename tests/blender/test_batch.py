"""The batch command on the shipped sample, in a subprocess, as a studio would run it."""

import subprocess
import sys
from pathlib import Path

import pytest

from helpers import SHARED_DATA

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "icap_addon" / "data" / "sample_stroke.c3d"
BUNNY = SHARED_DATA / "meshes" / "bunny.obj"


def run_batch(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "icap_addon", *map(str, args)], capture_output=True, text=True, timeout=900, cwd=cwd
    )


@pytest.mark.slow
def test_batch_bakes_the_sample_and_reports_a_missing_take(tmp_path):
    out = tmp_path / "out"
    against = ["--against", BUNNY, "--scale", "0.08", "--at", "0.14", "0.03", "-0.0126"] if BUNNY.exists() else []
    r = run_batch(tmp_path / "missing.c3d", SAMPLE, "--out", out, *against, "--jobs", "2", cwd=tmp_path)
    assert r.returncode == 1  # one take failed
    assert "missing: FAILED: " in r.stdout and "no such capture file" in r.stdout
    assert "sample_stroke: 1 contact events" in r.stdout  # the other take still done
    assert "summary: 1 of 2 takes done" in r.stdout
    assert (out / "sample_stroke.icap.npz").exists()
    # the saved .blend has the baked properties and the new action
    check = tmp_path / "check.py"
    check.write_text(
        "import os, tempfile, sys\n"
        "for v in ('BLENDER_USER_EXTENSIONS','BLENDER_USER_SCRIPTS','BLENDER_USER_CONFIG'): "
        "os.environ[v]=tempfile.mkdtemp()\n"
        "import bpy\n"
        f"bpy.ops.wm.open_mainfile(filepath={str(out / 'sample_stroke.blend')!r})\n"
        "hand = bpy.data.objects['iCap Hand']\n"
        "assert 'icap_compliance' in hand.pose.bones['index_middle']\n"
        "names = {a.name.split('.')[0] for a in bpy.data.actions}\n"
        "assert 'iCap Hand capture' in names, names\n"
        f"assert {bool(against)} == ('iCap Hand resimulated' in names), names\n"
        "print('BLEND OK')\n"
    )
    c = subprocess.run([sys.executable, str(check)], capture_output=True, text=True, timeout=300)
    assert "BLEND OK" in c.stdout, c.stdout[-2000:] + c.stderr[-2000:]
    ok = run_batch(SAMPLE, "--out", tmp_path / "out2", cwd=tmp_path)
    assert ok.returncode == 0 and "summary: 1 of 1 takes done" in ok.stdout
