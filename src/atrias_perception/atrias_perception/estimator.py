"""Step-length estimation from one torso-camera image (no rclpy).

step_length = CNN(image) [camera -> next stone centre] + camera offset from the stance toe
(forward kinematics from the joint encoders, computed by the caller).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from atrias_interfaces.joints import by_name, floating_order
from atrias_perception.network import IMAGE_HEIGHT, IMAGE_WIDTH, architecture_of, build_network
from atrias_perception.train import bf16_is_fast, downsample_images, predict

WEIGHTS_DIR = Path(__file__).with_name("weights")
# The estimator the graph runs: the coordinate network (network.CoordStepLengthCNN); the paper's
# network is shipped beside it as the baseline. Both see 112 x 75 (half-resolution) images.
DEFAULT_WEIGHTS = WEIGHTS_DIR / "coord_cnn_112x75.pt"
BASELINE_WEIGHTS = WEIGHTS_DIR / "paper_cnn_112x75.pt"
WEIGHTS_FORMAT = "atrias-step-length-cnn-1"


class WeightsError(RuntimeError):
    pass


class ImageError(ValueError):
    pass


def save_weights(model: torch.nn.Module, path: Path, metadata: dict):
    """Weights + the network config + metadata in one file, and the metadata as JSON beside it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    torch.save(model.state_dict(), buffer)
    blob = buffer.getvalue()
    payload = {"format": WEIGHTS_FORMAT, "architecture": architecture_of(model), "network": dataclasses.asdict(model.config),
               "input_shape": list(model.input_shape), "state_dict_sha256": hashlib.sha256(blob).hexdigest(),
               "metadata": metadata}
    torch.save({**payload, "state_dict": model.state_dict()}, path)
    path.with_suffix(".json").write_text(json.dumps(payload, indent=1, default=str))


def load_weights(path: Path = DEFAULT_WEIGHTS) -> tuple[torch.nn.Module, dict]:
    path = Path(path)
    if not path.exists():
        raise WeightsError(f"weights file {path} not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several types for corrupt pickles/zips
        raise WeightsError(f"weights file {path} is corrupt or not a torch file: {error}") from error
    if not isinstance(payload, dict) or payload.get("format") != WEIGHTS_FORMAT:
        raise WeightsError(f"{path} is not an {WEIGHTS_FORMAT} weights file")
    try:
        # Files written before the coordinate network existed carry no architecture: the paper's.
        model = build_network(payload.get("architecture", "paper"), payload["network"], *payload["input_shape"][1:])
    except (TypeError, ValueError, KeyError) as error:
        raise WeightsError(f"{path} declares a network this code cannot build: {error}") from error
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as error:
        raise WeightsError(f"weights in {path} do not match the network they declare: {error}") from error
    model.eval()
    return model, payload["metadata"]


def check_image(image: np.ndarray) -> np.ndarray:
    """Refuse anything but an RGB uint8 image of 223 x 149."""
    if not isinstance(image, np.ndarray):
        raise ImageError(f"image must be a NumPy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ImageError(f"image must be uint8, got {image.dtype}")
    if image.shape != (IMAGE_HEIGHT, IMAGE_WIDTH, 3):
        raise ImageError(f"image must be {IMAGE_HEIGHT} x {IMAGE_WIDTH} x 3 (rgb8), got {image.shape}")
    return image


def camera_offset_at_impact(model, joint_names, joint_positions) -> float:
    """Camera minus stance toe along +x (m), from the encoders read at the exposure.

    Pictures are taken at impacts, when the stance foot is the leading one: the offset is taken
    to the leading toe, so no word of which leg is stance is needed (nor its message order).
    NaN if the joint state lacks a joint or holds a non-finite value."""
    try:
        offsets = [float(model.camera_offset(by_name(joint_names, joint_positions, floating_order(stance)))[0])
                   for stance in ("left", "right")]
    except ValueError:
        return math.nan
    return min(offsets) if all(math.isfinite(o) for o in offsets) else math.nan


@dataclasses.dataclass
class Estimate:
    camera_to_stone_m: float
    camera_offset_m: float
    step_length_m: float
    uncertainty_m: float
    latency_s: float
    valid: bool
    status: str


class StepLengthEstimator:
    def __init__(self, weights: Path = DEFAULT_WEIGHTS, threads: int = 1, bf16: bool | None = None,
                 mirror_average: bool = True):
        torch.set_num_threads(threads)
        self.model, self.metadata = load_weights(weights)
        self.model = self.model.to(memory_format=torch.channels_last)
        self.bf16 = bf16_is_fast() if bf16 is None else bf16
        # The baseline predicts no uncertainty: report its validation residual spread instead.
        self.default_sigma = float(self.metadata.get("best", {}).get("val_residual_std_m", math.nan))
        self.downsample = int(self.metadata.get("downsample", 1))
        self.mirror_average = mirror_average  # see train.predict
        self.warm_up()

    def warm_up(self, n: int = 5):
        blank = np.zeros((1, *self.model.input_shape[1:], 3), np.uint8)
        for _ in range(n):
            self._forward(blank)

    def _forward(self, batch: np.ndarray):
        return predict(self.model, batch, bf16=self.bf16, mirror_average=self.mirror_average)

    def estimate(self, image: np.ndarray, camera_offset_m: float) -> Estimate:
        start = time.perf_counter()
        if not math.isfinite(camera_offset_m):
            return Estimate(math.nan, camera_offset_m, math.nan, math.nan, 0.0, False, "camera offset is not finite")
        try:
            check_image(image)
        except ImageError as error:
            return Estimate(math.nan, camera_offset_m, math.nan, math.nan, 0.0, False, str(error))
        mean, sigma = self._forward(downsample_images(image[None], self.downsample))
        distance = float(mean[0])
        sigma = float(sigma[0]) if sigma is not None else self.default_sigma
        latency = time.perf_counter() - start
        if not math.isfinite(distance):
            return Estimate(math.nan, camera_offset_m, math.nan, math.nan, latency, False, "network output is not finite")
        return Estimate(distance, camera_offset_m, distance + camera_offset_m, sigma, latency, True, "ok")
