"""Running a trained step-length network (no dataset, no MuJoCo, no training code): weights
files, preprocessing and the forward pass that the estimator node, training, evaluation and the
Monte Carlo loop share."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from pathlib import Path

import numpy as np
import torch

from atrias_perception.network import architecture_of, build_network

CM = 100.0  # the networks work in centimetres

WEIGHTS_DIR = Path(__file__).with_name("weights")
# The walking network of sessions 17-29 (the graph's default until session 30, when the renderer-robust
# coord_pitch_more5 walked the tuning walks better; DEFAULT_WEIGHTS below): the coordinate network (network.CoordStepLengthCNN),
# fine-tuned on fresh scenes of the walks' distribution (`make train PRESET=coord_walk`), then twice more
# with the pictures it still misread repeated (`PRESET=coord_walk_hard`, then `coord_walk_hard2`, session
# 16), then on a second draw of those scenes beside the first (`PRESET=coord_walk_more`, session 17). It
# reads every picture (no decline limit); `make eval-cnn`'s top-level figures are of it. The paper's
# network is shipped beside it as the baseline. Both see 112 x 75 (half-resolution) images.
WALK_WEIGHTS = WEIGHTS_DIR / "coord_walk_more_cnn_112x75.pt"
# coord_walk, the walking estimator of sessions 10-15: the trunk the seeing heads were trained on
SEEING_TRUNK_WEIGHTS = WEIGHTS_DIR / "coord_walk_cnn_112x75.pt"
# In-view and next-but-one heads on SEEING_TRUNK_WEIGHTS' frozen trunk (seeing.py, `make train-seeing`,
# trained on sod-4-walk): shipped and off by default (docs/choices.md, Seeing heads on the walking trunk).
SEEING_WEIGHTS = WEIGHTS_DIR / "seeing_heads_walk_112x75.pt"
BASELINE_WEIGHTS = WEIGHTS_DIR / "paper_cnn_112x75.pt"
# The paper's network at full size (223 x 149) with the paper's settings, trained on sod-4, the
# distribution nearest the paper's SOD (`make dataset-sod4`, `make train PRESET=paper_sod4`, session 26:
# bfloat16 autocast on a CPU with native bf16, read in float32; epoch 4 of 20 kept by the validation max):
# Table II's reproduction.
PAPER_FULL_WEIGHTS = WEIGHTS_DIR / "paper_sod4_cnn_223x149.pt"
# The same network and settings trained on sod-6, the dataset every other network here trains on
# (`make train PRESET=paper`; its metadata names the epoch the paper's rule, the validation max, kept):
# the paper's recipe on this project's randomization.
PAPER_SOD6_WEIGHTS = WEIGHTS_DIR / "paper_cnn_223x149.pt"
# The second look: camera -> the stone after the next, the first second look (`make train
# PRESET=second_look`, sod-4) fine-tuned on the walks' distribution (`PRESET=second_look_walk`, sod-4-walk).
SECOND_LOOK_WEIGHTS = WEIGHTS_DIR / "second_look_walk_cnn_112x75.pt"
# The third look: camera -> the stone after that (`make train PRESET=third_look_walk`, sod-4-walk):
# shipped and off by default (docs/choices.md, a third look).
THIRD_LOOK_WEIGHTS = WEIGHTS_DIR / "third_look_walk_cnn_112x75.pt"
# The estimators trained on sod-3/sod-4 (camera offsets to 0.20 m, no cut stones, one look), kept to
# score beside the shipped ones; PREVIOUS_WEIGHTS walked until coord_walk and is the seeing heads' trunk.
PREVIOUS_WEIGHTS = WEIGHTS_DIR / "coord_cnn_112x75.pt"
PREVIOUS_SECOND_LOOK_WEIGHTS = WEIGHTS_DIR / "second_look_cnn_112x75.pt"
PREVIOUS_SEEING_WEIGHTS = WEIGHTS_DIR / "seeing_heads_112x75.pt"  # on PREVIOUS_WEIGHTS' trunk, trained on sod-4
# The coordinate network fine-tuned on sod-5 with the camera pose beside the image (`make train
# PRESET=coord_pose`): measured beside the shipped one, not shipped (docs/perception.md).
POSE_WEIGHTS = WEIGHTS_DIR / "coord_pose_cnn_112x75.pt"
# The renderer-robust estimator: the coordinate network with the camera pose (forward, up and,
# since session 24, the pitch) beside the image, trained on sod-6 (a random look on every picture,
# the widened texture pool) and Blender slices (`make train PRESET=coord_pitch_more7`, session 32:
# coord_pitch_more5 once more with its forward-offset input jittered by up to 3 cm): the estimator
# for other renderers and looks, and Table II's; it declines the pictures whose looks (image,
# mirror, bent exposures) read too far apart (its limit beside it, `make calibrate-decline`).
# Shipped by the rule fixed before it was trained (docs/figures.md, session 32).
MIX_WEIGHTS = WEIGHTS_DIR / "coord_pitch_more7_cnn_112x75.pt"
# the one before (`PRESET=coord_pitch_more5`, shipped in session 30; coord_pitch_more4 before it);
# coord_pitch_more3 (its limit on image and mirror alone), coord_pitch_more2, coord_pitch_more,
# coord_pitch_hard, coord_pitch_mix and coord_mix5 (session 9, without the pitch) stay in the
# folder as the chain's steps
PREVIOUS_MIX_WEIGHTS = WEIGHTS_DIR / "coord_pitch_more5_cnn_112x75.pt"
# The estimator the graph and the Monte Carlo walk with, declining what it cannot read: the
# renderer-robust one itself since session 33, when coord_pitch_more7 passed the tuning walks' rule
# fixed before its walks (docs/figures.md; coord_pitch_more5 walked from session 30 until then).
DEFAULT_WEIGHTS = MIX_WEIGHTS
WEIGHTS_FORMAT = "atrias-step-length-cnn-1"


def weights_path(value: str) -> Path | None:
    """A weights argument or parameter as a path: "" is none; a bare file name is one of weights/
    where that folder has it (so the defaults do not depend on the working directory), else a path
    as given."""
    if not value:
        return None
    path = Path(value)
    shipped = WEIGHTS_DIR / path
    return shipped if len(path.parts) == 1 and shipped.is_file() else path


def existing_weights(value: str) -> Path:
    """weights_path of a command's --weights, refused (ValueError naming it) where no such file is."""
    path = weights_path(value)
    if path is None or not path.is_file():
        raise ValueError(f"--weights {value!r}: no such file, nor a file of the estimator's weights/ folder")
    return path


