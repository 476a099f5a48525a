"""Render a bound character rig's skin touching a prop (Workbench) for the README: an armature with
Unreal mannequin bone names, a capsule skin with automatic weights, bound with icap.bind_armature,
the sample imported, estimated and resimulated against a plate under its index fingertip.

    PYTHONPATH=. python tools/render_bound_rig.py --out docs/bound_rig.png
"""

import argparse
import os
import sys
import tempfile
from pathlib import Path

for _var in ("BLENDER_USER_EXTENSIONS", "BLENDER_USER_SCRIPTS", "BLENDER_USER_CONFIG"):
    os.environ.setdefault(_var, tempfile.mkdtemp())

import bpy  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "blender"))
from bind_rigs import build_armature, capsule_skin, index_tip_proxies, proxy_world, run_pipeline  # noqa: E402

import icap_addon  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/bound_rig.png")
    args = ap.parse_args(argv)
    icap_addon.register()
    bpy.ops.wm.read_homefile(use_empty=True, app_template="")
    ctx = bpy.context
    obj = build_armature(ctx, "unreal", "R", seed=2)
    thick = {"thumb": 0.011, "index": 0.0095, "middle": 0.010, "ring": 0.0093, "pinky": 0.0083}
    skin = capsule_skin(ctx, obj, lambda name: thick.get(name.split("_")[0], 0.009))
    plate, frames, _ = run_pipeline(ctx, obj)
    frame = int(frames[len(frames) // 2])
    X, _ = proxy_world(obj, [frame])
    tip = X[0, index_tip_proxies(obj)].mean(axis=0)
    ctx.scene.frame_set(frame)
    for p in [o for o in bpy.data.objects if o.parent == obj and o.type == "EMPTY"]:
        p.hide_render = True
    cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    ctx.collection.objects.link(cam)
    eye = tip + np.array([0.16, -0.30, 0.10])
    tip = tip + np.array([-0.04, 0.0, 0.02])
    cam.location = eye
    from mathutils import Vector

    cam.rotation_euler = (Vector(tip) - Vector(eye)).to_track_quat("-Z", "Y").to_euler()
    cam.data.lens = 40
    sc = ctx.scene
    sc.camera = cam
    sc.render.engine = "BLENDER_WORKBENCH"
    sc.display.shading.light = "STUDIO"
    sc.display.shading.color_type = "OBJECT"
    skin.color = (0.85, 0.62, 0.5, 1.0)
    plate.color = (0.35, 0.45, 0.6, 1.0)
    sc.render.resolution_x, sc.render.resolution_y = 480, 320
    sc.render.filepath = str(Path(args.out).resolve())
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.render.render(write_still=True)
    print(f"wrote {args.out} (frame {frame})")


if __name__ == "__main__":
    main()
