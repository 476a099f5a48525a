"""BVH hands (gloves, solved skeletons) onto the iCap hand by joint rotations: solver.hand_angles_from_bvh.

The BVH files are written here from known joint angles through an independent composition of rotations
(scipy's Rotation, the model's offsets and axes as data), in the file's own unit and up axis, and read
back with defaults."""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import solver
from solver.errors import IcapError

BVH_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh"
Y_UP_TO_Z_UP = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # Blender's BVH import: (x, y, z) -> (x, -z, y)
FOREARM = 0.26  # m, elbow to wrist
# Hand frame at rest in the file (y up): the arm out sideways, palm down; columns x distal, y radial, z dorsal.
A_RIGHT = np.column_stack([(-1.0, 0, 0), (0, 0, 1.0), (0, 1.0, 0)])
A_LEFT = np.column_stack([(1.0, 0, 0), (0, 0, 1.0), (0, 1.0, 0)])  # a mirror (det -1): x distal, y radial

FINGERS = ("index", "middle", "ring", "little")
PHALANGES = ("proximal", "middle", "distal")


def mixamo_names(prefix="mixamorig:", side="Right"):
    names = {"palm": f"{prefix}{side}Hand"}
    for k, b in enumerate(("thumb_metacarpal", "thumb_proximal", "thumb_distal")):
        names[b] = f"{prefix}{side}HandThumb{k + 1}"
    for f, word in zip(FINGERS, ("Index", "Middle", "Ring", "Pinky")):
        for k, ph in enumerate(PHALANGES):
            names[f"{f}_{ph}"] = f"{prefix}{side}Hand{word}{k + 1}"
    return names, f"{prefix}{side}ForeArm"


def research_names():
    names = {
        "palm": "WRIST",
        "thumb_metacarpal": "THUMB_CMC",
        "thumb_proximal": "THUMB_MCP",
        "thumb_distal": "THUMB_IP",
        "ring_metacarpal": "RING_CMC",
        "little_metacarpal": "PINKY_CMC",
    }
    for f, word in zip(FINGERS, ("INDEX", "MIDDLE", "RING", "PINKY")):
        for ph, j in zip(PHALANGES, ("MCP", "PIP", "DIP")):
            names[f"{f}_{ph}"] = f"{word}_{j}"
    return names, "FOREARM"


def bone_joints(model):
    """{bone: [joint indices]} in model order."""
    out = {}
    for i, n in enumerate(model.names):
        out.setdefault(n.split(".")[0], []).append(i)
    return out


def link_frames(model, theta):
    """Independent FK with scipy: (T, n, 3, 3) link rotations and (T, n, 3) joint origins, root coordinates."""
    T = len(theta)
    R, p = np.empty((T, model.n, 3, 3)), np.empty((T, model.n, 3))
    for i in range(model.n):
        par = model.parents[i]
        Rp = np.tile(np.eye(3), (T, 1, 1)) if par < 0 else R[:, par]
        pp = np.zeros((T, 3)) if par < 0 else p[:, par]
        a = model.axes[i] / np.linalg.norm(model.axes[i])
        p[:, i] = pp + Rp @ model.offsets[i][:3, 3]
        R[:, i] = Rp @ model.offsets[i][:3, :3] @ Rotation.from_rotvec(a[None] * theta[:, i, None]).as_matrix()
    return R, p


def smooth(rng, T, k, lo, hi):
    """(T, k) smooth random motion inside [lo, hi] (a sum of three sines per column)."""
    t = np.linspace(0, 1, T)[:, None]
    x = sum(np.sin(2 * np.pi * rng.uniform(0.3, 1.5, k) * t + rng.uniform(0, 2 * np.pi, k)) for _ in range(3)) / 3
    return lo + (hi - lo) * (0.5 + 0.45 * x)


def random_theta(model, rng, T, held=()):
    lo, hi = model.limits[:, 0], model.limits[:, 1]
    theta = smooth(rng, T, model.n, lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))
    theta[:, [i for i, n in enumerate(model.names) if n.split(".")[0] in held]] = 0.0
    return theta


