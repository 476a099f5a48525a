"""Contact synthesis speed and accuracy, against MuJoCo on equivalent scenes.

    .venv/bin/python benchmarks/synthesis.py [bunny] [stroke] [sample]   (MuJoCo from `pip install -e .[bench]`)

1. The default hand closing on the Stanford bunny subdivided to >= 100 000 triangles (12 cm long),
   10-20 active contacts once closed: steps per second over the run and over the frames with >= 10
   active contacts (the target's condition), with a breakdown (contacts: forward pass and query;
   assembly; LCP; integration), the number of active contacts, and the maximum penetration; once
   with the solver's own nearest-point query and once with Blender's BVHTree (the add-on's).
2. The single-fingertip stroke on a plate (solver.synthetic's ground truth): steps per second and
   the RMS force error against the truth, for 8, 16 and 32 friction directions.
3. The shipped sample (sample_stroke.c3d through IK and estimation) resimulated against its captured
   plate: steps per second, the RMS force error against the force that made the capture, penetration.
Every time is the best of three runs, MuJoCo's too (its stepping loop alone).
MuJoCo runs the same hand (one body per link, sphere geoms for the proxies, a position actuator
kp = 1/C per joint tracking θr, light links with 0.0005 kg·m² of joint armature, which its stiff
wrist actuators need to stay stable at this step, implicitfast integration) on the same scenes (the
plate as a box; the bunny as a mesh geom, which MuJoCo collides as its convex hull), at the same
2 ms step.
Targets: >= 1000 steps/s with 10 contacts and penetration <= 0.1 mm; on the stroke, at least 1/20 of
MuJoCo's frames per second with at most 1/10 of its force error.
"""

from __future__ import annotations

import _common  # noqa: F401  (first: one BLAS thread)

# isort: split

import sys
import time
from pathlib import Path

import numpy as np
import trimesh

import solver
from solver import spatial
from solver.spatial import make_transform
from solver.synthetic import plate_mesh, simulate_quasistatic, stroke_take

from _common import best_of, pin_one_core, shared_data, target

BUNNY = shared_data() / "meshes" / "bunny.obj"


def bunny_mesh(size=0.12):
    """The Stanford bunny subdivided to >= 100 000 triangles, ``size`` m long, centred on its mean."""
    mesh = trimesh.load(BUNNY, force="mesh", process=False)
    v, f = mesh.vertices, mesh.faces
    while len(f) < 100_000:
        v, f = trimesh.remesh.subdivide(v, f)
    v = v * (size / np.ptp(v, axis=0).max())
    return v - v.mean(axis=0), f


def bunny_scene(hand):
    """The Stanford bunny subdivided to >= 100 000 triangles, 12 cm long, and the default hand closing
    on its flank: palm 1.5 cm off the surface (a placement found by a search over palm poses for one
    that keeps >= 10 contacts), every finger's flexion ramping to its limit over 0.36 s and held (a
    fist around the bunny's head: 10-20 contacts for the second half, whichever of the equally valid
    force distributions the LCP picks); compliance 0.3 rad/(N·m) in the fingers, 0.02 at the wrist."""
    v, f = bunny_mesh()
    q = np.array([0.65156031, -0.5372338, -0.13507954, 0.51826877])
    root = make_transform(spatial.matrix_from_quaternion(q / np.linalg.norm(q)), (-0.05535711, -0.00236209, 0.06555456))
    T = 300
    t = np.arange(T) / 500.0
    flex = np.array([n.endswith(".flex") and not n.startswith("palm") for n in hand.names]) * hand.limits[:, 1]
    theta_r = np.outer(np.clip(t / 0.36, 0, 1), flex)
    C = np.where([n.startswith("palm") for n in hand.names], 0.02, 0.3)
    traj = solver.InteractionTrajectory(
        times=t, theta_r=theta_r, compliance=np.tile(C, (T, 1)), root=np.broadcast_to(root, (T, 4, 4))
    )
    return v, f, traj


REPEAT = 3  # every timing is the best of this many runs (the least disturbed: the machines are shared)


