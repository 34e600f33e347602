"""The torso camera: offscreen render at 223 x 223, cropped left and right to 223 x 149.

Rendering needs MUJOCO_GL=egl (or osmesa) on a headless machine; scripts/env.sh sets it.
Intrinsics of the cropped image (pinhole, square pixels, principal point at the centre):
fy = fx = (H / 2) / tan(fovy / 2), cx = (W - 1) / 2, cy = (H - 1) / 2.
"""

from __future__ import annotations

import dataclasses
import math
import os

import mujoco
import numpy as np

from atrias_description.params import CameraMount, NearCameraMount


def ensure_gl_backend():
    if not os.environ.get("MUJOCO_GL"):
        raise RuntimeError("set MUJOCO_GL=egl (or osmesa) for offscreen rendering; scripts/env.sh does")


def crop_to_camera(image: np.ndarray, crop_pixels: int) -> np.ndarray:
    """A square render cut left and right to the camera image: for every renderer of it."""
    return np.ascontiguousarray(image[:, crop_pixels:image.shape[1] - crop_pixels])


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


def intrinsics(mount: CameraMount) -> Intrinsics:
    f = (mount.render_size / 2) / math.tan(mount.fovy / 2)
    return Intrinsics(mount.image_width, mount.image_height, f, f, (mount.image_width - 1) / 2,
                      (mount.image_height - 1) / 2)


def near_intrinsics(mount: NearCameraMount) -> Intrinsics:
    """The near depth camera's pinhole (the mount's, which the stone finder reads the depth with)."""
    f, centre = mount.focal_length_px, mount.principal_point_px
    return Intrinsics(mount.image_size, mount.image_size, f, f, centre, centre)


class TorsoCamera:
    def __init__(self, model: mujoco.MjModel, mount: CameraMount, camera_name: str = "torso_camera"):
        ensure_gl_backend()
        self.mount = mount
        self.renderer = mujoco.Renderer(model, mount.render_size, mount.render_size)
        self.camera = model.camera(camera_name).id
        self.crop = mount.crop_pixels
        self.intrinsics = intrinsics(mount)
        # The robot's own geoms (group 1) are hidden: the dataset scenes have no robot in them,
        # and the walking images must look like the dataset.
        self.scene_option = mujoco.MjvOption()
        self.scene_option.geomgroup[1] = 0

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """RGB uint8 image, (223, 149, 3) row-major: what the estimator receives."""
        self.renderer.update_scene(data, camera=self.camera, scene_option=self.scene_option)
        return self.crop_image(self.renderer.render())

    def crop_image(self, image: np.ndarray) -> np.ndarray:
        """The square render cut to the camera image (colour, depth or segmentation)."""
        return crop_to_camera(image, self.crop)

    def pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """(position, rotation) of the camera in the world now: MuJoCo's camera frame, x right,
        y up, looking along -z (the rotation's columns are its axes)."""
        return data.cam_xpos[self.camera].copy(), data.cam_xmat[self.camera].reshape(3, 3).copy()

    def project(self, pose: tuple[np.ndarray, np.ndarray], points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel (u, v) in the cropped image of each world point (N x 3), and whether it lies in
        front of the camera; the pinhole model of the module's docstring."""
        position, rotation = pose
        local = (np.asarray(points, dtype=float) - position) @ rotation  # rotation.T @ (p - c), per row
        depth = -local[:, 2]
        k = self.intrinsics
        with np.errstate(divide="ignore", invalid="ignore"):
            pixels = np.stack([k.cx + k.fx * local[:, 0] / depth, k.cy - k.fy * local[:, 1] / depth], axis=1)
        return pixels, depth > 1e-6

    def close(self):
        self.renderer.close()


class NearDepthCamera:
    """The near depth camera: a square depth image [m along the optical axis], float32, with the
    mount's noise model (std growing with depth squared) and dropouts (NaN) drawn from `rng`.

    The robot's own geoms are rendered: a real depth camera under the torso sees the legs, and
    the stone finder must look past them (hide_robot: for dataset scenes, whose robot stands
    parked at the origin, not under the camera)."""

    def __init__(self, model: mujoco.MjModel, mount: NearCameraMount, camera_name: str = "near_camera",
                 hide_robot: bool = False):
        ensure_gl_backend()
        self.mount = mount
        self.renderer = mujoco.Renderer(model, mount.image_size, mount.image_size)
        self.renderer.enable_depth_rendering()
        self.intrinsics = near_intrinsics(mount)
        self.camera = model.camera(camera_name).id
        self.scene_option = mujoco.MjvOption()
        if hide_robot:
            self.scene_option.geomgroup[1] = 0

    def render(self, data: mujoco.MjData, rng: np.random.Generator) -> np.ndarray:
        self.renderer.update_scene(data, camera=self.camera, scene_option=self.scene_option)
        depth = self.renderer.render().astype(np.float64)
        noisy = depth + rng.normal(0.0, 1.0, depth.shape) * self.mount.noise_std_m(depth)
        noisy[rng.random(depth.shape) < self.mount.dropout] = np.nan
        return noisy.astype(np.float32)

    def close(self):
        self.renderer.close()


def dome_light(model: mujoco.MjModel, light: int, target: np.ndarray, rng: np.random.Generator,
               radius: float = 6.0, min_elevation_deg: float = 20.0):
    """Put the light on a dome of `radius` around `target`, pointing at it (paper Sec. IV-A).

    The elevation is kept above min_elevation_deg: low lights give shadow acne on the ground and
    long shadows that the paper names as a failure mode.
    """
    azimuth = rng.uniform(0, 2 * math.pi)
    elevation = math.radians(rng.uniform(min_elevation_deg, 90.0))
    offset = radius * np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                                math.sin(elevation)])
    model.light_pos[light] = target + offset
    model.light_dir[light] = -offset / radius
    return model.light_pos[light].copy()
