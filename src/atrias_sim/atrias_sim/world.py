"""Compile the MuJoCo world: scene.xml (robot + ground + light) plus the terrain's stones."""

from __future__ import annotations

import mujoco

from atrias_sim.mjcf import CONTACT_BITS, SCENE_MJCF
from atrias_sim.terrain import Terrain

DATASET_CAMERA = "dataset_camera"
DATASET_RIG = "dataset_rig"


def build_spec(terrain: Terrain, textures=None, dataset_camera: bool = False) -> mujoco.MjSpec:
    """dataset_camera adds a free-floating (mocap) copy of the torso camera, for dataset scenes."""
    spec = mujoco.MjSpec.from_file(str(SCENE_MJCF))
    if dataset_camera:
        torso_camera = spec.camera("torso_camera")
        rig = spec.worldbody.add_body()
        rig.name = DATASET_RIG
        rig.mocap = True
        camera = rig.add_camera()
        camera.name = DATASET_CAMERA
        camera.fovy = torso_camera.fovy
        camera.alt = torso_camera.alt  # same orientation (xyaxes) as on the torso
        camera.quat = torso_camera.quat
    if textures is not None:
        textures.add_to_spec(spec)
    terrain_default = spec.find_default("terrain")
    for index, stone in enumerate(terrain.stones):
        geom = spec.worldbody.add_geom(terrain_default)
        geom.name = f"stone_{index}"
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = [stone.length / 2, stone.width / 2, stone.height / 2]
        geom.pos = [stone.x, stone.y, stone.height / 2]
        # A stone touches only the foot of its own side (and the torso, for falls).
        geom.contype = 0
        geom.conaffinity = CONTACT_BITS[stone.side] | CONTACT_BITS["body"]
        geom.material = "stone_default"
    return spec


def build_model(terrain: Terrain, textures=None, dataset_camera: bool = False) -> mujoco.MjModel:
    return build_spec(terrain, textures, dataset_camera).compile()
