"""Record live topics into an MCAP rosbag2 with `rosbags` (the format `ros2 bag record -s mcap`
writes). Messages are stored as received (serialized CDR), stamped with the receive time: the
wall clock, or with `use_sim_time` the last /clock received (what `ros2 bag record
--use-sim-time` does), so that a viewer's timeline is the walk's own time.

Read one back: `bag_info` (what `ros2 bag info` says) and `check_bag` (can a viewer such as
Foxglove decode every channel from the schemas in the file alone?)."""

from __future__ import annotations

import glob
import os
import re
import struct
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


CLOCK_TOPIC = "/clock"


def clock_nanoseconds(data: bytes) -> int:
    """The time in a serialized rosgraph_msgs/Clock: a 4-byte CDR header (byte 1: 1 = little
    endian), then builtin_interfaces/Time {int32 sec, uint32 nanosec}."""
    if len(data) < 12:
        raise ValueError(f"a serialized Clock has 12 bytes, got {len(data)}")
    sec, nanosec = struct.unpack("<iI" if data[1] & 1 else ">iI", data[4:12])
    return sec * 1_000_000_000 + nanosec


class BagRecorder:
    def __init__(self, node, output: str | os.PathLike, topics=None, available=None, best_effort_topics=(), qos=None,
                 use_sim_time: bool = False):
        """qos: {topic: QoSProfile} to subscribe with (e.g. transient local where the publisher
        keeps history); other topics are matched to their publishers' reliability.
        use_sim_time: stamp each message with the last /clock received instead of the wall
        clock; messages that come before the first /clock wait for it and get its stamp."""
        self._node = node
        self.use_sim_time = use_sim_time
        self._sim_now: int | None = None
        self._waiting: list = []  # (connection, data) received before the first /clock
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
        if use_sim_time and CLOCK_TOPIC not in self._connections:
            # the time source only, not recorded
            self._subscriptions.append(node.create_subscription(
                message_class("rosgraph_msgs/msg/Clock"), CLOCK_TOPIC, lambda data: self._on_clock(data),
                QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT), raw=True))  # matches any publisher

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

        def on_message(data: bytes, connection=connection, is_clock=topic == CLOCK_TOPIC):
            if self.use_sim_time:
                if is_clock:
                    self._on_clock(data)
                if self._sim_now is None:
                    self._waiting.append((connection, data))
                    return
                stamp = self._sim_now
            else:
                stamp = self._node.get_clock().now().nanoseconds
            self.writer.write(connection, stamp, data)
            self.message_count += 1

        self._subscriptions.append(
            self._node.create_subscription(self._message_class(type_name), topic, on_message, qos, raw=True)
        )

    def _on_clock(self, data: bytes):
        # never backwards: a viewer's timeline and rosbag2's play order assume it
        self._sim_now = max(clock_nanoseconds(data), self._sim_now or 0)
        for connection, waiting in self._waiting:
            self.writer.write(connection, self._sim_now, waiting)
            self.message_count += 1
        self._waiting.clear()

    def close(self):
        for connection, waiting in self._waiting:  # no /clock ever came: stamped 0, not lost
            self.writer.write(connection, 0, waiting)
            self.message_count += 1
        self._waiting.clear()
        for subscription in self._subscriptions:
            self._node.destroy_subscription(subscription)
        self._subscriptions.clear()
        self.writer.close()


# ---- reading a recorded bag back: `atrias bag info` and `atrias bag check` ------------------------
class BagError(Exception):
    """A path that is not a readable bag, said in words for the CLI."""


def open_bag(path: str | os.PathLike):
    """An open rosbags Reader of a rosbag2 folder (metadata.yaml) or a single .mcap/.db3 file."""
    from rosbags.rosbag2 import Reader, ReaderError

    path = Path(path)
    if not path.exists():
        raise BagError(f"no such file or folder: {path}")
    if path.is_dir() and not (path / "metadata.yaml").exists():
        raise BagError(f"{path} is not a rosbag2 bag: the folder has no metadata.yaml")
    if path.is_file() and path.suffix not in (".mcap", ".db3"):
        raise BagError(f"{path} is not a bag: expected a rosbag2 folder or an .mcap or .db3 file")
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, OSError, ValueError, KeyError) as error:  # bad magic, bad metadata, truncated file
        raise BagError(f"{path} is not a readable bag: {error}") from None
    return reader


def bag_info(path: str | os.PathLike) -> dict:
    """What `ros2 bag info` reports: topics with their types and message counts, the duration."""
    reader = open_bag(path)
    try:
        count = reader.message_count
        # rosbags' end_time is one past the last message's stamp
        start, end = (reader.start_time, reader.end_time - 1) if count else (0, 0)
        topics = [{"topic": topic, "type": info.msgtype, "count": info.msgcount}
                  for topic, info in sorted(reader.topics.items())]
        return {"path": str(path), "message_count": count, "duration_s": (end - start) / 1e9,
                "start_s": start / 1e9, "end_s": end / 1e9, "topics": topics}
    finally:
        reader.close()


def format_bag_info(info: dict) -> str:
    width = max([len(t["topic"]) for t in info["topics"]] + [5])
    type_width = max([len(t["type"] or "?") for t in info["topics"]] + [4])
    lines = [f"bag:       {info['path']}",
             f"duration:  {info['duration_s']:.3f} s (stamps {info['start_s']:.3f} .. {info['end_s']:.3f} s)",
             f"messages:  {info['message_count']}",
             f"topics:    {len(info['topics'])}",
             ""]
    lines += [f"  {t['topic']:<{width}}  {t['type'] or '?':<{type_width}}  {t['count']:>8}" for t in info["topics"]]
    return "\n".join(lines)