class WeightsError(RuntimeError):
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


def bf16_is_fast() -> bool:
    """bfloat16 autocast only pays on CPUs with native bf16 (AVX512-BF16 / AMX); elsewhere it is
    emulated and ~50x slower than fp32."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


def downsample_images(images: np.ndarray, factor: int) -> np.ndarray:
    """Area-average resize of uint8 (N, H, W, 3) images by an integer factor (what the estimator
    applies to its input for a model trained this way)."""
    if factor == 1:
        return images
    import cv2

    h, w = images.shape[1:3]
    size = ((w + factor - 1) // factor, (h + factor - 1) // factor)
    # filled in place: a list of the resized pictures stacked at the end would hold them twice
    out = np.empty((len(images), size[1], size[0], images.shape[3]), dtype=images.dtype)
    for i, image in enumerate(images):
        out[i] = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    return out


def to_tensor(images_uint8: np.ndarray) -> torch.Tensor:
    """uint8 (N, H, W, 3) RGB -> float (N, 3, H, W) in [0, 1], channels_last memory."""
    tensor = torch.from_numpy(np.ascontiguousarray(images_uint8)).permute(0, 3, 1, 2).float().div_(255.0)
    return tensor.contiguous(memory_format=torch.channels_last)


def pose_inputs(model: torch.nn.Module) -> int:
    """How many camera-pose numbers the network reads beside the image (network.CoordNetConfig)."""
    return int(getattr(getattr(model, "config", None), "pose_inputs", 0) or 0)


def forward(model: torch.nn.Module, images: torch.Tensor, poses: np.ndarray | None) -> torch.Tensor:
    """model(images), with the camera poses (N, >= pose_inputs: forward, up [m], pitch [rad]) for a
    network that reads them."""
    n = pose_inputs(model)
    if not n:
        return model(images)
    if poses is None:
        raise WeightsError("this network reads the camera pose beside the image: pass poses (forward, up [m], "
                           "pitch [rad])")
    if poses.shape[1] < n or not np.all(np.isfinite(poses[:, :n])):
        raise WeightsError(f"this network reads {n} pose numbers (forward, up [m], pitch [rad]) beside each image, "
                           f"got {poses.shape[1]} columns" + ("" if poses.shape[1] < n else " with non-finite values"))
    return model(images, torch.from_numpy(np.ascontiguousarray(poses[:, :n], dtype=np.float32)))


def mirror_readings(model: torch.nn.Module, images: np.ndarray, batch_size: int = 250, bf16: bool = False,
                    poses: np.ndarray | None = None):
    """(mean of the image, mean of its mirror, their sigmas or None) in metres: predict's two looks."""
    # One forward pass over image and mirror together (batch-1 calls in the graph pay once).
    n = len(images)
    both, sigma = predict(model, np.concatenate([images, images[:, :, ::-1]]), batch_size, bf16,
                          poses=None if poses is None else np.concatenate([poses, poses]))
    return both[:n], both[n:], (None if sigma is None else sigma[:n]), (None if sigma is None else sigma[n:])


