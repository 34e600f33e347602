"""The next stone in the near depth camera's picture, by geometry (no network, no rclpy).

The torso camera's 50 deg pitch leaves the stone of a short step below its picture (the blind
zone, docs/choices.md). The near camera looks steeply down from the same boom; its depth image,
put in the stance toe's frame by the encoders, shows the stone tops at the stance toe's level and
the ground well below them. Along the walk the stance stone holds the toe; the next stone is the
first run of stone tops after a gap of ground, and it counts only when it is whole: ground must
be seen beyond its far edge, or the picture may have cut it. Its centre is the step length.

Frames: x ahead of the stance toe, z up from it, y left; the camera is planar (no roll, no yaw).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from atrias_description.params import NearCameraMount

TOP_TOLERANCE_M = 0.04  # a point this close to the stance toe's level is on a stone top
GROUND_BELOW_M = 0.07  # a point this far below it is on the ground between stones
BIN_M = 0.01
X_RANGE_M = (-0.6, 1.8)
MIN_POINTS = 3  # points in a bin before it counts as top or ground
BRIDGE_BINS = 3  # unseen bins (dropouts, a leg in front) inside one stone's run of tops
MIN_GAP_BINS = 2  # ground bins that part two stones
BEYOND_M = 0.30  # ground seen this far past the far edge makes the stone whole
MIN_BEYOND_POINTS = 10
MIN_EDGE_COLUMNS = 4  # image columns that show both the stone's top and the ground past it
# A far edge this close to where the picture's top row meets the top level may be the picture's
# edge: a column that shows the top there can show ground past the stone's side, not its far edge
FAR_ROW_MARGIN_M = 0.02
# A run of tops outside the terrain's stone lengths (plus what noise at the far edge adds) is no
# one stone: a part of one cut by a leg, or two stones a short step apart read as one (session 20:
# the dataset's 0.15 m steps after the next stone; the bound was 0.04-0.45 m, which took them)
# The finder's prior is its own (the estimator loads no simulator); a test holds it to
# atrias_sim.terrain's stone lengths.
STONE_LENGTH_PRIOR_M = (0.10, 0.20)
STONE_LENGTH_MARGIN_M = 0.04
STONE_LENGTH_M = (STONE_LENGTH_PRIOR_M[0] - STONE_LENGTH_MARGIN_M, STONE_LENGTH_PRIOR_M[1] + STONE_LENGTH_MARGIN_M)


class DepthImageError(ValueError):
    pass


@dataclasses.dataclass(frozen=True)
class NearLook:
    """What the near camera says of the next stone; step_length_m is NaN unless `whole`."""
    whole: bool
    status: str
    step_length_m: float = math.nan
    uncertainty_m: float = math.nan
    near_edge_m: float = math.nan  # ahead of the stance toe
    far_edge_m: float = math.nan


def check_depth(depth: np.ndarray, mount: NearCameraMount) -> np.ndarray:
    if not isinstance(depth, np.ndarray):
        raise DepthImageError(f"depth image must be a NumPy array, got {type(depth).__name__}")
    if depth.dtype != np.float32:
        raise DepthImageError(f"depth image must be float32 [m] (32FC1), got {depth.dtype}")
    size = mount.image_size
    if depth.shape != (size, size):
        raise DepthImageError(f"depth image must be {size} x {size}, got {depth.shape}")
    return depth


def _ray(yn, pitch_down_rad: float):
    """A pixel row's ray (yn along the camera's up, 1 along its optical axis) in the planar frame."""
    s, co = math.sin(pitch_down_rad), math.cos(pitch_down_rad)
    return yn * s + co, yn * co - s


def points_from_depth(depth: np.ndarray, mount: NearCameraMount, camera_forward_m: float, camera_up_m: float,
                      pitch_down_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, z) of every pixel with a depth, in the stance toe's frame, each point's pixel
    footprint along x [m] (how finely that part of the ground is seen), and its image column."""
    size, f, c = depth.shape[0], mount.focal_length_px, mount.principal_point_px  # check_depth: size is the mount's
    rows = (c - np.arange(size, dtype=np.float64)) / f  # y up in the camera frame, per row
    d = depth.astype(np.float64)
    usable = np.isfinite(d) & (d > 0.05) & (d < 10.0)
    yn = np.broadcast_to(rows[:, None], d.shape)[usable]
    columns = np.broadcast_to(np.arange(size)[None, :], d.shape)[usable]
    d = d[usable]
    ray_x, ray_z = _ray(yn, pitch_down_rad)
    x = camera_forward_m + d * ray_x
    z = camera_up_m + d * ray_z
    # one row's step of the ray, at that depth, where it meets a level top: d / f / sin(grazing)
    footprint = d * np.hypot(ray_x, ray_z) / f / np.maximum(np.abs(ray_z) / np.hypot(ray_x, ray_z), 0.2)
    return np.stack([x, z]), footprint, columns


