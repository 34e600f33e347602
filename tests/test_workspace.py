"""Workspace foundation: package manifests, interfaces over real DDS, the project CLI and bags."""

import ast
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["atrias_msgs", "tf2_msgs", "atrias_description", "atrias_interfaces", "atrias_control", "atrias_sim",
            "atrias_perception", "atrias_bringup"]
# Python modules that are not ROS packages, by the rosdep key a package.xml names them with
PYTHON_KEYS = {"numpy": "python3-numpy", "torch": "python3-torch", "cv2": "python3-opencv", "mujoco": "python3-mujoco",
               "casadi": "python3-casadi", "matplotlib": "python3-matplotlib", "yaml": "python3-yaml",
               "tqdm": "python3-tqdm", "ray": "python3-ray", "rosbags": "python3-rosbags"}
RUN_ELSEWHERE = {"bpy", "mathutils"}  # Blender's own modules: blender_worker.py runs inside Blender


@pytest.mark.parametrize("name", PACKAGES)
def test_package_xml_is_valid_format_3(name):
    from catkin_pkg.package import parse_package

    package = parse_package(str(ROOT / "src" / name / "package.xml"))
    package.validate()
    assert package.name == name
    assert package.package_format == 3
    build_type = package.get_build_type()
    assert build_type == ("ament_cmake" if name in ("atrias_msgs", "tf2_msgs") else "ament_python")


def _imported_roots(name):
    """The top-level modules a package's Python code imports (at module level or inside functions)."""
    roots = set()
    for path in (ROOT / "src" / name / name).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                roots.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                roots.add(node.module.split(".")[0])
    return roots


@pytest.mark.parametrize("name", [n for n in PACKAGES if (ROOT / "src" / n / "setup.py").exists()])
def test_package_xml_declares_what_the_package_imports(name):
    """Every ROS package and third-party module a package imports is an exec_depend of its
    package.xml (a full ROS install resolves them with rosdep)."""
    from catkin_pkg.package import parse_package

    package = parse_package(str(ROOT / "src" / name / "package.xml"))
    declared = {d.name for d in package.exec_depends}
    ros_packages = {p.parent.name for p in (ROOT / "src").glob("*/package.xml")}
    needed = set()
    for root in _imported_roots(name) - {name, "__future__"} - set(sys.stdlib_module_names) - RUN_ELSEWHERE:
        if root in PYTHON_KEYS:
            needed.add(PYTHON_KEYS[root])
        else:
            assert root in ros_packages or root.endswith(("_msgs", "_interfaces")) or root in ("rclpy", "ament_index_python"), \
                f"{name} imports {root}: give it a rosdep key in PYTHON_KEYS and an exec_depend"
            needed.add(root)
    assert needed <= declared, f"{name}/package.xml lacks exec_depend {sorted(needed - declared)}"


def _console_scripts(name):
    """The executable names of a package's setup.py console_scripts."""
    for node in ast.walk(ast.parse((ROOT / "src" / name / "setup.py").read_text(encoding="utf-8"))):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            return [script.split("=")[0].strip() for script in ast.literal_eval(node.value).get("console_scripts", [])]
    return []


EXECUTABLES = [(path.parent.name, executable) for path in sorted((ROOT / "src").glob("*/setup.py"))
               for executable in _console_scripts(path.parent.name)]


def test_every_node_package_has_its_executables_listed():
    assert {name for name, _ in EXECUTABLES} >= {"atrias_control", "atrias_sim", "atrias_perception", "atrias_bringup"}


@pytest.mark.parametrize("name, executable", EXECUTABLES)
def test_python_packages_install_executables_where_ros2_run_looks(name, executable):
    """ros2 run looks in <prefix>/lib/<package>/ (the colcon workspace: ros2_ws/install/<package>)."""
    from ament_index_python.packages import get_package_prefix

    lib = Path(get_package_prefix(name)) / "lib" / name
    assert lib.is_dir(), f"{lib} missing: setup.cfg must set install_scripts=$base/lib/{name}"
    path = lib / executable
    assert path.is_file(), f"{path} missing: rebuild the workspace (make setup)"
    assert os.access(path, os.X_OK), f"{path} is not executable"


def _spin_until(executor, predicate, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return predicate()


def test_step_length_estimate_crosses_real_dds(rclpy_context, unique_topic):
    from rclpy.executors import SingleThreadedExecutor

    from atrias_msgs.msg import StepLengthEstimate

    rclpy = rclpy_context
    talker = rclpy.create_node("test_talker")
    listener = rclpy.create_node("test_listener")
    received = []
    listener.create_subscription(StepLengthEstimate, unique_topic, received.append, 10)
    publisher = talker.create_publisher(StepLengthEstimate, unique_topic, 10)
    executor = SingleThreadedExecutor()
    executor.add_node(talker)
    executor.add_node(listener)
    message = StepLengthEstimate(step_index=7, step_length_m=0.634, camera_to_stone_m=0.512,
                                 camera_offset_m=0.122, uncertainty_m=0.01, valid=True,
                                 inference_latency_s=0.004, status="ok")
    message.header.stamp.sec = 12
    message.header.frame_id = "stance_toe"
    try:
        assert _spin_until(executor, lambda: publisher.get_subscription_count() > 0)
        deadline = time.monotonic() + 10
        while not received and time.monotonic() < deadline:
            publisher.publish(message)
            executor.spin_once(timeout_sec=0.1)
        assert received, "no message arrived over DDS"
        got = received[0]
        assert got.step_index == 7 and got.valid and got.status == "ok"
        assert got.step_length_m == pytest.approx(0.634)
        assert got.header.stamp.sec == 12 and got.header.frame_id == "stance_toe"
    finally:
        executor.shutdown()
        talker.destroy_node()
        listener.destroy_node()


def _cli(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "atrias_bringup.cli", *args], capture_output=True,
                          text=True, timeout=timeout, env=dict(os.environ))


