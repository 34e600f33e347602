"""Step-length estimation from one torso-camera image (no rclpy).

step_length = CNN(image) [camera -> next stone centre] + camera offset from the stance toe
(forward kinematics from the joint encoders, computed by the caller).
"""

from __future__ import annotations

import dataclasses
import math
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch

from atrias_interfaces.joints import by_name, floating_order
from atrias_perception.declining import MEASURE_GAMMAS, load_decline, spread_of
from atrias_perception.inference import (  # noqa: F401 (weights IO re-exported: the estimator's API)
    BASELINE_WEIGHTS,
    CM,
    DEFAULT_WEIGHTS,
    PREVIOUS_SECOND_LOOK_WEIGHTS,
    PREVIOUS_SEEING_WEIGHTS,
    PREVIOUS_WEIGHTS,
    SECOND_LOOK_WEIGHTS,
    SEEING_TRUNK_WEIGHTS,
    SEEING_WEIGHTS,
    THIRD_LOOK_WEIGHTS,
    WALK_WEIGHTS,
    WEIGHTS_DIR,
    WEIGHTS_FORMAT,
    WeightsError,
    downsample_images,
    load_weights,
    pose_inputs,
    predict,
    save_weights,
    to_tensor,
)
from atrias_perception.network import IMAGE_HEIGHT, IMAGE_WIDTH, POSE_CENTRE, architecture_of
from atrias_perception.seeing import IN_VIEW_THRESHOLD, load_heads, trunk_and_output


class ImageError(ValueError):
    pass