def rms_sigma(first_sigma: np.ndarray, mirrored_sigma: np.ndarray) -> np.ndarray:
    """The mirror average's sigma as predict gives it: the RMS of the two (their errors correlate)."""
    return np.sqrt((first_sigma ** 2 + mirrored_sigma ** 2) / 2)


def mirror_mixture_sigma(first: np.ndarray, mirrored: np.ndarray, first_sigma: np.ndarray,
                         mirrored_sigma: np.ndarray) -> np.ndarray:
    """The spread of the two looks taken as a mixture (law of total variance): their mean variance plus
    the variance of their means. Where image and mirror disagree the network has not seen the stone
    the same way twice, which its own sigma alone does not say (docs/perception.md, declining)."""
    return np.sqrt(rms_sigma(first_sigma, mirrored_sigma) ** 2 + ((first - mirrored) / 2) ** 2)


def exposure_bent(images: np.ndarray, gamma: float) -> np.ndarray:
    """The uint8 pictures with their exposure bent by a gamma curve (a lookup table; truncated)."""
    table = (255.0 * (np.arange(256) / 255.0) ** gamma).astype(np.uint8)
    return table[images]


def bent_looks(model: torch.nn.Module, images: np.ndarray, gammas: tuple[float, ...], batch_size: int = 250,
               bf16: bool = False, poses: np.ndarray | None = None):
    """(means, sigmas or None) [m], each (2 + 2 len(gammas), N): the image, its mirror, then both again
    with the exposure bent by each of `gammas` in turn. All the looks at a block of pictures go as
    one batch, so one picture in the graph pays one forward pass, not one per look. No pictures: empty
    arrays, sigmas included whatever the network (no forward pass says; its callers' tables stay empty)."""
    looks_per_picture = 2 * (1 + len(gammas))
    block = max(1, batch_size // looks_per_picture)
    n = len(images)
    means = np.empty((looks_per_picture, n))
    sigmas = np.empty((looks_per_picture, n))
    has_sigma = True
    for start in range(0, n, block):
        pictures = images[start:start + block]
        count = len(pictures)
        exposures = [pictures] + [exposure_bent(pictures, gamma) for gamma in gammas]
        stacked = np.concatenate([look for exposed in exposures for look in (exposed, exposed[:, :, ::-1])])
        pose_block = None if poses is None else np.tile(poses[start:start + count], (looks_per_picture, 1))
        mean, sigma = predict(model, stacked, batch_size=len(stacked), bf16=bf16, poses=pose_block)
        means[:, start:start + count] = mean.reshape(looks_per_picture, count)
        if sigma is None:
            has_sigma = False
        else:
            sigmas[:, start:start + count] = sigma.reshape(looks_per_picture, count)
    return means, (sigmas if has_sigma else None)


def predict(model: torch.nn.Module, images: np.ndarray, batch_size: int = 250, bf16: bool = False,
            mirror_average: bool = False, poses: np.ndarray | None = None):
    """Predictions in metres (and sigma in metres when the model predicts uncertainty).

    bf16: bfloat16 autocast, asked for only (training on a CPU with native bf16): float32 by default
    so that a network reads a picture the same on every host and every figure is the float32 one.

    poses: (N, 3) camera minus stance toe, forward and up [m], and the camera's pitch below the
    horizontal [rad], for networks with pose inputs (a network reads the first pose_inputs).
    mirror_average: also predict on the left-right mirrored image and average the two. The
    scenes are symmetric about the walking line and the label does not change under the mirror
    (nor does the pose: forward and up), so this is a second, nearly independent look at the
    same distance (sigma: the RMS of the two, since their errors are correlated).
    """
    if mirror_average:
        first, mirrored, first_sigma, mirrored_sigma = mirror_readings(model, images, batch_size, bf16, poses)
        return (first + mirrored) / 2, None if first_sigma is None else rms_sigma(first_sigma, mirrored_sigma)
    model.eval()
    means, sigmas = [], []
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        for start in range(0, len(images), batch_size):
            batch_poses = None if poses is None else poses[start:start + batch_size]
            out = forward(model, to_tensor(images[start:start + batch_size]), batch_poses).float()
            means.append(out[:, 0].numpy() / CM)
            if out.shape[1] > 1:
                sigmas.append(np.exp(0.5 * out[:, 1].numpy()) / CM)
    mean = np.concatenate(means)
    return (mean, np.concatenate(sigmas)) if sigmas else (mean, None)