def bunny_run(hand, body, traj, label):
    """The fist on the bunny, best of REPEAT runs: steps per second over the whole run and over the
    frames with >= 10 active contacts alone (each frame timed from the progress callback)."""

    def run():
        stamps = [time.perf_counter()]
        res = solver.synthesize(
            hand, traj, solver.Scene([body]), on_frame=lambda k, T: stamps.append(time.perf_counter())
        )
        return res, np.diff(stamps)

    (res, frame_times), dt = best_of(run, REPEAT)
    active = np.array([int(np.sum(np.linalg.norm(c["force"], axis=1) > 0)) for c in res.contacts])
    per = {k: 1e6 * s / res.steps for k, s in res.timings.items()}
    busy = active >= 10
    rate = res.steps / dt
    busy_rate = busy.sum() / frame_times[busy].sum() if busy.any() else float("nan")  # one step per frame
    pen = res.penetration[1:].max()
    print(
        f"bunny, {label}: {rate:.0f} steps/s ({busy_rate:.0f} over the frames with >= 10 active contacts); "
        f"active contacts max {active.max()}, median {np.median(active):.0f}, >= 10 on {busy.sum()} of "
        f"{len(active)} steps; max penetration {pen * 1e3:.3f} mm; {len(res.failed_frames)} failed frames, "
        f"{res.corrections} corrected steps"
    )
    print("  per step (µs): " + ", ".join(f"{k} {v:.0f}" for k, v in per.items()))
    print(
        f"  target >= 1000 steps/s with 10 contacts: {'met' if busy_rate >= 1000 else 'NOT met'} "
        f"({busy_rate:.0f}); penetration <= 0.1 mm: {'met' if pen <= 1e-4 else 'NOT met'} ({pen * 1e3:.3f} mm)"
    )
    key = label.split()[0].lower()
    target(f"bunny_{key}_steps_per_s_10_contacts", f"{busy_rate:.0f}", ">=1000", busy_rate >= 1000)
    target(f"bunny_{key}_penetration_mm", f"{pen * 1e3:.3f}", "<=0.1", pen <= 1e-4)
    return res


def mjcf(hand, C, geoms, plate=None, mesh_file=None):
    """The hand as MJCF with sphere proxies and position actuators kp = 1/C, plus the scene."""
    body = {i: [] for i in range(-1, hand.n)}
    for i in range(hand.n):
        body[hand.parents[i]].append(i)
    spheres = {}
    for k, s in enumerate(hand.proxies):
        spheres.setdefault(s.link, []).append((k, s))

    def emit(i, depth):
        T = hand.offsets[i]
        q = spatial.quaternion_from_matrix(T[:3, :3])
        out = [
            f'<body name="b{i}" pos="{" ".join(map(repr, T[:3, 3]))}" quat="{" ".join(map(repr, q))}">',
            '<inertial pos="0 0 0" mass="0.005" diaginertia="1e-7 1e-7 1e-7"/>',
            f'<joint name="j{i}" type="hinge" axis="{" ".join(map(repr, hand.axes[i]))}" '
            f'damping="0.002" armature="0.0005" '
            f'range="{hand.limits[i, 0]} {hand.limits[i, 1]}"/>',
        ]
        for k, s in spheres.get(i, []):
            out.append(
                f'<geom name="p{k}" type="sphere" size="{s.radius}" pos="{" ".join(map(repr, s.center))}" '
                f'contype="1" conaffinity="2"/>'
            )  # the hand collides with the scene only
        for c in body[i]:
            out += emit(c, depth + 1)
        out.append("</body>")
        return out

    lines = [
        '<mujoco model="icap">',
        '<compiler angle="radian"/>',
        '<option timestep="0.002" gravity="0 0 0" integrator="implicitfast"/>',
    ]
    if mesh_file:
        lines += ["<asset>", f'<mesh name="scene" file="{mesh_file}"/>', "</asset>"]
    lines += ["<worldbody>", '<body name="root" mocap="true">']
    for r in body[-1]:
        lines += emit(r, 1)
    lines += ["</body>"] + geoms + ["</worldbody>", "<actuator>"]
    lines += [f'<position joint="j{i}" kp="{1.0 / C[i]}"/>' for i in range(hand.n)]
    lines += ["</actuator>", "</mujoco>"]
    return "\n".join(lines)