def check_image(image: np.ndarray) -> np.ndarray:
    """Refuse anything but an RGB uint8 image of 223 x 149."""
    if not isinstance(image, np.ndarray):
        raise ImageError(f"image must be a NumPy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ImageError(f"image must be uint8, got {image.dtype}")
    if image.shape != (IMAGE_HEIGHT, IMAGE_WIDTH, 3):
        raise ImageError(f"image must be {IMAGE_HEIGHT} x {IMAGE_WIDTH} x 3 (rgb8), got {image.shape}")
    return image


def camera_pose_at_impact(model, joint_names, joint_positions) -> tuple[float, float, float]:
    """Camera minus stance toe (forward, up) [m] and the camera's optical axis below the
    horizontal [rad], from the encoders read at the exposure.

    Pictures are taken at impacts, when the stance foot is the leading one: the pose is taken
    to the leading toe, so no word of which leg is stance is needed (nor its message order).
    NaN if the joint state lacks a joint or holds a non-finite value."""
    try:
        q7s = [by_name(joint_names, joint_positions, floating_order(stance)) for stance in ("left", "right")]
        offsets = [np.asarray(model.camera_offset(q7), dtype=float).ravel() for q7 in q7s]
    except ValueError:
        return math.nan, math.nan, math.nan
    if not all(np.all(np.isfinite(o)) for o in offsets) or not math.isfinite(q7s[0][2]):
        return math.nan, math.nan, math.nan
    leading = min(offsets, key=lambda o: o[0])
    # a positive torso pitch leans back and turns the camera up
    return float(leading[0]), float(leading[1]), float(model.params.camera.pitch_down - q7s[0][2])


def near_camera_pose_at_impact(model, joint_names, joint_positions) -> tuple[float, float, float]:
    """The near camera minus the leading (stance) toe, forward and up [m], and its optical axis
    below the horizontal [rad], from the encoders at the exposure; NaNs for an unusable state."""
    try:
        q7 = by_name(joint_names, joint_positions, floating_order("left"))
    except ValueError:
        return math.nan, math.nan, math.nan
    if not np.all(np.isfinite(q7)):
        return math.nan, math.nan, math.nan
    mount = model.params.near_camera
    camera = model.camera_position(q7, mount)
    toe = max((np.asarray(t).ravel() for t in model.toes7(q7)[:2]), key=lambda t: t[0])  # the leading toe
    # a positive torso pitch leans back and turns the camera up
    return float(camera[0] - toe[0]), float(camera[1] - toe[1]), float(mount.pitch_down - q7[2])


def camera_offset_at_impact(model, joint_names, joint_positions) -> float:
    """Camera minus stance toe along +x [m] (camera_pose_at_impact's forward part)."""
    return camera_pose_at_impact(model, joint_names, joint_positions)[0]


def camera_x(model, joint_names, joint_positions) -> float:
    """The camera's position along the walk in odom [m] (the joint state carries the planar base)."""
    try:
        return float(model.camera_position(by_name(joint_names, joint_positions, floating_order("left")))[0])
    except ValueError:
        return math.nan


def lowest_visible_ahead(model, joint_names, joint_positions) -> float:
    """How far ahead of the camera [m] the picture's lowest row meets the level of the stance
    toe (the stone tops), from the encoders and the camera mount; NaN for an unusable state."""
    try:
        q7 = by_name(joint_names, joint_positions, floating_order("left"))
    except ValueError:
        return math.nan
    camera = model.camera_position(q7)
    toes = [np.asarray(toe).ravel() for toe in model.toes7(q7)[:2]]
    height = camera[1] - min(toe[1] for toe in toes)  # at an impact both toes are on the stone tops
    mount = model.params.camera
    # a positive torso pitch leans back and turns the camera up
    below_horizon = mount.pitch_down - float(q7[2]) + mount.fovy / 2
    return float(height / math.tan(below_horizon))


# The source of an estimate that is the previous picture's look alone (LookFusion, where this
# picture cannot answer): the near camera's fill mode fills these (and unusable estimates)
PREVIOUS_PICTURE = "previous picture"


@dataclasses.dataclass
class Estimate:
    camera_to_stone_m: float
    camera_offset_m: float
    step_length_m: float
    uncertainty_m: float
    latency_s: float
    valid: bool
    status: str
    # what the seeing heads say (NaN / None without them)
    in_view_probability: float = math.nan
    next_but_one_camera_to_stone_m: float = math.nan
    next_but_one_uncertainty_m: float = math.nan
    # the third look (a third-look network): camera -> the stone after the next but one
    next_but_two_camera_to_stone_m: float = math.nan
    next_but_two_uncertainty_m: float = math.nan
    source: str = "picture"  # for people: "fused with the previous picture", "previous picture", "stone map", ...
    # step_length_m rests on this picture's own look at the next stone (alone or fused); False
    # where the previous picture's look, a stone map or the near camera (its veto, its fill) took
    # its place, and where the picture gave no estimate (invalid, next stone out of view): the
    # picture read another stone, so its next-but-one look is not of the stone after the target
    picture_saw_next_stone: bool = True
    # the near depth camera's own look at the next stone (NaN without one, or where it saw none whole)
    near_look_step_length_m: float = math.nan
    near_look_uncertainty_m: float = math.nan
    near_look_status: str = ""
    # the network declined this picture (its looks spread beyond its limit): like a stone out of
    # view, the previous picture's look stands in where there is one
    declined: bool = False

    @property
    def next_in_view(self) -> bool:
        return not self.in_view_probability <= IN_VIEW_THRESHOLD  # NaN (no heads): in view, as before


class StepLengthEstimator:
    def __init__(self, weights: Path = DEFAULT_WEIGHTS, threads: int = 1, bf16: bool = False,
                 mirror_average: bool = True, seeing: Path | None = None, second_look: Path | None = None,
                 third_look: Path | None = None, decline: bool = True):
        """seeing: the heads that say whether the next stone is in view and where the one after
        it is (seeing.py, e.g. SEEING_WEIGHTS); refused unless trained on these weights' trunk.
        second_look: a network that reads camera -> the stone after the next (SECOND_LOOK_WEIGHTS,
        `make train PRESET=second_look`); it gives the next-but-one figures, the heads' aside.
        third_look: a network that reads camera -> the stone after that one (`make train
        PRESET=third_look_walk`); it runs after the second look, on its thread.
        decline: where the weights carry a decline limit (declining.py, `make calibrate-decline`),
        a picture whose looks (image, mirror and, where the limit's measure says so, bent exposures)
        spread beyond it gives an invalid estimate, "declined"."""
        torch.set_num_threads(threads)
        self.model, self.metadata = load_weights(weights)
        self.model = self.model.to(memory_format=torch.channels_last)
        self.bf16 = bf16  # float32 unless asked (inference.predict)
        # The baseline predicts no uncertainty: report its validation residual spread instead.
        self.default_sigma = float(self.metadata.get("best", {}).get("val_residual_std_m", math.nan))
        self.downsample = int(self.metadata.get("downsample", 1))
        self.mirror_average = mirror_average  # see inference.predict
        # the limit is on the looks' spread: none without the mirror (or seeing heads, which read their own)
        limit = load_decline(weights) if decline and mirror_average else None
        self.decline_limit_m, self.decline_measure = limit if limit is not None else (None, None)
        self.heads = None
        self.pose_inputs = pose_inputs(self.model)
        if seeing is not None:
            if architecture_of(self.model) != "coord":  # coord_seeing has its own
                raise WeightsError("seeing heads need the coordinate network's trunk")
            if self.pose_inputs:
                raise WeightsError("seeing heads read a trunk without pose inputs; this network reads the camera pose")
            if not Path(seeing).exists():
                raise WeightsError(f"seeing heads {seeing} not found")
            self.heads = load_heads(Path(seeing), self.model)
            self.decline_limit_m = None  # the heads say what is in view; the limit is for the network alone
        self.second_look, self.second_look_metadata = None, {}
        if second_look is not None:
            self.second_look, meta = load_weights(second_look)
            self.second_look_metadata = meta
            self.second_look = self.second_look.to(memory_format=torch.channels_last)
            if int(meta.get("downsample", 1)) != self.downsample:
                raise WeightsError(f"{second_look} sees other images than {weights}: downsample {meta.get('downsample')}")
            # The second network runs on a thread of its own beside the first (torch releases the
            # GIL): the same arithmetic, on the core the waiting simulator leaves free.
            self._second_look_thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="second_look")
        self.third_look = None
        if third_look is not None:
            if self.second_look is None:
                raise WeightsError("a third look runs beside a second look: give second_look too")
            self.third_look, meta = load_weights(third_look)
            self.third_look = self.third_look.to(memory_format=torch.channels_last)
            if int(meta.get("downsample", 1)) != self.downsample:
                raise WeightsError(f"{third_look} sees other images than {weights}: downsample {meta.get('downsample')}")
            target = meta.get("train_config", {}).get("target", "next_but_two")
            if target != "next_but_two":
                raise WeightsError(f"{third_look} reads the {target} stone, not the one after the next but one")
            if pose_inputs(self.third_look) or architecture_of(self.third_look) != "coord":
                raise WeightsError(f"{third_look}: a third look is a coordinate network without pose inputs "
                                   "(one that predicts its sigma)")
        self.warm_up()

    def warm_up(self, n: int = 5):
        blank = np.zeros((1, *self.model.input_shape[1:], 3), np.uint8)
        for _ in range(n):
            self._forward(blank, np.array([POSE_CENTRE]))  # a pose a network reads: the centre of its inputs
            if self.second_look is not None:
                self._second_look_thread.submit(self._second_look, blank).result()

    def _second_look(self, small: np.ndarray):
        """(next-but-one mean, sigma, next-but-two mean, sigma): NaN for a look without its network."""
        further, further_sigma = predict(self.second_look, small, bf16=self.bf16, mirror_average=self.mirror_average)
        if self.third_look is None:
            return further, further_sigma, np.array([math.nan]), np.array([math.nan])
        third, third_sigma = predict(self.third_look, small, bf16=self.bf16, mirror_average=self.mirror_average)
        return further, further_sigma, third, third_sigma

    @property
    def sees(self) -> bool:
        """Does this estimator say whether the next stone is in view (and see the one after)?"""
        return self.heads is not None or architecture_of(self.model) == "coord_seeing"

    def _forward(self, batch: np.ndarray, poses: np.ndarray | None = None):
        """(mean, sigma, seen, spread) in metres; seen: (in-view probability, next-but-one, its sigma) or None;
        spread: the decline measure (declining.spread_of) where a decline limit is set, else None.
        poses: (N, 3) camera minus stance toe and pitch, for a network with pose inputs (seeing heads need none)."""
        if not self.sees and self.decline_limit_m is not None:
            mean, sigma, spread = spread_of(self.model, batch, poses, self.decline_measure, bf16=self.bf16)
            return mean, sigma, None, spread
        if not self.sees:
            mean, sigma = predict(self.model, batch, bf16=self.bf16, mirror_average=self.mirror_average, poses=poses)
            return mean, sigma, None, None
        n = len(batch)
        both = np.concatenate([batch, batch[:, :, ::-1]]) if self.mirror_average else batch
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            if self.heads is not None:
                features, out = trunk_and_output(self.model, to_tensor(both))
                seen = self.heads(features).float()
            else:  # the network predicts all five
                full = self.model(to_tensor(both)).float()
                out, seen = full[:, :2], full[:, 2:]
        out = out.float()
        mean, sigma = out[:, 0].numpy() / CM, np.exp(0.5 * out[:, 1].numpy()) / CM
        probability = torch.sigmoid(seen[:, 0]).numpy()
        further, further_sigma = seen[:, 1].numpy() / CM, np.exp(0.5 * seen[:, 2].numpy()) / CM
        if self.mirror_average:  # as inference.predict: the mean of both looks, the RMS of their sigmas
            def average(v):
                return (v[:n] + v[n:]) / 2

            def rms(v):
                return np.sqrt((v[:n] ** 2 + v[n:] ** 2) / 2)

            mean, sigma, probability = average(mean), rms(sigma), average(probability)
            further, further_sigma = average(further), rms(further_sigma)
        return mean, sigma, (probability, further, further_sigma), None

    def estimate(self, image: np.ndarray, camera_offset_m: float, camera_height_m: float = math.nan,
                 camera_pitch_rad: float = math.nan) -> Estimate:
        """camera_offset_m, camera_height_m: camera minus stance toe, forward and up [m];
        camera_pitch_rad: the optical axis below the horizontal (the height and the pitch only
        matter to a network with pose inputs, which refuses to guess without them)."""
        start = time.perf_counter()
        if not math.isfinite(camera_offset_m):
            return Estimate(math.nan, camera_offset_m, math.nan, math.nan, 0.0, False, "camera offset is not finite",
                            picture_saw_next_stone=False)
        for needed, value, name in ((2, camera_height_m, "height"), (3, camera_pitch_rad, "pitch")):
            if self.pose_inputs >= needed and not math.isfinite(value):
                return Estimate(math.nan, camera_offset_m, math.nan, math.nan, 0.0, False, f"camera {name} is not finite",
                                picture_saw_next_stone=False)
        try:
            check_image(image)
        except ImageError as error:
            return Estimate(math.nan, camera_offset_m, math.nan, math.nan, 0.0, False, str(error),
                            picture_saw_next_stone=False)
        small = downsample_images(image[None], self.downsample)
        second_look = self._second_look_thread.submit(self._second_look, small) if self.second_look is not None else None
        mean, sigma, seen, spread = self._forward(small, np.array([[camera_offset_m, camera_height_m, camera_pitch_rad]]))
        third = None
        if second_look is not None:
            further, further_sigma, *third = second_look.result()
            seen = (seen[0] if seen is not None else np.array([math.nan]), further, further_sigma)
        distance = float(mean[0])
        sigma = float(sigma[0]) if sigma is not None else self.default_sigma
        latency = time.perf_counter() - start
        if not math.isfinite(distance):
            return Estimate(math.nan, camera_offset_m, math.nan, math.nan, latency, False, "network output is not finite",
                            picture_saw_next_stone=False)
        estimate = Estimate(distance, camera_offset_m, distance + camera_offset_m, sigma, latency, True, "ok")
        if spread is not None and not spread[0] <= self.decline_limit_m:
            # the later looks are other networks' readings of other stones: they stay for the next pictures
            estimate.valid, estimate.declined, estimate.picture_saw_next_stone = False, True, False
            looks = "image, mirror and bent exposures" if MEASURE_GAMMAS[self.decline_measure] else "image and mirror"
            estimate.status = (f"declined: the readings of its {looks} spread to a sigma of {100 * float(spread[0]):.1f} "
                               f"cm, above this network's limit of {100 * self.decline_limit_m:.1f} cm")
        if seen is not None:
            estimate.in_view_probability = float(seen[0][0])
            estimate.next_but_one_camera_to_stone_m = float(seen[1][0])
            estimate.next_but_one_uncertainty_m = float(seen[2][0])
            if third:
                estimate.next_but_two_camera_to_stone_m, estimate.next_but_two_uncertainty_m = (float(v[0]) for v in third)
            if estimate.in_view_probability <= IN_VIEW_THRESHOLD:
                # never a number the controller trusts: the network reads some other stone
                estimate.valid = False
                estimate.status = f"next stone out of view (p = {estimate.in_view_probability:.2f})"
                estimate.picture_saw_next_stone = False
        return estimate


