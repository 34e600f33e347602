"""The robot's joint layout in state messages and the models' coordinate order (no rclpy: the
simulator and estimator libraries import it too).

A joint state names the planar base (x, z, pitch) and the four motors; the CasADi model and the
controller use the floating-base order [x, z, pitch, stance a, stance b, swing a, swing b].
"""

from __future__ import annotations

import numpy as np

BASE_JOINTS = ["base_x", "base_z", "base_pitch"]
MOTOR_JOINTS = ["left_motor_a", "left_motor_b", "right_motor_a", "right_motor_b"]
JOINT_NAMES = BASE_JOINTS + MOTOR_JOINTS
LEG_MOTORS = {"left": MOTOR_JOINTS[:2], "right": MOTOR_JOINTS[2:]}


def floating_order(stance: str) -> list[str]:
    """Joint names in the floating-base order: base, stance leg (a, b), swing leg (a, b)."""
    if stance not in LEG_MOTORS:
        raise ValueError(f"stance must be 'left' or 'right', got {stance!r}")
    swing = "right" if stance == "left" else "left"
    return BASE_JOINTS + LEG_MOTORS[stance] + LEG_MOTORS[swing]


def name_order(names, wanted: list[str]) -> list[int]:
    """Indices of `wanted` in `names`; ValueError naming what is missing."""
    index = {name: i for i, name in enumerate(names)}
    missing = [name for name in wanted if name not in index]
    if missing:
        raise ValueError(f"joint state lacks {', '.join(missing)}")
    return [index[name] for name in wanted]


def by_name(names, values, wanted: list[str]) -> np.ndarray:
    """values (one per name) reordered to `wanted`; ValueError if a name is missing or the
    lengths disagree."""
    if len(values) != len(names):
        raise ValueError(f"{len(names)} joint names but {len(values)} values")
    return np.asarray(values, dtype=float)[name_order(names, wanted)]


def stance_swing_to_motors(torque_stance_swing, stance: str) -> np.ndarray:
    """Motor torques [stance a, stance b, swing a, swing b] (the controller's order) in
    MOTOR_JOINTS order [left a, left b, right a, right b] (what commands and the simulator use)."""
    u = np.asarray(torque_stance_swing, dtype=float)
    if u.shape != (4,):
        raise ValueError(f"need 4 motor torques, got {u.shape}")
    return u[motor_order(stance)]


_LEFT_STANCE_ORDER, _RIGHT_STANCE_ORDER = [0, 1, 2, 3], [2, 3, 0, 1]  # built once: called every tick


def motor_order(stance: str) -> list[int]:
    """The rows of [stance a, stance b, swing a, swing b] in MOTOR_JOINTS order."""
    return _LEFT_STANCE_ORDER if stance == "left" else _RIGHT_STANCE_ORDER
