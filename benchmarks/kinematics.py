"""Forward kinematics plus five fingertip point Jacobians per frame, 2000 frames, against MuJoCo.

    .venv/bin/python benchmarks/kinematics.py          (MuJoCo from `pip install -e .[bench]`)

icap: one batched forward pass (``solver.Pose``: all link poses of the 24-hinge default hand over
2000 frames) and the five fingertip point Jacobians from it.  MuJoCo: the same tree written as MJCF
(one body per link, a hinge at
its origin, a site at each fingertip); per frame mj_kinematics + mj_comPos + 5 × mj_jacSite, as a
Python loop over frames (how a per-frame engine is driven from Python).  Both are checked to give
the same fingertip positions and Jacobians before they are timed.  Target: ratio ≤ 1.0.
"""

from __future__ import annotations

import _common  # noqa: F401  (first: one BLAS thread)

# isort: split

import numpy as np

import solver
from solver import spatial

from _common import best_time, pin_one_core, report

FRAMES = 2000


def mjcf(model, tips):
    """The HandModel as MJCF: nested bodies, ``pos``/``quat`` from offsets, hinge axes, tip sites."""
    body = {i: [] for i in range(-1, model.n)}
    for i in range(model.n):
        body[model.parents[i]].append(i)
    tip_sites = {}
    for k, (l, p) in enumerate(tips):
        tip_sites.setdefault(l, []).append((k, p))

    def emit(i, depth):
        T = model.offsets[i]
        q = spatial.quaternion_from_matrix(T[:3, :3])
        pad = "  " * depth
        s = [
            f'{pad}<body name="b{i}" pos="{" ".join(map(repr, T[:3, 3]))}" quat="{" ".join(map(repr, q))}">',
            f'{pad}  <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>',
            f'{pad}  <joint name="j{i}" type="hinge" axis="{" ".join(map(repr, model.axes[i]))}"/>',
        ]
        for k, p in tip_sites.get(i, []):
            s.append(f'{pad}  <site name="tip{k}" pos="{" ".join(map(repr, p))}"/>')
        for c in body[i]:
            s += emit(c, depth + 1)
        s.append(f"{pad}</body>")
        return s

    lines = ['<mujoco model="icap_hand">', "  <worldbody>"]
    for r in body[-1]:
        lines += emit(r, 2)
    lines += ["  </worldbody>", "</mujoco>"]
    return "\n".join(lines)


def main():
    import mujoco

    pin_one_core()
    hand = solver.default_hand()
    tips = solver.fingertips(hand)
    links = np.array([l for l, _ in tips])
    tip_local = np.array([p for _, p in tips])
    rng = np.random.default_rng(0)
    theta = rng.uniform(hand.limits[:, 0], hand.limits[:, 1], size=(FRAMES, hand.n))

    def icap_run():
        pose = solver.Pose(hand, theta)  # one forward pass over all frames
        points = spatial.transform_points(pose.frames[:, links], tip_local)
        return points, pose.jacobians(links, tip_local, local=True)

    m = mujoco.MjModel.from_xml_string(mjcf(hand, tips))
    d = mujoco.MjData(m)
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"tip{k}") for k in range(len(tips))]
    dof = [m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"j{i}")] for i in range(hand.n)]
    jacp = np.zeros((3, m.nv))

    def mujoco_run(keep=False):
        out_p, out_J = [], []
        for t in range(FRAMES):
            d.qpos[dof] = theta[t]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            for s in sites:
                mujoco.mj_jacSite(m, d, jacp, None, s)
                if keep:
                    out_J.append(jacp[:, dof].copy())
            if keep:
                out_p.append(d.site_xpos[sites].copy())
        return out_p, out_J

    # The two agree before they are timed.
    pts, Jq = icap_run()
    mp, mJ = mujoco_run(keep=True)
    mp = np.array(mp)
    mJ = np.array(mJ).reshape(FRAMES, len(tips), 3, hand.n)
    print(f"agreement: max |Δ tip| = {np.abs(mp - pts).max():.2e} m, max |Δ J_i| = {np.abs(mJ - Jq).max():.2e} m/rad")

    t_icap = best_time(icap_run) / FRAMES
    t_mj = best_time(mujoco_run, repeat=3) / FRAMES
    print(f"{hand.n}-hinge hand, {len(tips)} fingertip Jacobians, {FRAMES} frames; MuJoCo {mujoco.__version__}")
    report("per-frame time (FK + 5 J_i)", t_icap * 1e6, "MuJoCo", t_mj * 1e6, unit="µs", target=1.0)


if __name__ == "__main__":
    main()