class LookFusion:
    """Two looks at each stone (three with a third-look network): the picture taken standing
    before it (the next stone), the one taken a step earlier (the stone after the next) and, with
    a third look, the one two steps earlier. Kept in odom (the joint state carries the planar
    base), fused by their predicted sigmas.

    The rule: the previous look alone when the next stone is out of view (the previous look puts
    its near edge below the picture's lowest row, or the seeing heads say so); both,
    inverse-variance weighted, when they agree within 3 combined sigma; when they do not, the
    shorter of the two (either look's usual mistake is to read the stone after its own). The
    last clause replaced "this picture alone" after the tuning seeds showed walks at 0.30-0.90 m
    stepping onto the stone after a cut one (docs/choices.md)."""

    GATE_SIGMAS = 3.0
    # half the shortest stone (the terrain's 0.10-0.20 m): a stone whose centre is this close to
    # the lowest visible point has its near edge out of the picture
    NEAR_EDGE_M = 0.05
    # the gait library's shortest step: two stones are at least this far apart
    MIN_STONE_SPACING_M = 0.20
    # a first look this uncertain, in a picture whose next stone is hidden, read a stone cut by
    # the picture's edge, not the one after it (twice the sigma of a usual first look)
    HIDDEN_FIRST_LOOK_SIGMA_M = 0.03

    def __init__(self, first_look_past_hidden: bool = False, first_look_past_farther: bool = False,
                 agreeing_look_in_view: bool = False, prior_ahead_only: bool = False):
        """first_look_past_hidden: when the next stone is below the picture, the picture's first
        look is at the stone after it, so that look (not the second look's, which reads the stone
        after that one) is what the next picture fuses with. first_look_past_farther: the same
        when the picture reads a stone farther than the previous look's next one (the next stone
        cut by the picture's lower edge, which the estimator skips). agreeing_look_in_view: a
        first look that agrees with the previous look (within the gate) and lies in view shows
        the stone is in view, though the previous look alone would put it below the picture:
        the two are fused. prior_ahead_only: a previous look that puts the next stone behind the
        stance toe, or nearer it than the toe guard allows (MIN_STEP_AHEAD_M), read the stone the
        robot now stands on, not this one: it is left out, and the picture stands alone (before,
        the walk stopped on it)."""
        self.further: dict[int, tuple[float, float]] = {}  # step index -> (stone x in odom, sigma)
        self.third: dict[int, tuple[float, float]] = {}  # the same, of the stone after (a third look)
        self.first_look_past_hidden = first_look_past_hidden
        self.first_look_past_farther = first_look_past_farther
        self.agreeing_look_in_view = agreeing_look_in_view
        self.prior_ahead_only = prior_ahead_only

    def _keep_first_look(self, step_index: int, estimate: Estimate, camera_x_m: float, prior_x_m: float):
        """The picture's first look as the look at the stone after the next, if it can be one."""
        first_look_x = camera_x_m + estimate.camera_to_stone_m
        if (math.isfinite(first_look_x) and estimate.uncertainty_m <= self.HIDDEN_FIRST_LOOK_SIGMA_M
                and first_look_x - prior_x_m >= self.MIN_STONE_SPACING_M):
            self.further[step_index] = (first_look_x, estimate.uncertainty_m)
            # this picture's looks read one stone on: its third look is not at the stone two steps on
            self.third.pop(step_index, None)

    def _previous_looks(self, second: tuple[float, float] | None, third: tuple[float, float] | None):
        """The earlier pictures' look at this step's stone: the previous picture's second look
        and the third look of the one before it, fused when they agree, else the more certain.
        (A picture whose next stone is cut has a second look that reads past the stone after;
        the picture before it saw that stone as its third, in view.)"""
        if third is None or not (third[1] > 0 and math.isfinite(third[0])):
            return second
        if second is None or not (second[1] > 0 and math.isfinite(second[0])):
            return third
        if abs(second[0] - third[0]) <= self.GATE_SIGMAS * math.hypot(second[1], third[1]):
            w_second, w_third = 1 / second[1] ** 2, 1 / third[1] ** 2
            return ((w_second * second[0] + w_third * third[0]) / (w_second + w_third), (w_second + w_third) ** -0.5)
        # Apart, one of them read another stone, and nothing says which: the more certain by its
        # own word (the nearer, the rule between a first look and the previous one, is the
        # variant to try next: a cut picture's second look reads past, docs/choices.md)
        return min(second, third, key=lambda look: look[1])

    def fuse(self, step_index: int, estimate: Estimate, camera_x_m: float, lowest_visible_m: float = math.nan) -> Estimate:
        """The estimate for step `step_index` with the previous picture's look folded in;
        lowest_visible_m: how far ahead of the camera the picture's lowest row meets the stones."""
        toe_x = camera_x_m - estimate.camera_offset_m
        prior = self._previous_looks(self.further.get(step_index - 1), self.third.get(step_index - 2))
        if math.isfinite(estimate.next_but_one_camera_to_stone_m) and math.isfinite(camera_x_m):
            self.further[step_index] = (camera_x_m + estimate.next_but_one_camera_to_stone_m,
                                        estimate.next_but_one_uncertainty_m)
        if math.isfinite(estimate.next_but_two_camera_to_stone_m) and math.isfinite(camera_x_m):
            self.third[step_index] = (camera_x_m + estimate.next_but_two_camera_to_stone_m,
                                      estimate.next_but_two_uncertainty_m)
        self.further.pop(step_index - 2, None)
        self.third.pop(step_index - 3, None)
        if prior is None or not math.isfinite(toe_x):
            return estimate
        prior_step, prior_sigma = prior[0] - toe_x, prior[1]
        if self.prior_ahead_only and not prior_step >= MIN_STEP_AHEAD_M:  # the guard would refuse it
            return estimate
        sigma = estimate.uncertainty_m
        agrees = abs(estimate.step_length_m - prior_step) <= self.GATE_SIGMAS * math.hypot(sigma, prior_sigma)
        below = prior[0] - camera_x_m - self.NEAR_EDGE_M < lowest_visible_m
        if (below and self.agreeing_look_in_view and estimate.valid and agrees
                and estimate.camera_to_stone_m - self.NEAR_EDGE_M >= lowest_visible_m):
            below = False
        if below or not estimate.next_in_view or estimate.declined:
            why = "the next stone is below the picture" if below else estimate.status
            if self.first_look_past_hidden and not estimate.declined:  # a declined look is of no stone
                self._keep_first_look(step_index, estimate, camera_x_m, prior[0])
            return dataclasses.replace(estimate, step_length_m=prior_step,
                                       camera_to_stone_m=prior_step - estimate.camera_offset_m,
                                       uncertainty_m=prior_sigma, valid=True, source=PREVIOUS_PICTURE,
                                       picture_saw_next_stone=False, status=f"ok: {why}; the previous picture's look")
        if not estimate.valid:
            return estimate
        if not agrees:
            # One of the two read another stone, and the mistake either look makes is to read the
            # stone after its own (the nearer one cut by the picture's lower edge): the shorter wins.
            if estimate.step_length_m <= prior_step:
                return dataclasses.replace(estimate, status="ok; the previous picture's look disagrees (longer), not used")
            if self.first_look_past_farther:
                self._keep_first_look(step_index, estimate, camera_x_m, prior[0])
            return dataclasses.replace(estimate, step_length_m=prior_step,
                                       camera_to_stone_m=prior_step - estimate.camera_offset_m,
                                       uncertainty_m=prior_sigma, source=PREVIOUS_PICTURE, picture_saw_next_stone=False,
                                       status="ok; this picture reads a farther stone than the previous one's look")
        w_this, w_prior = 1 / sigma**2, 1 / prior_sigma**2
        fused = (w_this * estimate.step_length_m + w_prior * prior_step) / (w_this + w_prior)
        return dataclasses.replace(estimate, step_length_m=fused, camera_to_stone_m=fused - estimate.camera_offset_m,
                                   uncertainty_m=(w_this + w_prior) ** -0.5, source="fused with the previous picture")


