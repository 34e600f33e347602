"""Compile the MuJoCo world: scene.xml (robot + ground + light) plus a fixed set of stone geoms.

The walking world holds a window of stone *slots*, not the whole terrain: the simulator moves
each slot onto the next stone as the robot advances (`StoneWindow`), so model size, render
cost and memory are the same for 10 or 100,000 steps, and the camera sees the same picture
whatever the walk's length.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np

from atrias_description.mjcf import CONTACT_BITS, ROBOT_MJCF
from atrias_sim.terrain import Stone, Terrain

ASSETS = Path(__file__).with_name("assets")
SCENE_MJCF = ASSETS / "scene.xml"
# scene.xml names the robot by this include; the file itself lives in atrias_description.
ROBOT_INCLUDE = 'file="atrias_planar.xml"'

DATASET_CAMERA = "dataset_camera"
DATASET_RIG = "dataset_rig"
DATASET_NEAR_CAMERA = "dataset_near_camera"
STONE_PREFIX = "stone_"
PARKED_Z = -50.0  # an unused slot sits under the ground, out of sight and out of reach
# How far ahead of the stance stone the window reaches: the torso camera's top row looks 20 deg
# below the horizon from at most ~1.4 m above the stones, i.e. <= 4 m ahead.
VIEW_AHEAD_M = 5.0
SLOTS_BEHIND = 2  # the previous stance stone (lift-off) and the one before it


def slot_count(terrain: Terrain) -> int:
    """Slots that cover every stone the robot can touch or the camera can see, from the shortest
    step the terrain's range allows (or holds, for explicit stones): not from the walk's length."""
    shortest = min(terrain.config.step_length_range[0], float(terrain.step_lengths.min()))
    return SLOTS_BEHIND + 1 + math.ceil(VIEW_AHEAD_M / shortest)


def scene_spec() -> mujoco.MjSpec:
    """scene.xml with the robot MJCF of atrias_description included (menagerie layout: the robot
    and the scene are separate files; the robot is generated from the parameter YAML)."""
    xml = SCENE_MJCF.read_text()
    if ROBOT_INCLUDE not in xml:
        raise RuntimeError(f"{SCENE_MJCF} does not include the robot as {ROBOT_INCLUDE}")
    return mujoco.MjSpec.from_string(xml.replace(ROBOT_INCLUDE, f'file="{ROBOT_MJCF}"'))


def build_spec(terrain: Terrain, textures=None, dataset_camera: bool = False, slots: int | None = None) -> mujoco.MjSpec:
    """slots: stone geoms to compile (default: one per terrain stone, placed on them).

    dataset_camera adds a free-floating (mocap) copy of the torso camera, for dataset scenes, and
    beside it the near camera where the torso holds it (the rig is the torso, at its camera).
    """
    spec = scene_spec()
    if dataset_camera:
        torso_camera = spec.camera("torso_camera")
        rig = spec.worldbody.add_body()
        rig.name = DATASET_RIG
        rig.mocap = True
        for name, on_torso in ((DATASET_CAMERA, torso_camera), (DATASET_NEAR_CAMERA, spec.camera("near_camera"))):
            camera = rig.add_camera()
            camera.name = name
            camera.fovy = on_torso.fovy
            camera.alt = on_torso.alt  # same orientation (xyaxes) as on the torso
            camera.quat = on_torso.quat
            camera.pos = np.asarray(on_torso.pos) - np.asarray(torso_camera.pos)
    if textures is not None:
        textures.add_to_spec(spec)
    terrain_default = spec.find_default("terrain")
    slots = len(terrain.stones) if slots is None else slots
    for index in range(slots):
        # Slots past the terrain's end are compiled as a copy of its last stone, parked.
        stone = terrain.stones[min(index, len(terrain.stones) - 1)]
        geom = spec.worldbody.add_geom(terrain_default)
        geom.name = f"{STONE_PREFIX}{index}"
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = [stone.length / 2, stone.width / 2, stone.height / 2]
        geom.pos = [stone.x, stone.y, stone.height / 2] if index < len(terrain.stones) else [0.0, 0.0, PARKED_Z]
        # A stone touches only the foot of its own side (and the torso, for falls).
        geom.contype = 0
        geom.conaffinity = CONTACT_BITS[stone.side] | CONTACT_BITS["body"]
        geom.material = "stone_default"
    return spec


def build_model(terrain: Terrain, textures=None, dataset_camera: bool = False, slots: int | None = None) -> mujoco.MjModel:
    return build_spec(terrain, textures, dataset_camera, slots).compile()


def stone_geoms(model: mujoco.MjModel) -> list[int]:
    return [g for g in range(model.ngeom) if (model.geom(g).name or "").startswith(STONE_PREFIX)]


def place_stone(model: mujoco.MjModel, geom: int, stone: Stone | None, data: mujoco.MjData | None = None):
    """Move and resize a stone geom at run time (None parks it); keeps the collision bounds and,
    given data, the world pose the renderer reads right."""
    if stone is None:
        pos, half = np.array([0.0, 0.0, PARKED_Z]), model.geom_size[geom].copy()
    else:
        pos = np.array([stone.x, stone.y, stone.height / 2])
        half = np.array([stone.length / 2, stone.width / 2, stone.height / 2])
        model.geom_conaffinity[geom] = CONTACT_BITS[stone.side] | CONTACT_BITS["body"]
    model.geom_pos[geom] = pos
    model.geom_size[geom] = half
    model.geom_rbound[geom] = float(np.linalg.norm(half))
    model.geom_aabb[geom] = [0.0, 0.0, 0.0, *half]
    if data is not None:
        data.geom_xpos[geom] = pos  # a world geom: its pose is its model pose (no rotation)


class StoneWindow:
    """Keeps the slots on the stones around the robot: stone i lives in slot i % slots."""

    def __init__(self, model: mujoco.MjModel, terrain: Terrain):
        self.model = model
        self.terrain = terrain
        self.geoms = stone_geoms(model)
        # The world body's midphase tree is built at compile time around where its geoms were;
        # a moved slot would fall outside it and never collide. The broadphase alone is exact.
        model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
        self.stone_of_geom: dict[int, int] = {}
        self.first = None

    def show(self, stance_index: int, data: mujoco.MjData | None = None):
        """Cover stones [stance_index - SLOTS_BEHIND, ... + slots); slots past the end are parked."""
        first = max(0, stance_index - SLOTS_BEHIND)
        if first == self.first:
            return
        self.first = first
        for index in range(first, first + len(self.geoms)):
            geom = self.geoms[index % len(self.geoms)]
            stone = index if index < len(self.terrain.stones) else -1
            if self.stone_of_geom.get(geom) != stone:
                place_stone(self.model, geom, self.terrain.stones[stone] if stone >= 0 else None, data)
                self.stone_of_geom[geom] = stone

    def slots(self) -> list[tuple[int, Stone | None]]:
        """(slot, the stone it holds or None if parked) for every slot: what the window shows."""
        return [(slot, self.terrain.stones[index] if (index := self.stone_of_geom.get(geom, -1)) >= 0 else None)
                for slot, geom in enumerate(self.geoms)]

    def stone_index(self, geom: int) -> int:
        """The terrain index of the stone in that geom, -1 if it is not a stone."""
        return self.stone_of_geom.get(geom, -1)


def main(argv=None) -> int:
    """Open the walking world (robot, scene, a terrain) in MuJoCo's viewer, or print its size."""
    import argparse

    from atrias_sim.terrain import generate

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--view", action="store_true", help="open the interactive viewer (needs a display)")
    args = parser.parse_args(argv)
    model = build_model(generate(args.steps, args.seed))
    print(f"{model.nbody} bodies, {model.njnt} joints, {model.ngeom} geoms, timestep {model.opt.timestep} s")
    if args.view:
        import mujoco.viewer

        mujoco.viewer.launch(model)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