def write_hand_bvh(path, model, theta, names, forearm, A, *, unit=0.01, up="y", rest_theta=None, seed=1):
    """A BVH arm (forearm root, wrist, fingers) moving the bones of ``model`` by ``theta`` (T, n); its rest
    pose (offsets, every rotation channel 0) is the hand at ``rest_theta`` (default 0).  -> expected
    (root (T, 4, 4) world z-up metres, world joint origins (T, n, 3) metres)."""
    rng = np.random.default_rng(seed)
    T = len(theta)
    rest_theta = np.zeros(model.n) if rest_theta is None else rest_theta
    R, p = link_frames(model, theta)
    R0, p0 = link_frames(model, rest_theta[None])
    bj = bone_joints(model)
    W_f = Rotation.from_rotvec(smooth(rng, T, 3, -0.6, 0.6)).as_matrix()
    p_f = np.array([0.1, 1.2, 0.05]) + smooth(rng, T, 3, -0.1, 0.1)  # m, file axes
    conv = Y_UP_TO_Z_UP if up == "y" else np.eye(3)
    bones = [b for b in bj if b in names]
    parent = {}
    for b in bones:  # nearest mapped ancestor bone
        i = model.parents[bj[b][0]]
        while i >= 0 and model.names[i].split(".")[0] not in names:
            i = model.parents[i]
        parent[b] = None if i < 0 else model.names[i].split(".")[0]
    rest_pos = {b: FOREARM * A[:, 0] + A @ p0[0, bj[b][0]] for b in bones}
    W = {b: W_f @ A @ R[:, bj[b][-1]] @ R0[0, bj[b][-1]].T @ A.T for b in bones}
    lines, cols = ["HIERARCHY"], []
    if forearm is not None:
        lines += [
            f"ROOT {forearm}",
            "{",
            "  OFFSET 0 0 0",
            "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
        ]
        cols += [p_f / unit, Rotation.from_matrix(W_f).as_euler("ZXY", degrees=True)]
    wrist = p_f + W_f @ (FOREARM * A[:, 0])

    def emit(b, depth):
        ind = "  " * depth
        par_pos = np.zeros(3) if parent[b] is None else rest_pos[parent[b]]
        glove_root = forearm is None and b == "palm"
        lines.extend(
            [
                f"{ind}{'ROOT' if glove_root else 'JOINT'} {names[b]}",
                f"{ind}{{",
                f"{ind}  OFFSET " + " ".join(f"{v:.6f}" for v in (rest_pos[b] - par_pos) / unit),
                f"{ind}  CHANNELS "
                + ("6 Xposition Yposition Zposition " if glove_root else "3 ")
                + "Zrotation Xrotation Yrotation",
            ]
        )
        if glove_root:  # a glove: the wrist is the root
            cols.append((wrist - rest_pos[b]) / unit)
        W_par = np.eye(3)[None] if glove_root else W_f if parent[b] is None else W[parent[b]]
        cols.append(Rotation.from_matrix(np.swapaxes(W_par, 1, 2) @ W[b]).as_euler("ZXY", degrees=True))
        kids = [c for c in bones if parent[c] == b]
        for c in kids:
            emit(c, depth + 1)
        if not kids:
            end = A @ R0[0, bj[b][-1]][:, 0] * 0.02 / unit
            lines.extend(
                [
                    f"{ind}  End Site",
                    f"{ind}  {{",
                    f"{ind}    OFFSET " + " ".join(f"{v:.6f}" for v in end),
                    f"{ind}  }}",
                ]
            )
        lines.append(f"{ind}}}")

    emit("palm", 0 if forearm is None else 1)
    lines += [] if forearm is None else ["}"]
    lines += ["MOTION", f"Frames: {T}", "Frame Time: 0.0166667"]
    data = np.concatenate(cols, axis=1)
    lines += [" ".join(f"{v:.6f}" for v in row) for row in data]
    Path(path).write_text("\n".join(lines) + "\n")
    root = np.tile(np.eye(4), (T, 1, 1))
    # a left hand's root frame (proper): x distal, z dorsal, y = z × x, towards the little finger
    root[:, :3, :3] = conv @ W_f @ A @ (np.diag([1.0, -1.0, 1.0]) if np.linalg.det(A) < 0 else np.eye(3))
    root[:, :3, 3] = wrist @ conv.T
    origins = (wrist[:, None] + np.einsum("tij,jk,tnk->tni", W_f, A, p)) @ conv.T
    return root, origins


