"""The step's picture: what the simulator shows the estimator at an impact (no rclpy).

One function for the simulator node and the in-process Monte Carlo loop: the light is moved on
its dome facing the stance stone (as for every dataset image), the torso camera renders, and
the encoders are read at the exposure; the ground truth of the step about to start comes with
it (for the record and for truth-mode walks, never for the estimator).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from atrias_sim.camera import NearDepthCamera, TorsoCamera
from atrias_sim.simulator import AtriasSimulator
from atrias_sim.textures import Scenery


@dataclasses.dataclass(frozen=True)
class View:
    step_index: int  # the step about to start
    time_s: float  # sim time of the exposure (the impact; 0 for step 0)
    image: np.ndarray | None  # rgb8, 223 x 149 (None: not taken, no reader wanted it)
    joint_positions: list  # robot.joints.JOINT_NAMES order, at the exposure
    joint_velocities: list
    joint_efforts: list
    step_length_m: float  # ground truth: stance toe -> next stone centre along +x
    camera_to_stone_m: float  # the CNN's label
    camera_offset_m: float  # camera minus stance toe along +x
    next_stone_index: int
    near_depth: np.ndarray | None = None  # the near depth camera's float32 picture [m], if it has one


def near_noise_stream(terrain_seed: int | None, step_index: int) -> np.random.Generator:
    """The near camera's noise of one step's picture: drawn from the terrain's seed and the step,
    so a walk's pictures are the same in the graph and in the Monte Carlo loop, run to run."""
    return np.random.default_rng([0 if terrain_seed is None else terrain_seed, 78, step_index])


def take_view(sim: AtriasSimulator, scenery: Scenery, camera: TorsoCamera | None,
              near_camera: NearDepthCamera | None = None) -> View | None:
    """The picture (and the near camera's, if given) for the step the simulator is about to walk;
    None past the last stone. camera None: the view without the torso picture (no reader wants
    it), its light and look drawn all the same, so that later pictures do not change."""
    next_stone = sim.next_stone
    if next_stone is None:
        return None
    toe, camera_position = sim.toe(sim.stance), sim.camera_position()
    scenery.light_on(sim.terrain.stones[sim.target_stone - 1], sim.data)  # the stance stone, as in the dataset
    positions, velocities, efforts = sim.joint_state()
    view = View(step_index=sim.step_index, time_s=sim.time, image=None, joint_positions=positions,
                joint_velocities=velocities, joint_efforts=efforts,
                step_length_m=float(next_stone.x - toe[0]), camera_to_stone_m=float(next_stone.x - camera_position[0]),
                camera_offset_m=float(camera_position[0] - toe[0]), next_stone_index=sim.target_stone)
    return render_pictures(view, sim, scenery, camera, near_camera)


def render_pictures(view: View, sim: AtriasSimulator, scenery: Scenery, camera: TorsoCamera | None,
                    near_camera: NearDepthCamera | None = None) -> View:
    """The view with the pictures it lacks taken by the cameras given. The simulator must stand
    where the view was taken (its light and look are still the ones take_view set): a picture
    taken later of a view taken without it is the one take_view would have rendered."""
    if sim.time != view.time_s or sim.step_index != view.step_index:
        raise ValueError(f"the view of step {view.step_index} was taken at {view.time_s:.4f} s; the simulator has "
                         f"moved on to {sim.time:.4f} s (step {sim.step_index})")
    image, near_depth = view.image, view.near_depth
    if image is None and camera is not None:
        image = scenery.finish(camera.render(sim.data))
    if near_depth is None and near_camera is not None:
        near_depth = near_camera.render(sim.data, near_noise_stream(sim.terrain.seed, view.step_index))
    return dataclasses.replace(view, image=image, near_depth=near_depth)
