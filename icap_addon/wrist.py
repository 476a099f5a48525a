"""Where a hand's root (its wrist) comes from: the character's own animation of its arm, or the capture.

A bound rig (``icap.bind_armature``) plays a take with one of two wrists, stored on the armature as
``obj["icap_wrist"]`` by Import (and by Interaction from Animation, always ``'RIG'``):

* ``'RIG'`` (the default for bound rigs): the fingers from the capture, the wrist from the rig -- the
  evaluated pose of the bound root bone (the palm) at each frame, with its parents, constraints,
  drivers and the rig's NLA (its own animation), iCap's own action left out.  The solver's root is

      root_lab(t) = M_palm(t) · T_FIXᵀ · F₀⁻¹                                   (armature space)

  with M_palm (4, 4) the root bone's evaluated pose matrix and F₀ the model's palm link frame at θ = 0
  (:func:`convert.bone_groups`' first hinge), the wrist hinges held at θr = 0 and made rigid (C =
  :data:`RIGID_COMPLIANCE`), so that FK(root, θ) puts the palm link exactly where the viewport shows
  the bone; iCap then keys neither the root bone nor the object, and contact is resolved where the
  hand is.  A rig with no animation: its current pose is the wrist (held over the take).
* ``'CAPTURE'``: the captured wrist path relative to the lab (the prop).  On a root bone with a parent
  (:func:`convert.root_on_object`) it is keyed on the armature object,

      matrix_basis(t) = placement · root(t) · Q(t)⁻¹,    Q(t) = M_palm(t) · B(t)⁻¹ · M_rest⁻¹,

  Q (4, 4) the motion the rig's own animation gives the root bone through its parents (B its
  matrix_basis, M_rest its rest matrix; identity when the arm does not move), so the palm is on the
  captured path wherever the arm goes.

The take keeps the captured wrist either way, so Resimulate's Wrist option can switch.  Before the
captured wrist is first keyed on the object, the object's placement and the root bone's pose (and
rotation mode) are remembered; they are put back while the rig's own animation is sampled
(:func:`own_animation`) and for good when an action of the rig's wrist is written (:func:`settle`).
The add-on's own hand (no binding) always plays the captured wrist.
"""

from __future__ import annotations

import contextlib

import numpy as np

from . import convert, ownership, timing
from ._solver import solver

WRIST_PROP = "icap_wrist"
POSE_PROP = "icap_wrist_pose"  # {"bone", "basis", "rotation_mode"}: the root bone before iCap keyed it
MODES = ("RIG", "CAPTURE")
RIGID_COMPLIANCE = 1e-9  # rad/(N·m): a wrist driven by the rig; the solver needs C > 0


def is_bound(model) -> bool:
    return getattr(model, "binding", None) is not None


def mode(obj, model) -> str:
    """'RIG' or 'CAPTURE': the wrist the hand ``obj`` plays its take with, as Import stored it (always
    'CAPTURE' unbound, and on a take imported before the option existed: its keys carry the wrist)."""
    return str(obj.get(WRIST_PROP, "CAPTURE")) if is_bound(model) else "CAPTURE"


def root_bone(model, bones):
    """(pose bone name, joint indices) of the model's root bone (the palm)."""
    groups = convert.bone_groups(model)
    parents = convert.bone_parents(model, groups)
    bone, js = next((b, js) for b, js in groups if parents[b] is None)
    return bones[bone] if bones else bone, js


def set_mode(obj, model, bones, wrist=None) -> str:
    """Store the wrist ``wrist`` ('RIG', 'CAPTURE'; None: 'RIG' on a bound rig) on the hand and return
    it; IcapError naming the option when it is neither or 'RIG' on the add-on's own hand.  Before the
    captured wrist is first keyed on the object, the object's placement and the root bone's pose are
    remembered (:func:`settle` puts them back when the rig's wrist takes over again)."""
    wrist = (wrist or ("RIG" if is_bound(model) else "CAPTURE")).upper()
    if wrist not in MODES:
        raise solver.IcapError(f"wrist {wrist!r}: must be one of {', '.join(MODES)}")
    if wrist == "RIG" and not is_bound(model):
        raise solver.IcapError(
            f"wrist 'RIG': {obj.name!r} is iCap's own hand, it has no arm to follow (bind a character rig)"
        )
    if not is_bound(model):
        return wrist
    if wrist == "CAPTURE" and POSE_PROP not in obj and convert.root_on_object(obj, model, bones):
        convert.placement(obj)  # stored
        pb = obj.pose.bones[root_bone(model, bones)[0]]
        basis = convert.array(pb.matrix_basis).ravel().tolist()
        obj[POSE_PROP] = {"bone": pb.name, "basis": basis, "rotation_mode": pb.rotation_mode}
    obj[WRIST_PROP] = wrist
    return wrist


def _put_back(obj):
    """The object's placement and the root bone's pose as they were before iCap keyed the captured wrist
    (nothing when it never did)."""
    if POSE_PROP not in obj:
        return
    pose = obj[POSE_PROP].to_dict()
    obj.matrix_basis = convert.matrix(convert.placement(obj))
    pb = obj.pose.bones.get(pose["bone"])
    if pb is not None:  # its rotation mode too: the captured keys are quaternions, the arm's may not be
        pb.rotation_mode = pose.get("rotation_mode", pb.rotation_mode)
        pb.matrix_basis = convert.matrix(np.array(pose["basis"], float).reshape(4, 4))


