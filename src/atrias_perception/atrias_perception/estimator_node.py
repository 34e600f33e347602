"""Step-length estimator node: torso-camera image in, step-length estimate out.

The CNN predicts the camera-to-next-stone distance; the camera offset from the stance toe comes
from the joint encoders (forward kinematics of the joint state published with the image, same
time stamp; an image waits up to `snapshot_timeout_s` for it). The step a picture is for comes
with the impact of the same stamp, which it waits for as long (step 0, stamp 0, has none; without
an impact the step after the last one heard). A bad image (size, encoding,
empty), a missing joint state or a non-finite network output gives an estimate flagged invalid,
never a number.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState

from atrias_control.node_main import ParameterError, spin_node
from atrias_description.model import default_model
from atrias_description.urdf_kinematics import ODOM_FRAME
from atrias_interfaces import graph
from atrias_msgs.msg import ImpactEvent, NodeReady, StepLengthEstimate
from atrias_perception.estimator import (
    DEFAULT_FUSION,
    DEFAULT_NEAR_CAMERA,
    DEFAULT_WEIGHTS,
    MAX_USABLE_SIGMA_M,
    SECOND_LOOK_WEIGHTS,
    StepLengthEstimator,
    WeightsError,
    camera_offset_at_impact,
    check_near_camera_mode,
    estimate_step,
    make_fusion,
)
from atrias_perception.inference import weights_path
from atrias_perception.near_stone import DepthImageError, check_depth

# ---- interface: topics and QoS in atrias_interfaces.graph; parameters -------------------------
# The defaults, also in config/step_length_estimator.yaml (a test holds the two equal). Weights:
# a path, or a file name in this package's weights/ folder.
PARAMETERS = {
    "weights": DEFAULT_WEIGHTS.name,
    # in-view and next-but-one heads on the weights' trunk (estimator.SEEING_WEIGHTS); "" = none
    "seeing_weights": "",
    # the network that reads the stone after the next, for LookFusion; "" = none
    "second_look_weights": SECOND_LOOK_WEIGHTS.name,
    # the network that reads the stone after that one (`make train PRESET=third_look_walk`), for
    # the steps two pictures into the blind zone; "" = none
    "third_look_weights": "",
    # estimator.FUSION_KINDS. looks: fold in the previous picture's look at the next stone
    # (LookFusion); looks_hidden: and a picture whose next stone is hidden keeps its first look for
    # the stone after it; looks_hidden_farther_agree (the default): and one reading past the
    # previous look's stone too, and a first look agreeing with the previous look is fused though
    # that look alone puts the stone below the picture; ..._ahead: and a previous look at or behind
    # the stance toe is left out (it read the stone underfoot; for a network that declines, such as
    # coord_pitch_more5); map: every look at every stone, by place
    # in odom (StoneMap); none: each picture alone
    "fusion": DEFAULT_FUSION,
    # an estimate whose sigma exceeds this is published invalid: the controller retakes, then halts
    "max_uncertainty_m": MAX_USABLE_SIGMA_M,
    "threads": 1,
    "mirror_average": True,  # average the image's and its mirror's prediction (train.predict)
    # where the weights carry a decline limit (`make calibrate-decline`: the renderer-robust network),
    # a picture whose looks (image, mirror, bent exposures) read too far apart is published invalid, "declined"
    "decline": True,
    "snapshot_timeout_s": 1.0,  # wall time an image waits for its joint state before it is refused
    # "transient_local": also get the picture published just before this reader was matched (the
    # simulator keeps it); "volatile" for a camera driver that keeps no history (a transient-local
    # reader does not match a volatile publisher).
    "image_durability": "transient_local",
    # the near depth camera (/camera/near/depth, estimator.NEAR_CAMERA_MODES): "off"; "fill": only
    # where the torso camera cannot answer; "fuse": wherever it sees the next stone whole. A
    # picture waits up to snapshot_timeout_s for its depth, then goes on without it (said in status).
    "near_camera": DEFAULT_NEAR_CAMERA,
}
SUBSCRIBED = [graph.IMAGE, graph.CAMERA_JOINT_STATES, graph.IMPACT]
KEEP = 20  # unpaired images / joint states kept (a few steps' worth)


def depth_to_array(msg: Image) -> np.ndarray:
    """A 32FC1 depth image as a float32 array [m]; ValueError for any other encoding or size."""
    if msg.encoding != "32FC1":
        raise ValueError(f"near depth encoding must be 32FC1, got {msg.encoding!r}")
    if msg.height * msg.width == 0 or msg.step != msg.width * 4 or len(msg.data) != msg.height * msg.step:
        raise ValueError(f"near depth of {msg.height} x {msg.width}, step {msg.step}, holds {len(msg.data)} bytes")
    dtype = np.dtype(">f4" if msg.is_bigendian else "<f4")
    return np.frombuffer(bytes(msg.data), dtype=dtype).reshape(msg.height, msg.width).astype(np.float32)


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
        super().__init__(graph.ESTIMATOR)
        for name, default in PARAMETERS.items():
            # `near_camera:=off` arrives as YAML's boolean false: that one is typed loosely, read below
            self.declare_parameter(name, overrides.get(name, default),
                                   ParameterDescriptor(dynamic_typing=name == "near_camera"))
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        if not p["weights"]:
            raise ParameterError("weights must name the step-length network (a path, or a file of weights/)")
        try:
            self.estimator = StepLengthEstimator(weights_path(p["weights"]), threads=int(p["threads"]),
                                                 mirror_average=bool(p["mirror_average"]),
                                                 seeing=weights_path(p["seeing_weights"]),
                                                 second_look=weights_path(p["second_look_weights"]),
                                                 third_look=weights_path(p["third_look_weights"]),
                                                 decline=bool(p["decline"]))
        except WeightsError as error:
            raise ParameterError(f"weights / seeing_weights / second_look_weights / third_look_weights: {error}") from error
        try:
            self.fusion = make_fusion(str(p["fusion"]))
        except ValueError as error:
            raise ParameterError(str(error)) from error
        try:
            self.near_camera = check_near_camera_mode("off" if p["near_camera"] is False else str(p["near_camera"]))
        except ValueError as error:
            raise ParameterError(str(error)) from error
        self.max_uncertainty_m = float(p["max_uncertainty_m"])
        if not self.max_uncertainty_m > 0:
            raise ParameterError(f"max_uncertainty_m must be positive (inf: none refused), got {self.max_uncertainty_m}")
        self.model = default_model()
        self.snapshot_timeout_s = float(p["snapshot_timeout_s"])
        # image and joint state come on two topics in either order: pair them by time stamp
        self.snapshots: OrderedDict[tuple[int, int], JointState] = OrderedDict()
        self.waiting: OrderedDict[tuple[int, int], tuple[Image, np.ndarray, float]] = OrderedDict()
        self.step_of_stamp: dict[tuple[int, int], int] = {}
        # paired pictures whose impact has not come yet: the step index (which the fusion of two
        # looks and every reader key on) comes with the impact of the same stamp
        self.awaiting_impact: OrderedDict[tuple[int, int], tuple[Image, np.ndarray, JointState, float]] = OrderedDict()
        # the near camera's depth by stamp, and pictures ready but for their depth
        self.depths: OrderedDict[tuple[int, int], np.ndarray | str] = OrderedDict()
        self.awaiting_depth: OrderedDict[tuple[int, int], tuple[Image, np.ndarray, JointState, float]] = OrderedDict()
        self.last_impact_step = 0  # step 0 is perceived standing on stone 0, before any impact
        self.pub = self.create_publisher(StepLengthEstimate, graph.ESTIMATE, graph.ESTIMATES)
        durability = str(p["image_durability"])
        if durability not in ("transient_local", "volatile"):
            raise ParameterError(f"image_durability must be 'transient_local' or 'volatile', got {durability!r}")
        picture = graph.PICTURE if durability == "transient_local" else graph.READER
        # kept impacts (transient local): a reader matched late still learns each picture's step
        self.create_subscription(ImpactEvent, graph.IMPACT, self._on_impact, graph.EVENTS)
        self.create_subscription(JointState, graph.CAMERA_JOINT_STATES, self._on_snapshot, picture)
        self.create_subscription(Image, graph.IMAGE, self._on_image, picture)
        subscribed = list(SUBSCRIBED)
        if self.near_camera != "off":
            self.create_subscription(Image, graph.NEAR_DEPTH, self._on_depth, picture)
            subscribed.append(graph.NEAR_DEPTH)
        # wall clock: under use_sim_time a lockstep simulator may be waiting on us, sim time stands still
        self.create_timer(0.1, self._refuse_stale_images, clock=Clock(clock_type=ClockType.STEADY_TIME))
        # Weights loaded, subscriptions made: the simulator may start.
        self.create_publisher(NodeReady, graph.READY, graph.LATEST).publish(
            NodeReady(node_name=self.get_fully_qualified_name(), role="estimator", subscribed_topics=subscribed))

    @staticmethod
    def _key(stamp):
        return (stamp.sec, stamp.nanosec)

    def _on_impact(self, msg: ImpactEvent):
        self.step_of_stamp[self._key(msg.header.stamp)] = msg.step_index + 1
        while len(self.step_of_stamp) > KEEP:
            self.step_of_stamp.pop(next(iter(self.step_of_stamp)))
        self.last_impact_step = max(self.last_impact_step, msg.step_index + 1)
        waiting = self.awaiting_impact.pop(self._key(msg.header.stamp), None)
        if waiting is not None:
            self._estimate_now(*waiting[:3])

    def _step_index(self, key) -> int:
        """The step an image is for: from its impact (same stamp); if that has not come yet
        (another topic, no promised order), the step after the last impact heard."""
        if key in self.step_of_stamp:
            return self.step_of_stamp[key]
        return 0 if key == (0, 0) else self.last_impact_step + 1

    def camera_offset(self, state: JointState) -> float:
        """Camera minus stance toe along +x (m), from the joint state read at the exposure."""
        return camera_offset_at_impact(self.model, state.name, state.position)

    def _on_snapshot(self, msg: JointState):
        key = self._key(msg.header.stamp)
        if key in self.waiting:
            image_msg, image, _ = self.waiting.pop(key)
            self._estimate(image_msg, image, msg)
            return
        self.snapshots[key] = msg
        while len(self.snapshots) > KEEP:
            self.snapshots.popitem(last=False)

    def _on_image(self, msg: Image):
        try:
            image = image_to_array(msg)
        except ValueError as error:
            self._publish(msg, math.nan, None, str(error))
            return
        key = self._key(msg.header.stamp)
        if key in self.snapshots:
            self._estimate(msg, image, self.snapshots.pop(key))
            return
        self.waiting[key] = (msg, image, time.monotonic())
        while len(self.waiting) > KEEP:
            self._refuse(*self.waiting.popitem(last=False))

    def _on_depth(self, msg: Image):
        key = self._key(msg.header.stamp)
        try:
            depth = depth_to_array(msg)
        except ValueError as error:
            depth = str(error)  # the picture goes on without it, and says why
        waiting = self.awaiting_depth.pop(key, None)
        if waiting is not None:
            self._estimate_with_depth(*waiting[:3], depth)
            return
        self.depths[key] = depth
        while len(self.depths) > KEEP:
            self.depths.popitem(last=False)

    def _refuse_stale_images(self):
        now = time.monotonic()
        while self.awaiting_depth and now - next(iter(self.awaiting_depth.values()))[3] > self.snapshot_timeout_s:
            self._estimate_with_depth(*self.awaiting_depth.popitem(last=False)[1][:3],
                                      f"no near depth on {graph.NEAR_DEPTH} within {self.snapshot_timeout_s} s")
        while self.awaiting_impact and now - next(iter(self.awaiting_impact.values()))[3] > self.snapshot_timeout_s:
            # no impact for it (a camera without this simulator): the step after the last impact heard
            self._estimate_now(*self.awaiting_impact.popitem(last=False)[1][:3])
        while self.waiting and now - next(iter(self.waiting.values()))[2] > self.snapshot_timeout_s:
            self._refuse(*self.waiting.popitem(last=False))

    def _refuse(self, key, waiting):
        self._publish(waiting[0], math.nan, None,
                      f"no joint state on {graph.CAMERA_JOINT_STATES} stamped {key[0]}.{key[1]:09d} "
                      f"within {self.snapshot_timeout_s} s")

    def _estimate(self, msg: Image, image: np.ndarray, state: JointState):
        key = self._key(msg.header.stamp)
        if key != (0, 0) and key not in self.step_of_stamp:
            self.awaiting_impact[key] = (msg, image, state, time.monotonic())
            while len(self.awaiting_impact) > KEEP:
                self._estimate_now(*self.awaiting_impact.popitem(last=False)[1][:3])
            return
        self._estimate_now(msg, image, state)

    def _estimate_now(self, msg: Image, image: np.ndarray, state: JointState):
        offset = self.camera_offset(state)
        if not math.isfinite(offset):
            self._publish(msg, offset, None, f"joint state unusable for the camera offset: {list(state.position)}")
            return
        if self.near_camera == "off":
            self._estimate_with_depth(msg, image, state, None)
            return
        key = self._key(msg.header.stamp)
        if key not in self.depths:
            self.awaiting_depth[key] = (msg, image, state, time.monotonic())
            while len(self.awaiting_depth) > KEEP:
                self._estimate_with_depth(*self.awaiting_depth.popitem(last=False)[1][:3], "no near depth came for it")
            return
        self._estimate_with_depth(msg, image, state, self.depths.pop(key))

    def _estimate_with_depth(self, msg: Image, image: np.ndarray, state: JointState, depth):
        """depth: the near camera's array, None with near_camera off, or why there is none."""
        offset = self.camera_offset(state)
        if isinstance(depth, np.ndarray):
            try:
                check_depth(depth, self.model.params.near_camera)
            except DepthImageError as error:  # the picture goes on without it, and says why
                depth = f"near depth unusable: {error}"
        mode = self.near_camera if isinstance(depth, np.ndarray) else "off"
        result = estimate_step(self.estimator, self.fusion, self.model, self._step_index(self._key(msg.header.stamp)),
                               image, state.name, state.position, max_sigma_m=self.max_uncertainty_m,
                               near_depth=depth if mode != "off" else None, near_camera=mode)
        if isinstance(depth, str):
            result.status += f"; {depth}"
        self._publish(msg, offset, result, result.status)

    def _publish(self, msg: Image, offset: float, result, status: str):
        step_index = self._step_index(self._key(msg.header.stamp))
        out = StepLengthEstimate(step_index=step_index, camera_offset_m=offset, status=status)
        # the picture's stamp; the distances lie along odom's x (from the stance toe), as the impact's
        out.header.stamp, out.header.frame_id = msg.header.stamp, ODOM_FRAME
        out.in_view_probability = out.next_but_one_camera_to_stone_m = out.next_but_one_uncertainty_m = math.nan
        if result is not None:
            out.in_view_probability = result.in_view_probability
            out.next_but_one_camera_to_stone_m = result.next_but_one_camera_to_stone_m
            out.next_but_one_uncertainty_m = result.next_but_one_uncertainty_m
            out.source = result.source
            out.picture_saw_next_stone = result.picture_saw_next_stone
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
