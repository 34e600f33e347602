"""Frames of the URDF as transforms (no rclpy): what /tf and /tf_static carry, read from the URDF
itself so that the published frames and the robot model a viewer draws have one source.

The URDF is parsed once (xml.etree); each joint gives its child's pose in its parent's frame:
the joint origin (xyz, fixed-axis roll-pitch-yaw) followed by the joint's rotation about its
axis. Rotations are kept as quaternions (x, y, z, w), as geometry_msgs/Transform wants them,
and composed in plain Python floats: the simulator builds one set per 10 ms of sim time, and
NumPy's call overhead on 3-vectors would cost more than the arithmetic.

The planar base is not in the URDF (REP 105: odom -> base is the odometry's, not the model's):
`planar_base` gives odom -> torso from the MJCF's base_x, base_z slides and base_pitch hinge.
"""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from atrias_description.urdf import HINGE_AXIS, ROBOT_URDF

ODOM_FRAME = "odom"  # REP 105: the world-fixed frame of this simulation (the walk starts in it)
BASE_FRAME = "torso"  # the URDF's root link, moved by the planar base
MOVING_TYPES = ("revolute", "continuous")

Quaternion = tuple[float, float, float, float]  # x, y, z, w
Vector = tuple[float, float, float]


def quaternion_multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> Quaternion:
    """URDF's rpy: fixed-axis roll about x, then pitch about y, then yaw about z (R = Rz Ry Rx)."""
    half = [0.5 * roll, 0.5 * pitch, 0.5 * yaw]
    qx = (math.sin(half[0]), 0.0, 0.0, math.cos(half[0]))
    qy = (0.0, math.sin(half[1]), 0.0, math.cos(half[1]))
    qz = (0.0, 0.0, math.sin(half[2]), math.cos(half[2]))
    return quaternion_multiply(qz, quaternion_multiply(qy, qx))


def quaternion_from_axis_angle(axis: Vector, angle: float) -> Quaternion:
    s = math.sin(0.5 * angle)
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(0.5 * angle))


def rotation_matrix(q: Quaternion) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@dataclasses.dataclass(frozen=True)
class Transform:
    """The child frame's pose in the parent frame (what one geometry_msgs/TransformStamped says)."""
    parent: str
    child: str
    translation: Vector
    rotation: Quaternion

    def matrix(self) -> np.ndarray:
        """4 x 4 homogeneous matrix: parent coordinates = matrix @ child coordinates."""
        m = np.eye(4)
        m[:3, :3] = rotation_matrix(self.rotation)
        m[:3, 3] = self.translation
        return m


@dataclasses.dataclass(frozen=True)
class Joint:
    name: str
    type: str
    parent: str
    child: str
    xyz: Vector
    origin_rotation: Quaternion
    axis: Vector | None  # unit vector in the joint frame; None for fixed joints

    def transform(self, angle: float = 0.0) -> Transform:
        rotation = self.origin_rotation
        if self.type in MOVING_TYPES:
            rotation = quaternion_multiply(rotation, quaternion_from_axis_angle(self.axis, angle))
        return Transform(self.parent, self.child, self.xyz, rotation)


def _floats(text: str | None, default: str) -> tuple[float, ...]:
    return tuple(float(v) for v in (text if text is not None else default).split())


class UrdfKinematics:
    """The URDF's kinematic tree: fixed transforms (/tf_static) and moving ones (/tf) by joint angle."""

    def __init__(self, urdf_text: str):
        root = ET.fromstring(urdf_text)
        self.links = [link.get("name") for link in root.findall("link")]
        self.joints: dict[str, Joint] = {}
        for element in root.findall("joint"):
            kind = element.get("type")
            if kind not in (*MOVING_TYPES, "fixed"):
                raise ValueError(f"joint {element.get('name')}: type {kind!r} is not supported (planar ATRIAS "
                                 "has revolute and fixed joints only)")
            origin = element.find("origin")
            axis_element = element.find("axis")
            axis = None
            if kind in MOVING_TYPES:
                axis = np.array(_floats(axis_element.get("xyz") if axis_element is not None else None, "1 0 0"))
                axis = tuple(float(v) for v in axis / np.linalg.norm(axis))
            self.joints[element.get("name")] = Joint(
                name=element.get("name"), type=kind, parent=element.find("parent").get("link"),
                child=element.find("child").get("link"),
                xyz=_floats(origin.get("xyz") if origin is not None else None, "0 0 0"),
                origin_rotation=quaternion_from_rpy(*_floats(origin.get("rpy") if origin is not None else None, "0 0 0")),
                axis=axis)
        self._joint_of_child = {joint.child: joint for joint in self.joints.values()}
        roots = [link for link in self.links if link not in self._joint_of_child]
        if len(roots) != 1:
            raise ValueError(f"the URDF must have one root link, it has {roots}")
        self.root = roots[0]
        self.fixed_joints = [j for j in self.joints.values() if j.type == "fixed"]
        self.moving_joints = [j for j in self.joints.values() if j.type in MOVING_TYPES]

    @classmethod
    def load(cls, path: Path = ROBOT_URDF) -> UrdfKinematics:
        return cls(Path(path).read_text(encoding="utf-8"))

    @property
    def moving_joint_names(self) -> list[str]:
        return [joint.name for joint in self.moving_joints]

    def static_transforms(self) -> list[Transform]:
        """Every fixed joint's transform: /tf_static."""
        return [joint.transform() for joint in self.fixed_joints]

    def moving_transforms(self, angles: Mapping[str, float]) -> list[Transform]:
        """Every revolute joint's transform at `angles` (by joint name): /tf. KeyError names a
        joint the angles lack."""
        missing = [joint.name for joint in self.moving_joints if joint.name not in angles]
        if missing:
            raise KeyError(f"no angle for joint(s) {', '.join(missing)}")
        return [joint.transform(float(angles[joint.name])) for joint in self.moving_joints]

    def chain(self, frame: str) -> list[Joint]:
        """The joints from the root link down to `frame`, root first."""
        joints = []
        while frame != self.root:
            if frame not in self._joint_of_child:
                raise KeyError(f"no link {frame!r} in the URDF")
            joint = self._joint_of_child[frame]
            joints.append(joint)
            frame = joint.parent
        return joints[::-1]

    def pose(self, frame: str, angles: Mapping[str, float], base: Transform | None = None) -> np.ndarray:
        """4 x 4 pose of `frame` in the root link's frame, or in base.parent's (odom) given base."""
        pose = base.matrix() if base is not None else np.eye(4)
        for joint in self.chain(frame):
            pose = pose @ joint.transform(float(angles.get(joint.name, 0.0))).matrix()
        return pose


_BASE_AXIS = tuple(float(v) for v in HINGE_AXIS.split())  # the MJCF's base_pitch axis, as every hinge's


def planar_base(x: float, z: float, pitch: float, parent: str = ODOM_FRAME, child: str = BASE_FRAME) -> Transform:
    """odom -> torso from the planar base coordinates (MJCF base_x, base_z, base_pitch; the torso
    origin is the hip, pitch positive leaning back, i.e. about -y)."""
    return Transform(parent, child, (float(x), 0.0, float(z)), quaternion_from_axis_angle(_BASE_AXIS, float(pitch)))
