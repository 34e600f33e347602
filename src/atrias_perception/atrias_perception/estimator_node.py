"""Step-length estimator node: torso-camera image in, step-length estimate out.

The CNN predicts the camera-to-next-stone distance; the camera offset from the stance toe comes
from the joint encoders (forward kinematics of the joint state at the image's time stamp). A
bad image (size, encoding, empty) or a non-finite network output gives an estimate flagged
invalid, never a number.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Image, JointState

from atrias_control.node_main import spin_node
from atrias_control.robot.model import default_model
from atrias_msgs.msg import ImpactEvent, StepLengthEstimate
from atrias_perception.estimator import DEFAULT_WEIGHTS, StepLengthEstimator

# ---- interface: topics, QoS, parameters ------------------------------------------------------
TOPIC_IMAGE = "/camera/image_raw"
TOPIC_JOINT_STATES = "/joint_states"
TOPIC_IMPACT = "/atrias/impact"
TOPIC_ESTIMATE = "/atrias/step_length_estimate"
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Late joiners (a recorder, the walk monitor) still get the first estimates.
ESTIMATE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
PARAMETERS = {
    "weights": str(DEFAULT_WEIGHTS),
    "threads": 1,
    "mirror_average": True,  # average the image's and its mirror's prediction (train.predict)
    "initial_stance_leg": "left",
}
BASE = 3


def image_to_array(msg: Image) -> np.ndarray:
    """rgb8 Image -> (H, W, 3) uint8; raises ValueError for anything else."""
    if msg.encoding != "rgb8":
        raise ValueError(f"image encoding must be rgb8, got {msg.encoding!r}")
    expected = msg.height * msg.width * 3
    if msg.height == 0 or msg.width == 0 or len(msg.data) != expected or msg.step != msg.width * 3:
        raise ValueError(f"image data of {len(msg.data)} bytes does not match {msg.height} x {msg.width} rgb8")
    return np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(msg.height, msg.width, 3)


class EstimatorNode(Node):
    def __init__(self, **overrides):
        super().__init__("atrias_step_length_estimator")
        for name, default in PARAMETERS.items():
            self.declare_parameter(name, overrides.get(name, default))
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        self.estimator = StepLengthEstimator(p["weights"], threads=int(p["threads"]), mirror_average=bool(p["mirror_average"]))
        self.model = default_model()
        self.stance = p["initial_stance_leg"]
        # Raw (serialized) joint states: 1 kHz of Python-side deserialization was the largest
        # cost of perception-mode runs; only the one at the image's time stamp is ever needed.
        self.raw_states: deque[bytes] = deque(maxlen=50)
        self.step_of_stamp: dict[tuple[int, int], int] = {}
        self.last_impact_step = 0  # step 0 is perceived standing on stone 0, before any impact
        self.pub = self.create_publisher(StepLengthEstimate, TOPIC_ESTIMATE, ESTIMATE_QOS)
        self.create_subscription(ImpactEvent, TOPIC_IMPACT, self._on_impact, RELIABLE)
        self.create_subscription(JointState, TOPIC_JOINT_STATES, self._on_joint_state, RELIABLE, raw=True)
        self.create_subscription(Image, TOPIC_IMAGE, self._on_image, qos_profile_sensor_data)

    @staticmethod
    def _key(stamp):
        return (stamp.sec, stamp.nanosec)

    def _on_impact(self, msg: ImpactEvent):
        self.stance = "left" if msg.stance_leg == ImpactEvent.LEFT else "right"
        self.step_of_stamp[self._key(msg.header.stamp)] = msg.step_index + 1
        self.last_impact_step = msg.step_index + 1

    def _on_joint_state(self, raw: bytes):
        self.raw_states.append(raw)

    def camera_offset(self, stamp) -> float:
        if not self.raw_states:
            return math.nan
        state = None
        for raw in reversed(self.raw_states):
            candidate = deserialize_message(raw, JointState)
            if self._key(candidate.header.stamp) == self._key(stamp):
                state = candidate
                break
        if state is None:  # the impact tick's state may still be in flight: take the newest
            state = deserialize_message(self.raw_states[-1], JointState)
        q = np.asarray(state.position)
        legs = {"left": [BASE, BASE + 1], "right": [BASE + 2, BASE + 3]}
        swing = "right" if self.stance == "left" else "left"
        q7 = q[[0, 1, 2, *legs[self.stance], *legs[swing]]]
        return float(self.model.camera_offset(q7)[0])

    def _on_image(self, msg: Image):
        step_index = self.step_of_stamp.pop(self._key(msg.header.stamp), self.last_impact_step)
        offset = self.camera_offset(msg.header.stamp)
        try:
            image = image_to_array(msg)
        except ValueError as error:
            result = None
            status = str(error)
        else:
            result = self.estimator.estimate(image, offset)
            status = result.status
        out = StepLengthEstimate(step_index=step_index, camera_offset_m=offset, status=status)
        out.header = msg.header
        if result is not None and result.valid:
            out.valid = True
            out.step_length_m = result.step_length_m
            out.camera_to_stone_m = result.camera_to_stone_m
            out.uncertainty_m = result.uncertainty_m
            out.inference_latency_s = result.latency_s
        else:
            out.valid = False
            out.step_length_m = out.camera_to_stone_m = out.uncertainty_m = math.nan
            if result is not None:
                out.inference_latency_s = result.latency_s
            self.get_logger().warning(f"step {step_index}: invalid estimate: {status}")
        self.pub.publish(out)


def main(args=None):
    spin_node(EstimatorNode, args)


if __name__ == "__main__":
    main()