class StoneMap:
    """The looks at the stones ahead, kept in odom: the stones a walk has seen ahead of it.

    Each picture gives two looks (the first visible stone, if the picture is valid, and, from the
    second-look network, the one after it), each placed in odom at camera x plus its distance. A look within
    ASSOCIATION_RADIUS_M of a stone already in the map is another look at that stone (fused by
    inverse variance); farther, it is a new stone. The step's target is the nearest stone more
    than AHEAD_MARGIN_M ahead of the stance toe. So a picture whose next stone is hidden below
    its lower edge (it reads the stone after) still steps onto the hidden one, if an earlier
    picture mapped it, and no look is tied to being "the next" or "the next but one" of its picture.
    The same interface as LookFusion."""

    # Stones are at least one step apart, and the shortest step walked (the 0.30-0.90 m)
    # is 0.30 m: two looks nearer than half of it are at one stone.
    ASSOCIATION_RADIUS_M = 0.15
    # A stone nearer the toe than the gait library's shortest step (0.20 m) is no step's target.
    AHEAD_MARGIN_M = 0.20
    # A look the network itself calls this uncertain may join a mapped stone or found the nearest
    # one, but not found a stone beyond a mapped one: on the tuning seeds the wrong stones the
    # walks stepped toward came from looks of 3.8-6.3 cm sigma, the right single looks of the
    # walks traced had 3.0-3.6 cm (docs/choices.md, stone map).
    FOUND_SIGMA_M = 0.04

    def __init__(self):
        self.stones: list[list[float]] = []  # [x in odom, sigma, looks], ordered by x
        # the map before the last picture's looks: a retake of that picture replaces them
        self._before_last: tuple[int, list[list[float]]] | None = None

    def _add(self, x: float, sigma: float):
        if not (math.isfinite(x) and math.isfinite(sigma) and sigma > 0):
            return
        nearest = min(self.stones, key=lambda stone: abs(stone[0] - x), default=None)
        if nearest is None or abs(nearest[0] - x) > self.ASSOCIATION_RADIUS_M:
            if sigma <= self.FOUND_SIGMA_M or not any(stone[0] < x for stone in self.stones):
                self.stones.append([x, sigma, 1])
                self.stones.sort(key=lambda stone: stone[0])
            return
        w_map, w_look = nearest[1] ** -2, sigma**-2
        nearest[0] = (w_map * nearest[0] + w_look * x) / (w_map + w_look)
        nearest[1] = (w_map + w_look) ** -0.5
        nearest[2] += 1

    def fuse(self, step_index: int, estimate: Estimate, camera_x_m: float, lowest_visible_m: float = math.nan) -> Estimate:
        del lowest_visible_m  # association is by place: the map needs no visibility test
        toe_x = camera_x_m - estimate.camera_offset_m
        if not math.isfinite(toe_x):
            return estimate
        if self._before_last is not None and self._before_last[0] == step_index:
            self.stones = [list(stone) for stone in self._before_last[1]]  # a retake: its picture's looks again
        self.stones = [stone for stone in self.stones if stone[0] > toe_x + self.AHEAD_MARGIN_M]
        self._before_last = (step_index, [list(stone) for stone in self.stones])
        if estimate.valid:
            self._add(camera_x_m + estimate.camera_to_stone_m, estimate.uncertainty_m)
        self._add(camera_x_m + estimate.next_but_one_camera_to_stone_m, estimate.next_but_one_uncertainty_m)
        ahead = [stone for stone in self.stones if stone[0] > toe_x + self.AHEAD_MARGIN_M]  # this picture's too
        if not ahead:
            return estimate
        x, sigma, looks = ahead[0]
        step = x - toe_x
        return dataclasses.replace(estimate, step_length_m=step, camera_to_stone_m=step - estimate.camera_offset_m,
                                   uncertainty_m=sigma, valid=True, source=f"stone map ({looks} look{'s' if looks > 1 else ''})",
                                   picture_saw_next_stone=False,
                                   status="ok" if estimate.valid else f"ok: {estimate.status}; the stone map's look")


