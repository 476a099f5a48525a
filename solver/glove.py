"""Hands from gloves and solved skeletons (BVH), mapped onto an iCap HandModel by joint rotations.

No markers and no IK: every BVH joint that a name map (:mod:`solver.glove_maps`) ties to an iCap bone
gives that bone's rotation relative to its parent bone, measured from a rest pose, and that rotation is
decomposed onto the bone's hinge axes.  The input is a BVH file, its Capture, or a :class:`SkeletonMotion`
(world rotations and positions of named joints: what an armature imported from FBX gives).

Frames (all rotations (3, 3), time on axis 0):

* ``W_j(t)``: world rotation of BVH joint j (z-up world, as :func:`solver.io.bvh.read_bvh` turns the
  file's axes), the product of the local rotation channels from the root.
* ``D_j(t) = W_j(t) W_j(rest)ᵀ``: how joint j has turned since the rest pose, in world axes.  The rest is
  the file's own rest (every rotation channel 0: the offsets), or a chosen frame (``rest="first"`` or a
  frame index): whatever pose the rest is (T-pose with straight fingers, relaxed hand), it is θ = 0,
  unless ``rest="measured"``, which reads the rest posture itself from the file's bone directions.
* ``A``: the iCap root frame at rest in the world (columns: x distal, y radial, z dorsal), fitted with
  the hand's size to the rest positions of the wrist and the finger knuckles (orthogonal Procrustes).
  For a left hand ``A`` is a mirror (det -1): the right-hand model, mapped through it, is the left hand;
  the result then carries the mirrored model (:func:`mirror_hand`) and the proper root ``A · M``.
* For iCap bone b with BVH joint j, whose nearest mapped ancestor bone has BVH joint k (the palm's is
  the forearm, the BVH parent of the wrist joint): ``Q = D_kᵀ D_j`` (world axes at rest), and in the
  rest frame ``G_b`` of b's first hinge (root coordinates, from the model at θ = 0) turned by ``S_b``, the
  smallest rotation that takes the model's bone direction onto the file's (``align_bones``):
  ``M = (A S_b G_b)ᵀ Q (A S_b G_b)``; with ``rest="measured"`` the left factor is the parent's turn,
  ``(A S_p G_b)ᵀ Q (A S_b G_b)``, so the turn between a rest bone and its parent is read as angles.
* ``M = R(a₁, θ₁) R(a₂, θ₂)`` is solved in closed form for the bone's one or two hinge axes (exactly
  when the file's joint stays on them): θ₁ turns a₂ about a₁ onto M a₂, θ₂ is the least-squares hinge
  angle of ``R(a₁, θ₁)ᵀ M`` about a₂, ``atan2(a·v, tr M' - aᵀM'a)`` with v the axial vector of M' - M'ᵀ.
  What is left (twist, a DOF the hand lacks) is reported per bone as ``residual_deg``.

``root`` is ``T_world_root``: the forearm's rotation since rest times ``A`` (times the wrist's twist,
for which the hand has no joint), at the BVH wrist joint, so
``forward_kinematics(result.model, result.theta, result.root)`` puts the hand where the file has it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .capture import Capture
from .errors import IcapError
from .glove_maps import NAME_MAPS
from .hand import HAND_LENGTH, default_hand
from .io.bvh import bvh_local_rotations, read_bvh
from .kinematics import HandModel, Sphere, forward_kinematics
from .spatial import rotation_about_axis

__all__ = [
    "HandAngles",
    "HandMatch",
    "SkeletonMotion",
    "decompose_on_hinges",
    "hand_angles_from_bvh",
    "match_hand",
    "mirror_hand",
    "split_joint_name",
]

_SIDE_WORDS = {"right": "right", "left": "left", "r": "right", "l": "left"}
_SIDE_RE = tuple(
    re.compile(rx, re.IGNORECASE)
    for rx in (
        r"^(right|left)[\s._\-]*(.+)$",
        r"^([rl])[\s._\-]+(.+)$",
        r"^(.+?)[\s._\-]+([rl])$",
        r"^(.+?)[\s._\-]*(right|left)$",
    )
)
RESIDUAL_WARN_DEG = 10.0
MIRROR_Y = np.diag([1.0, -1.0, 1.0])


def mirror_hand(model):
    """The mirror image of a HandModel across its root's x-z plane (a right hand -> the left hand).

    Every offset is conjugated by M = diag(1, -1, 1) (rotations stay proper), every hinge axis a becomes
    det(M) M a = -M a (an axis is a pseudovector), proxy centres M c; names and limits are kept, so the
    same θ is the mirrored pose (positive flexion still curls to the palm, abduction still goes to the
    thumb).  FK: ``T_root_link' = M T_root_link M``.  Its root frame is x distal, z dorsal, y = z × x
    (towards the little finger on a left hand)."""
    M4 = np.diag([1.0, -1.0, 1.0, 1.0])
    offsets = np.array([M4 @ np.asarray(T, float) @ M4 for T in model.offsets])
    axes = -(np.asarray(model.axes, float) @ MIRROR_Y.T)
    proxies = [Sphere(p.link, tuple(MIRROR_Y @ np.asarray(p.center, float)), p.radius) for p in model.proxies]
    return HandModel(model.names, model.parents, offsets, axes, proxies=proxies, limits=model.limits)


def split_joint_name(name):
    """(side or None, base name) of a joint name: namespace (``mixamorig3:``) and side token removed, the
    rest lower-cased, non-alphanumerics dropped except leading underscores (see :mod:`solver.glove_maps`)."""
    s = re.split(r"[:|]", name)[-1]
    s = re.sub(r"^mixamorig\d*_", "", s, flags=re.IGNORECASE)
    side = None
    for k, rx in enumerate(_SIDE_RE):
        m = rx.match(s)
        if m:
            word, s = (m.group(1), m.group(2)) if k < 2 else (m.group(2), m.group(1))
            side = _SIDE_WORDS[word.lower()]
            break
    lead = len(s) - len(s.lstrip("_"))
    return side, "_" * lead + re.sub(r"[^a-z0-9]", "", s.lower())


@dataclass
class HandMatch:
    """Which BVH joint turns each iCap bone: ``joints`` {bone: joint index}; ``name_map`` the map's name,
    ``side`` "right" or "left", ``issues`` what was guessed."""

    name_map: str
    side: str
    joints: dict
    issues: list = field(default_factory=list)


def _pool(names, side):
    """{base name: joint index} of the joints on ``side`` (None: joints without a side token)."""
    pool = {}
    for j, n in enumerate(names):
        s, base = split_joint_name(n)
        if s == side:
            pool.setdefault(base, j)
    return pool


def _apply(bone_map, pool):
    out = {}
    for bone, alts in bone_map.items():
        hit = next((pool[a] for a in alts if a in pool), None)
        if hit is not None:
            out[bone] = hit
    return out


def match_hand(names, name_map="auto", side="auto", source="BVH"):
    """Find the hand in a skeleton's joint ``names``: -> :class:`HandMatch`.

    ``name_map``: "auto" (the map of :data:`solver.glove_maps.NAME_MAPS` that names most bones, on the
    side that names most; ties go to the right hand and to the earlier map), a map's name, or a dict
    {iCap bone: joint name or list of names} (exact joint names).  ``side``: "auto", "right" or "left";
    joints without a side token count for the side asked for (right when "auto", listed in issues).
    IcapError naming ``source`` and the joints looked for when no map finds a palm and two knuckles."""
    names = list(names)
    if side not in ("auto", "right", "left"):
        raise IcapError(f"{source}: side must be 'auto', 'right' or 'left', got {side!r}")
    if isinstance(name_map, dict):
        return _custom_match(names, name_map, "left" if side == "left" else "right", source)
    maps = NAME_MAPS if name_map == "auto" else {name_map: NAME_MAPS.get(name_map)}
    if None in maps.values():
        raise IcapError(f"{source}: unknown name map {name_map!r}; known: {', '.join(NAME_MAPS)}")
    sides = ("right", "left") if side == "auto" else (side,)
    best = None
    for pool_side in sides + (None,):
        pool = _pool(names, pool_side)
        for mname, bone_map in maps.items():
            got = _apply(bone_map, pool)
            if best is None or len(got) > len(best[2]):
                best = (mname, pool_side, got)
    mname, pool_side, joints = best
    issues = []
    if pool_side is None:
        pool_side = "left" if side == "left" else "right"
        if side == "auto":
            issues.append(
                f"{source}: the hand's joint names carry no side; read as a right hand (give side='left' to mirror)"
            )
    elif side == "auto" and _apply(maps[mname], _pool(names, "left" if pool_side == "right" else "right")):
        other = "left" if pool_side == "right" else "right"
        issues.append(f"{source}: the file has both hands; mapped the {pool_side} one (side='{other}' for the other)")
    return _checked(HandMatch(mname, pool_side, joints, issues), source, names, maps)


def _custom_match(names, name_map, side, source):
    """HandMatch of a dict map {iCap bone: exact joint name or list of names}."""
    exact = {n: j for j, n in enumerate(names)}
    joints, missing = {}, []
    for bone, v in name_map.items():
        hit = next((exact[n] for n in ([v] if isinstance(v, str) else v) if n in exact), None)
        if hit is None:
            missing.append(f"{bone}: {v!r}")
        else:
            joints[bone] = hit
    if "palm" not in joints:
        raise IcapError(
            f"{source}: the name map's wrist joint (its 'palm' entry, {name_map.get('palm')!r}) is not in the file"
        )
    issues = [f"{source}: name map joints not in the file: {', '.join(missing)}"] if missing else []
    return _checked(HandMatch("custom", side, joints, issues), source, names)


def _checked(match, source, names, maps=None):
    knuckles = [b for b in match.joints if b.endswith("_proximal") and not b.startswith("thumb")]
    if "palm" in match.joints and len(knuckles) >= 2:
        return match
    maps = maps or NAME_MAPS
    side = "Right" if match.side == "right" else "Left"
    looked = "; ".join(
        f"{m}: {m_['palm'][0]}, {m_['index_proximal'][0]}, {m_['little_proximal'][0]}" for m, m_ in maps.items()
    )
    shown = ", ".join(names[:12]) + (" ..." if len(names) > 12 else "")
    raise IcapError(
        f"{source}: no hand found: needs a wrist joint and two finger knuckle joints. Looked for "
        f"(side token such as '{side}' or '_{side[0]}' removed, any case and punctuation) {looked}. "
        f"The file's joints: {shown}. Give name_map={{'palm': ..., 'index_proximal': ...}} "
        f"to name them."
    )


@dataclass
class HandAngles:
    """Joint angles of an iCap hand read from a BVH skeleton.

    theta (T, n) rad for ``model`` (clamped to its limits); root (T, 4, 4) ``T_world_root`` (z-up world,
    metres, a proper rigid transform); times (T,) s; rate Hz; model the HandModel: the given (right) one
    or the default hand sized to the file's, mirrored by :func:`mirror_hand` for a left hand (whose
    root frame is then x distal, z dorsal, y towards the little finger); hand_length (m) of the default
    hand used (None for a given model); side "right"/"left"; name_map the
    map used; mapping {iCap bone: BVH joint name}; unmapped iCap joint names held at 0;
    residual_deg {bone: largest rotation (deg) off the bone's hinge axes, dropped}; knuckle_fit_mm the rms
    distance (mm) of the file's rest knuckles from the model's, placed and sized to fit them; issues."""

    theta: np.ndarray
    root: np.ndarray
    times: np.ndarray
    rate: float
    model: object
    hand_length: float | None
    side: str
    name_map: str
    mapping: dict
    unmapped: list
    residual_deg: dict
    knuckle_fit_mm: float
    issues: list
    source: str = ""


@dataclass
class _Bone:
    """An iCap bone: its hinge joints (a chain), parent bone, rest frame G (3, 3) of its first joint and
    origin (3,) in root coordinates, hinge axes (k, 3) in G's coordinates, rest direction (3,) of the bone."""

    name: str
    joints: list
    parent: str | None
    G: np.ndarray
    origin: np.ndarray
    axes: np.ndarray
    direction: np.ndarray


def _bones(model):
    """{bone: _Bone} of a HandModel whose joints are named "<bone>.<dof>", each bone a chain of hinges."""
    F = forward_kinematics(model, np.zeros(model.n))
    order = []
    for n in model.names:
        b = n.split(".")[0]
        if b not in order:
            order.append(b)
    bones = {}
    for b in order:
        js = [i for i, n in enumerate(model.names) if n.split(".")[0] == b]
        if any(model.parents[js[k + 1]] != js[k] for k in range(len(js) - 1)) or len(js) > 2:
            raise IcapError(f"hand model: bone {b!r} is not a chain of one or two hinges ({len(js)} joints)")
        R1 = np.eye(3) if len(js) == 1 else model.offsets[js[1]][:3, :3]
        axes = np.array([model.axes[js[0]]] + ([R1 @ model.axes[js[1]]] if len(js) > 1 else []), float)
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        p = model.parents[js[0]]
        bones[b] = _Bone(
            b,
            js,
            None if p < 0 else model.names[p].split(".")[0],
            F[js[0], :3, :3],
            F[js[0], :3, 3],
            axes,
            F[js[0], :3, 0],
        )
    for b in bones.values():
        kids = [c for c in bones.values() if c.parent == b.name]
        if len(kids) == 1 and np.linalg.norm(kids[0].origin - b.origin) > 1e-9:
            d = kids[0].origin - b.origin
            b.direction = d / np.linalg.norm(d)
    return bones


@dataclass
class SkeletonMotion:
    """A skeleton's motion in the z-up world, metres: what :func:`hand_angles_from_bvh` needs of a BVH file,
    and what another source (an armature imported from FBX, its pose bones' world matrices) can fill in.

    names (J,), parents (J,) (-1 for a root; parents[j] < j not required); rotations (T, J, 3, 3) world
    rotation W_j(t) of each joint's frame (any frame convention: only W_j(t) W_j(rest)ᵀ is used);
    positions (T, J, 3) joint origins; rest_rotations (J, 3, 3), rest_positions (J, 3): the rest pose
    (BVH: every rotation channel 0); times (T,) s; tips {j: (T, 3)} and rest_tips {j: (3,)}: the far end
    of a leaf joint's bone (BVH end sites), over time and at rest; source names it in messages."""

    names: tuple
    parents: np.ndarray
    rotations: np.ndarray
    positions: np.ndarray
    rest_rotations: np.ndarray
    rest_positions: np.ndarray
    times: np.ndarray
    tips: dict = field(default_factory=dict)
    rest_tips: dict = field(default_factory=dict)
    source: str = ""
    issues: list = field(default_factory=list)

    @classmethod
    def from_capture(cls, cap):
        """From a Capture of :func:`solver.io.bvh.read_bvh`: world rotations conv · W_file · convᵀ (conv: the
        file's up axis to z-up, as the reader turned the joint positions), rest = the file's offsets."""
        skel = cap.skeleton
        R = bvh_local_rotations(skel, cap.channels)
        W = np.empty_like(R)
        for j, p in enumerate(skel.parents):
            W[:, j] = R[:, j] if p < 0 else W[:, p] @ R[:, j]
        up = str(cap.meta.get("up", "y")).lower()
        conv = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]) if up == "y" else np.eye(3)
        J = len(skel.names)
        p = np.zeros((J, 3))
        for j, par in enumerate(skel.parents):
            p[j] = skel.offsets[j] + (p[par] if par >= 0 else 0)
        ends = sorted(skel.end_sites)
        return cls(
            names=tuple(skel.names),
            parents=np.asarray(skel.parents),
            rotations=conv @ W @ conv.T,
            positions=cap.markers[:, :J],
            rest_rotations=np.tile(np.eye(3), (J, 1, 1)),
            rest_positions=p @ conv.T,
            times=cap.times,
            tips={j: cap.markers[:, J + k] for k, j in enumerate(ends)},
            rest_tips={j: conv @ (p[j] + skel.end_sites[j]) for j in ends},
            source=cap.source or "BVH capture",
            issues=list(cap.issues),
        )


