"""The near depth camera: real MuJoCo depth renders, the geometric stone finder, and how its look
joins the torso camera's estimate (in the library and in the estimator node)."""

import dataclasses
import math

import numpy as np
import pytest
from sensor_msgs.msg import Image, JointState
from test_graph import RELIABLE, spin_until

from atrias_perception.estimator import Estimate, with_near_look
from atrias_perception.near_stone import DepthImageError, NearLook, check_depth


@pytest.fixture(scope="module")
def near_views():
    """Near depth pictures at the impacts of a truth-controlled walk at 0.30-0.90 m, each with
    the encoders at the exposure and the true step length."""
    from atrias_control.gaits.library import GaitLibrary
    from atrias_sim.blind_walk import walk
    from atrias_sim.camera import NearDepthCamera
    from atrias_sim.simulator import AtriasSimulator
    from atrias_sim.terrain import TerrainConfig, generate
    from atrias_sim.view import near_noise_stream

    terrain = generate(14, seed=23, config=TerrainConfig(step_length_range=(0.30, 0.90)))
    sim = AtriasSimulator(terrain)
    camera = NearDepthCamera(sim.model, sim.robot.params.near_camera)
    views = {}

    def on_tick(sim):
        if sim.step_index not in views and sim.next_stone is not None:
            depth = camera.render(sim.data, near_noise_stream(terrain.seed, sim.step_index))
            positions = sim.joint_state()[0]
            views[sim.step_index] = (depth, positions, float(sim.next_stone.x - sim.toe(sim.stance)[0]))

    log = walk(terrain, GaitLibrary.load(), steps=10, on_tick=on_tick, sim=sim)
    camera.close()
    assert log.fall is None, log.fall
    return views


def look(depth, positions):
    from atrias_description.model import default_model
    from atrias_interfaces.joints import JOINT_NAMES
    from atrias_perception.estimator import near_look_at_impact

    return near_look_at_impact(default_model(), JOINT_NAMES, positions, depth)


def test_the_near_camera_reads_the_next_stone_of_every_step_within_its_sigma(near_views):
    errors, sigmas, lengths = [], [], []
    for depth, positions, truth in near_views.values():
        assert depth.dtype == np.float32 and np.isnan(depth).any() and np.isfinite(depth).mean() > 0.9
        result = look(depth, positions)
        assert result.whole, result.status
        errors.append(result.step_length_m - truth)
        sigmas.append(result.uncertainty_m)
        lengths.append(truth)
    assert min(lengths) < 0.45 and max(lengths) > 0.80  # the torso camera's blind zone and its far end
    assert max(map(abs, errors)) < 0.015, errors  # measured 0.76 cm at most over 60 steps (seed 400)
    assert all(0.003 < s < 0.03 for s in sigmas), sigmas
    assert np.mean(np.abs(errors) < 2 * np.asarray(sigmas)) >= 0.8


def test_a_cut_or_empty_near_picture_never_gives_a_whole_stone_at_the_wrong_place(near_views):
    """Blank the picture row by row from its far edge (the top rows) and from its near edge: the
    stone is read right or called not whole, never read elsewhere."""
    depth, positions, truth = near_views[3]
    called_not_whole = 0
    for rows in range(0, depth.shape[0] + 1, 8):
        for cut in (slice(0, rows), slice(depth.shape[0] - rows, depth.shape[0])):
            blanked = depth.copy()
            blanked[cut] = np.nan
            result = look(blanked, positions)
            if result.whole:
                assert abs(result.step_length_m - truth) < 0.015, (cut, result)
            else:
                called_not_whole += 1
                assert math.isnan(result.step_length_m) and result.status != "ok"
    assert called_not_whole > 4  # some of the cuts do take the stone away
    result = look(np.full_like(depth, np.nan), positions)
    assert not result.whole and "stance stone" in result.status


@pytest.mark.parametrize("bad, says", [
    (np.zeros((128, 128)), "float32"),
    (np.zeros((64, 64), np.float32), "128 x 128"),
    ([[0.5] * 128] * 128, "NumPy array"),
])
def test_a_malformed_depth_picture_is_refused_by_name(bad, says):
    from atrias_description.params import load_robot_params

    with pytest.raises(DepthImageError, match=says):
        check_depth(bad, load_robot_params().near_camera)


def test_a_near_camera_mode_needs_its_depth_and_a_known_name():
    from atrias_perception.estimator import check_near_camera_mode, estimate_step

    with pytest.raises(ValueError, match="near_camera must be one of"):
        check_near_camera_mode("lidar")
    with pytest.raises(ValueError, match="needs the near camera's depth picture"):
        estimate_step(None, None, None, 0, None, [], [], near_depth=None, near_camera="fuse")