def run_mujoco(hand, traj, xml, proxy=None):
    import mujoco

    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    T = len(traj.times)
    forces = np.zeros((T, 3))
    pen = 0.0
    proxy_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"p{proxy}") if proxy is not None else -1
    f6 = np.zeros(6)
    root = traj.root if traj.root is not None else np.broadcast_to(np.eye(4), (T, 4, 4))
    d.qpos[:] = traj.theta_r[0]
    t0 = time.perf_counter()
    for k in range(T):
        d.mocap_pos[0] = root[k, :3, 3]
        d.mocap_quat[0] = spatial.quaternion_from_matrix(root[k, :3, :3])
        d.ctrl[:] = traj.theta_r[k]
        mujoco.mj_step(m, d)
        for c in range(d.ncon):
            con = d.contact[c]
            pen = max(pen, -con.dist)
            if proxy_geom in (con.geom1, con.geom2):
                mujoco.mj_contactForce(m, d, c, f6)
                fw = con.frame.reshape(3, 3).T @ f6[:3]
                forces[k] += fw if con.geom2 == proxy_geom else -fw
    return time.perf_counter() - t0, forces, pen


def bunny_benchmark(hand):
    """1. the hand on the bunny: the solver's own query, and Blender's BVHTree as the add-on uses it."""
    v, f, traj = bunny_scene(hand)
    bunny_run(hand, solver.Body(v, f, name="bunny"), traj, "solver query (MeshQuery: k-d tree + patch bounds)")
    try:
        import bpy  # noqa: F401  (mathutils comes with it)

        from icap_addon.convert import BVHQuery

        bunny_run(hand, solver.Body(v, f, name="bunny", query=BVHQuery(v, f)), traj, "Blender BVHTree query")
    except ImportError:
        print("  bpy not installed: no BVHTree run (pip install -e .[test])")
    try:
        import mujoco  # noqa: F401  (only to know it is there)

        mesh_path = Path("/tmp/icap_bench_bunny.stl")
        trimesh.Trimesh(v, f, process=False).convex_hull.export(mesh_path)  # what MuJoCo collides anyway
        xml = mjcf(
            hand,
            traj.compliance[0],
            ['<geom type="mesh" mesh="scene" contype="2" conaffinity="1"/>'],
            mesh_file=str(mesh_path),
        )
        t_mj, _, pen_mj = min((run_mujoco(hand, traj, xml) for _ in range(REPEAT)), key=lambda run: run[0])
        print(
            f"  MuJoCo on the same scene (bunny as its convex hull): {len(traj.times) / t_mj:.0f} steps/s, "
            f"max penetration {pen_mj * 1e3:.3f} mm"
        )
    except ImportError:
        print("  MuJoCo not installed: pip install -e .[bench]")


