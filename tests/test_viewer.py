"""The walk as a viewer sees it: TF frames from the URDF, the scene's markers, and bags a viewer
can decode. The kinematics and marker modules alone first, then a short walk through the graph."""

import math

import mujoco
import numpy as np
import pytest

from atrias_description.urdf import CAMERA_LINK, CAMERA_OPTICAL_FRAME, NEAR_CAMERA_LINK, NEAR_CAMERA_OPTICAL_FRAME
from atrias_description.urdf_kinematics import ODOM_FRAME, UrdfKinematics, planar_base, rotation_matrix
from atrias_sim.world import scene_spec

RNG = np.random.default_rng(11)
CAMERA_FRAMES = (CAMERA_LINK, CAMERA_OPTICAL_FRAME, NEAR_CAMERA_LINK, NEAR_CAMERA_OPTICAL_FRAME)
STATIC_CHILDREN = {"left_toe", "right_toe", *CAMERA_FRAMES}


@pytest.fixture(scope="module")
def mj():
    model = scene_spec().compile()
    return model, mujoco.MjData(model)


def _random_configuration(model, data):
    """Random base pose and hinge angles in MuJoCo; (base (x, z, pitch), hinge angles by name)."""
    data.qpos[:] = 0.0
    base = (float(RNG.uniform(-3, 3)), float(RNG.uniform(0.5, 1.5)), float(RNG.uniform(-0.5, 0.5)))
    for name, value in zip(("base_x", "base_z", "base_pitch"), base):
        data.qpos[model.jnt_qposadr[model.joint(name).id]] = value
    angles = {}
    for j in range(model.njnt):
        name = model.joint(j).name
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and name != "base_pitch":
            angles[name] = data.qpos[model.jnt_qposadr[j]] = float(RNG.uniform(-math.pi, math.pi))
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    return base, angles


def test_tf2_msgs_is_the_standard_message_a_ros_install_has():
    """The workspace's tf2_msgs (no wheel ships it) must be Jazzy's: same fields, same type hash,
    so real tf2 nodes and viewers take our /tf."""
    import json
    from pathlib import Path

    from ament_index_python.packages import get_package_share_directory
    from catkin_pkg.package import parse_package
    from rosbags.typesys import Stores, get_typestore
    from tf2_msgs.msg import TFMessage

    share = Path(get_package_share_directory("tf2_msgs"))
    description = json.loads((share / "msg" / "TFMessage.json").read_text())
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    assert description["type_hashes"][0]["hash_string"] == jazzy.hash_rihs01("tf2_msgs/msg/TFMessage")
    assert TFMessage.get_fields_and_field_types() == {"transforms": "sequence<geometry_msgs/TransformStamped>"}
    package = parse_package(str(Path(__file__).resolve().parents[1] / "src" / "tf2_msgs" / "package.xml"))
    package.validate()
    assert package.get_build_type() == "ament_cmake"


def test_tf_frames_pose_every_link_where_mujoco_has_it_in_odom(mj):
    """odom -> torso (planar base) then the URDF's joints: every body, both toes and the camera
    where MuJoCo puts them in the world, at random configurations."""
    model, data = mj
    kinematics = UrdfKinematics.load()
    for _ in range(20):
        base, angles = _random_configuration(model, data)
        odom_torso = planar_base(*base)
        for link in kinematics.links:
            pose = kinematics.pose(link, angles, odom_torso)
            if link in (f"{side}_toe" for side in ("left", "right")):
                np.testing.assert_allclose(pose[:3, 3], data.site(link).xpos, atol=1e-9, err_msg=link)
            elif link not in CAMERA_FRAMES:
                body = model.body(link)
                np.testing.assert_allclose(pose[:3, 3], data.xpos[body.id], atol=1e-9, err_msg=link)
                np.testing.assert_allclose(pose[:3, :3], data.xmat[body.id].reshape(3, 3), atol=1e-9, err_msg=link)
        for name, frame in (("torso_camera", CAMERA_OPTICAL_FRAME), ("near_camera", NEAR_CAMERA_OPTICAL_FRAME)):
            camera = model.camera(name).id
            optical = kinematics.pose(frame, angles, odom_torso)
            np.testing.assert_allclose(optical[:3, 3], data.cam_xpos[camera], atol=1e-9, err_msg=name)
            # MuJoCo's camera looks along -z with y up; the optical frame looks along +z with y down
            np.testing.assert_allclose(optical[:3, :3], data.cam_xmat[camera].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0]),
                                       atol=1e-9, err_msg=name)