def _load(source, scale, up):
    """A SkeletonMotion from a BVH path, a Capture that read_bvh made, or a SkeletonMotion."""
    if isinstance(source, SkeletonMotion):
        return source
    if isinstance(source, (str, Path)):
        return SkeletonMotion.from_capture(read_bvh(source, scale=scale, up=up))
    if isinstance(source, Capture) and source.skeleton is not None and source.channels is not None:
        if scale is not None or up is not None:
            raise IcapError(f"{source.source}: scale and up apply when reading a file; this capture is read")
        return SkeletonMotion.from_capture(source)
    raise IcapError(
        f"hand_angles_from_bvh: expected a BVH path, a Capture read from a BVH file or a "
        f"SkeletonMotion, got {type(source).__name__}"
    )


def _rest(sk, rest):
    """(W_rest (J, 3, 3), rest positions (J, 3), rest tips {j: (3,)}) of the pose that is θ = 0."""
    if rest in ("file", "tpose", "measured"):
        return sk.rest_rotations, sk.rest_positions, sk.rest_tips
    k = 0 if rest == "first" else rest
    if isinstance(k, (bool, np.bool_)) or not isinstance(k, (int, np.integer)):
        raise IcapError(
            f"{sk.source}: rest must be 'file', 'tpose', 'measured', 'first' or a frame index, got {rest!r}"
        )
    T = len(sk.times)
    if not -T <= k < T:
        raise IcapError(f"{sk.source}: rest frame {k} is outside the file's {T} frames")
    return sk.rotations[k], sk.positions[k], {j: t[k] for j, t in sk.tips.items()}


