"""Simulator node: owns MuJoCo, publishes /clock, joint states every control tick and, at each
impact, the torso-camera image, its CameraInfo, the joint state it was taken at, the impact
event and (on its own topic) the ground truth. In lockstep (default) a tick advances only once that tick's torque command came.
"""

from __future__ import annotations

import json
import time

import numpy as np
import rclpy
import rclpy.executors
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import String

from atrias_control.gaits.library import GaitLibrary
from atrias_msgs.msg import GroundTruthStep, ImpactEvent, JointTorqueCommand
from atrias_sim.camera import TorsoCamera
from atrias_sim.simulator import AtriasSimulator, Fall, Impact
from atrias_sim.terrain import TerrainConfig, generate
from atrias_sim.textures import Scenery, TextureSet

# ---- interface: topics, QoS, parameters ------------------------------------------------------
TOPIC_CLOCK = "/clock"
TOPIC_JOINT_STATES = "/joint_states"
TOPIC_IMAGE = "/camera/image_raw"
# The encoders read at the exposure, stamped like the image: the estimator's camera offset needs
# only this one state per step, not the 1 kHz /joint_states stream.
TOPIC_CAMERA_JOINT_STATES = "/camera/joint_states"
TOPIC_CAMERA_INFO = "/camera/camera_info"
TOPIC_IMPACT = "/atrias/impact"
TOPIC_GROUND_TRUTH = "/atrias/ground_truth"
TOPIC_TORQUE = "/atrias/joint_torque_command"
TOPIC_STATUS = "/atrias/sim_status"
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Per-step events are kept for late joiners: a recorder matched a moment after the walk began
# (DDS discovery is not symmetric) still gets the first impacts. Volatile subscribers still match.
EVENTS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
PARAMETERS = {
    "seed": 0,
    "steps": 100,
    "step_length_min": 0.45,
    "step_length_max": 0.85,
    "control_period": 0.001,
    "lockstep": True,
    "command_timeout_s": 5.0,  # wall time to wait for a tick's command before giving up
    "real_time_factor": 1.0,  # free-running mode only
    "initial_stance_leg": "left",
    "wait_for_estimator": True,  # start only once an estimator subscribes to the image
    "wait_for_impact_subscribers": 1,  # e.g. controller + estimator + a recorder/monitor
    "startup_timeout_s": 120.0,
    # The walk's (background, stone) photo-texture pair, by name (textures.json); "" = drawn from the seed
    "background_texture": "",
    "stone_texture": "",
}
JOINT_NAMES = ["base_x", "base_z", "base_pitch", "left_motor_a", "left_motor_b", "right_motor_a", "right_motor_b"]
MOTOR_NAMES = JOINT_NAMES[3:]


def stamp_of(seconds: float) -> Time:
    nanoseconds = int(round(seconds * 1e9))
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


