"""What iCap made, found by ownership, never by name: every action, empty and property the add-on
creates carries ``icap_owner`` (the owning hand's ``icap_id``) and ``icap_role``; timeline markers
(which take no ID properties) are listed on the hand.  :func:`clear` removes exactly what one hand
owns and restores what it changed on the user's objects (a Rigid Body's Animated flag, a prop's
previous action).  Renaming anything breaks nothing."""

from __future__ import annotations

import json
import uuid

import bpy

OWNER = "icap_owner"  # on an ID iCap made: the owning hand's id
ROLE = "icap_role"  # ... and what it is: "capture", "previous capture", "resimulated", "marker", ...
HAND_ID = "icap_id"  # on the hand: its id (kept through renames, saved with the file)
MARKERS = "icap_markers"  # on the hand: JSON [[name, frame], ...] of its timeline markers
PROP_STATE = "icap_restore"  # on a user's prop: JSON of what iCap changed on it, to put back
HAND_KEYS = (
    "icap_capture",
    "icap_import_issues",
    "icap_source_capture",
    "icap_source_hand",
    "icap_wrist",
    "icap_wrist_pose",
    "icap_events",
    "icap_failed_frames",
    "icap_capture_action",
    MARKERS,
    "icap_contact_force",
    "icap_contact_force_vector",
)
BONE_KEYS = ("icap_theta_r", "icap_compliance")


HAND_PARTS = ("proxy", "skin")  # roles of the objects that are part of the hand (Clear keeps them)


def hand_id(hand) -> str:
    """The hand's id, made on first use."""
    if HAND_ID not in hand:
        hand[HAND_ID] = uuid.uuid4().hex[:12]
    return str(hand[HAND_ID])


def own(idblock, hand, role):
    """Mark ``idblock`` (an action or object) as made by ``hand`` for ``role``; returns it."""
    idblock[OWNER] = hand_id(hand)
    idblock[ROLE] = role
    return idblock


def owned(hand, collection, role=None):
    """The IDs of ``collection`` (e.g. bpy.data.actions) that ``hand`` owns (for ``role``, if given)."""
    h = hand_id(hand)
    return [i for i in collection if i.get(OWNER) == h and (role is None or i.get(ROLE) == role)]


def capture_action(hand):
    """The hand's capture action (by ownership), or None."""
    found = owned(hand, bpy.data.actions, "capture")
    return found[-1] if found else None


def add_marker(scene, hand, name, frame):
    """A timeline marker recorded on the hand as its own."""
    scene.timeline_markers.new(name, frame=int(frame))
    mine = json.loads(hand.get(MARKERS, "[]"))
    mine.append([name, int(frame)])
    hand[MARKERS] = json.dumps(mine)


def remove_markers(scene, hand, prefix="", but=None):
    """Remove the hand's own timeline markers whose name starts with ``prefix`` (and not with ``but``)."""
    mine = json.loads(hand.get(MARKERS, "[]"))

    def hit(n):
        return n.startswith(prefix) and not (but and n.startswith(but))

    keep = [m for m in mine if not hit(m[0])]
    for n, f in (m for m in mine if hit(m[0])):  # one marker per one recorded (another hand's may match)
        found = next((m for m in scene.timeline_markers if m.name == n and m.frame == f), None)
        if found is not None:
            scene.timeline_markers.remove(found)
    hand[MARKERS] = json.dumps(keep)


def remember_prop(prop, hand, **state):
    """Record, once, what a user's prop was like before iCap changed it (e.g. its action, Animated)."""
    if PROP_STATE not in prop:
        prop[PROP_STATE] = json.dumps({"owner": hand_id(hand), **state})


def restore_prop(prop):
    """Put back what :func:`remember_prop` recorded and forget it."""
    state = json.loads(prop[PROP_STATE])
    if prop.rigid_body is not None and "kinematic" in state:
        prop.rigid_body.kinematic = state["kinematic"]
    if "action" in state:
        if prop.animation_data is None:
            prop.animation_data_create()
        prop.animation_data.action = bpy.data.actions.get(state["action"]) if state["action"] else None
    if "rotation_mode" in state:
        prop.rotation_mode = state["rotation_mode"]
    if "basis" in state:
        from mathutils import Matrix

        prop.matrix_basis = Matrix([state["basis"][4 * i : 4 * i + 4] for i in range(4)])
    del prop[PROP_STATE]


def props_changed_by(hand):
    """The user's objects whose state the hand changed (restored by :func:`clear`)."""
    h = hand_id(hand)
    return [o for o in bpy.data.objects if PROP_STATE in o and json.loads(o[PROP_STATE]).get("owner") == h]


def clear(scene, hand) -> dict:
    """Remove everything ``hand`` owns (actions, empties, markers, its baked properties) and restore
    the props it changed; nothing else is touched.  Returns counts for the report."""
    counts = {"props restored": 0}
    if hand.animation_data is not None and hand.animation_data.action is not None:
        if hand.animation_data.action.get(OWNER) == hand_id(hand):
            hand.animation_data.action = None
    for o in props_changed_by(hand):
        restore_prop(o)  # the hand too: the action it had before Import
        counts["props restored"] += o != hand
    remove_markers(scene, hand)
    objs = [o for o in owned(hand, bpy.data.objects) if o.get(ROLE) not in HAND_PARTS]  # the hand's own parts stay
    acts = owned(hand, bpy.data.actions)
    for o in objs:
        bpy.data.objects.remove(o)
    for a in acts:
        bpy.data.actions.remove(a)
    for key in HAND_KEYS:
        if key in hand:
            del hand[key]
    if hasattr(hand, "icap_joints"):
        hand.icap_joints.clear()
    for pb in hand.pose.bones:
        pb.location, pb.rotation_quaternion = (0, 0, 0), (1, 0, 0, 0)  # the rest pose, as before Import
        for key in BONE_KEYS:
            if key in pb:
                del pb[key]
    counts.update(objects=len(objs), actions=len(acts))
    return counts