def picture_estimate(step_length_m, sigma_m, valid=True, source="picture"):
    # as the fusion makes them: only the picture's own look (alone or fused) saw its next stone
    return Estimate(camera_to_stone_m=step_length_m - 0.1, camera_offset_m=0.1, step_length_m=step_length_m,
                    uncertainty_m=sigma_m, latency_s=0.01, valid=valid, status="ok" if valid else "not in view",
                    source=source, picture_saw_next_stone=valid and source != "previous picture")


def said(estimate):
    """What the controller is told: NaN as a string, so that two NaNs compare equal."""
    return tuple(str(v) for v in (estimate.step_length_m, estimate.uncertainty_m, estimate.valid, estimate.source))


NEAR = NearLook(True, "ok", step_length_m=0.50, uncertainty_m=0.01)


def test_each_near_camera_mode_joins_the_look_as_documented():
    agreeing, wrong = picture_estimate(0.51, 0.01), picture_estimate(0.86, 0.014)
    invalid = picture_estimate(math.nan, math.nan, valid=False)
    previous = picture_estimate(0.52, 0.01, source="previous picture")
    for mode in ("off", "fill", "fuse"):
        for estimate in (agreeing, wrong, invalid):  # a look not whole changes nothing but the record of it
            joined = with_near_look(estimate, NearLook(False, "cut"), mode)
            assert said(joined) == said(estimate)
            assert joined.near_look_status == ("" if mode == "off" else "cut")
    assert with_near_look(wrong, NEAR, "off") is wrong
    # fill: the picture's own answer stands; the near look only where there is none
    assert said(with_near_look(wrong, NEAR, "fill")) == said(wrong)
    assert with_near_look(wrong, NEAR, "fill").near_look_step_length_m == 0.50  # recorded beside it
    for estimate in (invalid, previous):
        filled = with_near_look(estimate, NEAR, "fill")
        assert filled.valid and filled.step_length_m == 0.50 and filled.source == "near camera"
        assert filled.camera_to_stone_m == pytest.approx(0.50 - estimate.camera_offset_m)
    at_lowest_row = with_near_look(agreeing, NEAR, "fill", lowest_visible_m=agreeing.camera_to_stone_m)
    assert at_lowest_row.source == "near camera"
    # fuse: inverse-variance where the two agree, the near look alone where they do not
    fused = with_near_look(agreeing, NEAR, "fuse")
    assert fused.step_length_m == pytest.approx(0.505) and fused.uncertainty_m == pytest.approx(0.01 / math.sqrt(2))
    assert "fused with the near camera" in fused.source
    overruled = with_near_look(wrong, NEAR, "fuse")
    assert overruled.step_length_m == 0.50 and "disagrees" in overruled.status
    assert with_near_look(invalid, NEAR, "fuse").step_length_m == 0.50
    # the near camera's agreement keeps the picture's own look (and so its second look); its veto does not
    assert fused.picture_saw_next_stone and with_near_look(wrong, NEAR, "fill").picture_saw_next_stone
    previous_fused = with_near_look(previous, NEAR, "fuse")  # the near camera agrees with the previous picture
    assert "fused with the near camera" in previous_fused.source
    assert not any(e.picture_saw_next_stone for e in (overruled, at_lowest_row, with_near_look(invalid, NEAR, "fuse"),
                                                      with_near_look(previous, NEAR, "fill"), previous_fused))
    # the near camera's own answer clears the flag whatever came in
    flagged = dataclasses.replace(invalid, picture_saw_next_stone=True)
    assert not with_near_look(flagged, NEAR, "fuse").picture_saw_next_stone
    assert not with_near_look(flagged, NEAR, "fill").picture_saw_next_stone


# ---- the estimator node, over real DDS ---------------------------------------------------------

@pytest.fixture(scope="module")
def first_view():
    """The simulator's first view (standing on stone 0) with its near depth."""
    from atrias_control.gaits.library import GaitLibrary
    from atrias_sim.camera import NearDepthCamera, TorsoCamera
    from atrias_sim.simulator import AtriasSimulator
    from atrias_sim.terrain import generate
    from atrias_sim.textures import Scenery, TextureSet
    from atrias_sim.view import take_view

    library, textures = GaitLibrary.load(), TextureSet()
    terrain = generate(6, seed=31)
    sim = AtriasSimulator(terrain, textures=textures)
    first = terrain.stones[1].x - terrain.stones[0].x
    sim.reset(*library.start_state(first, first), stance=terrain.stones[0].side)
    camera, near = TorsoCamera(sim.model, sim.robot.params.camera), NearDepthCamera(sim.model, sim.robot.params.near_camera)
    view = take_view(sim, Scenery(sim.model, textures, seed=31), camera, near)
    camera.close()
    near.close()
    return view