def test_static_and_moving_transforms_make_one_tree_from_odom():
    kinematics = UrdfKinematics.load()
    angles = {name: 0.1 for name in kinematics.moving_joint_names}
    static = kinematics.static_transforms()
    moving = [planar_base(0.0, 1.0, 0.0), *kinematics.moving_transforms(angles)]
    assert {t.child for t in static} == STATIC_CHILDREN
    assert sorted(kinematics.moving_joint_names) == sorted(f"{side}_{j}" for side in ("left", "right") for j in
                                                           ("motor_a", "motor_b", "link3_hinge", "link4_hinge"))
    children = [t.child for t in static + moving]
    assert len(children) == len(set(children)) == len(kinematics.links), "each link has exactly one parent"
    parents = {t.child: t.parent for t in static + moving}
    for link in kinematics.links:  # every link reaches odom
        frame, hops = link, 0
        while frame != ODOM_FRAME and hops < 10:
            frame, hops = parents[frame], hops + 1
        assert frame == ODOM_FRAME, link
    for transform in static + moving:
        assert sum(v * v for v in transform.rotation) == pytest.approx(1.0)
        np.testing.assert_allclose(rotation_matrix(transform.rotation) @ rotation_matrix(transform.rotation).T,
                                   np.eye(3), atol=1e-12)
    with pytest.raises(KeyError, match="left_motor_a"):
        kinematics.moving_transforms({k: v for k, v in angles.items() if k != "left_motor_a"})


def test_the_simulator_reads_every_urdf_hinge_and_its_base(mj):
    from atrias_sim.simulator import AtriasSimulator
    from atrias_sim.terrain import generate

    sim = AtriasSimulator(generate(4, 0))
    kinematics = UrdfKinematics.load()
    assert sorted(sim.hinge_angles()) == sorted(kinematics.moving_joint_names)
    x, z, pitch = sim.base_pose()
    torso = sim.model.body("torso").id
    np.testing.assert_allclose(planar_base(x, z, pitch).matrix()[:3, 3], sim.data.xpos[torso], atol=1e-12)


def test_markers_draw_the_window_the_truth_and_the_prediction():
    from builtin_interfaces.msg import Time
    from visualization_msgs.msg import Marker

    from atrias_sim import markers
    from atrias_sim.terrain import generate

    terrain = generate(5, 3)
    step = markers.NextStep(step_index=1, next_stone_index=2, stance_toe_x=terrain.stones[1].x, foot_y=-0.16,
                            top_z=0.15, true_step_length_m=terrain.stones[2].x - terrain.stones[1].x)
    stamp = Time(sec=1, nanosec=5)
    scene = markers.impact_markers([(0, terrain.stones[0]), (1, terrain.stones[1]), (2, terrain.stones[2]), (3, None)],
                                   step, stamp, terrain.stones[2])
    by_ns = {}
    for marker in scene.markers:
        assert marker.header.frame_id == "odom" and marker.header.stamp == stamp
        by_ns.setdefault(marker.ns, []).append(marker)
    boxes = [m for m in by_ns[markers.NS_STONES] if m.action == Marker.ADD]
    assert [m.id for m in boxes] == [0, 1, 2] and all(m.type == Marker.CUBE for m in boxes)
    assert [m.action for m in by_ns[markers.NS_STONES] if m.id == 3] == [Marker.DELETE]  # a parked slot
    assert boxes[2].pose.position.x == terrain.stones[2].x and boxes[2].scale.x == terrain.stones[2].length
    truth = by_ns[markers.NS_TRUTH][0]
    assert truth.pose.position.x == pytest.approx(terrain.stones[2].x) and truth.color.r > 0.5 > truth.color.b
    assert by_ns[markers.NS_PREDICTION][0].action == Marker.DELETE  # the last step's prediction goes
    predicted = markers.prediction_markers(step, True, step.true_step_length_m + 0.02, 0.015, stamp)
    point = next(m for m in predicted.markers if m.ns == markers.NS_PREDICTION)
    assert point.pose.position.x == pytest.approx(terrain.stones[2].x + 0.02) and point.color.b > 0.5 > point.color.r
    bar = next(m for m in predicted.markers if m.ns == markers.NS_SIGMA)
    assert bar.type == Marker.LINE_LIST and bar.points[1].x - bar.points[0].x == pytest.approx(0.03)
    invalid = markers.prediction_markers(step, False, math.nan, math.nan, stamp, "out of view")
    assert {m.ns: m.action for m in invalid.markers if m.ns != markers.NS_LABEL} == {
        markers.NS_PREDICTION: Marker.DELETE, markers.NS_SIGMA: Marker.DELETE}
    assert "out of view" in next(m for m in invalid.markers if m.ns == markers.NS_LABEL).text


