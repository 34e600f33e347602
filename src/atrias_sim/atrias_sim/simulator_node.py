"""Simulator node: owns MuJoCo, publishes /clock, the joint state each command answers and, at each
impact, the torso-camera image, its CameraInfo, the joint state it was taken at, the near depth
camera's picture and its CameraInfo, the impact event and (on its own topic) the ground truth
(each camera renders for a reader: a walk nobody watches the pictures of renders none). For
viewers: /robot_description and /tf_static (latched), /tf (every tf_period_s of sim time and at
each impact) and the scene's markers (at each impact, and the prediction when the step's
estimate comes). In lockstep (default) a tick advances only once that tick's torque command,
computed for the current step, came. A command may hold a policy for
the next ticks (the controller's `policy_ticks`, atrias_control.policy): the simulator applies it
and publishes the next joint state (and waits) only when it runs out, or at the next impact.

The walk starts once the nodes named in `wait_for_nodes` said they are ready and their
subscriptions are seen; other readers (a recorder, a topic echo) change nothing. The controller
may ask for the step's picture again (a retake) or end the walk before a step (state
"stopped"), when it has no usable step length.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
import rclpy
import rclpy.executors
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Header, String
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import MarkerArray

from atrias_control.gaits.library import GaitLibrary
from atrias_control.node_main import ParameterError, make_or_exit
from atrias_control.policy import STATE_SIZE, HeldPolicy, PolicyError
from atrias_control.stepping import initial_state
from atrias_description.urdf import CAMERA_OPTICAL_FRAME, NEAR_CAMERA_OPTICAL_FRAME, ROBOT_URDF
from atrias_description.urdf_kinematics import ODOM_FRAME, UrdfKinematics
from atrias_interfaces import graph
from atrias_interfaces.executors import make_executor
from atrias_msgs.msg import ControllerRequest, GroundTruthStep, ImpactEvent, JointTorqueCommand, NodeReady, StepLengthEstimate
from atrias_sim import markers
from atrias_sim.camera import NearDepthCamera, TorsoCamera
from atrias_sim.look import LookRanges
from atrias_sim.simulator import AtriasSimulator, Fall, Impact
from atrias_sim.terrain import TerrainConfig, TerrainError, generate
from atrias_sim.textures import POOLS as TEXTURE_POOLS
from atrias_sim.textures import Scenery, TextureSet
from atrias_sim.tf_frames import RobotFrames
from atrias_sim.view import View, render_pictures, take_view

# ---- interface: topics and QoS in atrias_interfaces.graph; parameters -------------------------
# The defaults, also in config/simulator.yaml (a test holds the two equal).
PARAMETERS = {
    "seed": 0,
    "steps": 100,
    "step_length_min": 0.45,
    "step_length_max": 0.85,
    "control_period": 0.001,
    "lockstep": True,
    "command_timeout_s": 20.0,  # wall time to wait for a tick's command before giving up
    "resend_after_s": 0.5,  # lockstep: publish the tick's state again if no command came by then
    "real_time_factor": 1.0,  # free-running mode only
    # Free-running: a tick whose command came for an earlier tick applies that last command (counted
    # as late); a command more than this many ticks old ends the walk (aborted, with the reason)
    # rather than let the robot walk on a silent controller's torque.
    "max_command_age_ticks": 50,
    "initial_stance_leg": "left",
    # Start once these nodes said they are ready (atrias_msgs/NodeReady) and their subscriptions
    # are seen; comma-separated, "" = start at once. Readers that are not named (a recorder, a
    # topic echo) change nothing.
    "wait_for_nodes": f"{graph.CONTROLLER},{graph.ESTIMATOR}",
    "startup_timeout_s": 120.0,
    # The walk's (background, stone) photo-texture pair, by name (textures.json); "" = drawn from the seed
    "background_texture": "",
    "stone_texture": "",
    # The photo textures that pair is drawn from (atrias_sim.textures.POOLS, POOLS_HELP)
    "texture_pool": "walk",
    # Each picture under a random photometric look (atrias_sim.look.LookRanges: shadows, light,
    # texture scale, exposure, blur, noise), as in the dataset sod-6; false: the neutral look
    "look_randomization": False,
    # Render the near depth camera at each impact (for a reader) and publish it on /camera/near/depth
    # (the estimator's near_camera reads it) with its CameraInfo; false: the torso camera alone, as in the paper.
    "near_camera": True,
    # /clock every this much sim time (rounded to whole ticks; at least every tick), while a reader
    # is matched (a use_sim_time node, a recorder, an echo). Every message of the graph carries its
    # own stamp and no node of it runs a sim-time timer, so 100 Hz serves use_sim_time; across
    # processes each publish costs ~0.1 ms of the 1 ms tick.
    "clock_period_s": 0.01,
    # /tf of the moving frames every this much sim time (and at each impact, whatever it is);
    # 0: at the impacts only. 10 ms is smooth in a viewer and ~1 % of the ticks.
    "tf_period_s": 0.01,
    # The walk's video (atrias_sim.video.WalkVideo: side view, the step's picture, true and
    # predicted landing points) as MP4 here, with a PNG strip beside it; "" = none.
    "video_path": "",
    "video_fps": 20,
}


CATCH_UP_LIMIT_S = 0.002  # free-running: a loop this far behind real time drops the debt


class TickPeriods:
    """Free-running jitter: the period between ticks in a histogram of 10 us bins (the memory
    of a 100,000-step walk is that of a 10-step one), with its percentiles and maximum."""

    BIN_S, BINS = 1e-5, 10_000  # 10 us bins up to 100 ms; longer periods count in the last bin

    def __init__(self):
        self.counts = [0] * self.BINS
        self.total, self.longest, self.last = 0, 0.0, None

    def tick(self, now: float):
        if self.last is not None:
            period = now - self.last
            self.counts[min(int(period / self.BIN_S), self.BINS - 1)] += 1
            self.total += 1
            self.longest = max(self.longest, period)
        self.last = now

    def percentile_ms(self, q: float) -> float:
        """The upper edge of the bin holding the q-th percentile (to 0.01 ms)."""
        wanted, seen = q / 100 * self.total, 0
        for index, count in enumerate(self.counts):
            seen += count
            if seen >= wanted:
                return round((index + 1) * self.BIN_S * 1e3, 3)
        return round(self.longest * 1e3, 3)

    def summary(self) -> dict | None:
        if self.total < 2:
            return None
        return {"p50": self.percentile_ms(50), "p99": self.percentile_ms(99), "max": round(self.longest * 1e3, 3)}


def camera_info(k, header) -> CameraInfo:
    """A pinhole without distortion (the renders have none), in the image's frame and stamp."""
    info = CameraInfo(height=k.height, width=k.width, distortion_model="plumb_bob", d=[0.0] * 5,
                      k=[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
                      r=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                      p=[k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    info.header = header
    return info


def stamp_of(seconds: float) -> Time:
    nanoseconds = int(round(seconds * 1e9))
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


class SimulatorNode(Node):
    def __init__(self, **overrides):
        super().__init__(graph.SIMULATOR)
        for name, default in PARAMETERS.items():
            self.declare_parameter(name, overrides.get(name, default))
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        self.p = p
        if int(p["steps"]) < 1:
            raise ParameterError(f"steps must be at least 1, got {p['steps']}")
        if int(p["max_command_age_ticks"]) < 1:
            raise ParameterError(f"max_command_age_ticks must be at least 1, got {p['max_command_age_ticks']}")
        try:
            terrain = generate(int(p["steps"]) + 2, int(p["seed"]),
                               TerrainConfig(step_length_range=(p["step_length_min"], p["step_length_max"]),
                                             first_side=p["initial_stance_leg"]))
        except TerrainError as error:
            raise ParameterError(f"step_length_min / step_length_max / initial_stance_leg: {error}") from error
        if p["texture_pool"] not in TEXTURE_POOLS:
            raise ParameterError(f"texture_pool must be one of {', '.join(TEXTURE_POOLS)}, got {p['texture_pool']!r}")
        textures = TextureSet(pools=(p["texture_pool"],))
        self.sim = AtriasSimulator(terrain, control_period=float(p["control_period"]), textures=textures)
        try:
            self.scenery = Scenery(self.sim.model, textures, int(p["seed"]), p["background_texture"], p["stone_texture"],
                                   looks=LookRanges() if p["look_randomization"] else None)
        except ValueError as error:  # a texture by name that the pool does not hold
            raise ParameterError(f"background_texture / stone_texture: {error} (texture_pool {p['texture_pool']})") from error
        self.get_logger().info(f"scenery: {self.scenery.background} ground, {self.scenery.stone} stones")
        library = GaitLibrary.load()
        first = terrain.stones[1].x - terrain.stones[0].x
        self.sim.reset(*initial_state(library, first), stance=p["initial_stance_leg"])
        self.camera = TorsoCamera(self.sim.model, self.sim.robot.params.camera)
        self.near_camera = NearDepthCamera(self.sim.model, self.sim.robot.params.near_camera) if p["near_camera"] else None
        self.required_nodes = [name.strip().lstrip("/") for name in str(p["wait_for_nodes"]).split(",") if name.strip()]
        self.pub_clock = self.create_publisher(Clock, graph.CLOCK, graph.STREAM)
        self.pub_joints = self.create_publisher(JointState, graph.JOINT_STATES, graph.STREAM)
        self.pub_image = self.create_publisher(Image, graph.IMAGE, graph.PICTURE)
        self.pub_camera_joints = self.create_publisher(JointState, graph.CAMERA_JOINT_STATES, graph.PICTURE)
        self.pub_info = self.create_publisher(CameraInfo, graph.CAMERA_INFO, graph.PICTURE)
        self.pub_near_depth = self.create_publisher(Image, graph.NEAR_DEPTH, graph.PICTURE)
        self.pub_near_info = self.create_publisher(CameraInfo, graph.NEAR_CAMERA_INFO, graph.PICTURE)
        self.pub_impact = self.create_publisher(ImpactEvent, graph.IMPACT, graph.EVENTS)
        self.pub_truth = self.create_publisher(GroundTruthStep, graph.GROUND_TRUTH, graph.EVENTS)
        self.pub_status = self.create_publisher(String, graph.SIM_STATUS, graph.LATEST)
        # latched, as robot_state_publisher does: viewers (RViz, Foxglove) draw the robot from it
        self.pub_description = self.create_publisher(String, graph.ROBOT_DESCRIPTION, graph.LATEST)
        urdf_text = ROBOT_URDF.read_text()
        self.pub_description.publish(String(data=urdf_text))
        # The frames from the very URDF just published: one source for the model and its /tf.
        self.frames = RobotFrames(UrdfKinematics(urdf_text))
        self.pub_tf = self.create_publisher(TFMessage, graph.TF, graph.TF_DYNAMIC)
        self.pub_tf_static = self.create_publisher(TFMessage, graph.TF_STATIC, graph.TF_LATCHED)
        self.pub_tf_static.publish(self.frames.static_message(stamp_of(0.0)))
        self.clock_every_ticks = max(1, int(round(float(p["clock_period_s"]) / float(p["control_period"]))))
        period = float(p["tf_period_s"])
        self.tf_every_ticks = max(1, int(round(period / float(p["control_period"])))) if period > 0 else 0
        self.pub_markers = self.create_publisher(MarkerArray, graph.MARKERS, graph.SCENE)
        self.next_steps: dict[int, markers.NextStep] = {}  # by step index, for the estimates' markers
        self.published_topics = {pub.topic_name for pub in (self.pub_joints, self.pub_image, self.pub_camera_joints,
                                                            self.pub_info, self.pub_near_depth, self.pub_near_info,
                                                            self.pub_impact, self.pub_truth, self.pub_tf, self.pub_markers)}
        self.create_subscription(JointTorqueCommand, graph.TORQUE, self._on_command, graph.STREAM)
        self.create_subscription(NodeReady, graph.READY, self._on_ready, graph.LATEST_OF_MANY)
        self.create_subscription(ControllerRequest, graph.CONTROLLER_REQUEST, self._on_request, graph.REQUESTS)
        # Only to draw the prediction: the walk never reads it (lockstep stays bit for bit).
        self.create_subscription(StepLengthEstimate, graph.ESTIMATE, self._on_estimate, graph.READER)
        self.video = None
        self.video_error = ""
        if p["video_path"]:
            from atrias_sim.video import WalkVideo

            steps = int(p["steps"])
            try:
                self.video = WalkVideo(self.sim.model, self.camera, p["video_path"], fps=int(p["video_fps"]),
                                       strip_steps=sorted({round(k * (steps - 1) / 7) for k in range(8)}))
            except RuntimeError as error:  # an unwritable path: said, and the walk goes on without
                self.video_error = str(error)
                self.get_logger().error(f"no video: {error}")
        self.tick = 0
        self.command: JointTorqueCommand | None = None
        self._motor_order: dict[tuple, list[int]] = {}  # the commands' joint_names -> MOTOR_JOINTS order
        self.ready: dict[str, NodeReady] = {}
        self.view: tuple | None = None  # the current step's ground truth and picture messages, for a retake
        self.view_taken: View | None = None  # the View those messages came from
        self.halt_reason = ""
        self.retakes = 0
        self.result = {"state": "running", "steps": 0, "reason": ""}
        # Wall time of the loop's parts, summed over the ticks (the result reports them per tick;
        # bench/bench_graph.py prints them): where a tick's time goes.
        self.tick_periods = TickPeriods()  # free-running: from one tick's physics to the next's
        self.late_command_ticks = 0  # free-running: ticks that applied the command of an earlier tick
        self.command_age_max_ticks = 0
        self.tick_seconds = dict.fromkeys(("publish_state", "wait_for_command", "serve_and_pace", "physics",
                                           "tf_and_video"), 0.0)

    # ---- messages -------------------------------------------------------------------------
    def _on_command(self, msg: JointTorqueCommand):
        self.command = msg

    def _on_ready(self, msg: NodeReady):
        self.ready[msg.node_name.lstrip("/")] = msg

    def _on_request(self, msg: ControllerRequest):
        if msg.request == ControllerRequest.HALT:
            self.halt_reason = msg.reason or f"the controller ended the walk before step {msg.step_index}"
        elif msg.request == ControllerRequest.RETAKE and self.view is not None \
                and msg.step_index == self.view[0].step_index:  # not a stale request of an earlier step
            self.get_logger().warning(f"retake for step {msg.step_index}: {msg.reason}")
            self.retakes += 1
            self._retake()

    def _on_estimate(self, msg: StepLengthEstimate):
        step = self.next_steps.get(msg.step_index)
        if step is not None:  # an estimate of a step this walk drew (not a stale one of another graph)
            if self.video is not None:
                self._video_call(self.video.on_estimate, msg.step_index, msg.valid, msg.step_length_m, msg.uncertainty_m)
            self.pub_markers.publish(markers.prediction_markers(step, msg.valid, msg.step_length_m, msg.uncertainty_m,
                                                                msg.header.stamp, msg.status))

    def _publish_tf(self):
        if not self.pub_tf.get_subscription_count():
            return  # nine transforms cost a lockstep walk ~8 % of its time; a viewer or a recorder turns them on
        self.pub_tf.publish(self.frames.moving_message(self.sim.base_pose(), self.sim.hinge_angles(),
                                                       stamp_of(self.sim.time)))

    def _publish_scene(self):
        """The stones, the true point of the step about to start (and the old prediction gone)."""
        step = markers.next_step(self.sim)
        if step is None:
            return
        self.next_steps = {step.step_index: step}
        self.pub_markers.publish(markers.impact_markers(self.sim.window.slots(), step, stamp_of(self.sim.time),
                                                        self.sim.next_stone))

    def _publish_state(self, joints: bool = True):
        """/clock on its period; /joint_states when the controller is to answer this tick."""
        # /clock only while something reads it (a use_sim_time node, a recorder, an echo), as /tf
        clock = self.tick % self.clock_every_ticks == 0 and self.pub_clock.get_subscription_count() > 0
        if not (clock or joints):
            return  # most held-policy ticks publish nothing: no stamp to build
        now = stamp_of(self.sim.time)
        if clock:
            self.pub_clock.publish(Clock(clock=now))
        if joints:
            self.pub_joints.publish(self._joint_state(now))

    def _held_policy(self) -> HeldPolicy | None:
        """The command's held policy, if it has one (hold_ticks > 1); PolicyError if it is malformed."""
        command = self.command
        if command is None or command.hold_ticks <= 1:
            return None
        gain = np.asarray(command.feedback_gain, dtype=float)
        if gain.size != 4 * STATE_SIZE:
            raise PolicyError(f"feedback_gain holds {gain.size} values, not 4 x {STATE_SIZE}")
        names = tuple(command.joint_names)
        order = self._motor_order.get(names)
        if order is None:  # once per naming of the motors (the controller's is the same every tick)
            order = [names.index(name) if name in names else -1 for name in graph.MOTOR_JOINTS]
            if -1 in order:
                raise PolicyError(f"joint_names {list(names)} lack one of {graph.MOTOR_JOINTS}")
            self._motor_order = {names: order}
        return HeldPolicy(tick=int(command.tick), step_index=int(command.step_index), hold_ticks=int(command.hold_ticks),
                          feedforward_torque=np.asarray(command.feedforward_torque, dtype=float)[order],
                          reference_state=np.asarray(command.reference_state, dtype=float),
                          feedback_gain=gain.reshape(4, STATE_SIZE)[order], torque_limit=float(command.torque_limit))

    def _joint_state(self, stamp, state=None) -> JointState:
        positions, velocities, efforts = state if state is not None else self.sim.joint_state()
        msg = JointState(name=graph.JOINT_NAMES)
        msg.position, msg.velocity = graph.float64_sequence(positions), graph.float64_sequence(velocities)
        msg.effort = graph.float64_sequence(efforts)
        msg.header.stamp = stamp
        msg.header.frame_id = ODOM_FRAME  # base_x, base_z are odom coordinates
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
        event.header.frame_id = ODOM_FRAME
        self._publish_tf()  # the pose the picture is taken at, whatever the tf period
        self.pub_impact.publish(event)
        if impact.on_stone:
            self._publish_scene()
            self._publish_view()

    def _finish(self, state: str, reason: str = ""):
        loop_wall = time.monotonic() - self._loop_started if hasattr(self, "_loop_started") else float("nan")
        self.result = {"state": state, "steps": self.sim.step_index, "reason": reason, "retakes": self.retakes,
                       "sim_time_s": self.sim.time,
                       "loop_wall_time_s": loop_wall,
                       "real_time_factor": self.sim.time / loop_wall if loop_wall > 0 else float("nan"),
                       "tick_breakdown_us": {name: round(1e6 * seconds / self.tick, 1) if self.tick else None
                                             for name, seconds in self.tick_seconds.items()}}
        if self.tick_periods.summary() is not None:
            self.result["tick_period_ms"] = self.tick_periods.summary()
        if not bool(self.p["lockstep"]):
            self.result["late_command_ticks"] = self.late_command_ticks
            self.result["command_age_max_ticks"] = self.command_age_max_ticks
        if self.video is not None:
            self._video_call(self.video.close)  # before the status: whoever waits for it finds the file complete
        if self.video_error:
            self.result["video_error"] = self.video_error
        self.pub_status.publish(String(data=json.dumps(self.result)))
        if reason:
            self.get_logger().warning(f"{state}: {reason}")

    def flush(self, timeout_s: float = 2.0) -> bool:
        """Wait until the readers acknowledged the walk's events and its status: a process that
        exits right after publishing them can take unsent samples with it (a finished walk then
        read as one without a status, seen once in a benchmark run)."""
        deadline = time.monotonic() + timeout_s
        acked = True
        for publisher in (self.pub_impact, self.pub_truth, self.pub_status):
            left = max(0.0, deadline - time.monotonic())
            acked &= publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
        return acked

    def close(self):
        """Release the renderers (and finish the video of a walk that was interrupted)."""
        if self.video is not None:
            self._video_call(self.video.close)
        self.camera.close()
        if self.near_camera is not None:
            self.near_camera.close()

    def _video_call(self, method, *args):
        """The video is a by-product: its failure (a full disk, a codec) is said and ends the
        video, never the walk or its result."""
        try:
            method(*args)
        except Exception as error:  # whatever OpenCV, MuJoCo's renderer or the file system raised
            self.video_error = f"{type(error).__name__}: {error}"
            self.get_logger().error(f"the walk's video stopped: {self.video_error}")
            video, self.video = self.video, None
            try:
                video.close()
            except Exception:  # already said above
                pass

    # ---- the loop -------------------------------------------------------------------------
    def _wait_for_command(self, executor) -> bool:
        """Lockstep: spin until this tick's command (computed for this step) came, or a halt."""
        now = time.monotonic()
        deadline, resend = now + float(self.p["command_timeout_s"]), now + float(self.p["resend_after_s"])
        while time.monotonic() < deadline and rclpy.ok() and not self.halt_reason:
            command = self.command
            if command is not None and command.tick == self.tick and command.step_index == self.sim.step_index:
                return True
            if time.monotonic() > resend:
                # A state lost in a late discovery match, or answered for the old step: send it again.
                self._publish_state()
                resend = time.monotonic() + float(self.p["resend_after_s"])
            executor.spin_once(timeout_sec=0.01)
        return False

    def _not_ready(self) -> list[str]:
        """What the walk still waits for: named nodes not ready, or whose subscriptions this node
        does not see yet (empty once the graph is wired)."""
        missing = []
        for name in self.required_nodes:
            ready = self.ready.get(name)
            if ready is None:
                missing.append(f"{name} (not ready)")
                continue
            for topic in set(ready.subscribed_topics) & self.published_topics:
                readers = {f"{info.node_namespace.rstrip('/')}/{info.node_name}".lstrip("/")
                           for info in self.get_subscriptions_info_by_topic(topic)}
                if name not in readers:
                    missing.append(f"{name} (not yet seen on {topic})")
        return missing

    def _disagreeing(self) -> list[str]:
        """Settings of the ready nodes that must be this simulator's: a controller on another
        control period would answer other ticks (lockstep waits for ever), one on another first
        stance leg would read the joints in the wrong order."""
        said = []
        for name in self.required_nodes:
            ready = self.ready[name]
            if ready.control_period_s > 0 and abs(ready.control_period_s - float(self.p["control_period"])) > 1e-12:
                said.append(f"{name} runs a {ready.control_period_s} s control_period, this simulator "
                            f"{self.p['control_period']} s")
            if ready.initial_stance_leg and ready.initial_stance_leg != self.p["initial_stance_leg"]:
                said.append(f"{name} starts on the {ready.initial_stance_leg} leg (initial_stance_leg), "
                            f"this simulator on the {self.p['initial_stance_leg']}")
        return said

    def _wait_for_graph(self, executor) -> bool:
        deadline = time.monotonic() + float(self.p["startup_timeout_s"])
        while time.monotonic() < deadline and rclpy.ok():
            if not self._not_ready():
                return True
            executor.spin_once(timeout_sec=0.05)
        return False

    def _publish_view(self):
        """The ground truth and the picture of the step about to start (step 0: standing on stone 0)."""
        # Each camera renders for a reader (the estimator, a recorder, a viewer) or the video, as /tf
        # and /clock publish: a truth-mode walk reads no picture, and its two renders were ~12 ms a
        # step. A reader counts once discovered (the graph, as the start-up check sees the named
        # nodes) or matched; step 0's pictures are taken whatever (a reader not yet discovered gets
        # them from the transient-local history); free-running renders always (a late reader's
        # retake would come after the robot moved on).
        always = not bool(self.p["lockstep"]) or self.sim.step_index == 0
        torso = always or self.video is not None or self._has_reader(self.pub_image)
        near = self.near_camera is not None and (always or self._has_reader(self.pub_near_depth))
        view = take_view(self.sim, self.scenery, self.camera if torso else None, self.near_camera if near else None)
        if view is None:
            return
        self._set_view(view)
        if self.video is not None and view.step_index in self.next_steps:
            self._video_call(self.video.on_view, view.image, self.next_steps[view.step_index], self.sim.data)
        self._publish_picture()

    def _has_reader(self, publisher) -> bool:
        return publisher.get_subscription_count() > 0 or self.count_subscribers(publisher.topic_name) > 0

    def _set_view(self, view: View):
        """The view's messages, kept for a retake."""
        now = stamp_of(view.time_s)
        truth = GroundTruthStep(step_index=view.step_index, step_length_m=view.step_length_m,
                                camera_to_stone_m=view.camera_to_stone_m, camera_offset_m=view.camera_offset_m,
                                next_stone_index=view.next_stone_index)
        truth.header.stamp, truth.header.frame_id = now, ODOM_FRAME
        # the cameras' CameraInfo whether or not they rendered (it costs no render)
        img = near = near_info = None
        info = camera_info(self.camera.intrinsics, Header(stamp=now, frame_id=CAMERA_OPTICAL_FRAME))
        if view.image is not None:
            image = view.image
            img = Image(height=image.shape[0], width=image.shape[1], encoding="rgb8", is_bigendian=0,
                        step=image.shape[1] * 3, data=image.tobytes())
            img.header = Header(stamp=now, frame_id=CAMERA_OPTICAL_FRAME)
        joints = self._joint_state(now, (view.joint_positions, view.joint_velocities, view.joint_efforts))
        if self.near_camera is not None:
            near_info = camera_info(self.near_camera.intrinsics, Header(stamp=now, frame_id=NEAR_CAMERA_OPTICAL_FRAME))
        if view.near_depth is not None:
            depth = view.near_depth
            near = Image(height=depth.shape[0], width=depth.shape[1], encoding="32FC1", is_bigendian=0,
                         step=depth.shape[1] * 4, data=depth.astype("<f4").tobytes())
            near.header = Header(stamp=now, frame_id=NEAR_CAMERA_OPTICAL_FRAME)
        self.view_taken = view
        self.view = (truth, info, near_info, near, joints, img)

    def _retake(self):
        """A retake's pictures: the view again, with the pictures it was taken without (no reader
        then; one now) rendered, if the walk still stands at the view (lockstep)."""
        view = self.view_taken  # set with self.view, which the retake request checked
        lacks = view.image is None or (self.near_camera is not None and view.near_depth is None)
        if lacks:
            try:
                self._set_view(render_pictures(view, self.sim, self.scenery, self.camera, self.near_camera))
            except ValueError as error:
                self.get_logger().warning(f"retake of step {view.step_index} without its pictures: {error}")
        self._publish_picture()

    def _publish_picture(self):
        # the near depth before the joint state and the image: the estimator pairs on those two
        for publisher, message in zip((self.pub_truth, self.pub_info, self.pub_near_info, self.pub_near_depth,
                                       self.pub_camera_joints, self.pub_image), self.view):
            if message is not None:
                publisher.publish(message)

    def run(self, executor) -> dict:
        """Step until the walk ends (all steps, a fall, or the controller went silent)."""
        if not self._wait_for_graph(executor):
            self._finish("aborted", f"the graph was not ready within {self.p['startup_timeout_s']} s: "
                                    + ", ".join(self._not_ready()))
            return self.result
        if disagreeing := self._disagreeing():
            self._finish("aborted", "; ".join(disagreeing) + ": give both the same")
            return self.result
        self._loop_started = time.monotonic()  # the real-time factor excludes start-up
        self._publish_state()
        self._publish_tf()
        self._publish_scene()
        self._publish_view()
        lockstep = bool(self.p["lockstep"])
        steps = int(self.p["steps"])
        if not lockstep and not self._wait_for_command(executor):
            # A robot stands until its controller has a first command: free-running starts then.
            self._finish("stopped" if self.halt_reason else "aborted",
                         self.halt_reason or f"no first torque command within {self.p['command_timeout_s']} s")
            return self.result
        wall_start = time.monotonic()
        self._loop_started = wall_start  # the real-time factor excludes the wait for the first command
        first = True
        spent = self.tick_seconds
        clock = time.perf_counter
        context_ok = self.context.ok
        policy = None  # lockstep: the held policy of the last command, while it covers the tick
        while True:
            t0 = clock()
            held = lockstep and policy is not None and policy.covers(self.tick, self.sim.step_index)
            if not context_ok():  # the node's context: rclpy.ok() looks the default one up each time
                break
            if not first:
                self._publish_state(joints=not held)
            first = False
            t1 = clock()
            spent["publish_state"] += t1 - t0
            if held:
                pass  # the controller answered this tick already, with its policy
            elif lockstep:
                if not self._wait_for_command(executor):
                    if self.halt_reason:
                        self._finish("stopped", self.halt_reason)
                    else:
                        self._finish("aborted", f"no torque command for tick {self.tick} (step {self.sim.step_index}) "
                                                f"within {self.p['command_timeout_s']} s")
                    break
            else:
                # Serve callbacks until the tick is due (at least one; in one process the
                # controller's and estimator's run here too): the wait is spent serving, not sleeping.
                target = wall_start + self.sim.time / float(self.p["real_time_factor"])
                executor.spin_once(timeout_sec=0.0)
                while (remaining := target - time.monotonic()) > 0:
                    executor.spin_once(timeout_sec=remaining)
                if remaining < -CATCH_UP_LIMIT_S:
                    # Behind (an impact's picture, a slow callback): the physics waited too, so go
                    # on from here rather than run the missed ticks back to back on stale commands.
                    wall_start -= remaining
                if self.halt_reason:
                    self._finish("stopped", self.halt_reason)
                    break
            t2 = clock()
            spent["wait_for_command" if lockstep else "serve_and_pace"] += t2 - t1
            if not lockstep:
                self.tick_periods.tick(t2)
                if self.command is not None and (age := self.tick - int(self.command.tick)) > 0:
                    self.late_command_ticks += 1  # the last command is held
                    self.command_age_max_ticks = max(self.command_age_max_ticks, age)
                    if age > int(self.p["max_command_age_ticks"]):
                        self._finish("aborted", f"the last torque command is {age} ticks old (for tick "
                                                f"{self.command.tick}, now {self.tick}): more than max_command_age_ticks "
                                                f"{self.p['max_command_age_ticks']}, the controller is silent")
                        break
            if self.command is not None:
                try:
                    if lockstep and not held:
                        policy = self._held_policy()
                    if held or policy is not None:
                        self.sim.set_motor_torque(policy.torque_at(self.sim.pinned_vector()))
                    else:
                        self.sim.set_motor_torque(graph.by_name(self.command.joint_names, self.command.motor_torque,
                                                                graph.MOTOR_JOINTS))
                except ValueError as error:  # PolicyError is one
                    self._finish("aborted", f"unusable torque command for tick {self.tick}: {error}")
                    break
            event = self.sim.step()
            self.tick += 1
            t3 = clock()
            spent["physics"] += t3 - t2
            if self.video is not None:
                self._video_call(self.video.on_tick, self.sim)
            if self.tf_every_ticks and self.tick % self.tf_every_ticks == 0 and not isinstance(event, Impact):
                self._publish_tf()  # an impact publishes its own
            if isinstance(event, Fall):
                self._finish("fell", event.reason)
                break
            spent["tf_and_video"] += clock() - t3
            if isinstance(event, Impact):
                self._publish_impact(event)
                if not event.on_stone:
                    self._finish("fell", f"step {event.step_index}: foot missed stone {event.target_stone_index}")
                    break
                if self.sim.step_index >= steps:
                    self._finish("finished")
                    break
        return self.result


def main(args=None):
    rclpy.init(args=args)
    node = make_or_exit(SimulatorNode)
    executor = make_executor()
    executor.add_node(node)
    aborted = False
    try:
        result = node.run(executor)
        node.get_logger().info(json.dumps(result))
        # a walk that could not run (graph not ready, a silent or mismatched controller) is an
        # error for a script; finished, fell and stopped are the walk's outcomes
        aborted = result.get("state") == "aborted"
        if not node.flush():
            node.get_logger().warning("a reader did not acknowledge the walk's last events within 2 s")
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # Ctrl-C, or the walk entrypoint terminating its child processes
    except RuntimeError:  # RCLError: the signal shut the context down between waits
        if rclpy.ok():
            raise
    finally:
        node.close()
        node.destroy_node()
        rclpy.try_shutdown()
    if aborted:
        sys.exit(1)


if __name__ == "__main__":
    main()