def view_messages(view, depth_encoding="32FC1"):
    from atrias_interfaces.joints import JOINT_NAMES

    image = Image(height=view.image.shape[0], width=view.image.shape[1], encoding="rgb8", step=view.image.shape[1] * 3,
                  data=view.image.tobytes())
    depth = Image(height=view.near_depth.shape[0], width=view.near_depth.shape[1], encoding=depth_encoding,
                  step=view.near_depth.shape[1] * 4, data=view.near_depth.astype("<f4").tobytes())
    state = JointState(name=list(JOINT_NAMES), position=list(view.joint_positions))
    for msg in (image, depth, state):
        msg.header.stamp.sec = 2
    return image, depth, state


def near_estimator(graph, **params):
    from atrias_interfaces import graph as interface
    from atrias_msgs.msg import StepLengthEstimate
    from atrias_perception.estimator_node import EstimatorNode

    executor, add, helper = graph
    node = add(EstimatorNode(near_camera="fuse", **params))
    estimates = []
    helper.create_subscription(StepLengthEstimate, interface.ESTIMATE, estimates.append, RELIABLE)
    publishers = [helper.create_publisher(kind, topic, interface.PICTURE) for kind, topic in
                  ((Image, interface.IMAGE), (Image, interface.NEAR_DEPTH), (JointState, interface.CAMERA_JOINT_STATES))]
    assert spin_until(executor, lambda: all(p.get_subscription_count() > 0 for p in publishers))
    assert node.near_camera == "fuse"
    return executor, estimates, publishers


def test_the_estimator_node_fuses_the_near_depth_of_the_same_exposure(graph, first_view):
    executor, estimates, (pub_image, pub_depth, pub_state) = near_estimator(graph)
    image, depth, state = view_messages(first_view)
    pub_image.publish(image)
    pub_state.publish(state)
    spin_until(executor, lambda: False, timeout_s=0.3)
    assert not estimates  # the picture waits for its depth
    pub_depth.publish(depth)
    assert spin_until(executor, lambda: estimates)
    estimate = estimates[0]
    assert estimate.valid and "near camera" in estimate.source, (estimate.source, estimate.status)
    assert estimate.step_length_m == pytest.approx(first_view.step_length_m, abs=0.015)
    # the node passes on whether the picture's own look stands (the message's default is False)
    assert estimate.picture_saw_next_stone == (estimate.source != "near camera")
    assert estimate.header.stamp == image.header.stamp and estimate.header.frame_id == "odom"  # REP 105


@pytest.mark.parametrize("send_depth, says", [(False, "no near depth on /camera/near/depth within 0.3 s"),
                                              (True, "near depth encoding must be 32FC1")])
def test_a_missing_or_malformed_near_depth_leaves_the_torso_cameras_estimate_and_says_so(graph, first_view,
                                                                                         send_depth, says):
    executor, estimates, (pub_image, pub_depth, pub_state) = near_estimator(graph, snapshot_timeout_s=0.3)
    image, depth, state = view_messages(first_view, depth_encoding="16UC1")
    if send_depth:
        pub_depth.publish(depth)
    pub_image.publish(image)
    pub_state.publish(state)
    assert spin_until(executor, lambda: estimates, timeout_s=5)
    estimate = estimates[0]
    assert says in estimate.status and "near camera" not in estimate.source
    assert estimate.valid and estimate.step_length_m == pytest.approx(first_view.step_length_m, abs=0.05)
    assert estimate.picture_saw_next_stone  # the torso camera's own look, passed on as such


def test_the_simulator_renders_the_near_depth_unless_told_not_to(graph):
    from atrias_sim.simulator_node import SimulatorNode

    executor, add, helper = graph
    without, with_near = SimulatorNode(steps=2, seed=1, near_camera=False), SimulatorNode(steps=2, seed=1)
    try:
        assert without.near_camera is None and with_near.near_camera is not None
    finally:
        for node in (without, with_near):
            node.close()
            node.destroy_node()


def test_the_depth_message_round_trips_to_the_same_array(first_view):
    from atrias_perception.estimator_node import depth_to_array

    _, depth, _ = view_messages(first_view)
    back = depth_to_array(depth)
    assert back.dtype == np.float32 and np.array_equal(np.isnan(back), np.isnan(first_view.near_depth))
    assert np.array_equal(back[np.isfinite(back)], first_view.near_depth[np.isfinite(first_view.near_depth)])
    depth.data = depth.data[:-4]
    with pytest.raises(ValueError, match="holds"):
        depth_to_array(depth)