class _Publisher:
    """Publishes messages from a background thread while a CLI subprocess runs."""

    def __init__(self, rclpy, topic, make_message, msg_type, period=0.05):
        from rclpy.executors import SingleThreadedExecutor

        self.node = rclpy.create_node("test_cli_publisher")
        self.publisher = self.node.create_publisher(msg_type, topic, 10)
        self.sent = []
        self.sent_at = []  # time.monotonic() of each publish
        self.make_message = make_message
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, args=(period,), daemon=True)

    def _run(self, period):
        while not self.stop.is_set():
            message = self.make_message(len(self.sent))
            self.publisher.publish(message)
            self.sent.append(message)
            self.sent_at.append(time.monotonic())
            self.executor.spin_once(timeout_sec=period)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(5)
        self.executor.shutdown()
        self.node.destroy_node()


def _torque_command(i):
    from atrias_msgs.msg import JointTorqueCommand

    message = JointTorqueCommand(tick=i, joint_names=["left_motor_a", "left_motor_b"], motor_torque=[0.5 * i, -1.25])
    message.header.stamp.sec = i
    return message


def test_cli_records_an_mcap_bag_that_rosbags_reads_back(rclpy_context, unique_topic, tmp_path):
    from rosbags.highlevel import AnyReader

    from atrias_bringup.bag import project_typestore
    from atrias_msgs.msg import JointTorqueCommand

    bag_dir = tmp_path / "bag"
    with _Publisher(rclpy_context, unique_topic, _torque_command, JointTorqueCommand) as pub:
        result = _cli("bag", "record", "-o", str(bag_dir), "--duration", "3", "--wait", "5", unique_topic)
        sent = list(pub.sent)
    assert result.returncode == 0, result.stderr
    assert list(bag_dir.glob("*.mcap")), "no MCAP file written"
    with AnyReader([bag_dir], default_typestore=project_typestore()) as reader:
        connections = [c for c in reader.connections if c.topic == unique_topic]
        assert connections and connections[0].msgtype == "atrias_msgs/msg/JointTorqueCommand"
        messages = [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages(connections=connections)]
    assert len(messages) >= 5
    by_tick = {m.tick: m for m in sent}
    for message in messages:
        original = by_tick[message.tick]
        assert list(message.joint_names) == list(original.joint_names)
        assert list(message.motor_torque) == pytest.approx(list(original.motor_torque))
        assert message.header.stamp.sec == original.header.stamp.sec


def test_cli_records_with_sim_time_from_clock(rclpy_context, unique_topic, tmp_path):
    """`atrias bag record --use-sim-time`: each message is stamped with the last /clock received
    (here 100 s, 101 s, ...), not the wall clock, and /clock itself is not recorded unless asked."""
    from rosbags.rosbag2 import Reader
    from rosgraph_msgs.msg import Clock

    from atrias_msgs.msg import JointTorqueCommand

    def clock(i):
        message = Clock()
        message.clock.sec = 100 + i
        return message

    bag_dir = tmp_path / "bag"
    with _Publisher(rclpy_context, "/clock", clock, Clock, period=0.1) as clocks, \
            _Publisher(rclpy_context, unique_topic, _torque_command, JointTorqueCommand):
        result = _cli("bag", "record", "-o", str(bag_dir), "--duration", "3", "--wait", "5", "--use-sim-time",
                      unique_topic)
        published = {m.clock.sec * 1_000_000_000 for m in clocks.sent}
    assert result.returncode == 0, result.stderr
    with Reader(bag_dir) as bag:
        assert [c.topic for c in bag.connections] == [unique_topic]
        stamps = [stamp for _, stamp, _ in bag.messages()]
    assert len(stamps) >= 5 and stamps == sorted(stamps)
    assert set(stamps) <= published, sorted(set(stamps) - published)[:3]  # sim time, never the wall clock


def test_cli_topic_echo_prints_yaml(rclpy_context, unique_topic):
    import yaml

    from atrias_msgs.msg import JointTorqueCommand

    with _Publisher(rclpy_context, unique_topic, _torque_command, JointTorqueCommand):
        result = _cli("topic", "echo", unique_topic, "-n", "1")
    assert result.returncode == 0, result.stderr
    document = yaml.safe_load(result.stdout.split("---")[0])
    assert document["joint_names"] == ["left_motor_a", "left_motor_b"]
    assert document["motor_torque"][1] == pytest.approx(-1.25)


