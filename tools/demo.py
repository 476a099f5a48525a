"""The demo on the embedded default: the shipped sample stroke, from capture file to resynthesis.

    python3.11 tools/bootstrap.py demo

Reads icap_addon/data/sample_stroke.c3d (an index finger of the default hand stroking a plate:
markers and a six-axis plate sensor at 500 Hz), solves the marker IK, turns the sensor's wrench into
a contact track, estimates the compliance at contact onset and the reference trajectory θr = θ − Cτ,
and prints the estimates against the truth the sample was simulated with.  Then, in Blender (bpy as a
module), the same through the add-on's operators, resimulated against a sphere and against the
Stanford bunny scaled to hand size; writes out/demo.blend, out/demo.png (a Workbench render of the
hand on the bunny at the frame of largest resimulated contact force), out/diagnostics.png (the same with the
contact overlay's force on each proxy as rods), out/compliance.png (θ, θr and C over time
with the contact event) and out/sample_stroke.icap.npz (InteractionTrajectory.save, as the batch
writes it).  Last, with no capture and no sensor: a keyframed hand closing its index finger on a mug the demo
builds (keyed to lift 1.5 cm and turn 15°, the hand lifting and turning with it), Firmness keyed relaxed
to firm, taken by Interaction from Animation (the compliance prior) and resimulated with the mug as an
animated prop: out/keyframed.png and out/firmness.png (the keyed firmness and the contact force).
The bunny comes from the shared data folder (tests/helpers.py: $ICAP_SHARED_DATA).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import solver
from solver.setup import load_take

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "icap_addon" / "data" / "sample_stroke.c3d"


def shared_data():
    """The shared data folder, from the one place that says where it is (tests/helpers.py)."""
    sys.path.insert(0, str(ROOT / "tests"))
    from helpers import SHARED_DATA

    return SHARED_DATA


def main():
    hand = solver.default_hand()
    take = load_take(SAMPLE, hand)
    cap, ik = take.capture, take.ik
    print(
        f"{SAMPLE.name}: {len(cap.times)} frames at {cap.rate:g} Hz, {len(cap.marker_names)} markers, "
        f"{len(cap.analog_names)} analog channels"
    )
    print(f"IK: {ik.message}")
    for issue in take.issues:
        print("capture issue:", issue)
    for tr in take.tracks:
        located = np.isfinite(tr.points[:, 0])
        print(
            f"contact track {tr.name!r} on {hand.names[tr.link]}: "
            f"peak force {np.linalg.norm(tr.forces, axis=1).max():.2f} N, "
            f"located in {located.sum()} frames"
        )
    traj = solver.estimate_interaction(hand, cap.times, ik.theta, take.tracks, root=ik.root)
    truth = np.load(SAMPLE.with_suffix(".truth.npz"))
    for issue in traj.issues:
        print("issue:", issue)
    print("measured noise: " + "; ".join(traj.noise.describe(names=[t.name for t in take.tracks])))
    for e in traj.events:
        true_onset = int(np.argmax(truth["state"] > 0))
        print(
            f"\ncontact event at frame {e.frame} (t = {cap.times[e.frame]:.3f} s; simulated onset frame "
            f"{true_onset}), released at frame {e.end}"
        )
        print(
            f"  {'joint':22s} {'estimated':>10s} {'90 % interval':>17s} {'true':>8s} {'error':>7s} {'SNR':>6s}"
            f"  status   (compliance in rad/(N·m))"
        )
        for j in np.flatnonzero(hand.ancestors[take.tracks[e.track].link]):
            est, true = e.estimate[j], truth["compliance"][e.frame, j]
            lo, hi = e.interval[j]
            status = (
                "valid"
                if e.valid[j]
                else f"flagged: {e.reason[j]} -> {e.source[j]} {e.compliance[j]:.3g}"
                if e.flagged[j]
                else f"not loaded -> {e.source[j]} {e.compliance[j]:.3g}"
            )
            print(
                f"  {hand.names[j]:22s} {est:10.3f}  [{lo:6.3f}, {hi:6.3f}] {true:8.3f} "
                f"{100 * (est / true - 1):+6.1f}% {e.snr[j]:6.1f}  {status}"
            )
    err = np.degrees(np.sqrt(np.mean((traj.theta_r - truth["theta_r"]) ** 2)))
    print(f"\nreference trajectory θr: {err:.3f}° RMS from the true θr over all joints and frames")
    out = ROOT / "out"
    out.mkdir(exist_ok=True)
    traj.save(out / "sample_stroke.icap.npz")
    print(f"wrote {out / 'sample_stroke.icap.npz'}")
    plot_compliance(hand, cap.times, ik.theta, traj, truth, out / "compliance.png")
    print(f"wrote {out / 'compliance.png'}")
    blender_part(out)


def plot_compliance(hand, times, theta, traj, truth, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    joints = ["index_proximal.flex", "index_middle.flex", "index_distal.flex", "palm.flex"]
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for name, color in zip(joints, ("C0", "C1", "C2", "C3")):
        j = hand.index(name)
        axes[0].plot(times, np.degrees(theta[:, j]), color=color, label=f"{name} θ (captured)")
        axes[0].plot(times, np.degrees(traj.theta_r[:, j]), color=color, ls="--", label=f"{name} θr (estimated)")
        axes[1].plot(times, traj.compliance[:, j], color=color, label=f"{name} C estimated")
        for e in traj.events:  # the estimate's 90 % interval over its window
            if e.valid[j]:
                a, b = e.window
                axes[1].fill_between(times[a:b], *e.interval[j], color=color, alpha=0.2, lw=0)
        axes[1].plot(truth["times"], truth["compliance"][:, j], color=color, ls=":", lw=1)
    axes[2].plot(times, np.linalg.norm(traj.torque, axis=1), color="k", label="|τ| (contact torques)")
    for e in traj.events:
        for ax in axes:
            ax.axvline(times[e.frame], color="r", lw=1)
        axes[2].annotate(
            f"contact onset, frame {e.frame}", (times[e.frame], 0), color="r", xytext=(4, 4), textcoords="offset points"
        )
    axes[0].set_ylabel("joint angle (°)")
    axes[1].set_ylabel(
        "compliance (rad/(N·m))\n(dotted: the simulated truth;\nband: 90 % interval over the fit window)"
    )
    axes[2].set_ylabel("|τ| (N·m)")
    axes[2].set_xlabel("time (s)")
    for ax, loc in zip(axes, ("lower right", "center right", "upper left")):
        ax.legend(fontsize=7, loc=loc, ncol=2)
        ax.grid(alpha=0.3)
    fig.suptitle("Sample stroke: captured θ, estimated θr and C (index finger and wrist)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def blender_part(out):
    import os
    import tempfile

    for var in ("BLENDER_USER_EXTENSIONS", "BLENDER_USER_SCRIPTS", "BLENDER_USER_CONFIG"):
        os.environ.setdefault(var, tempfile.mkdtemp(prefix="icap-demo-"))
    import bpy
    from mathutils import Vector

    import icap_addon
    from icap_addon import workflow

    icap_addon.register()
    bpy.ops.wm.read_homefile(use_empty=True, app_template="")
    bpy.context.scene.render.fps = 500  # one scene frame per capture sample (the frame arithmetic below)
    bpy.ops.icap.add_hand(proxy_meshes=True)
    hand_obj = bpy.context.active_object
    bpy.ops.icap.import_capture(filepath=str(SAMPLE), markers=False)
    bpy.ops.icap.estimate()
    truth = np.load(SAMPLE.with_suffix(".truth.npz"))
    where = np.nanmean(truth["point"], axis=0)

    def resimulate(target, label):
        run = workflow.resimulate(bpy.context, hand_obj, [target])
        print(f"resimulated against {label}: {len(run.result.failed_frames)} failed frames")
        for issue in run.issues:
            print("  issue:", issue)
        return run

    bpy.ops.mesh.primitive_uv_sphere_add(
        radius=0.03, location=(where[0], where[1], where[2] - 0.025), segments=48, ring_count=24
    )
    sphere = bpy.context.active_object
    sphere.name = "sphere"
    run = resimulate(sphere, "a 3 cm sphere")
    sphere.hide_render = True
    sphere.hide_viewport = True
    bunny_path = shared_data() / "meshes" / "bunny.obj"
    if bunny_path.exists():
        bunny = workflow.mesh_object(bunny_path, 0.08, (where[0], where[1], where[2] - 0.002))
        bunny.name = "bunny"
        run = resimulate(bunny, "the bunny scaled to 8 cm")
    else:
        print(f"(no bunny at {bunny_path}: the render shows the sphere)")
        sphere.hide_render = sphere.hide_viewport = False
        bunny = sphere
    scene = bpy.context.scene
    blend = out / "demo.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    print(f"wrote {blend}")
    # a render at the frame of largest contact force in the last resimulation (its own force, not the capture's)
    force = np.linalg.norm(run.result.proxy_forces.sum(axis=1), axis=1)  # (T,) N
    frame = scene.frame_start + run.frames[0] + int(np.argmax(force))
    scene.frame_set(frame)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "OBJECT"
    scene.display.shading.show_shadows = True
    scene.display.shading.show_cavity = True
    for o in bpy.data.objects:
        if o.name.startswith("iCap Hand proxy"):
            o.color = (0.93, 0.72, 0.60, 1.0)
    bunny.color = (0.55, 0.65, 0.80, 1.0)
    cam_data = bpy.data.cameras.new("camera")
    cam_data.lens = 40
    cam = bpy.data.objects.new("camera", cam_data)
    scene.collection.objects.link(cam)
    target = Vector((where[0] - 0.05, where[1], where[2]))
    cam.location = target + Vector((0.10, -0.36, 0.20))
    cam.rotation_euler = (target - cam.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam
    scene.render.resolution_x, scene.render.resolution_y = 960, 640
    scene.render.filepath = str(out / "demo.png")
    bpy.ops.render.render(write_still=True)
    print(f"wrote {out / 'demo.png'} (frame {frame})")
    render_diagnostics(bpy, scene, out / "diagnostics.png", frame)
    keyframed_part(bpy, out)


def key_closing_hand(bpy, hand, f0, f1, hold):
    """The animator's keys on the add-on's hand: the index finger flexing from straight (frame f0) to
    bent (f1, held to f1 + hold), the other fingers curled, as pose-bone quaternions (convert's axes)."""
    from icap_addon import convert, rig

    model = rig.hand_model(hand)
    bent = {"index_proximal": 0.7, "index_middle": 0.8, "index_distal": 0.4}
    bent.update({f"{f}_{ph}": 1.2 for f in ("middle", "ring", "little") for ph in ("proximal", "middle", "distal")})
    for frame, amount in ((f0, 0.0), (f1, 1.0), (f1 + hold, 1.0)):
        for bone, angle in bent.items():
            j = model.index(f"{bone}.flex")
            k = amount if bone.startswith("index") else 1.0
            R = convert.R_FIX.T @ solver.rotation_about_axis(model.axes[j], angle * k) @ convert.R_FIX
            pb = hand.pose.bones[bone]
            pb.rotation_mode = "QUATERNION"
            pb.rotation_quaternion = solver.spatial.quaternion_from_matrix(R).tolist()
            pb.keyframe_insert("rotation_quaternion", frame=frame)


MUG_R, MUG_H = 0.035, 0.06  # the demo's mug: radius and height (m)
LIFT, TURN = 0.015, np.radians(15.0)  # what the animator keys on the mug: lifted 1.5 cm, turned 15°


def build_mug(bpy, name="mug"):
    """A lidded mug: a closed 64-sided cylinder (MUG_R, MUG_H; origin on its axis at the bottom) and a
    torus handle parented to it on its +x side (not a prop: only the body is resimulated)."""
    bpy.ops.mesh.primitive_cylinder_add(vertices=64, radius=MUG_R, depth=MUG_H, end_fill_type="NGON")
    body = bpy.context.active_object
    body.name = name
    for v in body.data.vertices:
        v.co.z += MUG_H / 2
    body.data.update()
    bpy.ops.mesh.primitive_torus_add(major_radius=0.018, minor_radius=0.005, rotation=(np.pi / 2, 0.0, 0.0))
    handle = bpy.context.active_object
    handle.name = f"{name} handle"
    handle.parent = body
    handle.location = (MUG_R + 0.008, 0.0, MUG_H / 2)
    return body, handle


def key_lift_and_turn(obj, f0, f1):
    """Keys on ``obj``: still until f0, then lifted LIFT and turned TURN about its vertical axis by f1."""
    z0, a0 = obj.location.z, obj.rotation_euler.z
    for frame, k in ((1, 0.0), (f0, 0.0), (f1, 1.0)):
        obj.location.z = z0 + LIFT * k
        obj.rotation_euler.z = a0 + TURN * k
        obj.keyframe_insert("location", index=2, frame=frame)
        obj.keyframe_insert("rotation_euler", index=2, frame=frame)


def keyframed_part(bpy, out):
    """No capture, no sensor: a keyframed hand closing its index finger on the lid of an animated mug the
    demo builds (keyed to lift 1.5 cm and turn 15° while the hand, on an animated carrier, lifts and turns
    with it), Firmness keyed from relaxed to firm while it presses; Interaction from Animation (the
    compliance prior), Resimulate (the mug followed frame by frame as a kinematic prop); writes
    out/keyframed.png (a render at the last frame) and out/firmness.png (firmness and contact force)."""
    from icap_addon import convert

    bpy.ops.wm.read_homefile(use_empty=True, app_template="")
    scene = bpy.context.scene
    last = 90
    scene.frame_start, scene.frame_end = 1, last
    bpy.ops.icap.add_hand(proxy_meshes=True)
    hand = bpy.context.active_object
    key_closing_hand(bpy, hand, 1, 40, last - 40)
    scene.frame_set(40)
    tips = [o for o in bpy.data.objects if o.parent == hand and o.parent_bone == "index_distal"]
    tip = min(tips, key=lambda o: o.matrix_world.translation.z - o.matrix_world.to_scale().x)
    low = tip.matrix_world.translation.z - tip.matrix_world.to_scale().x
    c = tip.matrix_world.translation
    mug, handle = build_mug(bpy)
    mug.location = (c.x, c.y + 0.025, low + 0.003 - MUG_H)  # the lid 3 mm above where the keys put the tip
    carrier = bpy.data.objects.new("carrier", None)  # the animator's hand control: lifts and turns with the mug
    scene.collection.objects.link(carrier)
    carrier.location = mug.location
    bpy.context.view_layer.update()
    hand.parent = carrier
    hand.matrix_parent_inverse = carrier.matrix_world.inverted()
    for obj in (mug, carrier):
        key_lift_and_turn(obj, 50, 80)
    for frame, phi in ((30, 0.1), (85, 1.0)):
        scene.icap.firmness = phi
        scene.keyframe_insert(data_path="icap.firmness", frame=frame)
    for o in bpy.context.selected_objects:
        o.select_set(False)
    hand.select_set(True)
    bpy.context.view_layer.objects.active = hand
    bpy.ops.icap.interaction_from_animation()
    mug.select_set(True)
    bpy.ops.icap.resimulate()
    frames = np.arange(1, last + 1)
    n = len(hand["icap_contact_force"])
    force = sum(convert.animated_values(hand, '["icap_contact_force"]', frames, index=p) for p in range(n))
    phi = np.array(hand["icap_prior_firmness"])
    print(
        f"keyframed hand on an animated mug (compliance prior; mug lifted {LIFT * 100:g} cm, turned "
        f"{np.degrees(TURN):g}°): firmness {phi.min():.2f}..{phi.max():.2f}, contact force {force[44]:.3f} N "
        f"at frame 45 .. {force[-1]:.3f} N at frame {last}"
    )
    plot_firmness(frames, phi, force, out / "firmness.png", (50, 80))
    print(f"wrote {out / 'firmness.png'}")
    scene.frame_set(last)
    render_still(bpy, scene, hand, (mug, handle), out / "keyframed.png")
    print(f"wrote {out / 'keyframed.png'}")


def plot_firmness(frames, phi, force, path, moving=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(frames, phi, color="C0", label="Firmness (keyed)")
    ax.set_ylabel("firmness (0 relaxed, 1 firm)")
    ax.set_xlabel("frame")
    if moving is not None:
        ax.axvspan(*moving, color="0.9", label="the mug lifts and turns")
    ax2 = ax.twinx()
    ax2.plot(frames, force, color="C3", label="resimulated contact force")
    ax2.set_ylabel("contact force (N)")
    fig.legend(loc="center left", bbox_to_anchor=(0.1, 0.6), fontsize=8)
    fig.suptitle("Keyframed hand on an animated mug: no sensor, the compliance prior scaled by Firmness")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def render_still(bpy, scene, hand, props, path):
    """A Workbench still of the hand and ``props`` (the first one's top in view) from a camera above."""
    from mathutils import Vector

    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "OBJECT"
    for o in bpy.data.objects:
        if o.parent == hand:
            o.color = (0.93, 0.72, 0.60, 1.0)
    for prop in props:
        prop.color = (0.55, 0.65, 0.80, 1.0)
    cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(cam)
    target = props[0].matrix_world.translation + Vector((-0.04, 0, MUG_H))
    cam.location = target + Vector((0.10, -0.36, 0.20))
    cam.rotation_euler = (target - cam.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam
    scene.render.resolution_x, scene.render.resolution_y = 960, 640
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)


def render_diagnostics(bpy, scene, path, frame):
    """The contact overlay's segments (icap_addon.overlay.force_segments: the baked force on each
    proxy, from its centre) as red rods from just outside the sphere, the largest 4 cm long, for a
    Workbench still (headless Blender has no viewport to draw the gpu overlay in); removed afterwards."""
    import numpy as np
    from mathutils import Vector

    from icap_addon import overlay

    rods = []
    seg = overlay.force_segments(scene)
    newtons = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1) / overlay.METRES_PER_NEWTON
    per_newton = 0.04 / max(newtons.max(initial=0.0), 1e-9)  # the largest force 4 cm long
    for (a, b), n in zip(seg, newtons):
        u = (Vector(b) - Vector(a)).normalized()
        d = u * float(n) * per_newton
        a = Vector(a) + u * 0.009  # from the fingertip's surface, not hidden inside it
        bpy.ops.mesh.primitive_cylinder_add(radius=0.0012, depth=d.length, location=a + d / 2)
        rod = bpy.context.active_object
        rod.rotation_euler = d.to_track_quat("Z", "Y").to_euler()
        rod.color = (0.95, 0.15, 0.05, 1.0)
        rods.append(rod)
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    print(
        f"wrote {path} (frame {frame}: {len(rods)} loaded proxies, up to {newtons.max(initial=0):.3f} N, "
        f"{per_newton * 100:.3g} cm a newton)"
    )
    for rod in rods:
        bpy.data.objects.remove(rod)


if __name__ == "__main__":
    main()