def top_row_reach(mount: NearCameraMount, camera_forward_m: float, camera_up_m: float, pitch_down_rad: float,
                  top_level_m: float) -> float:
    """Where the picture's top row meets the level of the stone tops, along x [m] (a pitched planar
    camera's rows are lines of constant x on a level plane); inf if it looks above that level."""
    ray_x, ray_z = _ray(mount.principal_point_px / mount.focal_length_px, pitch_down_rad)
    if ray_z >= 0 or camera_up_m <= top_level_m:
        return math.inf
    return camera_forward_m + (top_level_m - camera_up_m) / ray_z * ray_x


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True."""
    padded = np.concatenate([[False], mask, [False]])
    changes = np.flatnonzero(padded[1:] != padded[:-1])
    return [(int(a), int(b) - 1) for a, b in zip(changes[::2], changes[1::2])]


def find_next_stone(depth: np.ndarray, mount: NearCameraMount, camera_forward_m: float, camera_up_m: float,
                    pitch_down_rad: float, top_level_m: float = 0.0) -> NearLook:
    """The next stone from one depth picture. camera_forward_m / camera_up_m: the camera minus the
    stance toe; pitch_down_rad: its optical axis below the horizontal now (the mount's pitch minus
    the torso's); top_level_m: the stance stone's top relative to the toe (the foot's radius)."""
    check_depth(depth, mount)
    if not all(math.isfinite(v) for v in (camera_forward_m, camera_up_m, pitch_down_rad)):
        return NearLook(False, "camera pose is not finite")
    (x, z), footprint, columns = points_from_depth(depth, mount, camera_forward_m, camera_up_m, pitch_down_rad)
    top = np.abs(z - top_level_m) < TOP_TOLERANCE_M
    ground = z < top_level_m - GROUND_BELOW_M
    edges = np.arange(X_RANGE_M[0], X_RANGE_M[1] + BIN_M / 2, BIN_M)
    top_count = np.histogram(x[top], edges)[0]
    ground_count = np.histogram(x[ground], edges)[0]
    is_top = top_count >= MIN_POINTS
    is_ground = (ground_count >= MIN_POINTS) & ~is_top
    unseen = ~is_top & ~is_ground
    # a stone's run of tops bridges a few unseen bins (a leg in front of it, dropouts)
    bridged = is_top.copy()
    for first, last in _runs(unseen):
        if last - first + 1 <= BRIDGE_BINS and first > 0 and last < len(is_top) - 1 \
                and is_top[first - 1] and is_top[last + 1]:
            bridged[first:last + 1] = True
    runs = _runs(bridged)
    toe_bin = int(math.floor((0.0 - X_RANGE_M[0]) / BIN_M))
    stance = [r for r in runs if r[0] - BRIDGE_BINS <= toe_bin <= r[1] + BRIDGE_BINS]
    if not stance:
        return NearLook(False, "the stance stone is not in the near picture")
    if (stance[0][1] - stance[0][0] + 1) * BIN_M > STONE_LENGTH_M[1]:
        # a step shorter than the stones: the next stone's top runs on from the stance stone's
        return NearLook(False, "no gap seen between the stance stone and the next")
    after = [r for r in runs if r[0] > stance[0][1]]
    for first, last in after:
        gap = slice(stance[0][1] + 1, first)
        if np.count_nonzero(is_ground[gap]) < MIN_GAP_BINS:
            return NearLook(False, "no ground seen between the stance stone and the next")
        members = top & (x >= edges[first]) & (x < edges[last + 1])
        near_edge, far_edge = np.percentile(x[members], [1.0, 99.0])
        length = far_edge - near_edge
        if not STONE_LENGTH_M[0] <= length <= STONE_LENGTH_M[1]:
            return NearLook(False, f"the run of tops ahead is {100 * length:.0f} cm long: no stone",
                            near_edge_m=float(near_edge), far_edge_m=float(far_edge))
        if far_edge > top_row_reach(mount, camera_forward_m, camera_up_m, pitch_down_rad, top_level_m) - FAR_ROW_MARGIN_M:
            return NearLook(False, "the next stone runs out of the near picture",
                            near_edge_m=float(near_edge), far_edge_m=float(far_edge))
        # A pitched planar camera's rows are lines of constant x on a level top, so a picture that
        # cuts the stone cuts it in every column; ground beyond it seen beside the stone (in
        # columns that miss it) says nothing. Its far edge counts where a column that shows the
        # top shows the ground just past it.
        beyond = ground & (x > far_edge) & (x < far_edge + BEYOND_M) & np.isin(columns, np.unique(columns[members]))
        if np.count_nonzero(beyond) < MIN_BEYOND_POINTS or len(np.unique(columns[beyond])) < MIN_EDGE_COLUMNS:
            return NearLook(False, "the next stone runs out of the near picture",
                            near_edge_m=float(near_edge), far_edge_m=float(far_edge))
        near_px = float(np.median(footprint[members & (x < near_edge + 0.02)]))
        far_px = float(np.median(footprint[members & (x > far_edge - 0.02)]))
        # each edge is known to about a pixel's footprint; the centre is their mean
        sigma = 0.5 * math.hypot(near_px, far_px) + 0.002
        return NearLook(True, "ok", step_length_m=float(0.5 * (near_edge + far_edge)), uncertainty_m=sigma,
                        near_edge_m=float(near_edge), far_edge_m=float(far_edge))
    return NearLook(False, "no stone ahead of the stance stone in the near picture")