def test_cli_topic_list_and_hz(rclpy_context, unique_topic):
    from atrias_msgs.msg import JointTorqueCommand

    with _Publisher(rclpy_context, unique_topic, _torque_command, JointTorqueCommand, period=0.02) as publisher:
        listing = _cli("topic", "list", "-t", "--wait", "5")  # discovery takes over 2 s on a loaded machine
        started = time.monotonic()
        rate = _cli("topic", "hz", unique_topic, "--duration", "2")
        during = [t for t in publisher.sent_at if t >= started]
    assert f"{unique_topic} [atrias_msgs/msg/JointTorqueCommand]" in listing.stdout
    assert rate.returncode == 0, rate.stdout + rate.stderr
    measured = float(re.search(r"average rate ([0-9.]+) Hz", rate.stdout).group(1))
    published = (len(during) - 1) / (during[-1] - during[0])  # what the publisher kept meanwhile (~50 Hz)
    assert measured > 10 and measured == pytest.approx(published, rel=0.15), (rate.stdout, published)


@pytest.mark.parametrize("package, node, parameter, says", [
    ("atrias_perception", "step_length_estimator", "fusion:=kalman", "fusion must be one of"),
    ("atrias_perception", "step_length_estimator", "near_camera:=lidar", "near_camera must be one of"),
    ("atrias_sim", "simulator_node", "steps:=-3", "steps must be at least 1"),
    ("atrias_sim", "simulator_node", "texture_pool:=photos", "texture_pool must be one of walk, train, held_out"),
    ("atrias_control", "controller_node", "mode:=blind", "mode must be 'perception' or 'truth'"),
    ("atrias_sim", "simulator_node", "steps:=abc", "expecting type 'INTEGER'"),  # rclpy's own refusal
    ("atrias_perception", "step_length_estimator", "weights:=/no/such.pt", "/no/such.pt not found"),
    ("atrias_perception", "step_length_estimator", "max_uncertainty_m:=0.0", "max_uncertainty_m must be positive"),
    ("atrias_perception", "step_length_estimator", "weights:=''", "weights must name the step-length network"),
])
def test_a_node_with_a_bad_parameter_says_which_and_exits_2(package, node, parameter, says):
    result = _cli("run", package, node, "--ros-args", "-p", parameter)
    assert result.returncode == 2 and says in result.stderr and "Traceback" not in result.stderr, result.stderr


NODE_CONFIGS = [("atrias_sim", "simulator_node", "simulator.yaml", "atrias_sim.simulator_node", "steps:=-3",
                 "steps must be at least 1"),
                ("atrias_perception", "step_length_estimator", "step_length_estimator.yaml",
                 "atrias_perception.estimator_node", "fusion:=kalman", "fusion must be one of"),
                ("atrias_control", "controller_node", "controller.yaml", "atrias_control.controller_node", "mode:=blind",
                 "mode must be 'perception' or 'truth'")]


@pytest.mark.parametrize("package, node, config, module, parameter, says", NODE_CONFIGS)
def test_each_node_ships_its_parameter_defaults_as_a_ros_params_file(package, node, config, module, parameter, says):
    """config/<node>.yaml (installed to share/<package>/config) holds every declared parameter at
    its default, of its type; the node takes the file (a bad -p after it is still refused)."""
    import importlib

    from ament_index_python.packages import get_package_share_directory
    from rclpy.parameter import parameter_dict_from_yaml_file, parameter_value_to_python

    from atrias_interfaces import graph

    path = Path(get_package_share_directory(package)) / "config" / config
    assert path.is_file(), f"{path} missing: setup.py must install config/{config}"
    node_module = importlib.import_module(module)
    node_name = {"simulator_node": graph.SIMULATOR, "step_length_estimator": graph.ESTIMATOR,
                 "controller_node": graph.CONTROLLER}[node]
    parameters = parameter_dict_from_yaml_file(str(path), target_nodes=[node_name])  # the node's own key
    from_file = {name: parameter_value_to_python(p.value) for name, p in parameters.items()}
    declared = node_module.PARAMETERS
    assert from_file == declared and all(type(from_file[k]) is type(v) for k, v in declared.items())
    result = _cli("run", package, node, "--ros-args", "--params-file", str(path), "-p", parameter)
    assert result.returncode == 2 and says in result.stderr and "Traceback" not in result.stderr, result.stderr


def test_a_simulator_whose_walk_cannot_start_says_why_and_exits_1():
    result = _cli("run", "atrias_sim", "simulator_node", "--ros-args", "-p", "steps:=2", "-p", "wait_for_nodes:=nobody",
                  "-p", "startup_timeout_s:=0.5")
    assert result.returncode == 1 and "nobody (not ready)" in result.stdout + result.stderr, result


def test_cli_run_reports_unknown_executable():
    result = _cli("run", "atrias_control", "no_such_node")
    assert result.returncode != 0
    assert "no executable 'no_such_node'" in result.stderr
