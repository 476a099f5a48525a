"""Scene settings of the add-on (``scene.icap``)."""

import bpy


class ICapJoint(bpy.types.PropertyGroup):
    """One row of the Diagnostics list (``Object.icap_joints``), filled by Estimate."""

    compliance: bpy.props.FloatProperty(name="Compliance", description="Median over the contact events, rad/(N·m)")
    flagged: bpy.props.BoolProperty(name="Flagged", description="Flagged in some contact event")
    reason: bpy.props.StringProperty(name="Reason", description="Why it was flagged")
    low: bpy.props.FloatProperty(name="90 % low", description="Lower end of the estimate's 90 % interval")
    high: bpy.props.FloatProperty(name="90 % high", description="Upper end of the estimate's 90 % interval")


class ICapBoneRow(bpy.types.PropertyGroup):
    """One row of a Custom bone map (``Object.icap_bone_map``, edited in the Your Rig panel's list):
    a hand bone (a canonical bone of solver.rig_model, e.g. ``index_proximal``) and the rig's bone."""

    role: bpy.props.StringProperty(name="Hand Bone", description="The hand bone this row maps")
    bone: bpy.props.StringProperty(name="Bone", description="The rig's bone that plays it (empty: none)")


class ICapSettings(bpy.types.PropertyGroup):
    capture_file: bpy.props.StringProperty(
        name="Capture", description="The last imported capture file", subtype="FILE_PATH"
    )
    marker_set_file: bpy.props.StringProperty(
        name="Marker Set",
        subtype="FILE_PATH",
        description="Marker set JSON (empty: the capture's setup, else the default set)",
    )
    sensor_object: bpy.props.PointerProperty(
        name="Sensor", type=bpy.types.Object, description="An object whose pose replaces the first sensor's pose"
    )
    capture_rate: bpy.props.FloatProperty(
        name="Capture Rate", description="Frame rate of the imported capture (Hz)", default=0.0, min=0.0
    )
    frame_start: bpy.props.IntProperty(
        name="Start", description="First frame to resimulate (0: the scene's)", default=0, min=0
    )
    frame_end: bpy.props.IntProperty(
        name="End", description="Last frame to resimulate (0: the scene's)", default=0, min=0
    )
    friction: bpy.props.FloatProperty(
        name="Friction",
        description="Coulomb friction where a mesh has no Rigid Body friction",
        default=0.6,
        min=0.0,
        max=5.0,
    )
    friction_directions: bpy.props.IntProperty(
        name="Friction Directions", description="Tangents of the friction cone (even)", default=8, min=2, max=64, step=2
    )
    compliance_scale: bpy.props.FloatProperty(
        name="Compliance Scale", description="Multiplies the estimated compliance", default=1.0, min=0.01, max=100.0
    )
    key_every_sample: bpy.props.BoolProperty(
        name="Key Every Sample",
        description="Import keys every capture sample (sub-frame) instead of one key per scene frame",
        default=False,
    )
    active_joint: bpy.props.IntProperty(name="Joint", description="The joint shown in the Diagnostics list")
    show_overlay: bpy.props.BoolProperty(
        name="Contact Overlay",
        description="Draw the resimulated contact forces on the proxies in the 3D view",
        default=True,
    )
    firmness: bpy.props.FloatProperty(
        name="Firmness",
        description=(
            "How firm the hand is where no force sensor measured it (0 relaxed, 1 firm): scales the "
            "compliance prior; key it over time. Read per capture sample by Estimate and Resimulate"
        ),
        default=0.5,
        min=0.0,
        max=1.0,
        subtype="FACTOR",
    )
    substeps: bpy.props.IntProperty(name="Substeps", description="Simulation steps per frame", default=1, min=1, max=50)
    response_time: bpy.props.FloatProperty(
        name="Response Time",
        description=(
            "Joint damping of the resimulation, in seconds: a finger that slides off an edge or snaps off "
            "a wedge moves to its new pose with this time constant instead of in one step. 0 is the "
            "capture's own quasi-static model; about 0.02 s is a finger's relaxation time, for props the "
            "capture did not have"
        ),
        default=0.0,
        min=0.0,
        max=1.0,
        precision=3,
        step=0.1,
    )
    depenetration_time: bpy.props.FloatProperty(
        name="Depenetration Time",
        description=(
            "When the captured start pose is inside a prop, the time in seconds over which the fingers are "
            "pushed out (no joint faster than 40 rad/s, so it may take longer). 0.04 s is under one frame "
            "at 24 fps: raise it to a few frames to see the hand come out rather than pop"
        ),
        default=0.04,
        min=0.002,
        max=2.0,
        precision=3,
        step=1,
    )


classes = (ICapJoint, ICapBoneRow, ICapSettings)


def register():
    bpy.types.Scene.icap = bpy.props.PointerProperty(type=ICapSettings)
    bpy.types.Object.icap_joints = bpy.props.CollectionProperty(type=ICapJoint)
    bpy.types.Object.icap_bone_map = bpy.props.CollectionProperty(type=ICapBoneRow)
    bpy.types.Object.icap_bone_map_index = bpy.props.IntProperty(name="Row", description="The row selected")


def unregister():
    del bpy.types.Object.icap_bone_map_index
    del bpy.types.Object.icap_bone_map
    del bpy.types.Object.icap_joints
    del bpy.types.Scene.icap
