"""The batch command on the shipped sample, in a subprocess, as a studio would run it."""

import subprocess
import sys
from pathlib import Path

import numpy as np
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


def _textured_files(d):
    """An OBJ exported the way Blender does (UVs, normals, a material with a texture), an ASCII PLY with
    texture coordinates and a texture file, an STL; each a 4 cm square plate at z = 0 (m)."""
    (d / "tex.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    (d / "plate.mtl").write_text("newmtl m\nKd 0.8 0.8 0.8\nmap_Kd tex.png\n")
    h = 0.02
    corners = [(-h, -h), (h, -h), (h, h), (-h, h)]
    (d / "plate.obj").write_text(
        "mtllib plate.mtl\n"
        + "".join(f"v {x} 0 {-y}\n" for x, y in corners)  # y-up, as Blender exports
        + "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 1 0\nusemtl m\ns 0\nf 1/1/1 2/2/1 3/3/1 4/4/1\n"
    )
    (d / "plate.ply").write_text(
        "ply\nformat ascii 1.0\ncomment TextureFile tex.png\nelement vertex 4\nproperty float x\nproperty float y\n"
        "property float z\nproperty float s\nproperty float t\nelement face 1\nproperty list uchar int vertex_indices\n"
        "end_header\n" + "".join(f"{x} {y} 0 0 0\n" for x, y in corners) + "4 0 1 2 3\n"
    )
    (d / "plate.stl").write_text(
        "solid p\n"
        + "".join(
            "facet normal 0 0 1\nouter loop\n" + "".join(f"vertex {x} {y} 0\n" for x, y in t) + "endloop\nendfacet\n"
            for t in ([corners[0], corners[1], corners[2]], [corners[0], corners[2], corners[3]])
        )
        + "endsolid p\n"
    )
    (d / "broken.ply").write_text("ply\nformat ascii 1.0\nelement vertex 4\nend_header\n1 2\n")


def test_mesh_files_with_uvs_and_materials_load_without_pillow(tmp_path):
    """With Pillow made unimportable: the three formats load (two triangles, 4 cm wide, z up), and a
    broken file is one error line naming it."""
    _textured_files(tmp_path)
    script = tmp_path / "load.py"
    script.write_text(
        "import sys\n"
        "sys.modules['PIL'] = None  # as in a Blender without Pillow\n"
        f"sys.path.insert(0, {str(ROOT)!r})\n"
        "import numpy as np\n"
        "import bpy\n"
        "from icap_addon import workflow\n"
        "from icap_addon._solver import solver\n"
        "for name in ('plate.obj', 'plate.ply', 'plate.stl'):\n"
        "    o = workflow.mesh_object(name)\n"
        "    v = np.array([x.co for x in o.data.vertices])\n"
        "    assert len(o.data.polygons) in (1, 2) and np.allclose(np.ptp(v, 0), [0.04, 0.04, 0]), (name, v)\n"
        "    print('LOADED', name)\n"
        "try:\n"
        "    workflow.mesh_object('broken.ply')\n"
        "except solver.IcapError as e:\n"
        "    print('ERROR', e)\n"
    )
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert all(f"LOADED plate.{e}" in r.stdout for e in ("obj", "ply", "stl")), r.stdout
    (err,) = [line for line in r.stdout.splitlines() if line.startswith("ERROR")]
    assert "broken.ply" in err


@pytest.mark.slow
def test_batch_imports_a_glove_recording_by_protocol(tmp_path):
    """``--protocol glove``: the saved hand is the subject's (a 0.22 m hand, its proximal phalanges
    measured by the glove's two markers a finger), and the take's line gives the fit's figures."""
    import json

    import solver
    from solver.io import write_tsv

    from support.glove_subjects import glove_take

    cap, model, _, _ = glove_take(0.22, 3, swap=None, frames=600)
    take = tmp_path / "glove.tsv"
    write_tsv(take, cap)
    bad = run_batch(take, "--out", tmp_path / "o", "--protocol", "mitten", cwd=tmp_path)
    assert bad.returncode == 2 and "invalid choice: 'mitten'" in bad.stderr
    r = run_batch(take, "--out", tmp_path / "out", "--protocol", "glove", cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "subject's hand fitted (glove protocol): hand length 2" in r.stdout, r.stdout
    check = tmp_path / "check.py"
    check.write_text(
        "import os, tempfile, json\n"
        "for v in ('BLENDER_USER_EXTENSIONS','BLENDER_USER_SCRIPTS','BLENDER_USER_CONFIG'): "
        "os.environ[v]=tempfile.mkdtemp()\n"
        "import bpy\n"
        f"bpy.ops.wm.open_mainfile(filepath={str(tmp_path / 'out' / 'glove.blend')!r})\n"
        "hand = bpy.data.objects['iCap Hand']\n"
        "b = hand.data.bones\n"
        "print('LENGTHS', json.dumps({n: b[n].length for n in ('middle_proximal',)}))\n"
    )
    c = subprocess.run([sys.executable, str(check)], capture_output=True, text=True, timeout=300)
    line = next(x for x in c.stdout.splitlines() if x.startswith("LENGTHS"))
    saved = json.loads(line.split(" ", 1)[1])
    default = solver.default_hand()
    # a bone's length reaches its child's joint: middle_proximal's is the offset of middle_middle.flex
    j = default.index("middle_middle.flex")
    length, true, base = saved["middle_proximal"], *(np.linalg.norm(m.offsets[j, :3, 3]) for m in (model, default))
    assert abs(length / true - 1) < 0.05 and length / base > 1.1, (length, true, base)


@pytest.mark.parametrize(
    "args, said",
    [
        (["a/take.c3d", "b/take.csv"], "same name would overwrite each other's outputs: 'take'"),
        (["take.c3d", "--friction", "-1"], "--friction: '-1': must be >= 0"),
        (["take.c3d", "--scale", "0"], "--scale: '0': must be > 0"),
        (["take.c3d", "--jobs", "0"], "--jobs: '0': must be a whole number >= 1"),
        (["take.c3d", "--out", "a_file/out"], "cannot write there"),
    ],
)
def test_batch_refuses_what_it_cannot_do_before_any_take(tmp_path, args, said):
    """Bad options, two takes whose outputs would overwrite each other, an output folder that cannot
    be made: refused at once (exit 2, argparse's), naming the option or the takes; nothing written."""
    (tmp_path / "a_file").write_text("not a folder")
    argv = args if "--out" in args else [*args, "--out", "out"]
    r = run_batch(*argv, cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert said in r.stderr, r.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_a_take_is_saved_whole_or_not_at_all(tmp_path):
    """The .blend and the .npz of a take: when writing the second fails (a full disk), neither is left,
    nor a temporary file; when both succeed both are there."""
    from types import SimpleNamespace

    from icap_addon.batch import _save_pair

    def save_as_mainfile(filepath, copy):
        Path(filepath).write_bytes(b"BLENDER")

    bpy = SimpleNamespace(ops=SimpleNamespace(wm=SimpleNamespace(save_as_mainfile=save_as_mainfile)))

    class Full:
        def save(self, path):
            raise OSError(28, "No space left on device")

    class Fine:
        def save(self, path):
            Path(path).write_bytes(b"NPZ")

    blend, npz = tmp_path / "take.blend", tmp_path / "take.icap.npz"
    with pytest.raises(OSError, match="No space"):
        _save_pair(bpy, blend, Full(), npz)
    assert list(tmp_path.iterdir()) == []
    _save_pair(bpy, blend, Fine(), npz)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.blend", "take.icap.npz"]