def _hand_frame(bones, match, rest_pos, mirror):
    """(A (3, 3), size ratio s, rms fit (m)): wrist and knuckle rest positions ≈ wrist + s A p_model."""
    knuckles = [b for b in match.joints if b.endswith("_proximal") and not b.startswith("thumb") and b in bones]
    P = np.array([bones[b].origin - bones["palm"].origin for b in knuckles])
    Qp = np.array([rest_pos[match.joints[b]] for b in knuckles]) - rest_pos[match.joints["palm"]]
    U, S, Vt = np.linalg.svd(P.T @ Qp)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) * (-1.0 if mirror else 1.0)
    D = np.diag([1.0, 1.0, d])
    A = Vt.T @ D @ U.T
    s = float(np.trace(np.diag(S) @ D) / np.sum(P * P))
    rms = float(np.sqrt(np.mean(np.sum((s * P @ A.T - Qp) ** 2, axis=1))))
    return A, s, rms


def _min_rotation(u, v):
    """The smallest rotation taking unit u to unit v."""
    axis = np.cross(u, v)
    sn, c = np.linalg.norm(axis), float(np.dot(u, v))
    if sn < 1e-12:
        return (
            np.eye(3)
            if c > 0
            else rotation_about_axis(np.cross(u, [1.0, 0, 0]) if abs(u[0]) < 0.9 else np.cross(u, [0, 1.0, 0]), np.pi)
        )
    return rotation_about_axis(axis / sn, np.arctan2(sn, c))