# LookFusion keeping the first look of a picture whose next stone is hidden or read past, and
# fusing a first look that agrees with the previous one: on the tuning seeds looks_hidden fell less
# often than LookFusion alone (StoneMap did not), and this one as often as looks_hidden with a lower
# pooled mean error (docs/choices.md: a stone map; a hidden next stone; a first look that agrees).
# `..._ahead` (a previous look behind the stance toe, or within the toe guard's 5 cm of it, left
# out) is for a network that declines what it cannot read: with the walking network it turned a
# safe stop into a fall (session 28). With coord_pitch_more5, the default network of sessions 30-32,
# it misses the rule on a tie-break (a mean error 0.0015 cm higher on a tuning walk), and on 30
# held-out seeds it stops 4 times where the default fusion stops 11 (session 31): an option
DEFAULT_FUSION = "looks_hidden_farther_agree"


_FUSIONS = {"looks": LookFusion, "looks_hidden": lambda: LookFusion(first_look_past_hidden=True),
            "looks_hidden_farther": lambda: LookFusion(first_look_past_hidden=True, first_look_past_farther=True),
            "looks_hidden_agree": lambda: LookFusion(first_look_past_hidden=True, agreeing_look_in_view=True),
            "looks_hidden_farther_agree": lambda: LookFusion(first_look_past_hidden=True, first_look_past_farther=True,
                                                             agreeing_look_in_view=True),
            "looks_hidden_farther_agree_ahead": lambda: LookFusion(first_look_past_hidden=True,
                                                                   first_look_past_farther=True,
                                                                   agreeing_look_in_view=True, prior_ahead_only=True),
            "map": StoneMap, "none": lambda: None}
