"""Baking speed in Blender (bpy 5.0.1 as a module): the default hand's 18 bones × 30 000 frames of
rotations (4 F-curves a bone) and two animated properties per hinge (θr and C), into a new action.

    .venv/bin/python benchmarks/bake.py

Peer: ``keyframe_insert`` (Blender's per-key call) on the same data for 300 frames, scaled to 30 000.
Target: under 1 s for the bulk write.
"""

from __future__ import annotations

import _common  # noqa: F401  (first: one BLAS thread)

# isort: split

import os
import tempfile
import time

for _var in ("BLENDER_USER_EXTENSIONS", "BLENDER_USER_SCRIPTS", "BLENDER_USER_CONFIG"):
    os.environ[_var] = tempfile.mkdtemp()

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import icap_addon  # noqa: E402
from icap_addon import bake, convert, rig  # noqa: E402

from _common import target  # noqa: E402

FRAMES = 30_000


def main():
    icap_addon.register()
    bpy.ops.wm.read_homefile(use_empty=True, app_template="")
    bpy.ops.icap.add_hand(proxies=False)
    obj = bpy.context.active_object
    model = rig.hand_model(obj)
    rng = np.random.default_rng(0)
    theta = rng.uniform(model.limits[:, 0], model.limits[:, 1], size=(FRAMES, model.n))
    t0 = time.perf_counter()
    action = bake.new_action(obj, "bench")
    bake.write_pose(action, obj, model, theta)
    bake.write_bone_property(action, obj, model, "icap_theta_r", theta)
    bake.write_bone_property(action, obj, model, "icap_compliance", np.abs(theta) + 0.5)
    ours = time.perf_counter() - t0
    n_curves = 4 * len(convert.bone_groups(model)) + 2 * model.n
    print(
        f"bulk: {len(convert.bone_groups(model))} bones, {FRAMES} frames, {n_curves} F-curves in {ours:.3f} s "
        f"(target < 1 s: {'met' if ours < 1 else 'NOT met'})"
    )
    target("bake_bulk_seconds", f"{ours:.3f}", "<1", ours < 1)
    # the peer: keyframe_insert, 300 frames of the same channels
    n = 300
    bake.new_action(obj, "peer")
    t0 = time.perf_counter()
    groups = convert.bone_groups(model)
    quats = convert.bone_quaternions(model, groups, theta[:n])
    for k in range(n):
        for bone, _ in groups:
            pb = obj.pose.bones[bone]
            pb.rotation_quaternion = quats[bone][k]
            pb.keyframe_insert("rotation_quaternion", frame=k + 1, group=bone)
    peer = (time.perf_counter() - t0) * FRAMES / n
    print(
        f"keyframe_insert (rotations only), scaled to {FRAMES} frames: {peer:.1f} s; "
        f"ratio bulk/insert = {ours / peer:.4f}"
    )


if __name__ == "__main__":
    main()
