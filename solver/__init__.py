"""icap solver: interaction capture and synthesis for hands (Kry & Pai 2006), pure numpy.

Never imports bpy or mathutils; the Blender add-on converts at its edge.  The stable public API is
listed in DESIGN.md; equation numbers refer to the interaction-capture notes.
"""
from .capture import Capture, combine, resample_analog
from .compliance import (
                      ContactEvent,
                      ContactTrack,
                      InteractionTrajectory,
                      estimate_interaction,
)
from .errors import IcapError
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
from .markerset import (
                      MarkerSet,
                      calibrate_marker_set,
                      default_marker_set,
                      load_marker_set,
                      save_marker_set,
)
from .protocols import PROTOCOLS, bone_link, marker_protocol
from .rigid_body import Body
from .sensor import ForceSensor, contact_tracks
from .setup import CaptureSetup, Take, load_take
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
                      "PROTOCOLS",
                      "Body",
                      "Capture",
                      "CaptureSetup",
                      "ContactEvent",
                      "ContactTrack",
                      "ForceSensor",
                      "HandModel",
                      "IKResult",
                      "IcapError",
                      "InteractionTrajectory",
                      "LCPResult",
                      "MarkerSet",
                      "Pose",
                      "Scene",
                      "Sphere",
                      "SubjectFit",
                      "SynthesisResult",
                      "Take",
                      "adjoint",
                      "bone_link",
                      "calibrate_marker_set",
                      "combine",
                      "contact_tracks",
                      "default_hand",
                      "default_marker_set",
                      "effective_compliance",
                      "estimate_interaction",
                      "fingertips",
                      "fit_subject",
                      "forward_kinematics",
                      "gamma",
                      "invert_transform",
                      "lemke",
                      "load_hand_model",
                      "load_marker_set",
                      "load_take",
                      "make_transform",
                      "marker_protocol",
                      "point_jacobian",
                      "point_jacobians",
                      "read_capture",
                      "resample_analog",
                      "rotation_about_axis",
                      "save_hand_model",
                      "save_marker_set",
                      "selection",
                      "skew",
                      "solve_ik",
                      "spatial_cross",
                      "spatial_jacobian",
                      "synthesize",
                      "transform_points",
                      "transform_twist",
                      "transform_wrench",
                      "undetermined_joints",
]