# ---- a short walk through the graph -----------------------------------------------------------
def _spin_until(executor, predicate, timeout_s=10.0):
    import time

    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    return predicate()


def _matrix(transform_msg):
    t, q = transform_msg.transform.translation, transform_msg.transform.rotation
    m = np.eye(4)
    m[:3, :3] = rotation_matrix((q.x, q.y, q.z, q.w))
    m[:3, 3] = (t.x, t.y, t.z)
    return m


def _lookup(transforms, frame, target=ODOM_FRAME):
    """Pose of `frame` in `target` from TransformStamped messages alone (what a tf listener does)."""
    by_child = {t.child_frame_id: t for t in transforms}
    pose = np.eye(4)
    while frame != target:
        transform = by_child[frame]
        pose = _matrix(transform) @ pose
        frame = transform.header.frame_id
    return pose


@pytest.fixture(scope="module")
def framed_walk(rclpy_context):
    """A 3-step truth-mode walk in one process, a helper recording what a viewer gets and
    answering each picture with a made-up estimate (truth + 1 cm, sigma 2 cm) for the markers."""
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import CameraInfo, Image, JointState
    from tf2_msgs.msg import TFMessage
    from visualization_msgs.msg import MarkerArray

    from atrias_control.controller_node import ControllerNode
    from atrias_interfaces import graph
    from atrias_msgs.msg import GroundTruthStep, NodeReady, StepLengthEstimate
    from atrias_sim.simulator_node import SimulatorNode

    rclpy = rclpy_context
    helper = rclpy.create_node("test_frames_viewer")
    got = {key: [] for key in ("tf", "tf_static", "info", "image", "camera_joints", "markers", "truth", "near_info",
                               "near_depth")}
    pub_estimate = helper.create_publisher(StepLengthEstimate, graph.ESTIMATE, graph.ESTIMATES)

    def on_truth(msg):
        got["truth"].append(msg)
        estimate = StepLengthEstimate(step_index=msg.step_index, step_length_m=msg.step_length_m + 0.01,
                                      uncertainty_m=0.02, valid=True, status="ok")
        estimate.header.stamp = msg.header.stamp
        pub_estimate.publish(estimate)

    for key, kind, topic in (("tf", TFMessage, graph.TF), ("tf_static", TFMessage, graph.TF_STATIC),
                             ("info", CameraInfo, graph.CAMERA_INFO), ("image", Image, graph.IMAGE),
                             ("camera_joints", JointState, graph.CAMERA_JOINT_STATES),
                             ("markers", MarkerArray, graph.MARKERS), ("near_info", CameraInfo, graph.NEAR_CAMERA_INFO),
                             ("near_depth", Image, graph.NEAR_DEPTH)):
        helper.create_subscription(kind, topic, got[key].append, graph.TOPIC_QOS[topic])
    helper.create_subscription(GroundTruthStep, graph.GROUND_TRUTH, on_truth, graph.READER)
    # the walk starts once this viewer is seen on /tf and the picture topics: it misses no frame
    helper.create_publisher(NodeReady, graph.READY, graph.LATEST).publish(NodeReady(
        node_name="/test_frames_viewer", role="viewer",
        subscribed_topics=[graph.TF, graph.MARKERS, graph.CAMERA_INFO, graph.NEAR_DEPTH, graph.NEAR_CAMERA_INFO,
                           graph.GROUND_TRUTH]))
    executor = SingleThreadedExecutor()
    sim = SimulatorNode(steps=3, seed=3, wait_for_nodes="atrias_controller,test_frames_viewer")
    controller = ControllerNode(mode="truth")
    for node in (helper, sim, controller):
        executor.add_node(node)
    try:
        result = sim.run(executor)
        _spin_until(executor, lambda: len(got["markers"]) >= 8, timeout_s=5)
        yield result, got, sim.sim.terrain, sim.tick
    finally:
        sim.camera.close()
        executor.shutdown()
        for node in (helper, sim, controller):
            node.destroy_node()


