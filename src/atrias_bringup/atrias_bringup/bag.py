"""Record live topics into an MCAP rosbag2 with `rosbags` (the format `ros2 bag record -s mcap`
writes). Messages are stored as received (serialized CDR), stamped with the receive time."""

from __future__ import annotations

import glob
import os
from pathlib import Path

from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


def project_typestore():
    """The Jazzy typestore plus every interface package found on AMENT_PREFIX_PATH that it lacks."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    extra = {}
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        for path in glob.glob(os.path.join(prefix, "share", "atrias_*", "msg", "*.msg")):
            package = Path(path).parts[-3]
            name = f"{package}/msg/{Path(path).stem}"
            if name not in typestore.fielddefs:
                extra.update(get_types_from_msg(Path(path).read_text(encoding="utf-8"), name))
    typestore.register(extra)
    return typestore


def message_class(type_name: str):
    """'pkg/msg/Type' -> the Python message class."""
    import importlib

    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


class BagRecorder:
    def __init__(self, node, output: str | os.PathLike, topics=None, available=None, best_effort_topics=(), qos=None):
        """qos: {topic: QoSProfile} to subscribe with (e.g. transient local where the publisher
        keeps history); other topics are matched to their publishers' reliability."""
        self._node = node
        self._message_class = message_class
        self.typestore = project_typestore()
        self.writer = Writer(Path(output), version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.message_count = 0
        # Topics known to be published best-effort (sensor data) even if no publisher exists yet.
        self._best_effort = set(best_effort_topics)
        self._qos = dict(qos or {})
        self._connections = {}
        self._subscriptions = []
        available = dict((name, types[0]) for name, types in (available or node.get_topic_names_and_types()))
        wanted = topics if topics is not None else sorted(available)
        for topic in wanted:
            if topic not in available:
                raise SystemExit(f"atrias bag record: topic '{topic}' is not published")
            self._add(topic, available[topic])

    @property
    def topics(self):
        return list(self._connections)

    def add_new_topics(self, names_and_types):
        for name, types in names_and_types:
            if name not in self._connections and not name.startswith("/rosout"):
                self._add(name, types[0])

    def _add(self, topic: str, type_name: str):
        connection = self.writer.add_connection(topic, type_name, typestore=self.typestore)
        self._connections[topic] = connection
        infos = self._node.get_publishers_info_by_topic(topic)
        best_effort = topic in self._best_effort or any(
            info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for info in infos)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE)
        if topic in self._qos:
            qos = QoSProfile(depth=1000, reliability=self._qos[topic].reliability, durability=self._qos[topic].durability)

        def on_message(data: bytes, connection=connection):
            stamp = self._node.get_clock().now().nanoseconds
            self.writer.write(connection, stamp, data)
            self.message_count += 1

        self._subscriptions.append(
            self._node.create_subscription(self._message_class(type_name), topic, on_message, qos, raw=True)
        )

    def close(self):
        for subscription in self._subscriptions:
            self._node.destroy_subscription(subscription)
        self._subscriptions.clear()
        self.writer.close()
