"""Controller node: joint states in, motor torques out, one command per tick (or, with
`policy_ticks` > 1, a policy the simulator holds for that many ticks: atrias_control.policy).

At each impact it selects the gait for the next step from the gait library: in `perception`
mode from the step-length estimate, in `truth` mode from the ground truth (the paper's
"without perception" baseline). It holds the first command of a step until the step length is
known, so in lockstep the simulator waits too. It never steps on a guess: when the step length
is invalid, or has not come within `estimate_timeout_s` (wall time), it asks the simulator to
take the picture again, and after `max_retakes` it asks it to end the walk (`StepStarter`).

Which step a message belongs to travels with it, as its stamp: a step's impact, picture,
estimate, ground truth and first joint state all carry the sim time of the impact, and each
command names the step it was computed for, so the simulator can refuse one computed before
the controller heard of an impact (topics promise no order between them).
"""

from __future__ import annotations

import json
import math
import time
from collections import OrderedDict

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from atrias_control.controller import NonFiniteInput
from atrias_control.gaits.library import GaitLibrary
from atrias_control.node_main import ParameterError, spin_node
from atrias_control.policy import DEFAULT_HOLD_TICKS, hold_policy
from atrias_control.stepping import HALT, StepStarter
from atrias_interfaces import graph
from atrias_interfaces.joints import stance_swing_to_motors
from atrias_msgs.msg import ControllerRequest, GroundTruthStep, ImpactEvent, JointTorqueCommand, NodeReady, StepLengthEstimate

# ---- interface: topics and QoS in atrias_interfaces.graph; parameters -------------------------
# The defaults, also in config/controller.yaml (a test holds the two equal).
PARAMETERS = {
    "mode": "perception",  # or "truth"
    "control_period": 0.001,
    "estimate_timeout_s": 2.0,  # wall time a step waits for its step length before a retake
    "max_retakes": 2,  # then the walk ends before the step, reason "no estimate"
    # "transient_local" (this graph's estimator keeps its estimates); "volatile" for an estimator
    # that keeps none (a transient-local reader does not match a volatile publisher)
    "estimate_durability": "transient_local",
    "footstep_correction": True,
    "initial_stance_leg": "left",
    # Free-running (the simulator does not wait): start each step at its impact on the last step
    # length asked for and switch to the step's own gait when its step length comes. Lockstep: off (the
    # simulator waits, so every step starts on its own gait).
    "provisional_start": False,
    # Lockstep: answer a joint state with the law's first-order expansion about it, held for this
    # many ticks (atrias_control.policy; the simulator publishes the next state when it runs out).
    # 1: a torque for the tick, the law every tick. With provisional_start (free-running, where the
    # simulator applies the latest command and never waits) the controller sends torques only.
    "policy_ticks": DEFAULT_HOLD_TICKS,
}
SUBSCRIBED = [graph.IMPACT, graph.ESTIMATE, graph.GROUND_TRUTH, graph.JOINT_STATES]
EMPTY_SEQUENCE = graph.float64_sequence([])
# Free-running: a step starts on its picture's second look at the next step's stone when that look
# is at least this certain (the estimator's own limit for a step, estimator.MAX_USABLE_SIGMA_M)
PROVISIONAL_LOOK_SIGMA_M = 0.04
# ... and when its picture saw its own next stone (the estimate's picture_saw_next_stone): after a
# hidden or read-past one the fusion takes the previous picture's look (or a stone map's), and after
# the near camera's veto or fill the torso camera read another stone or none: that second look is
# of a stone too far, or of nothing.
RECENT_STATES = 200  # joint states kept by stamp (free-running: the impact may come a few ticks late)


def second_look_usable(picture_saw_next_stone: bool, next_but_one_sigma_m: float) -> bool:
    """Whether an estimate's second look may start the next step (free-running); a sigma of 0 is
    the message's default: an estimator without a second look."""
    return picture_saw_next_stone and 0.0 < next_but_one_sigma_m <= PROVISIONAL_LOOK_SIGMA_M


def stamp_key(stamp) -> tuple[int, int]:
    return (stamp.sec, stamp.nanosec)