def test_near_camera_off_on_the_command_line_reads_as_the_mode_not_a_boolean():
    """`-p near_camera:=off` is YAML's false; the estimator takes it as the mode "off"."""
    import subprocess
    import sys

    code = ("import rclpy; from atrias_perception.estimator_node import EstimatorNode; rclpy.init(args=sys.argv); "
            "node = EstimatorNode(); print('mode', node.near_camera); node.destroy_node(); rclpy.shutdown()")
    for value, mode in (("off", "off"), ("fuse", "fuse")):
        result = subprocess.run([sys.executable, "-c", "import sys; " + code, "--ros-args", "-p", f"near_camera:={value}"],
                                capture_output=True, text=True, timeout=120)
        assert result.returncode == 0 and f"mode {mode}" in result.stdout, result.stderr[-2000:]


@pytest.fixture(scope="module")
def dataset_rig():
    """A dataset world (sod-4's randomization) with its near camera, as `make eval-near-test` uses it."""
    from atrias_description.params import load_robot_params
    from atrias_perception.dataset import PRESETS, SceneRenderer
    from atrias_sim.camera import NearDepthCamera
    from atrias_sim.world import DATASET_NEAR_CAMERA

    renderer = SceneRenderer(PRESETS["sod-4"])
    camera = NearDepthCamera(renderer.model, load_robot_params().near_camera, camera_name=DATASET_NEAR_CAMERA,
                             hide_robot=True)
    yield renderer, camera
    camera.close()
    renderer.camera.close()


def dataset_scene(xs, lengths, camera=(0.0, 0.0, 0.95), jitter_deg=0.0, widths=None, ys=None):
    """A dataset scene record: stones at xs (behind, stance, next, ...), by default on alternating
    sides; the stance foot at x = 0, the torso camera at `camera` from it (up: above the tops)."""
    ys = ys or [0.32 if k % 2 else -0.32 for k in range(len(xs))]
    stones = [{"x": x, "y": y, "length": length, "width": width, "height": 0.15}
              for x, y, length, width in zip(xs, ys, lengths, widths or [0.75] * len(xs))]
    return {"stones": stones, "stance_x": 0.0, "step_length": xs[2], "camera": [camera[0], camera[1], 0.15 + camera[2]],
            "pitch_jitter": math.radians(jitter_deg), "background": 0, "stone_texture": 0, "light_seed": 5}


def test_the_finders_stone_lengths_are_the_terrains():
    from atrias_perception.near_stone import STONE_LENGTH_PRIOR_M
    from atrias_sim.terrain import TerrainConfig

    assert STONE_LENGTH_PRIOR_M == TerrainConfig().stone_length_range


def test_on_dataset_scenes_the_near_look_reads_one_stone_or_says_it_cannot(dataset_rig):
    from atrias_perception.near_test import near_look_of_scene

    renderer, camera = dataset_rig

    def near_look(scene):
        return near_look_of_scene(renderer, camera, scene, np.random.default_rng(3))[0]

    # the rig holds the near camera where the torso does: a plain step is read to the centimetre
    for step, camera_x, jitter in ((0.45, 0.05, 0.0), (0.62, -0.05, 2.0), (0.70, 0.15, -2.0)):
        result = near_look(dataset_scene([-0.6, 0.0, step, step + 0.6], [0.15, 0.16, 0.14, 0.15], (camera_x, 0.0, 0.95),
                                         jitter_deg=jitter))
        assert result.whole and abs(result.step_length_m - step) < 0.01, (step, result)
    # the next but one 0.16 m after the next: their tops run into one 0.30 m "stone" (was read whole, 7.7 cm off)
    result = near_look(dataset_scene([-0.6, 0.0, 0.79, 0.95], [0.15, 0.18, 0.16, 0.16], (0.156, 0.0, 0.95)))
    assert not result.whole and "no stone" in result.status, result
    # a step shorter than the stones: the next stone's top runs on from the stance stone's (was
    # read whole as the stone after it, 40 cm off)
    result = near_look(dataset_scene([-0.9, 0.02, 0.16, 0.57], [0.18, 0.19, 0.11, 0.17], (-0.09, 0.0, 0.95)))
    assert not result.whole and "no gap" in result.status, result
    # the next stone past the picture's top row: columns beside it show ground past its side, not
    # its far edge (sod-4's test scene 155: read whole, 7.7 cm short)
    result = near_look(dataset_scene([-0.837, 0.001, 0.825, 0.989], [0.13, 0.172, 0.198, 0.12], (-0.091, -0.061, 0.954),
                                     1.67, widths=[0.877, 0.835, 0.662, 0.769], ys=[-0.349, 0.304, -0.317, 0.308]))
    assert not result.whole and "runs out" in result.status, result
