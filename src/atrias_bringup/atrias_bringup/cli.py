"""`atrias`: what `ros2 run`, `ros2 topic list/echo/hz` and `ros2 bag record` give a full ROS
install, for this pip-only one (ros2cli is not on PyPI).

  atrias run <package> <executable> [args...]
  atrias topic list [-t]
  atrias topic echo <topic> [-n N] [--full]
  atrias topic hz <topic> [--duration S]
  atrias bag record -o <bag_dir> (-a | <topic> ...) [--duration S] [--use-sim-time]
  atrias bag info <bag>      topics, types, message counts, duration
  atrias bag check <bag>     can a viewer decode every channel from the file's own schemas?
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from atrias_bringup.bag import message_class


def _find_executable(package: str, executable: str) -> str:
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError:
        raise SystemExit(f"atrias run: package '{package}' not found (is ros2_ws built and sourced?)") from None
    path = os.path.join(prefix, "lib", package, executable)
    if not os.access(path, os.X_OK):
        available = sorted(os.listdir(os.path.join(prefix, "lib", package))) if os.path.isdir(
            os.path.join(prefix, "lib", package)) else []
        raise SystemExit(f"atrias run: no executable '{executable}' in package '{package}'; available: {available}")
    return path


def cmd_run(args) -> int:
    path = _find_executable(args.package, args.executable)
    os.execv(path, [path, *args.args])
    return 0  # not reached


def _graph_node(name: str):
    import rclpy

    rclpy.init()
    return rclpy.create_node(name, start_parameter_services=False)


def _wait_for_topics(node, timeout_s: float, wanted: str | None = None):
    import rclpy

    deadline = time.monotonic() + timeout_s
    topics = []
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
        topics = node.get_topic_names_and_types()
        if wanted is None or any(name == wanted for name, _ in topics):
            if wanted is not None:
                break
    return topics


def cmd_topic_list(args) -> int:
    node = _graph_node("atrias_topic_list")
    for name, types in sorted(_wait_for_topics(node, args.wait)):
        print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def _topic_type(node, topic: str, timeout_s: float) -> str:
    for name, types in _wait_for_topics(node, timeout_s, topic):
        if name == topic:
            return types[0]
    raise SystemExit(f"topic '{topic}' is not published (waited {timeout_s:.0f} s)")


def to_plain(msg, full: bool = False, max_items: int = 16):
    """A ROS message as plain Python data (what `ros2 topic echo` prints as YAML)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {field: to_plain(getattr(msg, field), full, max_items) for field in msg.get_fields_and_field_types()}
    if isinstance(msg, (bytes, bytearray)):
        msg = list(msg)
    if hasattr(msg, "tolist"):
        msg = msg.tolist()
    if isinstance(msg, (list, tuple)) or type(msg).__name__ == "array":
        items = [to_plain(item, full, max_items) for item in list(msg)]
        if not full and len(items) > max_items:
            return items[:max_items] + [f"... ({len(items)} items)"]
        return items
    return msg