def test_tf_chain_and_camera_info_project_the_next_stone_where_the_simulators_camera_does(framed_walk):
    """For each step's picture: the next stone's top centre through /tf (odom -> torso) and
    /tf_static (torso -> camera link -> optical frame) and CameraInfo's K lands where MuJoCo's
    camera pose at the exposure and atrias_sim.camera.intrinsics put it (the dataset's model)."""
    from atrias_description.params import load_robot_params
    from atrias_sim.camera import intrinsics

    result, got, terrain, _ = framed_walk
    assert result["state"] == "finished", result
    assert len(got["tf_static"]) == 1 and {t.child_frame_id for t in got["tf_static"][0].transforms} == STATIC_CHILDREN
    model = scene_spec().compile()
    data = mujoco.MjData(model)
    k_sim = intrinsics(load_robot_params().camera)
    tf_at = {(m.transforms[0].header.stamp.sec, m.transforms[0].header.stamp.nanosec): m.transforms for m in got["tf"]}
    truth_at = {(t.header.stamp.sec, t.header.stamp.nanosec): t for t in got["truth"]}
    joints_at = {(j.header.stamp.sec, j.header.stamp.nanosec): j for j in got["camera_joints"]}
    checked = 0
    for info, image in zip(got["info"], got["image"]):
        assert info.header.frame_id == image.header.frame_id == CAMERA_OPTICAL_FRAME
        stamp = (info.header.stamp.sec, info.header.stamp.nanosec)
        stone = terrain.stones[truth_at[stamp].next_stone_index]
        point = np.array([stone.x, stone.y, stone.height, 1.0])
        optical = _lookup(list(tf_at[stamp]) + list(got["tf_static"][0].transforms), CAMERA_OPTICAL_FRAME)
        local = np.linalg.inv(optical) @ point
        k = np.array(info.k).reshape(3, 3)
        u_tf, v_tf, _ = k @ (local[:3] / local[2])
        # the simulator's camera model: MuJoCo's camera at the exposure's base pose (x right, y up,
        # looking along -z) and the cropped image's intrinsics
        joints = joints_at[stamp]
        data.qpos[:] = 0.0
        for name, value in zip(joints.name, joints.position):
            data.qpos[model.jnt_qposadr[model.joint(name).id]] = value
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        camera = model.camera("torso_camera").id
        cam = data.cam_xmat[camera].reshape(3, 3).T @ (point[:3] - data.cam_xpos[camera])
        u_sim, v_sim = k_sim.cx + k_sim.fx * cam[0] / -cam[2], k_sim.cy - k_sim.fy * cam[1] / -cam[2]
        assert local[2] > 0 and math.hypot(u_tf - u_sim, v_tf - v_sim) < 1.0, (stamp, u_tf, v_tf, u_sim, v_sim)
        assert 0 <= v_tf < info.height  # the next stone's centre row is in the picture
        checked += 1
    assert checked >= 4  # step 0's picture and the three impacts'


def test_the_near_depth_and_its_camera_info_put_each_pixel_on_the_stone_tops_or_the_ground(framed_walk):
    """Each near depth picture, back-projected through its CameraInfo's K and /tf (odom -> torso ->
    near camera optical frame), lands on the terrain: a stone's top or the ground at z = 0 (the
    robot's own legs in view are the few points elsewhere)."""
    from atrias_description.urdf import NEAR_CAMERA_OPTICAL_FRAME
    from atrias_perception.estimator_node import depth_to_array

    result, got, terrain, _ = framed_walk
    assert result["state"] == "finished", result
    tf_at = {(m.transforms[0].header.stamp.sec, m.transforms[0].header.stamp.nanosec): m.transforms for m in got["tf"]}
    levels = np.array(sorted({0.0, *(stone.height for stone in terrain.stones)}))
    assert len(got["near_info"]) == len(got["near_depth"]) >= 4
    for info, depth_msg in zip(got["near_info"], got["near_depth"]):
        assert info.header == depth_msg.header and info.header.frame_id == NEAR_CAMERA_OPTICAL_FRAME
        assert (info.width, info.height) == (depth_msg.width, depth_msg.height)
        depth = depth_to_array(depth_msg).astype(float)
        k = np.array(info.k).reshape(3, 3)
        v, u = np.nonzero(np.isfinite(depth))
        d = depth[v, u]
        rays = np.linalg.inv(k) @ np.stack([u, v, np.ones_like(u)]).astype(float)  # optical frame: z along the axis
        stamp = (info.header.stamp.sec, info.header.stamp.nanosec)
        optical = _lookup(list(tf_at[stamp]) + list(got["tf_static"][0].transforms), NEAR_CAMERA_OPTICAL_FRAME)
        world = optical[:3, :3] @ (rays * d) + optical[:3, 3:4]
        off_terrain = np.min(np.abs(world[2][:, None] - levels[None, :]), axis=1)
        assert np.mean(off_terrain < 0.02) > 0.9, (stamp, np.percentile(off_terrain, 90))
        # the ground row by row, its noise (a few mm a pixel) averaged over the row: a focal length
        # or principal point a few percent or pixels off tilts the rows by centimetres
        ground = np.abs(world[2]) < 0.03
        rows = [world[2][ground & (v == row)] for row in np.unique(v[ground])]
        row_means = [float(np.mean(z)) for z in rows if len(z) >= 20]
        # (a few rows at the picture's far edge or beside a stone's side are noisier: the 80th percentile)
        assert len(row_means) >= 20 and np.percentile(np.abs(row_means), 80) < 0.0025, (stamp, np.round(row_means, 4))


