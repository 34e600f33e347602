"""The walk graph's interface, declared once: node names, topics with their types and QoS, and
the joint layout of the state messages (read by name). Every node, the walk entrypoint and the
recorder import it.
"""

from __future__ import annotations

import array

import numpy as np
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from atrias_interfaces.joints import JOINT_NAMES, MOTOR_JOINTS, by_name, floating_order, name_order  # noqa: F401 (re-exported)

# ---- nodes ------------------------------------------------------------------------------------
SIMULATOR = "atrias_simulator"
ESTIMATOR = "atrias_step_length_estimator"
CONTROLLER = "atrias_controller"
MONITOR = "atrias_walk_monitor"

# ---- topics -----------------------------------------------------------------------------------
CLOCK = "/clock"
# The state a command answers: every tick the controller is asked (each held policy's first, every
# 8th by default; every tick with --policy-ticks 1). frame_id odom: base_x, base_z are odom
# coordinates; position and velocity joint side [m, rad], effort motor side [N m] (0 on the base).
JOINT_STATES = "/joint_states"
IMAGE = "/camera/image_raw"  # one picture per step, at the impact
CAMERA_INFO = "/camera/camera_info"
# The near depth camera's picture of the same exposure (32FC1, metres along its optical axis,
# NaN where it has no depth), stamped like the image.
NEAR_DEPTH = "/camera/near/depth"
NEAR_CAMERA_INFO = "/camera/near/camera_info"  # its pinhole, stamped like it
# The encoders read at the exposure, stamped like the image: the estimator's camera offset needs
# only this one state per step, not the 1 kHz stream.
CAMERA_JOINT_STATES = "/camera/joint_states"
IMPACT = "/atrias/impact"
GROUND_TRUTH = "/atrias/ground_truth"  # the estimator never reads it
ESTIMATE = "/atrias/step_length_estimate"
TORQUE = "/atrias/joint_torque_command"
CONTROLLER_REPORT = "/atrias/controller_report"
CONTROLLER_REQUEST = "/atrias/controller_request"
SIM_STATUS = "/atrias/sim_status"
READY = "/atrias/ready"
ROBOT_DESCRIPTION = "/robot_description"  # the URDF (atrias_description), latched
# REP 105 frames: odom -> torso and the leg hinges every 10 ms of sim time and at each impact,
# while a reader is matched (a viewer, a recorder); the URDF's fixed frames (toes, camera link,
# camera optical frame) once, latched.
TF = "/tf"
TF_STATIC = "/tf_static"
MARKERS = "/atrias/markers"  # the stones, the true and the predicted next step, for viewers

TOPIC_TYPES = {
    CLOCK: "rosgraph_msgs/msg/Clock",
    JOINT_STATES: "sensor_msgs/msg/JointState",
    IMAGE: "sensor_msgs/msg/Image",
    CAMERA_INFO: "sensor_msgs/msg/CameraInfo",
    NEAR_CAMERA_INFO: "sensor_msgs/msg/CameraInfo",
    NEAR_DEPTH: "sensor_msgs/msg/Image",
    CAMERA_JOINT_STATES: "sensor_msgs/msg/JointState",
    IMPACT: "atrias_msgs/msg/ImpactEvent",
    GROUND_TRUTH: "atrias_msgs/msg/GroundTruthStep",
    ESTIMATE: "atrias_msgs/msg/StepLengthEstimate",
    TORQUE: "atrias_msgs/msg/JointTorqueCommand",
    CONTROLLER_REPORT: "std_msgs/msg/String",
    CONTROLLER_REQUEST: "atrias_msgs/msg/ControllerRequest",
    SIM_STATUS: "std_msgs/msg/String",
    READY: "atrias_msgs/msg/NodeReady",
    ROBOT_DESCRIPTION: "std_msgs/msg/String",
    TF: "tf2_msgs/msg/TFMessage",
    TF_STATIC: "tf2_msgs/msg/TFMessage",
    MARKERS: "visualization_msgs/msg/MarkerArray",
}

# ---- QoS --------------------------------------------------------------------------------------
# The 1 kHz streams: reliable (lockstep needs every command), no history for late joiners.
STREAM = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Per-step events are kept for late joiners: a recorder matched a moment after the walk began
# (DDS discovery is not symmetric) still gets the first impacts. Volatile readers still match.
EVENTS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# The step's picture (image, camera info, camera joint state): reliable (lockstep loses none),
# the latest kept for a reader matched a moment late (DDS endpoint matching can lag the graph
# the simulator's start-up check sees). Best-effort and volatile readers match too.
PICTURE = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# What the graph's own nodes read with where a third-party publisher may sit (a camera driver,
# another estimator): reliable and volatile, which matches any reliable publisher. The
# simulator starts only once it sees these readers, and a lost picture is taken again.
READER = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# The latest word of each node (its readiness, report, status), for whoever joins later.
LATEST = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Reading the latest word of several nodes on one topic: a reader's depth is shared by all
# writers, so one of depth 1 would drop all but one node's word.
LATEST_OF_MANY = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
ESTIMATES = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
REQUESTS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# tf2_ros's own: /tf reliable and volatile (depth 100), /tf_static one latched message holding
# every static transform. Standard tf listeners (RViz, Foxglove's bridge) match these.
TF_DYNAMIC = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
TF_LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# A viewer that joins mid-walk still gets the last impact's scene and its prediction.
SCENE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
TOPIC_QOS = {
    CLOCK: STREAM, JOINT_STATES: STREAM, TORQUE: STREAM,
    IMAGE: PICTURE, CAMERA_INFO: PICTURE, NEAR_CAMERA_INFO: PICTURE, CAMERA_JOINT_STATES: PICTURE, NEAR_DEPTH: PICTURE,
    IMPACT: EVENTS, GROUND_TRUTH: EVENTS, ESTIMATE: ESTIMATES,
    CONTROLLER_REPORT: LATEST, SIM_STATUS: LATEST, READY: LATEST, CONTROLLER_REQUEST: REQUESTS,
    ROBOT_DESCRIPTION: LATEST, TF: TF_DYNAMIC, TF_STATIC: TF_LATCHED, MARKERS: SCENE,
}

# ---- joint layout (the robot's; see atrias_interfaces.joints) -----------------------------


def float64_sequence(values) -> array.array:
    """A float64[] message field's value without rosidl's per-element checks (it takes an
    array.array of typecode 'd' as it is): ~4x faster to fill a command than a list of floats."""
    return array.array("d", np.ascontiguousarray(values, dtype=np.float64).tobytes())


def joint_vectors(msg, names: list[str]):
    """(positions, velocities) of `names`, read by name from a sensor_msgs/JointState.

    Raises ValueError if a name is missing or the arrays do not match the names."""
    if len(msg.position) != len(msg.name) or len(msg.velocity) != len(msg.name):
        raise ValueError(f"joint state has {len(msg.name)} names, {len(msg.position)} positions and "
                         f"{len(msg.velocity)} velocities")
    order = name_order(msg.name, names)  # once for both: the controller reads a state every tick
    return np.asarray(msg.position, dtype=float)[order], np.asarray(msg.velocity, dtype=float)[order]