FUSION_KINDS = tuple(_FUSIONS)


def make_fusion(kind: str) -> LookFusion | StoneMap | None:
    """'looks': LookFusion; 'looks_hidden': LookFusion(first_look_past_hidden=True);
    'looks_hidden_farther': also first_look_past_farther; '..._agree': also agreeing_look_in_view;
    '..._ahead': also prior_ahead_only;
    'map': StoneMap; 'none': each picture alone."""
    if kind not in _FUSIONS:
        raise ValueError(f"fusion must be one of {sorted(_FUSIONS)}, got {kind!r}")
    return _FUSIONS[kind]()


# An estimate less certain than this is no number to step on: at a 4 cm sigma a landing misses the
# shortest stone's half length (5 cm) one time in five by the estimate's own word, and on the
# tuning walks every estimate above it was 15-24 cm off and felled its walk (docs/choices.md)
MAX_USABLE_SIGMA_M = 0.04
# A next stone nearer the stance toe than half the shortest stone would overlap the stance stone:
# such a look read the stone underfoot (session 30: seed 866 walked a previous look 0.02 cm ahead of
# the toe, which the controller clamped to the library's shortest step, and fell). Half of
# atrias_sim.terrain.TerrainConfig's shortest stone, written out: the estimator node imports no
# simulator (a test holds the two equal)
MIN_STEP_AHEAD_M = 0.05


