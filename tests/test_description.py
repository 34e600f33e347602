"""atrias_description: the URDF agrees with the MJCF, and package.xml tells the truth."""

import ast
import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest

from atrias_description.urdf import CAMERA_OPTICAL_FRAME, ROBOT_URDF, robot_urdf
from atrias_sim.world import scene_spec

SRC = Path(__file__).resolve().parents[1] / "src"
RNG = np.random.default_rng(7)


def _rpy_matrix(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx  # URDF: fixed-axis roll, pitch, yaw


def _axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


class UrdfTree:
    """Forward kinematics of a URDF, read with the standard library only."""

    def __init__(self, text: str):
        root = ET.fromstring(text)
        self.links = {link.get("name") for link in root.findall("link")}
        self.joints = {}
        for joint in root.findall("joint"):
            origin = joint.find("origin")
            axis = joint.find("axis")
            self.joints[joint.find("child").get("link")] = {
                "name": joint.get("name"), "type": joint.get("type"), "parent": joint.find("parent").get("link"),
                "xyz": np.array([float(v) for v in origin.get("xyz").split()]),
                "rpy": [float(v) for v in origin.get("rpy", "0 0 0").split()],
                "axis": np.array([float(v) for v in axis.get("xyz").split()]) if axis is not None else None,
            }

    def pose(self, link: str, angles: dict) -> tuple[np.ndarray, np.ndarray]:
        """(position, rotation) of `link` in the root (torso) frame."""
        if link not in self.joints:
            return np.zeros(3), np.eye(3)
        joint = self.joints[link]
        position, rotation = self.pose(joint["parent"], angles)
        local = _rpy_matrix(*joint["rpy"])
        if joint["type"] == "revolute":
            local = local @ _axis_angle(joint["axis"], angles[joint["name"]])
        return position + rotation @ joint["xyz"], rotation @ local


@pytest.fixture(scope="module")
def mj():
    model = scene_spec().compile()
    return model, mujoco.MjData(model)


def test_committed_urdf_is_generated_from_the_parameter_file():
    assert ROBOT_URDF.read_text() == robot_urdf(), "run `python -m atrias_description.urdf` to regenerate"


def test_urdf_links_and_axes_match_the_mjcf_at_random_configurations(mj):
    model, data = mj
    tree = UrdfTree(ROBOT_URDF.read_text())
    hinges = [model.joint(j).name for j in range(model.njnt)
              if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and model.joint(j).name != "base_pitch"]
    assert sorted(hinges) == sorted(j["name"] for j in tree.joints.values() if j["type"] == "revolute")
    torso = model.body("torso").id
    for _ in range(20):
        data.qpos[:] = 0.0
        angles = {name: float(RNG.uniform(-math.pi, math.pi)) for name in hinges}
        for name, angle in angles.items():
            data.qpos[model.jnt_qposadr[model.joint(name).id]] = angle
        mujoco.mj_kinematics(model, data)
        origin, frame = data.xpos[torso], data.xmat[torso].reshape(3, 3)
        for body in range(model.nbody):
            name = model.body(body).name
            if name not in tree.joints:
                continue
            position, rotation = tree.pose(name, angles)
            np.testing.assert_allclose(position, frame.T @ (data.xpos[body] - origin), atol=1e-9, err_msg=name)
            np.testing.assert_allclose(rotation, frame.T @ data.xmat[body].reshape(3, 3), atol=1e-9, err_msg=name)
        for side in ("left", "right"):
            position, _ = tree.pose(f"{side}_toe", angles)
            np.testing.assert_allclose(position, frame.T @ (data.site(f"{side}_toe").xpos - origin), atol=1e-9,
                                       err_msg=f"{side}_toe")
        for name in hinges:  # joint axes in the torso frame
            joint = model.joint(name).id
            child = next(c for c, j in tree.joints.items() if j["name"] == name)
            parent_rotation = tree.pose(tree.joints[child]["parent"], angles)[1]
            urdf_axis = parent_rotation @ _rpy_matrix(*tree.joints[child]["rpy"]) @ tree.joints[child]["axis"]
            np.testing.assert_allclose(urdf_axis, frame.T @ data.xaxis[joint], atol=1e-9, err_msg=name)


def test_camera_optical_frame_looks_where_the_mujoco_camera_looks(mj):
    model, data = mj
    data.qpos[:] = 0.0
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    tree = UrdfTree(ROBOT_URDF.read_text())
    position, rotation = tree.pose(CAMERA_OPTICAL_FRAME, {})
    camera = model.camera("torso_camera").id
    torso = model.body("torso").id
    frame = data.xmat[torso].reshape(3, 3)
    mj_camera = frame.T @ data.cam_xmat[camera].reshape(3, 3)  # MuJoCo camera: x right, y up, looks along -z
    np.testing.assert_allclose(position, frame.T @ (data.cam_xpos[camera] - data.xpos[torso]), atol=1e-9)
    np.testing.assert_allclose(rotation, mj_camera @ np.diag([1.0, -1.0, -1.0]), atol=1e-9)
    assert rotation[:, 2][0] > 0 and rotation[:, 2][2] < 0  # optical z looks forward and down


def _imported_packages(package: Path) -> set[str]:
    used = set()
    for path in package.rglob("*.py"):
        if path.name == "setup.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                used.add(node.module.split(".")[0])
            elif isinstance(node, ast.Import):
                used.update(alias.name.split(".")[0] for alias in node.names)
    return {name for name in used if name.startswith("atrias_")} - {package.name}


@pytest.mark.parametrize("package", sorted(p.name for p in SRC.iterdir() if (p / "setup.py").exists()))
def test_package_xml_declares_every_project_package_it_imports(package):
    declared = set(re.findall(r"<(?:exec_|build_)?depend>(\w+)</", (SRC / package / "package.xml").read_text()))
    missing = _imported_packages(SRC / package) - declared
    assert not missing, f"{package}/package.xml does not declare {sorted(missing)}"