def test_tf_comes_every_10_ms_of_sim_time_and_at_each_impact(framed_walk):
    result, got, _, ticks = framed_walk
    stamps = sorted(m.transforms[0].header.stamp.sec + 1e-9 * m.transforms[0].header.stamp.nanosec for m in got["tf"])
    picture_stamps = {i.header.stamp.sec + 1e-9 * i.header.stamp.nanosec for i in got["info"]}
    assert all(any(abs(s - p) < 1e-9 for s in stamps) for p in picture_stamps)
    assert ticks // 10 <= len(stamps) <= ticks // 10 + len(picture_stamps) + 1
    assert max(np.diff(stamps)) <= 0.010 + 1e-9
    transforms = got["tf"][-1].transforms
    assert len(transforms) == 9 and transforms[0].header.frame_id == ODOM_FRAME and transforms[0].child_frame_id == "torso"


def test_markers_show_the_window_the_truth_and_the_estimate_of_each_step(framed_walk):
    from visualization_msgs.msg import Marker

    from atrias_sim import markers

    _, got, terrain, _ = framed_walk
    truths = {t.step_index: t for t in got["truth"]}
    scenes = [m for m in got["markers"] if any(x.ns == markers.NS_TRUTH for x in m.markers)]
    predictions = [m for m in got["markers"] if any(x.ns == markers.NS_PREDICTION and x.action == Marker.ADD
                                                    for x in m.markers)]
    assert len(scenes) == len(predictions) == 4  # step 0 and the three impacts
    for scene, prediction in zip(scenes, predictions):
        truth_marker = next(x for x in scene.markers if x.ns == markers.NS_TRUTH)
        stamp = truth_marker.header.stamp
        truth = next(t for t in truths.values() if t.header.stamp == stamp)
        next_stone = terrain.stones[truth.next_stone_index]
        assert truth_marker.pose.position.x == pytest.approx(next_stone.x, abs=1e-9)
        boxes = [x for x in scene.markers if x.ns == markers.NS_STONES and x.action == Marker.ADD]
        assert any(b.pose.position.x == next_stone.x and b.pose.position.y == next_stone.y for b in boxes)
        point = next(x for x in prediction.markers if x.ns == markers.NS_PREDICTION)
        assert point.header.stamp == stamp
        assert point.pose.position.x == pytest.approx(next_stone.x + 0.01, abs=1e-9)
        bar = next(x for x in prediction.markers if x.ns == markers.NS_SIGMA)
        assert bar.points[1].x - bar.points[0].x == pytest.approx(0.04)