class SimulatorNode(Node):
    def __init__(self, **overrides):
        super().__init__("atrias_simulator")
        for name, default in PARAMETERS.items():
            self.declare_parameter(name, overrides.get(name, default))
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        self.p = p
        terrain = generate(int(p["steps"]) + 2, int(p["seed"]),
                           TerrainConfig(step_length_range=(p["step_length_min"], p["step_length_max"]),
                                         first_side=p["initial_stance_leg"]))
        textures = TextureSet()
        self.sim = AtriasSimulator(terrain, control_period=float(p["control_period"]), textures=textures)
        self.scenery = Scenery(self.sim.model, textures, int(p["seed"]), p["background_texture"], p["stone_texture"])
        self.get_logger().info(f"scenery: {self.scenery.background} ground, {self.scenery.stone} stones")
        library = GaitLibrary.load()
        first = terrain.stones[1].x - terrain.stones[0].x
        self.sim.reset(*library.start_state(first, first), stance=p["initial_stance_leg"])
        self.camera = TorsoCamera(self.sim.model, self.sim.robot.params.camera)
        self.pub_clock = self.create_publisher(Clock, TOPIC_CLOCK, RELIABLE)
        self.pub_joints = self.create_publisher(JointState, TOPIC_JOINT_STATES, RELIABLE)
        self.pub_image = self.create_publisher(Image, TOPIC_IMAGE, qos_profile_sensor_data)
        self.pub_camera_joints = self.create_publisher(JointState, TOPIC_CAMERA_JOINT_STATES, RELIABLE)
        self.pub_info = self.create_publisher(CameraInfo, TOPIC_CAMERA_INFO, qos_profile_sensor_data)
        self.pub_impact = self.create_publisher(ImpactEvent, TOPIC_IMPACT, EVENTS)
        self.pub_truth = self.create_publisher(GroundTruthStep, TOPIC_GROUND_TRUTH, EVENTS)
        self.pub_status = self.create_publisher(String, TOPIC_STATUS, QoSProfile(depth=10))
        self.create_subscription(JointTorqueCommand, TOPIC_TORQUE, self._on_command, RELIABLE)
        self.tick = 0
        self.command: JointTorqueCommand | None = None
        self.result = {"state": "running", "steps": 0, "reason": ""}

    # ---- messages -------------------------------------------------------------------------
    def _on_command(self, msg: JointTorqueCommand):
        self.command = msg

    def _publish_state(self):
        now = stamp_of(self.sim.time)
        self.pub_clock.publish(Clock(clock=now))
        self.pub_joints.publish(self._joint_state(now))

    def _joint_state(self, stamp) -> JointState:
        data, joints = self.sim.data, self.sim.joints
        qpos, qvel = [], []
        for adr, dof in joints.base:
            qpos.append(float(data.qpos[adr]))
            qvel.append(float(data.qvel[dof]))
        for side in ("left", "right"):
            for motor in ("motor_a", "motor_b"):
                adr, dof = joints.legs[side][motor]
                qpos.append(float(data.qpos[adr]))
                qvel.append(float(data.qvel[dof]))
        msg = JointState(name=JOINT_NAMES, position=qpos, velocity=qvel,
                         effort=[0.0, 0.0, 0.0] + [float(u) for u in data.ctrl])
        msg.header.stamp = stamp
        msg.header.frame_id = "odom"
        return msg

    def _publish_impact(self, impact: Impact):
        now = stamp_of(impact.time)
        event = ImpactEvent(step_index=impact.step_index,
                            stance_leg=ImpactEvent.LEFT if impact.stance_leg == "left" else ImpactEvent.RIGHT,
                            stone_index=impact.stone_index, on_stone=impact.on_stone,
                            foot_placement_error_m=impact.foot_placement_error,
                            step_length_actual_m=impact.actual_step_length,
                            toe_position=Point(x=float(impact.toe_position[0]), y=float(impact.toe_position[1]),
                                               z=float(impact.toe_position[2])),
                            camera_position=Point(x=float(impact.camera_position[0]), y=float(impact.camera_position[1]),
                                                  z=float(impact.camera_position[2])))
        event.header.stamp = now
        event.header.frame_id = "odom"
        self.pub_impact.publish(event)
        nxt = self.sim.next_stone
        if nxt is not None and impact.on_stone:
            self._publish_view(impact.time, impact.toe_position, impact.camera_position, nxt, self.sim.target_stone,
                               impact.step_index + 1)

    def _finish(self, state: str, reason: str = ""):
        loop_wall = time.monotonic() - self._loop_started if hasattr(self, "_loop_started") else float("nan")
        self.result = {"state": state, "steps": self.sim.step_index, "reason": reason, "sim_time_s": self.sim.time,
                       "loop_wall_time_s": loop_wall,
                       "real_time_factor": self.sim.time / loop_wall if loop_wall > 0 else float("nan")}
        self.pub_status.publish(String(data=json.dumps(self.result)))
        if reason:
            self.get_logger().warning(f"{state}: {reason}")

    # ---- the loop -------------------------------------------------------------------------
    def _wait_for_command(self, executor) -> bool:
        deadline = time.monotonic() + float(self.p["command_timeout_s"])
        while time.monotonic() < deadline and rclpy.ok():
            if self.command is not None and self.command.tick == self.tick:
                return True
            executor.spin_once(timeout_sec=0.05)
        return False

    def _missing_subscribers(self) -> list[str]:
        """Topics the walk cannot start without a reader of (empty once the graph is wired)."""
        needed = [(self.pub_joints, 1), (self.pub_truth, 1), (self.pub_impact, int(self.p["wait_for_impact_subscribers"]))]
        if self.p["wait_for_estimator"]:
            # Only the image: an estimator that ignores /camera/joint_states is still an estimator.
            needed.append((self.pub_image, 1))
        return [f"{pub.topic_name} ({pub.get_subscription_count()}/{count})" for pub, count in needed
                if pub.get_subscription_count() < count]

    def _wait_for_graph(self, executor) -> bool:
        deadline = time.monotonic() + float(self.p["startup_timeout_s"])
        while time.monotonic() < deadline and rclpy.ok():
            if not self._missing_subscribers():
                # Matched on our side does not mean matched on theirs yet: a best-effort first
                # image sent now could be lost. Give discovery a moment to settle.
                settle = time.monotonic() + 1.0
                while time.monotonic() < settle:
                    executor.spin_once(timeout_sec=0.05)
                return True
            executor.spin_once(timeout_sec=0.05)
        return False

    def _publish_first_view(self):
        """The image and ground truth for step 0, taken standing on stone 0 before the first tick."""
        toe, camera = self.sim.toe(self.sim.stance).copy(), self.sim.camera_position()
        self._publish_view(0.0, toe, camera, self.sim.terrain.stones[1], 1)

    def _publish_view(self, t, toe, camera, next_stone, next_index, step_index=0):
        now = stamp_of(t)
        truth = GroundTruthStep(step_index=step_index, step_length_m=float(next_stone.x - toe[0]),
                                camera_to_stone_m=float(next_stone.x - camera[0]),
                                camera_offset_m=float(camera[0] - toe[0]), next_stone_index=next_index)
        truth.header.stamp = now
        self.pub_truth.publish(truth)
        self.scenery.light_on(self.sim.terrain.stones[next_index - 1], self.sim.data)  # the stance stone, as in the dataset
        image = self.camera.render(self.sim.data)
        img = Image(height=image.shape[0], width=image.shape[1], encoding="rgb8", is_bigendian=0,
                    step=image.shape[1] * 3, data=image.tobytes())
        img.header.stamp = now
        img.header.frame_id = "torso_camera_optical"
        k = self.camera.intrinsics
        info = CameraInfo(height=k.height, width=k.width, distortion_model="plumb_bob", d=[0.0] * 5,
                          k=[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
                          r=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                          p=[k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0])
        info.header = img.header
        self.pub_info.publish(info)
        self.pub_camera_joints.publish(self._joint_state(now))  # the MjData the picture was rendered from
        self.pub_image.publish(img)

    def run(self, executor) -> dict:
        """Step until the walk ends (all steps, a fall, or the controller went silent)."""
        if not self._wait_for_graph(executor):
            self._finish("aborted", "no subscriber in time (subscribed/needed): " + ", ".join(self._missing_subscribers()))
            return self.result
        self._loop_started = time.monotonic()  # the real-time factor excludes start-up
        self._publish_state()
        self._publish_first_view()
        lockstep = bool(self.p["lockstep"])
        steps = int(self.p["steps"])
        wall_start = time.monotonic()
        first = True
        while rclpy.ok():
            if not first:
                self._publish_state()
            first = False
            if lockstep:
                if not self._wait_for_command(executor):
                    self._finish("aborted", f"no torque command for tick {self.tick} within "
                                            f"{self.p['command_timeout_s']} s")
                    break
            else:
                executor.spin_once(timeout_sec=0.0)
                target = wall_start + self.sim.time / float(self.p["real_time_factor"])
                if time.monotonic() < target:
                    time.sleep(target - time.monotonic())
            if self.command is not None:
                self.sim.set_torque(self._stance_swing_torque(self.command))
            event = self.sim.step()
            self.tick += 1
            if isinstance(event, Fall):
                self._finish("fell", event.reason)
                break
            if isinstance(event, Impact):
                self._publish_impact(event)
                if not event.on_stone:
                    self._finish("fell", f"step {event.step_index}: foot missed stone {event.target_stone_index}")
                    break
                if self.sim.step_index >= steps:
                    self._finish("finished")
                    break
        return self.result

    def _stance_swing_torque(self, msg: JointTorqueCommand) -> np.ndarray:
        by_name = dict(zip(msg.joint_names, msg.motor_torque))
        left = [by_name.get("left_motor_a", 0.0), by_name.get("left_motor_b", 0.0)]
        right = [by_name.get("right_motor_a", 0.0), by_name.get("right_motor_b", 0.0)]
        return np.array(left + right if self.sim.stance == "left" else right + left)


def main(args=None):
    rclpy.init(args=args)
    node = SimulatorNode()
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    try:
        result = node.run(executor)
        node.get_logger().info(json.dumps(result))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # Ctrl-C, or the walk entrypoint terminating its child processes
    except RuntimeError:  # RCLError: the signal shut the context down between waits
        if rclpy.ok():
            raise
    finally:
        node.camera.close()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
