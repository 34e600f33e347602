"""The ROS 2 node graph: real nodes spun in-process over real DDS (no mocks)."""

import math
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, JointState

from atrias_interfaces import graph as interface
from atrias_msgs.msg import ControllerRequest, GroundTruthStep, ImpactEvent, JointTorqueCommand, StepLengthEstimate

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def spin_until(executor, predicate, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    return predicate()


def start_state_joint_message(stance="left"):
    """A JointState of the robot standing on the 0.6 m orbit's start (left stance)."""
    from atrias_control.gaits.library import GaitLibrary
    from atrias_description.model import default_model

    q5, dq5 = GaitLibrary.load().start_state(0.6, 0.6)
    q7, dq7 = (np.asarray(v).ravel() for v in default_model().lift(q5, dq5))
    msg = JointState(name=["base_x", "base_z", "base_pitch", "left_motor_a", "left_motor_b", "right_motor_a",
                           "right_motor_b"], position=q7.tolist(), velocity=dq7.tolist())
    msg.header.stamp.sec = 0
    return msg, q5, dq5


def rendered_image():
    from atrias_perception.dataset import SceneRenderer

    image, scene = SceneRenderer().sample(seed=99, index=0)
    return image, scene


def image_message(array, encoding="rgb8"):
    msg = Image(height=array.shape[0], width=array.shape[1], encoding=encoding, step=array.shape[1] * 3,
                data=array.tobytes())
    return msg


def controller_under_test(graph, **params):
    """A ControllerNode in the graph, a recorder of its commands and a joint-state publisher."""
    from atrias_control.controller_node import ControllerNode

    executor, add, helper = graph
    controller = add(ControllerNode(**params))
    commands = []
    helper.create_subscription(JointTorqueCommand, "/atrias/joint_torque_command", commands.append, RELIABLE)
    pub_state = helper.create_publisher(JointState, "/joint_states", interface.STREAM)
    return executor, helper, controller, commands, pub_state


def test_controller_torque_for_a_recorded_state_matches_the_library_call(graph):
    from atrias_control.controller import IOLinearizingController
    from atrias_control.gaits.library import GaitLibrary

    executor, helper, _, commands, pub_state = controller_under_test(graph, mode="truth")
    pub_truth = helper.create_publisher(GroundTruthStep, "/atrias/ground_truth", interface.EVENTS)
    assert spin_until(executor, lambda: pub_state.get_subscription_count() > 0 and pub_truth.get_subscription_count() > 0)
    pub_truth.publish(GroundTruthStep(step_index=0, step_length_m=0.6))
    spin_until(executor, lambda: False, timeout_s=0.3)
    msg, q5, dq5 = start_state_joint_message()
    pub_state.publish(msg)
    assert spin_until(executor, lambda: commands)
    from atrias_control.stepping import START_PREVIOUS_STEP_M

    reference = IOLinearizingController(GaitLibrary.load(), footstep_correction=True)
    reference.start_step(START_PREVIOUS_STEP_M or 0.6, 0.6)  # step 0's previous step (0: as long as the first)
    expected = reference.compute(q5, dq5).torque  # stance = left: [left a, left b, right a, right b]
    assert commands[0].tick == 0
    assert list(commands[0].joint_names) == ["left_motor_a", "left_motor_b", "right_motor_a", "right_motor_b"]
    assert np.allclose(commands[0].motor_torque, expected, atol=1e-9)


def test_controller_never_steps_on_an_invalid_estimate_it_retakes_then_halts(graph):
    """An invalid estimate: the picture again (twice), then the walk ends before the step; no torque."""
    import json

    from std_msgs.msg import String

    executor, helper, controller, commands, pub_state = controller_under_test(
        graph, mode="perception", estimate_timeout_s=5.0, max_retakes=2)
    requests, reports = [], []
    helper.create_subscription(ControllerRequest, "/atrias/controller_request", requests.append, RELIABLE)
    helper.create_subscription(String, "/atrias/controller_report", lambda m: reports.append(json.loads(m.data)),
                               interface.LATEST)
    pub_est = helper.create_publisher(StepLengthEstimate, "/atrias/step_length_estimate", interface.ESTIMATES)
    assert spin_until(executor, lambda: pub_state.get_subscription_count() > 0 and pub_est.get_subscription_count() > 0)
    msg, _, _ = start_state_joint_message()
    pub_state.publish(msg)
    spin_until(executor, lambda: False, timeout_s=0.5)
    assert not commands, "the controller must hold the first command until the step length is known"
    for answer in range(3):
        pub_est.publish(StepLengthEstimate(step_index=0, valid=False, step_length_m=math.nan, status="test: bad image"))
        assert spin_until(executor, lambda n=answer: len(requests) > n)
    assert [r.request for r in requests] == [ControllerRequest.RETAKE, ControllerRequest.RETAKE, ControllerRequest.HALT]
    assert "no estimate" in requests[-1].reason and "test: bad image" in requests[-1].reason
    assert spin_until(executor, lambda: reports and reports[-1]["halts"] == 1)
    assert reports[-1]["invalid_estimates"] == 3 and reports[-1]["retakes"] == 2 and "no estimate" in reports[-1]["note"]
    pub_est.publish(StepLengthEstimate(step_index=0, valid=True, step_length_m=0.6, status="ok"))  # too late
    spin_until(executor, lambda: False, timeout_s=0.3)
    assert not commands


def test_controller_retakes_a_late_estimate_and_walks_on_the_answer(graph):
    """The retake's answer (0.7 m, not the 0.6 m orbit the robot stands on) is the step walked:
    the first torque is the library call's for it."""
    from atrias_control.controller import IOLinearizingController
    from atrias_control.gaits.library import GaitLibrary

    executor, helper, controller, commands, pub_state = controller_under_test(
        graph, mode="perception", estimate_timeout_s=0.3)
    requests = []
    helper.create_subscription(ControllerRequest, "/atrias/controller_request", requests.append, RELIABLE)
    pub_est = helper.create_publisher(StepLengthEstimate, "/atrias/step_length_estimate", interface.ESTIMATES)
    assert spin_until(executor, lambda: pub_state.get_subscription_count() > 0 and pub_est.get_subscription_count() > 0)
    state, q5, dq5 = start_state_joint_message()
    pub_state.publish(state)
    assert spin_until(executor, lambda: requests, timeout_s=5)
    assert requests[0].request == ControllerRequest.RETAKE and not commands
    pub_est.publish(StepLengthEstimate(step_index=0, valid=True, step_length_m=0.7, status="ok"))
    assert spin_until(executor, lambda: commands, timeout_s=5)
    assert commands[0].step_index == 0
    assert controller.counters["late_estimates"] == 1 and controller.counters["retakes"] == 1
    assert controller.counters["halts"] == 0 and controller.controller.commanded_step_length == pytest.approx(0.7)
    from atrias_control.stepping import START_PREVIOUS_STEP_M

    reference = IOLinearizingController(GaitLibrary.load(), footstep_correction=True)
    reference.start_step(START_PREVIOUS_STEP_M or 0.7, 0.7)
    assert np.allclose(commands[0].motor_torque, reference.compute(q5, dq5).torque, atol=1e-9)
    reference.start_step(START_PREVIOUS_STEP_M or 0.6, 0.6)
    assert not np.allclose(commands[0].motor_torque, reference.compute(q5, dq5).torque, atol=1e-3)


def test_controller_answers_a_new_steps_first_state_that_came_before_its_impact(graph):
    """Topics promise no order: the state stamped at an impact may come first. It is answered for
    the old step (the simulator refuses that) and, once the impact comes, again for the new one."""
    executor, helper, controller, commands, pub_state = controller_under_test(graph, mode="truth")
    pub_truth = helper.create_publisher(GroundTruthStep, "/atrias/ground_truth", interface.EVENTS)
    pub_impact = helper.create_publisher(ImpactEvent, "/atrias/impact", interface.EVENTS)
    assert spin_until(executor, lambda: min(p.get_subscription_count() for p in (pub_state, pub_truth, pub_impact)) > 0)
    pub_truth.publish(GroundTruthStep(step_index=0, step_length_m=0.6))
    state, _, _ = start_state_joint_message()
    for tick in range(3):
        state.header.stamp = Time(sec=0, nanosec=tick * 1_000_000)
        pub_state.publish(state)
        assert spin_until(executor, lambda n=tick: len(commands) > n)
    assert [c.step_index for c in commands] == [0, 0, 0]
    impact = ImpactEvent(step_index=0, stance_leg=ImpactEvent.RIGHT, on_stone=True, step_length_actual_m=0.6)
    impact.header.stamp = truth_stamp = Time(sec=0, nanosec=2_000_000)  # the third state's
    truth = GroundTruthStep(step_index=1, step_length_m=0.55)
    truth.header.stamp = truth_stamp
    pub_truth.publish(truth)
    pub_impact.publish(impact)
    assert spin_until(executor, lambda: len(commands) > 3)
    assert commands[3].tick == 2 and commands[3].step_index == 1 and controller.stance == "right"
    assert controller.counters["steps"] == 2


def estimator_under_test(graph, **params):
    """The estimator node, a recorder of its estimates, and publishers of its two inputs."""
    from atrias_perception.estimator_node import EstimatorNode

    executor, add, helper = graph
    # the torso camera's path alone: these tests publish no near depth (tests/test_near_camera.py does)
    add(EstimatorNode(**{"near_camera": "off", **params}))
    estimates = []
    helper.create_subscription(StepLengthEstimate, "/atrias/step_length_estimate", estimates.append, RELIABLE)
    pub_image = helper.create_publisher(Image, "/camera/image_raw", interface.PICTURE)
    pub_state = helper.create_publisher(JointState, "/camera/joint_states", interface.PICTURE)
    assert spin_until(executor, lambda: pub_image.get_subscription_count() > 0 and pub_state.get_subscription_count() > 0)
    state, _, _ = start_state_joint_message()
    image_msg = image_message(rendered_image()[0])
    image_msg.header.stamp = state.header.stamp
    return executor, estimates, pub_image, pub_state, image_msg, state


def test_estimator_answers_a_published_image(graph):
    executor, estimates, pub_image, pub_state, msg, state = estimator_under_test(graph)
    # the image first: the estimator must wait for the joint state with the same stamp
    pub_image.publish(msg)
    spin_until(executor, lambda: False, timeout_s=0.3)
    assert not estimates
    pub_state.publish(state)
    assert spin_until(executor, lambda: estimates)
    est = estimates[0]
    assert est.valid and est.status == "ok" and est.step_index == 0
    assert est.step_length_m == pytest.approx(est.camera_to_stone_m + est.camera_offset_m)
    from atrias_description.model import default_model

    expected_offset = default_model().camera_offset(np.asarray(state.position))[0]
    assert est.camera_offset_m == pytest.approx(expected_offset)
    assert est.inference_latency_s > 0


def test_estimator_publishes_an_estimate_too_uncertain_to_step_on_as_invalid(graph):
    """The same picture under a limit below its sigma: no step length the controller may trust
    (it retakes, then halts); the status says why."""
    executor, estimates, pub_image, pub_state, msg, state = estimator_under_test(graph, max_uncertainty_m=0.001)
    pub_state.publish(state)
    pub_image.publish(msg)
    assert spin_until(executor, lambda: estimates)
    est = estimates[0]
    assert not est.valid and est.status.startswith("too uncertain to step on: sigma")
    assert " cm > 0.1 cm (picture)" in est.status and math.isnan(est.step_length_m)


def test_estimator_takes_a_pictures_step_from_its_impact_even_when_the_impact_comes_late(graph):
    """Topics promise no order: a picture (and its joint state) that comes before its impact
    waits for it, so the estimate carries the impact's step, not a guess from the last one heard
    (CI: a late-matched impact reader labelled step 2's estimate step 1)."""
    executor, estimates, pub_image, pub_state, msg, state = estimator_under_test(graph)
    _, add, helper = graph
    pub_impact = helper.create_publisher(ImpactEvent, "/atrias/impact", interface.EVENTS)
    stamp = Time(sec=3, nanosec=250_000_000)
    state.header.stamp = msg.header.stamp = stamp
    pub_state.publish(state)
    pub_image.publish(msg)
    spin_until(executor, lambda: False, timeout_s=0.3)
    assert not estimates  # paired, but which step it is for is not known yet
    impact = ImpactEvent(step_index=6, stance_leg=ImpactEvent.RIGHT, on_stone=True, step_length_actual_m=0.6)
    impact.header.stamp = stamp
    pub_impact.publish(impact)
    assert spin_until(executor, lambda: estimates)
    assert estimates[0].step_index == 7 and estimates[0].valid
    assert (estimates[0].header.stamp.sec, estimates[0].header.stamp.nanosec) == (3, 250_000_000)


def test_estimator_refuses_an_image_without_its_joint_state(graph):
    executor, estimates, pub_image, pub_state, msg, state = estimator_under_test(graph, snapshot_timeout_s=0.3)
    pub_state.publish(state)  # a joint state of another instant: not the image's
    msg.header.stamp = Time(sec=state.header.stamp.sec + 1, nanosec=state.header.stamp.nanosec)
    pub_image.publish(msg)
    assert spin_until(executor, lambda: estimates, timeout_s=3)
    assert not estimates[0].valid and math.isnan(estimates[0].step_length_m)
    assert "no joint state" in estimates[0].status


def _default_weights_declining_everything(tmp_path):
    """The shipped default weights under a limit below any picture's spread (the same checksum)."""
    import json
    import shutil

    from atrias_perception.declining import limit_path
    from atrias_perception.inference import DEFAULT_WEIGHTS

    weights = tmp_path / DEFAULT_WEIGHTS.name
    for source, target in ((DEFAULT_WEIGHTS, weights), (DEFAULT_WEIGHTS.with_suffix(".json"), weights.with_suffix(".json"))):
        shutil.copy(source, target)
    record = json.loads(limit_path(DEFAULT_WEIGHTS).read_text())
    limit_path(weights).write_text(json.dumps({**record, "limit_sigma_m": 1e-5}))
    return weights


@pytest.mark.parametrize("decline", [True, False])
def test_the_default_estimator_publishes_a_picture_it_cannot_read_as_declined(graph, tmp_path, decline):
    """The network the graph walks with (since session 30) declines a picture whose looks spread
    beyond its limit: the estimate is invalid and says why (the controller retakes, then halts).
    With the node's decline parameter off the same picture is read."""
    weights = _default_weights_declining_everything(tmp_path)
    executor, estimates, pub_image, pub_state, msg, state = estimator_under_test(graph, weights=str(weights),
                                                                                 decline=decline)
    pub_state.publish(state)
    pub_image.publish(msg)
    assert spin_until(executor, lambda: estimates)
    est = estimates[0]
    if decline:
        assert not est.valid and math.isnan(est.step_length_m)
        assert est.status.startswith("declined") and "bent exposures" in est.status, est.status
    else:
        assert est.valid and est.status == "ok"


@pytest.mark.parametrize("make_bad", [
    lambda image: image_message(image, encoding="bgr8"),
    lambda image: image_message(image[:100]),
    lambda image: Image(height=223, width=149, encoding="rgb8", step=447, data=b""),
])
def test_estimator_flags_bad_images_invalid(graph, make_bad):
    from atrias_perception.estimator_node import EstimatorNode

    executor, add, helper = graph
    add(EstimatorNode())
    estimates = []
    helper.create_subscription(StepLengthEstimate, "/atrias/step_length_estimate", estimates.append, RELIABLE)
    pub_image = helper.create_publisher(Image, "/camera/image_raw", interface.PICTURE)
    assert spin_until(executor, lambda: pub_image.get_subscription_count() > 0)
    image = np.zeros((223, 149, 3), np.uint8)
    pub_image.publish(make_bad(image))
    assert spin_until(executor, lambda: estimates)
    assert not estimates[0].valid and math.isnan(estimates[0].step_length_m) and estimates[0].status


def test_truth_mode_walk_through_the_graph(graph):
    from atrias_control.controller_node import ControllerNode
    from atrias_sim.simulator_node import SimulatorNode

    executor, add, helper = graph
    impacts = []
    from atrias_msgs.msg import ImpactEvent

    helper.create_subscription(ImpactEvent, "/atrias/impact", impacts.append, RELIABLE)
    sim = add(SimulatorNode(steps=4, seed=3, wait_for_nodes="atrias_controller"))
    add(ControllerNode(mode="truth"))
    result = sim.run(executor)
    sim.camera.close()
    spin_until(executor, lambda: len(impacts) >= 4, timeout_s=2)
    assert result["state"] == "finished", result
    assert len(impacts) == 4 and all(i.on_stone for i in impacts)
    assert max(abs(i.foot_placement_error_m) for i in impacts) < 0.03
    # nobody read the pictures: past step 0 the cameras rendered none (the truth was walked on all the same)
    assert sim.view_taken.step_index == 4 and sim.view_taken.image is None and sim.view_taken.near_depth is None
    # the URDF is latched on /robot_description for viewers that join late
    from std_msgs.msg import String

    from atrias_description.urdf import ROBOT_URDF

    descriptions = []
    helper.create_subscription(String, interface.ROBOT_DESCRIPTION, descriptions.append,
                               interface.TOPIC_QOS[interface.ROBOT_DESCRIPTION])
    assert spin_until(executor, lambda: descriptions, timeout_s=5)
    assert descriptions[0].data == ROBOT_URDF.read_text()


def test_a_truth_walk_renders_its_pictures_for_a_reader(graph):
    """A reader of the pictures (a recorder, a viewer) makes the simulator render them."""
    from atrias_control.controller_node import ControllerNode
    from atrias_sim.simulator_node import SimulatorNode

    executor, add, helper = graph
    images, depths = [], []
    helper.create_subscription(Image, interface.IMAGE, images.append, interface.PICTURE)
    helper.create_subscription(Image, interface.NEAR_DEPTH, depths.append, interface.PICTURE)
    sim = add(SimulatorNode(steps=2, seed=3, wait_for_nodes="atrias_controller"))
    add(ControllerNode(mode="truth"))
    assert spin_until(executor, lambda: sim.pub_image.get_subscription_count() and sim.pub_near_depth.get_subscription_count())
    result = sim.run(executor)
    sim.camera.close()
    assert result["state"] == "finished", result
    assert spin_until(executor, lambda: len(images) == len(depths) == 3, timeout_s=5), (len(images), len(depths))
    picture = np.frombuffer(images[-1].data, np.uint8).reshape(images[-1].height, images[-1].width, 3)
    assert picture.shape == (223, 149, 3) and picture.std() > 5
    assert np.array_equal(picture, sim.view_taken.image)


def test_the_simulator_dresses_its_walk_from_the_texture_pool_it_is_given(graph):
    import json

    from atrias_control.node_main import ParameterError
    from atrias_sim.simulator_node import SimulatorNode
    from atrias_sim.textures import MANIFEST

    executor, add, helper = graph
    pool = {e["name"]: e.get("pool", "walk") for e in json.loads(MANIFEST.read_text())["textures"]}
    sim = add(SimulatorNode(steps=2, seed=3, texture_pool="held_out"))
    sim.camera.close()
    assert pool[sim.scenery.background] == pool[sim.scenery.stone] == "held_out"
    with pytest.raises(ParameterError, match="texture_pool held_out"):
        SimulatorNode(steps=2, seed=3, texture_pool="held_out", background_texture="sand")  # sand is the walk pool's


def test_a_retake_renders_the_pictures_a_view_was_taken_without(graph):
    """A step's view taken with no reader (past step 0) has no pictures; a reader joins and asks
    for a retake while the walk stands at the view (lockstep): they are rendered then, and sent."""
    from atrias_sim.simulator_node import SimulatorNode
    from atrias_sim.view import take_view

    executor, add, helper = graph
    sim = add(SimulatorNode(steps=2, seed=3, wait_for_nodes=""))
    sim._set_view(take_view(sim.sim, sim.scenery, None, None))  # as _publish_view takes it without a reader
    assert sim.view_taken.image is None and sim.view_taken.near_depth is None
    images, depths = [], []
    helper.create_subscription(Image, interface.IMAGE, images.append, interface.PICTURE)
    helper.create_subscription(Image, interface.NEAR_DEPTH, depths.append, interface.PICTURE)
    pub_request = helper.create_publisher(ControllerRequest, interface.CONTROLLER_REQUEST, interface.REQUESTS)
    assert spin_until(executor, lambda: sim.pub_image.get_subscription_count() and pub_request.get_subscription_count())
    pub_request.publish(ControllerRequest(step_index=0, request=ControllerRequest.RETAKE, reason="a test's"))
    assert spin_until(executor, lambda: images and depths, timeout_s=5)
    sim.camera.close()
    assert sim.retakes == 1 and sim.view_taken.image is not None and sim.view_taken.near_depth is not None
    picture = np.frombuffer(images[0].data, np.uint8).reshape(images[0].height, images[0].width, 3)
    assert np.array_equal(picture, sim.view_taken.image) and picture.std() > 5


def test_a_held_policy_walks_through_the_graph_as_in_the_one_process_loop_with_a_state_per_policy(graph):
    """policy_ticks = 4: the controller answers every 4th tick (and each impact's) with its law's
    expansion; the simulator holds it between. The in-process loop applies the same policy
    class, so the walks agree to the last digit."""
    from atrias_bringup.monte_carlo import WalkSettings, walk_vision
    from atrias_control.controller_node import ControllerNode
    from atrias_sim.simulator_node import SimulatorNode

    executor, add, helper = graph
    impacts, states, commands = [], [], []
    helper.create_subscription(ImpactEvent, "/atrias/impact", impacts.append, RELIABLE)
    helper.create_subscription(JointState, "/joint_states", states.append, interface.STREAM)
    helper.create_subscription(JointTorqueCommand, "/atrias/joint_torque_command", commands.append, RELIABLE)
    sim = add(SimulatorNode(steps=3, seed=3, wait_for_nodes="atrias_controller"))
    add(ControllerNode(mode="truth", policy_ticks=4))
    result = sim.run(executor)
    sim.camera.close()
    assert spin_until(executor, lambda: len(impacts) >= 3, timeout_s=5)
    assert result["state"] == "finished", result
    ticks = sim.tick
    assert spin_until(executor, lambda: len(states) >= ticks // 4 and len(commands) >= len(states), timeout_s=5)
    assert ticks // 4 <= len(states) <= ticks // 4 + 3 * 4 and len(commands) == len(states)  # one per 4 ticks
    assert all(c.hold_ticks == 4 and len(c.feedback_gain) == 40 for c in commands)
    loop = walk_vision(3, WalkSettings(steps=3, low=0.45, high=0.85, control="truth", policy_ticks=4, second_look=""))
    assert [row["foot_placement_error_m"] for row in loop["rows"]] == [i.foot_placement_error_m for i in impacts]


def test_a_command_without_a_policy_carries_none_of_the_previous_ones(graph):
    """The controller refills one command message: a zero-torque answer to an unusable state,
    after a held policy, must not hand the simulator that policy's gain."""
    from atrias_control.controller_node import ControllerNode

    _, add, _ = graph
    controller = add(ControllerNode(mode="truth", policy_ticks=4))
    sent = []
    controller.pub_torque = type("Capture", (), {"publish": lambda self, cmd: sent.append(
        (cmd.hold_ticks, list(cmd.motor_torque), len(cmd.feedback_gain), len(cmd.reference_state), cmd.torque_limit))})()
    controller.starter.first_step(0.6)
    controller.started = True
    good, _, _ = start_state_joint_message()
    bad, _, _ = start_state_joint_message()
    bad.position = [math.nan] * 7
    for msg in (good, bad, good):
        controller._command(msg)
    assert sent[0][0] == 4 and sent[0][2] == 40 and sent[0][4] > 0
    assert sent[1] == (0, [0.0] * 4, 0, 0, 0.0)
    assert sent[2][:1] + sent[2][2:4] == (4, 40, 10)


def test_a_free_running_step_starts_on_the_second_look_only_of_a_picture_that_saw_its_next_stone(graph):
    from atrias_control.controller_node import ControllerNode

    _, add, _ = graph
    controller = add(ControllerNode(mode="perception", provisional_start=True))
    # the source names the estimator's fusion gives are for people; the controller reads the flag
    for saw, source, sigma, expected in ((True, "picture", 0.02, 1.0), (True, "fused with the previous picture", 0.04, 1.0),
                                         (False, "previous picture", 0.02, math.nan), (True, "picture", 0.0, math.nan),
                                         (True, "picture", 0.05, math.nan), (False, "picture", 0.02, math.nan),
                                         (True, "", 0.02, 1.0), (True, "picture", math.nan, math.nan)):
        controller.estimates[(0, 0)] = StepLengthEstimate(camera_offset_m=0.1, next_but_one_camera_to_stone_m=0.9,
                                                          next_but_one_uncertainty_m=sigma, source=source,
                                                          picture_saw_next_stone=saw)
        controller._remember_look_ahead((0, 0))
        assert controller.look_ahead == pytest.approx(expected, nan_ok=True), (saw, source, sigma)
    # a message's default (an estimator that does not fill the field) starts nothing on its look
    controller.estimates[(0, 0)] = StepLengthEstimate(camera_offset_m=0.1, next_but_one_camera_to_stone_m=0.9,
                                                      next_but_one_uncertainty_m=0.02, source="picture")
    controller._remember_look_ahead((0, 0))
    assert math.isnan(controller.look_ahead)


def test_the_simulator_refuses_a_malformed_held_policy_with_the_reason(graph, rclpy_context):
    from atrias_msgs.msg import NodeReady
    from atrias_sim.simulator_node import SimulatorNode

    executor, add, _ = graph
    # its own name: a latched NodeReady of the shared helper's could outlive this test in DDS
    helper = add(rclpy_context.create_node("test_bad_policy_controller"))
    pub = helper.create_publisher(JointTorqueCommand, "/atrias/joint_torque_command", interface.STREAM)

    def answer(state):
        tick = round((state.header.stamp.sec + state.header.stamp.nanosec * 1e-9) / 1e-3)
        pub.publish(JointTorqueCommand(tick=tick, step_index=0, joint_names=interface.MOTOR_JOINTS,
                                       motor_torque=[0.0] * 4, hold_ticks=4, feedback_gain=[0.0] * 39))

    helper.create_subscription(JointState, "/joint_states", answer, interface.STREAM)
    helper.create_publisher(NodeReady, "/atrias/ready", interface.LATEST).publish(
        NodeReady(node_name="/test_bad_policy_controller", role="controller", subscribed_topics=["/joint_states"]))
    sim = add(SimulatorNode(steps=2, seed=3, wait_for_nodes="/test_bad_policy_controller", command_timeout_s=5.0))
    result = sim.run(executor)
    sim.camera.close()
    assert result["state"] == "aborted" and "unusable torque command for tick 0" in result["reason"]
    assert "feedback_gain holds 39 values" in result["reason"]


@pytest.mark.parametrize("setting, says", [({"control_period_s": 0.002}, "runs a 0.002 s control_period, this simulator 0.001 s"),
                                           ({"initial_stance_leg": "right"}, "starts on the right leg")])
def test_the_simulator_refuses_a_controller_on_other_settings_before_the_first_tick(graph, rclpy_context, setting, says):
    from atrias_msgs.msg import NodeReady
    from atrias_sim.simulator_node import SimulatorNode

    executor, add, _ = graph
    # a name of its own per case: a latched NodeReady can outlive its node in DDS
    name = f"test_controller_{next(iter(setting))}"
    helper = add(rclpy_context.create_node(name))
    helper.create_publisher(NodeReady, "/atrias/ready", interface.LATEST).publish(
        NodeReady(node_name=f"/{name}", role="controller", subscribed_topics=[], **setting))
    sim = add(SimulatorNode(steps=2, seed=3, wait_for_nodes=name, command_timeout_s=5.0, startup_timeout_s=20.0))
    result = sim.run(executor)
    sim.camera.close()
    assert result["state"] == "aborted" and says in result["reason"] and "give both the same" in result["reason"], result
    assert sim.tick == 0


def test_the_controller_says_its_control_period_and_first_stance_leg_when_ready(graph, rclpy_context):
    from atrias_control.controller_node import ControllerNode
    from atrias_msgs.msg import NodeReady

    executor, add, helper = graph
    said = []
    reader = add(rclpy_context.create_node("test_ready_reader"))
    reader.create_subscription(NodeReady, "/atrias/ready", said.append, interface.LATEST_OF_MANY)
    add(ControllerNode(mode="truth"))  # the defaults: what every other test's simulator expects too
    assert spin_until(executor, lambda: any(m.node_name == "/atrias_controller" for m in said), timeout_s=10)
    ready = next(m for m in said if m.node_name == "/atrias_controller")
    assert ready.control_period_s == 0.001 and ready.initial_stance_leg == "left"


def test_simulator_starts_when_the_named_nodes_are_ready_not_when_anyone_listens(graph, rclpy_context):
    """Readiness by node: a reader of every topic (a recorder) does not start the walk; the named
    node saying it is ready, and being seen on the topics it reads, does. An unready graph
    aborts, naming who was missing."""
    from atrias_msgs.msg import NodeReady
    from atrias_sim.simulator_node import SimulatorNode

    executor, add, helper = graph
    sim = add(SimulatorNode(steps=2, seed=3, startup_timeout_s=0.5))
    result = sim.run(executor)
    assert result["state"] == "aborted"
    assert "atrias_controller (not ready)" in result["reason"] and "atrias_step_length_estimator (not ready)" in result["reason"]
    sim.camera.close()
    sim = add(SimulatorNode(steps=2, seed=3, wait_for_nodes="/test_graph_helper"))
    recorder = add(rclpy_context.create_node("test_recorder"))
    for topic in ("/camera/image_raw", "/joint_states", "/atrias/impact"):
        recorder.create_subscription(Image if "image" in topic else JointState if "joint" in topic else ImpactEvent,
                                     topic, lambda m: None, interface.TOPIC_QOS[topic])
    spin_until(executor, lambda: False, timeout_s=0.5)
    assert sim._not_ready() == ["test_graph_helper (not ready)"]
    helper.create_publisher(NodeReady, "/atrias/ready", interface.LATEST).publish(
        NodeReady(node_name="/test_graph_helper", role="estimator", subscribed_topics=["/camera/image_raw"]))
    assert spin_until(executor, lambda: sim._not_ready() == ["test_graph_helper (not yet seen on /camera/image_raw)"])
    helper.create_subscription(Image, "/camera/image_raw", lambda m: None, interface.READER)
    assert spin_until(executor, lambda: not sim._not_ready())
    sim.camera.close()


def test_ten_steps_with_vision_in_the_loop_through_the_graph(graph):
    """Simulator, estimator (the shipped CNN weights) and controller in perception mode."""
    from atrias_control.controller_node import ControllerNode
    from atrias_msgs.msg import ImpactEvent
    from atrias_perception.estimator_node import EstimatorNode
    from atrias_sim.simulator_node import SimulatorNode

    executor, add, helper = graph
    impacts, estimates, truths = [], [], []
    helper.create_subscription(ImpactEvent, "/atrias/impact", impacts.append, RELIABLE)
    helper.create_subscription(StepLengthEstimate, "/atrias/step_length_estimate", estimates.append, RELIABLE)
    helper.create_subscription(GroundTruthStep, "/atrias/ground_truth", truths.append, RELIABLE)
    sim = add(SimulatorNode(steps=10, seed=1))
    add(EstimatorNode())
    controller = add(ControllerNode(mode="perception"))
    result = sim.run(executor)
    sim.camera.close()
    spin_until(executor, lambda: len(impacts) >= 10 and len(estimates) >= 10, timeout_s=5)
    assert result["state"] == "finished", result
    assert len(impacts) == 10 and all(i.on_stone for i in impacts)
    truth = {t.step_index: t.step_length_m for t in truths}
    errors = [abs(e.step_length_m - truth[e.step_index]) for e in estimates if e.step_index in truth]
    # valid: a picture the default network declines is walked on the previous picture's look
    assert len(errors) >= 10 and all(e.valid for e in estimates)
    assert max(errors) < 0.06, errors  # 4.2 cm on this seed with the walking network; the stones are 10-20 cm long
    assert controller.counters["invalid_estimates"] == 0 and controller.counters["late_estimates"] == 0


def test_killing_the_estimator_mid_walk_does_not_hang_the_walk(rclpy_context):
    """Separate processes: the estimator dies after the first impact; the controller asks for the
    picture again, then ends the walk before the step it cannot see ("stopped", not a fall)."""
    import json
    import os
    import signal
    import subprocess

    from std_msgs.msg import String

    from atrias_bringup.cli import _find_executable
    from atrias_msgs.msg import ImpactEvent

    rclpy = rclpy_context
    node = rclpy.create_node("test_kill_monitor")
    impacts, reports, status = [], [], []
    node.create_subscription(ImpactEvent, "/atrias/impact", impacts.append, interface.EVENTS)
    node.create_subscription(String, "/atrias/controller_report", lambda m: reports.append(json.loads(m.data)),
                             interface.LATEST)
    node.create_subscription(String, "/atrias/sim_status", lambda m: status.append(json.loads(m.data)), interface.LATEST)
    from atrias_msgs.msg import NodeReady

    # the simulator waits for this test's node too: it must not miss the first impact
    node.create_publisher(NodeReady, "/atrias/ready", interface.LATEST).publish(
        NodeReady(node_name="/test_kill_monitor", role="monitor", subscribed_topics=["/atrias/impact"]))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    env = dict(os.environ)
    estimator = subprocess.Popen([_find_executable("atrias_perception", "step_length_estimator")], env=env)
    controller = subprocess.Popen([_find_executable("atrias_control", "controller_node"), "--ros-args",
                                   "-p", "estimate_timeout_s:=2.0"], env=env)  # a loaded machine answers step 0 late
    sim = subprocess.Popen([_find_executable("atrias_sim", "simulator_node"), "--ros-args", "-p", "steps:=6", "-p",
                            "wait_for_nodes:=atrias_controller,atrias_step_length_estimator,test_kill_monitor"], env=env)
    try:
        assert spin_until(executor, lambda: impacts or status, timeout_s=180)
        assert impacts, f"no first impact; simulator status: {status}"
        estimator.send_signal(signal.SIGKILL)
        assert spin_until(executor, lambda: status, timeout_s=120), "the walk hung after the estimator died"
        assert sim.wait(30) == 0
        assert status[-1]["state"] == "stopped" and "no estimate" in status[-1]["reason"], status[-1]
        # two retakes for the step it cannot see (a loaded machine may add one for a slow estimate)
        assert status[-1]["retakes"] >= 2
        assert spin_until(executor, lambda: reports and reports[-1]["halts"] == 1, timeout_s=5)
        assert reports[-1]["late_estimates"] >= 3 and "no estimate" in reports[-1]["note"]
    finally:
        for process in (sim, controller, estimator):
            if process.poll() is None:
                process.kill()
            process.wait(10)
        executor.shutdown()
        node.destroy_node()


def test_a_free_running_walk_starts_its_steps_from_the_estimate(graph):
    """lockstep:=false: the physics does not wait, so states move on while the step waits for its
    estimate; the step is still found by its stamp and walked (slowed to 0.15 of real time, so that
    the one-process executor keeps up on a loaded machine)."""
    from atrias_control.controller_node import ControllerNode
    from atrias_perception.estimator_node import EstimatorNode
    from atrias_sim.simulator_node import SimulatorNode

    executor, add, helper = graph
    impacts = []
    helper.create_subscription(ImpactEvent, "/atrias/impact", impacts.append, RELIABLE)
    # the torso camera alone: this tests the free-running step hand-over, not the near camera
    sim = add(SimulatorNode(steps=2, seed=2, lockstep=False, real_time_factor=0.15, near_camera=False))
    add(EstimatorNode(near_camera="off"))
    controller = add(ControllerNode(mode="perception"))
    result = sim.run(executor)
    sim.camera.close()
    assert result["state"] == "finished", result
    assert controller.counters["steps"] == 2 and controller.counters["retakes"] == 0


def test_a_free_running_walk_holds_late_commands_and_ends_when_the_controller_falls_silent(graph):
    """Free-running, a tick without its own command applies the last one (counted); once the last
    one is more than max_command_age_ticks old, the walk ends with the reason, not on a stale torque."""
    from atrias_sim.simulator_node import SimulatorNode

    executor, add, helper = graph
    sim = add(SimulatorNode(steps=2, seed=2, lockstep=False, real_time_factor=0.2, wait_for_nodes="",
                            max_command_age_ticks=20))
    pub = helper.create_publisher(JointTorqueCommand, interface.TORQUE, interface.STREAM)
    answered = []

    def answer(state):  # a controller that answers its first 30 states with zero torque, then no more
        if len(answered) < 30:
            tick = round((state.header.stamp.sec + state.header.stamp.nanosec * 1e-9) / 1e-3)
            pub.publish(JointTorqueCommand(tick=tick, step_index=0, joint_names=interface.MOTOR_JOINTS,
                                           motor_torque=[0.0] * 4))
            answered.append(tick)

    helper.create_subscription(JointState, interface.JOINT_STATES, answer, interface.STREAM)
    result = sim.run(executor)
    sim.camera.close()
    assert result["state"] == "aborted" and "max_command_age_ticks 20" in result["reason"], result
    assert result["command_age_max_ticks"] == 21 and result["late_command_ticks"] >= 21, result
    assert sim.tick <= max(answered) + 22  # it ended as the last command turned 21 ticks old


def test_the_walk_is_the_same_under_either_executor(rclpy_context, monkeypatch):
    """The graph spins in rclpy's EventsExecutor by default (ATRIAS_EXECUTOR): a lockstep walk
    gives the same impacts to the last digit as under the SingleThreadedExecutor."""
    from atrias_control.controller_node import ControllerNode
    from atrias_interfaces.executors import make_executor
    from atrias_msgs.msg import ImpactEvent
    from atrias_sim.simulator_node import SimulatorNode

    walks = {}
    for kind in ("single", "events"):
        monkeypatch.setenv("ATRIAS_EXECUTOR", kind)
        executor = make_executor()
        assert type(executor).__name__ == ("SingleThreadedExecutor" if kind == "single" else "EventsExecutor")
        helper = rclpy_context.create_node(f"test_executor_{kind}")
        impacts = []
        helper.create_subscription(ImpactEvent, "/atrias/impact", impacts.append, RELIABLE)
        nodes = [helper, SimulatorNode(steps=3, seed=8, wait_for_nodes="atrias_controller"), ControllerNode(mode="truth")]
        for node in nodes:
            executor.add_node(node)
        result = nodes[1].run(executor)
        spin_until(executor, lambda impacts=impacts: len(impacts) >= 3, timeout_s=2)
        nodes[1].close()
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        assert result["state"] == "finished", (kind, result)
        walks[kind] = [(i.step_index, i.foot_placement_error_m, i.step_length_actual_m) for i in impacts]
    assert len(walks["events"]) == 3 and walks["events"] == walks["single"]
    monkeypatch.setenv("ATRIAS_EXECUTOR", "multi")
    with pytest.raises(ValueError, match="ATRIAS_EXECUTOR"):
        make_executor()


def test_a_free_running_controller_starts_on_the_previous_look_and_switches_to_the_estimate(graph):
    """provisional_start: the physics runs on while the estimate is computed. Here an estimator
    answers each step after the first 20 ms of sim time late (the truth + 1 cm), so every such step
    starts at its impact on the previous picture's look at its stone (the estimate's second look)
    and switches to its own estimate."""
    from sensor_msgs.msg import JointState

    from atrias_control.controller_node import ControllerNode
    from atrias_msgs.msg import GroundTruthStep, StepLengthEstimate
    from atrias_sim.simulator_node import SimulatorNode

    executor, add, helper = graph
    publish = helper.create_publisher(StepLengthEstimate, interface.ESTIMATE, interface.ESTIMATES).publish
    pending = []
    # the source names change with the fusion (session 19's near camera renamed them, and the
    # controller, which then matched them, lost the look): it goes by picture_saw_next_stone
    SOURCES = ("picture", "picture, fused with the near camera", "fused with the previous picture, fused with the near camera")

    def answer(truth):
        # with a second look 0.9 m ahead of a camera 0.1 m ahead of the toe: the next step starts on it
        estimate = StepLengthEstimate(step_index=truth.step_index, step_length_m=truth.step_length_m + 0.01,
                                      uncertainty_m=0.01, valid=True, status="ok", in_view_probability=1.0,
                                      camera_offset_m=0.1, next_but_one_camera_to_stone_m=0.9,
                                      next_but_one_uncertainty_m=0.02, picture_saw_next_stone=True,
                                      source=SOURCES[truth.step_index % len(SOURCES)])
        estimate.header.stamp = truth.header.stamp
        publish(estimate)

    def on_truth(truth):
        if truth.step_index == 0:
            answer(truth)  # the robot stands until its first step has a step length
        else:
            pending.append(truth)

    def on_state(state):
        now = state.header.stamp.sec + 1e-9 * state.header.stamp.nanosec
        for truth in [t for t in pending if now >= t.header.stamp.sec + 1e-9 * t.header.stamp.nanosec + 0.02]:
            pending.remove(truth)
            answer(truth)

    helper.create_subscription(GroundTruthStep, interface.GROUND_TRUTH, on_truth, RELIABLE)
    helper.create_subscription(JointState, interface.JOINT_STATES, on_state, interface.STREAM)
    # Slow enough that each command comes within its tick on a loaded machine: a free-running
    # torque a tick or two late at random makes a rough impact's step marginal (a 1-in-20 fall at 0.3).
    real_time_factor = 0.15
    sim = add(SimulatorNode(steps=3, seed=6, lockstep=False, real_time_factor=real_time_factor,
                            wait_for_nodes="atrias_controller", near_camera=False))  # its estimates are made here
    controller = add(ControllerNode(mode="perception", provisional_start=True))
    assert controller.hold_ticks == 1  # free-running: torques only, the simulator never waits
    switched, provisional = [], []
    switch, start_provisional = controller.starter.switch, controller.starter.start_provisional
    controller.starter.switch = lambda *a: (switched.append((controller.step_index, a[1])), switch(*a))
    controller.starter.start_provisional = lambda walked, q, dq, step_length: (
        provisional.append((walked, step_length)), start_provisional(walked, q, dq, step_length=step_length))
    truths = {}
    helper.create_subscription(GroundTruthStep, interface.GROUND_TRUTH,
                               lambda t: truths.__setitem__(t.step_index, t.step_length_m), RELIABLE)
    result = sim.run(executor)
    sim.close()
    assert result["state"] == "finished", result
    assert controller.counters["provisional_starts"] == 2 and controller.counters["switches"] == 2
    # each provisional start on the previous picture's look at its stone: 1.0 m from the old toe
    assert controller.counters["provisional_from_look"] == 2
    assert all(step_length == pytest.approx(1.0 - walked) for walked, step_length in provisional)
    assert controller.counters["steps"] == 3
    assert switched == [(1, truths[1] + 0.01), (2, truths[2] + 0.01)]  # each step switched to its own estimate
    # paced: never faster than the real-time factor asks, over the walk (slower, on a loaded machine).
    # Not the median tick: a tick that ran late is followed by shorter ones that catch up.
    assert result["real_time_factor"] <= real_time_factor * 1.02, result


def test_a_video_that_fails_is_said_and_the_walk_goes_on(graph, tmp_path):
    """The video is a by-product: an unwritable path, or a renderer that fails mid-walk, is in
    the walk's result as video_error, and the walk still finishes with its status."""
    from atrias_control.controller_node import ControllerNode
    from atrias_sim.simulator_node import SimulatorNode

    executor, add, helper = graph
    (tmp_path / "file").write_text("")
    unwritable = add(SimulatorNode(steps=1, seed=3, video_path=str(tmp_path / "file" / "walk.mp4")))
    assert unwritable.video is None and "cannot write" in unwritable.video_error
    unwritable.close()
    sim = add(SimulatorNode(steps=2, seed=3, wait_for_nodes="atrias_controller", video_path=str(tmp_path / "walk.mp4")))
    add(ControllerNode(mode="truth"))

    def broken(*_):
        raise RuntimeError("disk full")

    sim.video.on_estimate = sim.video.on_tick = broken
    result = sim.run(executor)
    sim.close()
    assert result["state"] == "finished" and result["video_error"] == "RuntimeError: disk full", result
    assert sim.video is None


def test_tick_periods_keep_a_bounded_histogram_with_its_percentiles():
    from atrias_sim.simulator_node import TickPeriods

    periods = TickPeriods()
    assert periods.summary() is None
    now = 0.0
    for k in range(1000):
        periods.tick(now)
        now += 0.003 if k % 50 == 49 else 0.001  # one tick in fifty 3 ms late: the 99th percentile
    periods.tick(now + 0.25)  # 253 ms after the last (late) tick: past the histogram, in its last bin
    summary = periods.summary()
    assert summary["p50"] == pytest.approx(1.0, abs=0.011) and summary["p99"] == pytest.approx(3.0, abs=0.011)
    assert summary["max"] == pytest.approx(250.0 + 3.0, abs=1e-6) and len(periods.counts) == TickPeriods.BINS


def test_the_walk_waits_at_its_end_for_an_estimate_reader_matched_late(graph):
    """Under load DDS can match the monitor's estimate reader to the estimator only after the walk
    (CI lost a walk's estimates so): the end-of-walk drain waits for the match while an estimator
    lives, then for the transient-local history that follows it, and never for a dead one."""
    import time

    from atrias_bringup.launcher import _drain
    from atrias_bringup.monitor import Monitor
    from atrias_interfaces import graph as topics
    from atrias_msgs.msg import StepLengthEstimate

    executor, add, helper = graph
    monitor = add(Monitor())
    assert monitor.estimate_readers_unmatched() == 1
    start = time.monotonic()
    _drain(executor, monitor, None, estimator_alive=lambda: False, settle_s=0.2, timeout_s=5.0)
    assert time.monotonic() - start < 2.0  # nothing to wait for
    start = time.monotonic()
    _drain(executor, monitor, None, estimator_alive=lambda: True, settle_s=0.2, timeout_s=1.0)
    assert time.monotonic() - start >= 1.0  # an estimator that never matches: the bounded wait
    # the estimator matched late: its kept estimates come in, and the drain ends once they have
    publisher = helper.create_publisher(StepLengthEstimate, topics.ESTIMATE, topics.ESTIMATES)
    for step in range(3):
        publisher.publish(StepLengthEstimate(step_index=step, step_length_m=0.5 + 0.1 * step, valid=True))
    _drain(executor, monitor, None, estimator_alive=lambda: True, settle_s=0.2, timeout_s=10.0)
    assert monitor.estimate_readers_unmatched() == 0
    assert sorted(monitor.estimates) == [0, 1, 2]