def rotation_error_deg(Ra, Rb):
    E = np.swapaxes(Ra, -1, -2) @ Rb
    return np.degrees(np.arccos(np.clip((np.trace(E, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))


def check_read(res, model, theta, root, origins):
    """θ RMS, wrist pose and joint positions (through solver FK of the result) against what was written."""
    rms = np.degrees(np.sqrt(np.mean((res.theta - theta) ** 2)))
    assert rms <= 0.5, f"theta RMS {rms:.3f} deg"
    assert np.abs(np.degrees(res.theta - theta)).max() < 0.05
    assert np.linalg.norm(res.root[:, :3, 3] - root[:, :3, 3], axis=1).max() < 1e-3
    assert rotation_error_deg(res.root[:, :3, :3], root[:, :3, :3]).max() < 0.5
    F = solver.forward_kinematics(res.model, res.theta, res.root)
    assert np.linalg.norm(F[:, :, :3, 3] - origins, axis=2).max() < 1e-3  # every joint where the file has it
    return rms


@pytest.fixture(scope="module")
def hand20():
    return solver.default_hand(hand_length=0.20)


def test_mixamo_cm_y_up_right_hand(tmp_path, hand20):
    theta = random_theta(hand20, np.random.default_rng(0), 120, held=("ring_metacarpal", "little_metacarpal"))
    names, forearm = mixamo_names()
    root, origins = write_hand_bvh(tmp_path / "mixamo.bvh", hand20, theta, names, forearm, A_RIGHT, unit=0.01)
    res = solver.hand_angles_from_bvh(tmp_path / "mixamo.bvh")
    assert (res.name_map, res.side) == ("mixamo", "right")
    assert any("read in cm" in s for s in res.issues)
    assert res.hand_length == pytest.approx(0.20, abs=1e-4)  # the right size
    assert res.mapping["index_proximal"] == "mixamorig:RightHandIndex1"
    assert sorted(res.unmapped) == ["little_metacarpal.flex", "ring_metacarpal.flex"]
    assert res.theta.shape == (120, 24) and res.times[1] == pytest.approx(0.0166667)
    assert max(res.residual_deg.values()) < 0.01
    check_read(res, hand20, theta, root, origins)
    mm = solver.hand_angles_from_bvh(tmp_path / "mixamo.bvh", scale=0.001)  # the unit override is obeyed
    assert mm.hand_length == pytest.approx(0.020, abs=1e-5)
    assert np.allclose(mm.theta, res.theta, atol=1e-9)


def test_mixamo_left_hand_numbered_namespace(tmp_path, hand20):
    theta = random_theta(hand20, np.random.default_rng(1), 80, held=("ring_metacarpal", "little_metacarpal"))
    names, forearm = mixamo_names("mixamorig7:", "Left")
    root, origins = write_hand_bvh(tmp_path / "left.bvh", hand20, theta, names, forearm, A_LEFT, unit=0.01, seed=2)
    res = solver.hand_angles_from_bvh(tmp_path / "left.bvh")
    assert (res.name_map, res.side) == ("mixamo", "left")
    assert np.linalg.det(res.root[:, :3, :3]) == pytest.approx(np.full(80, 1.0))  # proper: the model is mirrored
    check_read(res, hand20, theta, root, origins)
    # the mirrored model's Jacobian is the derivative of its FK (a mirror root would flip its sign)
    link, tip = res.model.index("index_distal.flex"), np.array([0.02, 0.0, 0.0, 1.0])

    def fk(th):
        return solver.forward_kinematics(res.model, th, res.root[7])[link] @ tip

    J = solver.point_jacobian(res.model, res.theta[7], link, fk(res.theta[7])[:3], res.root[7])  # world point
    dq = np.zeros(res.model.n)
    dq[res.model.index("index_proximal.flex")] = 1e-6
    assert np.allclose((fk(res.theta[7] + dq) - fk(res.theta[7] - dq))[:3] / 2e-6, J @ (dq / 1e-6), atol=1e-6)


def test_research_names_mm_with_metacarpals(tmp_path, hand20):
    theta = random_theta(hand20, np.random.default_rng(2), 100)
    names, forearm = research_names()
    root, origins = write_hand_bvh(tmp_path / "lab.bvh", hand20, theta, names, forearm, A_RIGHT, unit=0.001, seed=3)
    res = solver.hand_angles_from_bvh(tmp_path / "lab.bvh")
    assert res.name_map == "research" and res.unmapped == []
    assert any("read in mm" in s for s in res.issues)
    assert any("carry no side" in s for s in res.issues)
    check_read(res, hand20, theta, root, origins)


def test_research_left_hand_by_side_option_z_up(tmp_path, hand20):
    theta = random_theta(hand20, np.random.default_rng(3), 60)
    names, forearm = research_names()
    root, origins = write_hand_bvh(tmp_path / "labl.bvh", hand20, theta, names, forearm, A_LEFT, unit=0.001, up="z")
    res = solver.hand_angles_from_bvh(tmp_path / "labl.bvh", side="left", up="z")
    assert res.side == "left"
    check_read(res, hand20, theta, root, origins)
    wrong = solver.hand_angles_from_bvh(tmp_path / "labl.bvh", up="z")  # read as a right hand: wrong
    assert np.degrees(np.sqrt(np.mean((wrong.theta - theta) ** 2))) > 5


def relaxed_file(path, hand, seed, calibration=None):
    """A Mixamo file whose rest (offsets) is a relaxed hand, every finger joint flexed 30°; frame
    ``calibration`` (if any) holds the straight-finger pose θ = 0."""
    theta = random_theta(hand, np.random.default_rng(seed), 90, held=("ring_metacarpal", "little_metacarpal"))
    if calibration is not None:
        theta[calibration] = 0.0
    relaxed = np.zeros(hand.n)
    relaxed[
        [
            i
            for i, n in enumerate(hand.names)
            if n.endswith(".flex") and not n.startswith("palm") and "metacarpal" not in n
        ]
    ] = np.radians(30.0)
    names, forearm = mixamo_names()
    return theta, *write_hand_bvh(path, hand, theta, names, forearm, A_RIGHT, rest_theta=relaxed)


def test_relaxed_rest_pose_compensated_by_a_calibration_frame(tmp_path, hand20):
    theta, root, origins = relaxed_file(tmp_path / "relaxed.bvh", hand20, 4, calibration=5)
    res = solver.hand_angles_from_bvh(tmp_path / "relaxed.bvh", rest=5)
    check_read(res, hand20, theta, root, origins)
    as_file = solver.hand_angles_from_bvh(tmp_path / "relaxed.bvh")  # the file's rest as zero: 30° off
    i = hand20.index("index_middle.flex")
    assert np.degrees(np.median(theta[:, i] - as_file.theta[:, i])) == pytest.approx(30.0, abs=3.0)


def test_relaxed_rest_pose_measured_from_the_bones(tmp_path, hand20):
    theta, root, origins = relaxed_file(tmp_path / "relaxed.bvh", hand20, 8)
    res = solver.hand_angles_from_bvh(tmp_path / "relaxed.bvh", rest="measured")
    check_read(res, hand20, theta, root, origins)


def test_glove_without_forearm_manus_names(tmp_path, hand20):
    """A glove file whose root is the wrist: the wrist angles are held at 0 and the hand's motion is root."""
    theta = random_theta(hand20, np.random.default_rng(9), 50, held=("palm",))
    names = {
        "palm": "hand_r",
        "thumb_metacarpal": "thumb_metacarpal_r",
        "thumb_proximal": "thumb_proximal_r",
        "thumb_distal": "thumb_distal_r",
        "ring_metacarpal": "ring_metacarpal_r",
        "little_metacarpal": "pinky_metacarpal_r",
    }
    for f, word in zip(FINGERS, ("index", "middle", "ring", "pinky")):
        for ph, j in zip(PHALANGES, ("proximal", "intermediate", "distal")):
            names[f"{f}_{ph}"] = f"{word}_{j}_r"
    root, origins = write_hand_bvh(tmp_path / "glove.bvh", hand20, theta, names, None, A_RIGHT, unit=0.01)
    res = solver.hand_angles_from_bvh(tmp_path / "glove.bvh")
    assert (res.name_map, res.side) == ("manus", "right")
    assert res.unmapped == ["palm.flex", "palm.dev"]
    assert any("no parent (no forearm)" in s for s in res.issues)
    check_read(res, hand20, theta, root, origins)


def test_other_rig_rest_splay_is_aligned(tmp_path, hand20):
    """A rig whose fingers rest splayed otherwise (each finger's rest frame turned up to 8° about z): the
    hinge frames follow the file's bones, so its angles come back; without the alignment they do not."""
    offsets = hand20.offsets.copy()
    rng = np.random.default_rng(11)
    for i, n in enumerate(hand20.names):
        if n.endswith(".abd") and not n.startswith("palm"):
            offsets[i][:3, :3] = (
                offsets[i][:3, :3] @ Rotation.from_euler("z", rng.uniform(-8, 8), degrees=True).as_matrix()
            )
    other = solver.HandModel(hand20.names, hand20.parents, offsets, hand20.axes, limits=hand20.limits)
    theta = random_theta(other, np.random.default_rng(12), 60, held=("ring_metacarpal", "little_metacarpal"))
    names, forearm = mixamo_names()
    write_hand_bvh(tmp_path / "rig.bvh", other, theta, names, forearm, A_RIGHT)
    res = solver.hand_angles_from_bvh(tmp_path / "rig.bvh")
    assert np.degrees(np.sqrt(np.mean((res.theta - theta) ** 2))) < 0.01
    raw = solver.hand_angles_from_bvh(tmp_path / "rig.bvh", align_bones=False)
    assert np.degrees(np.sqrt(np.mean((raw.theta - theta) ** 2))) > 0.3 and max(raw.residual_deg.values()) > 3


def test_angles_beyond_limits_are_clamped_with_an_issue(tmp_path, hand20):
    theta = random_theta(hand20, np.random.default_rng(5), 40, held=("ring_metacarpal", "little_metacarpal"))
    i = hand20.index("index_distal.flex")
    theta[10:20, i] = hand20.limits[i, 1] + np.radians(15.0)
    names, forearm = mixamo_names()
    write_hand_bvh(tmp_path / "over.bvh", hand20, theta, names, forearm, A_RIGHT)
    res = solver.hand_angles_from_bvh(tmp_path / "over.bvh")
    assert np.allclose(res.theta[10:20, i], hand20.limits[i, 1])
    assert any(
        "index_distal.flex is outside its limits" in s and "10 of 40 frames" in s and "15.0°" in s for s in res.issues
    )


def test_no_fingers_names_what_was_looked_for(tmp_path):
    path = tmp_path / "body.bvh"
    path.write_text(
        "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Zrotation Xrotation Yrotation\n"
        " JOINT Spine\n {\n  OFFSET 0 10 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n"
        "  End Site\n  {\n   OFFSET 0 10 0\n  }\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.04\n0 0 0 0 0 0\n"
    )
    with pytest.raises(IcapError, match=r"body\.bvh: no hand found") as err:
        solver.hand_angles_from_bvh(path)
    for looked in ("mixamo: hand, handindex1, handpinky1", "research: wrist, indexmcp, pinkymcp", "Hips, Spine"):
        assert looked in str(err.value)


def test_bad_options_name_the_file(tmp_path, hand20):
    theta = random_theta(hand20, np.random.default_rng(6), 5, held=("ring_metacarpal", "little_metacarpal"))
    names, forearm = mixamo_names()
    write_hand_bvh(tmp_path / "h.bvh", hand20, theta, names, forearm, A_RIGHT)
    with pytest.raises(IcapError, match=r"h\.bvh: rest frame 9 is outside the file's 5 frames"):
        solver.hand_angles_from_bvh(tmp_path / "h.bvh", rest=9)
    with pytest.raises(IcapError, match=r"h\.bvh: unknown name map 'vicon'"):
        solver.hand_angles_from_bvh(tmp_path / "h.bvh", name_map="vicon")
    with pytest.raises(IcapError, match=r"h\.bvh: side must be"):
        solver.hand_angles_from_bvh(tmp_path / "h.bvh", side="R")


def test_skeleton_motion_input_any_joint_frames(tmp_path, hand20):
    """A SkeletonMotion (what an FBX armature gives) whose joint frames follow another convention (each
    joint's frame turned by its own constant rotation, as Blender's y-along-the-bone frames are)."""
    theta = random_theta(hand20, np.random.default_rng(10), 30, held=("ring_metacarpal", "little_metacarpal"))
    names, forearm = mixamo_names()
    root, origins = write_hand_bvh(tmp_path / "s.bvh", hand20, theta, names, forearm, A_RIGHT)
    sk = solver.SkeletonMotion.from_capture(solver.read_capture(tmp_path / "s.bvh"))
    C = Rotation.random(len(sk.names), random_state=3).as_matrix()
    sk.rotations, sk.rest_rotations = sk.rotations @ C, sk.rest_rotations @ C
    sk.source = "armature"
    res = solver.hand_angles_from_bvh(sk)
    assert res.source == "armature"
    check_read(res, hand20, theta, root, origins)


def test_custom_dict_map_and_capture_input(tmp_path, hand20):
    theta = random_theta(hand20, np.random.default_rng(7), 30, held=("ring_metacarpal", "little_metacarpal"))
    names, _ = mixamo_names("", "Right")
    custom = {b: n.replace("RightHand", "J_") for b, n in names.items()}
    custom["palm"] = "Wrist_J"
    root, origins = write_hand_bvh(tmp_path / "c.bvh", hand20, theta, custom, "Arm_J", A_RIGHT)
    cap = solver.read_capture(tmp_path / "c.bvh")
    res = solver.hand_angles_from_bvh(cap, name_map=custom)
    assert res.name_map == "custom"
    check_read(res, hand20, theta, root, origins)
    with pytest.raises(IcapError, match=r"c\.bvh: the name map's wrist joint \(its 'palm' entry, 'Wrist'\) is not"):
        solver.hand_angles_from_bvh(cap, name_map={**custom, "palm": "Wrist"})


@pytest.mark.parametrize(
    "joints, expected, count",
    [
        (
            [
                "RightForeArm",
                "RightHand",
                "RightHandThumb1",
                "RightHandThumb2",
                "RightHandThumb3",
                "RightInHandIndex",
                "RightHandIndex1",
                "RightHandIndex2",
                "RightHandIndex3",
                "RightInHandRing",
                "RightHandRing1",
                "RightInHandPinky",
                "RightHandPinky1",
            ],
            "perception_neuron",
            11,
        ),
        (
            [
                "RightHand",
                "RightThumbProximal",
                "RightThumbMedial",
                "RightThumbDistal",
                "RightIndexProximal",
                "RightIndexMedial",
                "RightIndexDistal",
                "RightLittleProximal",
            ],
            "rokoko",
            8,
        ),
        (["RightHand", "RightFinger1Metacarpal", "RightFinger2Proximal", "RightFinger5Proximal"], "rokoko", 4),
        (["hand_R", "thumb_metacarpal_R", "index_proximal_R", "index_intermediate_R", "pinky_proximal_R"], "manus", 5),
        (["RightHand", "RightFirstMC", "RightFirstPP", "RightSecondPP", "RightSecondMP", "RightFifthPP"], "xsens", 6),
        (["hand_r", "thumb_01_r", "index_01_r", "ring_metacarpal_r", "pinky_01_r"], "unreal", 5),
        (
            [
                "J_Bip_R_Hand",
                "RightHand",
                "RightThumbProximal",
                "RightThumbIntermediate",
                "RightThumbDistal",
                "RightIndexProximal",
                "RightIndexIntermediate",
                "RightLittleProximal",
            ],
            "unity_humanoid",
            7,
        ),
        (["wrist.L", "finger2-1.L", "finger5-1.L", "metacarpal3.L"], "makehuman", 4),
    ],
)
def test_vendor_maps_detected(joints, expected, count):
    m = solver.match_hand(joints)
    assert m.name_map == expected and len(m.joints) == count
    assert m.side == ("left" if joints[0].endswith(".L") else "right")


@pytest.mark.skipif(not BVH_DIR.is_dir(), reason=f"shared BVH files not found at {BVH_DIR}")
@pytest.mark.parametrize("name", ["makehuman_tpose", "makehuman_walk1"])
def test_shared_makehuman_right_hand(name):
    res = solver.hand_angles_from_bvh(BVH_DIR / f"{name}.bvh")
    assert (res.name_map, res.side) == ("makehuman", "right")
    assert {"palm", "thumb_distal", "index_proximal", "little_distal"} <= set(res.mapping)
    assert np.all(np.isfinite(res.theta)) and np.all(np.isfinite(res.root))
    assert 0.15 < res.hand_length < 0.30 and res.knuckle_fit_mm < 10
    left = solver.hand_angles_from_bvh(BVH_DIR / f"{name}.bvh", side="left")
    assert left.side == "left" and left.mapping["palm"] in ("wrist.L", "Hand_L")
    # the two hands of one skeleton sit apart, each at its own wrist joint
    assert np.linalg.norm(left.root[0, :3, 3] - res.root[0, :3, 3]) > 0.2