def _bvh_direction(sk, match, bones, b, rest_pos, rest_tips):
    """Unit rest direction (world) of the file's bone b: towards the joint of b's child bone, else its
    first child joint, else its tip (end site); None when the joint has none of these."""
    j = match.joints[b]
    kids = [c for c in bones.values() if c.parent == b and c.name in match.joints]
    nxt = None
    if len(kids) == 1:
        nxt = rest_pos[match.joints[kids[0].name]]
    elif np.any(sk.parents == j):
        nxt = rest_pos[int(np.flatnonzero(sk.parents == j)[0])]
    elif j in rest_tips:
        nxt = rest_tips[j]
    if nxt is None or np.linalg.norm(nxt - rest_pos[j]) < 1e-9:
        return None
    return (nxt - rest_pos[j]) / np.linalg.norm(nxt - rest_pos[j])


def _hinge_angle(M, a):
    """(T,) least-squares angle about unit a of rotations M (T, 3, 3): atan2(a·v, tr M - aᵀMa)."""
    v = np.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]], axis=-1)
    return np.arctan2(v @ a, np.trace(M, axis1=1, axis2=2) - np.einsum("i,tij,j->t", a, M, a))


def decompose_on_hinges(M, axes):
    """(angles (T, k), residual (T,) rad) of rotations M (T, 3, 3) ≈ R(a₁, θ₁) R(a₂, θ₂) about k = 1 or 2
    hinge axes (k, 3) of M's own frame, closed form; the residual is the rotation left off the hinges."""
    if len(axes) == 1:
        th = _hinge_angle(M, axes[0])[:, None]
        fit = rotation_about_axis(axes[0], th[:, 0])
    else:
        b1, b2 = axes
        u = b2 - (b1 @ b2) * b1
        Mb2 = M @ b2
        w = Mb2 - (Mb2 @ b1)[:, None] * b1
        t1 = np.arctan2(np.cross(u, w) @ b1, w @ u)
        R1 = rotation_about_axis(b1, t1)
        t2 = _hinge_angle(np.swapaxes(R1, 1, 2) @ M, b2)
        th = np.stack([t1, t2], axis=1)
        fit = R1 @ rotation_about_axis(b2, t2)
    E = np.swapaxes(fit, 1, 2) @ M
    return th, np.arccos(np.clip((np.trace(E, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))


def _bone_rotations(W, W_rest, A, bones, match, forearm, turns, measured):
    """{bone: M (T, 3, 3)}: each mapped bone's rotation since rest relative to its nearest mapped ancestor
    bone p (the palm's: the forearm joint), ``M = (A S_p G)ᵀ Q (A S_b G)`` with G the bone's rest hinge
    frame and S the turn of a bone's frame onto the file's bone (``turns``); S_p = S_b unless ``measured``,
    so that the file's rest posture (the turn between parent and child) is read as angles."""
    D = {j: W[:, j] @ W_rest[j].T for j in set(match.joints.values()) | ({forearm} - {None})}
    out = {}
    for b, j in match.joints.items():
        if b not in bones:
            continue
        anc = bones[b].parent
        while anc is not None and anc not in match.joints:
            anc = bones[anc].parent
        k = match.joints[anc] if anc is not None else forearm
        if k is None:
            continue
        Q = np.swapaxes(D[k], 1, 2) @ D[j]
        right = A @ turns[b] @ bones[b].G
        left = A @ turns[anc] @ bones[b].G if measured and anc is not None else right
        out[b] = left.T @ Q @ right
    return out


def _wrist_twist(M, axes):
    """(twist τ (T,), M without it (T, 3, 3)): M = R(c, τ) M' with c = a₁ × a₂ (the forearm's long axis
    for the default hand's flexion y and deviation z), M' = R(a₁, θ₁) R(a₂, θ₂) exactly (Tait-Bryan c-a₁-a₂).
    The hand model has no pronation joint: root carries τ.  Axes not orthogonal: τ = 0."""
    if len(axes) != 2 or abs(axes[0] @ axes[1]) > 1e-6:
        return np.zeros(len(M)), M
    B = np.column_stack([np.cross(axes[0], axes[1]), axes[0], axes[1]])
    Mb = B.T @ M @ B
    tau = np.arctan2(-Mb[:, 1, 2], Mb[:, 2, 2])
    R = rotation_about_axis(B[:, 0], tau)
    return tau, np.swapaxes(R, 1, 2) @ M


def _clamp(theta, model, source, issues):
    lo, hi = model.limits[:, 0], model.limits[:, 1]
    theta = np.where((theta < lo) & (theta > lo - 1e-9), lo, np.where((theta > hi) & (theta < hi + 1e-9), hi, theta))
    for i in np.flatnonzero(np.any((theta < lo - 1e-3) | (theta > hi + 1e-3), axis=0)):
        over = np.maximum(theta[:, i] - hi[i], lo[i] - theta[:, i])
        issues.append(
            f"{source}: {model.names[i]} is outside its limits [{np.degrees(lo[i]):.0f}°, "
            f"{np.degrees(hi[i]):.0f}°] in {int(np.sum(over > 1e-3))} of {len(theta)} frames (by up to "
            f"{np.degrees(over.max()):.1f}°); clamped"
        )
    return np.clip(theta, lo, hi)


def hand_angles_from_bvh(
    source, model=None, *, name_map="auto", side="auto", rest="file", scale=None, up=None, align_bones=True
) -> HandAngles:
    """Joint angles of an iCap hand from a BVH hand or skeleton (a glove, a solved mocap body).

    source: a BVH path, a Capture from :func:`solver.io.bvh.read_bvh` (``scale``/``up`` then come from that
    read), or a :class:`SkeletonMotion` (e.g. an FBX armature's pose).  model: the (right) HandModel to
    drive; None: :func:`solver.default_hand` sized to the file's hand (wrist-to-knuckle distances); a left
    hand drives its mirror (:func:`mirror_hand`).  name_map, side: see :func:`match_hand`.
    rest: which pose is θ = 0: "file" (or "tpose"; the default) the file's rest pose, every rotation channel
    0 (for files whose rest is a hand with straight fingers, as most exports are); "first" or a frame
    index: that frame (a calibration pose held at the start of a take); "measured": the file's rest pose
    is read from its bone directions as the model's angles that point each finger bone where the file's
    points (a file whose rest is a relaxed hand then reads relaxed; twist about a bone is not seen).
    scale (metres per file unit), up ("y"/"z"): as :func:`read_bvh`, inferred when None.
    align_bones: turn each finger bone's hinge frame so that its x axis follows the file's bone at rest.
    -> :class:`HandAngles`; the frames and the decomposition are in the module docstring.
    IcapError naming the file when no hand is found or an option is wrong."""
    sk = _load(source, scale, up)
    src, issues = sk.source, list(sk.issues)
    match = match_hand(sk.names, name_map, side, src)
    issues += match.issues
    bones = _bones(default_hand() if model is None else model)
    if "palm" not in bones:
        raise IcapError(f"{src}: the hand model has no 'palm' bone to carry the wrist")
    W_rest, rest_pos, rest_tips = _rest(sk, rest)
    A, s, rms = _hand_frame(bones, match, rest_pos, match.side == "left")
    hand_length = HAND_LENGTH * s if model is None else None
    if model is None:
        model = default_hand(hand_length)
        bones = _bones(model)
    elif abs(s - 1.0) > 0.15:
        issues.append(f"{src}: the file's hand is {s:.2f} times the size of the given model")
    if rms > 0.1 * s * HAND_LENGTH:
        issues.append(
            f"{src}: the file's knuckles lie {rms * 1000:.0f} mm (rms) from the model's, placed and "
            f"sized to fit them: the wrist or knuckle joints may be mapped wrongly"
        )
    turns = _bone_turns(sk, match, bones, A, rest_pos, rest_tips, align_bones or rest == "measured")
    palm_j = match.joints["palm"]
    forearm = int(sk.parents[palm_j]) if sk.parents[palm_j] >= 0 else None
    Ms = _bone_rotations(sk.rotations, W_rest, A, bones, match, forearm, turns, rest == "measured")
    theta, twist, residual = _angles(Ms, bones, model.n, sk, match, issues)
    if forearm is None:
        issues.append(
            f"{src}: the wrist joint {sk.names[palm_j]!r} has no parent (no forearm): the "
            f"wrist angles are held at 0 and the hand's motion is in root"
        )
    theta = _clamp(theta, model, src, issues)
    c = bones["palm"].G @ np.cross(*bones["palm"].axes) if len(bones["palm"].axes) == 2 else np.array([1.0, 0, 0])
    root = _root(
        sk.rotations,
        W_rest,
        A,
        palm_j if forearm is None else forearm,
        rotation_about_axis(c, twist),
        sk.positions[:, palm_j],
    )
    if match.side == "left":  # a proper left hand: the mirrored model, root A · M
        model = mirror_hand(model)
        root[:, :3, :3] = root[:, :3, :3] @ MIRROR_Y
    dt = np.diff(sk.times)
    return HandAngles(
        theta=theta,
        root=root,
        times=sk.times,
        rate=float(1.0 / np.median(dt)) if len(dt) else 0.0,
        model=model,
        hand_length=hand_length,
        side=match.side,
        name_map=match.name_map,
        mapping={b: sk.names[j] for b, j in match.joints.items()},
        unmapped=[model.names[i] for b in bones if b not in Ms for i in bones[b].joints],
        residual_deg=residual,
        knuckle_fit_mm=rms * 1000.0,
        issues=issues,
        source=src,
    )


def _angles(Ms, bones, n, sk, match, issues):
    """(theta (T, n), wrist twist (T,), {bone: max residual deg}) from the bones' rotations ``Ms``."""
    T = len(sk.times)
    theta, twist, residual = np.zeros((T, n)), np.zeros(T), {}
    if "palm" in Ms:
        twist, palm = _wrist_twist(Ms["palm"], bones["palm"].axes)
        Ms = {**Ms, "palm": palm}
    for b, M in Ms.items():
        th, res = decompose_on_hinges(M, bones[b].axes)
        theta[:, bones[b].joints] = th
        residual[b] = float(np.degrees(res.max()))
        if residual[b] > RESIDUAL_WARN_DEG:
            issues.append(
                f"{sk.source}: {sk.names[match.joints[b]]} turns {b} up to {residual[b]:.0f}° off its "
                f"hinge axes (twist, or a motion the hand model lacks); that part is dropped"
            )
    return theta, twist, residual


def _root(W, W_rest, A, j, R_twist, wrist):
    """(T, 4, 4) T_world_root: joint j's (the forearm's) rotation since rest · A · the wrist twist, at the wrist."""
    root = np.tile(np.eye(4), (len(W), 1, 1))
    root[:, :3, :3] = W[:, j] @ W_rest[j].T @ A @ R_twist
    root[:, :3, 3] = wrist
    return root


def _bone_turns(sk, match, bones, A, rest_pos, rest_tips, align):
    """{bone: S (3, 3)}: the smallest rotation (root coordinates) taking the model's bone direction at
    θ = 0 onto the file's bone at rest (identity for the palm, unmapped bones, or when not ``align``)."""
    turns = {}
    for b, bone in bones.items():
        turns[b] = np.eye(3)
        if not align or b == "palm" or b not in match.joints:
            continue
        d = _bvh_direction(sk, match, bones, b, rest_pos, rest_tips)
        if d is not None:
            turns[b] = _min_rotation(bone.direction, A.T @ d)
    return turns
