"""icap solver: interaction capture and synthesis for hands (Kry & Pai 2006), pure numpy.

Never imports bpy or mathutils; the Blender add-on converts at its edge.  The stable public API is
listed in DESIGN.md; equation numbers refer to the interaction-capture notes.
"""

from .capture import Capture, combine, resample_analog
from .compliance import ContactEvent, ContactTrack, InteractionTrajectory, estimate_interaction
from .errors import IcapError
from .glove import HandAngles, HandMatch, SkeletonMotion, hand_angles_from_bvh, match_hand, mirror_hand
from .hand import default_hand, fingertips
from .ik import IKResult, solve_ik, undetermined_joints
from .io import read_capture
from .kinematics import (
    HandModel,
    Pose,
    Sphere,
    effective_compliance,
    forward_kinematics,
    load_hand_model,
    point_jacobian,
    point_jacobians,
    save_hand_model,
    selection,
    spatial_jacobian,
)
from .lcp import LCPResult, lemke
from .markerset import MarkerSet, calibrate_marker_set, default_marker_set, load_marker_set, save_marker_set
from .prior import interaction_from_prior, prior_compliance
from .protocols import PROTOCOLS, bone_link, marker_protocol
from .rigid_body import Body
from .sensor import ForceSensor, contact_tracks
from .setup import CaptureSetup, Take, load_take
from .side import marker_side, mirrored_take, model_side
from .spatial import (
    adjoint,
    gamma,
    invert_transform,
    make_transform,
    rotation_about_axis,
    skew,
    spatial_cross,
    transform_points,
    transform_twist,
    transform_wrench,
)
from .subject import SubjectFit, fit_subject
from .synthesis import Scene, SynthesisResult, synthesize

__version__ = "0.1.0"

__all__ = [
    "IcapError",
    "HandModel",
    "Pose",
    "Sphere",
    "default_hand",
    "fingertips",
    "lemke",
    "LCPResult",
    "Capture",
    "read_capture",
    "combine",
    "resample_analog",
    "MarkerSet",
    "default_marker_set",
    "calibrate_marker_set",
    "load_marker_set",
    "save_marker_set",
    "IKResult",
    "solve_ik",
    "undetermined_joints",
    "fit_subject",
    "SubjectFit",
    "marker_protocol",
    "PROTOCOLS",
    "bone_link",
    "ContactTrack",
    "ForceSensor",
    "contact_tracks",
    "ContactEvent",
    "InteractionTrajectory",
    "estimate_interaction",
    "interaction_from_prior",
    "prior_compliance",
    "Body",
    "Scene",
    "SynthesisResult",
    "synthesize",
    "CaptureSetup",
    "Take",
    "load_take",
    "HandAngles",
    "HandMatch",
    "SkeletonMotion",
    "hand_angles_from_bvh",
    "match_hand",
    "mirror_hand",
    "marker_side",
    "mirrored_take",
    "model_side",
    "forward_kinematics",
    "spatial_jacobian",
    "point_jacobian",
    "point_jacobians",
    "selection",
    "effective_compliance",
    "save_hand_model",
    "load_hand_model",
    "adjoint",
    "gamma",
    "invert_transform",
    "make_transform",
    "rotation_about_axis",
    "skew",
    "spatial_cross",
    "transform_points",
    "transform_twist",
    "transform_wrench",
]