class ControllerNode(Node):
    def __init__(self, **overrides):
        super().__init__(graph.CONTROLLER)
        for name, default in PARAMETERS.items():
            self.declare_parameter(name, overrides.get(name, default))
        self.p = {name: self.get_parameter(name).value for name in PARAMETERS}
        if self.p["mode"] not in ("perception", "truth"):
            raise ParameterError(f"mode must be 'perception' or 'truth', got {self.p['mode']!r}")
        if int(self.p["policy_ticks"]) < 1:
            raise ParameterError(f"policy_ticks must be at least 1, got {self.p['policy_ticks']}")
        self.library = GaitLibrary.load()
        self.starter = StepStarter(self.library, footstep_correction=bool(self.p["footstep_correction"]),
                                   max_retakes=int(self.p["max_retakes"]))
        self.controller = self.starter.controller
        self.hold_ticks = 1 if bool(self.p["provisional_start"]) else int(self.p["policy_ticks"])
        if self.hold_ticks > 1:
            self.controller.prepare_gain()  # before the node says it is ready
        self.counters = self.starter.counters
        self.stance = self.p["initial_stance_leg"]
        self.step_index = 0  # the step being walked, or waiting for its step length
        self.started = False  # has its gait been selected?
        self.provisional = False  # started on a provisional step length, waiting for its own
        # the step's picture's second look, from the step's stance toe [m]: the next step's provisional start
        self.look_ahead = math.nan
        self.halted = False
        self.last_state: JointState | None = None
        self.recent_states: OrderedDict[tuple[int, int], JointState] = OrderedDict()  # by stamp
        self.step_stamp = (0, 0)  # the stamp of the step's impact (0 for step 0)
        self.pending_since = 0.0  # wall time the step began to wait for its step length
        # Everything per step is keyed by the step's stamp: its impact, its picture, its estimate
        # and its ground truth all carry the sim time of the impact (0 for step 0).
        self.impacts: dict[tuple[int, int], ImpactEvent] = {}
        self.estimates: dict[tuple[int, int], StepLengthEstimate] = {}
        self.truths: dict[tuple[int, int], GroundTruthStep] = {}
        self.pub_torque = self.create_publisher(JointTorqueCommand, graph.TORQUE, graph.STREAM)
        self._torque_command = JointTorqueCommand(joint_names=graph.MOTOR_JOINTS)
        self.pub_report = self.create_publisher(String, graph.CONTROLLER_REPORT, graph.LATEST)
        self.pub_request = self.create_publisher(ControllerRequest, graph.CONTROLLER_REQUEST, graph.REQUESTS)
        self.pub_ready = self.create_publisher(NodeReady, graph.READY, graph.LATEST)
        # Volatile readers: the simulator starts only once it sees them, and a lingering simulator of
        # an earlier walk must not hand this one its history.
        self.create_subscription(ImpactEvent, graph.IMPACT, self._on_impact, graph.READER)
        durability = str(self.p["estimate_durability"])
        if durability not in ("transient_local", "volatile"):
            raise ParameterError(f"estimate_durability must be 'transient_local' or 'volatile', got {durability!r}")
        # transient local: an estimate published before the estimator's writer matched this reader
        # (the simulator checks only its own links) still comes
        self.create_subscription(StepLengthEstimate, graph.ESTIMATE, self._on_estimate,
                                 graph.ESTIMATES if durability == "transient_local" else graph.READER)
        self.create_subscription(GroundTruthStep, graph.GROUND_TRUTH, self._on_truth, graph.READER)
        self.create_subscription(JointState, graph.JOINT_STATES, self._on_joint_state, graph.STREAM)
        # Watchdog for a missing step length, on the wall clock: with use_sim_time a sim-time
        # timer would never fire while the lockstep simulator waits for us.
        self.create_timer(0.05, self._check_timeout, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.pub_ready.publish(NodeReady(node_name=self.get_fully_qualified_name(), role="controller",
                                         subscribed_topics=SUBSCRIBED, control_period_s=float(self.p["control_period"]),
                                         initial_stance_leg=str(self.p["initial_stance_leg"])))

    # ---- step inputs ------------------------------------------------------------------------
    def _on_estimate(self, msg: StepLengthEstimate):
        self.estimates[stamp_key(msg.header.stamp)] = msg
        self._try_start_step()

    def _on_truth(self, msg: GroundTruthStep):
        self.truths[stamp_key(msg.header.stamp)] = msg
        self._try_start_step()

    def _on_impact(self, msg: ImpactEvent):
        if msg.step_index != self.step_index:
            return  # not the end of the step being walked (another walk's, or a duplicate)
        key = stamp_key(msg.header.stamp)
        self.impacts[key] = msg
        if self.started and not self.halted and key in self.recent_states:
            # The state of the impact tick came before its impact (two topics, no promised order)
            # and was answered for the old step (lockstep refuses that): the step starts now.
            self._next_step(msg)
            self._try_start_step()

    def _step_length(self, stamp: tuple[int, int]):
        """(value, why not) for the step stamped `stamp`: None while nothing came, NaN if unusable."""
        if self.p["mode"] == "truth":
            truth = self.truths.get(stamp)
            return (None, "no ground truth") if truth is None else (truth.step_length_m, "")
        estimate = self.estimates.get(stamp)
        if estimate is None:
            return None, "no estimate"
        if not estimate.valid or not math.isfinite(estimate.step_length_m):
            return math.nan, f"invalid estimate: {estimate.status}"
        return estimate.step_length_m, ""

    # ---- joint states -> torque -------------------------------------------------------------
    def _pinned_state(self, msg: JointState, stance: str):
        q, dq = graph.joint_vectors(msg, graph.floating_order(stance))
        return q[2:], dq[2:]

    def _on_joint_state(self, msg: JointState):
        if self.halted:
            return
        key = stamp_key(msg.header.stamp)
        self.last_state = self.recent_states[key] = msg
        while len(self.recent_states) > RECENT_STATES:
            self.recent_states.popitem(last=False)
        if self.started and key in self.impacts:
            self._next_step(self.impacts[key])  # the state at an impact is the next step's first
        if self.started:
            self._command(msg)
            return
        if not self.pending_since:
            self.pending_since = time.monotonic()
        self._try_start_step()

    def _next_step(self, impact: ImpactEvent):
        self.step_index = impact.step_index + 1
        self.step_stamp = stamp_key(impact.header.stamp)
        self.started = False
        self.provisional = False
        self.pending_since = time.monotonic()
        self.controller.record_touchdown(impact.step_length_actual_m)

    def _try_start_step(self, timed_out: bool = False):
        """Start the step once its step length (keyed by the step's stamp) is known. The impact
        map takes the state of the impact tick; the first command answers the latest state (the
        same one in lockstep, where the simulator waits)."""
        key = self.step_stamp
        if self.halted or (self.started and not self.provisional):
            return
        if self.provisional:  # the impact's state was kept: recent_states may have moved on since
            desired, why = self._step_length(key)
            if desired is None:
                return  # walk on the provisional gait (to the next impact, if need be)
            if not math.isfinite(desired):
                self._without_step_length(key, why, late=False)  # counted, retaken; it walks on meanwhile
                return
            self.starter.switch(self.impacts[key].step_length_actual_m, desired, *self.impact_state)
            self.provisional = False
            self._remember_look_ahead(key)
            self._forget_up_to(key)
            self._publish_report()
            return
        state = self.recent_states.get(key)
        if state is None:
            return
        desired, why = self._step_length(key)
        if desired is None and not timed_out:
            if bool(self.p["provisional_start"]) and self.step_index > 0:
                self._start_provisionally(key, state)
            return  # wait (the lockstep simulator waits for our command)
        if desired is None or not math.isfinite(desired):
            self._without_step_length(key, why, late=desired is None)
            return
        if self.step_index == 0:
            self.starter.first_step(desired)
        else:
            impact = self.impacts.pop(key)
            # The state at the impact tick, in the old stance order, through the rigid impact map.
            q_pre, dq_pre = self._pinned_state(state, self.stance)
            self.stance = "left" if impact.stance_leg == ImpactEvent.LEFT else "right"
            self.starter.start(impact.step_length_actual_m, desired, q_pre, dq_pre)
        self.started = True
        self.pending_since = 0.0
        self._remember_look_ahead(key)
        self._forget_up_to(key)
        self._publish_report()
        self._command(self.last_state)

    def _start_provisionally(self, key, state):
        impact = self.impacts[key]  # kept: the switch needs its step length
        self.impact_state = self._pinned_state(state, self.stance)  # old stance order, as start() takes it
        self.stance = "left" if impact.stance_leg == ImpactEvent.LEFT else "right"
        # the previous picture saw this step's stone (its second look): start near its gait, so the
        # switch when this step's own estimate comes is a small one
        step_length, self.look_ahead = self.look_ahead - impact.step_length_actual_m, math.nan
        if not step_length > 0:
            step_length = math.nan  # no stone ahead of the toe: the last step length asked for
        self.starter.start_provisional(impact.step_length_actual_m, *self.impact_state, step_length=step_length)
        self.started = self.provisional = True
        self._publish_report()
        self._command(self.last_state)

    def _remember_look_ahead(self, key):
        """The step's estimate's look at the stone after its target, from the step's stance toe."""
        estimate = self.estimates.get(key) if self.p["mode"] == "perception" else None
        self.look_ahead = math.nan
        # a sigma of 0 is the message's default: an estimator without a second look
        if estimate is not None and second_look_usable(estimate.picture_saw_next_stone, estimate.next_but_one_uncertainty_m):
            self.look_ahead = estimate.camera_offset_m + estimate.next_but_one_camera_to_stone_m  # NaN stays NaN

    def _forget_up_to(self, key):
        """What belongs to this step or an earlier one is done with (late answers, retakes)."""
        for table in (self.estimates, self.truths, self.impacts):
            for stale in [k for k in table if k <= key]:
                del table[stale]

    def _without_step_length(self, key, why: str, late: bool):
        action, reason = self.starter.without_step_length(self.step_index, why, late)
        self.get_logger().warning(reason)
        request = ControllerRequest(step_index=self.step_index, reason=reason,
                                    request=ControllerRequest.HALT if action == HALT else ControllerRequest.RETAKE)
        request.header.stamp = Time(sec=key[0], nanosec=key[1])  # the step's stamp
        self.estimates.pop(key, None)  # wait for the retake's answer
        self.pending_since = time.monotonic()
        self.halted = action == HALT
        self._publish_report(reason)
        self.pub_request.publish(request)

    def _check_timeout(self):
        if not self.started and not self.halted and self.pending_since:
            if time.monotonic() - self.pending_since > float(self.p["estimate_timeout_s"]):
                self._try_start_step(timed_out=True)

    def _publish_report(self, note: str = ""):
        report = self.starter.report(self.step_index)
        if note:
            report["note"] = note
        self.pub_report.publish(String(data=json.dumps(report)))

    def _command(self, msg: JointState):
        tick = int(round((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9) / float(self.p["control_period"])))
        hold = self.hold_ticks
        policy = None
        try:
            q5, dq5 = self._pinned_state(msg, self.stance)
            if hold > 1:
                policy = hold_policy(self.controller, q5, dq5, self.stance, tick, self.step_index, hold)
                motor_torque = policy.torque(q5, dq5)
            else:
                motor_torque = stance_swing_to_motors(self.controller.compute(q5, dq5).torque, self.stance)
        except (NonFiniteInput, ValueError) as error:  # PolicyError is one
            self.get_logger().error(f"unusable joint state, commanding zero torque: {error}")
            motor_torque, policy = np.zeros(4), None
        # One message refilled every time (publish serializes it at once): its names are set once,
        # and every other field is written below, the policy's emptied when there is none.
        cmd = self._torque_command
        cmd.tick, cmd.step_index = tick, self.step_index
        cmd.motor_torque = graph.float64_sequence(motor_torque)
        if policy is not None:
            cmd.hold_ticks = policy.hold_ticks
            cmd.feedforward_torque = graph.float64_sequence(policy.feedforward_torque)
            cmd.reference_state = graph.float64_sequence(policy.reference_state)
            cmd.feedback_gain = graph.float64_sequence(policy.feedback_gain.ravel())
            cmd.torque_limit = policy.torque_limit
        else:
            cmd.hold_ticks = 0
            cmd.feedforward_torque = cmd.reference_state = cmd.feedback_gain = EMPTY_SEQUENCE
            cmd.torque_limit = 0.0
        cmd.header.stamp = msg.header.stamp
        self.pub_torque.publish(cmd)


def main(args=None):
    spin_node(ControllerNode, args)


if __name__ == "__main__":
    main()