def stroke_benchmark(hand):
    """2. the single-fingertip stroke on a plate, against the independent ground truth."""
    t, theta_r, C, root, plate, proxy = stroke_take(hand)
    truth = simulate_quasistatic(hand, theta_r, C, plate, proxy, mu=0.6, root=root)
    stroke = solver.InteractionTrajectory(
        times=t, theta_r=theta_r, compliance=C, root=np.broadcast_to(root, (len(t), 4, 4))
    )
    V, F = plate_mesh(plate.point[2])
    contact = truth.state > 0
    peak = np.abs(truth.force).max()
    ours = {}
    for m_dir in (8, 16, 32):
        r, dt = best_of(
            lambda: solver.synthesize(
                hand, stroke, solver.Scene([solver.Body(V, F)], friction=0.6), friction_directions=m_dir
            ),
            REPEAT,
        )
        err = np.sqrt(np.mean(np.sum((r.proxy_forces[contact, proxy] - truth.force[contact]) ** 2, axis=1))) / peak
        ours[m_dir] = (r.steps / dt, err)
        print(
            f"stroke, {m_dir} friction directions: {r.steps / dt:.0f} steps/s, RMS force error {100 * err:.2f} % of "
            f"peak, max penetration {r.penetration[1:].max() * 1e3:.4f} mm, {len(r.failed_frames)} failed frames"
        )
    try:
        (x0, x1), (y0, y1) = ((0.11, 0.22), (0.017, 0.05))
        box = (
            f'<geom type="box" size="{(x1 - x0) / 2} {(y1 - y0) / 2} 0.0025" '
            f'pos="{(x0 + x1) / 2} {(y0 + y1) / 2} {plate.point[2] - 0.0025}" friction="0.6 0.005 0.0001" '
            f'contype="2" conaffinity="1"/>'
        )
        xml = mjcf(hand, C[0], [box])
        t_mj, f_mj, pen_mj = min(
            (run_mujoco(hand, stroke, xml, proxy=proxy) for _ in range(REPEAT)), key=lambda run: run[0]
        )
        err_mj = np.sqrt(np.mean(np.sum((f_mj[contact] - truth.force[contact]) ** 2, axis=1))) / peak
        fps_mj = len(t) / t_mj
        print(
            f"stroke, MuJoCo: {fps_mj:.0f} frames/s, RMS force error {100 * err_mj:.2f} % of peak, max penetration "
            f"{pen_mj * 1e3:.3f} mm"
        )
        for m_dir, (fps, err) in ours.items():
            speed, accuracy = fps / fps_mj, err / err_mj
            print(
                f"  icap ({m_dir} directions) / MuJoCo: speed ratio {speed:.3f} (target >= 0.05: "
                f"{'met' if speed >= 0.05 else 'NOT met'}), force error ratio {accuracy:.3f} (target <= 0.1: "
                f"{'met' if accuracy <= 0.1 else 'NOT met'})"
            )
            target(f"stroke_{m_dir}dir_speed_ratio_vs_mujoco", f"{speed:.3f}", ">=0.05", speed >= 0.05)
            target(f"stroke_{m_dir}dir_force_error_ratio_vs_mujoco", f"{accuracy:.3f}", "<=0.1", accuracy <= 0.1)
    except ImportError:
        print("  MuJoCo not installed: pip install -e .[bench]")


SAMPLE = Path(__file__).resolve().parents[1] / "icap_addon" / "data" / "sample_stroke.c3d"


def sample_benchmark(hand):
    """3. the shipped sample (markers and plate sensor through IK and estimation) resimulated against
    its captured plate (the truth's plane): RMS force error against the force that made the capture
    (% of its peak, over its contact frames), max penetration after the first frame, steps/s."""
    from solver.setup import load_take

    take = load_take(SAMPLE, hand)
    traj = solver.estimate_interaction(hand, take.capture.times, take.ik.theta, take.tracks, root=take.ik.root)
    truth = np.load(SAMPLE.with_suffix(".truth.npz"))
    V, F = plate_mesh(float(truth["plate_point"][2]))
    proxy, contact = int(truth["proxy"]), truth["state"] > 0
    peak = np.abs(truth["force"]).max()
    r, dt = best_of(lambda: solver.synthesize(hand, traj, solver.Scene([solver.Body(V, F)], friction=0.6)), REPEAT)
    err = np.sqrt(np.mean(np.sum((r.proxy_forces[contact, proxy] - truth["force"][contact]) ** 2, axis=1))) / peak
    pen = r.penetration[1:].max()
    print(
        f"sample on its captured plate: {r.steps / dt:.0f} steps/s, RMS force error {100 * err:.2f} % of peak, "
        f"max penetration {pen * 1e3:.4f} mm, {len(r.failed_frames)} failed frames; {r.message}"
    )


def main():
    pin_one_core()
    hand = solver.default_hand()
    parts = sys.argv[1:] or ["bunny", "stroke", "sample"]
    if "bunny" in parts:
        bunny_benchmark(hand)
    if "stroke" in parts:
        stroke_benchmark(hand)
    if "sample" in parts:
        sample_benchmark(hand)


if __name__ == "__main__":
    main()