def settle(obj, mode):
    """After an action of the rig's wrist ('RIG') is assigned: the object and the root bone, which it
    does not key, put back where they were before iCap keyed the captured wrist (the rig's own animation
    drives them from there), and that memory dropped; nothing for 'CAPTURE'."""
    if mode != "RIG":
        return
    _put_back(obj)
    obj.pop(POSE_PROP, None)
    obj.pop(convert.PLACEMENT_PROP, None)


@contextlib.contextmanager
def own_animation(obj):
    """The rig's own animation playing for the block: an action of this hand's (iCap's) unassigned (and
    what its captured-wrist keys had moved put back, :func:`set_mode`), the NLA and any action of the
    animator's left as they are; the action put back afterwards."""
    ad = obj.animation_data
    action = ad.action if ad is not None else None
    if action is None or action.get(ownership.OWNER) != ownership.hand_id(obj):
        yield
        return
    slot = ad.action_slot
    ad.action = None
    _put_back(obj)
    try:
        yield
    finally:
        ad.action = action
        if slot is not None and ad.action_slot != slot:
            ad.action_slot = slot


def own_animation_end(obj) -> float | None:
    """The last frame of the rig's own animation (its NLA strips and an action not iCap's), None
    without any: Import keeps the scene's range over it."""
    ad = obj.animation_data
    if ad is None:
        return None
    ends = [s.frame_end for t in ad.nla_tracks for s in t.strips]
    if ad.action is not None and ad.action.get(ownership.OWNER) != ownership.hand_id(obj):
        ends.append(ad.action.frame_range[1])
    return max(ends) if ends else None


FAR = 0.05  # m (at the hand's scale): a captured wrist this far from the rig's own hand is said so


def captured_start_issues(scene, obj, model, bones, mode, tm, times, root_lab) -> list:
    """[issue] when a bound rig plays the captured wrist ('CAPTURE') and its path (root_lab (T, 4, 4),
    the capture's lab = armature space) starts more than :data:`FAR` from where the rig's own animation
    puts the hand at the take's first time (props near the character's hand are then out of its
    reach); [] otherwise."""
    if mode != "CAPTURE" or not is_bound(model):
        return []
    _, rig = rig_wrist(scene, obj, model, bones, tm, times[:1])
    gap = float(np.linalg.norm(rig[0, :3, 3] - root_lab[0, :3, 3]))
    if gap <= FAR * model.binding.scale:
        return []
    return [
        f"Wrist 'Captured Path': the captured wrist starts {gap:.3g} (armature units) from where the rig's "
        f"arm puts the hand of {obj.name!r}: the capture's lab is the armature's origin, so props must be placed "
        "there; Wrist 'Rig's Arm' keeps the hand where the rig has it"
    ]


def sample_bone(scene, obj, name, frames):
    """(W, M, B): the object's evaluated world matrix, the pose bone ``name``'s pose matrix (armature
    space) and its matrix_basis, each (K, 4, 4), at scene ``frames`` (K,) (fractional allowed), with the
    rig's own animation playing (:func:`own_animation`); the current frame is put back."""
    cur, sub = scene.frame_current, scene.frame_subframe
    W, M, B = [], [], []
    with own_animation(obj):
        try:
            for f in np.asarray(frames, float):
                scene.frame_set(int(np.floor(f)), subframe=float(f - np.floor(f)))
                pb = obj.pose.bones[name]
                W.append(convert.array(obj.matrix_world))
                M.append(convert.array(pb.matrix))
                B.append(convert.array(pb.matrix_basis))
        finally:
            scene.frame_set(cur, subframe=sub)
    return np.array(W), np.array(M), np.array(B)


def _take_frames(tm, times):
    ends = tm.frames(np.asarray(times)[[0, -1]])
    return np.arange(np.floor(ends[0]), np.ceil(ends[1]) + 1)


def rig_wrist(scene, obj, model, bones, tm, times):
    """The rig-driven root over a take: (T_world_arm (4, 4), or (T, 4, 4) when the object moves; Blender
    units) and root_lab (T, 4, 4) = M_palm · T_FIXᵀ · F₀⁻¹ (armature space) at the capture ``times``
    (T,), sampled at the scene frames around them and interpolated (poses by quaternion); the solver's
    root is then :func:`convert.solver_root` of the two, with the wrist hinges at 0."""
    name, js = root_bone(model, bones)
    frames = _take_frames(tm, times)
    W, M, _ = sample_bone(scene, obj, name, frames)
    F0 = solver.forward_kinematics(model, np.zeros(model.n))[js[0]]
    at = tm.times(frames)
    root_lab = timing.resample_poses(at, M @ convert.T_FIX.T @ np.linalg.inv(F0), times)
    arm = W[0] if np.allclose(W, W[0], atol=1e-9) else timing.resample(at, W, times)
    return arm, root_lab


def parent_motion(scene, obj, model, bones, frames):
    """Q (K, 4, 4) at scene ``frames``: the motion of the root bone's parents in the rig's own
    animation, M_palm · B⁻¹ · M_rest⁻¹ (armature space; identity for a rig at rest)."""
    name, _ = root_bone(model, bones)
    _, M, B = sample_bone(scene, obj, name, frames)
    rest = convert.array(obj.data.bones[name].matrix_local)
    return M @ np.linalg.inv(B) @ np.linalg.inv(rest)


def kinematic_wrist(model, bones, theta_r, compliance):
    """θr, C (T, n) with the root bone's hinges held at 0 and rigid: the rig drives the wrist."""
    _, js = root_bone(model, bones)
    theta_r, compliance = np.array(theta_r, float), np.array(compliance, float)
    theta_r[:, js] = 0.0
    compliance[:, js] = RIGID_COMPLIANCE
    return theta_r, compliance
