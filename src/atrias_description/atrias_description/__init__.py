"""The ATRIAS robot description: the single parameter file and what derives from it (the CasADi
model, the MJCF for MuJoCo, the URDF for visualization, the camera mount)."""

from atrias_description.params import RobotParams, load_robot_params

__all__ = ["RobotParams", "load_robot_params"]