# How the near depth camera's look at the next stone joins the torso camera's estimate:
# "off": not at all; "fill": only where the torso camera cannot answer (its estimate invalid or
# too uncertain, taken from the previous picture, or of a stone at its picture's lowest row);
# "fuse": wherever the near camera sees the next stone whole, fused by the sigmas when the two
# agree, the near camera's alone when they do not (a geometric reading of a whole stone does not
# read the wrong stone; the network's tail does).
NEAR_CAMERA_MODES = ("off", "fill", "fuse")
DEFAULT_NEAR_CAMERA = "fuse"


def check_near_camera_mode(mode: str) -> str:
    if mode not in NEAR_CAMERA_MODES:
        raise ValueError(f"near_camera must be one of {list(NEAR_CAMERA_MODES)}, got {mode!r}")
    return mode


def near_look_at_impact(model, joint_names, joint_positions, depth: np.ndarray):
    """The near depth camera's look at the next stone (near_stone.find_next_stone) from its
    picture and the encoders at the exposure."""
    from atrias_description.mjcf import FOOT_RADIUS
    from atrias_perception.near_stone import find_next_stone

    forward, up, pitch = near_camera_pose_at_impact(model, joint_names, joint_positions)
    # the toe is the foot sphere's centre: the stance stone's top lies a radius below it
    return find_next_stone(depth, model.params.near_camera, forward, up, pitch, top_level_m=-FOOT_RADIUS)


