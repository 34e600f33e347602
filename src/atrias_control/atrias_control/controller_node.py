"""Controller node: joint states in, motor torques out, one command per tick.

At each impact it selects the gait for the next step from the gait library: in `perception`
mode from the step-length estimate, in `truth` mode from the ground truth (the paper's
"without perception" baseline). It holds the first command of a step until the step length is
known, so in lockstep the simulator waits too; after `estimate_timeout_s` (wall time) it falls
back to repeating the last commanded step length and counts the fallback.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from atrias_control.controller import IOLinearizingController, NonFiniteInput
from atrias_control.gaits.library import GaitLibrary
from atrias_control.node_main import spin_node
from atrias_msgs.msg import GroundTruthStep, ImpactEvent, JointTorqueCommand, StepLengthEstimate

# ---- interface: topics, QoS, parameters ------------------------------------------------------
TOPIC_JOINT_STATES = "/joint_states"
TOPIC_IMPACT = "/atrias/impact"
TOPIC_ESTIMATE = "/atrias/step_length_estimate"
TOPIC_GROUND_TRUTH = "/atrias/ground_truth"
TOPIC_TORQUE = "/atrias/joint_torque_command"
TOPIC_REPORT = "/atrias/controller_report"
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
PARAMETERS = {
    "mode": "perception",  # or "truth"
    "control_period": 0.001,
    "estimate_timeout_s": 2.0,
    "footstep_correction": True,
    "initial_stance_leg": "left",
    "initial_step_length": 0.65,  # used for the very first step (before any image)
}
MOTOR_NAMES = ["left_motor_a", "left_motor_b", "right_motor_a", "right_motor_b"]
BASE = 3  # joint state layout: base_x, base_z, base_pitch, left a, left b, right a, right b


class ControllerNode(Node):
    def __init__(self, **overrides):
        super().__init__("atrias_controller")
        for name, default in PARAMETERS.items():
            self.declare_parameter(name, overrides.get(name, default))
        self.p = {name: self.get_parameter(name).value for name in PARAMETERS}
        if self.p["mode"] not in ("perception", "truth"):
            raise ValueError(f"mode must be 'perception' or 'truth', got {self.p['mode']!r}")
        self.library = GaitLibrary.load()
        self.controller = IOLinearizingController(self.library, footstep_correction=bool(self.p["footstep_correction"]))
        self.stance = self.p["initial_stance_leg"]
        self.first_step_pending = True  # step 0 waits for its own image / ground truth too
        self.pub_torque = self.create_publisher(JointTorqueCommand, TOPIC_TORQUE, RELIABLE)
        self.pub_report = self.create_publisher(String, TOPIC_REPORT, QoSProfile(depth=10))
        # Impact before joint states: when both are ready the executor serves them in creation
        # order, and the first state after an impact must see the new step.
        self.create_subscription(ImpactEvent, TOPIC_IMPACT, self._on_impact, RELIABLE)
        self.create_subscription(StepLengthEstimate, TOPIC_ESTIMATE, self._on_estimate, RELIABLE)
        self.create_subscription(GroundTruthStep, TOPIC_GROUND_TRUTH, self._on_truth, RELIABLE)
        self.create_subscription(JointState, TOPIC_JOINT_STATES, self._on_joint_state, RELIABLE)
        # Watchdog for a missing estimate, on the wall clock: with use_sim_time a sim-time timer
        # would never fire while the lockstep simulator waits for us.
        self.create_timer(0.05, self._check_timeout, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.pending_impact: ImpactEvent | None = None
        self.pending_state: JointState | None = None
        self.pending_since = 0.0
        self.estimates: dict[int, StepLengthEstimate] = {}
        self.truths: dict[int, GroundTruthStep] = {}
        self.counters = {"fallbacks": 0, "invalid_estimates": 0, "late_estimates": 0, "clamped": 0, "steps": 0}

    # ---- step-length inputs -----------------------------------------------------------------
    def _on_estimate(self, msg: StepLengthEstimate):
        if not msg.valid or not math.isfinite(msg.step_length_m):
            self.counters["invalid_estimates"] += 1
            self.get_logger().warning(f"invalid estimate for step {msg.step_index}: {msg.status}")
        self.estimates[msg.step_index] = msg
        self._try_start_step()

    def _on_truth(self, msg: GroundTruthStep):
        self.truths[msg.step_index] = msg
        self._try_start_step()

    def _on_impact(self, msg: ImpactEvent):
        self.pending_impact = msg
        self.pending_since = time.monotonic()
        self.controller.record_touchdown(msg.step_length_actual_m)

    def _desired_step_length(self, step_index: int):
        if self.p["mode"] == "truth":
            truth = self.truths.get(step_index)
            return None if truth is None else truth.step_length_m
        estimate = self.estimates.get(step_index)
        if estimate is None:
            return None
        if not estimate.valid or not math.isfinite(estimate.step_length_m):
            return math.nan  # known to be unusable: fall back at once
        return estimate.step_length_m

    # ---- joint states -> torque -------------------------------------------------------------
    def _pinned_state(self, msg: JointState, stance: str):
        q, dq = np.asarray(msg.position), np.asarray(msg.velocity)
        legs = {"left": (BASE, BASE + 1), "right": (BASE + 2, BASE + 3)}
        swing = "right" if stance == "left" else "left"
        order = [2, *legs[stance], *legs[swing]]
        return q[order], dq[order]

    def _on_joint_state(self, msg: JointState):
        if self.first_step_pending:
            self.pending_state = msg
            if not self.pending_since:
                self.pending_since = time.monotonic()
            self._try_first_step()
            return
        if self.pending_impact is not None:
            self.pending_state = msg
            self._try_start_step()
            return
        self._command(msg)

    def _try_first_step(self, fallback: bool = False):
        state = self.pending_state
        desired = self._desired_step_length(0)
        if state is None or (desired is None and not fallback):
            return
        if desired is None or not math.isfinite(desired):
            self.counters["fallbacks"] += 1
            desired = float(self.p["initial_step_length"])
        # The simulator starts on the orbit of a step equal to the first one.
        self.controller.start_step(desired, desired)
        self.first_step_pending = False
        self.pending_state = None
        self.pending_since = 0.0
        self._command(state)

    def _try_start_step(self, fallback: bool = False):
        if self.first_step_pending:
            self._try_first_step(fallback)
            return
        impact, state = self.pending_impact, self.pending_state
        if impact is None or state is None:
            return
        step_index = impact.step_index + 1
        desired = self._desired_step_length(step_index)
        if desired is None and not fallback:
            return  # wait for the estimate (the simulator waits for our command)
        if desired is None or not math.isfinite(desired):
            self.counters["fallbacks"] += 1
            desired = self.controller.commanded_step_length
            self.get_logger().warning(f"step {step_index}: no usable step length, repeating {desired:.3f} m")
        # The state at the impact tick, in the old stance order, through the rigid impact map.
        q_pre, dq_pre = self._pinned_state(state, self.stance)
        q_plus, dq_plus, _, _ = self.controller.model.impact(q_pre, dq_pre)
        self.stance = "left" if impact.stance_leg == ImpactEvent.LEFT else "right"
        before = self.library.clamp_count
        self.controller.start_step(impact.step_length_actual_m, desired, q_plus, dq_plus)
        self.counters["clamped"] += self.library.clamp_count - before
        self.counters["steps"] += 1
        self.pending_impact = self.pending_state = None
        self.estimates.pop(step_index, None)
        self.truths.pop(step_index, None)
        self.pub_report.publish(String(data=json.dumps({"step_index": step_index, "commanded_step_length_m":
                                                        self.controller.commanded_step_length, **self.counters})))
        self._command(state)

    def _check_timeout(self):
        if (self.pending_impact is not None or self.first_step_pending) and self.pending_state is not None:
            if time.monotonic() - self.pending_since > float(self.p["estimate_timeout_s"]):
                self.counters["late_estimates"] += 1
                self._try_start_step(fallback=True)

    def _command(self, msg: JointState):
        q5, dq5 = self._pinned_state(msg, self.stance)
        try:
            out = self.controller.compute(q5, dq5)
            stance_swing = out.torque
        except NonFiniteInput as error:
            self.get_logger().error(f"non-finite joint state, commanding zero torque: {error}")
            stance_swing = np.zeros(4)
        left, right = (stance_swing[:2], stance_swing[2:]) if self.stance == "left" else (stance_swing[2:], stance_swing[:2])
        cmd = JointTorqueCommand(tick=int(round((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
                                                / float(self.p["control_period"]))),
                                 joint_names=MOTOR_NAMES, motor_torque=[float(v) for v in (*left, *right)])
        cmd.header.stamp = msg.header.stamp
        self.pub_torque.publish(cmd)


def main(args=None):
    spin_node(ControllerNode, args)


if __name__ == "__main__":
    main()