# A viewer's ros2msg rules (Foxglove's parser; RViz reads the live types): these are built in,
# every other field type must be defined in the schema text itself, after a "MSG: pkg/Type" line.
ROS2MSG_BUILTINS = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
                    "uint32", "int64", "uint64", "string", "wstring", "time", "duration",
                    "builtin_interfaces/Time", "builtin_interfaces/Duration",
                    "builtin_interfaces/msg/Time", "builtin_interfaces/msg/Duration"}
_FIELD = re.compile(r"^(?P<type>[a-zA-Z0-9_/]+)(?:<=\d+)?(?:\[\]|\[\d+\]|\[<=\d+\])?\s+(?P<name>[a-zA-Z0-9_]+)"
                    r"(?P<rest>.*)$")
_FIELD_NAME = re.compile(r"^[a-z](?:_?[a-z0-9]+)*$")
_CONSTANT_NAME = re.compile(r"^[A-Z](?:_?[A-Z0-9]+)*$")


def ros2msg_problems(name: str, text: str) -> list[str]:
    """Why a viewer could not parse `text` as the ros2msg schema of `name` (empty: it can)."""
    if not re.fullmatch(r"[A-Za-z0-9_]+/msg/[A-Za-z0-9_]+", name):
        return [f"schema name {name!r} is not pkg/msg/Type"]
    sections, defined, problems = [[]], [name], []
    for raw in text.split("\n"):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("=="):
            sections.append([])
        elif line.startswith("MSG:"):
            defined.append(line[4:].split("#")[0].strip())
        else:
            sections[-1].append(line)
    for section in sections:
        for line in section:
            match = _FIELD.match(line)
            if not match:
                problems.append(f"cannot parse line {line!r}")
                continue
            field, rest = match["name"], match["rest"].strip()
            constant = rest.startswith("=")
            if not (_CONSTANT_NAME if constant else _FIELD_NAME).match(field):
                problems.append(f"bad {'constant' if constant else 'field'} name {field!r}")
            kind = match["type"]
            if kind in ROS2MSG_BUILTINS:
                continue
            wanted = kind if "/" in kind else f"/{kind}"
            if not any(d.endswith(wanted) or d.replace("/msg/", "/").endswith(wanted) for d in defined):
                problems.append(f"type {kind} is used but not defined in the schema")
    return problems


def _decode_with_schema_only(name: str, text: str, data: bytes) -> None:
    """Deserialize one message with nothing but its schema text, as a viewer must (raises if it cannot)."""
    from rosbags.typesys import Stores, get_types_from_msg

    typestore = get_typestore(Stores.EMPTY)  # builtin_interfaces Time/Duration only: the ros2msg builtins
    typestore.register(get_types_from_msg(text, name))
    typestore.deserialize_cdr(data, name)


def check_bag(path: str | os.PathLike) -> dict:
    """Whether a viewer (Foxglove, the mcap tools) can decode every channel of the bag's MCAP
    files: each channel CDR-encoded with a schema, each schema a ros2msg definition that holds
    every type it uses, and the channel's first message deserialized with that schema alone.
    Returns {"files": [...], "schemas": {name: [problems]}, "problems": [...]} (no problems: fine)."""
    from rosbags.rosbag2.storage_mcap import McapReader

    reader = open_bag(path)  # the same words for a missing or non-bag path as `bag info`
    reader.close()
    path = Path(path)
    files = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
    if not files:
        raise BagError(f"{path} holds no MCAP file (storage sqlite3?): only MCAP carries schemas for viewers")
    problems, schemas = [], {}
    for file in files:
        mcap = McapReader(file)
        try:
            mcap.open()
        except Exception as error:  # rosbags raises its ReaderError or a struct/assert error on a bad file
            raise BagError(f"{file} is not a readable MCAP file: {error}") from None
        try:
            by_name = {schema.name: schema for schema in mcap.schemas.values()}
            for schema in by_name.values():
                found = ([f"encoding {schema.encoding!r}, not 'ros2msg'"] if schema.encoding != "ros2msg" else
                         ros2msg_problems(schema.name, schema.data))
                schemas[schema.name] = found
                problems += [f"{file.name}: schema {schema.name}: {p}" for p in found]
            for channel in mcap.channels.values():
                where = f"{file.name}: {channel.topic}"
                if channel.message_encoding != "cdr":
                    problems.append(f"{where}: message encoding {channel.message_encoding!r}, not 'cdr'")
                schema = by_name.get(channel.schema)
                if schema is None:
                    problems.append(f"{where}: no schema")
                    continue
                if schema.encoding != "ros2msg" or schemas[schema.name]:
                    continue  # said above
                connection = next(c for c in mcap.connections if c.id == channel.id)
                first = next(mcap.messages([connection]), None)
                if first is None:
                    continue  # nothing recorded on it: the schema check above is all there is
                try:
                    _decode_with_schema_only(schema.name, schema.data, first[2])
                except Exception as error:  # any parse or decode failure is the finding
                    problems.append(f"{where}: its first message does not decode with its schema alone: {error}")
        finally:
            mcap.close()
    return {"files": [str(f) for f in files], "schemas": schemas, "problems": problems}