def with_near_look(estimate: Estimate, near_look, mode: str, lowest_visible_m: float = math.nan) -> Estimate:
    """The torso camera's (fused) estimate with the near camera's look joined by `mode`."""
    if mode == "off" or near_look is None:
        return estimate
    estimate = dataclasses.replace(estimate, near_look_step_length_m=near_look.step_length_m,
                                   near_look_uncertainty_m=near_look.uncertainty_m, near_look_status=near_look.status)
    if not near_look.whole:
        return estimate
    near = dataclasses.replace(estimate, step_length_m=near_look.step_length_m,
                               camera_to_stone_m=near_look.step_length_m - estimate.camera_offset_m,
                               uncertainty_m=near_look.uncertainty_m, valid=True, source="near camera",
                               picture_saw_next_stone=False)
    usable = estimate.valid and math.isfinite(estimate.step_length_m) and math.isfinite(estimate.uncertainty_m)
    if mode == "fill":
        at_lowest_row = usable and estimate.camera_to_stone_m - LookFusion.NEAR_EDGE_M < lowest_visible_m
        if not usable or estimate.source == PREVIOUS_PICTURE or at_lowest_row:
            return dataclasses.replace(near, status=f"ok: the near camera ({estimate.status})")
        return estimate
    if not usable:
        return dataclasses.replace(near, status=f"ok: the near camera ({estimate.status})")
    sigma, near_sigma = estimate.uncertainty_m, near_look.uncertainty_m
    if abs(estimate.step_length_m - near_look.step_length_m) > LookFusion.GATE_SIGMAS * math.hypot(sigma, near_sigma):
        return dataclasses.replace(near, status="ok: the near camera; the torso camera's estimate disagrees")
    w_this, w_near = 1 / sigma**2, 1 / near_sigma**2
    fused = (w_this * estimate.step_length_m + w_near * near_look.step_length_m) / (w_this + w_near)
    return dataclasses.replace(estimate, step_length_m=fused, camera_to_stone_m=fused - estimate.camera_offset_m,
                               uncertainty_m=(w_this + w_near) ** -0.5, source=f"{estimate.source}, fused with the near camera")


def estimate_step(estimator: StepLengthEstimator, fusion: LookFusion | StoneMap | None, model, step_index: int, image: np.ndarray,
                  joint_names, joint_positions, max_sigma_m: float = MAX_USABLE_SIGMA_M,
                  near_depth: np.ndarray | None = None, near_camera: str = DEFAULT_NEAR_CAMERA) -> Estimate:
    """One step's estimate from its picture and the encoders at the exposure: what the estimator
    node publishes and the Monte Carlo loop walks on. One whose sigma exceeds max_sigma_m is
    marked invalid (the controller retakes, then ends the walk before the step); inf: none is.
    near_depth: the near depth camera's picture of the same exposure, joined by `near_camera`."""
    check_near_camera_mode(near_camera)
    if near_camera != "off" and near_depth is None:
        raise ValueError(f"near_camera {near_camera!r} needs the near camera's depth picture")
    offset, height, pitch = camera_pose_at_impact(model, joint_names, joint_positions)
    estimate = estimator.estimate(image, offset, height, pitch)
    near_look = None
    if near_camera != "off":
        near_look = near_look_at_impact(model, joint_names, joint_positions, near_depth)
    if fusion is None or not math.isfinite(offset):
        return fused_step(None, step_index, estimate, math.nan, math.nan, max_sigma_m, near_look, near_camera)
    return fused_step(fusion, step_index, estimate, camera_x(model, joint_names, joint_positions),
                      lowest_visible_ahead(model, joint_names, joint_positions), max_sigma_m, near_look, near_camera)


def fused_step(fusion: LookFusion | StoneMap | None, step_index: int, estimate: Estimate, camera_x_m: float,
               lowest_visible_m: float, max_sigma_m: float = MAX_USABLE_SIGMA_M, near_look=None,
               near_camera: str = DEFAULT_NEAR_CAMERA) -> Estimate:
    """estimate_step after the picture's own estimate: the fusion's (none: the picture alone, and
    so for a picture without a finite camera offset), the near camera's look, then the sigma
    limit. fusion_study replays recorded pictures through it."""
    if fusion is not None and math.isfinite(estimate.camera_offset_m):
        estimate = fusion.fuse(step_index, estimate, camera_x_m, lowest_visible_m)
    if math.isfinite(estimate.camera_offset_m):
        estimate = with_near_look(estimate, near_look, near_camera, lowest_visible_m)
    if estimate.valid and not estimate.step_length_m >= MIN_STEP_AHEAD_M:
        # the next stone lies ahead of the stance stone: a look that puts it behind the toe, or on
        # the stance stone, read something else (the controller would have clamped it to the
        # library's shortest step and walked it)
        return dataclasses.replace(estimate, valid=False, picture_saw_next_stone=False, status=(
            f"no step: the next stone {100 * estimate.step_length_m:.1f} cm from the stance toe, not ahead of it "
            f"by half the shortest stone, {100 * MIN_STEP_AHEAD_M:.0f} cm ({estimate.source})"))
    if estimate.valid and estimate.uncertainty_m > max_sigma_m:
        estimate = dataclasses.replace(estimate, valid=False, picture_saw_next_stone=False, status=(
            f"too uncertain to step on: sigma {100 * estimate.uncertainty_m:.1f} cm > {100 * max_sigma_m:.1f} cm "
            f"({estimate.source})"))
    return estimate
