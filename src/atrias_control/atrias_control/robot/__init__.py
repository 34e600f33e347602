"""Robot description: the single parameter source and the planar ATRIAS dynamics."""

from atrias_control.robot.params import RobotParams, load_robot_params

__all__ = ["RobotParams", "load_robot_params"]