def _qos_for(node, topic: str):
    """Match the publisher's reliability so sensor-data topics are received too."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    infos = node.get_publishers_info_by_topic(topic)
    reliable = all(info.qos_profile.reliability == ReliabilityPolicy.RELIABLE for info in infos) if infos else True
    return QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT)


def cmd_topic_echo(args) -> int:
    import rclpy
    import yaml

    node = _graph_node("atrias_topic_echo")
    cls = message_class(_topic_type(node, args.topic, args.wait))
    received = []

    def callback(msg):
        received.append(1)
        sys.stdout.write(yaml.safe_dump(to_plain(msg, args.full), sort_keys=False) + "---\n")
        sys.stdout.flush()

    node.create_subscription(cls, args.topic, callback, _qos_for(node, args.topic))
    try:
        while rclpy.ok() and (args.count <= 0 or len(received) < args.count):
            rclpy.spin_once(node, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    return 0


def cmd_topic_hz(args) -> int:
    import rclpy

    node = _graph_node("atrias_topic_hz")
    cls = message_class(_topic_type(node, args.topic, args.wait))
    stamps = []

    def callback(_msg, info):
        # The publisher's source time, not the time of taking: a reader that starts late takes its backlog in
        # one burst, which would overstate the rate.
        stamps.append(info["source_timestamp"] * 1e-9)

    node.create_subscription(cls, args.topic, callback, _qos_for(node, args.topic))
    end = time.monotonic() + args.duration
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    if len(stamps) < 2:
        print(f"{args.topic}: fewer than 2 messages in {args.duration} s")
        return 1
    periods = [b - a for a, b in zip(stamps, stamps[1:])]
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    print(f"{args.topic}: average rate {rate:.3f} Hz, min {min(periods):.6f} s, max {max(periods):.6f} s, "
          f"window {len(stamps)}")
    return 0


def cmd_bag_record(args) -> int:
    import rclpy

    from atrias_bringup.bag import BagRecorder

    node = _graph_node("atrias_bag_record")
    topics = _wait_for_topics(node, args.wait, None if args.all else args.topics[-1] if args.topics else None)
    recorder = BagRecorder(node, args.output, topics=None if args.all else args.topics, available=topics,
                           use_sim_time=args.use_sim_time)
    print(f"recording {', '.join(recorder.topics)} -> {args.output}", flush=True)
    end = time.monotonic() + args.duration if args.duration > 0 else float("inf")
    try:
        while rclpy.ok() and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
            if args.all:
                recorder.add_new_topics(node.get_topic_names_and_types())
    except KeyboardInterrupt:
        pass
    finally:
        recorder.close()
    print(f"wrote {recorder.message_count} messages to {args.output}")
    return 0


def cmd_bag_info(args) -> int:
    import json

    from atrias_bringup.bag import BagError, bag_info, format_bag_info

    try:
        info = bag_info(args.bag)
    except BagError as error:
        raise SystemExit(f"atrias bag info: {error}") from None
    print(json.dumps(info, indent=2) if args.json else format_bag_info(info))
    return 0


def cmd_bag_check(args) -> int:
    from atrias_bringup.bag import BagError, check_bag

    try:
        report = check_bag(args.bag)
    except BagError as error:
        raise SystemExit(f"atrias bag check: {error}") from None
    for problem in report["problems"]:
        print(problem)
    verdict = "FAIL" if report["problems"] else "ok"
    print(f"{verdict}: {len(report['schemas'])} schemas in {len(report['files'])} MCAP file(s), "
          f"{len(report['problems'])} problem(s)")
    return 1 if report["problems"] else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="atrias", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a package executable (like `ros2 run`)")
    run.add_argument("package")
    run.add_argument("executable")
    run.add_argument("args", nargs=argparse.REMAINDER)
    run.set_defaults(func=cmd_run)

    topic = sub.add_parser("topic", help="inspect topics").add_subparsers(dest="verb", required=True)
    t_list = topic.add_parser("list")
    t_list.add_argument("-t", "--show-types", action="store_true")
    t_list.add_argument("--wait", type=float, default=1.0, help="discovery time [s]")
    t_list.set_defaults(func=cmd_topic_list)
    t_echo = topic.add_parser("echo")
    t_echo.add_argument("topic")
    t_echo.add_argument("-n", "--count", type=int, default=0, help="stop after N messages (0: never)")
    t_echo.add_argument("--full", action="store_true", help="print long arrays in full")
    t_echo.add_argument("--wait", type=float, default=5.0)
    t_echo.set_defaults(func=cmd_topic_echo)
    t_hz = topic.add_parser("hz", help="publish rate, from the publisher's source timestamps")
    t_hz.add_argument("topic")
    t_hz.add_argument("--duration", type=float, default=5.0)
    t_hz.add_argument("--wait", type=float, default=5.0)
    t_hz.set_defaults(func=cmd_topic_hz)

    bag = sub.add_parser("bag", help="record and inspect bags").add_subparsers(dest="verb", required=True)
    record = bag.add_parser("record", help="record to an MCAP rosbag2 (like `ros2 bag record -s mcap`)")
    record.add_argument("topics", nargs="*")
    record.add_argument("-a", "--all", action="store_true")
    record.add_argument("-o", "--output", required=True, help="bag folder to create")
    record.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0: on Ctrl-C)")
    record.add_argument("--wait", type=float, default=2.0)
    record.add_argument("--use-sim-time", action="store_true",
                        help="stamp messages with the last /clock received (the walk's time), not the wall clock")
    record.set_defaults(func=cmd_bag_record)
    info = bag.add_parser("info", help="topics, types, message counts and duration (like `ros2 bag info`)")
    info.add_argument("bag", help="a rosbag2 folder or an .mcap/.db3 file")
    info.add_argument("--json", action="store_true", help="print JSON")
    info.set_defaults(func=cmd_bag_info)
    check = bag.add_parser("check", help="every schema a ros2msg definition a viewer can decode (exit 1 if not)")
    check.add_argument("bag", help="a rosbag2 folder or an .mcap file")
    check.set_defaults(func=cmd_bag_check)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "verb", None) == "record" and not args.all and not args.topics:
        raise SystemExit("atrias bag record: name topics or pass -a")
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # `atrias topic echo ... | head`: the reader left, as with any CLI
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
