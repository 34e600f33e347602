"""The robot's /tf and /tf_static messages from the simulator's state (no rclpy: message classes
only), through the URDF's joints (atrias_description.urdf_kinematics), so that the frames a
viewer sees are the model it draws from /robot_description.

REP 105: odom is this simulation's world-fixed frame; odom -> torso is the planar base. REP 103
frames throughout; the camera's optical frame is the image's and CameraInfo's frame_id.
"""

from __future__ import annotations

from collections.abc import Mapping

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Quaternion, TransformStamped, Vector3
from tf2_msgs.msg import TFMessage

from atrias_description.urdf_kinematics import Transform, UrdfKinematics, planar_base


def transform_stamped(transform: Transform, stamp: Time) -> TransformStamped:
    msg = TransformStamped(child_frame_id=transform.child)
    msg.header.stamp = stamp
    msg.header.frame_id = transform.parent
    x, y, z = transform.translation
    msg.transform.translation = Vector3(x=x, y=y, z=z)
    qx, qy, qz, qw = transform.rotation
    msg.transform.rotation = Quaternion(x=qx, y=qy, z=qz, w=qw)
    return msg


class RobotFrames:
    """/tf_static (the URDF's fixed joints: toes, camera link, optical frame) and /tf (odom ->
    torso and every hinge) messages."""

    def __init__(self, kinematics: UrdfKinematics | None = None):
        self.kinematics = kinematics if kinematics is not None else UrdfKinematics.load()
        self._moving: TFMessage | None = None

    def static_message(self, stamp: Time) -> TFMessage:
        return TFMessage(transforms=[transform_stamped(t, stamp) for t in self.kinematics.static_transforms()])

    def moving_transforms(self, base_pose: tuple[float, float, float], hinge_angles: Mapping[str, float]) -> list[Transform]:
        return [planar_base(*base_pose), *self.kinematics.moving_transforms(hinge_angles)]

    def moving_message(self, base_pose: tuple[float, float, float], hinge_angles: Mapping[str, float],
                       stamp: Time) -> TFMessage:
        """base_pose: (x, z, pitch) of the planar base; hinge_angles by URDF joint name.

        The message is built once and refilled: creating nine TransformStamped (45 message
        objects) cost ~4x the refill, measured. Publish it before the next call (rclpy
        serializes on publish) and do not keep it."""
        transforms = self.moving_transforms(base_pose, hinge_angles)
        if self._moving is None:
            self._moving = TFMessage(transforms=[transform_stamped(t, stamp) for t in transforms])
            return self._moving
        for out, transform in zip(self._moving.transforms, transforms):
            out.header.stamp = stamp
            translation, rotation = out.transform.translation, out.transform.rotation
            translation.x, translation.y, translation.z = transform.translation
            rotation.x, rotation.y, rotation.z, rotation.w = transform.rotation
        return self._moving