# ---- bags: what `atrias bag info` and `atrias bag check` say ------------------------------------
def _write_bag(path, connections):
    """A rosbag2 MCAP bag: connections = [(topic, type, msgdef or None (the typestore's), [raw CDR, ...])]."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from atrias_bringup.bag import project_typestore

    typestore = project_typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic, kind, msgdef, messages in connections:
            extra = {"msgdef": msgdef, "rihs01": typestore.hash_rihs01(kind)} if msgdef is not None else {}
            connection = writer.add_connection(topic, kind, typestore=typestore, **extra)
            for i, data in enumerate(messages):
                writer.write(connection, 1_000_000_000 + i * 500_000_000, data)
    return typestore


def _tf_cdr(typestore, x):
    t = typestore.types
    stamped = t["geometry_msgs/msg/TransformStamped"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="odom"),
        child_frame_id="torso",
        transform=t["geometry_msgs/msg/Transform"](translation=t["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=1.0),
                                                   rotation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
    return bytes(typestore.serialize_cdr(t["tf2_msgs/msg/TFMessage"](transforms=[stamped]), "tf2_msgs/msg/TFMessage"))


def _cli(*args):
    import os
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "atrias_bringup.cli", *args], capture_output=True, text=True,
                          timeout=60, env=dict(os.environ))


def test_bag_info_and_check_of_a_good_bag(tmp_path):
    from atrias_bringup.bag import bag_info, check_bag, project_typestore

    typestore = project_typestore()
    _write_bag(tmp_path / "bag", [("/tf", "tf2_msgs/msg/TFMessage", None, [_tf_cdr(typestore, x) for x in (0.0, 0.1, 0.2)]),
                                  ("/empty", "std_msgs/msg/String", None, [])])
    info = bag_info(tmp_path / "bag")
    assert info["message_count"] == 3 and info["duration_s"] == pytest.approx(1.0)
    assert info["topics"] == [{"topic": "/empty", "type": "std_msgs/msg/String", "count": 0},
                              {"topic": "/tf", "type": "tf2_msgs/msg/TFMessage", "count": 3}]
    report = check_bag(tmp_path / "bag")
    assert report["problems"] == [] and set(report["schemas"]) == {"tf2_msgs/msg/TFMessage", "std_msgs/msg/String"}
    assert check_bag(next((tmp_path / "bag").glob("*.mcap")))["problems"] == []  # the MCAP file alone too
    shown = _cli("bag", "info", str(tmp_path / "bag"))
    assert shown.returncode == 0, shown.stderr
    assert "/tf" in shown.stdout and "tf2_msgs/msg/TFMessage" in shown.stdout and "duration:  1.000 s" in shown.stdout
    checked = _cli("bag", "check", str(tmp_path / "bag"))
    assert checked.returncode == 0 and checked.stdout.startswith("ok: 2 schemas"), checked.stdout + checked.stderr


def test_bag_check_finds_what_a_viewer_could_not_decode(tmp_path):
    """A schema without its nested definitions (a viewer cannot resolve the types), one with a
    field name ROS 2 forbids, and a message its own schema does not decode."""
    from atrias_bringup.bag import check_bag, project_typestore

    typestore = project_typestore()
    good = _tf_cdr(typestore, 0.0)
    _write_bag(tmp_path / "bag", [
        ("/tf", "tf2_msgs/msg/TFMessage", "geometry_msgs/TransformStamped[] transforms\n", [good]),
        ("/odd", "std_msgs/msg/String", "string Data\n", [b"\x00\x01\x00\x00\x01\x00\x00\x00\x00"]),
        ("/short", "std_msgs/msg/Header", None, [good[:6]]),
    ])
    problems = "\n".join(check_bag(tmp_path / "bag")["problems"])
    assert "geometry_msgs/TransformStamped is used but not defined" in problems
    assert "bad field name 'Data'" in problems
    assert "/short: its first message does not decode with its schema alone" in problems
    checked = _cli("bag", "check", str(tmp_path / "bag"))
    assert checked.returncode == 1 and "FAIL: 3 schemas" in checked.stdout


@pytest.mark.parametrize("make, message", [
    (lambda tmp: tmp / "absent", "no such file or folder"),
    (lambda tmp: (tmp / "plain").mkdir() or tmp / "plain", "has no metadata.yaml"),
    (lambda tmp: (tmp / "notes.txt").write_text("hello") and tmp / "notes.txt", "is not a bag"),
    (lambda tmp: (tmp / "fake.mcap").write_bytes(b"not an mcap file at all") and tmp / "fake.mcap", "not a readable bag"),
])
@pytest.mark.parametrize("verb", ["info", "check"])
def test_bag_commands_refuse_what_is_not_a_bag_in_words(tmp_path, make, message, verb):
    result = _cli("bag", verb, str(make(tmp_path)))
    assert result.returncode != 0 and message in result.stderr and "Traceback" not in result.stderr, result.stderr
